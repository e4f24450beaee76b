"""OCT generation: the criteria in closed form, the DART-style fit, and a small generated
table whose physics is checked on frames the imager composes at its settings."""

import dataclasses
import math

import numpy as np
import pytest

from avgsim.calibration.oct_table import (
    OctCriteria,
    choose_settings,
    fit_deviation,
    fit_piecewise,
    generate_oct,
)
from avgsim.optics.imager import ImagerModel
from avgsim.pipeline.iload import default_iload
from avgsim.sim.truth import spot_boxes
from helpers import TOL

IL = default_iload()
IMAGER = ImagerModel()


def test_fit_piecewise_recovers_two_quadratics_and_respects_its_bounds():
    r = np.array([2.0, 5.0, 10.0, 30.0, 60.0, 100.0, 150.0, 300.0])
    lo, hi = np.array([1e-4, 0.02, 0.5]), np.array([-2e-5, 0.05, 3.0])
    v = np.where(r < 100.0, np.polyval(lo, r), np.polyval(hi, r))
    c = fit_piecewise(r, v)
    np.testing.assert_allclose(
        c[0], lo, rtol=TOL["roundoff_least_squares"], atol=TOL["roundoff_long"]
    )
    np.testing.assert_allclose(
        c[1], hi, rtol=TOL["roundoff_least_squares"], atol=TOL["roundoff_long"]
    )
    assert fit_deviation(r, v, c) < 1e-9
    dense = np.geomspace(r[0], r[-1], 500)

    def curve(p):
        return np.where(dense < 100.0, np.polyval(p[0], dense), np.polyval(p[1], dense))

    # a 1/R^2 column no quadratic follows: kept at or above / below it everywhere
    sizes = 2000.0 / r**2 + 1.0
    ref = np.interp(np.log(dense), np.log(r), sizes)
    assert np.all(curve(fit_piecewise(r, sizes, lower="column")) >= ref * (1 - 1e-6))
    assert np.all(curve(fit_piecewise(r, sizes, upper="column")) <= ref * (1 + 1e-6))
    # a hardware cap: an exposure that saturates at 20 ms from 150 m on is never fitted
    # above it, though the quadratic through its last three ranges (the exact, unbounded
    # fit of the far piece) peaks 28% above the cap between 150 and 300 m
    exposure = np.minimum(1e-6 * r**2, 0.02)
    capped = curve(fit_piecewise(r, exposure, upper=0.02))
    assert capped.max() <= 0.02 * (1 + 1e-6)
    far = np.polyfit(r[-3:], exposure[-3:], 2)
    assert np.polyval(far, -far[1] / (2 * far[0])) > 1.25 * 0.02  # the peak, by hand
    assert curve(fit_piecewise(r, exposure)).max() > 1.2 * 0.02  # unbounded, it overshoots


def signal_of(n, **values):
    base = {
        "srt_peak_e_per_j": 4e6,
        "srt_edge_e_per_j": 2e6,
        "lrt_peak_e_per_j": 5e6,
        "bg_sum_850_e_per_j": 2.0e9,
        "bg_sum_808_e_per_j": 2.5e9,
        "bg_max_850_e_per_j": 6e4,
        "sun_max_850_e_per_s": 3e6,
        "sun_max_808_e_per_s": 4e6,
    }
    base.update(values)
    return {k: np.full(n, v, float) for k, v in base.items()}


