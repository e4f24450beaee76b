"""The per-cycle Cramer-Rao bound: each spot's centroid noise from the frames' own photon,
dark and read noise and their render noise, the pose bound with a noise per reflector, and
the flight solution's own error at the pair's motion (docs/approach.md, "The Cramer-Rao
columns")."""

import dataclasses
import math

import numpy as np
import pytest

from avgsim.calibration.approach import crlb_row, ideal_pair_error, pair_sigma, run_approach
from avgsim.optics.imager import ImagerModel
from avgsim.pipeline import group_spots, line_segments, load_target
from avgsim.pipeline.pose import pose_crlb
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.spots import centroid_scatter
from avgsim.pipeline.synthetic import SpotFrameSource, gaussian_spots, random_poses
from avgsim.sim import approach
from helpers import TOL, drawn_spot_centroid_error, posed, spot_iload

IL = spot_iload()


def test_window_read_outs_are_the_imagers_read_out_there():
    """300 window read-outs against 300 full read-outs of the same mean electrons: the same
    per-pixel mean (fixed patterns included: a hot pixel is put in the window) within 4
    standard errors and the same variance within 20% per pixel, and the window of a seeded
    draw is reproducible."""
    imager = ImagerModel(rows=32, cols=40, hot_pixel_fraction=0.02, pattern_seed=3)
    e = gaussian_spots((32, 40), [21.4], [14.2], sigma=1.6, total=[60000.0]).astype(np.float32)
    box = (15, 8, 28, 21)
    win = (slice(8, 22), slice(15, 29))
    assert imager.patterns()[2][win].any()  # a hot pixel in the window
    full = np.array([imager.read_out(e, 5e-3, [1, k])[win] for k in range(300)], float)
    draws = imager.read_out_window(e[win], 5e-3, [[2, k] for k in range(300)], box).astype(float)
    se = np.sqrt((full.var(0) + draws.var(0)) / 300) + 1e-9
    assert np.all(np.abs(full.mean(0) - draws.mean(0)) < 4 * se + 0.05)
    bright = full.var(0) > 0.5
    np.testing.assert_allclose(
        draws.var(0)[bright], full.var(0)[bright], rtol=TOL["window_variance_rel"]
    )
    again = imager.read_out_window(e[win], 5e-3, [[2, 7]], box)[0]
    np.testing.assert_array_equal(again, draws[7])
    with pytest.raises(ValueError, match=r"read_out_window\(\): box \(30, 8, 45, 21\) is not"):
        imager.read_out_window(e[:14, :16], 5e-3, [[0]], (30, 8, 45, 21))
    with pytest.raises(ValueError, match=r"read_out_window\(\): signal has shape \(3, 3\)"):
        imager.read_out_window(e[:3, :3], 5e-3, [[0]], box)


@pytest.mark.parametrize("threshold", [2, 25], ids=["low threshold", "through the wings"])
def test_centroid_scatter_is_the_spread_of_the_pipelines_centroid(threshold):
    """On the same draws, centroid_scatter's spread is that of the flight pipeline's own
    centroids (line_segments, group_spots: a second implementation of eqs 1-2 and the
    grouping), to round-off; a second spot in the window is not the brightest and is left
    out."""
    imager = ImagerModel(rows=24, cols=24)
    e = gaussian_spots((24, 24), [11.3, 3.0], [12.6, 3.0], sigma=1.4, total=[60000.0, 9000.0])
    e = e.astype(np.float32)
    box = (0, 0, 23, 23)
    fg = imager.read_out_window(e, 1e-3, [[k, 0] for k in range(200)], box)
    bg = imager.read_out_window(np.zeros_like(e), 1e-3, [[k, 1] for k in range(200)], box)
    sigma, found = centroid_scatter(fg, bg, threshold)
    c = []
    for f, b in zip(fg, bg, strict=True):
        spots = group_spots(line_segments(f, b, threshold))
        best = spots[np.argmax(spots["sum_i"])]
        c.append((best["x_centroid"], best["y_centroid"]))
    assert found == 200
    np.testing.assert_allclose(
        sigma, np.std(np.array(c), axis=0, ddof=1), rtol=TOL["roundoff_amplified"]
    )


