"""Attitude representations of the target-to-sensor rotation (seed 002, eq 21 and PYR).

``R_sensor_target`` (seed 002's T) maps target-frame vectors into the sensor frame:
``p_sensor = R_sensor_target @ p_target + t_sensor`` (eqs 22, 24).

Quaternion (eq 21)
    ``q = (q1, q2, q3, q4)``, vector part first, scalar last, with ``q4 >= 0``. Eq 21's
    signs (``q1`` has the sign of ``T23 - T32``) make ``T`` Shuster's attitude matrix of q,
    ``T = (q4^2 - |q_v|^2) I + 2 q_v q_v^T - 2 q4 [q_v x]``: q is the conjugate of the
    Hamilton quaternion of T. Eq 21 as printed divides by ``|T23 - T32|`` (zero for any
    rotation about a single axis, and the square roots lose every digit near 180 degrees);
    :func:`quaternion_from_matrix` uses Shepperd's method instead (compiled: it sits in the
    pose solver's hot path, where scipy's conversion cost more than the whole Newton solve),
    and is tested against scipy.

Euler angles
    The classic pitch-yaw-roll sequence: pitch about Y, then yaw about the new Z, then roll
    about the newest X (intrinsic), so ``R_sensor_target = Ry(pitch) @ Rz(yaw) @ Rx(roll)``.
    Yaw = +/-90 degrees is the gimbal-lock case; there pitch and roll share one degree of
    freedom and roll is reported as 0.
"""

import numpy as np

__all__ = [
    "EULER_PYR",
    "euler_pyr_from_matrix",
    "invert_pose",
    "matrix_from_euler_pyr",
    "matrix_from_quaternion",
    "quaternion_from_matrix",
    "rotation_angle",
]

#: The pitch-yaw-roll sequence as scipy's Rotation names it (intrinsic Y, Z, X).
EULER_PYR = "YZX"


def _check_matrices(func, R):
    R = np.asarray(R, np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"{func}(): R has shape {R.shape}; expected (..., 3, 3)")
    return R


def quaternion_from_matrix(R_sensor_target):
    """Eq 21 quaternion of target-to-sensor rotation matrices, computed robustly.

    Parameters
    ----------
    R_sensor_target : (..., 3, 3) array_like
        Rotation matrices, target frame to sensor frame.

    Returns
    -------
    q : (..., 4) ndarray
        ``(q1, q2, q3, q4)`` in eq 21's convention, ``q4 >= 0``; unit norm, dimensionless.

    Examples
    --------
    >>> R = matrix_from_euler_pyr(0.0, 0.0, 0.5)          # roll about X
    >>> np.round(quaternion_from_matrix(R), 6).tolist()
    [-0.247404, 0.0, 0.0, 0.968912]
    """
    R = _check_matrices("quaternion_from_matrix", R_sensor_target)
    shape = R.shape[:-2]
    flat = np.ascontiguousarray(R.reshape(-1, 3, 3))
    q = np.empty((flat.shape[0], 4))
    from avgsim.pipeline import _pose_kernels  # numba, on first use

    _pose_kernels.quaternion_eq21(flat, q)
    return q.reshape(*shape, 4)


def matrix_from_quaternion(q):
    """Rotation matrices of eq 21 quaternions (the inverse of :func:`quaternion_from_matrix`).

    Parameters
    ----------
    q : (..., 4) array_like
        ``(q1, q2, q3, q4)`` in eq 21's convention, scalar last; normalised here.

    Returns
    -------
    R_sensor_target : (..., 3, 3) ndarray
        Rotation matrices, target frame to sensor frame.
    """
    q = np.asarray(q, np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"matrix_from_quaternion(): q has shape {q.shape}; expected (..., 4)")
    shape = q.shape[:-1]
    h = q.reshape(-1, 4).copy()
    h[:, :3] *= -1.0
    from scipy.spatial.transform import Rotation  # here: importing the pipeline stays light

    return Rotation.from_quat(h).as_matrix().reshape(*shape, 3, 3)


def matrix_from_euler_pyr(pitch, yaw, roll):
    """``R_sensor_target = Ry(pitch) @ Rz(yaw) @ Rx(roll)`` for angles in radians.

    Parameters
    ----------
    pitch, yaw, roll : array_like, broadcasting
        Euler angles of the target's attitude, radians (docs/conventions.md).

    Returns
    -------
    R_sensor_target : (..., 3, 3) ndarray
        Rotation matrices, target frame to sensor frame; ``...`` is the broadcast shape of
        the angles.
    """
    p, y, r = np.broadcast_arrays(
        np.asarray(pitch, np.float64), np.asarray(yaw, np.float64), np.asarray(roll, np.float64)
    )
    angles = np.stack([p.ravel(), y.ravel(), r.ravel()], axis=-1)
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(EULER_PYR, angles).as_matrix().reshape(*p.shape, 3, 3)


