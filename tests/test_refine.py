"""refine_pose and pose_crlb: Monte Carlo against the bound, the bound against finite
differences."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avgsim.pipeline import inverse_perspective, load_target, pose_crlb, refine_pose
from avgsim.pipeline.synthetic import random_poses
from helpers import TOL, azel_of

SIGMA = 0.05 / 3643.0  # 0.05 px centroid noise on the default imager, radians


def noisy(ae, sigma, rng):
    """Isotropic angular noise: the azimuth axis is scaled by 1 / cos(El)."""
    scale = np.stack([1.0 / np.cos(ae[..., 1]), np.ones(ae.shape[:-1])], -1)
    return ae + rng.normal(0.0, sigma, ae.shape) * scale


def rotation_error(R, R_true):
    return np.linalg.norm(
        Rotation.from_matrix(R @ np.swapaxes(R_true, -1, -2)).as_rotvec(), axis=-1
    )


@pytest.mark.parametrize("range_m", [20.0, 150.0])
def test_refined_pose_reaches_the_cramer_rao_bound(range_m, rng):
    """Monte Carlo over 1,500 noise draws at one pose. The RMS of a 3-component error over M
    draws has a relative standard deviation of about sqrt(1 / (6 M)) = 1.1%; the tolerance
    is 6% on each side. The flight 3-spot solution is shown to be worse."""
    t = load_target("oe_lrt")
    R, tt = random_poses(1, range_m=(range_m, range_m * 1.0001), seed=int(range_m))
    M = 1500
    ae = noisy(np.repeat(azel_of(R, tt, t.p_target), M, 0), SIGMA, rng)
    sol = inverse_perspective(
        ae[:, [3, 0, 1]],
        t.p_target[[3, 0, 1]],
        range_estimate=np.full(M, range_m),
        check=(ae[:, 2], t.p_target[2]),
    )
    ref = refine_pose(ae, t.p_target, sol.R_sensor_target, sol.t_sensor, sigma=SIGMA)
    bound = pose_crlb(R[0], tt[0], t.p_target, SIGMA)
    assert ref.converged.all() and np.all(ref.n_used == 4)
    rot = np.sqrt(np.mean(rotation_error(ref.R_sensor_target, R) ** 2))
    trans = np.sqrt(np.mean(np.sum((ref.t_sensor - tt) ** 2, axis=-1)))
    assert rot / bound.sigma_rotation == pytest.approx(1.0, abs=TOL["crlb_rms_rel"])
    assert trans / bound.sigma_translation == pytest.approx(1.0, abs=TOL["crlb_rms_rel"])
    # The flight 3-spot solution is worse: it reaches the bound of its own triple, which
    # is above the four-spot bound (in closed form: by 32% at 20 m, 5.4% at 150 m, where
    # the two sampled RMS errors, 1.1% noise each, are only ~3 sigma apart).
    bound3 = pose_crlb(R[0], tt[0], t.p_target[[3, 0, 1]], SIGMA)
    rot3 = np.sqrt(np.mean(rotation_error(sol.R_sensor_target, R) ** 2))
    assert rot3 / bound3.sigma_rotation == pytest.approx(1.0, abs=TOL["crlb_rms_rel"])
    assert bound3.sigma_rotation > bound.sigma_rotation
    # The covariance refine_pose reports is the bound evaluated at its estimate.
    np.testing.assert_allclose(
        np.median(ref.covariance, axis=0),
        bound.covariance,
        rtol=TOL["covariance_at_estimate_rel"],
        atol=TOL["covariance_at_estimate_of_max"] * np.abs(bound.covariance).max(),
    )


def test_crlb_equals_finite_difference_fisher_information():
    """Independent Jacobian: central differences of the projected directions."""
    t = load_target("oe_srt")
    R, tt = random_poses(3, range_m=(2.0, 25.0), seed=21)
    for Rk, tk in zip(R, tt, strict=True):
        p = t.p_target

        def meas(x, Rk=Rk, tk=tk, p=p):
            Rx = Rotation.from_rotvec(x[:3]).as_matrix() @ Rk
            q = p @ Rx.T + tk + x[3:]
            v = q / np.linalg.norm(q, axis=-1, keepdims=True)
            v0 = p @ Rk.T + tk
            v0 /= np.linalg.norm(v0, axis=-1, keepdims=True)
            # Orthonormal axes perpendicular to the true directions (any pair will do).
            a = np.cross(v0, [0.0, 0.0, 1.0])
            a /= np.linalg.norm(a, axis=-1, keepdims=True)
            b = np.cross(v0, a)
            return np.concatenate([np.sum(v * a, -1), np.sum(v * b, -1)])

        h = 1e-7
        J = np.stack([(meas(h * e) - meas(-h * e)) / (2 * h) for e in np.eye(6)], axis=-1)
        cov = np.linalg.inv(J.T @ J) * SIGMA**2
        bound = pose_crlb(Rk, tk, p, SIGMA)
        np.testing.assert_allclose(
            bound.covariance,
            cov,
            rtol=TOL["finite_difference_rel"],
            atol=TOL["finite_difference_of_max"] * np.abs(cov).max(),
        )


def test_refine_from_a_perturbed_start_recovers_exact_pose():
    t = load_target("oe_lrt")
    R, tt = random_poses(20, range_m=(10.0, 250.0), seed=22)
    ae = azel_of(R, tt, t.p_target)
    R0 = Rotation.from_rotvec(np.full((20, 3), 0.01)).as_matrix() @ R
    ref = refine_pose(ae, t.p_target, R0, tt * 1.01)
    assert ref.converged.all()
    np.testing.assert_allclose(ref.R_sensor_target, R, atol=TOL["roundoff_iterative"])
    np.testing.assert_allclose(ref.t_sensor, tt, rtol=TOL["roundoff_iterative"])
    assert np.all(ref.rms_residual < 1e-12)


def test_refine_uses_only_visible_reflectors():
    t = load_target("oe_lrt")
    R, tt = random_poses(3, range_m=(30.0, 60.0), seed=23)
    ae = azel_of(R, tt, t.p_target)
    ae[0, 1] = np.nan  # reflector 2 unseen in problem 0
    visible = np.ones((3, 4), bool)
    visible[2, :2] = False  # only two left in problem 2: cannot refine
    ref = refine_pose(ae, t.p_target, R, tt * 1.001, visible=visible)
    assert ref.n_used.tolist() == [3, 4, 2]
    assert ref.converged.tolist() == [True, True, False]
    np.testing.assert_allclose(ref.t_sensor[:2], tt[:2], rtol=TOL["roundoff_iterative"])
    np.testing.assert_allclose(ref.t_sensor[2], tt[2] * 1.001)  # start kept
    assert np.isnan(ref.covariance[2]).all()


def test_shape_errors():
    t = load_target("oe_lrt")
    with pytest.raises(ValueError, match=r"refine_pose\(\): p_target has shape \(3, 3\)"):
        refine_pose(np.zeros((4, 2)), t.p_target[:3], np.eye(3), np.ones(3))
    with pytest.raises(ValueError, match=r"pose_crlb\(\): p_target has shape \(2, 3\)"):
        pose_crlb(np.eye(3), np.ones(3), t.p_target[:2], 1e-5)
