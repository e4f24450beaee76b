"""The wheel installs the architecture folders as avgsim.<folder> and imports cleanly."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_built_wheel_maps_folders_to_subpackages(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = tmp_path.glob("avgsim-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "avgsim/pipeline/segments.py" in names
    assert "avgsim/cli.py" in names
    # No generic top-level import names leak out of the wheel.
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"avgsim"}

    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    code = (
        "import avgsim, avgsim.pipeline as p, numpy as np\n"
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