def euler_pyr_from_matrix(R_sensor_target):
    """Pitch, yaw, roll (radians) of rotation matrices: :func:`matrix_from_euler_pyr` inverted.

    Parameters
    ----------
    R_sensor_target : (..., 3, 3) array_like
        Target attitudes (docs/conventions.md).

    Returns
    -------
    pitch, yaw, roll : (...) ndarray
        Radians; ``pitch, roll`` in (-pi, pi], ``yaw`` in [-pi/2, pi/2]. At gimbal lock
        (yaw = +/-90 degrees) roll is 0.
    """
    R = _check_matrices("euler_pyr_from_matrix", R_sensor_target)
    shape = R.shape[:-2]
    # R = Ry(p) Rz(y) Rx(r):  R[1, 0] = sin(y); R[1, 1] = cos(y) cos(r); R[1, 2] = -cos(y) sin(r);
    #                         R[0, 0] = cos(p) cos(y); R[2, 0] = -sin(p) cos(y)
    m = R.reshape(-1, 3, 3)
    yaw = np.arctan2(m[:, 1, 0], np.hypot(m[:, 0, 0], m[:, 2, 0]))
    pitch = np.arctan2(-m[:, 2, 0], m[:, 0, 0])
    roll = np.arctan2(-m[:, 1, 2], m[:, 1, 1])
    # Gimbal lock (cos yaw ~ 0): only pitch + roll (or pitch - roll) is defined; report roll 0.
    lock = np.hypot(m[:, 0, 0], m[:, 2, 0]) < 1e-12
    if np.any(lock):
        # With roll = 0: R[2, 2] = cos(p), R[0, 2] = sin(p)
        pitch = np.where(lock, np.arctan2(m[:, 0, 2], m[:, 2, 2]), pitch)
        roll = np.where(lock, 0.0, roll)
    return pitch.reshape(shape), yaw.reshape(shape), roll.reshape(shape)


def rotation_angle(R_a, R_b):
    """Angle of the rotation between ``R_a`` and ``R_b`` (that of ``R_a @ R_b^T``).

    From ``atan2(|axial|, trace - 1)``, accurate at every angle (the arccos of
    ``(trace - 1) / 2`` loses half the digits near 0 and pi).

    Parameters
    ----------
    R_a, R_b : (..., 3, 3) array_like
        Rotation matrices between the same two frames; leading axes broadcast.

    Returns
    -------
    angle : (...) ndarray
        Radians, in [0, pi].

    Examples
    --------
    >>> R = matrix_from_euler_pyr(0.0, 0.0, 0.3)
    >>> round(float(rotation_angle(R, np.eye(3))), 12)
    0.3
    """
    D = np.asarray(R_a, np.float64) @ np.swapaxes(np.asarray(R_b, np.float64), -1, -2)
    axial = np.stack(
        [D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]],
        axis=-1,
    )
    trace = D[..., 0, 0] + D[..., 1, 1] + D[..., 2, 2]
    return np.arctan2(np.linalg.norm(axial, axis=-1), trace - 1.0)


def invert_pose(R_a_b, t_a):
    """The inverse of a pose: ``p_a = R_a_b @ p_b + t_a`` becomes ``p_b = R_b_a @ p_a + t_b``.

    For example the sensor pose the renderer wants, ``(R_world_sensor, t_world_sensor)``,
    from the flight pipeline's ``(R_sensor_target, t_sensor)`` with the target at the world
    origin.

    Parameters
    ----------
    R_a_b : (..., 3, 3) array_like
        Rotation matrices, frame b to frame a.
    t_a : (..., 3) array_like
        Frame-a vector from the origin of a to the origin of b, metres; leading axes
        broadcast with those of ``R_a_b``.

    Returns
    -------
    R_b_a : (..., 3, 3) ndarray
        Rotation matrices, frame a to frame b (the transpose of ``R_a_b``).
    t_b : (..., 3) ndarray
        Frame-b vector from the origin of b to the origin of a, metres.

    Examples
    --------
    >>> R_sensor_target = matrix_from_euler_pyr(0.1, 0.2, 0.3)
    >>> t_sensor = np.array([30.0, 1.0, -2.0])
    >>> R_target_sensor, t_target = invert_pose(R_sensor_target, t_sensor)
    >>> bool(np.allclose(R_target_sensor @ t_sensor + t_target, 0.0))  # the target origin: 0
    True
    """
    R_b_a = np.swapaxes(np.asarray(R_a_b, np.float64), -1, -2)
    t_b = -np.einsum("...ij,...j->...i", R_b_a, np.asarray(t_a, np.float64))
    return R_b_a, t_b