def test_choose_settings_meets_its_criteria_in_closed_form():
    """One range (30 m: both targets searched), P/t fixed by a 15 ms knee."""
    c = dataclasses.replace(OctCriteria(), knee_exposure_s=0.015)
    sig = signal_of(1)
    cols, achieved, margin = choose_settings(sig, np.array([30.0]), IL, IMAGER, c)
    P, t = cols["fg_power_w"][0], cols["exposure_s"][0]
    g = IMAGER.gain
    # the brightest searched spot (LRT, 5e6 e-/J) at 80% of full scale
    assert 5e6 * P * t * g + IMAGER.offset == pytest.approx(0.8 * 255.0)
    assert achieved[0] == pytest.approx(0.8)
    assert P / t == pytest.approx(c.max_power_w / 0.015)
    # background power: the non-retro background's electrons equal in both exposures
    assert cols["bg_power_w"][0] * 2.5e9 == pytest.approx(P * 2.0e9)
    # threshold: 5 sigma of the difference at the brightest background pixel (each
    # frame sees the sun through both bands; its background counted at most at full well:
    # a saturated pixel is noiseless)
    fw = IMAGER.full_well
    sun = (3e6 + 4e6) * t
    b = min(sun + 6e4 * t * P, fw) + min(sun + 6e4 * t * cols["bg_power_w"][0], fw)
    var = 2 * 13.0**2 + 2 * 125.0 * t + b
    sigma = math.sqrt(g**2 * var + 2 / 12)
    assert cols["threshold_dn"][0] == max(4, math.ceil(5 * sigma))
    factor = OctCriteria().companion_factor
    assert margin[0] == pytest.approx(2e6 * P * t * g / (factor * cols["threshold_dn"][0]))


def test_the_sun_where_the_spots_lie_caps_the_exposure():
    """At 150 m (LRT searched, the companion faint) the energy the companion needs is more
    than the full power can give inside the exposure that keeps the plate under the spots at
    80% of the full well: the exposure stops there, and the shortfall is reported."""
    c = dataclasses.replace(
        OctCriteria(), max_power_w=2.0, knee_exposure_s=0.015, max_exposure_s=0.05
    )  # a 2 W laser gated at 50 ms (oe-cw's)
    plate = 4.0e5  # e-/s at each band on the pixels a spot can fall on
    sig = signal_of(1, srt_edge_e_per_j=2e3, lrt_peak_e_per_j=2e4,
                    spot_sun_max_850_e_per_s=plate, spot_sun_max_808_e_per_s=plate)  # fmt: skip
    cols, _, margin = choose_settings(sig, np.array([150.0]), IL, IMAGER, c)
    cap = 0.8 * IMAGER.full_well / (2 * plate)  # both bands in each exposure
    assert cols["fg_power_w"][0] == c.max_power_w
    assert cols["exposure_s"][0] == pytest.approx(cap)
    assert margin[0] < 1.0
    # without the sun there, the laser's gate is the limit
    dark = signal_of(1, srt_edge_e_per_j=2e3, lrt_peak_e_per_j=2e4,
                     spot_sun_max_850_e_per_s=0.0, spot_sun_max_808_e_per_s=0.0)  # fmt: skip
    cols, _, _ = choose_settings(dark, np.array([150.0]), IL, IMAGER, c)
    assert cols["exposure_s"][0] == pytest.approx(0.05)


@pytest.mark.parametrize("edge", [2e4, 1e6, 1e7])  # near, affordable, frame
def test_the_threshold_is_as_high_as_the_spots_afford(edge):
    """The frame's brightest background (a sunlit MLI glint) sets the threshold where the
    spots afford it; where they do not it comes down, never below the noise where the
    spots lie. The two thresholds and the affordable one, by hand."""
    c = dataclasses.replace(OctCriteria(), knee_exposure_s=0.015)
    sig = signal_of(1, srt_edge_e_per_j=edge, srt_dim_edge_e_per_j=edge,
                    lrt_dim_edge_e_per_j=10 * edge, sun_max_850_e_per_s=3e7,
                    sun_max_808_e_per_s=4e7, spot_sun_max_850_e_per_s=2e4,
                    spot_sun_max_808_e_per_s=2.7e4, bg_max_850_e_per_j=6e2)  # fmt: skip
    cols, _, _ = choose_settings(sig, np.array([60.0]), IL, IMAGER, c)
    P, t, bgp = cols["fg_power_w"][0], cols["exposure_s"][0], cols["bg_power_w"][0]
    g, fw = IMAGER.gain, IMAGER.full_well

    def k_sigma(sun_rate):
        b = sum(min(sun_rate * t + 6e2 * t * p, fw) for p in (P, bgp))
        return max(4, math.ceil(5 * math.sqrt(g**2 * (2 * 13.0**2 + 2 * 125.0 * t + b) + 2 / 12)))

    near, frame = k_sigma(4.7e4), k_sigma(7e7)
    afford = math.floor(edge * P * t * g / c.companion_factor)
    assert near < frame
    assert cols["threshold_dn"][0] == max(near, min(frame, afford))