def test_centroid_scatter_of_the_fixed_width_fit_is_the_fits_own_spread():
    """With a width, the spread is that of gaussian_centroids held at it, started at each
    draw's eqs 1-2 centroid of the pipeline (group_spots: a second path to the starts), to
    round-off, and not eqs 1-2's."""
    from avgsim.pipeline.centroid import gaussian_centroids

    imager = ImagerModel(rows=16, cols=16)
    e = gaussian_spots((16, 16), [7.3], [8.6], sigma=0.35, total=[9000.0]).astype(np.float32)
    box = (0, 0, 15, 15)
    fg = imager.read_out_window(e, 1e-3, [[k, 0] for k in range(120)], box)
    bg = imager.read_out_window(np.zeros_like(e), 1e-3, [[k, 1] for k in range(120)], box)
    sigma, found = centroid_scatter(fg, bg, 25, width=0.35)
    fits = []
    for f, b in zip(fg, bg, strict=True):
        spots = group_spots(line_segments(f, b, 25))
        best = spots[np.argmax(spots["sum_i"])]
        xy, _ = gaussian_centroids(f, b, [[best["x_centroid"], best["y_centroid"]]], width=0.35)
        fits.append(xy[0])
    assert found == 120
    np.testing.assert_allclose(
        sigma, np.std(np.array(fits), axis=0, ddof=1), rtol=TOL["roundoff_amplified"]
    )
    assert not np.allclose(sigma, centroid_scatter(fg, bg, 25)[0], rtol=1e-3)


def test_centroid_scatter_without_a_spot_and_bad_input():
    dark = np.zeros((5, 6, 6), np.uint8)
    sigma, found = centroid_scatter(dark, dark, 3)
    assert np.isnan(sigma).all() and found == 0
    with pytest.raises(ValueError, match=r"centroid_scatter\(\): fg \(5, 6, 6\) and bg \(6, 6\)"):
        centroid_scatter(dark, dark[0], 3)


def test_pose_crlb_with_a_noise_per_reflector():
    """Against the Fisher information summed by hand (each reflector's Jacobian rows over
    its variance), the one-sigma bound when every reflector has the same noise, and an
    infinite noise that is a reflector unseen."""
    t = load_target("oe_lrt")
    R, tt = random_poses(4, range_m=(10.0, 80.0), seed=31)
    sigma = np.array([2e-6, 5e-6, 1e-5, 3e-6])
    per = pose_crlb(R, tt, t.p_target, sigma, per_reflector=True)
    one = pose_crlb(R, tt, t.p_target, 4e-6)
    same = pose_crlb(R, tt, t.p_target, np.full(4, 4e-6), per_reflector=True)
    np.testing.assert_allclose(same.covariance, one.covariance, rtol=TOL["roundoff_amplified"])
    # each reflector's information J_k^T J_k (unit noise), as what leaving it out removes
    # (tests/test_refine.py checks J by finite differences); weighted by hand
    everyone = np.linalg.inv(pose_crlb(R, tt, t.p_target, 1.0).covariance)
    info = np.zeros((4, 6, 6))
    for k in range(4):
        rest = pose_crlb(R, tt, t.p_target, 1.0, visible=np.arange(4) != k)
        info += (everyone - np.linalg.inv(rest.covariance)) / sigma[k] ** 2
    np.testing.assert_allclose(
        per.covariance, np.linalg.inv(info), rtol=TOL["information_difference_rel"]
    )
    unseen = pose_crlb(R, tt, t.p_target, [2e-6, np.inf, 1e-5, 3e-6], per_reflector=True)
    masked = pose_crlb(
        R, tt, t.p_target, [2e-6, 1.0, 1e-5, 3e-6], per_reflector=True, visible=[1, 0, 1, 1]
    )
    np.testing.assert_allclose(unseen.covariance, masked.covariance, rtol=TOL["roundoff_amplified"])
    with pytest.raises(ValueError, match=r"pose_crlb\(\): sigma_angle has shape \(3,\)"):
        pose_crlb(R, tt, t.p_target, sigma[:3], per_reflector=True)


