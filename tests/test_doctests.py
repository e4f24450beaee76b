"""Every docstring example in the package runs and is right."""

import doctest
import importlib
import pkgutil

import pytest

import avgsim
import avgsim.optics
import avgsim.pipeline

MODULES = sorted(
    {
        info.name
        for pkg in (avgsim, avgsim.optics, avgsim.pipeline)
        for info in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + ".")
        if info.name not in ("avgsim.__main__",)
    }
)


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    module = importlib.import_module(name)
    result = doctest.testmod(
        module,
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
        extraglobs={"np": importlib.import_module("numpy")},
    )
    assert result.failed == 0


def test_examples_exist_where_promised():
    finder = doctest.DocTestFinder()
    names = {
        "avgsim.pipeline.segments",
        "avgsim.pipeline.spots",
        "avgsim.pipeline.azel",
        "avgsim.pipeline.synthetic",
    }
    for name in names:
        tests = finder.find(importlib.import_module(name))
        assert sum(len(t.examples) for t in tests) > 0, name