def test_the_cap_and_threshold_rules_in_closed_form():
    from avgsim.calibration.oct_table import difference_threshold_dn, exposure_cap_s

    fw = IMAGER.full_well
    assert exposure_cap_s(IMAGER, 1e6) == pytest.approx(0.8 * fw / 1e6)
    assert exposure_cap_s(IMAGER, 1e6, laser_e_per_j=1e5, power_w=10.0) == pytest.approx(
        0.8 * fw / 2e6
    )
    assert exposure_cap_s(IMAGER, 0.0) == math.inf
    np.testing.assert_allclose(exposure_cap_s(IMAGER, [1e6, 2e6], fraction=0.5),
                               [0.5 * fw / 1e6, 0.25 * fw / 1e6])  # fmt: skip
    g = IMAGER.gain
    for b, t in ((0.0, 1e-3), (2000.0, 0.01), (5e4, 0.01)):
        var = 2 * 13.0**2 + 2 * 125.0 * t + 2 * min(b, fw)  # a saturated pixel: a full well
        expected = max(4, math.ceil(5 * math.sqrt(g**2 * var + 2 / 12)))
        assert difference_threshold_dn(IMAGER, b, t) == expected
        assert difference_threshold_dn(IMAGER, (b, b), t) == expected
    assert difference_threshold_dn(IMAGER, 0.0, 1e-3, min_dn=7) == 7


def test_the_companion_lifts_the_energy_where_the_srt_is_faint():
    c = dataclasses.replace(OctCriteria(), knee_exposure_s=0.015)
    faint = signal_of(1, srt_edge_e_per_j=1e5)  # 50x dimmer than the LRT at the edge
    _, achieved, margin = choose_settings(faint, np.array([60.0]), IL, IMAGER, c)
    assert achieved[0] > 1.0  # the LRT saturates so that the SRT spot is seen
    assert margin[0] == pytest.approx(1.0)
    # below 8 m only the SRT is searched: no companion
    _, achieved, margin = choose_settings(faint, np.array([5.0]), IL, IMAGER, c)
    assert achieved[0] == pytest.approx(0.8) and np.isnan(margin[0])


# One small table (5, 20, 60 m) serves the tests below: the xdist group keeps them on one
# worker, which generates it once. The demo's scene (metal-backed cubes, MLI face, sun) as
# the signal stage renders it (its own 2 rays per pixel, spots to 2%); the size and
# validation acquisitions at one ray per pixel off the spots and spot totals to 8% (the
# tilt study's): the spot sizes they measure change 4-100x between the table's ranges. The
# sizes at one tilt (12 deg, where a reflector's spots differ most), not also face on; the
# scene's sun phase (45 deg) alone, not also the sun behind the sensor (half the signal and
# validation renders).
GENERATED = pytest.mark.xdist_group("oct_small_table")


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    from avgsim.sim.config import ApproachConfig

    crit = dataclasses.replace(
        OctCriteria(), size_tilts_deg=(12.0,), size_tilt_azimuths_deg=(45.0,),
        signal_rel_error=0.08, sun_phases_deg=(),
    )  # fmt: skip
    return generate_oct(
        tmp_path_factory.mktemp("oct"),
        config=ApproachConfig(spp=1, spot_rel_error=0.08),
        ranges=(5.0, 20.0, 60.0),
        criteria=crit,
        validation_poses=2,  # one pose at each of the two mid-ranges
        workers=0,
    )


@pytest.mark.slow
@GENERATED
def test_farther_ranges_need_more_laser_energy(small):
    t = small.table
    energy = t.columns["fg_power_w"] * t.columns["exposure_s"]
    assert np.all(np.diff(energy) > 0)
    assert np.all(np.diff(t.columns["fg_power_w"]) > 0)


@pytest.mark.slow
@GENERATED
def test_spots_shrink_with_range_and_each_gate_is_ordered(small):
    t = small.table
    for role in ("srt", "lrt"):
        assert np.all(np.diff(t.columns[f"{role}_spot_max"]) < 0)
        assert np.all(t.columns[f"{role}_spot_min"] <= t.columns[f"{role}_spot_max"])


