"""Studies that run the flight sensor against rendered frames: the closed-loop approach
(the main job) and, on the same pieces, OCT fitting, tilt limits and distortion fits."""

from avgsim.calibration.loop import COLUMNS, ApproachResult, run_approach
from avgsim.calibration.trajectory import Trajectory, TrajectoryError, approach, load_trajectory

__all__ = [
    "COLUMNS",
    "ApproachResult",
    "Trajectory",
    "TrajectoryError",
    "approach",
    "load_trajectory",
    "run_approach",
]
