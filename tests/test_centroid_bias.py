"""The centroid bias study (``avgsim distortion centroid``, calibration.centroid_bias): the
S-curve of eqs 1-2 measured on renders, and the correction fitted to it."""

import numpy as np
import pytest

from avgsim.calibration.centroid_bias import (
    centroid_bias_task,
    centroid_outputs,
    fit_centroid_correction,
)
from avgsim.calibration.envelope import spot_sigma_px
from avgsim.pipeline.centroid import harmonic_basis
from avgsim.sim.description import default_sensor


def test_the_correction_is_the_studys_rows():
    """fit_centroid_correction takes each target's measured rows (NaN rows: a target not
    searched there) and flies their harmonics as the task's model (not the constant); a
    row whose harmonics took out less than MIN_GAIN of its bias flies nothing."""
    import xarray as xr

    from avgsim.calibration.centroid_bias import MIN_GAIN

    names = centroid_outputs(1)
    ranges = [10.0, 50.0, 100.0]
    data = {n: (("range_m", "role"), np.full((3, 2), np.nan)) for n in names}
    ds = xr.Dataset(data, coords={"range_m": ranges, "role": ["srt", "lrt"]})
    rng = np.random.default_rng(3)
    for n in names[:6]:  # x_c0, x_a1, x_b1, y_c0, y_a1, y_b1
        ds[n][:, 1] = rng.normal(0, 0.02, 3)
        ds[n][0, 0] = rng.normal(0, 0.02)
    ds["rms_before_px"][:, 1] = 0.02
    ds["rms_after_px"][:, 1] = 0.005
    ds["rms_before_px"][0, 0] = 0.02
    ds["rms_after_px"][0, 0] = (1.0 - 0.5 * MIN_GAIN) * 0.02  # too little gain
    c = fit_centroid_correction(ds)
    assert sorted(c) == ["lrt", "srt"] and c["srt"].range_m.tolist() == [10.0]
    assert not np.any(c["srt"].x) and not np.any(c["srt"].y)
    lrt = c["lrt"]
    x = rng.uniform(0, 1023, 50)
    basis = harmonic_basis(x - np.round(x), 1)
    expected = basis[:, 1:] @ np.array([float(ds[n][1, 1]) for n in names[1:3]])
    np.testing.assert_allclose(lrt.bias(x, x, 50.0)[0], expected, atol=1e-15)
    assert np.all(lrt.x[:, 0] == 0.0) and np.all(lrt.y[:, 0] == 0.0)
    assert not lrt.fits and not c["srt"].fits  # no fixed-width fit measured: none flown


