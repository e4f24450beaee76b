"""The flight algorithms of the AVGS (seed 002): numpy, scipy and numba only.

This subpackage is the sensor's flight software. It runs on recorded frames with no renderer
installed and never imports Mitsuba or Dr.Jit.

Image processing cycle:
    line_segments -> group_spots -> (cluster_centroid) -> xy_to_azel
"""

from avgsim.pipeline.azel import (
    Correction,
    IdentityCorrection,
    ImagerCalibration,
    RadialCorrection,
    azel_from_v_sensor,
    azel_to_xy,
    v_sensor_from_azel,
    xy_to_azel,
)
from avgsim.pipeline.segments import SEGMENT_DTYPE, line_segments
from avgsim.pipeline.spots import SPOT_DTYPE, ClusterCentroid, cluster_centroid, group_spots

__all__ = [
    "SEGMENT_DTYPE",
    "SPOT_DTYPE",
    "ClusterCentroid",
    "Correction",
    "IdentityCorrection",
    "ImagerCalibration",
    "RadialCorrection",
    "azel_from_v_sensor",
    "azel_to_xy",
    "cluster_centroid",
    "group_spots",
    "line_segments",
    "v_sensor_from_azel",
    "xy_to_azel",
]
