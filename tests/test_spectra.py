"""Spectral data at the bands, against published values (each test cites its source)."""

import numpy as np
import pytest

from avgsim.optics import (
    LaserLine,
    band_value,
    filter_transmittance,
    fresnel_normal_reflectance,
    glass_index,
    metal_ior,
    photon_energy,
    qe,
    solar_irradiance,
)
from helpers import TOL


@pytest.mark.parametrize(
    ("metal", "wl", "published"),
    [
        # refractiveindex.info: Al (Rakic 1995), Au (Johnson and Christy 1972)
        ("Al", 808.0, 0.867),
        ("Al", 850.0, 0.870),
        ("Au", 808.0, 0.976),
        ("Au", 850.0, 0.978),
    ],
)
def test_metal_normal_reflectance_matches_published(metal, wl, published):
    # Mitsuba's tables come from another source (luxpop): agreement to 0.005.
    assert fresnel_normal_reflectance(metal_ior(metal, wl)) == pytest.approx(
        published, abs=TOL["metal_reflectance_abs"]
    )


def test_fresnel_of_a_dielectric():
    # ((n - 1) / (n + 1))^2 = (0.5 / 2.5)^2
    assert fresnel_normal_reflectance(1.5) == pytest.approx(0.04, abs=TOL["roundoff_long"])


def test_glass_indices_by_sellmeier():
    # the catalogues' 4-decimal values: Malitson (fused silica), Schott (N-BK7)
    assert glass_index("fused_silica", 850.0) == pytest.approx(1.4525, abs=TOL["glass_index_abs"])
    assert glass_index("n-bk7", 850.0) == pytest.approx(1.5098, abs=TOL["glass_index_abs"])
    assert glass_index("fused_silica", 808.0) > glass_index(
        "fused_silica", 850.0
    )  # normal dispersion


def test_e490_band_ratio():
    # ASTM E490-00a (2000) AM0 table: over 10 nm bands the 808/850 ratio is ~1.135 in energy
    ratio = band_value(solar_irradiance, LaserLine(808.0, 10.0)) / band_value(
        solar_irradiance, LaserLine(850.0, 10.0)
    )
    assert ratio == pytest.approx(1.135, abs=TOL["e490_ratio_abs"])
    assert solar_irradiance(850.0) == pytest.approx(0.966, abs=TOL["roundoff_amplified"])


def test_qe_filter_and_photon_energy():
    assert qe(808.0) == pytest.approx(0.333) and qe(850.0, variant="standard") == pytest.approx(
        0.172
    )
    for v in ("standard", "nir"):  # "QE(850)/QE(808) ~ 0.76-0.81"
        assert 0.75 <= qe(850.0, variant=v) / qe(808.0, variant=v) <= 0.82
    assert filter_transmittance(850.0) > 0.9 and filter_transmittance(808.0) < 0.01
    assert photon_energy(850.0) == pytest.approx(
        6.62607015e-34 * 299792458 / 850e-9, rel=TOL["roundoff"]
    )


def test_laser_line_average_is_a_weighted_mean():
    line = LaserLine(850.0, 4.0)
    wl, w = line.samples()
    assert w.sum() == pytest.approx(1.0) and np.sum(w * wl) == pytest.approx(850.0)
    # A linear function averages to its value at the centre.
    assert band_value(lambda x: 2 * x + 1, line) == pytest.approx(1701.0)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: solar_irradiance(650.0), r"outside the ASTM E490 solar table \(701-1000 nm\)"),
        (lambda: qe(900.0), "outside the CMV12000 QE"),
        (lambda: qe(850.0, variant="blue"), "variant"),
        (lambda: metal_ior("Unobtainium", 850.0), "no optical constants for 'Unobtainium'"),
        (lambda: metal_ior("Al", 1200.0), "outside the Al n table"),
        (lambda: glass_index("flint", 850.0), "unknown glass"),
        (lambda: photon_energy(-5.0), "expected a value > 0"),
        (lambda: LaserLine(850.0, 0.0), "fwhm_nm"),
    ],
)
def test_bad_input_names_the_range(call, match):
    with pytest.raises(ValueError, match=match):
        call()
