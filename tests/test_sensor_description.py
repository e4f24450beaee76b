"""The sensor description (docs/sensor.md): one file for the camera, imager, lasers, ILOAD
and targets, which every command reads; each section checked against an independent truth
(mrcal's projection, the imager's module formula, the closed-form ROI margin, the shipped
objects the default must equal)."""

import dataclasses
import math
import tomllib
import warnings

import numpy as np
import pytest

from avgsim.optics.camera import FILTER_BANDWIDTH_NM
from avgsim.optics.imager import ImagerModel
from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline.attitude import matrix_from_euler_pyr
from avgsim.pipeline.azel import azel_from_v_sensor, xy_to_azel
from avgsim.pipeline.iload import default_iload
from avgsim.pipeline.sensor import ImagingRequest
from avgsim.pipeline.targets import load_target
from avgsim.scenes import CornerCube, spacecraft_face
from avgsim.scenes.cornercube import (
    LASER_DIVERGENCE_RAD,
    LASER_MAX_DUTY,
    LASER_MAX_GATE_S,
    LASER_MAX_POWER_W,
    LASER_OFFSET_M,
    LASER_RADIUS_M,
)
from avgsim.scenes.target import PLATE_MARGIN_M
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import (
    BANDS_NM,
    MAX_CORRECTION_RESIDUAL_PX,
    Laser,
    SensorDescriptionError,
    default_sensor,
    iload_camera,
    iload_geometry,
    lens_correction,
    load_sensor,
    sensor_from_dict,
    shipped_sensor,
)
from avgsim.sim.source import RenderedFrameSource
from avgsim.sim.truth import spot_boxes
from helpers import TOL

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import mrcal

OE, DART = shipped_sensor("oe"), shipped_sensor("dart")

# OpenCV's sample stereo calibration (opencv/samples/data/intrinsics.yml, camera M1/D1): a
# published 640x480 camera, k1 k2 p1 p2 k3 = D1 (five OpenCV coefficients: LENSMODEL_OPENCV5)
OPENCV_SAMPLE = (
    "LENSMODEL_OPENCV5",
    [534.80326845051309, 534.80326845051309, 335.68643204394891, 240.66183054066337,
     0.29589439552724328, -1.0354662043042675, 0.0, 0.0, 0.0],
    (640, 480),
)  # fmt: skip


def write_description(path, text):
    path.write_text(text)
    return path


def dart_dict(**changes):
    """The DART example's self-contained dict with sections updated (nested dicts merge)."""
    d = DART.to_dict()
    for section, values in changes.items():
        d[section] = d[section] | values
    return d


# -- the default is the sensor every command simulated ---------------------------------------


def test_the_default_description_is_the_built_in_sensor():
    il = default_iload()
    assert OE is default_sensor() and OE.iload == il
    for role in ("srt", "lrt"):
        # built as the shipped matrices; flown with their corner-cube correction on top
        assert OE.targets[role].target == load_target(f"oe_{role}")
        flown = dataclasses.replace(getattr(il, role), apparent_depth_m=0.0, refractive_index=1.0)
        assert flown == load_target(f"oe_{role}") and getattr(il, role).apparent_depth_m > 0
    cam, old = OE.camera, iload_camera(il)
    assert (cam.lensmodel, cam.imagersize) == (old.lensmodel, old.imagersize)
    np.testing.assert_array_equal(cam.intrinsics, old.intrinsics)
    np.testing.assert_array_equal(cam.R_camera_sensor, old.R_camera_sensor)
    for k in ("pixel_pitch", "f_number", "focus_distance", "transmittance"):
        assert getattr(cam, k) == getattr(old, k), k
    assert cam.diffraction and not old.diffraction  # the description's lens diffracts
    assert OE.imager == ImagerModel(rows=il.rows, cols=il.cols)
    # the pulsed, gated design (docs/sensor.md): 40 W peak, a 10 ms gate, 10% duty, 4 nm
    pulsed = Laser(
        LASER_OFFSET_M,
        LASER_RADIUS_M,
        LASER_DIVERGENCE_RAD,
        LASER_MAX_POWER_W,
        0.001,
        max_gate_s=LASER_MAX_GATE_S,
        max_duty=LASER_MAX_DUTY,
    )
    assert OE.lasers == dict.fromkeys(BANDS_NM, pulsed)
    assert OE.filter_bandwidth_nm == FILTER_BANDWIDTH_NM == 4.0
    assert (LASER_MAX_POWER_W, LASER_MAX_GATE_S, LASER_MAX_DUTY) == (40.0, 0.01, 0.1)
    for role in ("srt", "lrt"):
        assert OE.targets[role].plate_margin_m == PLATE_MARGIN_M == 0.15
    # the continuous-wave design it replaced, shipped as "oe-cw": 2 W, no gate, 10 nm
    cw = load_sensor("oe-cw")
    cw_laser = Laser(
        LASER_OFFSET_M,
        LASER_RADIUS_M,
        LASER_DIVERGENCE_RAD,
        2.0,
        0.001,
        max_gate_s=0.05,
        max_duty=1.0,
    )
    assert cw.lasers == dict.fromkeys(BANDS_NM, cw_laser) and cw.filter_bandwidth_nm == 10.0
    assert cw.to_dict()["targets"] == OE.to_dict()["targets"]  # the same targets
    assert cw.iload.oct.columns["exposure_s"].max() <= 0.05


@pytest.mark.slow
def test_the_default_description_renders_the_same_frames():
    """Same seed, same frames: the description's source against the one built as before
    (the ILOAD's targets with their shipped designs, the ILOAD's pinhole, default imager)."""
    il = default_iload()
    cfg = ApproachConfig(spp=2)
    R = matrix_from_euler_pyr(*np.radians([4.0, -3.0, 20.0]))
    t = np.array([9.0, 0.2, -0.1])
    cube = CornerCube(0.01, kind=cfg.cube, spread_alpha=cfg.spread_alpha)

    def face(band):
        return [spacecraft_face((il.srt, il.lrt), cfg.face, band)]

    before = RenderedFrameSource(
        iload_geometry(il, cube, plate=cfg.plate, extra=face),
        il,
        camera=dataclasses.replace(iload_camera(il), diffraction=True),  # the lens's own
        sun_direction=cfg.sun_direction(),
        spp=cfg.spp,
        seed=cfg.seed,
    )
    now = cfg.frame_source(il)
    boxes = tuple(spot_boxes(il, R, t, roles=("srt",)))
    request = ImagingRequest(0.0, 0.5, 0.4, 0.004, 8, boxes)
    for a, b in zip(before(request, (R, t)), now(request, (R, t)), strict=True):
        np.testing.assert_array_equal(a, b)


