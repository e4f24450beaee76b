"""The analytic envelope (avgsim.calibration.envelope, docs/envelope.md) against independent
references: the spot's pixel share by brute-force supersampling of the two discs'
convolution and by its closed forms, the Gaussian thin lens's blur circle, the Lambertian
plate's radiance through the pupil, the exposure-cap and threshold rules written out,
constructed conditions for the range limits, a Mitsuba render of one pose, and the command."""

import dataclasses
import doctest
import math

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from avgsim.calibration import envelope as envelope_module
from avgsim.calibration.envelope import (
    DEFAULT_RANGES_M,
    ENVELOPE_FILES,
    FULL_WELL_FRACTION,
    VARY_KEYS,
    blur_radius_px,
    check_envelope,
    check_worst,
    envelope,
    envelope_limits,
    envelope_table,
    parse_ranges,
    parse_vary,
    peak_pixel_fraction,
    pixel_fraction,
    plate_sun_e_per_s,
    spot_blur_px,
    vary_sensor,
)
from avgsim.calibration.oct_table import OctCriteria
from avgsim.cli import app
from avgsim.optics.spectra import solar_irradiance
from avgsim.sim.description import default_sensor, load_sensor, shipped_sensor
from helpers import TOL

SENSOR = default_sensor()
PLANCK = 6.62607015e-34  # J s (SI 2019, exact)
LIGHT_SPEED = 299792458.0  # m/s (exact)
runner = CliRunner()

# Tolerances of this file (the float64 roundoff ones are helpers.TOL's).
ENVELOPE_TOL = {
    # pixel_fraction against a midpoint rule on an 800 x 800 grid over the pixel of the
    # convolution's density (the two discs' lens-shaped overlap, in closed form): its
    # 512-point quadrature over the smaller disc is good to 1.2e-4 of the spot (its
    # docstring) and the grid to 2e-5 (a uniform disc's edge; 1e-6 with a blur) of the
    # spot; measured at most 1.3e-5 on the cases below.
    "supersampled_abs": 2e-4,
    # The acceptance: the analytic spot total, peak pixel and plate sun within 10%
    # of a render whose spot totals stop at 2% render noise (render_point's
    # spot_rel_error): 10% is 5 of those sigma; at 30 m, over seeds 1-8, the 16 ratios per
    # seed have a standard deviation of 0.45% and are at most 1.5% from 1.
    "rendered_rel": 0.10,
    # The plate's sunlight rendered: a directional sun on a diffuse plate is estimated
    # exactly (next-event estimation of a delta light), float32 aside: helpers.TOL's
    # sunlit_plate_rel (measured 1e-5).
    "rendered_sun_rel": TOL["sunlit_plate_rel"],
}


@pytest.fixture(scope="module")
def default_envelope():
    """The default sensor's envelope on the default grid (200 ranges, 1-1000 m)."""
    return envelope(SENSOR)


# -- references ---------------------------------------------------------------------------


def lens_area(d, a, b):
    """Area of the overlap of two discs of radii a, b whose centres are d apart (the
    circle-circle intersection; Weisstein, MathWorld "Circle-Circle Intersection")."""
    d = np.asarray(d, float)
    out = np.where(d <= abs(a - b), math.pi * min(a, b) ** 2, 0.0)
    m = (d > abs(a - b)) & (d < a + b)
    dm = d[m]
    c1 = np.clip((dm**2 + a**2 - b**2) / (2 * dm * a), -1.0, 1.0)
    c2 = np.clip((dm**2 + b**2 - a**2) / (2 * dm * b), -1.0, 1.0)
    k = (-dm + a + b) * (dm + a - b) * (dm - a + b) * (dm + a + b)
    out[m] = a**2 * np.arccos(c1) + b**2 * np.arccos(c2) - 0.5 * np.sqrt(np.maximum(k, 0.0))
    return out


def supersampled_fraction(a, b, offset, n=800):
    """The share of a uniform disc (radius a) convolved with a uniform disc (radius b) in
    the unit pixel about the origin, the spot centred at ``offset``: the convolution's
    density ``|A n (p - B)| / (pi a^2 pi b^2)`` (a uniform disc's where one radius is 0)
    integrated by the midpoint rule on an n x n grid."""
    u = (np.arange(n) + 0.5) / n - 0.5
    x, y = np.meshgrid(u, u)
    d = np.hypot(x - offset[0], y - offset[1])
    if a == 0.0 or b == 0.0:
        r = max(a, b)
        density = (d <= r) / (math.pi * r * r)
    else:
        density = lens_area(d.ravel(), a, b).reshape(d.shape) / (math.pi**2 * a * a * b * b)
    return float(density.mean())


def lambertian_plate_e_per_s(sensor, *, reflectance, incidence_deg, bandwidth_nm):
    """A diffuse plate's electrons per second in the on-axis pixel, both bands: radiance
    rho E cos(i) / pi (E the E490 spectral irradiance times the band), through the pupil
    (pi D^2 / 4, D = f / N) over the pixel's solid angle (pitch / f)^2, the optics'
    transmittance, QE electrons per photon of h c / lambda."""
    cam, im = sensor.camera, sensor.imager
    f = cam.pixel_pitch * cam.fl
    pupil = math.pi * (f / cam.f_number) ** 2 / 4.0
    total = 0.0
    for band in (808.0, 850.0):
        e_sun = float(solar_irradiance(band)) * bandwidth_nm
        radiance = reflectance * e_sun * math.cos(math.radians(incidence_deg)) / math.pi
        watts = radiance * cam.transmittance[band] * pupil * (cam.pixel_pitch / f) ** 2
        total += watts * im.quantum_efficiency(band) / (PLANCK * LIGHT_SPEED / (band * 1e-9))
    return total


