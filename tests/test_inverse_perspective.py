"""Inverse perspective: closed-form roots vs OpenCV, round trips, root choice, seed 000."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.pipeline import (
    PoseStatus,
    azel_from_v_sensor,
    inverse_perspective,
    load_target,
    predict_azel,
    v_sensor_from_azel,
)
from avgsim.pipeline.p3p import PAIRS, chords, ranges_closed_form, ranges_newton
from avgsim.pipeline.synthetic import random_poses
from helpers import TOL, azel_of, opencv_p3p

# (target, the three reflectors solved with, the check reflector, operating ranges in metres)
# The OE range rules of seed 002: LRT only above 8 m (both searched 8-30 m), SRT below 30 m.
SETUPS = {
    "oe_lrt": ([3, 0, 1], 2, (8.0, 300.0)),
    "oe_srt": ([0, 1, 3], 2, (1.0, 30.0)),
    "dart_lrt": ([0, 1, 2], None, (3.0, 300.0)),
    "dart_srt": ([0, 1, 2], None, (1.0, 30.0)),
}


def problems(name, n, seed, range_m=None):
    trip, check, rng_m = SETUPS[name]
    t = load_target(name)
    R, tt = random_poses(n, range_m=range_m or rng_m, seed=seed)
    ae = azel_of(R, tt, t.p_target)
    chk = None if check is None else (ae[:, check], t.p_target[check])
    return t, R, tt, ae[:, trip], t.p_target[trip], chk


def pose_errors(sol, R, t):
    rot = np.linalg.norm((sol.R_sensor_target - R).reshape(len(R), -1), axis=-1)
    rel = np.linalg.norm(sol.t_sensor - t, axis=-1) / np.linalg.norm(t, axis=-1)
    return rot, rel


@pytest.mark.parametrize("name", sorted(SETUPS))
def test_closed_form_round_trip(name):
    """Exact Az/El of random poses (tilt <= 40 deg, any roll) solve back to 1e-9 relative."""
    _, R, t, ae, p, chk = problems(name, 3000, seed=11, range_m=(1.0, 300.0))
    sol = inverse_perspective(ae, p, method="closed_form", check=chk)
    rot, rel = pose_errors(sol, R, t)
    ok = np.isin(sol.status, (PoseStatus.OK, PoseStatus.AMBIGUOUS))
    assert ok.all()
    if chk is not None:  # with a check reflector the choice is exact at every range
        assert rot.max() < 1e-9 and rel.max() < 1e-9
    else:  # facing rule: exact inside the operating range
        lo = SETUPS[name][2][0]
        inside = np.linalg.norm(t, axis=-1) >= lo
        assert rot[inside].max() < 1e-9 and rel[inside].max() < 1e-9


NEWTON_CASES = [(name, "range") for name in sorted(SETUPS)] + [
    (name, "midpoint")
    for name in ("dart_lrt", "dart_srt")  # seed 000's seed: post targets
]


@pytest.mark.parametrize(("name", "seed"), NEWTON_CASES)
def test_newton_from_25_percent_with_root_choice_returns_the_true_pose(name, seed):
    """Newton from a range estimate within 25% (or seed 000's mid-point seed on the post
    targets), plus root choice (4th reflector or post toward the camera), over each target's
    operating ranges: always the true pose."""
    _, R, t, ae, p, chk = problems(name, 4000, seed=12)
    est = np.linalg.norm(t, axis=-1) * np.random.default_rng(3).uniform(0.75, 1.25, len(t))
    sol = inverse_perspective(ae, p, range_estimate=est, seed=seed, check=chk)
    rot, rel = pose_errors(sol, R, t)
    assert np.all(sol.status == PoseStatus.OK)
    assert rot.max() < 1e-9 and rel.max() < 1e-9
    assert np.all(sol.converged) and np.all(sol.iterations[~sol.fallback] > 0)


def test_closed_form_roots_equal_opencv_ap3p():
    """OpenCV's AP3P (Ke and Roumeliotis 2017) is the oracle for the whole root set."""
    rng = np.random.default_rng(5)
    t = load_target("oe_srt")
    p = t.p_target[[0, 1, 3]]
    R, tt = random_poses(300, range_m=(0.5, 20.0), max_tilt=np.radians(60), seed=6)
    u = v_sensor_from_azel(*np.moveaxis(azel_of(R, tt, p), -1, 0))
    d2 = np.array([np.sum((p[j] - p[i]) ** 2) for i, j in PAIRS])
    Rc, valid = ranges_closed_form(chords(u), d2)
    compared = 0
    for k in rng.permutation(len(R))[:200]:
        ours = Rc[k][valid[k]]
        theirs = []
        for R_cv, t_cv in opencv_p3p(u[k], p):
            ranges = np.linalg.norm(p @ R_cv.T + t_cv, axis=-1)
            if np.all(np.isfinite(ranges)):
                theirs.append(ranges)
        assert len(theirs) == len(ours), (k, ours, theirs)
        for r in theirs:
            assert np.min(np.max(np.abs(ours - r) / r, axis=-1)) < 1e-6
        # not vacuous: the true ranges are among the roots compared
        true = np.linalg.norm(p @ R[k].T + tt[k], axis=-1)
        assert np.min(np.max(np.abs(ours - true) / true, axis=-1)) < 1e-6
        compared += len(theirs)
    # two roots a problem here (measured: each of the 200); a count, not a bound met
    # exactly: a problem near a double root may count one
    assert compared > 1.9 * 200