def test_descriptions_round_trip_through_their_self_contained_form(tmp_path):
    for sensor in (OE, DART):
        d = sensor.to_dict()
        assert sensor_from_dict(d).to_dict() == d
        text = sensor.to_toml(["a header"])
        assert tomllib.loads(text) == d  # every float at full precision
        sensor.write(tmp_path)
        again = load_sensor(tmp_path / "sensor.toml")
        assert again.to_dict() == d and again.files["description"][0].endswith("sensor.toml")


# -- each section changes what it should ---------------------------------------------------------


def rendered_centroids(sensor, R, t, *, power=0.3, exposure=0.002, threshold=6):
    """Spot centroids of one Track-like frame rendered through ``sensor``, with the laser
    emitters it placed (band -> centre, world frame)."""
    import avgsim.render.layers as layers

    centres = {}
    emitter = layers.disc_emitter

    def recording(name, centre, *args, **kw):
        centres[len(centres)] = np.asarray(centre, float)
        return emitter(name, centre, *args, **kw)

    cfg = ApproachConfig(sun=False, face="none", spp=1)
    src = cfg.frame_source(sensor.iload, sensor=sensor)
    boxes = tuple(spot_boxes(sensor, R, t))
    mp = pytest.MonkeyPatch()
    mp.setattr(layers, "disc_emitter", recording)
    try:
        fg, bg = src(ImagingRequest(0.0, power, power, exposure, threshold, boxes), (R, t))
    finally:
        mp.undo()
    spots = group_spots(line_segments(fg, bg, threshold))
    return np.stack([spots["x_centroid"], spots["y_centroid"]], -1), centres


def mrcal_projection(sensor, R, t, camera=None):
    """Where the description's reflectors image through its lens (or ``camera``'s): mrcal,
    the truth."""
    camera = camera or sensor.camera
    p = np.concatenate([sensor.targets[r].target.p_target for r in ("srt", "lrt")])
    v_sensor = p @ R.T + t
    v_camera = v_sensor @ camera.R_camera_sensor.T
    return mrcal.project(np.ascontiguousarray(v_camera), *_lens_of(camera))


def _lens_of(camera):
    return camera.lensmodel, camera.intrinsics


@pytest.fixture(scope="module")
def dart_frame():
    R = matrix_from_euler_pyr(*np.radians([3.0, -2.0, 10.0]))
    t = np.array([20.0, 0.6, -0.4])
    found, centres = rendered_centroids(DART, R, t)
    return R, t, found, centres


@pytest.mark.xdist_group("sensor_description_dart_frame")
@pytest.mark.slow
def test_the_lens_places_the_rendered_spots_where_mrcal_projects_them(dart_frame):
    """The DART example's wider, distorted lens: every reflector's rendered spot lies within
    0.25 px of mrcal's projection through that lens (the apparent-point shift of a solid
    cube at these incidences is < 0.1 px), far from where the default lens puts it."""
    R, t, found, _ = dart_frame
    truth = mrcal_projection(DART, R, t)
    d = np.linalg.norm(found[:, None, :] - truth[None, :, :], axis=-1)
    assert found.shape[0] == truth.shape[0] == 6
    assert d.min(axis=0).max() < 0.25, d.min(axis=0)
    elsewhere = mrcal_projection(DART, R, t, camera=OE.camera)
    assert np.linalg.norm(elsewhere - truth, axis=-1).min() > 20.0  # 3643 vs 3011 px


@pytest.mark.xdist_group("sensor_description_dart_frame")
@pytest.mark.slow
def test_each_band_has_its_own_laser(dart_frame):
    """The two lasers at their own offsets: the emitter of each band sits at the sensor's
    pose plus R_world_sensor times that laser's offset."""
    R, t, _, centres = dart_frame
    R_world_sensor = R.T
    t_world_sensor = -R.T @ t
    for k, band in enumerate((850.0, 808.0)):  # render_layers' band order
        expected = t_world_sensor + R_world_sensor @ np.asarray(DART.lasers[band].offset_m)
        np.testing.assert_allclose(centres[k], expected, atol=TOL["roundoff_long"])
    assert DART.lasers[850.0].offset_m != DART.lasers[808.0].offset_m


@pytest.mark.slow
def test_the_imager_qe_scales_the_electrons_by_its_ratio():
    radiance = np.full((1024, 1280), 3.0, np.float32)
    half = sensor_from_dict(dart_dict(imager={"qe": {"808": 0.16, "850": 0.13}}))
    for band in BANDS_NM:
        e = DART.imager.signal_electrons(radiance, band, 1e-3, DART.camera)
        e_half = half.imager.signal_electrons(radiance, band, 1e-3, half.camera)
        np.testing.assert_allclose(e_half / e, 0.5, rtol=TOL["float32"])
    # against the module formula with the datasheet value, independently: N = L A Omega
    # tau QE t lambda / (h c), A the pupil of FL pitch / N, Omega from the lens model
    cam = DART.camera
    area = math.pi * (cam.fl * cam.pixel_pitch / cam.f_number / 2) ** 2
    omega = cam.pixel_solid_angles()
    n = 3.0 * area * omega * 0.88 * 0.26 * 1e-3 * 850e-9 / (6.62607015e-34 * 299792458.0)
    np.testing.assert_allclose(
        DART.imager.signal_electrons(np.full(omega.shape, 3.0, np.float32), 850.0, 1e-3, cam),
        n,
        rtol=TOL["float32_long"],
    )
    # the shipped example's imager is its own: size from its lens, its noise and gain
    assert (DART.imager.rows, DART.imager.cols) == (1024, 1280)
    assert DART.imager.gain == pytest.approx(255.0 / 10500.0) and DART.imager.read_noise == 9.0