def threshold_by_hand(imager, sun_e, exposure_s, criteria):
    """The Pixel Intensity Threshold written out (docs/oct.md): k sigma of the difference
    of two exposures with sun_e each, read noise and dark current twice, quantisation twice,
    whole DN rounded up, at least min_threshold_dn."""
    var_e = 2 * imager.read_noise**2 + 2 * imager.dark_current * exposure_s + 2 * sun_e
    sigma_dn = math.sqrt(imager.gain**2 * var_e + 2.0 / 12.0)
    return max(criteria.min_threshold_dn, math.ceil(criteria.threshold_k * sigma_dn - 1e-9))


def assert_close(actual, desired, rtol):
    """``assert_allclose`` with ``desired`` broadcast to the shape of ``actual``."""
    actual = np.asarray(actual)
    np.testing.assert_allclose(actual, np.broadcast_to(desired, actual.shape), rtol=rtol, atol=0)


# -- the spot on the pixels ---------------------------------------------------------------

SPOT_CASES = [
    # (spot radius, blur radius, offset from the pixel centre), pixels
    (0.6, 0.3, (0.2, -0.1)),
    (1.2, 0.4, (0.5, 0.5)),  # the corner phase
    (0.4, 1.5, (0.3, 0.0)),  # blur larger than the spot
    (2.5, 2.5, (0.5, 0.5)),  # equal radii
    (0.05, 0.8, (0.1, 0.45)),
    (0.8, 0.8, (0.0, 0.0)),
    (0.25, 0.25, (0.4, 0.3)),
    (0.2, 0.15, (0.45, 0.1)),
    (1.0, 0.01, (0.5, 0.5)),  # nearly no blur
    (0.6, 0.0, (0.0, 0.0)),  # no blur: a uniform disc
    (0.7, 0.0, (0.3, 0.2)),
    (3.0, 0.7, (2.8, 0.0)),  # the pixel on the spot's edge
    (10.0, 3.0, (0.5, 0.5)),  # a spot much larger than a pixel
    (10.0, 3.0, (8.0, 5.0)),  # ... and the pixel on its rim
]


@pytest.mark.parametrize(("a", "b", "offset"), SPOT_CASES)
def test_pixel_fraction_is_the_supersampled_convolution(a, b, offset):
    reference = supersampled_fraction(a, b, offset)
    got = float(pixel_fraction(a, b, offset))
    assert got == pytest.approx(reference, abs=ENVELOPE_TOL["supersampled_abs"])
    # the convolution commutes: the spot and the blur may swap
    assert float(pixel_fraction(b, a, offset)) == pytest.approx(got, abs=TOL["roundoff"])


@pytest.mark.parametrize("radius", [0.0, 1e-3])
def test_a_tiny_spot_falls_in_one_pixel_or_is_split_by_the_pixel_edges(radius):
    offsets = [(0.0, 0.0), (0.2, -0.3), (0.5, 0.0), (0.5, 0.2), (-0.5, 0.5)]
    # whole in the pixel it is inside, half on an edge, a quarter on a corner
    expected = [1.0, 1.0, 0.5, 0.5, 0.25]
    got = pixel_fraction(radius, radius, offsets)
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL["roundoff_chain"])
    best, worst = peak_pixel_fraction(radius, radius)
    assert (float(best), float(worst)) == pytest.approx((1.0, 0.25), abs=TOL["roundoff_chain"])


def test_the_closed_forms_of_a_spot_inside_a_pixel_and_of_a_huge_disc():
    # the convolution's support, radius a + b, inside the pixel: all of it
    np.testing.assert_allclose(
        pixel_fraction([0.3, 0.1], [0.2, 0.1], [(0.0, 0.0), (0.25, -0.25)]),
        1.0,
        rtol=0,
        atol=TOL["roundoff_chain"],
    )
    # a uniform disc (no blur) of radius 0.5 < a < sqrt(2)/2 on the pixel's centre: the
    # disc less the four circular segments beyond the pixel's sides
    a = 0.6
    segment = a * a * math.acos(0.5 / a) - 0.5 * math.sqrt(a * a - 0.25)
    inside = (math.pi * a * a - 4.0 * segment) / (math.pi * a * a)
    assert float(pixel_fraction(a, 0.0)) == pytest.approx(inside, abs=TOL["roundoff_chain"])
    # a disc of 20 px: pixel area / disc area, with a blur too where the pixel lies where
    # the blurred disc is still flat (within a - b of its centre)
    area = 1.0 / (math.pi * 20.0**2)
    got = pixel_fraction([20.0, 20.0], [0.0, 5.0], [(0.0, 0.0), (1.0, 2.0)])
    np.testing.assert_allclose(got, area, rtol=TOL["roundoff_long"])


