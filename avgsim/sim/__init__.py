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

from avgsim._lazy import lazy_exports

# imported on first use (avgsim._lazy): the package's import costs nothing
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "config": (
            "ApproachConfig",
            "ConfigError",
            "load_config",
        ),
        "description": (
            "SensorDescription",
            "SensorDescriptionError",
            "default_sensor",
            "load_sensor",
            "shipped_sensor",
        ),
        "host": ("HostModel",),
        "source": (
            "RecordedLayers",
            "RenderedFrameSource",
        ),
        "trajectory": (
            "Trajectory",
            "TrajectoryError",
            "aim_points",
            "approach",
            "load_trajectory",
            "tracked_aim",
        ),
        "truth": (
            "pose_errors",
            "pose_wrong",
        ),
    },
)
