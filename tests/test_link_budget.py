"""The analytic link budget (avgsim.calibration.link_budget) against independent references:
Fresnel's equations in their textbook forms, the cube placement of scenes.single_reflector,
closed-form range laws, the optical cross-section, the Airy pattern and a thin-lens Monte
Carlo ray trace."""

import dataclasses
import doctest

import numpy as np
import pytest

from avgsim.calibration import link_budget
from avgsim.calibration.link_budget import (
    LinkBudget,
    design_lens,
    face_cosines,
    fraunhofer_range,
    laser_irradiance,
    return_irradiance,
    spot_electrons,
    throughput,
    transition_range,
)
from avgsim.optics import fresnel_normal_reflectance, metal_ior, qe
from avgsim.optics.camera import CameraModel
from avgsim.optics.diffraction import airy_pattern, cross_section
from avgsim.optics.imager import ImagerModel
from avgsim.scenes import CornerCube, cube_to_world, effective_area_fraction, tir_holds
from helpers import TOL

CAMERA = CameraModel.pinhole(3643.0)
THETA_L = 0.14  # rad, the default laser half-angle
PLANCK = 6.62607015e-34  # J s (SI 2019, exact)
LIGHT_SPEED = 299792458.0  # m/s (exact)


# -- references ---------------------------------------------------------------------------


def fresnel_dielectric(theta, n):
    """Unpolarised reflectance from vacuum into index n (Hecht, Optics, eqs 4.42-4.43)."""
    theta = np.asarray(theta, float)
    t = np.arcsin(np.sin(theta) / n)
    rs = -np.sin(theta - t) / np.sin(theta + t)
    rp = np.tan(theta - t) / np.tan(theta + t)
    return 0.5 * (rs**2 + rp**2)


def fresnel_absorbing(theta, n, k):
    """Unpolarised reflectance into an absorbing medium of relative index n + ik, in the
    real form of Born & Wolf (Principles of Optics, section 14.4.1)."""
    s2, c = np.sin(theta) ** 2, np.cos(theta)
    A = n**2 - k**2 - s2
    B = np.sqrt(A**2 + 4 * n**2 * k**2)
    a2, b2 = (B + A) / 2, (B - A) / 2
    a = np.sqrt(a2)
    Rs = (a2 + b2 - 2 * a * c + c**2) / (a2 + b2 + 2 * a * c + c**2)
    st = np.sin(theta) * np.tan(theta)
    Rp = Rs * (a2 + b2 - 2 * a * st + st**2) / (a2 + b2 + 2 * a * st + st**2)
    return 0.5 * (Rs + Rp)


def internal_direction(tilt, azimuth, n):
    """The incoming light (world -Z) in the frame of the cube that single_reflector places
    with cube_to_world, refracted by Snell's law in angle form."""
    axis_world = [
        np.sin(tilt) * np.cos(azimuth),
        np.sin(tilt) * np.sin(azimuth),
        np.cos(tilt),
    ]
    d = cube_to_world(axis_world).T @ [0.0, 0.0, -1.0]
    a = np.ones(3) / np.sqrt(3)
    tangential = d - (d @ a) * a
    if np.linalg.norm(tangential) < 1e-15:
        return d
    e = tangential / np.linalg.norm(tangential)
    theta_r = np.arcsin(np.sin(tilt) / n)
    return -np.cos(theta_r) * a + np.sin(theta_r) * e


def thin_lens_trace(cube, range_m, camera_offset, camera_radius, rng, n_rays=500_000):
    """Monte Carlo thin-lens ray trace at normal incidence, paraxial, independent of the
    link budget: a point source (the laser) on the cube axis at ``range_m``; entry points
    uniform in the aperture; the lens deflects each ray by x / |f| on the way in; it
    crosses the depth 2L at slope / n with point inversion through the vertex axis; the
    stop drops rays leaving outside the aperture; the lens deflects again on the way out;
    the ray is followed to the source plane. Returns E_cam / (E rho): the fraction landing
    in the camera disc times the aperture area over the disc's."""
    R, L, n, F = cube.radius, cube.depth, cube.n_glass, abs(cube.lens_focal_length)
    r = R * np.sqrt(rng.random(n_rays))
    phi = 2 * np.pi * rng.random(n_rays)
    entry = np.stack([r * np.cos(phi), r * np.sin(phi)], -1)
    slope = entry / range_m + entry / F  # from the source, then the lens
    exit_ = -(entry + 2 * L * slope / n)  # point inversion after 2 L inside
    passed = np.sum(exit_**2, -1) <= R**2  # the stop in the front plane
    out = -slope + exit_ / F  # out of the glass, then the lens again
    land = exit_ + range_m * out
    hit = passed & (np.sum((land - [camera_offset, 0.0]) ** 2, -1) <= camera_radius**2)
    return hit.sum() / n_rays * R**2 / camera_radius**2, np.sqrt(hit.sum()) / max(hit.sum(), 1)