@pytest.mark.parametrize(("a", "b"), [(1.5, 1.0), (3.0, 0.5), (0.2, 2.5), (0.7, 0.7)])
def test_the_pixels_around_a_spot_hold_all_of_it(a, b):
    k = np.arange(-7, 8)
    x, y = np.meshgrid(k, k)
    centre = (0.3, -0.2)
    shares = pixel_fraction(a, b, np.stack([centre[0] - x, centre[1] - y], -1))
    assert float(shares.sum()) == pytest.approx(1.0, abs=TOL["roundoff_long"])


@pytest.mark.parametrize(("a", "b"), [(0.1, 0.4), (0.7, 0.2), (1.3, 1.1), (4.0, 0.5)])
def test_the_peak_pixel_phases_are_the_pixel_centre_and_corner(a, b, rng):
    best, worst = peak_pixel_fraction(a, b)
    tol = ENVELOPE_TOL["supersampled_abs"]
    assert float(best) == pytest.approx(supersampled_fraction(a, b, (0.0, 0.0)), abs=tol)
    assert float(worst) == pytest.approx(supersampled_fraction(a, b, (0.5, 0.5)), abs=tol)
    # at any phase the brightest pixel of the spot holds between the two (Anderson's
    # theorem for a radially non-increasing spot): 200 random phases, the 5 x 5 pixels
    phase = rng.uniform(-0.5, 0.5, (200, 1, 1, 2))
    k = np.arange(-2, 3)
    grid = np.stack(np.meshgrid(k, k), -1)
    brightest = pixel_fraction(a, b, phase - grid).max(axis=(1, 2))
    assert brightest.max() <= float(best) + tol
    assert brightest.min() >= float(worst) - tol


def test_pixel_fraction_refuses_bad_radii_and_offsets():
    for radius, blur in ((-0.1, 0.0), (0.1, math.nan), (math.inf, 0.1)):
        with pytest.raises(ValueError, match=r"pixel_fraction\(\): radius_px and blur_radius_px"):
            pixel_fraction(radius, blur)
    with pytest.raises(ValueError, match=r"offset_px has shape \(3,\); expected finite"):
        pixel_fraction(0.5, 0.5, (0.0, 0.0, 0.0))


def test_the_blur_circle_is_the_gaussian_thin_lens():
    cam = SENSOR.camera
    f = cam.pixel_pitch * cam.fl
    r = np.array([1.0, 3.0, 10.0, 100.0, 1000.0])
    # image distances 1/v = 1/f - 1/D; the cone through the pupil D_p crosses the sensor
    # (at the focus distance's image) in a disc of diameter D_p |v_s - v| / v
    v, v_s = 1.0 / (1.0 / f - 1.0 / r), 1.0 / (1.0 / f - 1.0 / cam.focus_distance)
    radius_px = 0.5 * (f / cam.f_number) * np.abs(v_s - v) / v / cam.pixel_pitch
    np.testing.assert_allclose(blur_radius_px(cam, r), radius_px, rtol=TOL["blur_diameter_rel"])
    assert float(blur_radius_px(cam, cam.focus_distance)) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match=r"blur_radius_px\(\): range_m is"):
        blur_radius_px(cam, [10.0, 0.0])


@pytest.mark.parametrize(
    ("radius", "range_m"), [(0.23, 300.0), (0.69, 100.0), (0.1, 500.0), (2.0, 20.0)]
)
def test_the_spot_on_a_pixel_holds_the_lens_diffraction(radius, range_m):
    """``pixel_fraction`` with the camera's diffraction (``sigma_px``) against the exact
    convolution of the lit disc, the defocus disc and the Gaussian (a Monte Carlo of 4e5
    points), at the best, an edge, an inner and the worst pixel phase; ``spot_blur_px`` is
    the extent of both blurs as one disc of their second moment."""
    cam = SENSOR.camera
    assert cam.diffraction
    b, s = float(blur_radius_px(cam, range_m)), cam.blur_sigma_px(850.0)
    assert float(spot_blur_px(cam, range_m)) == pytest.approx(math.sqrt(b * b + 4 * s * s))
    plain = dataclasses.replace(cam, diffraction=False)
    assert float(spot_blur_px(plain, range_m)) == float(blur_radius_px(cam, range_m))
    rng = np.random.default_rng(3)
    n = 400_000

    def disc(rad):
        r, a = rad * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
        return r * np.cos(a), r * np.sin(a)

    (x1, y1), (x2, y2) = disc(radius), disc(b)
    x, y = x1 + x2 + s * rng.standard_normal(n), y1 + y2 + s * rng.standard_normal(n)
    for off in ((0.0, 0.0), (0.5, 0.0), (0.25, 0.1), (0.5, 0.5)):
        exact = np.mean((np.abs(x + off[0]) < 0.5) & (np.abs(y + off[1]) < 0.5))
        got = float(pixel_fraction(radius, b, off, sigma_px=s))
        assert got == pytest.approx(exact, abs=TOL["blurred_pixel_fraction"]), off
        without = float(pixel_fraction(radius, b, off))
        if off == (0.0, 0.0) and radius < 0.4:  # a far spot: the diffraction matters
            assert abs(without - exact) > 2 * TOL["blurred_pixel_fraction"]
    with pytest.raises(ValueError, match="sigma_px"):
        pixel_fraction(radius, b, (0.0, 0.0), sigma_px=-1.0)