def test_a_generated_iload_is_the_lens_calibration_of_eqs_3_to_5():
    """``iload = "generate"``: eqs 3-5 with eq 4's fitted correction give every pixel's
    direction through the true lens (mrcal.unproject) within 0.1 urad; the frame, focal
    length, centre and ROI margin (ceil(sqrt(2) FL tan(TBAV 0.1 s))) are the lens's."""
    il, cam = DART.iload, DART.camera
    assert (il.cols, il.rows) == cam.imagersize == (1280, 1024)
    assert (il.imager.fl, il.imager.x0, il.imager.y0) == (3011.0, 639.5, 511.5)
    assert il.roi_margin_px == math.ceil(math.sqrt(2) * 3011.0 * math.tan(il.tbav_rad_s * 0.1))
    assert il.srt == load_target("dart_srt") and il.lrt == load_target("dart_lrt")
    q = np.stack(np.meshgrid(np.linspace(0, 1279, 17), np.linspace(0, 1023, 13)), -1)
    v = mrcal.unproject(np.ascontiguousarray(q), *_lens_of(cam)) @ cam.R_camera_sensor
    az_t, el_t = azel_from_v_sensor(v)
    az, el = xy_to_azel(q[..., 0], q[..., 1], il.imager)
    assert np.hypot(az - az_t, el - el_t).max() < 1e-7
    # and the default's pinhole generates the shipped ILOAD's calibration exactly
    oe = sensor_from_dict(OE.to_dict() | {"flight": {"iload": "generate"}})
    assert oe.iload.imager == default_iload().imager
    assert oe.iload.roi_margin_px == default_iload().roi_margin_px == 18


def _lens(name, seed=None):
    """Lenses eq 4's radial polynomial does not follow within 0.01 px, on the default's
    frame and focal length: the DART example's distortion with tangential terms, a
    rational OPENCV8 and a thin-prism OPENCV12 with tangential terms, and random OPENCV8
    lenses of that class."""
    from avgsim.optics.camera import CameraModel

    base = OE.camera
    extra = {
        "opencv4-tangential": ("LENSMODEL_OPENCV4", [-0.08, 0.02, 1e-4, 2e-4]),
        "opencv8-rational": ("LENSMODEL_OPENCV8",
                             [-0.1, 0.03, -1.5e-4, 2e-4, 0.01, 0.05, 0.0, 0.02]),
        "opencv12-prism": ("LENSMODEL_OPENCV12",
                           [0.05, -0.02, 2e-4, 1e-4, 0.0, 0.0, 0.0, 0.0, 3e-4, 0.0, -2e-4, 1e-4]),
    }  # fmt: skip
    if name == "random":
        rng = np.random.default_rng(seed)
        lensmodel = "LENSMODEL_OPENCV8"
        k = [*rng.uniform(-0.15, 0.15, 2), *rng.uniform(-3e-4, 3e-4, 2)]
        k += [*rng.uniform(-0.05, 0.05, 4)]
    else:
        lensmodel, k = extra[name]
    return CameraModel(
        lensmodel=lensmodel,
        intrinsics=np.array([*base.intrinsics[:4], *k]),
        imagersize=base.imagersize,
        R_camera_sensor=base.R_camera_sensor,
    )


@pytest.mark.parametrize(
    "name, seed",
    [("opencv4-tangential", None), ("opencv8-rational", None), ("opencv12-prism", None)]
    + [("random", s) for s in range(4)],
)
def test_generate_flies_a_grid_where_eq_4_cannot_follow_the_lens(name, seed):
    """Where eq 4's radial polynomial misses the lens by more than 0.01 px (the issue's
    OPENCV4 with p1, p2 of 1e-4 and 2e-4 by 0.1 px), the generated ILOAD flies a grid
    correction, and eqs 3-5 then give every pixel's direction through the lens as mrcal
    unprojects it within 0.01 px, at points the fit did not use (the pixel corners too)."""
    cam = _lens(name, seed)
    (k1, k2, k3), _ = cam.fit_radial_correction()
    from avgsim.pipeline.azel import GridCorrection, ImagerCalibration, RadialCorrection

    cx, cy = cam.intrinsics[2:4]
    w, h = cam.imagersize
    rng = np.random.default_rng(7)
    q = np.concatenate(
        [rng.uniform((-0.5, -0.5), (w - 0.5, h - 0.5), (4000, 2)),
         np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])]
    )  # fmt: skip
    v = mrcal.unproject(np.ascontiguousarray(q), *_lens_of(cam)) @ cam.R_camera_sensor
    az_t, el_t = azel_from_v_sensor(v)

    def miss_px(correction):
        imager = ImagerCalibration(fl=cam.fl, x0=cx, y0=cy, correction=correction)
        az, el = xy_to_azel(q[:, 0], q[:, 1], imager)
        return cam.fl * np.hypot(az - az_t, el - el_t).max()

    assert miss_px(RadialCorrection(k1, k2, k3, scale=cam.fl)) > MAX_CORRECTION_RESIDUAL_PX
    correction = lens_correction(cam)
    assert isinstance(correction, GridCorrection)
    assert miss_px(correction) < MAX_CORRECTION_RESIDUAL_PX
    # the description generates the same ILOAD, and flies it in both forms
    d = tomllib.loads(OE.to_toml())
    d["camera"] |= {"lensmodel": cam.lensmodel, "intrinsics": cam.intrinsics.tolist()}
    d["flight"] = {"iload": "generate"}
    sensor = sensor_from_dict(d)
    assert sensor.iload.imager.correction == correction
    from avgsim.pipeline.iload import Iload

    assert Iload.from_bytes(sensor.iload.to_bytes()) == sensor.iload