def test_seed_000_claims_checked_numerically():
    """Seed 000 (Bales 1995) on the isosceles (D, D, L) post target, checked here:

    - "never more than three distinct all positive solutions": false in general. The angle
      triple below gives four distinct positive solutions of the DART LRT's equations
      (confirmed by 5,000 Newton starts). Inside the operating envelope (tilt <= 40 deg, in
      the field of view, 3-300 m) there are always exactly two.
    - "Three solutions occur when theta12 = theta13": not found. With the sensor in the
      target's plane of symmetry (theta12 = theta13 exactly) the envelope gives two
      solutions, both symmetric (R2 = R3).
    - "only one of the solutions has the reflector on the center post pointed toward the
      camera": true in the envelope, for every pose tried.
    """
    t = load_target("dart_lrt")
    p = t.p_target
    d2 = np.array([np.sum((p[j] - p[i]) ** 2) for i, j in PAIRS])

    # Operating envelope: two roots, exactly one with the post toward the camera.
    R, tt = random_poses(5000, range_m=(3.0, 300.0), seed=7)
    u = v_sensor_from_azel(*np.moveaxis(azel_of(R, tt, p), -1, 0))
    Rc, valid = ranges_closed_form(chords(u), d2)
    assert np.all(valid.sum(-1) == 2)
    P = Rc[..., :, None] * u[:, None]
    base = 0.5 * (P[..., 1, :] + P[..., 2, :])
    toward = np.sum((P[..., 0, :] - base) * base, axis=-1) < 0
    assert np.all(np.sum(toward & valid, axis=-1) == 1)

    # Four positive solutions: theta12, theta13, theta23 = 0.295, 0.286, 0.547 rad (a target
    # about a metre away, seen across 31 degrees: outside the envelope).
    w = 2 - 2 * np.cos([0.295, 0.286, 0.547])
    Rc, valid = ranges_closed_form(w, d2)
    assert valid.sum() == 4
    seeds = np.exp(np.random.default_rng(8).normal(0, 1, (5000, 3))) * np.nanmean(Rc)
    Rn, _, conv = ranges_newton(
        np.broadcast_to(w, seeds.shape), d2, seeds, restarts=False, max_iter=200
    )
    brute = np.unique(np.round(Rn[conv], 6), axis=0)
    assert len(brute) == 4
    np.testing.assert_allclose(
        np.sort(Rc[valid], axis=0), np.sort(brute, axis=0), rtol=TOL["newton_roots_rel"]
    )

    # Symmetric views: theta12 = theta13; two symmetric roots, not three.
    rng = np.random.default_rng(9)
    yaw = rng.uniform(-0.6, 0.6, 500)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rs = np.zeros((500, 3, 3))
    Rs[:, 0, 0], Rs[:, 0, 1], Rs[:, 1, 0], Rs[:, 1, 1], Rs[:, 2, 2] = cy, -sy, sy, cy, 1
    r = np.exp(rng.uniform(np.log(3), np.log(300), 500))
    bearing = rng.uniform(-0.1, 0.1, 500)
    sensor_in_target = np.stack([-r * np.cos(bearing), r * np.sin(bearing), 0 * r], -1)
    ts = -np.einsum("nij,nj->ni", Rs, sensor_in_target)
    u = v_sensor_from_azel(*np.moveaxis(azel_of(Rs, ts, p), -1, 0))
    w = chords(u)
    np.testing.assert_allclose(w[:, 0], w[:, 1], rtol=TOL["roundoff_long"])
    Rc, valid = ranges_closed_form(w, d2)
    assert np.all(valid.sum(-1) == 2)
    np.testing.assert_allclose(Rc[valid][:, 1], Rc[valid][:, 2], rtol=TOL["roundoff_amplified"])