# -- the sun on the plate and the exposure cap ------------------------------------------


@pytest.mark.parametrize(
    ("sensor_name", "incidence_deg", "reflectance"),
    [("oe", 0.0, 0.03), ("oe", 60.0, 0.03), ("oe-cw", 45.0, 0.2), ("dart", 0.0, 0.5)],
)
def test_plate_sun_is_the_lambertian_radiance_through_the_pupil(
    sensor_name, incidence_deg, reflectance
):
    sensor = shipped_sensor(sensor_name)
    rho = {808.0: reflectance, 850.0: reflectance}
    got = plate_sun_e_per_s(sensor, incidence_deg=incidence_deg, reflectance=rho)
    reference = lambertian_plate_e_per_s(
        sensor,
        reflectance=reflectance,
        incidence_deg=incidence_deg,
        bandwidth_nm=sensor.filter_bandwidth_nm,
    )
    assert got == pytest.approx(reference, rel=TOL["roundoff_chain"])


def test_plate_sun_grows_with_the_band_and_not_with_the_focal_length():
    base = plate_sun_e_per_s(SENSOR)
    for bandwidth in (1.0, 8.0, 20.0):
        wider, _ = vary_sensor(SENSOR, "filter.bandwidth_nm", bandwidth)
        ratio = plate_sun_e_per_s(wider) / base
        assert ratio == pytest.approx(bandwidth / SENSOR.filter_bandwidth_nm, rel=TOL["roundoff"])
    # at one f-number the pupil's area and the pixel's solid angle go as f^2 and 1 / f^2
    longer, _ = vary_sensor(SENSOR, "camera.focal_length_mm", 50.0)
    assert longer.camera.pupil_diameter == pytest.approx(0.05 / SENSOR.camera.f_number)
    assert plate_sun_e_per_s(longer) == pytest.approx(base, rel=TOL["roundoff_chain"])
    assert plate_sun_e_per_s(SENSOR, incidence_deg=90.0) == 0.0
    with pytest.raises(ValueError, match=r"plate_sun_e_per_s\(\): incidence_deg is 91"):
        plate_sun_e_per_s(SENSOR, incidence_deg=91.0)


def test_the_exposure_cap_is_the_shorter_of_the_gate_and_the_sun_cap():
    """Plates from 1% to 80% reflectance (no face behind them): the default's 10 ms gate
    caps the darker ones, the sun (0.8 of the full well over the plate's rate, so 1 / rate)
    the brighter, at every range."""
    im = SENSOR.imager
    gate = min(laser.max_gate_s for laser in SENSOR.lasers.values())
    criteria = OctCriteria()
    rhos = [0.01, 0.03, 0.1, 0.2, 0.4, 0.8]
    r = [3.0, 30.0, 300.0, 1000.0]
    ds = envelope(SENSOR, ranges_m=r, face="none", vary=("plate.reflectance", rhos))
    rate = np.array(
        [
            lambertian_plate_e_per_s(
                SENSOR, reflectance=rho, incidence_deg=0.0, bandwidth_nm=SENSOR.filter_bandwidth_nm
            )
            for rho in rhos
        ]
    )
    sun_cap = FULL_WELL_FRACTION * im.full_well / rate
    assert sun_cap[0] > gate > sun_cap[-1]  # both rules bind over these plates
    cap = np.minimum(gate, sun_cap)
    assert_close(ds["sun_e_per_s"], rate[:, None], TOL["roundoff_chain"])  # the plate alone
    assert_close(ds["exposure_cap_s"], cap[:, None], TOL["roundoff_chain"])
    assert_close(ds["sun_e"], (rate * cap)[:, None], TOL["roundoff_chain"])
    capped = sun_cap < gate
    # where the sun caps it, the sun fills 0.8 of the well and the cap goes as 1 / rho
    np.testing.assert_allclose(
        ds["sun_e"].values[capped], FULL_WELL_FRACTION * im.full_well, rtol=TOL["roundoff"]
    )
    cap_rho = ds["exposure_cap_s"].values[capped] * np.array(rhos)[capped, None]
    np.testing.assert_allclose(cap_rho, cap_rho[0, 0], rtol=TOL["roundoff_chain"])
    # the spot's electrons go with the exposure (a fixed power): as the cap
    spot = ds["spot_e"].values  # (value, range, role)
    assert_close(spot / spot[:1], (cap / cap[0])[:, None, None], TOL["roundoff_chain"])
    threshold = [
        threshold_by_hand(im, s, t, criteria) for s, t in zip(rate * cap, cap, strict=True)
    ]
    assert_close(ds["threshold_dn"], np.array(threshold, float)[:, None], 0.0)
    # the cap's fraction of the well is a parameter: where the sun caps, the cap scales
    half = envelope(SENSOR, ranges_m=[30.0], face="none", full_well_fraction=0.4,
                    plate_reflectance={808.0: 0.8, 850.0: 0.8})  # fmt: skip
    assert float(half["exposure_cap_s"][0]) == pytest.approx(0.5 * cap[-1], rel=TOL["roundoff"])