@pytest.mark.slow
def test_a_lens_with_tangential_and_rational_terms_flies_an_approach():
    """End to end through a lens eq 4 cannot follow (the rational OPENCV8 with tangential
    terms: its radial fit misses by 0.11 px): rendered through that lens, flown with the
    generated ILOAD's grid (and the shipped corner-cube correction, which "generate" does
    not carry), 25 -> 18 m in 0.6 s. Every pair gives a pose, none is wrong, and each is
    within 5 of its per-cycle bound (range with the pair's motion taken out), as on the
    pinhole (the centroid bias of issue 28 reaches ~4 there)."""
    from avgsim.calibration import run_approach
    from avgsim.pipeline.azel import GridCorrection
    from avgsim.pipeline.sensor import Sensor
    from avgsim.sim import approach

    cam = _lens("opencv8-rational")
    d = tomllib.loads(OE.to_toml())
    d["camera"] |= {"lensmodel": cam.lensmodel, "intrinsics": cam.intrinsics.tolist()}
    d["flight"] = {"iload": "generate"}
    sensor = sensor_from_dict(d)
    assert isinstance(sensor.iload.imager.correction, GridCorrection)
    il = sensor.iload.replace(srt=OE.iload.srt, lrt=OE.iload.lrt)
    cfg = ApproachConfig(seed=4)
    rows = run_approach(
        approach(25.0, 18.0, 0.6, seed=4), cfg.frame_source(il, sensor=sensor), Sensor(il)
    ).rows
    posed = [r for r in rows if np.isfinite(r["range_est_m"])]
    assert len(posed) == (len(rows) - 1) // 2 and sum(r["wrong_pose"] for r in rows) == 0
    for r in posed:
        z = (r["range_est_m"] - r["range_true_m"] - r["range_ideal_error_m"]) / r["range_crlb_m"]
        assert abs(z) <= TOL["crlb_k"], r
        assert r["attitude_error_deg"] <= TOL["crlb_k"] * r["attitude_crlb_deg"], r


def test_eq_4_stays_where_it_suffices():
    # the DART example's radial lens and the default's pinhole keep their corrections
    assert type(lens_correction(DART.camera)).__name__ == "RadialCorrection"
    assert DART.iload.imager.correction == lens_correction(DART.camera)
    assert type(lens_correction(OE.camera)).__name__ == "IdentityCorrection"
    with pytest.raises(ValueError, match="does not invert over the whole imager"):
        from avgsim.optics.camera import CameraModel

        lensmodel, intrinsics, size = OPENCV_SAMPLE
        lens_correction(CameraModel(lensmodel=lensmodel, intrinsics=np.array(intrinsics),
                                    imagersize=size))  # fmt: skip


def test_the_lasers_power_limits_bound_the_table():
    from avgsim.calibration.oct_table import OctCriteria, sensor_criteria

    assert sensor_criteria(OE, OctCriteria()) == OctCriteria()
    c = sensor_criteria(DART, OctCriteria())
    assert (c.max_power_w, c.bg_max_power_w, c.min_power_w) == (2.0, 1.5, 0.001)
    # the lasers' gate replaces the criteria's default (the pulsed default's 10 ms): a CW
    # design's exposure reaches its own 50 ms
    assert c.max_exposure_s == 0.05 and OctCriteria().max_exposure_s == 0.01
    assert sensor_criteria(load_sensor("oe-cw"), OctCriteria()).max_exposure_s == 0.05
    table = DART.iload.oct  # the OCT the example flies was generated within them
    assert table.columns["bg_power_w"].max() <= 1.5 and table.columns["fg_power_w"].max() <= 2.0


def test_target_optics_follow_the_description(tmp_path):
    from avgsim.scenes import designed_cubes

    lrt = DART.targets["lrt"]
    assert lrt.design == {"divergence_rad": 0.012}
    dart_oct = tmp_path / "dart_oct.toml"
    dart_oct.write_text(DART.iload.to_toml())
    template = CornerCube(0.01, kind="solid_metal")
    cube = designed_cubes(lrt.target, template, lrt.design)[0]
    expected = dataclasses.replace(template, radius=0.5 * 0.0254).with_divergence(0.012)
    assert cube.lens_focal_length == pytest.approx(
        expected.lens_focal_length, rel=TOL["roundoff_long"]
    )
    # no lens, a filter of one's own, a Target Matrix file of one's own
    matrix = tmp_path / "mine.toml"
    matrix.write_text(
        "[my_srt]\ndescription = 'three on a post'\nreflector_diameter = 0.03\n"
        "roles = ['pole', 'plane', 'plane']\n"
        "p_target = [[-0.1, 0.0, 0.0], [0.0, 0.0, -0.3], [0.0, 0.2, 0.3]]\n"
    )
    d = dart_dict(
        targets={
            "srt": {"matrix": str(matrix), "lens": False, "filter": {"808": 0.05, "850": 0.7}},
            "lrt": {"matrix": "dart_lrt"},
        },
        flight={"iload": "generate", "oct": str(dart_oct)},  # a table DART's lasers fly
    )
    mine = sensor_from_dict(d)
    srt = mine.targets["srt"]
    assert srt.target.name == "my_srt" and srt.target.reflector_diameter == 0.03
    assert srt.design is None and mine.iload.srt == srt.target  # generated: it flies them
    specs = mine.geometry(template)(808.0)
    windows = [s for s in specs if s.name.startswith("srt_") and "front" in s.name]
    assert windows and all(
        designed.lens_focal_length is None
        for designed in designed_cubes(srt.target, template, srt.design)
    )
    assert srt.window_transmittance(808.0) == 0.05 and srt.window_transmittance(850.0) == 0.7
    # the mounting plate: the reflectors' extent plus the cubes' diameter and the margin on
    # each side (the DART LRT's reflectors lie on a line: its width is all margin)
    plate = next(m for m in DART.geometry(template)(850.0) if m.name == "lrt_plate")
    extent = np.ptp(plate.vertices, axis=0)
    np.testing.assert_allclose(extent[1], 2 * (0.0254 + 0.04), rtol=TOL["roundoff_amplified"])
    np.testing.assert_allclose(
        extent[2], 2 * 0.3557 + 2 * (0.0254 + 0.04), rtol=TOL["roundoff_amplified"]
    )


