"""The wheel installs the architecture folders as avgsim.<folder>, ships every tracked data file
and the license, builds and installs without a warning, and imports cleanly."""

import re
import runpy
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _pip(*args, cwd=None):
    """Run pip quietly enough for a test but with the build backend's warnings shown."""
    r = subprocess.run(
        [sys.executable, "-m", "pip", "--disable-pip-version-check", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout + r.stderr


def _warnings(output):
    """Lines of pip's or setuptools' output that warn (pip's "[notice]" lines excepted)."""
    return [
        line
        for line in output.splitlines()
        if re.search(r"warn|deprecat", line, re.IGNORECASE) and "[notice]" not in line
    ]


# The tests of the one wheel built (the module's xdist group keeps them on one worker,
# which builds it once).
pytestmark = pytest.mark.xdist_group("packaging_wheel")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """One wheel built from the working tree: (path, pip's output while building it)."""
    out = tmp_path_factory.mktemp("wheel")
    log = _pip("wheel", "--no-deps", "--no-build-isolation", "-w", str(out), str(ROOT))
    (wheel,) = out.glob("avgsim-*.whl")
    return wheel, log


@pytest.fixture(scope="module")
def names(built):
    return zipfile.ZipFile(built[0]).namelist()


@pytest.mark.slow
def test_building_prints_no_warning(built):
    assert _warnings(built[1]) == []


@pytest.mark.slow
def test_built_wheel_maps_folders_to_subpackages(names):
    assert "avgsim/pipeline/segments.py" in names
    # the rooms inside the package root: the simulated sensor, the interfaces, the CLI
    for module in ("sim/host.py", "sim/data/sensor_oe.toml", "interfaces/ccsds.py", "cli/run.py"):
        assert f"avgsim/{module}" in names
    # No generic top-level import names leak out of the wheel.
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"avgsim"}


def _tracked_package_files():
    """Every non-Python file git tracks under a package folder, as its path in the wheel."""
    try:
        tracked = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    # folder in the source tree -> folder in the wheel, from [tool.setuptools.package-dir]
    folders = {
        src: pkg.replace(".", "/")
        for pkg, src in PYPROJECT["tool"]["setuptools"]["package-dir"].items()
    }
    files = set()
    for path in tracked:
        top, _, rest = path.partition("/")
        if top in folders and rest and not path.endswith(".py"):
            files.add(f"{folders[top]}/{rest}")
    assert {p for p in files if "/data/" in p}, "git ls-files lists no data file"
    return sorted(files)


@pytest.mark.slow
def test_wheel_holds_every_tracked_data_file(names):
    assert [p for p in _tracked_package_files() if p not in names] == []


@pytest.mark.slow
def test_wheel_carries_the_license(built, names):
    (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    metadata = zipfile.ZipFile(built[0]).read(meta).decode()
    assert "License-Expression: Apache-2.0" in metadata.splitlines()
    license_ = meta.replace("METADATA", "licenses/LICENSE")
    assert zipfile.ZipFile(built[0]).read(license_) == (ROOT / "LICENSE").read_bytes()


@pytest.mark.slow
def test_installed_wheel_imports_and_reads_its_data(built, tmp_path):
    target = tmp_path / "site"
    log = _pip("install", "--no-deps", "--target", str(target), str(built[0]))
    assert _warnings(log) == []
    data = _tracked_package_files()
    code = (
        "import avgsim, avgsim.pipeline as p, numpy as np\n"
        "from importlib import resources\n"
        "from avgsim.pipeline.iload import default_iload\n"
        f"for path in {data!r}:\n"
        "    package, _, name = path.rpartition('/')\n"
        "    resources.files(package.replace('/', '.')).joinpath(name).read_bytes()\n"
        "default_iload(), p.load_target('oe_lrt')\n"
        "fg = np.zeros((8, 8), np.uint8); fg[3, 3] = 9\n"
        "print(avgsim.__file__); print(p.group_spots(p.line_segments(fg, 0 * fg, 0)).size)"
    )
    r = subprocess.run(
        [sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, {str(target)!r})\n" + code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    where, count = r.stdout.split()
    assert where.startswith(str(target)) and count == "1"


def _name(requirement):
    return re.sub(r"[-_.]+", "-", re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0]).lower()


def test_constraints_pin_every_requirement():
    deps = runpy.run_path(str(ROOT / "scripts" / "install_deps.py"), run_name="install_deps")
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, sep, version = line.partition("==")
            assert sep and version, f"constraints.txt: {line!r} is not an exact pin"
            pins[_name(name)] = version
    wanted = {_name(r) for r in deps["requirements"]} | {"pip", "setuptools", "h5py"}
    assert sorted(wanted - set(pins)) == []