def test_fixed_point_converges_only_to_true_roots():
    """Seed 000's alternate method: where it converges, it has found a root of eq 16 (one
    of the closed form's), and on the post targets it converges for about half the poses;
    on the OE-like triangles it rarely converges (docs/inverse-perspective.md)."""
    rates = {}
    for name in ("dart_lrt", "oe_lrt"):
        _, _, _, ae, p, _ = problems(name, 3000, seed=13)
        sol = inverse_perspective(ae, p, method="fixed_point", max_iter=200)
        u = v_sensor_from_azel(ae[..., 0], ae[..., 1])
        d2 = np.array([np.sum((p[j] - p[i]) ** 2) for i, j in PAIRS])
        Rc, _ = ranges_closed_form(chords(u), d2)
        ok = sol.status == PoseStatus.OK
        q = np.einsum("nij,kj->nki", sol.R_sensor_target[ok], p) + sol.t_sensor[ok][:, None]
        ranges = np.linalg.norm(q, axis=-1)
        match = np.nanmin(np.max(np.abs(Rc[ok] - ranges[:, None]) / ranges[:, None], -1), -1)
        assert np.all(match < 1e-8)
        rates[name] = ok.mean()
    assert 0.3 < rates["dart_lrt"] < 0.8
    assert rates["oe_lrt"] < 0.6


def test_spot_tolerance_angle_of_a_perturbed_check_spot():
    t = load_target("oe_lrt")
    R, tt = random_poses(50, range_m=(20, 100), seed=14)
    ae = azel_of(R, tt, t.p_target)
    offset = np.array([3e-5, -4e-5])  # moves only the check spot: eq 26 gives |offset|
    sol = inverse_perspective(
        ae[:, [3, 0, 1]],
        t.p_target[[3, 0, 1]],
        method="closed_form",
        check=(ae[:, 2] + offset, t.p_target[2]),
    )
    np.testing.assert_allclose(sol.tolerance_angle, 5e-5, rtol=TOL["tolerance_angle_rel"])


def test_outputs_follow_eqs_22_and_23():
    t = load_target("oe_srt")
    R, tt = random_poses(20, range_m=(2, 20), seed=15)
    ae = azel_of(R, tt, t.p_target)
    sol = inverse_perspective(
        ae[:, [0, 1, 3]],
        t.p_target[[0, 1, 3]],
        method="closed_form",
        check=(ae[:, 2], t.p_target[2]),
    )
    np.testing.assert_allclose(sol.range, np.linalg.norm(tt, axis=-1), rtol=TOL["roundoff_long"])
    np.testing.assert_allclose(
        sol.azimuth, np.arctan2(tt[:, 1], tt[:, 0]), atol=TOL["roundoff_long"]
    )
    np.testing.assert_allclose(
        sol.elevation, np.arcsin(-tt[:, 2] / sol.range), atol=TOL["roundoff_long"]
    )
    az, el = predict_azel(sol.R_sensor_target, sol.t_sensor, t.p_target[0])
    np.testing.assert_allclose(np.stack([az, el], -1), ae[:, 0], atol=TOL["roundoff_long"])


