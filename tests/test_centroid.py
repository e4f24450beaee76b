"""Spot centroids (eqs 1-2) and the Spot Cluster Centroid (eqs 6-12)."""

import numpy as np
import pytest

from avgsim.pipeline import SPOT_DTYPE, cluster_centroid, group_spots, line_segments
from avgsim.pipeline.synthetic import gaussian_spots, synthetic_frame_pair
from helpers import TOL, difference


def test_gaussian_spot_centroid_is_unbiased_at_high_snr(rng):
    """Mean centroid error of a pixel-integrated Gaussian (sigma 1.5 px, peak ~200 DN).

    Statistical: 150 noise draws (1 DN RMS per frame) per sub-pixel offset; the standard
    error of each mean is ~1e-3 px, so a 0.01 px bias would be seen. Without noise the 8-bit
    rounding and the threshold's truncation give a deterministic bias of ~0.014 px: noise
    dithers it away, as it does in flight.
    """
    sigma, total, threshold = 1.5, 2800.0, 3
    worst = 0.0
    for fx in (0.0, 0.25, 0.5, 0.8):
        for fy in (0.1, 0.4, 0.65, 0.9):
            cx, cy = 20 + fx, 21 + fy
            signal = gaussian_spots((42, 42), [cx], [cy], sigma=sigma, total=total)
            err = []
            for _ in range(150):
                fg, bg = synthetic_frame_pair(signal, offset=10.0, noise_dn=1.0, seed=rng)
                spots = group_spots(line_segments(fg, bg, threshold))
                err.append((spots[0]["x_centroid"] - cx, spots[0]["y_centroid"] - cy))
            err = np.asarray(err)
            sem = err.std(axis=0, ddof=1) / np.sqrt(len(err))
            assert np.all(sem < 2e-3), sem
            worst = max(worst, float(np.abs(err.mean(axis=0)).max()))
    assert worst < TOL["centroid_bias_px"], worst


def test_centroids_match_direct_weighted_mean(rng):
    # Eqs 1-2 over each spot's pixels, computed directly from the difference image.
    fg = np.zeros((30, 30), np.uint8)
    fg[3:6, 4:9] = rng.integers(1, 255, (3, 5))
    fg[20:27, 15:18] = rng.integers(1, 255, (7, 3))
    bg = np.zeros_like(fg)
    spots = group_spots(line_segments(fg, bg, 0))
    d = difference(fg, bg).astype(float)
    yy, xx = np.indices(d.shape)
    for s, box in zip(
        spots, [(slice(20, 27), slice(15, 18)), (slice(3, 6), slice(4, 9))], strict=True
    ):
        w = d[box]
        assert s["x_centroid"] == pytest.approx(
            (w * xx[box]).sum() / w.sum(), abs=TOL["roundoff_long"]
        )
        assert s["y_centroid"] == pytest.approx(
            (w * yy[box]).sum() / w.sum(), abs=TOL["roundoff_long"]
        )


def test_cluster_centroid_equals_direct_computation_over_all_lit_pixels(rng):
    signal = gaussian_spots(
        (200, 200), rng.uniform(10, 190, 12), rng.uniform(10, 190, 12), sigma=1.3, total=1500.0
    )
    fg, bg = synthetic_frame_pair(signal, offset=5.0, noise_dn=1.0, seed=rng)
    threshold = 6
    c = cluster_centroid(group_spots(line_segments(fg, bg, threshold)))
    d = difference(fg, bg)
    lit = d > threshold
    yy, xx = np.indices(d.shape)
    assert c.n_pixels == lit.sum()  # eq 6
    assert c.sum_i == d[lit].sum()  # eq 7
    assert c.mean_intensity == pytest.approx(d[lit].mean(), rel=TOL["roundoff_long"])  # eq 8
    assert c.sum_xi == (d * xx)[lit].sum()  # eq 9
    assert c.sum_yi == (d * yy)[lit].sum()  # eq 10
    # eqs 11 and 12
    x_centroid, y_centroid = (d * xx)[lit].sum() / d[lit].sum(), (d * yy)[lit].sum() / d[lit].sum()
    assert c.x_centroid == pytest.approx(x_centroid, rel=TOL["roundoff_long"])
    assert c.y_centroid == pytest.approx(y_centroid, rel=TOL["roundoff_long"])