def test_a_pose_the_reflectors_cannot_inform_is_unbounded_not_an_error():
    """Two reflectors seen of three (visible), or all the information on two: the Fisher
    matrix is singular (the rotation about their line is free), and the bound is infinite
    for that batch element while the others keep theirs."""
    t = load_target("oe_lrt")
    R, tt = random_poses(3, range_m=(20.0, 300.0), seed=5)
    seen = np.array([[1, 1, 1, 1], [1, 1, 0, 0], [1, 0, 1, 1]], bool)
    b = pose_crlb(R, tt, t.p_target, 3e-6, visible=seen)
    alone = pose_crlb(R[[0, 2]], tt[[0, 2]], t.p_target, 3e-6, visible=seen[[0, 2]])
    assert not np.isfinite(b.sigma_rotation[1]) and not np.isfinite(b.sigma_translation[1])
    np.testing.assert_allclose(b.covariance[[0, 2]], alone.covariance, rtol=1e-12)
    assert np.all(np.isfinite(b.sigma_range[[0, 2]]))
    # crlb_row where the only triple seen lies on a line (the LRT's pole moved between two
    # others): an attitude the reflectors do not inform, a bearing bound that is a number
    # (not NaN), and the pose judged by its range alone, without a warning
    from avgsim.calibration.tasks import pose_correct

    il = spot_iload()
    p = il.lrt.p_target
    line = dataclasses.replace(il.lrt, p_target=np.stack([p[0], p[1], p[2], 0.5 * (p[0] + p[1])]))
    flat = dataclasses.replace(il, lrt=line)
    row = crlb_row(flat, "lrt", R[0], tt[0], [1e-3, 1e-3, np.nan, 1e-3], exposures=1, bearing=True)
    assert row["attitude_crlb_deg"] > 100.0 and not np.isnan(row["bearing_crlb_deg"])
    row |= {"bearing_error_deg": 0.01}
    assert pose_correct(0.01, 30.0, row, 0.016) and not pose_correct(0.2, 1.0, row, 0.016)


def test_crlb_row_takes_the_triples_it_sees():
    """A reflector without a spot (NaN) leaves the triples without it; none seen whole: NaN.
    A noise one reflector has twice over tightens nothing it is not in."""
    R, tt = random_poses(1, range_m=(20.0, 40.0), seed=32)
    full = crlb_row(IL, "lrt", R[0], tt[0], [0.01, 0.01, 0.01, 0.01])
    fixed = crlb_row(IL, "lrt", R[0], tt[0], 0.01)
    assert full == pytest.approx(fixed, rel=TOL["roundoff_long"])
    # 4-1-2, 4-1-3, 4-2-3 (indices 3-0-1, 3-0-2, 3-1-2): without reflector 2, only 3-0-1
    one = crlb_row(IL, "lrt", R[0], tt[0], [0.01, 0.01, np.nan, 0.01])
    alone = pose_crlb(R[0], tt[0], IL.lrt.p_target[[3, 0, 1]], 0.01 / IL.imager.fl / math.sqrt(2))
    assert one["range_crlb_m"] == pytest.approx(
        float(alone.sigma_range), rel=TOL["roundoff_amplified"]
    )
    # the best of three triples is at most that one triple's; here 3-0-1 is the best, so the
    # two are equal in exact arithmetic (measured: to the last bit) and compare up to rounding
    assert one["range_crlb_m"] >= full["range_crlb_m"] * (1 - 1e-12)
    gone = crlb_row(IL, "lrt", R[0], tt[0], [np.nan, 0.01, np.nan, 0.01])
    assert math.isnan(gone["range_crlb_m"]) and math.isnan(gone["attitude_crlb_deg"])


