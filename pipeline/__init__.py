"""The flight algorithms of the AVGS (seed 002): numpy, scipy and numba only.

This subpackage is the sensor's flight software. It runs on recorded frames with no renderer
installed and never imports Mitsuba or Dr.Jit.

Image processing cycle:
    line_segments -> group_spots -> (cluster_centroid) -> xy_to_azel
Inverse perspective:
    inverse_perspective (three spots + a Target Matrix) -> refine_pose; pose_crlb
"""

from avgsim._lazy import lazy_exports

# imported on first use (avgsim._lazy): the package's import costs nothing
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "attitude": (
            "euler_pyr_from_matrix",
            "invert_pose",
            "matrix_from_euler_pyr",
            "matrix_from_quaternion",
            "quaternion_from_matrix",
            "rotation_angle",
        ),
        "azel": (
            "Correction",
            "GridCorrection",
            "IdentityCorrection",
            "ImagerCalibration",
            "RadialCorrection",
            "azel_from_v_sensor",
            "azel_to_xy",
            "v_sensor_from_azel",
            "xy_to_azel",
        ),
        "centroid": (
            "CentroidCorrection",
            "gaussian_centroids",
            "peak_centroids",
        ),
        "pose": (
            "PoseCRLB",
            "PoseSolution",
            "PoseStatus",
            "RefinedPose",
            "inverse_perspective",
            "pose_crlb",
            "predict_azel",
            "refine_pose",
            "spot_tolerance_angle",
        ),
        "segments": (
            "SEGMENT_DTYPE",
            "line_segments",
        ),
        "spots": (
            "SPOT_DTYPE",
            "ClusterCentroid",
            "cluster_centroid",
            "group_spots",
        ),
        "targets": (
            "Target",
            "load_target",
            "target_names",
        ),
    },
)
