"""What a result was made with: installed versions of the packages that shape it."""

from importlib import metadata

__all__ = ["PACKAGES", "version", "versions"]

#: The distributions whose versions a run records.
PACKAGES = ("avgsim", "numpy", "scipy", "numba", "mitsuba", "drjit", "mrcal", "xarray", "dask")


def version(dist):
    """The installed version of a distribution, or "not installed"."""
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def versions(dists=PACKAGES):
    """``{distribution: version}``."""
    return {d: version(d) for d in dists}
