"""Package attributes imported on first use (PEP 562), so that importing a package, or one
light module of it, does not import all of it: the command line's help is built from
``avgsim.sim.config`` alone (docs/architecture.md).
"""

import importlib
import sys

__all__ = ["lazy_exports"]


def lazy_exports(package, exports):
    """A package's ``__getattr__``, ``__dir__`` and ``__all__`` for names it re-exports.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    exports : dict of str to sequence of str
        Submodule (relative name) to the names the package re-exports from it.

    Returns
    -------
    getattr_, dir_ : callable
        The module-level ``__getattr__(name)`` (imports the submodule on first use and
        keeps the value in the package) and ``__dir__()``.
    all_ : list of str
        The re-exported names, sorted.
    """
    where = {name: sub for sub, names in exports.items() for name in names}

    def getattr_(name):
        sub = where.get(name)
        if sub is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{sub}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def dir_():
        return sorted(set(vars(sys.modules[package])) | set(where))

    return getattr_, dir_, sorted(where)