@pytest.mark.parametrize("role", ["srt", "lrt"])
def test_ideal_pair_error_is_the_harmonic_mean_of_a_closing_pair(role):
    """On an exponential approach r = r0 exp(-k t), the pair average of two exposures dt
    apart measures the harmonic mean of their ranges (angles between reflectors go as
    1 / range), the truth at the mid epoch is their geometric mean: the relative error is
    1 / cosh(k dt / 2) - 1, about -(k dt)^2 / 8, the same at every range (to 5% at 5 m and
    beyond: the reflectors' depths along the line of sight make the angles go as
    1 / (range + depth), not quite 1 / range)."""
    dt = 0.1
    start, end = (20.0, 5.0) if role == "srt" else (110.0, 12.0)
    tr = approach(start, end, 6.0, tilt_amplitude=0.0, roll_amplitude=0.0, seed=3)
    for t0 in np.linspace(tr.start + 0.5, tr.end - 0.5, 4):
        r1, r2 = tr.range(t0), tr.range(t0 + dt)
        rate = math.log(r1 / r2) / dt
        R, t = tr(t0 + dt / 2)
        out = ideal_pair_error(IL, role, [tr(t0), tr(t0 + dt)], R, t)
        expected = (1.0 / math.cosh(rate * dt / 2) - 1.0) * np.linalg.norm(t)
        assert out["range_ideal_error_m"] == pytest.approx(expected, rel=TOL["harmonic_pair_rel"])
        assert out["attitude_ideal_error_deg"] < 0.01


@pytest.mark.slow
def test_the_approach_table_carries_the_bound_of_each_cycle():
    """On drawn spots (SpotFrameSource: 1 DN Gaussian noise per frame, no render noise) the
    per-cycle centroid noise agrees with the delta method over the spots' sub-pixel
    positions (helpers.drawn_spot_centroid_error, truncated-normal moments of the expected
    spot: a second computation) within 20%; the render column is 0; a fixed noise asked for
    is the one in the table; the ideal-spot error is the harmonic-mean shortfall."""
    tr = approach(60.0, 20.0, 3.0, seed=5)
    rows = run_approach(tr, posed(SpotFrameSource(IL, seed=5), tr), Sensor(IL)).rows
    tracked = [r for r in rows if r["target"]]
    assert len(tracked) > 8
    sigma = np.array([r["centroid_sigma_px"] for r in tracked])
    expected = []
    for r in tracked:
        threshold = IL.settings(r["range_true_m"]).threshold_dn
        expected.append(drawn_spot_centroid_error(threshold)[0])
    assert np.sqrt(np.mean(sigma**2)) == pytest.approx(
        np.sqrt(np.mean(np.square(expected))), rel=TOL["drawn_centroid_noise_rel"]
    )
    assert all(r["render_sigma_px"] == 0.0 for r in tracked)
    for i, r in enumerate(rows):
        if r["target"]:
            r1, r2 = tr.range(rows[i - 1]["time_s"]), tr.range(r["time_s"])
            harmonic = 2.0 / (1.0 / r1 + 1.0 / r2)
            assert r["range_true_m"] + r["range_ideal_error_m"] == pytest.approx(
                harmonic, abs=TOL["harmonic_range_m"]
            )
    fixed = run_approach(
        tr, posed(SpotFrameSource(IL, seed=5), tr), Sensor(IL), centroid_sigma_px=0.03
    )
    assert {r["centroid_sigma_px"] for r in fixed.rows} == {0.03}
    assert all(math.isnan(r["render_sigma_px"]) for r in fixed.rows)