def paraxial_return(cube, range_m):
    """Exact paraxial E_cam / (E rho) of the thin-lens trace above (same model, solved in
    closed form): an entry point e lands at -e (1 + D/|f|)(2 + 2L/(n D) + 2L/(n |f|))."""
    L, n, F, D = cube.depth, cube.n_glass, abs(cube.lens_focal_length), range_m
    return 1.0 / ((1 + D / F) * (2 + 2 * L / (n * D) + 2 * L / (n * F))) ** 2


def per_irradiance(range_m):
    """E: the top-hat laser's irradiance per watt."""
    return 1.0 / (np.pi * (np.asarray(range_m) * THETA_L) ** 2)


# -- geometry and throughput ----------------------------------------------------------------


@pytest.mark.parametrize("kind", ["hollow", "solid_metal"])
def test_face_cosines_follow_the_single_reflector_placement(kind):
    cube = CornerCube(0.01, kind=kind)
    for tilt in np.radians([0.0, 7.0, 20.0, 41.0, 89.0]):
        for azimuth in [0.0, 0.7, 2.5, -1.9]:
            expected = np.abs(internal_direction(tilt, azimuth, cube.n_glass))
            got = face_cosines(cube, tilt, azimuth)
            np.testing.assert_allclose(got, expected, atol=TOL["cube_face_direction_abs"])


def test_throughput_with_perfect_mirrors_is_the_fresnel_loss_alone():
    tilt = np.radians([1.0, 10.0, 25.0, 45.0])
    solid = CornerCube(0.01, kind="solid_metal", metal=None, window_transmittance=0.9)
    T = 1.0 - fresnel_dielectric(tilt, solid.n_glass)
    np.testing.assert_allclose(throughput(solid, tilt), T**2 * 0.81, atol=TOL["fresnel_abs"])
    T0 = 1.0 - fresnel_normal_reflectance(solid.n_glass)
    assert throughput(solid, 0.0) == pytest.approx(T0**2 * 0.81, abs=TOL["fresnel_abs"])
    hollow = CornerCube(0.01, kind="hollow", metal=None, window_transmittance=0.9)
    np.testing.assert_allclose(throughput(hollow, tilt), 0.81, atol=TOL["fresnel_abs"])


@pytest.mark.parametrize(("kind", "outside"), [("hollow", 1.0), ("solid_metal", None)])
def test_metal_faces_reflect_by_fresnel_for_an_absorbing_medium(kind, outside):
    cube = CornerCube(0.01, kind=kind, metal="Al")
    n_out = cube.n_glass if outside is None else outside
    m = complex(metal_ior("Al", 850.0)) / n_out
    tilt, azimuth = np.radians(12.0), 0.4
    cosines = np.abs(internal_direction(tilt, azimuth, cube.n_glass))
    mirrors = np.prod(fresnel_absorbing(np.arccos(cosines), m.real, m.imag))
    front = 1.0 if kind == "hollow" else (1.0 - fresnel_dielectric(tilt, cube.n_glass)) ** 2
    assert throughput(cube, tilt, azimuth) == pytest.approx(front * mirrors, abs=TOL["fresnel_abs"])
    if kind == "solid_metal":  # aluminium under glass reflects less than in vacuum
        T0 = 1.0 - fresnel_normal_reflectance(cube.n_glass)
        hollow = throughput(CornerCube(0.01, kind="hollow", metal="Al"), 0.0)
        assert throughput(cube, 0.0) / T0**2 < hollow - 0.05


