"""Fraunhofer far fields of reflector pupils (avgsim.optics.diffraction)."""

import numpy as np
import pytest

from avgsim.optics.diffraction import (
    airy_pattern,
    circle_pupil,
    cross_section,
    cube_pupil,
    far_field,
)
from avgsim.scenes import effective_area_fraction
from helpers import TOL

WAVELENGTH_NM = 850.0
RADIUS = 0.0095  # m, a 19 mm aperture


# Zeros of J1 (Abramowitz & Stegun table 9.5): the Airy pattern's dark rings.
J1_ZEROS = (3.831705970, 7.015586670, 10.173468135)


def test_airy_pattern_is_one_on_axis_and_dark_at_the_zeros_of_j1():
    lam = WAVELENGTH_NM * 1e-9
    D = 2 * RADIUS
    assert airy_pattern(0.0, D, WAVELENGTH_NM) == 1.0
    alpha = np.array(J1_ZEROS) * lam / (np.pi * D)
    np.testing.assert_allclose(
        airy_pattern(alpha, D, WAVELENGTH_NM), 0.0, atol=TOL["airy_zero_of_peak"]
    )
    # the first bright ring: 1.75% of the peak at x = 5.1356 (Born & Wolf 8.5.2)
    ring = airy_pattern(5.1356 * lam / (np.pi * D), D, WAVELENGTH_NM)
    assert ring == pytest.approx(0.0175, abs=TOL["airy_ring_abs"])