def test_pair_sigma_follows_the_pair_average():
    """Track averages a reflector's two cycles (a NaN in one takes the other's): the noise
    of a mean of two, the one cycle's where only one saw it, NaN where neither did; against
    the spread of pair_average on random draws."""
    from avgsim.pipeline.track import pair_average

    s1 = np.array([0.01, 0.02, np.nan, np.nan])
    s2 = np.array([0.03, np.nan, 0.04, np.nan])
    out = pair_sigma(s1, s2)
    np.testing.assert_allclose(out[:3], [np.hypot(0.01, 0.03) / 2, 0.02, 0.04])
    assert np.isnan(out[3])
    rng = np.random.default_rng(2)
    a = rng.normal(0, 1, (20000, 4, 2)) * np.nan_to_num(s1, nan=1.0)[None, :, None]
    b = rng.normal(0, 1, (20000, 4, 2)) * np.nan_to_num(s2, nan=1.0)[None, :, None]
    a[:, 2:], b[:, 1], b[:, 3] = np.nan, np.nan, np.nan
    avg = np.array([pair_average((x, y)) for x, y in zip(a[:4000], b[:4000], strict=True)])
    np.testing.assert_allclose(
        np.std(avg[:, :3, 0], axis=0), out[:3], rtol=TOL["pair_sigma_mc_rel"]
    )


def test_crlb_row_with_noiseless_spots_and_a_wrong_noise():
    R, tt = random_poses(1, range_m=(20.0, 40.0), seed=33)
    zero = crlb_row(IL, "lrt", R[0], tt[0], 0.0)
    assert zero["range_crlb_m"] < 1e-8 and zero["attitude_crlb_deg"] < 1e-7  # floored, 1e-9 px
    with pytest.raises(ValueError, match=r"crlb_row\(\): centroid_sigma_px is .*one per"):
        crlb_row(IL, "lrt", R[0], tt[0], [0.01, 0.01])
    with pytest.raises(ValueError, match=r"pose_crlb\(\): sigma_angle has values <= 0"):
        pose_crlb(R[0], tt[0], IL.lrt.p_target, 0.0)


@pytest.mark.parametrize("range_m", [80.0])
def test_the_lrt_bound_at_long_range_is_what_the_flight_solve_attains(rng, range_m):
    """The attitude bound at 60-100 m (80 m here; 60 and 100 m measured alike, within 3%),
    where the demo's errors were 2-6 times it, checked
    against a Monte Carlo of the flight solution: 1,000 pairs of the LRT's apparent points
    with 0.007 px of noise per axis and exposure, solved as Track solves them
    (``track.solve_target``: the triple with the best check, the apparent-point passes).
    RMS range and attitude errors equal ``crlb_row`` within 10% (the RMS of 1,000 draws has
    about 2% of sampling error): the bound is right, and what exceeds it on rendered
    frames is in the centroids."""
    from avgsim.pipeline.attitude import matrix_from_euler_pyr, rotation_angle
    from avgsim.pipeline.iload import default_iload
    from avgsim.pipeline.pose import predict_azel
    from avgsim.pipeline.track import solve_target

    il = default_iload()
    R = matrix_from_euler_pyr(*np.radians([2.8, -1.5, -6.2]))  # the demo's LRT attitude
    t = np.array([range_m, 0.3, -0.2])
    ae0 = np.stack(predict_azel(R, t, il.lrt.apparent_points(R, t)), -1)
    bound = crlb_row(il, "lrt", R, t, 0.007)
    sigma = 0.007 / math.sqrt(2.0) / il.imager.fl  # the pair's mean
    range_err, angle = [], []
    for _ in range(1000):
        sol = solve_target(il, "lrt", ae0 + rng.normal(0.0, sigma, ae0.shape), range_m)
        range_err.append(sol.range - np.linalg.norm(t))
        angle.append(math.degrees(rotation_angle(sol.R_sensor_target, R)))
    rms = lambda v: math.sqrt(np.mean(np.square(v)))  # noqa: E731
    assert rms(range_err) == pytest.approx(bound["range_crlb_m"], rel=0.1)
    assert rms(angle) == pytest.approx(bound["attitude_crlb_deg"], rel=0.1)
