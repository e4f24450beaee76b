"""Install avgsim and its dependencies into the running interpreter's environment.

mrcal's wheel declares pyfltk, a GUI toolkit that fails to build and that avgsim never uses.
So: install every dependency from pyproject.toml except mrcal, then mrcal with --no-deps (its
real needs are listed in pyproject.toml themselves), then avgsim itself with --no-deps.
"""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

root = Path(__file__).resolve().parent.parent
project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
requirements = project["dependencies"] + project["optional-dependencies"]["dev"]


def name(req):
    return re.split(r"[<>=!~\[; ]", req, maxsplit=1)[0].lower()


def pip(*args):
    cmd = [sys.executable, "-m", "pip", "install", "--disable-pip-version-check", "-q", *args]
    print("install_deps:", " ".join(args[:6]), "..." if len(args) > 6 else "", flush=True)
    subprocess.run(cmd, check=True)


pip("--upgrade", "pip", "setuptools>=68")
pip(*[r for r in requirements if name(r) != "mrcal"])
pip("--no-deps", *[r for r in requirements if name(r) == "mrcal"])
pip("--no-deps", "--no-build-isolation", "-e", str(root))