def test_without_sun_the_gate_is_the_cap_and_the_threshold_the_imager_noise():
    im = SENSOR.imager
    ds = envelope(SENSOR, ranges_m=[30.0, 1000.0], sun_incidence_deg=90.0)
    gate = min(laser.max_gate_s for laser in SENSOR.lasers.values())
    np.testing.assert_array_equal(ds["exposure_cap_s"], gate)
    np.testing.assert_array_equal(ds["sun_e"], 0.0)
    np.testing.assert_array_equal(
        ds["threshold_dn"], threshold_by_hand(im, 0.0, gate, OctCriteria())
    )


def test_the_face_behind_the_plate_enters_where_the_plate_is_narrower_than_the_spots():
    r = np.geomspace(1.0, 1000.0, 60)
    ds = envelope(SENSOR, ranges_m=r)  # the MLI face behind the plates
    share = ds["face_share"].values
    plate, face = float(ds["plate_sun_e_per_s"]), float(ds["face_sun_e_per_s"])
    assert face > 10 * plate  # sunlit MLI near the mirror direction
    # near, the plate covers every pixel a spot reaches; far, a pixel holds no plate
    assert share[0] == 0.0 and share[-1] > 0.99
    assert (np.diff(share) >= 0).all()
    np.testing.assert_allclose(
        ds["sun_e_per_s"], plate + share * (face - plate), rtol=TOL["roundoff_chain"]
    )
    gate = min(laser.max_gate_s for laser in SENSOR.lasers.values())
    cap = np.minimum(gate, FULL_WELL_FRACTION * SENSOR.imager.full_well / ds["sun_e_per_s"].values)
    np.testing.assert_allclose(ds["exposure_cap_s"], cap, rtol=TOL["roundoff_chain"])
    # a face of the plate's own material adds nothing, wherever it shows
    black = envelope(SENSOR, ranges_m=r, face="black")
    none = envelope(SENSOR, ranges_m=r, face="none")
    for name in ("sun_e_per_s", "exposure_cap_s", "threshold_dn", "margin"):
        np.testing.assert_allclose(black[name], none[name], rtol=TOL["roundoff_chain"])
    with pytest.raises(ValueError, match=r"envelope\(\): face is 'foil'; expected 'none' or one"):
        envelope(SENSOR, ranges_m=r, face="foil")


# -- the link budget scaled ---------------------------------------------------------------


def test_spot_electrons_are_linear_in_laser_power_and_gate():
    r = [3.0, 30.0, 300.0]
    powers = [5.0, 10.0, 40.0, 160.0]
    by_power = envelope(SENSOR, ranges_m=r, vary=("laser.power_w", powers))
    spot = by_power["spot_e"].values  # (value, range, role)
    ratio = (np.array(powers) / powers[0])[:, None, None]
    assert_close(spot / spot[:1], ratio, TOL["roundoff_chain"])
    assert_close(by_power["margin"] / by_power["margin"][0], ratio, TOL["roundoff_chain"])
    assert_close(by_power["threshold_dn"], by_power["threshold_dn"][0], 0.0)
    # gates below the plate's sun cap (39.5 ms; no face behind it): the exposure, so the
    # spot and the sun
    gates = [1e-3, 2e-3, 5e-3, 1e-2]
    by_gate = envelope(SENSOR, ranges_m=r, face="none", vary=("laser.gate_s", gates))
    assert_close(by_gate["exposure_cap_s"], np.array(gates)[:, None], 0.0)
    ratio = (np.array(gates) / gates[0])[:, None, None]
    assert_close(by_gate["spot_e"] / by_gate["spot_e"][0], ratio, TOL["roundoff_chain"])
    assert_close(by_gate["sun_e"] / by_gate["sun_e"][0], ratio[..., 0], TOL["roundoff_chain"])


# -- the derived columns and the limits ---------------------------------------------------


@pytest.mark.parametrize(
    ("condition", "near", "far"),
    [
        ([True, True, True, True, True], 1.0, 5.0),  # everywhere
        ([False, False, False, False, False], math.nan, math.nan),  # nowhere
        ([False, True, True, False, True], 2.0, 3.0),  # a hole: the run from the near edge
        ([True, False, True, True, True], 1.0, 1.0),
        ([False, False, True, True, True], 3.0, 5.0),  # from a near edge to the grid's end
        ([False, False, False, False, True], 5.0, 5.0),  # only the last range
        ([True, False, False, False, False], 1.0, 1.0),  # only the first
    ],
)
def test_envelope_limits_on_constructed_conditions(condition, near, far):
    got = envelope_limits(condition, [1.0, 2.0, 3.0, 4.0, 5.0])
    np.testing.assert_array_equal(got, (near, far))


def test_envelope_limits_broadcast_over_leading_axes_and_check_the_grid():
    condition = np.array(
        [[[True, True, False]], [[False, True, True]], [[False, False, False]]]
    )  # (3, 1, 3)
    near, far = envelope_limits(condition, [10.0, 20.0, 30.0])
    assert near.shape == far.shape == (3, 1)
    np.testing.assert_array_equal(near[:, 0], [10.0, 20.0, math.nan])
    np.testing.assert_array_equal(far[:, 0], [20.0, 30.0, math.nan])
    with pytest.raises(ValueError, match=r"envelope_limits\(\): condition has shape \(3,\)"):
        envelope_limits([True, True, True], [1.0, 2.0])