@pytest.mark.slow
def test_a_published_cameramodel_loads_and_renders(tmp_path):
    """OpenCV's sample camera (written here as an mrcal .cameramodel from its published
    numbers) under the OE-like targets at 9 m: the description reads it, and the rendered
    spots land where mrcal projects them (0.5 px: 1.5 px spots through a strongly
    distorted f/1.4 lens, the LRT near the edge of its narrow return cone). The lens folds
    over near the imager's corners (k2 = -1.04: mrcal cannot unproject there), so no
    correction follows it: "generate" refuses it and the sensor flies an ILOAD of the
    lens's frame and centre given as a file."""
    from avgsim.pipeline.azel import ImagerCalibration

    lensmodel, intrinsics, size = OPENCV_SAMPLE
    model = mrcal.cameramodel(intrinsics=(lensmodel, np.array(intrinsics)), imagersize=size)
    model.write(str(tmp_path / "opencv-sample.cameramodel"))
    d = tomllib.loads(DART.to_toml())
    d["camera"] = {
        "cameramodel": "opencv-sample.cameramodel",
        "f_number": 1.4,
        "pixel_pitch_m": 6e-6,
    }
    d["imager"] = {}
    d["targets"] = {"srt": {"matrix": "oe_srt"}, "lrt": {"matrix": "oe_lrt"}}
    d["flight"] = {"iload": "generate"}
    with pytest.raises(SensorDescriptionError, match="does not invert over the whole imager"):
        sensor_from_dict(d, base=tmp_path)
    imager = ImagerCalibration(fl=intrinsics[0], x0=intrinsics[2], y0=intrinsics[3])
    il = DART.iload.replace(rows=480, cols=640, imager=imager)  # within DART's lasers
    (tmp_path / "iload.toml").write_text(il.to_toml())
    d["flight"] = {"iload": "iload.toml"}
    sensor = sensor_from_dict(d, base=tmp_path)
    assert sensor.camera.lensmodel == lensmodel and sensor.camera.imagersize == size
    assert (sensor.imager.cols, sensor.imager.rows) == size and sensor.iload == il
    assert sensor.files["cameramodel"][0].endswith("opencv-sample.cameramodel")
    R = matrix_from_euler_pyr(*np.radians([2.0, 3.0, -15.0]))
    t = np.array([9.0, -0.3, 0.2])
    found, _ = rendered_centroids(sensor, R, t, power=0.5, exposure=0.004, threshold=5)
    truth = mrcal_projection(sensor, R, t)
    d = np.linalg.norm(found[:, None, :] - truth[None, :, :], axis=-1)
    assert found.shape[0] == truth.shape[0] == 8
    assert d.min(axis=0).max() < 0.5, d.min(axis=0)


# -- bad descriptions --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "gate, duty, expected",
    [
        (0.06, 1.0, "the pair's two exposures need 0.12 s"),  # two exposures per 0.1 s pair
        (0.02, 0.1, "max_duty allows 0.1 (0.01 s)"),  # lit 20% of the period
        (0.0, 1.0, "max_gate_s is 0.0; expected > 0"),
        (0.01, 1.5, "max_duty is 1.5; expected at most 1"),
    ],
)
def test_a_laser_gate_that_does_not_fit_the_imaging_period_is_refused(gate, duty, expected):
    d = dart_dict()
    d["laser"]["850"] = d["laser"]["850"] | {"max_gate_s": gate, "max_duty": duty}
    with pytest.raises(SensorDescriptionError) as e:
        sensor_from_dict(d)
    assert any(expected in p and "laser.850" in p for p in e.value.problems), e.value.problems


def test_an_oct_beyond_its_lasers_is_refused_and_the_gate_bounds_the_table():
    from avgsim.calibration.oct_table import OctCriteria, sensor_criteria

    # the DART example's table peaks at 50 ms and 2 W (foreground)
    exposure = float(np.max(DART.iload.oct.columns["exposure_s"]))
    power = float(np.max(DART.iload.oct.columns["fg_power_w"]))
    d = dart_dict()
    for band in ("850", "808"):
        d["laser"][band] = d["laser"][band] | {"max_gate_s": exposure / 2}
    d["laser"]["850"]["max_power_w"] = power / 2
    with pytest.raises(SensorDescriptionError) as e:
        sensor_from_dict(d)
    text = "\n".join(e.value.problems)
    assert f"exposure_s reaches {exposure:.4g}" in text and "max_gate_s" in text
    assert f"fg_power_w reaches {power:.4g}" in text and "laser.850's max_power_w" in text
    # within its lasers, the gate is the table's exposure limit (the shorter of the two)
    d = dart_dict()
    d["laser"]["808"] = d["laser"]["808"] | {"max_gate_s": exposure}
    c = sensor_criteria(sensor_from_dict(d), OctCriteria(max_exposure_s=1.0))
    assert c.max_exposure_s == exposure
    # and the self-contained form carries both
    again = sensor_from_dict(sensor_from_dict(d).to_dict())
    assert again.lasers[808.0].max_gate_s == exposure and again.lasers[850.0].max_duty == 1.0


def test_a_bad_description_is_refused_whole_with_every_problem(tmp_path):
    path = write_description(
        tmp_path / "bad.toml",
        """
name = "bad"
colour = "red"
[camera]
cameramodel = "missing.cameramodel"
f_number = -1.0
transmittance = { 808 = 0.9, 850 = 1.5 }
zoom = 2
[imager]
read_noise_e = -3.0
qe = "infrared"
[laser.850]
divergence_rad = 2.0
[laser.830]
[flight]
iload = "no-such-iload.toml"
[targets.srt]
matrix = "no_such_target"
""",
    )
    with pytest.raises(SensorDescriptionError) as e:
        load_sensor(path)
    text = str(e.value)
    for expected in (
        "unknown key 'colour' at the top level",
        "unknown key 'zoom' in [camera]",
        "missing.cameramodel does not exist",
        "camera.f_number is -1.0; expected >= 0.5",
        "camera.transmittance.850 is 1.5; expected at most 1",
        "imager.read_noise_e is -3.0; expected >= 0",
        "imager.qe is 'infrared'",
        "unknown key '830' in [laser]",
        "laser.850.divergence_rad is 2.0",
        "laser.808 is missing",
        "no-such-iload.toml",
        "targets.srt.matrix is 'no_such_target'",
        "targets.lrt is missing",
    ):
        assert expected in text, (expected, text)
    assert str(path) in text and len(e.value.problems) >= 13


