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
