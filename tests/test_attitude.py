"""Quaternion (eq 21) and Euler PYR conversions against scipy.spatial.transform."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avgsim.pipeline import (
    euler_pyr_from_matrix,
    matrix_from_euler_pyr,
    matrix_from_quaternion,
    quaternion_from_matrix,
)
from helpers import TOL


def eq21_as_printed(T):
    """Seed 002 eq 21, literally."""
    return np.array(
        [
            (T[1, 2] - T[2, 1])
            * np.sqrt(1 + T[0, 0] - T[1, 1] - T[2, 2])
            / (2 * abs(T[1, 2] - T[2, 1])),
            (T[2, 0] - T[0, 2])
            * np.sqrt(1 - T[0, 0] + T[1, 1] - T[2, 2])
            / (2 * abs(T[2, 0] - T[0, 2])),
            (T[0, 1] - T[1, 0])
            * np.sqrt(1 - T[0, 0] - T[1, 1] + T[2, 2])
            / (2 * abs(T[0, 1] - T[1, 0])),
            0.5 * np.sqrt(1 + T[0, 0] + T[1, 1] + T[2, 2]),
        ]
    )


def test_quaternion_matches_eq21_and_scipy_conjugate(rng):
    R = Rotation.random(500, random_state=1).as_matrix()
    q = quaternion_from_matrix(R)
    assert np.all(q[:, 3] >= 0)
    for Ri, qi in zip(R[:50], q[:50], strict=True):
        np.testing.assert_allclose(qi, eq21_as_printed(Ri), atol=TOL["roundoff_long"])
    # Eq 21's quaternion is the conjugate of scipy's (Hamilton) quaternion of T.
    h = Rotation.from_matrix(R).as_quat()
    h = h * np.where(h[:, 3:] < 0, -1, 1)
    np.testing.assert_allclose(q, h * [-1, -1, -1, 1], atol=TOL["roundoff_long"])
    np.testing.assert_allclose(matrix_from_quaternion(q), R, atol=TOL["roundoff_long"])


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [0.3, -0.2, 0.9]])
@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.5, np.pi - 1e-9, np.pi])
def test_quaternion_is_robust_where_eq21_divides_by_zero(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    R = Rotation.from_rotvec(axis * angle).as_matrix()
    q = quaternion_from_matrix(R)
    assert np.all(np.isfinite(q)) and np.linalg.norm(q) == pytest.approx(1.0, abs=TOL["roundoff"])
    np.testing.assert_allclose(matrix_from_quaternion(q), R, atol=TOL["roundoff_chain"])
    # The angle is recovered to full precision, 180 degrees included (a rotation vector
    # would lose ~1e-5 rad there).
    assert 2 * np.arctan2(np.linalg.norm(q[:3]), q[3]) == pytest.approx(angle, abs=TOL["roundoff"])


def test_euler_pyr_is_y_then_z_then_x_intrinsic(rng):
    angles = rng.uniform(
        [-np.pi, -np.pi / 2 + 1e-3, -np.pi], [np.pi, np.pi / 2 - 1e-3, np.pi], (300, 3)
    )
    R = matrix_from_euler_pyr(*angles.T)
    np.testing.assert_allclose(
        R, Rotation.from_euler("YZX", angles).as_matrix(), atol=TOL["roundoff_chain"]
    )
    Ry = Rotation.from_euler("y", angles[:, :1]).as_matrix()
    Rz = Rotation.from_euler("z", angles[:, 1:2]).as_matrix()
    Rx = Rotation.from_euler("x", angles[:, 2:]).as_matrix()
    np.testing.assert_allclose(R, Ry @ Rz @ Rx, atol=TOL["roundoff_chain"])
    back = np.stack(euler_pyr_from_matrix(R), -1)
    np.testing.assert_allclose(back, angles, atol=TOL["roundoff_amplified"])
    np.testing.assert_allclose(
        back, Rotation.from_matrix(R).as_euler("YZX"), atol=TOL["roundoff_amplified"]
    )


@pytest.mark.parametrize("yaw", [np.pi / 2, -np.pi / 2])
def test_euler_gimbal_lock_reconstructs_the_matrix(yaw):
    R = matrix_from_euler_pyr(0.4, yaw, -0.3)
    p, y, r = euler_pyr_from_matrix(R)
    assert y == pytest.approx(yaw, abs=TOL["roundoff_amplified"]) and r == 0.0
    np.testing.assert_allclose(matrix_from_euler_pyr(p, y, r), R, atol=TOL["roundoff_long"])


def test_shape_errors():
    with pytest.raises(ValueError, match=r"quaternion_from_matrix\(\): R has shape \(3, 2\)"):
        quaternion_from_matrix(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"expected \(\.\.\., 4\)"):
        matrix_from_quaternion(np.zeros(3))


def test_rotation_angle_against_scipy_at_every_scale(rng):
    from avgsim.pipeline.attitude import rotation_angle

    for scale in (1e-9, 1e-4, 0.3, 3.0, np.pi - 1e-7):
        axes = rng.normal(size=(50, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        angles = rng.uniform(0.5, 1.0, 50) * scale
        D = Rotation.from_rotvec(axes * angles[:, None])
        R_b = Rotation.random(50, random_state=1)
        got = rotation_angle((D * R_b).as_matrix(), R_b.as_matrix())
        np.testing.assert_allclose(
            got, angles, rtol=TOL["rotation_angle_rel"], atol=TOL["roundoff"]
        )
    # symmetric, and broadcasting a single matrix against a batch
    Ra, Rb = Rotation.random(2, random_state=3).as_matrix()
    assert rotation_angle(Ra, Rb) == pytest.approx(rotation_angle(Rb, Ra), abs=TOL["roundoff"])
    assert rotation_angle(Ra, np.stack([Rb, Ra])).shape == (2,)


def test_invert_pose_maps_points_back(rng):
    from avgsim.pipeline.attitude import invert_pose

    R_ab = Rotation.random(7, random_state=2).as_matrix()
    t_a = rng.normal(size=(7, 3)) * 20
    p_b = rng.normal(size=(7, 3))
    p_a = np.einsum("kij,kj->ki", R_ab, p_b) + t_a
    R_ba, t_b = invert_pose(R_ab, t_a)
    np.testing.assert_allclose(
        np.einsum("kij,kj->ki", R_ba, p_a) + t_b, p_b, atol=TOL["roundoff_long"]
    )
    R2, t2 = invert_pose(R_ba, t_b)
    np.testing.assert_allclose(R2, R_ab, atol=TOL["roundoff"])
    np.testing.assert_allclose(t2, t_a, atol=TOL["roundoff_long"])
