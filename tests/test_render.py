"""Rendering with the project's camera rays: radiometry and geometry against closed forms."""

import numpy as np
import pytest

from avgsim.optics.camera import CameraModel
from avgsim.pipeline import ImagerCalibration, v_sensor_from_azel, xy_to_azel
from avgsim.render import render_image, render_pixels, use_variant
from helpers import TOL

# The sensor looking down the world -Z axis from +Z: sensor X -> world -Z, Y -> world X.
R_LOOK_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
# ...from 10 m above the world origin: the plate of plate_scene fills its field.
ABOVE_PLATE = dict(R_world_sensor=R_LOOK_DOWN, t_world_sensor=[0.0, 0.0, 10.0])


def _mi():
    use_variant()
    import mitsuba as mi

    return mi


def plate_scene(reflectance, irradiance):
    mi = _mi()
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 3},
            "plate": {
                "type": "rectangle",
                "to_world": mi.ScalarTransform4f().scale([2.0, 2.0, 1.0]),
                "bsdf": {
                    "type": "diffuse",
                    "reflectance": {"type": "uniform", "value": reflectance},
                },
            },
            "sun": {
                "type": "directional",
                "direction": [0.0, 0.0, -1.0],
                "irradiance": {"type": "uniform", "value": irradiance},
            },
        }
    )


@pytest.mark.slow
def test_lambertian_plate_under_the_sun_has_the_closed_form_radiance():
    # A diffuse plate of reflectance rho under irradiance E at normal incidence has
    # radiance rho E / pi in every direction (to within Mitsuba's float32).
    rho, E = 0.37, 966.0  # E ~ the solar constant in a 1 nm band at 850 nm, times 1000
    pixels = np.array([[512, 512], [400, 600], [620, 450]])
    L = render_pixels(
        plate_scene(rho, E), CameraModel.default(), pixels, spp=16, seed=1, **ABOVE_PLATE
    )
    np.testing.assert_allclose(L, rho * E / np.pi, rtol=TOL["sunlit_plate_rel"])


def disc_scene(radius, towards):
    mi = _mi()
    to_world = mi.ScalarTransform4f().look_at(
        origin=[0, 0, 0],
        target=list(towards),
        up=[0, 0, 1] if abs(towards[2]) < 0.9 * np.linalg.norm(towards) else [1, 0, 0],
    )
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 2},
            "disc": {
                "type": "disk",
                "to_world": to_world @ mi.ScalarTransform4f().scale([radius, radius, 1.0]),
                "emitter": {"type": "area", "radiance": {"type": "uniform", "value": 1.0}},
            },
        }
    )


def disc_centroid(scene, cam, t, q):
    """Intensity-weighted centroid (eqs 1-2) of the disc rendered in a 13x13 ROI about q."""
    x0, y0 = (round(float(c)) for c in q)
    roi = (x0 - 6, y0 - 6, x0 + 6, y0 + 6)
    img = render_image(
        scene, cam, R_world_sensor=R_LOOK_DOWN, t_world_sensor=t, spp=64, seed=2, rois=[roi]
    )
    ys, xs = np.indices(img.shape)
    return (img * xs).sum() / img.sum(), (img * ys).sum() / img.sum()


@pytest.mark.parametrize(("az_deg", "el_deg"), [(0.0, 0.0), (3.1, -2.2), (-5.0, 4.4)])
def test_a_point_at_known_azel_is_recovered_through_eqs_3_to_5(az_deg, el_deg):
    """The round trip DESIGN.md asks for: render a small disc at a known Az/El, take the
    intensity-weighted centroid of the rendered pixels (eqs 1-2), map it through eqs 3-5;
    it must land within 0.05 px of the truth. This pins the imager-to-sensor mapping."""
    r = 30.0
    az, el = np.radians(az_deg), np.radians(el_deg)
    v = v_sensor_from_azel(az, el)
    t = -R_LOOK_DOWN @ (r * v)  # the disc (world origin) seen at (az, el) from the sensor
    cam = CameraModel.pinhole(3643.0, focus_distance=r)
    scene = disc_scene(radius=0.025, towards=t)  # ~3 px across at 30 m
    q = cam.project(v)
    xc, yc = disc_centroid(scene, cam, t, q)
    assert np.hypot(xc - q[0], yc - q[1]) < 0.05
    az2, el2 = xy_to_azel(xc, yc, ImagerCalibration(fl=3643.0))
    assert abs(az2 - az) < 0.05 / 3643 and abs(el2 - el) < 0.05 / 3643


@pytest.mark.slow
def test_same_seed_same_render_and_roi_only():
    scene = plate_scene(0.5, 1.0)
    cam = CameraModel.default()
    kw = dict(spp=4, **ABOVE_PLATE)
    a = render_image(scene, cam, seed=3, rois=[(500, 500, 509, 504)], **kw)
    b = render_image(scene, cam, seed=3, rois=[(500, 500, 509, 504)], **kw)
    np.testing.assert_array_equal(a, b)
    assert np.count_nonzero(a) == 10 * 5 and a[499, 499] == 0


