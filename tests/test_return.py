"""The laser return: a cube at range, lit by an area-emitter laser beside the lens."""

import numpy as np
import pytest

from avgsim.optics import filter_transmittance
from avgsim.optics.camera import CameraModel
from avgsim.render import aim_lobes, render_image
from avgsim.render.build import scene_from_specs
from avgsim.scenes import CornerCube, Laser, cube_to_world, disc_emitter, laser_radiance
from helpers import TOL

R_LOOK_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
CAM = CameraModel.pinhole(3643.0, f_number=2.8)
LASER_OFFSET = 0.02  # m, laser beside the lens
LASER_RADIUS = 0.005


def cube_scene(cube, range_m, *, tilt_deg=15.0, offset=LASER_OFFSET):
    """The cube at ``range_m`` tilted by ``tilt_deg`` toward +X (the laser's side), lit by a
    1 W laser (0.14 rad half-angle) ``offset`` metres beside the lens. Returns the scene,
    the sensor position and the pixel the cube's front-face centre projects to."""
    t_ws = np.array([0.0, 0.0, range_m])
    laser_centre = t_ws + R_LOOK_DOWN @ [0.0, offset, 0.0]
    laser = disc_emitter(
        "laser",
        laser_centre,
        R_LOOK_DOWN @ [1.0, 0.0, 0.0],
        LASER_RADIUS,
        laser_radiance(1.0, LASER_RADIUS, 0.14),
    )
    tilt = np.radians(tilt_deg)
    R_cube = cube_to_world([np.sin(tilt), 0.0, np.cos(tilt)])
    scene = scene_from_specs(
        aim_lobes(cube.meshes(R_cube), laser_centre) + [laser],
        integrator={"type": "path", "max_depth": 8},
    )
    centre = R_cube @ (np.ones(3) / np.sqrt(3) * cube.depth)
    x0, y0 = (round(float(c)) for c in CAM.project(R_LOOK_DOWN.T @ (centre - t_ws)))
    return scene, t_ws, (x0, y0)


def spot_total(cube, range_m, *, spp, tilt_deg=15.0, offset=LASER_OFFSET, seed=1):
    """Radiance integrated over the cube's spot (W m^-2 at the pupil), the cube tilted by
    ``tilt_deg`` (15 deg by default, so that the front face's own glint goes elsewhere and
    only light that went through the cube is measured)."""
    scene, t_ws, (x0, y0) = cube_scene(cube, range_m, tilt_deg=tilt_deg, offset=offset)
    h = 2 + int(np.ceil(2 * cube.radius / range_m * CAM.fl))
    img = render_image(
        scene,
        CAM,
        R_world_sensor=R_LOOK_DOWN,
        t_world_sensor=t_ws,
        spp=spp,
        seed=seed,
        rois=[(x0 - h, y0 - h, x0 + h, y0 + h)],
    )
    return float(img.sum()) / CAM.fl**2  # pinhole pixels subtend 1 / FL^2 sr on axis


def adaptive_total(cube, range_m, *, tilt_deg=15.0, rel_error=0.01, seed=1):
    """The spot total as spot_total, sampled adaptively to ``rel_error``."""
    from avgsim.render.adaptive import render_spot

    scene, t_ws, (x0, y0) = cube_scene(cube, range_m, tilt_deg=tilt_deg)
    r_px = cube.radius / range_m * CAM.fl
    h = 3 + int(np.ceil(r_px))
    _, total, rel_se, *_ = render_spot(
        scene,
        CAM,
        (x0 - h, y0 - h, x0 + h, y0 + h),
        R_world_sensor=R_LOOK_DOWN,
        t_world_sensor=t_ws,
        rel_error=rel_error,
        batch_spp=1024 if r_px < 2.0 else 64,  # fine strata for a sub-pixel reflector
        max_batches=64,
        seed=seed,
    )
    return total / CAM.fl**2, rel_se


def thin_lens_return(cube, range_m, tilt_deg):
    """Return irradiance at the lens per watt of laser (W m^-2) of a perfect-mirror,
    metal-backed cube with a negative lens, in closed form: the laser irradiance
    E = P / (pi (D theta_L)^2), the front face's Fresnel transmittance in and out, the
    lens's gain, cos^2 of the tilt, over the return footprint (D k + 2)^2 (near and far
    field alike; docs/render.md)."""
    tilt = np.radians(tilt_deg)
    n = cube.n_glass
    cos_t = np.sqrt(1.0 - (np.sin(tilt) / n) ** 2)
    rs = ((np.cos(tilt) - n * cos_t) / (np.cos(tilt) + n * cos_t)) ** 2
    rp = ((n * np.cos(tilt) - cos_t) / (n * np.cos(tilt) + cos_t)) ** 2
    T = 1.0 - 0.5 * (rs + rp)
    E = 1.0 / (np.pi * (0.14 * range_m) ** 2)
    k = cube.lobe_scale
    return E * T**2 * cube.lobe_gain * np.cos(tilt) ** 2 / (range_m * k + 2.0) ** 2