@pytest.mark.parametrize(
    "camera, expected",
    [
        ({"lensmodel": "LENSMODEL_FISHBOWL", "intrinsics": [1.0] * 4, "imagersize": [8, 8]},
         "expected an mrcal lens model"),
        ({"lensmodel": "LENSMODEL_OPENCV4", "intrinsics": [900.0, 900.0, 4.0, 4.0],
          "imagersize": [8, 8]}, "has 4 values; LENSMODEL_OPENCV4 takes 8"),
        ({"pinhole": {"fl_px": 0.0, "cx_px": 1.0, "cy_px": 1.0}, "imagersize": [8, 8]},
         "fl_px is 0.0; expected > 0"),
        ({"pinhole": {"fl_px": 900.0, "cx_px": 1.0, "cy_px": 1.0}}, "imagersize is missing"),
        ({"pinhole": {"fl_px": 900.0, "cx_px": 1.0, "cy_px": 1.0}, "imagersize": [8, 8],
          "axes": [[1, 0, 0], [0, 1, 0], [0, 1, 0]]}, "not an orthogonal"),
        ({"pinhole": {"fl_px": 900.0, "cx_px": 1.0, "cy_px": 1.0}, "imagersize": [8, 8],
          "cameramodel": "x.cameramodel"}, "expected exactly one lens"),
    ],
)  # fmt: skip
def test_bad_lenses_are_named(camera, expected):
    d = DART.to_dict() | {"camera": camera}
    with pytest.raises(SensorDescriptionError, match="invalid sensor description") as e:
        sensor_from_dict(d)
    assert any(expected in p for p in e.value.problems), e.value.problems


def test_the_lens_diffraction_is_a_camera_key_and_never_doubled_by_the_imager_psf():
    assert OE.to_dict()["camera"]["diffraction"] is True  # the shipped default renders it
    d = DART.to_dict()  # DART's table was rendered without it: off
    assert d["camera"]["diffraction"] is False and DART.camera.blur_sigma_px(850.0) == 0.0
    on = sensor_from_dict(d | {"camera": d["camera"] | {"diffraction": True}})
    assert on.camera.diffraction and on.to_dict()["camera"]["diffraction"] is True
    # 0.42 lambda N / pitch: the Airy core at DART's f/2 and 4.8 um pixels
    assert on.camera.blur_sigma_px(808.0) == pytest.approx(0.42 * 808e-9 * 2.0 / 4.8e-6)
    both = on.to_dict() | {"imager": d["imager"] | {"psf": True}}
    with pytest.raises(SensorDescriptionError, match=r"camera\.diffraction and imager\.psf"):
        sensor_from_dict(both)
    sensor_from_dict(d | {"imager": d["imager"] | {"psf": True}})  # psf alone stays allowed
    with pytest.raises(SensorDescriptionError, match=r"camera\.diffraction"):
        sensor_from_dict(d | {"camera": d["camera"] | {"diffraction": "yes"}})


def test_unreadable_files_are_named(tmp_path):
    garbage = tmp_path / "garbage.cameramodel"
    garbage.write_text("{ 'lensmodel': 'LENSMODEL_OPENCV8', 'intrinsics': [1, 2")
    d = DART.to_dict() | {"camera": {"cameramodel": str(garbage)}}
    with pytest.raises(SensorDescriptionError, match="mrcal cannot read"):
        sensor_from_dict(d)
    for content, expected in ((b"name = [", "is not TOML"), (b"\xff\xfe", "is not TOML")):
        (tmp_path / "d.toml").write_bytes(content)
        with pytest.raises(SensorDescriptionError, match=expected):
            load_sensor(tmp_path / "d.toml")
    with pytest.raises(SensorDescriptionError, match="does not exist"):
        load_sensor(tmp_path / "none.toml")
    with pytest.raises(SensorDescriptionError, match="is a folder"):
        load_sensor(tmp_path)


def test_an_iload_that_does_not_fit_the_camera_is_refused(tmp_path):
    (tmp_path / "oe.iload").write_bytes(default_iload().to_bytes())  # 1024x1024
    d = DART.to_dict() | {"flight": {"iload": str(tmp_path / "oe.iload")}}
    with pytest.raises(SensorDescriptionError, match="the camera's is 1280x1024"):
        sensor_from_dict(d)
    # the binary image is read by its magic, TOML otherwise
    oe = sensor_from_dict(OE.to_dict() | {"flight": {"iload": str(tmp_path / "oe.iload")}})
    assert oe.iload == default_iload() and oe.files["iload"][1]
    (tmp_path / "broken.iload").write_bytes(default_iload().to_bytes()[:-3] + b"xyz")
    d = OE.to_dict() | {"flight": {"iload": str(tmp_path / "broken.iload")}}
    with pytest.raises(SensorDescriptionError, match="CRC-32 mismatch"):
        sensor_from_dict(d)
    d = OE.to_dict() | {"flight": {"iload": "default", "oct": "x.toml"}}
    with pytest.raises(SensorDescriptionError, match='only with iload = "generate"'):
        sensor_from_dict(d)
    axes = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]  # a proper mapping
    d = OE.to_dict()
    d["camera"] = d["camera"] | {"axes": axes}
    d["flight"] = {"iload": "generate"}
    with pytest.raises(SensorDescriptionError, match='axes = "eq345"'):
        sensor_from_dict(d)


# -- the command line --------------------------------------------------------------------------


