"""What fits and studies on top of the simulated sensor (``avgsim.sim``): the closed-loop
approach run with its table, bound and summary (the main job), the sweep engine and its
tasks, OCT generation, tilt limits, lens and corner-cube distortion, the link budget, the
fault campaign and the calibration campaign (docs/architecture.md)."""

from avgsim.calibration.approach import COLUMNS, ApproachResult, run_approach
from avgsim.calibration.link_budget import (
    LensDesign,
    LinkBudget,
    design_lens,
    fraunhofer_range,
    return_irradiance,
    spot_electrons,
    throughput,
    transition_range,
)

__all__ = [
    "COLUMNS",
    "ApproachResult",
    "LensDesign",
    "LinkBudget",
    "design_lens",
    "fraunhofer_range",
    "return_irradiance",
    "run_approach",
    "spot_electrons",
    "throughput",
    "transition_range",
]