def test_rectangles_render_what_the_same_pixels_listed_do():
    """Three rectangles (padded to four inside, with an empty one) and the same pixels as a
    list, in the same raster order: the same rays, so the same radiance to the bit; and a
    fourth rectangle (a count of its own) likewise."""
    scene = plate_scene(0.5, 1.0)
    cam = CameraModel.default()
    for boxes in (
        [(500, 500, 3, 2), (600, 610, 2, 2), (420, 400, 1, 3)],
        [(500, 500, 3, 2), (600, 610, 2, 2), (420, 400, 1, 3), (10, 20, 2, 1)],
    ):
        listed = [(x, y) for x0, y0, w, h in boxes for y in range(y0, y0 + h)
                  for x in range(x0, x0 + w)]  # fmt: skip
        a = render_pixels(scene, cam, boxes, spp=2, seed=5, **ABOVE_PLATE)
        b = render_pixels(scene, cam, np.array(listed), spp=2, seed=5, **ABOVE_PLATE)
        assert a.shape == (len(listed),) and np.all(a > 0)
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_lambertian_plate_under_the_laser_has_the_closed_form_radiance():
    """A Lambertian disc of radiance L and radius a, seen on axis from distance R, gives the
    irradiance E = pi L a^2 / (a^2 + R^2); a diffuse plate there has radiance rho E / pi."""
    from avgsim.render.build import scene_from_specs
    from avgsim.scenes import MeshSpec, disc_emitter

    rho, a, L, R = 0.6, 0.005, 2.0e6, 12.0
    laser = disc_emitter("laser", [0.0, 0.0, R], [0.0, 0.0, -1.0], a, L, segments=256)
    plate = MeshSpec(
        "plate",
        np.array([[-2.0, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]),
        np.array([[0, 1, 2], [0, 2, 3]]),
        {"type": "diffuse", "reflectance": rho},
    )
    scene = scene_from_specs([plate, laser], integrator={"type": "path", "max_depth": 3})
    cam = CameraModel.default()
    # the sensor 3 cm beside the laser, both looking down at the plate
    t = np.array([0.03, 0.0, R])
    L_plate = render_pixels(
        scene,
        cam,
        np.array([[512, 512], [500, 530]]),
        R_world_sensor=R_LOOK_DOWN,
        t_world_sensor=t,
        spp=256,
        seed=4,
    )
    # the seen plate points lie ~3 cm off the laser axis: cos^4-type falloff below 1e-5
    polygon = 256 / (2 * np.pi) * np.sin(2 * np.pi / 256)  # area of the 256-gon / circle
    expected = rho * L * a**2 * polygon / (a**2 + R**2)
    np.testing.assert_allclose(L_plate, expected, rtol=TOL["disc_lit_plate_rel"])


@pytest.mark.slow
def test_large_renders_are_split_into_launches(monkeypatch):
    import avgsim.render.trace as trace

    monkeypatch.setattr(trace, "MAX_WAVEFRONT", 1 << 12)  # 1,024 pixels a launch at 4 spp
    rois = [(400, 400, 499, 449), (600, 600, 619, 619)]
    img = render_image(
        plate_scene(0.5, 1.0), CameraModel.default(), spp=4, seed=5, rois=rois, **ABOVE_PLATE
    )
    assert np.count_nonzero(img) == 100 * 50 + 20 * 20
    np.testing.assert_allclose(img[400:450, 400:500], 0.5 / np.pi, rtol=TOL["float32_long"])
    np.testing.assert_allclose(img[600:620, 600:620], 0.5 / np.pi, rtol=TOL["float32_long"])


def test_one_scene_rendered_from_successive_poses_follows_each_pose():
    """Pose and ROI enter the compiled kernel as variables: a kernel reused from the cache
    must see each launch's own pose (a stale literal would put every disc in one place)."""
    r = 30.0
    cam = CameraModel.pinhole(3643.0, focus_distance=r)
    scene = disc_scene(radius=0.025, towards=-R_LOOK_DOWN @ (r * v_sensor_from_azel(0.0, 0.0)))
    for az_deg, el_deg in [(0.0, 0.0), (0.02, -0.01), (-0.03, 0.02), (0.0, 0.0)]:
        v = v_sensor_from_azel(np.radians(az_deg), np.radians(el_deg))
        t = -R_LOOK_DOWN @ (r * v)
        q = cam.project(v)
        xc, yc = disc_centroid(scene, cam, t, q)
        assert np.hypot(xc - q[0], yc - q[1]) < 0.05, (az_deg, el_deg)


def test_merging_meshes_of_one_surface_leaves_the_image_unchanged():
    from avgsim.pipeline.iload import default_iload
    from avgsim.render.build import merge_by_surface, scene_from_specs
    from avgsim.scenes import CornerCube, disc_emitter, laser_radiance
    from avgsim.sim.description import iload_geometry

    il = default_iload()
    specs = iload_geometry(il, CornerCube(0.01, kind="solid_metal", spread_alpha=0.06))(850.0)
    merged = merge_by_surface(specs)
    assert len(specs) == 42 and len(merged) == 4  # 8 cubes, 2 plates; 4 surfaces
    assert sum(len(m.faces) for m in merged) == sum(len(s.faces) for s in specs)
    R_ws, t_ws = np.eye(3), np.array([-12.0, -0.5, 0.0])  # 12 m in front of the targets
    laser = disc_emitter("laser", t_ws, [1.0, 0.0, 0.0], 0.005, laser_radiance(1.0, 0.005, 0.14))
    cam = CameraModel.pinhole(il.imager.fl, cx=il.imager.x0, cy=il.imager.y0)
    kw = dict(R_world_sensor=R_ws, t_world_sensor=t_ws, spp=8, seed=5, rois=[(380, 380, 640, 640)])
    a = render_image(scene_from_specs(specs + [laser]), cam, **kw)
    b = render_image(scene_from_specs(specs + [laser], merge=False), cam, **kw)
    assert a.sum() > 0
    # the same rays meet the same triangles: equal up to float32 intersection round-off
    np.testing.assert_allclose(
        a,
        b,
        rtol=TOL["float32_intersection_rel"],
        atol=TOL["float32_intersection_of_max"] * a.max(),
    )


def _pixel_fractions_mc(radius_px, sigma_px, centre, half, n=4_000_000, seed=5):
    """Independent truth: a uniform disc of radius ``radius_px`` about ``centre`` blurred by a
    Gaussian of ``sigma_px``, integrated over the square pixels of the (2 half + 1)^2 window
    about the centre's pixel: the fractions of points drawn in the disc, moved by normal
    draws, that land in each pixel."""
    rng = np.random.default_rng(seed)
    r = radius_px * np.sqrt(rng.random(n))
    a = 2 * np.pi * rng.random(n)
    x = centre[0] + r * np.cos(a) + sigma_px * rng.standard_normal(n)
    y = centre[1] + r * np.sin(a) + sigma_px * rng.standard_normal(n)
    i0, j0 = round(centre[0]), round(centre[1])
    ix, iy = np.rint(x).astype(int) - i0 + half, np.rint(y).astype(int) - j0 + half
    ok = (ix >= 0) & (ix <= 2 * half) & (iy >= 0) & (iy <= 2 * half)
    counts = np.zeros((2 * half + 1, 2 * half + 1))
    np.add.at(counts, (iy[ok], ix[ok]), 1.0)
    return counts / n


@pytest.mark.slow
def test_the_image_plane_blur_convolves_a_spot_with_its_gaussian(sigma_px=0.35):
    """A small emitting disc in focus (0.3 px image radius) at a sub-pixel phase, rendered
    with the blur of ``render_pixels(blur_px=)``: its pixel fractions are the disc, blurred
    by the Gaussian, integrated over each pixel (a Monte Carlo of that, not of the render).
    The unblurred render puts far more in its brightest pixel, so the comparison can fail."""
    r = 30.0
    cam = CameraModel.pinhole(3643.0, focus_distance=r)
    cal = ImagerCalibration(fl=3643.0)
    q = np.array([530.2, 498.65])  # phase (0.2, -0.35)
    v = v_sensor_from_azel(*xy_to_azel(q[0], q[1], cal))
    t = -R_LOOK_DOWN @ (r * v)
    radius_px = 0.3
    scene = disc_scene(radius=radius_px * r / 3643.0, towards=t)
    half = 3
    x0, y0 = (round(float(c)) for c in q)
    roi = (x0 - half, y0 - half, x0 + half, y0 + half)
    img = render_image(
        scene, cam, R_world_sensor=R_LOOK_DOWN, t_world_sensor=t, spp=65536, seed=4,
        rois=[roi], blur_px=sigma_px,
    )[y0 - half : y0 + half + 1, x0 - half : x0 + half + 1]  # fmt: skip
    got = img / img.sum()
    want = _pixel_fractions_mc(radius_px, sigma_px, q, half)
    want = want / want.sum()
    # render noise: ~18k rays hit the disc, a 48% pixel is known to ~0.4% of the spot (the
    # largest of 49 pixels' errors over 8 seeds: 0.0025-0.0065); the spot's spread per axis
    # (its second moment about its centroid) is known far better
    np.testing.assert_allclose(got, want, atol=TOL["blurred_spot_fraction"])
    ys, xs = np.indices(got.shape)

    def spread(f):
        cx, cy = (f * xs).sum(), (f * ys).sum()
        return np.array([(f * (xs - cx) ** 2).sum(), (f * (ys - cy) ** 2).sum()])

    np.testing.assert_allclose(
        spread(got), spread(want), rtol=TOL["blurred_spot_spread_rel"], atol=1e-6
    )
    other = _pixel_fractions_mc(radius_px, 0.35 - sigma_px, q, half)
    assert np.abs(got - other / other.sum()).max() > 5 * TOL["blurred_spot_fraction"]


@pytest.mark.parametrize("blur", [-0.1, float("nan"), float("inf")])
def test_a_negative_or_unknown_blur_is_refused(blur):
    # refused before any ray is made: no scene is needed
    with pytest.raises(ValueError, match="blur_px"):
        render_pixels(None, CameraModel.default(), np.array([[5, 5]]), blur_px=blur,
                      **ABOVE_PLATE)  # fmt: skip