def test_tir_cube_is_lossless_exactly_while_tir_holds():
    cube = CornerCube(0.01, kind="solid_tir")
    n = cube.n_glass
    held = lost = 0
    for tilt in np.radians(np.arange(0.0, 60.0, 4.0)):
        for azimuth in np.linspace(0.0, 2 * np.pi, 13):
            d = internal_direction(tilt, azimuth, n)
            T2 = (1.0 - fresnel_dielectric(max(tilt, 1e-9), n)) ** 2
            rho = float(throughput(cube, tilt, azimuth))
            if tir_holds(d, n):
                held += 1
                assert rho == pytest.approx(T2, abs=TOL["fresnel_abs"])
            else:  # partial reflection where a face lost TIR, Hecht's form glass to vacuum
                lost += 1
                cos_f = np.abs(d)
                angle = np.arccos(np.maximum(cos_f, np.sqrt(1 - 1 / n**2)))
                faces = np.where(
                    cos_f < np.sqrt(1 - 1 / n**2), 1.0, fresnel_dielectric(angle, 1 / n)
                )
                assert rho < T2
                assert rho == pytest.approx(T2 * np.prod(faces), abs=TOL["fresnel_abs"])
    assert held > 20 and lost > 20


# -- range laws -----------------------------------------------------------------------------


def log_slope(cube, range_m, **kw):
    h = 1e-4
    e = return_irradiance(cube, range_m * np.exp([-h, h]), 0.0, **kw)
    return float(np.diff(np.log(e))[0] / (2 * h))


def test_lens_return_falls_as_d2_near_and_d4_far_turning_at_2_over_k():
    """E_cam = E rho / (2 + D k)^2 with E ~ D^-2: the exponent is -2 - 2 D k / (2 + D k),
    -3 exactly at the transition range 2 / k."""
    cube = CornerCube(0.0095, kind="solid_metal").with_divergence(0.03)
    D_t = transition_range(cube)
    assert D_t == pytest.approx(2 * cube.radius / 0.03, rel=TOL["roundoff_amplified"])
    kw = {"laser_offset": 0.0}
    assert log_slope(cube, D_t, **kw) == pytest.approx(-3.0, abs=TOL["log_slope_abs"])
    assert log_slope(cube, 1e-4 * D_t, **kw) == pytest.approx(-2.0, abs=TOL["log_slope_abs"])
    assert log_slope(cube, 1e4 * D_t, **kw) == pytest.approx(-4.0, abs=TOL["log_slope_abs"])
    # the asymptotes: E rho gain / 4 near, E rho gain / (D k)^2 far
    rho = throughput(cube, 0.0) * cube.lobe_gain
    for D, expected in [(1e-5 * D_t, 0.25), (1e5 * D_t, 1.0 / (1e5 * D_t * cube.lobe_scale) ** 2)]:
        e = return_irradiance(cube, D, 0.0, **kw)
        assert e == pytest.approx(expected * rho * per_irradiance(D), rel=TOL["asymptote_rel"])


def test_lens_return_carries_cos_squared_the_throughput_and_the_gain():
    cube = CornerCube(0.019, kind="solid_metal").with_divergence(0.01)
    tilt = np.radians(15.0)
    D = np.array([5.0, 50.0])
    expected = (
        per_irradiance(D)
        * throughput(cube, tilt)
        * cube.lobe_gain
        * np.cos(tilt) ** 2
        / (2 + D * cube.lobe_scale) ** 2
    )
    np.testing.assert_allclose(
        return_irradiance(cube, D, tilt), expected, rtol=TOL["roundoff_long"]
    )


def test_camera_leaves_the_lens_return_where_the_overlap_ends():
    """Along the tilt direction the camera is inside while b cos(theta) / (2 + D k) <=
    R - d; across it while b / (2 + D k) <= sqrt(R^2 - d^2) (renderer's direction-cosine
    lobe, docs/link-budget.md)."""
    cube = CornerCube(0.0095, kind="solid_metal").with_divergence(0.03)
    tilt, b, k, R = np.radians(15.0), 0.03, cube.lobe_scale, cube.radius
    d = cube.depth * np.tan(np.arcsin(np.sin(tilt) / cube.n_glass))
    along = (b * np.cos(tilt) / (R - d) - 2) / k
    across = (b / np.sqrt(R**2 - d**2) - 2) / k
    for azimuth, edge in [(0.0, along), (np.pi, along), (np.pi / 2, across)]:
        e = return_irradiance(cube, edge * np.array([0.999, 1.001]), tilt, azimuth)
        assert e[0] == 0.0 and e[1] > 0.0, azimuth


