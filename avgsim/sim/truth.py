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
    """Where a target's reflectors image at a pose.

    Through the lens of a SensorDescription (its targets as built, the camera model: the
    truth the renderer draws), or through an ILOAD's imager calibration (its Target
    Matrices: what the flight software believes).

    Parameters
    ----------
    truth : SensorDescription or Iload
        The sensor the reflectors are imaged by.
    role : str
        ``"srt"`` or ``"lrt"``.
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md): attitude, target frame to sensor frame
        (docs/conventions.md); target origin, m, sensor frame.

    Returns
    -------
    x, y : (n,) float ndarray
        Each reflector's image, pixels, imager frame.
    radius_px : float
        The aperture's image radius at the range, pixels.
    """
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
    """The frame size of a sensor.

    Parameters
    ----------
    truth : SensorDescription or Iload
        Its camera, or its frame.

    Returns
    -------
    (int, int)
        ``(cols, rows)``, pixels.
    """
    if isinstance(truth, SensorDescription):
        return truth.camera.imagersize
    return truth.cols, truth.rows


def spot_boxes(truth, R_sensor_target, t_sensor, rois=None, roles=("srt", "lrt")):
    """Pixel boxes around every reflector's image at a pose: where adaptive sampling goes.

    Each box is the spot's image radius (``reflector_images`` of ``truth``) plus 3 px of
    blur and margin, clipped to the frame, or to each ROI it meets.

    Parameters
    ----------
    truth : SensorDescription or Iload
        The sensor the reflectors are imaged by.
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md): attitude, target frame to sensor frame; target origin, m,
        sensor frame.
    rois : sequence of (x_min, y_min, x_max, y_max), optional
        Regions of interest, inclusive pixel indices; None for the full frame.
    roles : sequence of str
        The targets, ``"srt"`` and/or ``"lrt"``.

    Returns
    -------
    list of (x0, y0, x1, y1) int
        The boxes, inclusive pixel indices, imager frame.
    """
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
    """The range and attitude errors of an estimated pose.

    Parameters
    ----------
    R_est, R_true : (3, 3) array_like
        Estimated and true ``R_sensor_target``.
    t_est, t_true : (3,) array_like
        Estimated and true ``t_sensor``, m, sensor frame.

    Returns
    -------
    range_error_rel : float
        ``| |t_est| - |t_true| | / |t_true|``, relative.
    attitude_error_deg : float
        Angle of the rotation between ``R_est`` and ``R_true``, degrees.
    """
    r_est, r_true = float(np.linalg.norm(t_est)), float(np.linalg.norm(t_true))
    return abs(r_est - r_true) / r_true, math.degrees(float(rotation_angle(R_est, R_true)))


def pose_wrong(range_error_rel, attitude_error_deg):
    """Whether a pose with these errors is wrong (WRONG_RANGE, WRONG_ATTITUDE_DEG).

    The one test of correctness of the approach table, the studies and the fault campaign.

    Parameters
    ----------
    range_error_rel : float
        Relative range error (``pose_errors``).
    attitude_error_deg : float
        Attitude error, degrees.

    Returns
    -------
    bool
        True when either error exceeds its limit.
    """
    return range_error_rel > WRONG_RANGE or attitude_error_deg > WRONG_ATTITUDE_DEG