def test_fft_far_field_of_a_circle_is_the_airy_pattern():
    """128 cells across the diameter, zero-padded 8x (angular step lambda / (16 R), pi / 8
    in x = pi D alpha / lambda): over the central disc and the first two rings (out to
    the third zero of J1) the FFT intensity matches the Airy pattern within 1% of the
    peak, everywhere on the 2-D grid."""
    pupil, dx = circle_pupil(RADIUS, 128)
    intensity, ax, ay = far_field(pupil, dx, WAVELENGTH_NM, pad=8)
    peak = intensity[len(ay) // 2, len(ax) // 2]
    alpha = np.hypot(ax[None, :], ay[:, None])
    x = np.pi * 2 * RADIUS * alpha / (WAVELENGTH_NM * 1e-9)
    rings = x <= J1_ZEROS[2]
    assert rings.sum() > 1000  # the comparison covers many samples
    expected = peak * airy_pattern(alpha, 2 * RADIUS, WAVELENGTH_NM)
    error = np.abs(intensity - expected)[rings].max() / peak
    assert error < TOL["airy_of_peak"], error


def test_on_axis_peak_is_the_area_squared_over_lambda_squared():
    # an open aperture: I(0) = A^2 / lambda^2, i.e. the cross-section 4 pi A^2 / lambda^2
    pupil, dx = circle_pupil(RADIUS, 128)
    intensity, ax, ay = far_field(pupil, dx, WAVELENGTH_NM)
    peak = intensity[len(ay) // 2, len(ax) // 2]
    area = np.pi * RADIUS**2
    lam = WAVELENGTH_NM * 1e-9
    assert 4 * np.pi * peak == pytest.approx(4 * np.pi * area**2 / lam**2, rel=TOL["fft_peak_rel"])
    assert 4 * np.pi * peak == pytest.approx(
        cross_section(area, WAVELENGTH_NM), rel=TOL["fft_peak_rel"]
    )
    assert cross_section(area, WAVELENGTH_NM, 0.5) == pytest.approx(
        0.5 * cross_section(area, WAVELENGTH_NM), rel=TOL["roundoff"]
    )


@pytest.mark.parametrize("pad", [1, 3])
def test_far_field_conserves_the_transmitted_power(rng, pad):
    """The integral of I over solid angle is sum |pupil|^2 dx^2 (Parseval), for a binary
    circle (whose power is then its pixel area), an anti-aliased cube pupil and a random
    complex pupil."""
    binary, dx_b = circle_pupil(RADIUS, 64, oversample=1)
    cube, dx_c = cube_pupil(RADIUS, np.sqrt(2) * RADIUS, 0.3, 1.45, grid=64)
    noise = rng.normal(size=(40, 56)) + 1j * rng.normal(size=(40, 56))
    for pupil, dx in [(binary, dx_b), (cube, dx_c), (noise, 1e-4)]:
        intensity, ax, ay = far_field(pupil, dx, WAVELENGTH_NM, pad=pad)
        power = intensity.sum() * (ax[1] - ax[0]) * (ay[1] - ay[0])
        expected = np.sum(np.abs(pupil) ** 2) * dx**2
        assert power == pytest.approx(expected, rel=TOL["parseval_rel"])
    assert np.sum(binary) * dx_b**2 == pytest.approx(
        np.pi * RADIUS**2, rel=TOL["binary_disc_area_rel"]
    )


def test_angle_axes_are_the_fft_frequencies_times_lambda():
    pupil, dx = circle_pupil(RADIUS, 32)
    intensity, ax, ay = far_field(pupil[:, :30], dx, WAVELENGTH_NM, pad=2)
    assert intensity.shape == (64, 60) and ax.shape == (60,) and ay.shape == (64,)
    lam = WAVELENGTH_NM * 1e-9
    assert ax[30] == 0.0 and ay[32] == 0.0
    assert ax[1] - ax[0] == pytest.approx(lam / (60 * dx), rel=TOL["roundoff_long"])
    assert np.all(np.diff(ay) > 0)


@pytest.mark.parametrize("n", [1.0, 1.4525])
@pytest.mark.parametrize("tilt_axis_angle", [0.0, 1.1])
def test_cube_pupil_area_is_the_effective_area_fraction(n, tilt_axis_angle):
    """The overlap of the aperture with its point-reflected copy, projected along the beam,
    against scenes.effective_area_fraction's closed form (2%; to 0.002 of the aperture
    where the overlap is nearly gone)."""
    L = np.sqrt(2) * RADIUS
    for theta in np.radians([0.0, 10.0, 20.0, 30.0, 40.0, 50.0]):
        pupil, dx = cube_pupil(RADIUS, L, theta, n, tilt_axis_angle=tilt_axis_angle, grid=128)
        fraction = pupil.sum() * dx**2 / (np.pi * RADIUS**2)
        expected = effective_area_fraction(theta, n)
        assert fraction == pytest.approx(
            expected, rel=TOL["fft_pupil_area_rel"], abs=TOL["fft_pupil_area_abs"]
        ), theta


def test_cube_pupil_shrinks_along_the_tilt_direction():
    # tilted toward +x: narrower along x (by cos theta and the overlap) than along y
    pupil, _ = cube_pupil(RADIUS, np.sqrt(2) * RADIUS, np.radians(20.0), grid=64)
    assert pupil.sum(axis=0).astype(bool).sum() < pupil.sum(axis=1).astype(bool).sum()
    turned, _ = cube_pupil(
        RADIUS, np.sqrt(2) * RADIUS, np.radians(20.0), tilt_axis_angle=np.pi / 2, grid=64
    )
    np.testing.assert_allclose(turned, pupil.T, atol=TOL["roundoff_long"])


def test_far_field_of_a_tilted_cube_peaks_at_its_effective_area_squared():
    theta, n = np.radians(25.0), 1.4525
    pupil, dx = cube_pupil(RADIUS, np.sqrt(2) * RADIUS, theta, n, grid=128)
    intensity, ax, ay = far_field(pupil, dx, WAVELENGTH_NM)
    area = effective_area_fraction(theta, n) * np.pi * RADIUS**2
    peak = intensity[len(ay) // 2, len(ax) // 2]
    expected = area**2 / (WAVELENGTH_NM * 1e-9) ** 2
    assert peak == pytest.approx(expected, rel=2 * TOL["fft_pupil_area_rel"])
    assert peak == intensity.max()


def test_functions_broadcast():
    out = airy_pattern(np.linspace(0, 1e-4, 4), np.array([[0.01], [0.02], [0.03]]), 850.0)
    assert out.shape == (3, 4)
    assert cross_section(np.ones((2, 1)), np.array([808.0, 850.0])).shape == (2, 2)
    pupils = np.stack([circle_pupil(RADIUS, 16)[0], cube_pupil(RADIUS, 0.013, 0.2, grid=16)[0]])
    batch, _, _ = far_field(pupils, 2 * RADIUS / 16, WAVELENGTH_NM, pad=2)
    assert batch.shape == (2, 32, 32)
    single, _, _ = far_field(pupils[1], 2 * RADIUS / 16, WAVELENGTH_NM, pad=2)
    np.testing.assert_allclose(batch[1], single, rtol=TOL["roundoff_long"])


def test_bad_inputs_get_specific_errors():
    pupil, dx = circle_pupil(RADIUS, 16)
    with pytest.raises(ValueError, match="nanometres"):
        far_field(pupil, dx, 850e-9)
    with pytest.raises(ValueError, match="nanometres"):
        airy_pattern(0.0, 0.01, 8.5e-7)
    with pytest.raises(ValueError, match="2-D"):
        far_field(pupil[0], dx, WAVELENGTH_NM)
    with pytest.raises(ValueError, match="NaN"):
        far_field(np.where(pupil > 0.5, np.nan, 0.0), dx, WAVELENGTH_NM)
    with pytest.raises(TypeError, match="dtype"):
        far_field(pupil.astype(str), dx, WAVELENGTH_NM)
    with pytest.raises(ValueError, match="dx"):
        far_field(pupil, -dx, WAVELENGTH_NM)
    with pytest.raises(ValueError, match="pad"):
        far_field(pupil, dx, WAVELENGTH_NM, pad=0)
    with pytest.raises(ValueError, match="incidence"):
        cube_pupil(RADIUS, 0.013, np.pi / 2)
    with pytest.raises(ValueError, match="n_glass"):
        cube_pupil(RADIUS, 0.013, 0.1, 0.9)
    with pytest.raises(ValueError, match="reflectance"):
        cross_section(1e-4, WAVELENGTH_NM, 1.5)
    with pytest.raises(ValueError, match="radius"):
        circle_pupil(-RADIUS, 16)