def test_sensor_show_prints_and_validates(tmp_path):
    from typer.testing import CliRunner

    from avgsim.cli import app
    from avgsim.sim.description import shipped_text

    runner = CliRunner()
    result = runner.invoke(app, ["sensor", "show"])
    assert result.exit_code == 0 and result.stdout == shipped_text("oe")
    assert "Sensor: oe-like" in result.stderr
    mine = write_description(tmp_path / "mine.toml", shipped_text("oe").replace("2.8", "4.0"))
    result = runner.invoke(app, ["sensor", "show", str(mine), "--resolved"])
    assert result.exit_code == 0, result.output
    d = tomllib.loads(result.stdout)
    assert d["camera"]["f_number"] == 4.0 and d == load_sensor(mine).to_dict()
    assert tomllib.loads(runner.invoke(app, ["sensor", "show", "dart", "--resolved"]).stdout) == (
        DART.to_dict()
    )
    bad = write_description(tmp_path / "bad.toml", shipped_text("oe").replace("2.8", "-2.8"))
    result = runner.invoke(app, ["sensor", "show", str(bad)])
    assert result.exit_code == 2 and "camera.f_number is -2.8; expected >= 0.5" in result.output


def test_every_command_refuses_a_bad_sensor_and_writes_nothing(tmp_path):
    from typer.testing import CliRunner

    from avgsim.cli import app

    runner = CliRunner()
    bad = write_description(tmp_path / "bad.toml", "[camera]\nf_number = 0\n")
    out = tmp_path / "refused"
    frames = tmp_path / "frames"
    frames.mkdir()
    for args in (
        ["approach"], ["demo"], ["render"], ["oct"], ["tilt"],
        ["distortion", "lens"], ["distortion", "cornercube"],
    ):  # fmt: skip
        result = runner.invoke(app, [*args, "--out", str(out), "--sensor", str(bad)])
        assert result.exit_code == 2, (args, result.output)
        assert "invalid sensor description" in result.output and "f_number is 0" in result.output
        assert "laser is missing" in result.output and not out.exists()
    responses = tmp_path / "r.jsonl"
    args = ["process", str(frames), "--range-estimate", "10", "--out", str(responses)]
    result = runner.invoke(app, [*args, "--sensor", str(bad)])
    assert result.exit_code == 2 and "invalid sensor description" in result.output
    assert not responses.exists()


# The second example runs every command (``--sensor dart``): each run records the
# description it simulated (sensor.toml reads back to the example), the frames have its
# imager's size, the OCT stays inside its lasers' limits, its generated ILOAD follows its
# lens. One test per pair of commands, so that the suite's workers share them.

CHEAP = 'spp = 1\nsun = false\nface = "none"\n'  # an approach configuration: fast renders


def run_dart(*args):
    from typer.testing import CliRunner

    from avgsim.cli import app

    result = CliRunner().invoke(app, [*map(str, args), "--sensor", "dart"])
    assert result.exit_code == 0, (args, result.output)
    return result


def recorded(path):
    """Whether the description a run wrote is the DART example's."""
    return load_sensor(path).to_dict() == DART.to_dict()


@pytest.mark.slow
def test_the_second_example_renders_and_processes(tmp_path):
    from avgsim.pipeline.frames import read_frame

    cheap = write_description(tmp_path / "cheap.toml", CHEAP)
    r = tmp_path / "render"
    out = run_dart("render", "--out", r, "--range", "15", "--el", "1", "--config", cheap).output
    assert "dart-like" in out and recorded(r / "sensor.toml")
    assert read_frame(r / "fg.png").shape == (1024, 1280)
    responses = tmp_path / "responses.jsonl"
    run_dart("process", r, "--range-estimate", "15", "--layers", "--out", responses)
    assert responses.is_file() and recorded(tmp_path / "responses.sensor.toml")


@pytest.mark.slow
def test_the_second_example_flies_an_approach_and_the_demo(tmp_path):
    cheap = write_description(tmp_path / "cheap.toml", CHEAP)
    a = tmp_path / "approach"
    run_dart("approach", "--out", a, "--start-range", "25", "--end-range", "24", "--duration",
             "0.3", "--config", cheap, "--save-every", "0")  # fmt: skip
    config = tomllib.loads((a / "config.toml").read_text())
    assert config["run"]["sensor"] == "dart-like" and recorded(a / "sensor.toml")
    assert config["run"]["cameramodel sha256"] == DART.files["cameramodel"][1]
    assert "Sensor: dart-like" in (a / "summary.md").read_text()
    run_dart("demo", "--out", tmp_path / "demo", "--max-cycles", "1")
    assert recorded(tmp_path / "demo" / "sensor.toml")
    # flying that run's configuration again without its sensor says so
    from typer.testing import CliRunner

    from avgsim.cli import app

    again = ["approach", "--out", str(tmp_path / "again"), "--config", str(a / "config.toml")]
    result = CliRunner().invoke(app, [*again, "--max-cycles", "1"])
    assert result.exit_code == 0, result.output
    assert "was flown with the sensor 'dart-like'; this run flies 'oe-like'" in result.stderr


@pytest.mark.slow
def test_the_second_example_runs_the_tilt_and_cornercube_studies(tmp_path):
    cheap = write_description(tmp_path / "cheap.toml", CHEAP)
    t = tmp_path / "tilt"
    run_dart("tilt", "--out", t, "--ranges", "50", "--cubes", "solid_metal", "--tilts", "0",
             "--azimuths", "0", "--workers", "0", "--config", cheap)  # fmt: skip
    assert "Sensor: dart-like" in (t / "summary.md").read_text() and recorded(t / "sensor.toml")
    c = tmp_path / "cornercube"
    run_dart("distortion", "cornercube", "--out", c, "--ranges", "5", "--tilts", "0",
             "--azimuths", "0", "--workers", "0", "--config", cheap)  # fmt: skip
    assert recorded(c / "sensor.toml")