def test_the_margins_snr_and_acquisition_follow_their_definitions(default_envelope):
    ds, im, criteria = default_envelope, SENSOR.imager, OctCriteria()
    gain, threshold = im.gain, ds["threshold_dn"]  # per range (the sun where spots fall)
    cap, sun_e, peak = ds["exposure_cap_s"], ds["sun_e"], ds["peak_e_worst"]
    # docs/envelope.md: margin N g / T, the companion (the SRT pattern's brightest pixel)
    # N_srt g / (3 T) and the difference image's noise: read and dark twice, the sun twice,
    # the spot, quantisation
    xr.testing.assert_allclose(ds["margin"], peak * gain / threshold, rtol=TOL["roundoff"])
    xr.testing.assert_allclose(
        ds["companion_margin"],
        ds["srt_pattern_peak_e_worst"] * gain / (criteria.companion_factor * threshold),
        rtol=TOL["roundoff"],
    )
    # the pattern's brightest pixel is never dimmer than its dimmest reflector's own
    assert bool((ds["srt_pattern_peak_e_worst"] >= peak.sel(role="srt") * (1 - 1e-9)).all())
    var = 2 * im.read_noise**2 + 2 * im.dark_current * cap + 2 * sun_e + peak + 2 / (12 * gain**2)
    xr.testing.assert_allclose(ds["snr"], peak / np.sqrt(var), rtol=TOL["roundoff"])
    # the peak at each phase is the spot times its pixel share, the corner's the smaller
    np.testing.assert_allclose(
        ds["peak_e_best"], ds["spot_e"] * ds["peak_fraction_best"], rtol=TOL["roundoff"]
    )
    # (equal on a large spot's plateau, but for rounding)
    assert bool((ds["peak_e_worst"] <= ds["peak_e_best"] * (1 + TOL["roundoff_long"])).all())
    srt, lrt = ds["margin"].sel(role="srt") >= 1, ds["margin"].sel(role="lrt") >= 1
    np.testing.assert_array_equal(ds["acquired"].sel(role="srt"), srt)
    np.testing.assert_array_equal(
        ds["acquired"].sel(role="lrt"), lrt & (ds["companion_margin"] >= 1)
    )
    np.testing.assert_array_equal(ds["tracked"], ds["margin"] >= 1)
    r = ds["range_m"].values
    for role in ("srt", "lrt"):
        for what in ("acquired", "tracked"):
            ok = ds[what].sel(role=role).values
            far = float(ds[f"max_{what}_range_m"].sel(role=role))
            i = int(np.flatnonzero(r == far)[0])
            assert ok[: i + 1].all() and (i == r.size - 1 or not ok[i + 1])


def test_the_default_lrt_acquisition_ends_where_its_srt_companion_fades(default_envelope):
    """The LRT is bright enough well past its acquisition's end: the 3x-threshold SRT
    companion ends it (docs/envelope.md, the 500 m trade)."""
    ds = default_envelope
    r = ds["range_m"].values
    far = float(ds["max_acquired_range_m"].sel(role="lrt"))
    beyond = int(np.flatnonzero(r == far)[0]) + 1
    x = ds.isel(range_m=beyond)
    assert float(x["companion_margin"]) < 1.0
    assert float(x["margin"].sel(role="lrt")) > 1.0
    assert float(ds["max_tracked_range_m"].sel(role="lrt")) > far


#: docs/envelope.md, "The 500 m trade": the changes that carry LRT acquisition to 500 m.
DESIGN_500_M = (("plate.margin_m", 0.4), ("srt.aperture_m", 0.0381), ("srt.divergence_rad", 0.02))


def test_the_500_m_design_acquires_the_lrt_to_500_m_and_no_one_change_does():
    r = parse_ranges("1:500:100")  # ends at 500 m exactly
    design = SENSOR
    for key, value in DESIGN_500_M:
        design, _ = vary_sensor(design, key, value)
    ds = envelope(design, ranges_m=r)
    np.testing.assert_array_equal(ds["min_acquired_range_m"], [1.0, 1.0])
    assert float(ds["max_acquired_range_m"].sel(role="lrt")) == 500.0  # the LRT, with its SRT
    for key, value in DESIGN_500_M:
        alone = envelope(vary_sensor(SENSOR, key, value)[0], ranges_m=r)
        assert float(alone["max_acquired_range_m"].sel(role="lrt")) < 400.0, key


@pytest.mark.parametrize(
    ("key", "values", "sign"),
    [
        ("laser.power_w", [5.0, 10.0, 20.0, 40.0, 80.0, 160.0], +1),
        ("srt.aperture_m", [0.0127, 0.0254, 0.0381, 0.0508], +1),
        ("filter.bandwidth_nm", [1.0, 4.0, 10.0, 40.0], -1),  # more sun, a higher threshold
    ],
)
def test_the_acquired_range_moves_one_way_under_vary(key, values, sign):
    ds = envelope(SENSOR, ranges_m=np.geomspace(1.0, 1000.0, 80), vary=(key, values))
    for role in ("srt", "lrt"):
        far = ds["max_acquired_range_m"].sel(role=role).values
        assert np.isfinite(far).all()
        assert (sign * np.diff(far) >= 0).all(), (role, far)
    lrt = ds["max_acquired_range_m"].sel(role="lrt").values
    assert lrt[-1] != lrt[0]  # the key matters over these values


