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