def test_the_second_example_generates_an_oct(tmp_path, monkeypatch):
    """``oct --sensor dart`` sweeps the description: the signal stage's settings carry it
    whole, with its generated ILOAD (1280 x 1024, the DART matrices), and the criteria take
    its lasers' limits and its targets' roll envelope. (The whole generation renders ~300
    full frames; the shipped iload_dart_oct.toml is its result, checked against the limits
    in test_the_lasers_power_limits_bound_the_table.)"""
    from typer.testing import CliRunner

    import avgsim.calibration.oct_table as oct_table
    from avgsim.calibration.sweep import SweepError
    from avgsim.cli import app
    from avgsim.pipeline.iload import Iload

    seen = []

    def first_stage_only(sweep, path, **kw):
        seen.append(sweep)
        raise SweepError("stopped after the signal sweep's definition")

    monkeypatch.setattr(oct_table, "run_sweep", first_stage_only)
    out = tmp_path / "oct"
    result = CliRunner().invoke(app, ["oct", "--out", str(out), "--sensor", "dart"])
    assert result.exit_code == 2 and "stopped after the signal sweep" in result.output
    (signal,) = seen
    assert signal.settings["sensor"] == DART.to_dict()
    flown = Iload.from_toml(signal.settings["iload_toml"])
    assert (flown.cols, flown.rows) == (1280, 1024) and flown.lrt == load_target("dart_lrt")
    criteria = oct_table.sensor_criteria(DART, oct_table.OctCriteria())
    assert (criteria.max_power_w, criteria.bg_max_power_w, criteria.max_roll_deg) == (2.0, 1.5, 90)


@pytest.mark.slow
def test_the_second_example_calibrates_its_lens(tmp_path):
    lens = tmp_path / "lens"
    out = run_dart("distortion", "lens", "--out", lens, "--frames", "8", "--no-splined").output
    assert "True lens LENSMODEL_OPENCV4" in out and recorded(lens / "sensor.toml")
    line = next(s for s in out.splitlines() if s.startswith("The flown ILOAD"))
    assert float(line.split("image offset median")[1].split("px, max")[1].split()[0]) < 0.01


@pytest.mark.slow
def test_layer_files_keep_the_camera_and_refuse_another_imager(tmp_path):
    """A layer file rendered through the DART lens carries its transmittance per band, so
    that composing it again gives what the render composed; an imager of another size (the
    default sensor's) is refused with both sizes named, not a traceback."""
    from avgsim.render.exr import (
        LayerFileError,
        camera_from_metadata,
        read_layers,
        render_metadata,
        write_layers,
    )
    from avgsim.sim.source import RecordedLayers

    layers = {f"laser.{b:g}": np.zeros((1024, 1280), np.float32) for b in BANDS_NM}
    meta = render_metadata(
        camera=DART.camera, R_world_sensor=np.eye(3), t_world_sensor=np.zeros(3), spp=1, seed=0
    )
    write_layers(tmp_path / "a.exr", layers, metadata=meta)
    camera = camera_from_metadata(read_layers(tmp_path / "a.exr")[1])
    assert camera.transmittance == {808.0: 0.85, 850.0: 0.88}
    request = ImagingRequest(0.0, 1.0, 1.0, 0.001, 8, None)
    fg, _ = RecordedLayers(tmp_path, imager=DART.imager)(request)
    assert fg.shape == (1024, 1280)
    with pytest.raises(LayerFileError, match="rendered at 1280x1024; the imager is 1024x1024"):
        RecordedLayers(tmp_path, imager=OE.imager)(request)


def test_a_plate_margin_may_differ_by_side():
    """``plate_margin_m`` per side (DART's LRT stands before its SRT, so only its plate's
    top is bound by the SRT's line of sight): the description round-trips it, the scene's
    plate covers exactly the reflectors' extent plus a cube and each side's margin, the
    envelope's plate edge sees the same rectangle, and bad sides are refused by name."""
    from avgsim.calibration.envelope import plate_edge_m
    from avgsim.scenes.target import plate_extent, target_meshes

    margin = {"sides": 0.3, "top": 0.04, "bottom": 0.25}
    d = DART.to_dict()
    d["targets"]["lrt"]["plate_margin_m"] = margin
    sensor = sensor_from_dict(d)
    assert sensor.targets["lrt"].plate_margin_m == margin
    assert sensor_from_dict(sensor.to_dict()).to_dict() == sensor.to_dict()
    assert tomllib.loads(sensor.to_toml([]))["targets"]["lrt"]["plate_margin_m"] == margin
    lrt = sensor.targets["lrt"].target
    cube = CornerCube(0.5 * lrt.reflector_diameter, kind="solid_metal")
    (plate,) = [m for m in target_meshes(lrt, cube, np.eye(3), np.zeros(3), plate="black",
                                         margin=margin) if m.name == "plate"]  # fmt: skip
    z, y = lrt.p_target[:, 2], lrt.p_target[:, 1]
    dia = lrt.reflector_diameter
    np.testing.assert_allclose(plate.vertices[:, 1].min(), y.min() - dia - 0.3, atol=1e-12)
    np.testing.assert_allclose(plate.vertices[:, 1].max(), y.max() + dia + 0.3, atol=1e-12)
    np.testing.assert_allclose(plate.vertices[:, 2].min(), z.min() - dia - 0.04, atol=1e-12)
    np.testing.assert_allclose(plate.vertices[:, 2].max(), z.max() + dia + 0.25, atol=1e-12)
    lo, hi = plate_extent(lrt, 0.1)  # one value: every side
    np.testing.assert_allclose(hi - lo, [2 * (dia + 0.1), np.ptp(z) + 2 * (dia + 0.1)])
    # far off and head-on, the nearest edge to a reflector is the top's 4 cm and a cube
    far = plate_edge_m(sensor.targets["lrt"], np.eye(3), [1e6])
    assert far[0] == pytest.approx(dia + 0.04, rel=1e-4)
    for bad, match in (
        ({"sides": 0.3, "left": 0.1}, r"unknown key 'left' in \[targets\.lrt\.plate_margin_m\]"),
        ({"top": -0.1}, r"targets\.lrt\.plate_margin_m\.top"),
    ):
        d["targets"]["lrt"]["plate_margin_m"] = bad
        with pytest.raises(SensorDescriptionError, match=match):
            sensor_from_dict(d)