def test_a_vary_dataset_holds_each_value_as_its_own_envelope():
    values = [10.0, 40.0]
    ds = envelope(SENSOR, ranges_m=[10.0, 100.0], vary=("laser.power_w", values))
    assert ds["margin"].dims == ("value", "range_m", "role")
    assert ds.attrs["vary_key"] == "laser.power_w"
    np.testing.assert_array_equal(ds["value"], values)
    for v in values:
        alone = envelope(vary_sensor(SENSOR, "laser.power_w", v)[0], ranges_m=[10.0, 100.0])
        xr.testing.assert_allclose(
            ds["margin"].sel(value=v, drop=True), alone["margin"], rtol=TOL["roundoff"]
        )


# -- what the command and the functions take ----------------------------------------------


def test_parse_vary_reads_a_key_and_its_values():
    assert parse_vary("laser.power_w=1,2,4") == ("laser.power_w", (1.0, 2.0, 4.0))
    assert parse_vary(" srt.divergence_rad = 0.01 , 0.02") == ("srt.divergence_rad", (0.01, 0.02))
    for key, (_, _, low, high, _, high_open) in VARY_KEYS.items():
        inside = high if not high_open else 0.5 * (low + high)
        assert parse_vary(f"{key}={inside!r}") == (key, (inside,))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("laser.pwr=1,2", r"unknown key 'laser.pwr'; the keys are laser.power_w, laser.gate_s"),
        ("laser.power_w", r"'laser.power_w' is not KEY=V1,V2,\.\.\."),
        ("laser.power_w=", r"laser.power_w = ''; expected numbers separated by commas"),
        ("laser.power_w=1,,2", r"expected numbers separated by commas"),
        ("laser.power_w=1,x", r"laser.power_w = 'x' is not a number"),
        ("laser.power_w=0", r"laser.power_w = '0'; expected \(0, 1000\] W"),
        ("laser.power_w=-2", r"laser.power_w = '-2'; expected \(0, 1000\] W"),
        ("laser.gate_s=nan", r"laser.gate_s = 'nan'; expected \(0, 0.05\] s"),
        ("laser.gate_s=0.06", r"laser.gate_s = '0.06'; expected \(0, 0.05\] s"),
        ("plate.reflectance=1.5", r"plate.reflectance = '1.5'; expected \(0, 1\]"),
        ("srt.divergence_rad=0.3", r"srt.divergence_rad = '0.3'; expected \[1e-05, 0.3\) rad"),
        ("laser.power_w=2,2.0", r"values repeat"),
    ],
)
def test_parse_vary_refuses_with_a_message_naming_what_is_wrong(text, match):
    with pytest.raises(ValueError, match=match):
        parse_vary(text)


def test_parse_ranges_reads_a_geometric_grid_or_a_list():
    np.testing.assert_allclose(parse_ranges("1:1000:200"), DEFAULT_RANGES_M, rtol=TOL["roundoff"])
    np.testing.assert_array_equal(parse_ranges("3, 30,300"), [3.0, 30.0, 300.0])
    assert parse_ranges("1:500:7")[-1] == 500.0  # the last range is the grid's end


@pytest.mark.parametrize(
    "text",
    ["0:10:5", "10:1:5", "1:10:1", "1:10:20000", "1:10", "1:inf:5", "a,b", "1:10:2.5", ""],
)
def test_parse_ranges_refuses_a_malformed_grid(text):
    with pytest.raises(ValueError, match=r"ranges: .*expected FIRST:LAST:N \(0 < FIRST < LAST"):
        parse_ranges(text)


@pytest.mark.parametrize(
    ("text", "match"), [("3,2,1", "must increase strictly"), ("-1,2", "finite ranges > 0 m")]
)
def test_parse_ranges_refuses_ranges_out_of_order_or_not_positive(text, match):
    with pytest.raises(ValueError, match=match):
        parse_ranges(text)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(vary=("nope", [1.0])), r"unknown key 'nope'"),
        (dict(vary=("laser.power_w", [])), r"laser.power_w has no values"),
        (dict(vary="laser.power_w"), r"vary is 'laser.power_w'; expected \(key, values\)"),
        (dict(tilt_deg=61.0), r"envelope\(\): tilt_deg is 61.0; expected 0 to 60"),
        (dict(sun_incidence_deg=-1.0), r"sun_incidence_deg is -1.0; expected 0 to 90"),
        (dict(ranges_m=[]), r"ranges_m has 0 values"),
    ],
)
def test_envelope_refuses_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        envelope(SENSOR, **kwargs)


CLI = pytest.mark.xdist_group("envelope_cli")
FEW_RANGES = "1:1000:40"


