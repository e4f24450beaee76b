"""Check the import contracts of pyproject.toml ([tool.importlinter]) on the package as it
installs: ``avgsim`` with its layer folders at ``avgsim.<folder>``.

import-linter builds the graph from the package's folder, and the editable install maps
the layer folders (``pipeline/`` -> ``avgsim.pipeline``) from outside it, so the graph is
built from a temporary tree of links that lays the package out as a wheel does.
"""

import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main():
    mapping = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    with tempfile.TemporaryDirectory() as tmp:
        package = Path(tmp) / "avgsim"
        package.mkdir()
        for entry in (ROOT / "avgsim").iterdir():
            if entry.name != "__pycache__":
                (package / entry.name).symlink_to(entry)
        for name, folder in mapping["package-dir"].items():
            if name != "avgsim":
                (package / name.removeprefix("avgsim.")).symlink_to(ROOT / folder)
        lint = Path(sys.executable).with_name("lint-imports")
        env = {"PYTHONPATH": tmp, "PATH": "/usr/bin:/bin"}
        cmd = [str(lint), str(ROOT / "pyproject.toml"), "--no-cache"]
        return subprocess.run(cmd, env=env, cwd=tmp).returncode


if __name__ == "__main__":
    sys.exit(main())
