"""The flight algorithms of the AVGS (seed 002): numpy, scipy and numba only.

This subpackage is the sensor's flight software. It runs on recorded frames with no renderer
installed and never imports Mitsuba or Dr.Jit.

Image processing cycle:
    line_segments -> group_spots -> (cluster_centroid) -> xy_to_azel
Inverse perspective:
    inverse_perspective (three spots + a Target Matrix) -> refine_pose; pose_crlb
"""

from avgsim.pipeline.attitude import (
    euler_pyr_from_matrix,
    invert_pose,
    matrix_from_euler_pyr,
    matrix_from_quaternion,
    quaternion_from_matrix,
    rotation_angle,
)
from avgsim.pipeline.azel import (
    Correction,
    GridCorrection,
    IdentityCorrection,
    ImagerCalibration,
    RadialCorrection,
    azel_from_v_sensor,
    azel_to_xy,
    v_sensor_from_azel,
    xy_to_azel,
)
from avgsim.pipeline.centroid import CentroidCorrection, gaussian_centroids, peak_centroids
from avgsim.pipeline.pose import (
    PoseCRLB,
    PoseSolution,
    PoseStatus,
    RefinedPose,
    inverse_perspective,
    pose_crlb,
    predict_azel,
    refine_pose,
    spot_tolerance_angle,
)
from avgsim.pipeline.segments import SEGMENT_DTYPE, line_segments
from avgsim.pipeline.spots import SPOT_DTYPE, ClusterCentroid, cluster_centroid, group_spots
from avgsim.pipeline.targets import Target, load_target, target_names

__all__ = [
    "SEGMENT_DTYPE",
    "SPOT_DTYPE",
    "CentroidCorrection",
    "ClusterCentroid",
    "Correction",
    "GridCorrection",
    "IdentityCorrection",
    "ImagerCalibration",
    "PoseCRLB",
    "PoseSolution",
    "PoseStatus",
    "RadialCorrection",
    "RefinedPose",
    "Target",
    "azel_from_v_sensor",
    "azel_to_xy",
    "cluster_centroid",
    "euler_pyr_from_matrix",
    "gaussian_centroids",
    "group_spots",
    "inverse_perspective",
    "invert_pose",
    "line_segments",
    "load_target",
    "matrix_from_euler_pyr",
    "matrix_from_quaternion",
    "peak_centroids",
    "pose_crlb",
    "predict_azel",
    "quaternion_from_matrix",
    "refine_pose",
    "rotation_angle",
    "spot_tolerance_angle",
    "target_names",
    "v_sensor_from_azel",
    "xy_to_azel",
]