def test_bare_cube_near_field_fills_the_doubled_footprint():
    """No lens, D < (2R)^2 / lambda: E rho / 4 inside the beam-projected overlap doubled,
    (b_par / cos(theta), b_perp) / 2 in Ov; the 3 cm camera misses a 19 mm cube's return."""
    cube = CornerCube(0.0095, kind="solid_metal", metal=None)
    D = 10.0
    assert D < fraunhofer_range(cube)
    assert return_irradiance(cube, D, 0.0) == 0.0
    rho = throughput(cube, 0.0)
    assert return_irradiance(cube, D, 0.0, laser_offset=0.0) == pytest.approx(
        per_irradiance(D) * rho / 4, rel=TOL["roundoff_long"]
    )
    tilt = np.radians(20.0)
    d = cube.depth * np.tan(np.arcsin(np.sin(tilt) / cube.n_glass))
    edge = 2 * np.cos(tilt) * (cube.radius - d)
    inside = return_irradiance(cube, D, tilt, laser_offset=0.999 * edge)
    assert inside == pytest.approx(
        per_irradiance(D) * throughput(cube, tilt) / 4, rel=TOL["roundoff_long"]
    )
    assert return_irradiance(cube, D, tilt, laser_offset=1.001 * edge) == 0.0


@pytest.mark.parametrize("tilt_deg", [0.0, 20.0])
def test_bare_cube_far_field_peak_is_the_cross_section(tilt_deg):
    """On axis in the far field, E_cam D^2 = E sigma / (4 pi), sigma = rho 4 pi A^2 /
    lambda^2 with A from effective_area_fraction."""
    cube = CornerCube(0.0095, kind="solid_metal", metal=None)
    tilt = np.radians(tilt_deg)
    D = np.array([2.0, 20.0]) * fraunhofer_range(cube)
    ratio = cube.depth / cube.radius  # sqrt(2) and the bezel
    area = effective_area_fraction(tilt, cube.n_glass, ratio) * np.pi * cube.radius**2
    sigma = cross_section(area, 850.0, throughput(cube, tilt))
    e = return_irradiance(cube, D, tilt, laser_offset=0.0)
    np.testing.assert_allclose(
        e * D**2, per_irradiance(D) * sigma / (4 * np.pi), rtol=TOL["cross_section_rel"]
    )


def test_bare_cube_far_field_off_axis_is_the_airy_pattern():
    cube = CornerCube(0.0095, kind="hollow", metal=None)
    D = 2.0 * fraunhofer_range(cube)
    x = np.linspace(0.0, 8.0, 17)  # out past the second dark ring
    alpha = x * 850e-9 / (np.pi * 2 * cube.radius)
    e = np.array([float(return_irradiance(cube, D, 0.0, laser_offset=a * D)) for a in alpha])
    np.testing.assert_allclose(
        e / e[0], airy_pattern(alpha, 2 * cube.radius, 850.0), atol=TOL["airy_of_peak"]
    )


# -- the Monte Carlo check --------------------------------------------------------------------


def test_thin_lens_ray_trace_reproduces_the_return_across_the_transition(rng):
    """A 10 mm cube with a 5 mrad lens (2 / k = 2 m) at 0.25-10 times the transition
    range: the traced irradiance matches E rho gain / (2 + D k)^2 within 3%. The link
    budget leaves out terms of order 2L / (n D) (the cube's depth seen from a near source),
    1.5% at 0.5 m here; the trace's standard error is about 0.3%. The camera disc sits
    inside the footprint, scaled with it; a 3 cm offset at 0.3 m is outside the return, in
    both."""
    cube = CornerCube(0.005, kind="solid_metal", metal=None).with_divergence(0.005)
    k = cube.lobe_scale
    assert transition_range(cube) == pytest.approx(2.0, rel=TOL["roundoff_amplified"])
    for D in [0.5, 2.0, 6.0, 20.0]:
        footprint = cube.radius * (2 + D * k)
        b, r = 0.3 * footprint, 0.5 * footprint
        traced, se = thin_lens_trace(cube, D, b, r, rng)
        model = return_irradiance(cube, D, 0.0, laser_offset=b) / (
            per_irradiance(D) * throughput(cube, 0.0)
        )
        assert se < 0.005
        assert traced == pytest.approx(model, rel=TOL["thin_lens_mc_rel"]), D
    traced, _ = thin_lens_trace(cube, 0.3, 0.03, CAMERA.pupil_diameter / 2, rng)
    assert traced == 0.0 and return_irradiance(cube, 0.3, 0.0) == 0.0