def test_cluster_centroid_of_no_spots_is_nan_not_an_error():
    c = cluster_centroid(np.zeros(0, SPOT_DTYPE))
    assert (c.n_pixels, c.sum_i, c.sum_xi, c.sum_yi) == (0, 0, 0, 0)
    assert np.isnan(c.mean_intensity) and np.isnan(c.x_centroid) and np.isnan(c.y_centroid)


def test_cluster_centroid_rejects_non_spot_input():
    with pytest.raises(TypeError, match=r"cluster_centroid\(\): spots is list"):
        cluster_centroid([1, 2])
    with pytest.raises(ValueError, match="lacks fields"):
        cluster_centroid(np.zeros(2, [("n_pixels", "i8")]))


def test_gaussian_spots_integrates_exactly():
    # The pixel integrals of a Gaussian well inside the frame sum to its total and its first
    # moment is its centre (error-function identities, independent of the pipeline).
    img = gaussian_spots((64, 64), [30.37], [22.81], sigma=2.0, total=1.0)
    yy, xx = np.indices(img.shape)
    assert img.sum() == pytest.approx(1.0, abs=TOL["roundoff_long"])
    assert (img * xx).sum() == pytest.approx(30.37, abs=TOL["roundoff_iterative"])
    assert (img * yy).sum() == pytest.approx(22.81, abs=TOL["roundoff_iterative"])


def test_synthetic_frames_are_seeded():
    signal = gaussian_spots((32, 32), [10.0], [12.0], sigma=1.0, total=500.0)
    a = synthetic_frame_pair(signal, noise_dn=2.0, seed=7)
    b = synthetic_frame_pair(signal, noise_dn=2.0, seed=7)
    c = synthetic_frame_pair(signal, noise_dn=2.0, seed=8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


# -- the centroid bias correction (pipeline.centroid) ------------------------------------------


def test_centroid_correction_is_its_fourier_model(rng):
    from avgsim.pipeline import CentroidCorrection

    cx = [[0.02, 0.04, -0.01, 0.005, 0.0], [-0.01, 0.02, 0.0, 0.0, 0.003]]
    cy = [[0.0, -0.03, 0.0, 0.0, 0.0], [0.01, -0.01, 0.002, 0.0, 0.0]]
    c = CentroidCorrection([20.0, 80.0], cx, cy)
    x, y = rng.uniform(0, 1023, (2, 500))
    r = 35.0  # a quarter of the way from 20 to 80 m: the coefficients interpolate linearly
    kx = 0.75 * np.array(cx[0]) + 0.25 * np.array(cx[1])
    ky = 0.75 * np.array(cy[0]) + 0.25 * np.array(cy[1])
    px, py = x - np.round(x), y - np.round(y)  # pixel centres at integers

    def series(k, p):
        w = 2 * np.pi * p
        return (
            k[0] + k[1] * np.sin(w) + k[2] * np.cos(w) + k[3] * np.sin(2 * w) + k[4] * np.cos(2 * w)
        )

    xc, yc = c.apply(x, y, r)
    np.testing.assert_allclose(x - xc, series(kx, px), atol=TOL["roundoff"])
    np.testing.assert_allclose(y - yc, series(ky, py), atol=TOL["roundoff"])
    # clamped beyond the rows, as the OCT is; one row is a constant model
    np.testing.assert_allclose(c.bias(x, y, 5.0)[0], c.bias(x, y, 20.0)[0], atol=0)
    np.testing.assert_allclose(c.bias(x, y, 500.0)[1], c.bias(x, y, 80.0)[1], atol=0)
    one = CentroidCorrection([50.0], [[0.1]], [[-0.2]])
    np.testing.assert_allclose(one.apply(x, y, 3.0), (x - 0.1, y + 0.2), atol=TOL["roundoff"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"range_m": [10.0, 10.0]}, "not strictly increasing"),
        ({"range_m": [-1.0, 10.0]}, "range_m has shape"),
        ({"x": [[0.0, 0.0], [0.0, 0.0]]}, "x has shape \\(2, 2\\)"),
        ({"x": [[0.0]] * 2}, "x has shape \\(2, 1\\) and y \\(2, 3\\)"),
        ({"y": [[0.0, 2.0, 0.0]] * 2}, "above 1.0 px"),
        ({"x": [[0.0] * 11] * 2, "y": [[0.0] * 11] * 2}, "5 harmonics"),
        ({"x": [[np.nan, 0.0, 0.0]] * 2}, "not finite"),
    ],
)
def test_centroid_correction_refuses_bad_tables(kwargs, match):
    from avgsim.pipeline import CentroidCorrection

    args = {"range_m": [10.0, 50.0], "x": [[0.0, 0.01, 0.0]] * 2, "y": [[0.0] * 3] * 2}
    with pytest.raises(ValueError, match=match):
        CentroidCorrection(**(args | kwargs))