@pytest.mark.slow
@GENERATED
def test_the_fitted_table_acquires_every_validation_pose(small):
    assert small.success_rate == 1.0 and small.envelope_m == 60.0


@pytest.mark.slow
@GENERATED
def test_the_table_files_are_written_and_the_fitted_one_loads(small):
    from avgsim.pipeline.iload import Iload

    for name in ("iload_oct.toml", "iload_oct_fitted.toml", "oct.png", "summary.md"):
        assert (small.out / name).is_file()
    text = (small.out / "iload_oct_fitted.toml").read_text()
    assert Iload.from_toml(text).oct == small.fitted  # the file is a loadable ILOAD


def composed_difference(il, r, sun, *, spp, **change):
    """fg - bg of a frame pair composed at the table's settings at range r (changed by
    ``change``), rendered independently of how they were chosen, and the mask of the lit
    face pixels outside the reflector boxes (3 px of margin). The spots, which the mask
    leaves out, are rendered at the cheapest adaptive settings (totals to 50%, batches of
    2 rays per pixel)."""
    from avgsim.calibration.tasks import tilted_pose
    from avgsim.pipeline.sensor import ImagingRequest
    from avgsim.sim.config import ApproachConfig

    s = il.settings(r)
    R, t = tilted_pose(r, 0.0)
    request = ImagingRequest(0.0, s.fg_power_w, s.bg_power_w, s.exposure_s, s.threshold_dn)
    request = dataclasses.replace(request, **change)
    cfg = ApproachConfig(spp=spp, sun=sun, spot_rel_error=0.5, spot_batch_spp=2)
    src = cfg.frame_source(il)
    fg, bg = src(request, (R, t))
    face = fg > IMAGER.offset  # lit
    for x0, y0, x1, y1 in spot_boxes(src.truth, R, t):
        face[max(y0 - 3, 0) : y1 + 4, max(x0 - 3, 0) : x1 + 4] = False
    return fg.astype(float) - bg, face, fg, s


@pytest.mark.slow
@GENERATED
def test_the_background_power_nulls_the_laser_lit_face(small):
    """Without sun, at 5 m and 20x the table's exposure (the null is a ratio of powers,
    whatever the exposure; at its own exposure the face is a fraction of a DN), the
    laser-lit face (~30 DN above the offset, ~700,000 pixels) averages to zero in the
    difference with the table's background power (measured: 0.2% of the face's signal),
    and not with the foreground's (the face returns more at 808 nm: measured -16%). One ray
    per pixel: the render noise of a mean over so many pixels is far below 1%."""
    il = small.iload
    long = {"exposure_s": 20 * il.settings(5.0).exposure_s}
    d, face, fg, s = composed_difference(il, 5.0, False, spp=1, **long)
    signal = (fg[face] - IMAGER.offset).mean()
    assert face.sum() > 100_000 and signal > 1.0
    assert abs(d[face].mean()) < 0.05 * signal
    d_equal, face, *_ = composed_difference(il, 5.0, False, spp=1, bg_power_w=s.fg_power_w, **long)
    assert d_equal[face].mean() < -0.1 * signal  # without the null: 808 nm background left


@pytest.mark.slow
@GENERATED
def test_the_threshold_keeps_the_sunlit_face_dark(small):
    """With the sun (brighter at 808 nm than at 850 nm, so the difference there is
    negative), no face pixel outside the reflector boxes is lit above the table's threshold
    at 20 m (4 rays per pixel, as the sensor's frames are rendered)."""
    d, face, _, s = composed_difference(small.iload, 20.0, True, spp=4)
    assert np.count_nonzero(d[face] > s.threshold_dn) <= 2