def test_bad_values_set_a_status_without_raising():
    t = load_target("dart_lrt")
    R, tt = random_poses(6, range_m=(20, 100), seed=16)
    ae = azel_of(R, tt, t.p_target)
    p = t.p_target
    est = np.linalg.norm(tt, axis=-1)
    ae[1, 0, 0] = np.nan  # NaN angle
    ae[2, 1] = ae[2, 0]  # two spots on top of each other
    u = v_sensor_from_azel(ae[3, :, 0], ae[3, :, 1])  # third ray between the first two:
    ae[3, 2] = np.stack(azel_from_v_sensor(u[0] + u[1]))  # coplanar rays, collinear spots
    est[4] = -3.0  # range estimate <= 0
    sol = inverse_perspective(ae, p, range_estimate=est)
    assert sol.status.tolist() == [
        PoseStatus.OK,
        PoseStatus.BAD_INPUT,
        PoseStatus.DEGENERATE,
        PoseStatus.DEGENERATE,
        PoseStatus.BAD_INPUT,
        PoseStatus.OK,
    ]
    assert np.all(np.isnan(sol.t_sensor[1:5])) and not sol.converged[1:5].any()
    np.testing.assert_allclose(sol.t_sensor[[0, 5]], tt[[0, 5]], rtol=TOL["roundoff_amplified"])


def test_boundary_errors():
    ae = np.zeros((3, 2))
    p = load_target("dart_lrt").p_target
    with pytest.raises(ValueError, match=r"inverse_perspective\(\): method is 'gauss'"):
        inverse_perspective(ae, p, method="gauss")
    with pytest.raises(ValueError, match="needs range_estimate"):
        inverse_perspective(ae, p)
    with pytest.raises(ValueError, match=r"az_el has shape \(4, 2\); expected \(\.\.\., 3, 2\)"):
        inverse_perspective(np.zeros((4, 2)), p, range_estimate=10.0)
    with pytest.raises(ValueError, match=r"p_target has shape \(3, 2\)"):
        inverse_perspective(ae, np.zeros((3, 2)), range_estimate=10.0)


@given(st.lists(st.integers(1, 3), min_size=0, max_size=3), st.integers(0, 2**31))
def test_batches_broadcast_and_equal_single_solves(shape, seed):
    shape = tuple(shape)
    n = int(np.prod(shape))
    t = load_target("oe_lrt")
    R, tt = random_poses(n, range_m=(10, 200), seed=seed)
    ae = azel_of(R, tt, t.p_target).reshape(shape + (4, 2))
    est = np.linalg.norm(tt, axis=-1).reshape(shape)
    sol = inverse_perspective(
        ae[..., [3, 0, 1], :],
        t.p_target[[3, 0, 1]],
        range_estimate=est,
        check=(ae[..., 2, :], t.p_target[2]),
    )
    assert sol.R_sensor_target.shape == shape + (3, 3)
    assert sol.quaternion.shape == shape + (4,) and sol.status.shape == shape
    flat = ae.reshape(-1, 4, 2)
    for k in range(n):
        one = inverse_perspective(
            flat[k, [3, 0, 1]],
            t.p_target[[3, 0, 1]],
            range_estimate=est.reshape(-1)[k],
            check=(flat[k, 2], t.p_target[2]),
        )
        np.testing.assert_allclose(
            one.t_sensor, sol.t_sensor.reshape(-1, 3)[k], rtol=TOL["roundoff_long"]
        )