def test_thin_lens_trace_departs_from_the_model_by_the_stated_terms(rng):
    """For the 19 mm, 30 mrad design the trace agrees with its exact paraxial closed form
    to 1%. The link budget's gain (the stop's loss of the rays the lens walks outward, 6%
    here) makes it agree in the far field; at 0.3 m it is high by the 2L / (n D) terms,
    about 4% (docs/link-budget.md)."""
    cube = CornerCube(0.0095, kind="solid_metal", metal=None).with_divergence(0.03)
    assert 0.93 < cube.lobe_gain < 0.95
    traced = {}
    for D in [0.3, 1.0, 30.0]:
        footprint = cube.radius * (2 + D * cube.lobe_scale)
        traced[D], _ = thin_lens_trace(cube, D, 0.3 * footprint, 0.5 * footprint, rng)
        expected = paraxial_return(cube, D)
        assert traced[D] == pytest.approx(expected, rel=TOL["thin_lens_paraxial_rel"]), D

    def model(D):
        e = return_irradiance(cube, D, 0.0, laser_offset=0.0)
        return e / (per_irradiance(D) * throughput(cube, 0.0))

    assert model(30.0) == pytest.approx(traced[30.0], rel=TOL["thin_lens_paraxial_rel"])
    assert 1.02 < model(0.3) / traced[0.3] < 1.06