@CLI
def test_the_command_writes_its_files_and_refuses_a_used_folder(tmp_path):
    out = tmp_path / "env"
    result = runner.invoke(app, ["envelope", "--out", str(out), "--ranges", FEW_RANGES])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == sorted(ENVELOPE_FILES)
    # it prints the library's table; the NetCDF is the library's envelope, and the sensor
    # written gives it again
    expected = envelope(SENSOR, ranges_m=parse_ranges(FEW_RANGES))
    assert envelope_table(expected) in result.output
    with xr.open_dataset(out / "envelope.nc", engine="h5netcdf") as saved:
        xr.testing.assert_allclose(saved["margin"], expected["margin"], rtol=TOL["roundoff"])
        assert saved.attrs["sensor"] == SENSOR.provenance()
    again = envelope(load_sensor(out / "sensor.toml"), ranges_m=parse_ranges(FEW_RANGES))
    xr.testing.assert_allclose(again["margin"], expected["margin"], rtol=TOL["roundoff"])
    # a second run into the folder is refused and leaves it as it was
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    result = runner.invoke(app, ["envelope", "--out", str(out), "--ranges", FEW_RANGES])
    assert result.exit_code == 2
    assert "exists and is not empty" in result.output and "--overwrite" in result.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # so is a folder holding someone else's file, which --overwrite keeps
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    result = runner.invoke(app, ["envelope", "--out", str(other), "--ranges", FEW_RANGES])
    assert result.exit_code == 2 and [p.name for p in other.iterdir()] == ["notes.txt"]
    result = runner.invoke(
        app, ["envelope", "--out", str(other), "--ranges", FEW_RANGES, "--overwrite"]
    )
    assert result.exit_code == 0, result.output
    assert (other / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in other.iterdir()) == sorted([*ENVELOPE_FILES, "notes.txt"])


@CLI
def test_the_command_varies_a_key_and_refuses_a_bad_one(tmp_path):
    out = tmp_path / "vary"
    result = runner.invoke(
        app,
        ["envelope", "--out", str(out), "--ranges", FEW_RANGES, "--vary", "laser.power_w=10,40"],
    )
    assert result.exit_code == 0, result.output
    varied = envelope(SENSOR, ranges_m=parse_ranges(FEW_RANGES), vary=("laser.power_w", [10, 40]))
    assert envelope_table(varied) in result.output
    assert "| laser.power_w |" in result.output
    with xr.open_dataset(out / "envelope.nc", engine="h5netcdf") as saved:
        np.testing.assert_array_equal(saved["value"], [10.0, 40.0])
    for bad, named in (("laser.pwr=1,2", "'laser.pwr'"), ("srt.aperture_m=-1", "srt.aperture_m")):
        fresh = tmp_path / "bad"
        result = runner.invoke(app, ["envelope", "--out", str(fresh), "--vary", bad])
        assert result.exit_code != 0
        assert named in result.output and "--vary" in result.output
        assert not fresh.exists()  # refused before any work
    result = runner.invoke(app, ["envelope", "--out", str(tmp_path / "r"), "--ranges", "9:1:3"])
    assert result.exit_code == 2 and "--ranges '9:1:3'; expected FIRST:LAST:N" in result.output
    # the mean phase: the library's, and a misspelt one refused before any work
    out = tmp_path / "mean"
    result = runner.invoke(
        app, ["envelope", "--out", str(out), "--ranges", FEW_RANGES, "--phase", "mean"]
    )
    assert result.exit_code == 0, result.output
    mean = envelope(SENSOR, ranges_m=parse_ranges(FEW_RANGES), phase="mean")
    assert envelope_table(mean) in result.output
    assert "the mean over the pixel phase" in result.output
    result = runner.invoke(app, ["envelope", "--out", str(tmp_path / "p"), "--phase", "typical"])
    assert result.exit_code != 0 and "phase is 'typical'" in result.output
    assert not (tmp_path / "p").exists()


# -- against a render ---------------------------------------------------------------------


def test_the_analytic_spots_and_sun_match_a_render_at_30_m():
    rows = check_envelope(SENSOR, ranges_m=(30.0,), spp=2, seed=1)
    alone = [row for row in rows if not row["merged"]]
    assert {row["name"][:3] for row in alone} == {"SRT", "LRT"}  # both targets measured
    tol = ENVELOPE_TOL["rendered_rel"]
    for row in alone:
        assert row["total_ratio"] == pytest.approx(1.0, rel=tol), row
        assert row["peak_ratio"] == pytest.approx(1.0, rel=tol), row
    assert rows[0]["sun_ratio"] == pytest.approx(1.0, rel=ENVELOPE_TOL["rendered_sun_rel"])
    worst = check_worst(rows)
    assert set(worst) == {"total", "peak", "plate sun"}
    assert all(abs(v - 1.0) <= tol for v in worst.values())


def test_docstring_examples_run():
    result = doctest.testmod(envelope_module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_a_varied_gate_is_a_sensor_the_description_accepts():
    """A longer gate lights more of the period: the duty follows it, so that the varied
    sensor passes the description's own gate rules (the pair's two exposures in 0.1 s)."""
    from avgsim.calibration.envelope import vary_sensor
    from avgsim.sim.description import sensor_from_dict

    for gate in (0.01, 0.02, 0.05):  # not below the shipped OCT's 5.2 ms at 300 m
        varied, _ = vary_sensor(SENSOR, "laser.gate_s", gate)
        loaded = sensor_from_dict(varied.to_dict())
        assert all(las.max_gate_s == gate for las in loaded.lasers.values())
        assert all(las.max_duty >= gate / 0.1 for las in loaded.lasers.values())
