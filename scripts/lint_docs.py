"""numpydoc's validation of the public API of the layers below the studies (``make lint``).

Public means named in a module's ``__all__``: every such function and class of
``avgsim.pipeline``, ``avgsim.optics``, ``avgsim.scenes``, ``avgsim.render`` and
``avgsim.sim``, and the public methods and properties a class defines, must have a
docstring that documents each parameter (numpydoc ``Parameters``; a class documents its
constructor's) and, where it returns a value, a ``Returns`` section (docs/conventions.md
asks for shapes and units in both). Prints each finding and exits 1 if there is one.
"""

import importlib
import inspect
import pkgutil
import re
import sys
from enum import Enum as enum_base

from numpydoc.docscrape import NumpyDocString
from numpydoc.validate import validate

PACKAGES = ("avgsim.pipeline", "avgsim.optics", "avgsim.scenes", "avgsim.render", "avgsim.sim")
#: numpydoc's codes: no docstring, a parameter not documented, one documented that does not
#: exist, no Returns section for a function that returns something.
CHECKS = ("GL08", "PR01", "PR02", "RT01")


def public_objects(package):
    """(qualified name, object) of every public function, class and class member."""
    pkg = importlib.import_module(package)
    names = [package] + [
        m.name for m in pkgutil.iter_modules(pkg.__path__, package + ".") if "._" not in m.name
    ]
    for modname in names:
        module = importlib.import_module(modname)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if getattr(obj, "__module__", None) != modname:
                continue  # re-exported: checked where it is defined
            if inspect.isfunction(obj):
                yield f"{modname}.{name}", obj
            elif inspect.isclass(obj):
                yield f"{modname}.{name}", obj
                for member, value in vars(obj).items():
                    if member.startswith("_"):
                        continue
                    if inspect.isfunction(value) or isinstance(
                        value, property | classmethod | staticmethod
                    ):
                        yield f"{modname}.{name}.{member}", value


def inherited(cls):
    """The parameters the base classes of ``cls`` document: a subclass that adds no field
    may say "as its base" instead of repeating them."""
    names = set()
    for base in cls.__mro__[1:]:
        if base.__doc__:
            for p in NumpyDocString(inspect.cleandoc(base.__doc__))["Parameters"]:
                names.update(n.strip().lstrip("*") for n in p.name.split(","))
    return names


def main(packages=PACKAGES):
    findings = []
    for package in packages:
        for qualname, obj in public_objects(package):
            cls = inspect.isclass(obj)
            for code, message in validate(qualname)["errors"]:
                if code not in CHECKS:
                    continue
                if cls and code == "PR01":
                    if issubclass(obj, enum_base):
                        continue  # Enum's own (*values)
                    missing = set(re.findall(r"'\*{0,2}(\w+)'", message))
                    if missing <= inherited(obj):
                        continue
                findings.append(f"{qualname}: {code} {message}")
    for line in findings:
        print(line)
    n = len(findings)
    print(f"lint_docs: {n} finding{'s' * (n != 1)} in {', '.join(packages)}", file=sys.stderr)
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main(tuple(sys.argv[1:]) or PACKAGES))