@pytest.mark.parametrize(
    ("radius", "divergence", "ranges"),
    [
        # a 19 mm cube, 30 mrad: the camera inside the cone from 1 m; R^-4 beyond 2/k = 0.6 m
        (0.0095, 0.03, [1.0, 3.0, 10.0, 30.0, 100.0, 300.0]),
        # a 38 mm cube, 5 mrad: the near field (R^-2) turns into R^-4 at 2/k = 7.6 m
        (0.019, 0.005, [6.0, 15.0, 50.0, 150.0, 300.0]),
    ],
)
@pytest.mark.slow
def test_return_follows_the_thin_lens_footprint_over_range(radius, divergence, ranges):
    """Rendered spot totals (adaptive, 1% render noise) against the closed form over range,
    within 5%, through the transition from the near field (the return footprint 2R wide
    around the laser: R^-2) to the far field (the cone: R^-4) at the range 2/k. Measured:
    within 1.7% everywhere."""
    cube = CornerCube(radius, kind="solid_metal", metal=None).with_divergence(divergence)
    for r in ranges:
        total, rel_se = adaptive_total(cube, r)
        assert rel_se <= 0.015  # a 19 mm cube at 300 m covers 4% of a pixel
        assert total == pytest.approx(
            thin_lens_return(cube, r, 15.0), rel=TOL["rendered_return_rel"]
        ), r


def test_polished_cube_returns_nothing_to_a_lens_beside_the_laser():
    # A perfect cube sends the laser's light straight back, in a beam as wide as its
    # aperture (2 cm here) centred on the laser: a lens 5 cm away sees nothing...
    cube = CornerCube(0.01, kind="solid_metal", metal=None, spread_alpha=0.0)
    assert spot_total(cube, 20.0, spp=256, offset=0.05) == 0.0
    # ...while one 2 cm away catches the edge of that beam.
    assert spot_total(cube, 20.0, spp=256, offset=0.02) > 0.0


def test_filter_window_blocks_the_808_nm_return():
    kw = dict(kind="solid_metal", metal=None, spread_alpha=0.06)
    fg = CornerCube(0.01, band_nm=850.0, window_transmittance=filter_transmittance(850.0), **kw)
    bg = CornerCube(0.01, band_nm=808.0, window_transmittance=filter_transmittance(808.0), **kw)
    ratio = spot_total(bg, 20.0, spp=2048) / spot_total(fg, 20.0, spp=2048)
    assert ratio < 0.01
    # Through the window twice: the ratio is the filter's, squared (the glass index change
    # between the bands moves it by a few percent at most).
    expected = (filter_transmittance(808.0) / filter_transmittance(850.0)) ** 2
    assert ratio == pytest.approx(expected, rel=TOL["filter_ratio_rel"])


@pytest.mark.slow
def test_adaptive_spot_sampling_reaches_1_percent_and_is_unbiased():
    """A 2 cm cube at 100 m covers ~0.6 px. Adaptive batches stop once the spot total's
    estimated standard error is below 1%; the total agrees with a reference of 64x more
    rays within 3 of its standard errors, and the stopping rule shows no bias over seeds
    (mean deviation within 3 standard errors of the mean)."""
    from avgsim.render.adaptive import render_spot

    cube = CornerCube(0.01, kind="solid_metal", metal=None, spread_alpha=0.06)
    scene, t_ws, (x0, y0) = cube_scene(cube, 100.0)
    box = (x0 - 2, y0 - 2, x0 + 2, y0 + 2)
    kw = dict(R_world_sensor=R_LOOK_DOWN, t_world_sensor=t_ws)
    _, ref, ref_se, *_ = render_spot(
        scene,
        CAM,
        box,
        rel_error=0.001,
        batch_spp=1024,
        min_batches=64,
        max_batches=64,
        seed=99,
        **kw,
    )
    results = [render_spot(scene, CAM, box, rel_error=0.01, seed=s, **kw) for s in range(6)]
    for _, total, rel_se, spp, _ in results:
        assert rel_se <= 0.01 and spp <= 65536
        assert abs(total - ref) < 3 * np.hypot(rel_se * total, ref_se * ref)
    devs = np.array([(r.total - ref) / ref for r in results])
    assert abs(devs.mean()) < 3 * 0.01 / np.sqrt(len(devs)) + ref_se


