"""avgsim: simulation and calibration of AVGS-class video guidance sensors.

The package root holds only the command line, the version and the conventions shared by
every subpackage (docs/conventions.md). The architecture lives in the subpackages:
``avgsim.pipeline`` (the flight algorithms; numpy/scipy only) and, as they land,
``avgsim.optics``, ``avgsim.scenes``, ``avgsim.render`` and ``avgsim.calibration``.

Importing avgsim locates a shared LLVM >= 16 for Dr.Jit's CPU backend and sets
``DRJIT_LIBLLVM_PATH`` before any renderer code can load Dr.Jit (see ``avgsim.llvm``).
It never imports Mitsuba or Dr.Jit itself.
"""

from avgsim._version import __version__
from avgsim.llvm import configure_llvm

__all__ = ["__version__"]

configure_llvm()
