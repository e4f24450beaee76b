"""avgsim: simulation and calibration of AVGS-class video guidance sensors.

The package stands on floors (docs/architecture.md), each importing only the ones below it
(``make lint`` checks it):

- the ground, here in the package root: input checks (``avgsim.validation``), files
  (``avgsim.files``), provenance (``avgsim.provenance``), the LLVM Dr.Jit needs
  (``avgsim.llvm``);
- ``avgsim.pipeline``, the flight software (numpy, scipy, numba only), and
  ``avgsim.optics``, the camera and the imager;
- ``avgsim.scenes``, what is out there, and ``avgsim.render``, Mitsuba;
- ``avgsim.sim``, the simulated sensor: its description, configuration, frame sources,
  truth, trajectories and host;
- ``avgsim.calibration``, what fits and studies, and ``avgsim.interfaces``, the sensor
  served to other programs;
- ``avgsim.cli``, the command line.

Importing avgsim locates a shared LLVM >= 16 for Dr.Jit's CPU backend and sets
``DRJIT_LIBLLVM_PATH`` before any renderer code can load Dr.Jit (see ``avgsim.llvm``).
It never imports Mitsuba or Dr.Jit itself.
"""

from avgsim._version import __version__
from avgsim.llvm import configure_llvm

__all__ = ["__version__"]

configure_llvm()
