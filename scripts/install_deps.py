"""Install avgsim and its dependencies into the running interpreter's environment.

mrcal's wheel declares pyfltk, a GUI toolkit that fails to build and that avgsim never uses.
So: install every dependency from pyproject.toml except mrcal, together with mrcal's other
needs (MRCAL_NEEDS: avgsim does not import them, so pyproject.toml does not list them), then
mrcal with --no-deps, then avgsim itself with --no-deps.

Every step runs under constraints.txt, the exact versions CI and fresh clones install
(``make constraints`` rewrites it from the current environment).

``AVGSIM_EXTRAS=basilisk`` adds the ``basilisk`` extra (``bsk``, for ``make
test-basilisk``): its wheel caps numpy, matplotlib, pandas and pillow below the versions
constraints.txt pins, so those four are left to the resolver there.
"""

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

root = Path(__file__).resolve().parent.parent
constraints = root / "constraints.txt"
project = tomllib.loads((root / "pyproject.toml").read_text())["project"]

# mrcal's Requires-Dist without pyfltk; numpy, scipy and opencv-python-headless are avgsim's own.
MRCAL_NEEDS = ["numpysane>=0.35", "gnuplotlib>=0.38", "shapely>=2.0", "pyyaml>=6.0"]
requirements = project["dependencies"] + MRCAL_NEEDS + project["optional-dependencies"]["dev"]
extras = [e for e in os.environ.get("AVGSIM_EXTRAS", "").split(",") if e]
#: the pins of constraints.txt that bsk's wheel caps lower (bsk 2.12.1: numpy<=2.4.6, ...)
UNPINNED = {"basilisk": {"numpy", "matplotlib", "pandas", "pillow"}}


def name(req):
    return re.split(r"[<>=!~\[; ]", req, maxsplit=1)[0].lower()


def pip(*args, env=None):
    cmd = [sys.executable, "-m", "pip", "install", "--disable-pip-version-check", "-q"]
    cmd += ["-c", str(constraints), *args]
    if extras:  # constraints.txt less the pins an extra cannot live with
        free = set().union(*(UNPINNED.get(e, set()) for e in extras))
        lines = constraints.read_text().splitlines()
        kept = [ln for ln in lines if name(ln.strip()) not in free]
        own = Path(sys.prefix) / "avgsim-constraints.txt"
        own.write_text("\n".join(kept) + "\n")
        cmd[cmd.index(str(constraints))] = str(own)
    print("install_deps:", " ".join(args[:6]), "..." if len(args) > 6 else "", flush=True)
    subprocess.run(cmd, check=True, env=env)


if __name__ == "__main__":
    pip("--upgrade", "pip", "setuptools>=77")
    for e in extras:
        requirements += project["optional-dependencies"][e]
    pip(*[r for r in requirements if name(r) != "mrcal"])
    pip("--no-deps", *[r for r in requirements if name(r) == "mrcal"])
    # setuptools reports every editable install of a mapped layout (avgsim.optics from optics/,
    # ...) with an "Editable installation." notice (its InformationOnly class, not a problem);
    # only that notice is silenced, every other warning still shows.
    quiet = {**os.environ, "PYTHONWARNINGS": "ignore:Editable installation"}
    pip("--no-deps", "--no-build-isolation", "-e", str(root), env=quiet)