@pytest.mark.parametrize("phase_deg, tilt_deg", [(0.0, 0.0), (0.0, 1.0), (45.0, 0.0), (0.0, 3.0)])
def test_the_sun_glares_only_with_the_sensor_inside_the_cubes_return(phase_deg, tilt_deg):
    """The reflectors return the sun toward it, spread over their largest return
    half-angle: the sensor is inside that cone (plus the sun's radius) when the angle at
    the target between the sun and the sensor is below it. With the sun along the
    target's boresight (phase 0), that angle is the tilt."""
    from avgsim.calibration.tasks import SUN_RADIUS_RAD, sun_glare, tilted_pose
    from avgsim.sim.config import ApproachConfig
    from avgsim.sim.description import default_sensor

    sensor = default_sensor()
    half = max(float(np.max(t.design["divergence_rad"])) for t in sensor.targets.values())
    cfg = ApproachConfig(sun_phase_deg=phase_deg)
    for azimuth in (0.0, 90.0, 200.0):
        R, t = tilted_pose(50.0, tilt_deg, azimuth)
        # the angle between the sun and the sensor, from the two directions by hand
        to_sun = -np.array(
            [math.cos(math.radians(phase_deg)), 0, math.sin(math.radians(phase_deg))]
        )
        to_sensor = -R.T @ t / np.linalg.norm(t)
        angle = math.acos(np.clip(to_sun @ to_sensor, -1, 1))
        assert sun_glare(sensor, cfg, R, t) == (angle < half + SUN_RADIUS_RAD)
    assert not sun_glare(sensor, ApproachConfig(sun=False), *tilted_pose(50.0, 0.0))


def test_the_sun_where_a_spot_can_fall_is_rendered_to_its_mean():
    """At 100 m, face-on, the sun 45 deg off the normal: the pixels a spot can fall on see
    the black plate (it reaches 5.5 px beyond the cubes there), and their brightest pixel,
    rendered to its mean, is the plate's Lambertian sun (``plate_sun_e_per_s``, both bands),
    where the frame's 2-ray render of those pixels is a draw of the MLI's and the plate's
    noise."""
    from avgsim.calibration.envelope import plate_sun_e_per_s
    from avgsim.calibration.tasks import neighbourhood_sun, spot_neighbourhood, tilted_pose
    from avgsim.sim.config import ApproachConfig
    from avgsim.sim.description import default_sensor

    sensor = default_sensor()
    cfg = ApproachConfig().replace(sun_phase_deg=45.0, seed=3)
    R, t = tilted_pose(100.0, 0.0, 45.0)
    got = neighbourhood_sun(sensor, cfg, R, t, spot_neighbourhood(sensor, R, t))
    want = plate_sun_e_per_s(sensor, incidence_deg=45.0)
    assert got["850"] + got["808"] == pytest.approx(want, rel=TOL["neighbourhood_sun_rel"])


@pytest.mark.parametrize("range_m", [3.0, 30.0, 300.0])
def test_the_spot_neighbourhood_is_the_aperture_and_blur_around_each_reflector(range_m):
    from avgsim.calibration.tasks import spot_neighbourhood, tilted_pose
    from avgsim.sim.description import default_sensor
    from avgsim.sim.truth import reflector_images

    sensor = default_sensor()
    cam = sensor.camera
    R, t = tilted_pose(range_m, 10.0, 30.0)
    near = spot_neighbourhood(sensor, R, t, roles=("lrt",))
    x, y, r_px = reflector_images(sensor, "lrt", R, t)
    blur = 0.5 * cam.fl * cam.pupil_diameter * abs(1 / range_m - 1 / cam.focus_distance)
    reach = r_px + blur + 1.0
    gy, gx = np.mgrid[: near.shape[0], : near.shape[1]]
    expected = np.zeros_like(near)
    for xi, yi in zip(x, y, strict=True):
        expected |= np.hypot(gx - xi, gy - yi) <= reach
    assert np.array_equal(near, expected)
    # where the discs lie inside the frame and apart: about pi reach^2 pixels each (lattice
    # counting, within a pixel of perimeter)
    h, w = near.shape
    inside = (x > reach) & (x < w - 1 - reach) & (y > reach) & (y < h - 1 - reach)
    apart = np.min(np.hypot(*(np.subtract.outer(v, v) + 1e9 * np.eye(len(v)) for v in (x, y))))
    if inside.all() and apart > 2 * reach + 2:
        n = len(x)
        assert abs(near.sum() - n * math.pi * reach**2) <= n * (2 * math.pi * reach + 4)
    else:  # overlapping or cut by the frame's edge: the union is at most the discs' sum
        assert near.sum() <= len(x) * (math.pi * reach**2 + 2 * math.pi * reach + 4)