def test_a_row_flies_the_fixed_width_fit_where_it_beats_eqs_1_2_by_min_gain():
    """The fit's width is flown at a row where its error per exposure (bias and noise in
    quadrature) is at most 1 - MIN_GAIN of eqs 1-2's with the row's correction, no more
    than theirs at the width a tilted reflector gives (interpolated toward the scan's 5%
    neighbour), and it converged wherever eqs 1-2 found the spot; elsewhere, and at a row
    between two that do not fit, the row keeps eqs 1-2 (width 0)."""
    import xarray as xr

    from avgsim.calibration.centroid_bias import FIT_MIN_FOUND, MIN_GAIN

    names = centroid_outputs(1)
    ranges = [100.0, 150.0, 200.0, 250.0, 300.0, 350.0, 400.0]
    ds = xr.Dataset({n: (("range_m", "role"), np.zeros((7, 2))) for n in names},
                    coords={"range_m": ranges, "role": ["srt", "lrt"]})  # fmt: skip
    lrt = {"rms_before_px": 0.06, "rms_after_px": 0.03, "noise_px": 0.01, "found": 1.0,
           "wfit_width_px": 0.3, "wfit_noise_px": 0.005, "wfit_found": 1.0}  # fmt: skip
    for k, v in lrt.items():
        ds[k][:, 1] = v
    moments = np.hypot(0.03, 0.01)  # the flown harmonics' residual and the noise
    gain = np.sqrt(((1 - MIN_GAIN) * moments) ** 2 - 0.005**2)  # the most bias flown
    keep = np.sqrt(moments**2 - 0.005**2)  # the most bias flown at the tilted width
    ds["wfit_rms_px"][:, 1] = 0.2 * moments
    ds["wfit_rms_5pct_px"][:, 1] = 0.5 * moments
    ds["wfit_tilt_rel"][:, 1] = 0.05  # the spot 5% narrower at the tilt envelope
    ds["wfit_rms_px"][1, 1] = 0.999 * gain  # just enough gain
    ds["wfit_rms_px"][2, 1] = 1.01 * gain  # just short
    ds["wfit_found"][3, 1] = FIT_MIN_FOUND - 0.02  # failed on too many draws
    ds["wfit_width_px"][4, 1] = 2.5  # wider than the flight software's fits
    ds["wfit_rms_5pct_px"][5, 1] = 1.01 * keep  # worse than eqs 1-2 at the tilted width
    # 5% off, three times too much; but the tilt narrows the spot by 1% only: a fifth of
    # the way there (0.2 + 0.2 (3 - 0.2) = 0.76 of what eqs 1-2 leave)
    ds["wfit_rms_px"][6, 1] = 0.2 * keep
    ds["wfit_rms_5pct_px"][6, 1] = 3 * keep
    ds["wfit_tilt_rel"][6, 1] = 0.01
    widths = fit_centroid_correction(ds)["lrt"].fit_width_px
    np.testing.assert_array_equal(widths, [0.3, 0.3, 0.0, 0.0, 0.0, 0.0, 0.3])
    ds["wfit_tilt_rel"][6, 1] = 0.002  # less than FIT_MIN_WIDTH_REL: 1% is still borne
    assert fit_centroid_correction(ds)["lrt"].fit_width_px[6] == 0.3
    ds["wfit_tilt_rel"][6, 1] = 0.02  # 0.2 + 0.4 (3 - 0.2) > 1
    assert fit_centroid_correction(ds)["lrt"].fit_width_px[6] == 0.0
    # a row that fits alone between two that do not: the fit would serve that range only
    ds["wfit_found"][1, 1] = 0.5
    ds["wfit_rms_px"][2, 1] = 0.2 * moments
    widths = fit_centroid_correction(ds)["lrt"].fit_width_px
    np.testing.assert_array_equal(widths, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.slow
def test_the_lrt_at_90_m_has_an_s_curve_the_model_removes():
    """From renders of the default sensor's LRT at 90 m (5-pixel spots, its OCT's 8 DN
    threshold of a ~170 DN peak): the centroid bias over sub-pixel phases is far above its
    standard error (a bias, not noise), it follows the phase (the fitted first harmonic
    carries most of it) and the model leaves less than half of it; eqs 1-2's noise is at
    the spot's Cramer-Rao bound, the bias above it."""
    # at 0.2% render noise (the study's 0.1% takes twice as long): the same figures within
    # 5% (before / standard error 13.7 against 14.9, after / before 0.41 both ways)
    out = centroid_bias_task(
        90.0,
        "lrt",
        sensor=default_sensor().to_dict(),
        draws=16,
        renders=1,
        seed=2,
        spot_rel_error=0.002,
    )
    assert out["found"] == 1.0 and 3 < out["n_pixels"] < 8
    assert out["rms_before_px"] > 10 * out["se_px"]
    assert out["rms_after_px"] < 0.5 * out["rms_before_px"]
    amplitude = np.hypot(out["x_a1"], out["x_b1"])
    assert amplitude > out["rms_after_px"]
    # eqs 1-2's noise is near the spot's Cramer-Rao bound (Mortensen's, measured 1.1-1.4 of
    # it at 80-104 m): what stands above the bound is the bias, not the noise
    assert 0.8 < out["noise_px"] / out["crlb_px"] < 1.6
    assert out["rms_before_px"] > 3 * out["crlb_px"]
    # the Gaussian held at its calibrated width (within the scan, near the optics' second
    # moment: 1.15 of it measured) has less bias than eqs 1-2 with the correction (0.0057
    # against 0.0088 px), a quarter of theirs without (0.021); 5% off it, more (0.0098)
    sigma = float(spot_sigma_px(default_sensor().camera, default_sensor().iload.lrt, 90.0))
    assert 0.95 < out["wfit_width_px"] / sigma < 1.35
    assert out["wfit_rms_px"] < min(out["rms_after_px"], 0.4 * out["rms_before_px"])
    assert out["wfit_rms_5pct_px"] > out["wfit_rms_px"] and out["wfit_found"] == 1.0
    assert 0.05 < out["wfit_tilt_rel"] < 0.2  # a 15 deg tilt's smaller aperture
    # a target the range rules do not search there: nothing measured
    assert np.isnan(centroid_bias_task(90.0, "srt", sensor=default_sensor().to_dict())["x_c0"])


@pytest.mark.parametrize("background, read_noise", [(0.0, 0.0), (20.0, 13.0), (400.0, 30.0)])
def test_the_per_spot_bound_is_the_fisher_information_of_a_pixelated_gaussian(
    background, read_noise
):
    """mortensen_sigma_px against a second computation: the Fisher information of a
    pixel-integrated Gaussian's centre under Poisson noise with the background and read
    variance added, I = sum (d mu / d x)^2 / (mu + b + r^2) (Mortensen's formula is that
    model's bound within a few percent; photon-limited it is s_a^2 / N exactly)."""
    from scipy.special import erf

    from avgsim.calibration.centroid_bias import mortensen_sigma_px

    sigma, n, x0, y0 = 1.3, 2.0e4, 15.3, 14.8
    edges = np.arange(31) - 0.5

    def mu(cx):
        px = 0.5 * np.diff(erf((edges - cx) / (np.sqrt(2) * sigma)))
        py = 0.5 * np.diff(erf((edges - y0) / (np.sqrt(2) * sigma)))
        return n * np.outer(py, px)

    e = mu(x0)
    h = 1e-4
    d = (mu(x0 + h) - mu(x0 - h)) / (2 * h)
    var = e + background + read_noise**2
    fisher = np.sum(np.divide(d**2, var, out=np.zeros_like(e), where=var > 0))
    expected = 1.0 / np.sqrt(fisher)
    got = mortensen_sigma_px(e, background, read_noise)
    assert got == pytest.approx(expected, rel=0.05)
    if background == read_noise == 0.0:  # photon-limited: s_a^2 / N
        assert got == pytest.approx(np.sqrt((sigma**2 + 1 / 12) / n), rel=0.01)