def test_track_flies_the_centroid_correction_of_each_target():
    """A constant correction of d px along X is eq 3's optical centre moved by d (X_M = X -
    X_0): Track's poses with one equal those with the other to round-off, and differ from
    the uncorrected; a correction of the other target changes nothing."""
    import dataclasses

    from avgsim.pipeline import CentroidCorrection
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.attitude import matrix_from_euler_pyr
    from avgsim.pipeline.sensor import Sensor
    from avgsim.pipeline.synthetic import SpotFrameSource
    from helpers import posed, spot_iload

    il = spot_iload()
    d = 0.3
    shift = CentroidCorrection([10.0, 100.0], [[d]] * 2, [[-0.5 * d]] * 2)
    moved = dataclasses.replace(il.imager, x0=il.imager.x0 + d, y0=il.imager.y0 - 0.5 * d)
    R = matrix_from_euler_pyr(0.08, -0.05, 0.3)
    pose = lambda t: (R, np.array([50.0, 0.3, -0.2]))  # noqa: E731

    def track_ranges(iload):
        s = Sensor(iload)
        s.command(msg.AcquisitionCommand(range_estimate=45.0))
        src = posed(SpotFrameSource(il, seed=1), pose)  # the same drawn spots for each
        out = []
        while s.time < 1.6 and s.request() is not None:
            fg, bg = src(s.request())
            out += [r.targets[1, 2:5] for r in s.step(fg, bg) if isinstance(r, msg.TrackResponse)]
        return np.array(out)

    plain = track_ranges(il)  # range, azimuth, elevation of the LRT's Track responses
    corrected = track_ranges(il.replace(centroid={"lrt": shift}))
    assert plain.shape[0] >= 5
    np.testing.assert_allclose(corrected, track_ranges(il.replace(imager=moved)), rtol=1e-12)
    # the bearing moves by the correction's angle (d / FL along elevation)
    assert np.abs(corrected - plain).max() > 0.9 * d / il.imager.fl
    np.testing.assert_array_equal(track_ranges(il.replace(centroid={"srt": shift})), plain)