def test_layer_sets_sample_the_reflector_spots_adaptively():
    """render_layers with spot boxes: the laser layer's spot total lands within 3% of a long
    reference (the adaptive target is 1% standard error), where the plain 64 spp render is
    not trustworthy for a sub-pixel cube."""
    from avgsim.render import render_layers
    from avgsim.render.adaptive import render_spot

    cube = CornerCube(0.01, kind="solid_metal", metal=None, spread_alpha=0.06)
    scene, t_ws, (x0, y0) = cube_scene(cube, 100.0, offset=LASER_OFFSET)
    box = (x0 - 2, y0 - 2, x0 + 2, y0 + 2)
    kw = dict(R_world_sensor=R_LOOK_DOWN, t_world_sensor=t_ws)
    _, ref, ref_se, *_ = render_spot(
        scene, CAM, box, rel_error=0.0, batch_spp=1024, min_batches=64, max_batches=64, seed=7, **kw
    )
    tilt = np.radians(15.0)
    R_cube = cube_to_world([np.sin(tilt), 0.0, np.cos(tilt)])
    layers = render_layers(
        lambda band: cube.meshes(R_cube),
        CAM,
        bands=(850.0,),
        spp=16,
        rois=[box],
        spots=[box],
        lasers=Laser(offset_m=(0.0, LASER_OFFSET, 0.0), radius_m=LASER_RADIUS),
        **kw,
    )
    total = layers["laser.850"][box[1] : box[3] + 1, box[0] : box[2] + 1].sum()
    assert total == pytest.approx(ref, rel=TOL["layer_spot_rel"] + 3 * ref_se)


def test_shared_batches_give_each_spot_its_own_stopping_rule():
    """Boxes sampled together: the cube's box converges as it does alone (the same totals
    within their errors); the same box asked for an unreachable 1e-6 stops at the minimum
    batches when an absolute floor allows it and runs to the limit when none does; an
    empty box (no variance) stops at the minimum."""
    from avgsim.render.adaptive import render_spot, render_spots

    cube = CornerCube(0.01, kind="solid_metal", metal=None, spread_alpha=0.06)
    scene, t_ws, (x0, y0) = cube_scene(cube, 30.0)
    kw = dict(R_world_sensor=R_LOOK_DOWN, t_world_sensor=t_ws, batch_spp=64, max_batches=64)
    spot = (x0 - 3, y0 - 3, x0 + 3, y0 + 3)
    sky = (x0 + 100, y0 + 100, x0 + 104, y0 + 104)
    (img, total, rel_se, _, _), (_, sky_total, _, sky_spp, _) = render_spots(
        scene, CAM, [spot, sky], rel_error=0.02, seed=2, **kw
    )
    _, alone, alone_se, *_ = render_spot(scene, CAM, spot, rel_error=0.02, seed=7, **kw)
    assert rel_se <= 0.02 and img.shape == (7, 7)
    assert abs(total - alone) < 3 * np.hypot(rel_se * total, alone_se * alone)
    assert sky_total == 0.0 and sky_spp == 4 * 64
    (_, _, _, floored, _), (_, _, _, limit, _) = render_spots(
        scene,
        CAM,
        [spot, spot],
        rel_error=1e-6,
        abs_error=[total, 0.0],
        seed=3,
        **kw | {"max_batches": 12},
    )
    assert floored == 4 * 64 and limit == 12 * 64


@pytest.mark.parametrize("target_name", ["oe_srt", "oe_lrt"])
@pytest.mark.slow
def test_designed_targets_return_what_the_link_budget_says(target_name):
    """The shipped targets' reflectors as designed (metal-backed fused silica, Al, the
    filter, their negative lens) at 15 deg of tilt toward the laser side: the rendered spot
    total (adaptive, 1% render noise) against the analytic link budget
    (calibration.link_budget.return_irradiance) within 5%: the SRT over 1-300 m, the LRT
    over 3-300 m (measured: within 1.6%). The LRT is flown beyond 8 m; at 1 m the laser
    disc (5 mrad across there) straddles the edge of its 15 deg cone and the lobe gives
    0.84 of the link budget (docs/render.md, where the lobe is not the lens)."""
    from avgsim.calibration.link_budget import return_irradiance
    from avgsim.pipeline.targets import load_target
    from avgsim.scenes import designed_cubes

    template = CornerCube(
        0.01, kind="solid_metal", metal="Al", window_transmittance=filter_transmittance(850.0)
    )
    cube = designed_cubes(load_target(target_name), template)[0]
    ranges = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0)
    for r in ranges if target_name == "oe_srt" else ranges[1:]:
        total, rel_se = adaptive_total(cube, r)
        expected = return_irradiance(
            cube, r, np.radians(15.0), laser_offset=LASER_OFFSET, laser_divergence=0.14
        )
        assert rel_se <= 0.015
        assert total == pytest.approx(float(expected), rel=TOL["rendered_return_rel"]), r