def tilted_thin_lens_trace(cube, range_m, tilt, camera_radius, rng, n_rays=500_000):
    """The thin-lens trace in 3-D for a hollow cube tilted by ``tilt`` toward the source,
    vectors in the cube frame (vertex at the origin, faces the coordinate planes): the lens
    changes tangential direction cosines by the window-plane offset over |f| on the way in
    and out, the three mirrors invert the direction and the point through the vertex. The
    camera disc is centred on the source (the laser). Returns E_cam / E."""
    R, L, F = cube.radius, cube.depth, abs(cube.lens_focal_length)
    a = np.ones(3) / np.sqrt(3)
    e1 = np.array([1.0, -1.0, 0.0]) / np.sqrt(2)
    e2 = np.cross(a, e1)
    centre = L * a
    u = np.cos(tilt) * a + np.sin(tilt) * e1  # toward the source
    source = centre + range_m * u

    def lens(v, p):
        t1 = v @ e1 + (p - centre) @ e1 / F
        t2 = v @ e2 + (p - centre) @ e2 / F
        normal = np.sign(v @ a) * np.sqrt(1 - t1**2 - t2**2)
        return t1[:, None] * e1 + t2[:, None] * e2 + normal[:, None] * a

    r = R * np.sqrt(rng.random(n_rays))
    phi = 2 * np.pi * rng.random(n_rays)
    entry = centre + (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2
    v = entry - source
    v = lens(v / np.linalg.norm(v, axis=1)[:, None], entry)
    exit_ = -(entry + (-2 * L / (v @ a))[:, None] * v)
    passed = np.linalg.norm(exit_ - centre, axis=1) <= R
    out = lens(-v, exit_)
    land = exit_ + ((source - exit_) @ u / (out @ u))[:, None] * out - source
    hit = passed & (np.linalg.norm(land, axis=1) <= camera_radius)
    return hit.sum() / n_rays * R**2 * np.cos(tilt) / camera_radius**2


def test_tilted_near_field_footprint_is_anisotropic(rng):
    """At tilt the retroreflection doubles the overlap as the beam sees it (shrunk by
    cos(theta) along the tilt) while the lens spreads it in window-plane direction cosines
    (stretched by 1 / cos(theta)): the exact paraxial irradiance is
    E rho gain cos^2 / ((2 cos^2 + D k)(2 + D k)). The link budget, like the renderer's
    lobe, uses (2 + D k)^2 and is low by (2 cos^2 + D k) / (2 + D k) near the transition:
    5% for this 10 mm, 10 mrad hollow cube at 20 deg and 1.5 m (docs/link-budget.md)."""
    cube = CornerCube(0.005, kind="hollow", metal=None).with_divergence(0.01)
    tilt, k = np.radians(20.0), cube.lobe_scale
    d = cube.depth * np.tan(tilt)
    c2 = np.cos(tilt) ** 2
    for D in [1.5, 4.0]:
        camera_radius = 0.8 * (cube.radius - d) * (2 * np.cos(tilt) + D * k / np.cos(tilt))
        traced = tilted_thin_lens_trace(cube, D, tilt, camera_radius, rng)
        exact = cube.lobe_gain * c2 / ((2 * c2 + D * k) * (2 + D * k))
        assert traced == pytest.approx(exact, rel=TOL["thin_lens_tilted_rel"]), D
        model = return_irradiance(cube, D, tilt, laser_offset=0.0) / per_irradiance(D)
        assert model / traced == pytest.approx(
            (2 * c2 + D * k) / (2 + D * k), rel=TOL["thin_lens_tilted_rel"]
        )


# -- electrons, shapes, errors ----------------------------------------------------------------


def test_electrons_are_the_irradiance_through_the_pupil_counted_in_photons():
    cube = CornerCube(0.019, kind="solid_metal").with_divergence(0.01)
    D, tilt = np.array([3.0, 30.0, 300.0]), np.radians(15.0)
    imager = ImagerModel(qe_variant="standard")
    n = spot_electrons(cube, CAMERA, D, tilt, power=2.0, exposure=0.05, imager=imager)
    photons_per_joule = 850e-9 / (PLANCK * LIGHT_SPEED)
    expected = (
        return_irradiance(cube, D, tilt)
        * 2.0
        * np.pi
        * (CAMERA.focal_length / 2.8) ** 2
        / 4
        * 0.9
        * qe(850.0, variant="standard")
        * 0.05
        * photons_per_joule
    )
    np.testing.assert_allclose(n, expected, rtol=TOL["roundoff_long"])
    budget = LinkBudget(cube, CAMERA, imager)
    np.testing.assert_allclose(budget.electrons(D, tilt, power=2.0, exposure=0.05), n)
    np.testing.assert_allclose(
        budget.irradiance_per_watt(D, tilt), return_irradiance(cube, D, tilt)
    )
    assert laser_irradiance(2.0, D) == pytest.approx(
        2.0 * per_irradiance(D), rel=TOL["roundoff_long"]
    )


@pytest.mark.parametrize("lens", [True, False])
def test_results_broadcast_over_range_tilt_and_azimuth(lens):
    cube = CornerCube(0.0095, kind="solid_metal")
    cube = cube.with_divergence(0.03) if lens else cube
    D = np.array([[1.0], [10.0], [1000.0]])
    tilt = np.radians([0.0, 5.0, 10.0, 15.0])
    azimuth = np.array([0.0, 1.0]).reshape(2, 1, 1)
    e = return_irradiance(cube, D, tilt, azimuth)
    assert e.shape == (2, 3, 4)
    assert np.all(np.isfinite(e)) and np.all(e >= 0)
    np.testing.assert_allclose(e[1, 2, 3], return_irradiance(cube, 1000.0, tilt[3], 1.0))
    assert np.shape(return_irradiance(cube, 10.0, 0.0)) == ()
    assert throughput(cube, tilt, azimuth).shape == (2, 1, 4)
    assert face_cosines(cube, tilt, azimuth).shape == (2, 1, 4, 3)
    n = spot_electrons(cube, CAMERA, D, tilt, power=np.array([1.0, 2.0, 3.0, 4.0]), exposure=0.05)
    assert n.shape == (3, 4)


def test_cube_beyond_its_cutoff_returns_nothing():
    cube = CornerCube(0.0095, kind="hollow").with_divergence(0.03)
    assert return_irradiance(cube, 10.0, np.radians([36.0, 90.0])).tolist() == [0.0, 0.0]
    bare = CornerCube(0.0095, kind="hollow")
    assert return_irradiance(bare, [10.0, 1e4], np.pi / 2, laser_offset=0.0).tolist() == [0, 0]


def test_bad_inputs_get_specific_errors():
    cube = CornerCube(0.0095, kind="solid_metal").with_divergence(0.03)
    with pytest.raises(ValueError, match=r"range_m .*expected ranges > 0"):
        return_irradiance(cube, [10.0, -1.0], 0.0)
    with pytest.raises(ValueError, match="range_m contains NaN"):
        return_irradiance(cube, np.nan, 0.0)
    with pytest.raises(ValueError, match="tilt contains NaN"):
        throughput(cube, np.nan)
    with pytest.raises(ValueError, match=r"\|tilt\| <= pi/2"):
        return_irradiance(cube, 10.0, np.radians(91.0))
    with pytest.raises(ValueError, match="radians, not degrees"):
        return_irradiance(cube, 10.0, 15.0)
    with pytest.raises(ValueError, match="do not broadcast"):
        return_irradiance(cube, [1.0, 2.0], [0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="laser_offset"):
        return_irradiance(cube, 10.0, 0.0, laser_offset=-0.03)
    with pytest.raises(ValueError, match=r"band_nm is 808\.0"):
        spot_electrons(cube, CAMERA, 10.0, 0.0, power=1.0, exposure=0.05, band_nm=808.0)
    with pytest.raises(ValueError, match="no transmittance at 850"):
        spot_electrons(
            cube,
            CameraModel.pinhole(3643.0, transmittance={808.0: 0.9}),
            10.0,
            0.0,
            power=1.0,
            exposure=0.05,
        )
    with pytest.raises(ValueError, match="exposure"):
        spot_electrons(cube, CAMERA, 10.0, 0.0, power=1.0, exposure=0.0)
    with pytest.raises(ValueError, match="circular aperture only"):
        return_irradiance(dataclasses.replace(cube, aperture="hexagonal"), 10.0, 0.0)
    with pytest.raises(ValueError, match="roughness is not modelled"):
        throughput(CornerCube(0.01, spread_alpha=0.06), 0.0)
    with pytest.raises(ValueError, match="fraunhofer_range"):
        transition_range(CornerCube(0.01))
    with pytest.raises(TypeError, match="CornerCube"):
        throughput("cube", 0.0)


# -- design -----------------------------------------------------------------------------------


def test_design_bounds_the_divergence_from_both_sides():
    cube = CornerCube(0.0095, kind="solid_metal")
    margin = np.radians(15.0)
    kw = dict(min_range=1.0, tilt_margin=margin, power=2.0, exposure=0.05)
    design = design_lens(cube, CAMERA, signal_range=100.0, min_electrons=2000.0, **kw)
    assert design.feasible and 0 < design.divergence_min < design.divergence_max
    tilts, azimuths = np.meshgrid(np.linspace(0, margin, 7), np.linspace(0, 2 * np.pi, 37))
    # just above divergence_min the camera is inside at min_range for every tilt; below, not
    wide = cube.with_divergence(design.divergence_min * 1.001)
    assert np.all(return_irradiance(wide, 1.0, tilts, azimuths) > 0)
    narrow = cube.with_divergence(design.divergence_min * 0.99)
    assert np.any(return_irradiance(narrow, 1.0, tilts, azimuths) == 0)
    # at divergence_max the worst tilt gives min_electrons at signal_range
    widest = cube.with_divergence(design.divergence_max)
    n = spot_electrons(widest, CAMERA, 100.0, tilts, azimuths, power=2.0, exposure=0.05)
    assert n.min() == pytest.approx(2000.0, rel=TOL["design_electrons_rel"])
    np.testing.assert_allclose(
        design.electrons,
        spot_electrons(
            design.cube,
            CAMERA,
            design.ranges,
            np.array([[0.0], [margin]]),
            power=2.0,
            exposure=0.05,
        ),
    )
    assert design.cube.return_divergence == pytest.approx(
        design.divergence_min, rel=TOL["roundoff_amplified"]
    )
    # a requirement no divergence meets is reported, not hidden
    far = design_lens(cube, CAMERA, signal_range=300.0, min_electrons=2000.0, **kw)
    assert not far.feasible and far.divergence_max < far.divergence_min
    with pytest.raises(ValueError, match="cutoff"):
        design_lens(
            cube,
            CAMERA,
            signal_range=100.0,
            min_electrons=1.0,
            **(kw | {"tilt_margin": np.radians(70.0)}),
        )


def test_docstring_examples_run():
    result = doctest.testmod(
        link_budget,
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
        extraglobs={"np": np},
    )
    assert result.attempted > 10 and result.failed == 0