def test_acquisition_seeds_track_with_the_corrected_pose():
    """A target identified with a centroid correction starts its track at the pose solved
    from the corrected centroids: for a constant correction of d px, the pose the same
    spots give through eq 3's centre moved by d (``solve_target``, a second path); without
    a correction, the identification's own pose."""
    import dataclasses

    from avgsim.pipeline import CentroidCorrection, group_spots, line_segments, xy_to_azel
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.attitude import matrix_from_euler_pyr
    from avgsim.pipeline.sensor import Sensor
    from avgsim.pipeline.synthetic import SpotFrameSource
    from avgsim.pipeline.track import solve_target
    from helpers import spot_iload

    il = spot_iload()
    d = 0.4
    corrected = il.replace(centroid={"lrt": CentroidCorrection([50.0], [[d]], [[-d]])})
    moved = il.replace(imager=dataclasses.replace(il.imager, x0=il.imager.x0 + d,
                                                  y0=il.imager.y0 - d))  # fmt: skip
    R = matrix_from_euler_pyr(0.08, -0.05, 0.3)
    t = np.array([50.0, 0.3, -0.2])
    src = SpotFrameSource(il, seed=1)
    poses = {}
    for name, iload in (("plain", il), ("corrected", corrected)):
        s = Sensor(iload)
        s.command(msg.AcquisitionCommand(range_estimate=48.0))
        request = s.request()
        fg, bg = src(request, (R, t))
        s.step(fg, bg)
        poses[name] = s.tracks["lrt"]
    spots = group_spots(line_segments(fg, bg, request.threshold_dn))
    q = moved.lrt.project(R, t, moved.imager)
    idx = [int(np.argmin(np.hypot(spots["x_centroid"] - x, spots["y_centroid"] - y)))
           for x, y in zip(*q, strict=True)]  # fmt: skip
    ae = np.stack(xy_to_azel(spots["x_centroid"][idx], spots["y_centroid"][idx], moved.imager), -1)
    expected = solve_target(moved, "lrt", ae, 50.0)
    np.testing.assert_allclose(poses["corrected"][1], expected.t_sensor, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(poses["corrected"][0], expected.R_sensor_target, atol=1e-9)
    assert np.linalg.norm(poses["corrected"][1] - poses["plain"][1]) > 1e-4


def _integrated_gaussian(shape, cx, cy, sigma, total):
    """A pixel-integrated Gaussian (scipy's erf, independent of the kernel), DN."""
    from scipy.special import erf

    def e(n, c):
        u = np.arange(n, dtype=float)
        k = 1.0 / (np.sqrt(2.0) * sigma)
        return 0.5 * (erf((u + 0.5 - c) * k) - erf((u - 0.5 - c) * k))

    return total * e(shape[0], cy)[:, None] * e(shape[1], cx)[None, :]


def test_gaussian_fit_is_the_least_squares_optimum_scipy_finds(rng):
    """The kernel minimises the same sum of squares scipy.optimize.least_squares does
    (same model, window and start): the centres agree to 1e-5 px on noisy, undersampled
    spots at several phases and widths."""
    from scipy.optimize import least_squares
    from scipy.special import erf

    from avgsim.pipeline.centroid import FIT_HALF_WIDTH_PX, gaussian_centroids

    h = FIT_HALF_WIDTH_PX
    for sigma in (0.45, 0.8, 1.3):
        for fx, fy in ((0.0, 0.1), (0.27, 0.5), (0.61, 0.83)):
            cx, cy = 10 + fx, 9 + fy
            img = 12.0 + _integrated_gaussian((20, 21), cx, cy, sigma, 900.0)
            fg = np.clip(np.rint(img + rng.normal(0, 1.0, img.shape)), 0, 254).astype(np.uint8)
            bg = np.clip(np.rint(12.0 + rng.normal(0, 1.0, img.shape)), 0, 254).astype(np.uint8)
            start = np.array([cx + 0.2, cy - 0.15])
            xy, _ = gaussian_centroids(fg, bg, [start])
            x0, y0 = np.rint(start).astype(int) - h
            d = (fg.astype(float) - bg)[y0 : y0 + 2 * h + 1, x0 : x0 + 2 * h + 1]
            u, v = np.arange(x0, x0 + 2 * h + 1), np.arange(y0, y0 + 2 * h + 1)

            def e(w, c, s):
                k = 1.0 / (np.sqrt(2.0) * s)
                return 0.5 * (erf((w + 0.5 - c) * k) - erf((w - 0.5 - c) * k))

            def residual(p, d=d, u=u, v=v):
                return (p[3] * e(v, p[1], p[2])[:, None] * e(u, p[0], p[2]) + p[4] - d).ravel()

            ref = least_squares(residual, [*start, 1.0, d.sum(), 0.0], xtol=1e-12, ftol=1e-12)
            np.testing.assert_allclose(xy[0], ref.x[:2], atol=1e-5)
            # the width held (a calibrated one, 10% off the spot's): the same optimum over
            # the centre, total and constant alone
            held = 1.1 * sigma
            xy, w = gaussian_centroids(fg, bg, [start], width=held)
            ref = least_squares(lambda p, f=residual, w=held: f([p[0], p[1], w, p[2], p[3]]),
                                [*start, d.sum(), 0.0], xtol=1e-12, ftol=1e-12)  # fmt: skip
            np.testing.assert_allclose(xy[0], ref.x[:2], atol=1e-5)
            assert w[0] == held
    with pytest.raises(ValueError, match=r"gaussian_centroids\(\): width is"):
        gaussian_centroids(fg, bg, [start], width=0.0)
    with pytest.raises(ValueError, match=r"gaussian_centroids\(\): width is"):
        gaussian_centroids(fg, bg, [start, start], width=[0.5, 0.5, 0.5])


def test_the_fit_width_holds_between_fitted_rows_only():
    """CentroidCorrection.fit_width: linear between two rows that fit, 0 (eqs 1-2) between a
    row that fits and one that does not, a row's own width at the row, clamped at the ends;
    a table without widths fits nowhere."""
    from avgsim.pipeline import CentroidCorrection

    zero = [[0.0, 0.0, 0.0]] * 4
    c = CentroidCorrection([10.0, 50.0, 100.0, 300.0], zero, zero, [0.0, 0.6, 0.5, 0.3])
    got = [c.fit_width(r) for r in (5.0, 10.0, 30.0, 50.0, 75.0, 100.0, 200.0, 300.0, 900.0)]
    np.testing.assert_allclose(got, [0.0, 0.0, 0.0, 0.6, 0.55, 0.5, 0.4, 0.3, 0.3], atol=1e-15)
    assert c.fits and "3 fitted rows" in repr(c)
    assert not CentroidCorrection([10.0, 50.0], zero[:2], zero[:2]).fits
    assert CentroidCorrection([50.0], [[0.0]], [[0.0]], [0.4]).fit_width(3.0) == 0.4


def test_gaussian_fit_has_no_s_curve_where_eqs_1_2_do(rng):
    """Undersampled pixel-integrated Gaussians (sigma 0.45 px, the spots of 60-300 m) at
    a 4 x 4 grid of sub-pixel phases, 40 noise draws each: the fit's mean error stays within
    its standard error (4 sigma + 0.002 px), while eqs 1-2 over the thresholded pixels miss
    by more than 0.008 px at some phase (their S-curve; measured 0.014 px), twice the fit's
    worst."""
    from avgsim.pipeline.centroid import gaussian_centroids

    worst_eq12 = worst = 0.0
    for fx in (0.0, 0.2, 0.45, 0.7):
        for fy in (0.1, 0.35, 0.6, 0.85):
            cx, cy = 20 + fx, 19 + fy
            signal = _integrated_gaussian((40, 41), cx, cy, 0.45, 450.0)
            err, err12 = [], []
            for _ in range(40):
                fg, bg = synthetic_frame_pair(signal, offset=10.0, noise_dn=1.0, seed=rng)
                spot = group_spots(line_segments(fg, bg, 6))[0]
                start = [[spot["x_centroid"], spot["y_centroid"]]]
                err.append(gaussian_centroids(fg, bg, start)[0][0] - (cx, cy))
                err12.append(np.array(start[0]) - (cx, cy))
            err = np.asarray(err)
            assert np.all(np.isfinite(err))
            sem = err.std(axis=0, ddof=1) / np.sqrt(len(err))
            assert np.all(np.abs(err.mean(axis=0)) < 4 * sem + 0.002), (fx, fy, err.mean(0))
            worst_eq12 = max(worst_eq12, float(np.abs(np.mean(err12, axis=0)).max()))
            worst = max(worst, float(np.abs(err.mean(axis=0)).max()))
    assert worst_eq12 > 0.008 and worst < 0.5 * worst_eq12, (worst, worst_eq12)


def test_gaussian_fit_leaves_out_neighbours_saturation_and_the_frame(rng):
    """A neighbour 3.5 px away, a saturated core and the frame's edge: the pixels they
    spoil are left out, so each centre is still found within 0.03 px (the same spots fitted
    with those pixels in would be pulled 0.1 px or more); an empty window gives NaN."""
    from avgsim.pipeline.centroid import gaussian_centroids

    truth = np.array([[10.3, 10.6], [13.8, 10.4]])  # two spots 3.5 px apart
    img = 8.0 + sum(_integrated_gaussian((24, 24), x, y, 0.7, 600.0) for x, y in truth)
    fg = np.rint(img).astype(np.uint8)
    bg = np.full_like(fg, 8)
    xy, _ = gaussian_centroids(fg, bg, truth + 0.1)
    np.testing.assert_allclose(xy, truth, atol=0.03)
    # the other spot as a neighbour only (not fitted): the same pixels, the same fit
    one, _ = gaussian_centroids(fg, bg, truth[:1] + 0.1, neighbours=truth[1:] + 0.1)
    np.testing.assert_array_equal(one, xy[:1])
    with pytest.raises(ValueError, match=r"gaussian_centroids\(\): neighbours"):
        gaussian_centroids(fg, bg, truth[:1], neighbours=[[np.nan, 1.0]])
    alone, _ = gaussian_centroids(fg, bg, truth[:1] + 0.1, half_width=4)
    assert np.isfinite(alone).all()
    # a core over full scale: its clipped pixels are not data
    hot = np.clip(np.rint(8.0 + _integrated_gaussian((24, 24), 11.2, 12.7, 0.9, 2500.0)), 0, 255)
    fg = hot.astype(np.uint8)
    assert (fg == 255).sum() >= 1
    np.testing.assert_allclose(gaussian_centroids(fg, bg, [[11.0, 12.9]])[0][0], (11.2, 12.7),
                               atol=0.03)  # fmt: skip
    # a spot 1.3 px from the frame's corner
    fg = np.rint(8.0 + _integrated_gaussian((24, 24), 1.3, 22.6, 0.8, 800.0)).astype(np.uint8)
    np.testing.assert_allclose(gaussian_centroids(fg, bg, [[1.5, 22.4]])[0][0], (1.3, 22.6),
                               atol=0.03)  # fmt: skip
    xy, width = gaussian_centroids(bg, bg, [[12.0, 12.0]])
    assert np.isnan(xy).all() and np.isnan(width).all()


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros((5, 5)), np.zeros((5, 5), np.uint8), [[2, 2]]), "uint8"),
        ((np.zeros((5, 5), np.uint8), np.zeros((5, 6), np.uint8), [[2, 2]]), "one shape"),
        ((np.zeros((5,), np.uint8), np.zeros((5,), np.uint8), [[2, 2]]), "dimensions"),
        ((np.zeros((5, 5), np.uint8), np.zeros((5, 5), np.uint8), [[np.nan, 2]]), "finite"),
    ],
)
def test_gaussian_fit_refuses_bad_input(args, match):
    from avgsim.pipeline.centroid import gaussian_centroids

    with pytest.raises(ValueError, match=f"gaussian_centroids.*{match}"):
        gaussian_centroids(*args)
    if match == "finite":  # a frame index outside the stack
        with pytest.raises(ValueError, match=r"gaussian_centroids.*image"):
            gaussian_centroids(*args[:2], [[2, 2]], image=[1])


