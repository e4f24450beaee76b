"""The truth of the simulated sensor, and judging the flight software against it.

Where the reflectors really image (through a sensor description's lens and its targets as
built) or where an ILOAD believes they do (``reflector_images``, ``spot_boxes``), and the one
definition of a wrong pose (``pose_wrong``) that the approach table, the studies and the
fault campaign all count with.
"""

import math

import numpy as np

from avgsim.pipeline.attitude import rotation_angle
from avgsim.sim.description import SensorDescription

__all__ = [
    "WRONG_ATTITUDE_DEG",
    "WRONG_RANGE",
    "frame_size",
    "pose_errors",
    "pose_wrong",
    "reflector_images",
    "spot_boxes",
]


def reflector_images(truth, role, R_sensor_target, t_sensor):
    """Where ``role``'s reflectors image at a pose, ``(x, y, radius_px)``: through the lens
    of a SensorDescription (its targets as built, the camera model: the truth the renderer
    draws), or through an ILOAD's imager calibration (its Target Matrices: what the flight
    software believes). The radius is the aperture's image at the range."""
    r = float(np.linalg.norm(t_sensor))
    if isinstance(truth, SensorDescription):
        target, camera = truth.targets[role].target, truth.camera
        p_sensor = target.p_target @ np.asarray(R_sensor_target, float).T + t_sensor
        q = camera.project(p_sensor)
        return q[:, 0], q[:, 1], target.image_radius_px(camera.fl, r)
    target = getattr(truth, role)
    x, y = target.project(R_sensor_target, t_sensor, truth.imager)
    return x, y, target.image_radius_px(truth.imager.fl, r)


def frame_size(truth):
    """``(cols, rows)`` of a SensorDescription's camera or an ILOAD's frame."""
    if isinstance(truth, SensorDescription):
        return truth.camera.imagersize
    return truth.cols, truth.rows


def spot_boxes(truth, R_sensor_target, t_sensor, rois=None, roles=("srt", "lrt")):
    """Pixel boxes ``(x0, y0, x1, y1)`` around every reflector's image inside the frame
    (and inside ``rois`` if given) of the targets ``roles`` at the pose
    (``reflector_images`` of ``truth``, a SensorDescription or an ILOAD): the spot's image
    radius plus 3 px of blur and margin. Where adaptive sampling goes."""
    cols, rows = frame_size(truth)
    boxes = []
    for role in roles:
        x, y, r_px = reflector_images(truth, role, R_sensor_target, t_sensor)
        h = int(np.ceil(r_px)) + 3
        for xi, yi in zip(x, y, strict=True):
            box = (np.floor(xi) - h, np.floor(yi) - h, np.ceil(xi) + h, np.ceil(yi) + h)
            for r in rois if rois is not None else [(0, 0, cols - 1, rows - 1)]:
                b = tuple(
                    int(v) for v in (*np.maximum(box[:2], r[:2]), *np.minimum(box[2:], r[2:]))
                )
                if b[0] <= b[2] and b[1] <= b[3]:
                    boxes.append(b)
    return boxes


#: A confident pose is "wrong" when it is off by more than this (range relative, attitude).
WRONG_RANGE, WRONG_ATTITUDE_DEG = 0.05, 5.0


def pose_errors(R_est, t_est, R_true, t_true):
    """``(relative range error, attitude error in degrees)`` of an estimated pose."""
    r_est, r_true = float(np.linalg.norm(t_est)), float(np.linalg.norm(t_true))
    return abs(r_est - r_true) / r_true, math.degrees(float(rotation_angle(R_est, R_true)))


def pose_wrong(range_error_rel, attitude_error_deg):
    """Whether a pose with these errors is wrong (WRONG_RANGE, WRONG_ATTITUDE_DEG): the one
    test of correctness of the approach table, the studies and the fault campaign."""
    return range_error_rel > WRONG_RANGE or attitude_error_deg > WRONG_ATTITUDE_DEG
