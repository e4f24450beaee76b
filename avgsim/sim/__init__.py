"""The simulated sensor: what the calibration studies and the interfaces both fly.

- ``description``: the sensor description (camera, imager, lasers, ILOAD, targets as built);
- ``config``: the approach run's configuration (the scene, rendering quality, host, seed);
- ``source``: the frame sources that put renderer, imager and flight projection together
  (``RenderedFrameSource``, recorded layer files);
- ``truth``: where the reflectors really image, and the one definition of a wrong pose;
- ``trajectory``: relative trajectories (the demo's approach, a user's CSV);
- ``host``: the GN&C host's side of the command link and the one loop that flies a sensor
  against a frame source and a truth.
"""

from avgsim.sim.config import ApproachConfig, ConfigError, load_config
from avgsim.sim.description import (
    SensorDescription,
    SensorDescriptionError,
    default_sensor,
    load_sensor,
    shipped_sensor,
)
from avgsim.sim.host import HostModel
from avgsim.sim.source import RecordedLayers, RenderedFrameSource
from avgsim.sim.trajectory import Trajectory, TrajectoryError, approach, load_trajectory
from avgsim.sim.truth import pose_errors, pose_wrong

__all__ = [
    "ApproachConfig",
    "ConfigError",
    "HostModel",
    "RecordedLayers",
    "RenderedFrameSource",
    "SensorDescription",
    "SensorDescriptionError",
    "Trajectory",
    "TrajectoryError",
    "approach",
    "default_sensor",
    "load_config",
    "load_sensor",
    "load_trajectory",
    "pose_errors",
    "pose_wrong",
    "shipped_sensor",
]