def test_peak_interpolation_is_exact_for_a_sampled_gaussian():
    """Three-point Gaussian interpolation: exact (to 1e-9 px) for a Gaussian sampled at
    pixel centres, the closed form it is derived from; NaN without lit neighbours."""
    from avgsim.pipeline.centroid import peak_centroids

    u = np.arange(15.0)
    for cx, cy, s in ((7.2, 6.9, 0.8), (6.6, 7.45, 1.4)):
        g = 200.0 * np.exp(-((u - cy)[:, None] ** 2 + (u - cx)[None] ** 2) / (2 * s * s))
        bg = np.zeros((15, 15))
        xy = peak_centroids(g, bg, [[cx + 0.4, cy - 0.4]])
        np.testing.assert_allclose(xy[0], (cx, cy), atol=1e-9)
    lone = np.zeros((9, 9), np.uint8)
    lone[4, 4] = 100
    assert np.isnan(peak_centroids(lone, np.zeros_like(lone), [[4.0, 4.0]])).all()


def test_the_gaussian_estimator_flies_closer_to_truth_on_undersampled_spots():
    """Drawn pixel-integrated Gaussian spots of 0.45 px (SpotFrameSource, projected through
    eqs 3-5 exactly) at eight random LRT poses 45-90 m: Acquisition's pose with the fitted
    centres is closer to the truth than with eqs 1-2's (their S-curve; RMS translation error
    measured 0.2x, attitude 0.37x); an unknown estimator is refused."""
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.attitude import matrix_from_euler_pyr, rotation_angle
    from avgsim.pipeline.sensor import Sensor
    from avgsim.pipeline.synthetic import SpotFrameSource
    from helpers import spot_iload

    il = spot_iload()
    rng = np.random.default_rng(3)
    err = {"moments": [], "gaussian": []}
    for k in range(8):
        R = matrix_from_euler_pyr(*rng.uniform(-0.15, 0.15, 3))
        r = rng.uniform(45, 90)
        t = np.array([r, *rng.uniform(-0.03, 0.03, 2) * r])
        for estimator, e in err.items():
            s = Sensor(il, centroid=estimator)
            s.command(msg.AcquisitionCommand(range_estimate=r))
            fg, bg = SpotFrameSource(il, sigma_px=0.45, total_dn=500.0, seed=k)(s.request(), (R, t))
            s.step(fg, bg)
            R_est, t_est = s.tracks["lrt"][:2]
            e.append((np.linalg.norm(t_est - t), rotation_angle(R_est, R)))
    rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in err.items()}
    assert rms["gaussian"][0] < 0.5 * rms["moments"][0], rms
    assert rms["gaussian"][1] < 0.7 * rms["moments"][1], rms
    with pytest.raises(ValueError, match=r"Sensor.*centroid.*moments"):
        Sensor(il, centroid="median")


