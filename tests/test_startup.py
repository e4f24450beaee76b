"""Start-up: building the command line, and reading a sensor description, import none of the
heavy libraries the renders, fits and kernels need (docs/architecture.md, "Start-up").
What a module imports is the deterministic part of its start-up time; the time itself is
bench/ business (never a threshold in a test)."""

import json
import subprocess
import sys

import pytest

#: What neither path may import: compiled kernels, the renderer, fitting and image libraries.
HEAVY = ("numba", "mitsuba", "drjit", "colour", "scipy.ndimage", "scipy.optimize",
         "scipy.spatial", "matplotlib", "xarray", "dask", "OpenEXR")  # fmt: skip


def _imported(code):
    probe = f"{code}\nimport sys, json\nprint(json.dumps(sorted(sys.modules)))"
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return set(json.loads(run.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize(
    "code",
    [
        "import avgsim.cli",  # what `avgsim --help` builds
        "from avgsim.sim.description import default_sensor; default_sensor().to_toml()",
        "import avgsim.pipeline, avgsim.render, avgsim.scenes, avgsim.sim, avgsim.optics",
    ],
)
def test_start_up_imports_none_of_the_heavy_libraries(code):
    mods = _imported(code)
    assert not [m for m in HEAVY if m in mods or any(k.startswith(m + ".") for k in mods)]


def test_the_packages_still_give_every_name_they_export():
    """The lazy package attributes (avgsim._lazy): every name in each ``__all__`` resolves,
    to the object of the submodule that defines it."""
    code = (
        "import importlib\n"
        "for p in ('avgsim.pipeline', 'avgsim.render', 'avgsim.scenes', 'avgsim.sim', "
        "'avgsim.optics'):\n"
        "    m = importlib.import_module(p)\n"
        "    for n in m.__all__:\n"
        "        assert getattr(m, n) is not None, (p, n)\n"
        "    assert set(m.__all__) <= set(dir(m))\n"
        "from avgsim.pipeline import line_segments\n"
        "from avgsim.pipeline.segments import line_segments as direct\n"
        "assert line_segments is direct\n"
        "try:\n"
        "    import avgsim.pipeline as p; p.no_such_name\n"
        "except AttributeError as e:\n"
        "    assert 'no_such_name' in str(e)\n"
        "else:\n"
        "    raise SystemExit('no AttributeError')\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
