"""Studies that run the flight sensor against rendered frames: the closed-loop approach
(the main job) and, on the same pieces, OCT fitting, tilt limits and distortion fits."""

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
from avgsim.calibration.loop import COLUMNS, ApproachResult, HostModel, run_approach
from avgsim.calibration.trajectory import Trajectory, TrajectoryError, approach, load_trajectory

__all__ = [
    "COLUMNS",
    "ApproachResult",
    "HostModel",
    "LensDesign",
    "LinkBudget",
    "Trajectory",
    "TrajectoryError",
    "approach",
    "design_lens",
    "fraunhofer_range",
    "load_trajectory",
    "return_irradiance",
    "run_approach",
    "spot_electrons",
    "throughput",
    "transition_range",
]