def test_track_flies_the_calibrated_fit_where_the_correction_has_one():
    """Drawn 0.45 px spots as in the test above: with the ILOAD's LRT correction calibrating
    the fit at their width (the reference estimator, eqs 1-2, selected), Acquisition's pose
    is as close to the truth as the fitted estimator makes it and closer than eqs 1-2's
    (their S-curve, uncorrected: the table's harmonics are zero); the same table with its
    widths at 0 flies eqs 1-2 exactly."""
    from avgsim.pipeline import CentroidCorrection
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.attitude import matrix_from_euler_pyr, rotation_angle
    from avgsim.pipeline.sensor import Sensor
    from avgsim.pipeline.synthetic import SpotFrameSource
    from helpers import spot_iload

    il = spot_iload()
    zero = [[0.0, 0.0, 0.0]] * 2
    tables = {
        "fit": CentroidCorrection([40.0, 300.0], zero, zero, [0.45, 0.45]),
        "none": CentroidCorrection([40.0, 300.0], zero, zero),
    }
    rng = np.random.default_rng(4)
    err = {"fit": [], "none": [], "plain": []}
    for k in range(8):
        R = matrix_from_euler_pyr(*rng.uniform(-0.15, 0.15, 3))
        r = rng.uniform(45, 90)
        t = np.array([r, *rng.uniform(-0.03, 0.03, 2) * r])
        poses = {}
        for name in err:
            iload = il if name == "plain" else il.replace(centroid={"lrt": tables[name]})
            s = Sensor(iload)
            s.command(msg.AcquisitionCommand(range_estimate=r))
            src = SpotFrameSource(il, sigma_px=0.45, total_dn=500.0, seed=k)
            fg, bg = src(s.request(), (R, t))
            s.step(fg, bg)
            R_est, t_est = poses[name] = s.tracks["lrt"][:2]
            err[name].append((np.linalg.norm(t_est - t), rotation_angle(R_est, R)))
        np.testing.assert_allclose(poses["none"][1], poses["plain"][1], rtol=1e-12)
    rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in err.items()}
    assert rms["fit"][0] < 0.5 * rms["plain"][0], rms
    assert rms["fit"][1] < 0.7 * rms["plain"][1], rms