def test_a_pose_is_right_within_its_bound_where_the_attitude_is_unobservable():
    """tasks.pose_correct: where the cycle's attitude bound is at most 5 deg, the fixed rule
    (5% range, 5 deg); above it, range within 5%, bearing and attitude within 3 sigma of
    their bounds (the bearing never asked below a tenth of a pixel)."""
    from avgsim.calibration.tasks import bearing_error_deg, pose_correct

    pixel = 0.0157  # deg: 1 px at FL 3643
    seen = {"attitude_crlb_deg": 1.0, "bearing_crlb_deg": 1e-4, "bearing_error_deg": 0.0}
    assert pose_correct(0.01, 4.9, seen, pixel)
    assert not pose_correct(0.01, 5.1, seen, pixel)
    assert not pose_correct(0.06, 1.0, seen, pixel)
    blind = {"attitude_crlb_deg": 8.0, "bearing_crlb_deg": 1e-4, "bearing_error_deg": 1e-3}
    assert pose_correct(0.01, 20.0, blind, pixel)  # 20 < 3 x 8
    assert not pose_correct(0.01, 25.0, blind, pixel)
    assert not pose_correct(0.06, 1.0, blind, pixel)
    assert not pose_correct(0.01, 1.0, {**blind, "bearing_error_deg": 0.01}, pixel)
    assert pose_correct(
        0.01, 1.0, {**blind, "bearing_crlb_deg": 0.004, "bearing_error_deg": 0.01}, pixel
    )
    # no bound (no triple seen whole): the fixed rule
    none = dict.fromkeys(seen, math.nan)
    assert pose_correct(0.01, 4.0, none, pixel) and not pose_correct(0.01, 6.0, none, pixel)
    # the bearing: the angle between the two directions
    assert bearing_error_deg([10.0, 0.0, 0.0], [10.0, 10.0 * math.tan(math.radians(0.3)), 0.0]) == (
        pytest.approx(0.3)
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_spot_peak_is_the_difference_a_glint_in_both_bands_cancels_in(seed):
    """tasks.difference_peaks: the peak the OCT sizes the laser energy on is the spot in the
    difference of the two bands. A specular glint of the lasers (in both bands, in the
    proportion the background power nulls) leaves it unchanged however bright; what the
    filter lets through at 808 nm lowers it by exactly ratio x that leak."""
    from avgsim.calibration.tasks import difference_peaks

    rng = np.random.default_rng(seed)
    ratio = rng.uniform(0.5, 1.2)
    yy, xx = np.mgrid[:64, :64]
    e850, e808 = np.zeros((64, 64)), np.zeros((64, 64))
    boxes, truth = [], []
    for x0, y0 in ((4, 4), (36, 8), (10, 40)):
        cx, cy = x0 + rng.uniform(5, 15), y0 + rng.uniform(5, 15)
        peak = rng.uniform(1e6, 1e8)
        e850 += peak * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * rng.uniform(1, 4) ** 2))
        boxes.append((x0, y0, x0 + 19, y0 + 19))
        truth.append(e850[y0 : y0 + 20, x0 : x0 + 20].max())
    got = difference_peaks(e850, e808, boxes, ratio)
    np.testing.assert_allclose(got, truth, rtol=TOL["roundoff"])
    spots = e850.copy()
    # a glint 30x the brightest spot, at a random pixel of each box, in both bands
    for x0, y0, x1, y1 in boxes:
        gx, gy = rng.integers(x0, x1 + 1), rng.integers(y0, y1 + 1)
        glint = 30.0 * max(truth)
        e850[gy, gx] += glint
        e808[gy, gx] += glint / ratio
    assert max(e850[y0 : y1 + 1, x0 : x1 + 1].max() for x0, y0, x1, y1 in boxes) > 20 * max(truth)
    got = difference_peaks(e850, e808, boxes, ratio)
    np.testing.assert_allclose(got, truth, rtol=1e-9)
    # a leak of the spots at 808 nm: 10% of each spot, where the spot is
    leak = 0.1 * spots
    got = difference_peaks(e850, e808 + leak, boxes, ratio)
    np.testing.assert_allclose(got, (1 - 0.1 * ratio) * np.array(truth), rtol=1e-9)
