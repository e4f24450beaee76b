"""Target optics as built: the negative lens, its return lobe, dihedral offsets.

References come from outside the renderer's lobe: the paraxial thin-lens chain (closed
form, scenes.CornerCube.lobe_scale), the lens ray traced as the concave glass surface it
is (lens_model="geometry"), and three successive vector reflections off tilted faces.
"""

import itertools

import numpy as np
import pytest

from avgsim.render.build import scene_from_specs
from avgsim.render.specular import trace_specular
from avgsim.scenes import CornerCube, cube_to_world
from avgsim.scenes.cornercube import AXIS, face_normals
from helpers import TOL

RAYS = 200_000
LAUNCH = 1.3  # beam radius, in aperture radii: the whole window is lit


def returned_beam(cube, tilt_deg=0.0, *, lens_model="lobe", seed=3, rays=RAYS):
    """A parallel beam (1 W/m^2) down the world -Z axis onto the cube (front-face centre
    at the origin, axis tilted by tilt_deg toward +X), traced with Mitsuba's own
    intersections and BSDFs. Returns the tangential direction cosines (x, y) of the light
    that came back through the cube (three faces, and the window in and out if it has
    one) and its power (W)."""
    tilt = np.radians(tilt_deg)
    axis = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    specs = cube.meshes(cube_to_world(axis), -axis * cube.depth, lens_model=lens_model)
    scene = scene_from_specs(specs, integrator={"type": "path", "max_depth": 8}, merge=False)
    rng = np.random.default_rng(seed)
    r = LAUNCH * cube.radius * np.sqrt(rng.random(rays))
    phi = 2.0 * np.pi * rng.random(rays)
    origins = np.stack([r * np.cos(phi), r * np.sin(phi), np.full(rays, 0.05)], -1)
    directions = np.tile([0.0, 0.0, -1.0], (rays, 1))
    window = cube.kind != "hollow" or cube.lens_focal_length is not None
    one_pass = 5 if window else 3
    # one interaction more than a pass, in which the ray leaves: what the rays counted need
    # (a longer path is never counted; each further bounce costs a larger compiled kernel)
    _, d, w, bounces = trace_specular(
        scene, origins, directions, max_bounces=one_pass + 1, seed=seed
    )
    back = (w > 0) & (d[:, 2] > 0) & (bounces == one_pass)
    power = w[back] * np.pi * (LAUNCH * cube.radius) ** 2 / rays
    return d[back, :2], power


def radiant_intensity(dirs, power, edges):
    """Radiant intensity (W/sr per W/m^2) in rings of the angle from the retro direction."""
    h, _ = np.histogram(np.hypot(dirs[:, 0], dirs[:, 1]), edges, weights=power)
    return h / (np.pi * np.diff(edges**2))


def fresnel_t(cos_i, n):
    """Unpolarised Fresnel transmittance from vacuum into glass of index n."""
    sin_t = np.sqrt(1.0 - cos_i**2) / n
    cos_t = np.sqrt(1.0 - sin_t**2)
    rs = ((cos_i - n * cos_t) / (cos_i + n * cos_t)) ** 2
    rp = ((n * cos_i - cos_t) / (n * cos_i + cos_t)) ** 2
    return 1.0 - 0.5 * (rs + rp)


@pytest.fixture(scope="module")
def srt_cube():
    # A 19 mm metal-backed fused-silica cube (perfect mirrors) with a 30 mrad lens
    return CornerCube(0.0095, kind="solid_metal", metal=None).with_divergence(0.03)


@pytest.fixture(scope="module")
def traced(srt_cube):
    """The lens ray traced as built, at normal incidence (two tests share it: their xdist
    group keeps them on one worker, which traces it once)."""
    return returned_beam(srt_cube, lens_model="geometry")


# The tests of the two beams at normal incidence (the lens traced, the lobe sampled).
TRACED = pytest.mark.xdist_group("target_optics_normal_incidence")


def test_with_divergence_inverts_the_paraxial_lens_formula():
    cube = CornerCube(0.019, kind="hollow", metal=None)
    for theta in (0.002, 0.01, 0.04):
        c = cube.with_divergence(theta)
        assert c.return_divergence == pytest.approx(theta, rel=TOL["roundoff_iterative"])
        # thin lens: the two passes deflect by R/|f| each; the depth adds a little
        F = abs(c.lens_focal_length)
        assert c.return_divergence == pytest.approx(2 * c.radius / F, rel=2 * c.depth / F)
    with pytest.raises(ValueError, match="lens_focal_length"):
        CornerCube(0.01, lens_focal_length=0.5)
    with pytest.raises(ValueError, match="spread_alpha"):
        CornerCube(0.01, lens_focal_length=-0.5, spread_alpha=0.05)


@pytest.mark.slow
@TRACED
def test_ray_traced_lens_divergence_matches_the_paraxial_formula(srt_cube, traced):
    """The concave front face, ray traced: every returned ray leaves at k times its exit
    point's distance from the axis (k the paraxial lobe_scale), and the cone's edge is at
    k R. Within 3%."""
    dirs, power = traced
    angle = np.hypot(dirs[:, 0], dirs[:, 1])
    assert angle.max() == pytest.approx(srt_cube.return_divergence, rel=TOL["lens_paraxial_rel"])
    # the edge holds 1% of the rays within 2% of the paraxial half-angle
    assert np.quantile(angle, 0.99) == pytest.approx(
        srt_cube.return_divergence, rel=TOL["lens_paraxial_rel"]
    )
    # the returned power is the lens's gain (rim rays walk onto the mount) times the
    # front face's Fresnel transmittance in and out, over the aperture
    n = srt_cube.n_glass
    expected = srt_cube.lobe_gain * fresnel_t(1.0, n) ** 2 * np.pi * srt_cube.radius**2
    assert power.sum() == pytest.approx(expected, rel=TOL["lens_paraxial_rel"])


@pytest.fixture(scope="module")
def lobe(srt_cube):
    """The return lobe (the window BSDF, sampled) at normal incidence."""
    return returned_beam(srt_cube, lens_model="lobe")


def lobe_rings(cube):
    """Five rings of equal solid angle out to 0.9 of the return cone's half-angle
    (~30,000 of the RAYS returned rays each: 0.6% noise)."""
    return cube.return_divergence * np.sqrt(np.linspace(0.0, 0.9, 6))


@pytest.mark.slow
@TRACED
def test_sampled_lobe_matches_the_ray_traced_lens(srt_cube, traced, lobe):
    """Radiant intensity vs angle from the return lobe against the lens ray traced as
    built, at normal incidence: ring by ring within 3%."""
    edges = lobe_rings(srt_cube)
    np.testing.assert_allclose(
        radiant_intensity(*lobe, edges),
        radiant_intensity(*traced, edges),
        rtol=TOL["lens_paraxial_rel"],
    )


@pytest.mark.slow
@TRACED
def test_sampled_lobe_has_the_closed_form_intensity(srt_cube, lobe):
    """The lobe's radiant intensity per unit irradiance is T^2 gain / k^2 (the paraxial
    lens, Fresnel in and out) in every ring, within 3%."""
    n = srt_cube.n_glass
    closed = fresnel_t(1.0, n) ** 2 * srt_cube.lobe_gain / srt_cube.lobe_scale**2
    np.testing.assert_allclose(
        radiant_intensity(*lobe, lobe_rings(srt_cube)), closed, rtol=TOL["lens_paraxial_rel"]
    )


@pytest.mark.slow
@TRACED
def test_sampled_lobe_returns_nothing_beyond_its_cone(srt_cube, lobe):
    dirs, _ = lobe
    assert np.hypot(*dirs.T).max() <= srt_cube.return_divergence * (1 + 1e-4)


@pytest.mark.slow
def test_sampled_lobe_follows_the_lens_at_tilt(srt_cube):
    """At 10 deg the active area shrinks and the cone takes its shape; the lobe keeps the
    returned power of the ray-traced lens within 5% (measured 3%: the thin-phase model of
    the lens ignores its astigmatism off axis and the rim walk-off's change with tilt).
    50,000 rays each: ~60% come back, so each power's Monte Carlo error is ~0.4% and their
    ratio's ~0.6%, well inside the 2% the model leaves."""
    lobe = returned_beam(srt_cube, 10.0, lens_model="lobe", rays=50_000)[1].sum()
    ray_traced = returned_beam(srt_cube, 10.0, lens_model="geometry", rays=50_000)[1].sum()
    assert lobe == pytest.approx(ray_traced, rel=TOL["lobe_vs_traced_rel"])


def six_beams(d_in, normals):
    """Directions after three successive reflections off the faces, in every order."""
    out = []
    for order in itertools.permutations(range(3)):
        d = np.array(d_in, float)
        for a in order:
            d = d - 2.0 * (d @ normals[a]) * normals[a]
        out.append(d)
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("offset", [2e-4, 1e-3])
def test_dihedral_offsets_split_the_return_into_six_beams(offset):
    """A hollow cube whose dihedral angles are 90 deg + offset: the traced return goes
    into six beams, each where three vector reflections off the tilted face normals (in
    that face order) send it, within 1% of the deviation; the deviation is about
    2 sqrt(6)/sqrt(3)... ~3.27 offset for a hollow cube (the published figure)."""
    cube = CornerCube(0.0127, kind="hollow", metal=None, dihedral_offset=offset)
    normals = face_normals(offset)
    # the dihedral angle between each pair of faces is 90 deg + offset
    for a, b in itertools.combinations(range(3), 2):
        assert np.pi - np.arccos(normals[a] @ normals[b]) == pytest.approx(
            np.pi / 2 + offset, abs=TOL["roundoff_long"]
        )
    R = cube_to_world([0.0, 0.0, 1.0])
    d_in_cube = R.T @ np.array([0.0, 0.0, -1.0])
    predicted = six_beams(d_in_cube, normals) @ R.T  # world frame
    deviation = np.linalg.norm(predicted + np.array([0.0, 0.0, -1.0]), axis=1)
    assert np.allclose(deviation, deviation[0], rtol=TOL["dihedral_symmetry_rel"])
    assert deviation[0] == pytest.approx(3.27 * offset, rel=TOL["dihedral_deviation_rel"])
    dirs, _ = returned_beam(cube, lens_model="lobe", rays=60_000)
    full = np.column_stack([dirs, np.sqrt(1.0 - (dirs**2).sum(1))])
    nearest = np.argmin(np.linalg.norm(full[:, None] - predicted[None], axis=2), axis=1)
    for j in range(6):
        members = full[nearest == j]
        assert len(members) > 0.1 * len(full) / 6
        mean = members.mean(axis=0)
        assert np.linalg.norm(mean - predicted[j]) < 0.01 * deviation[0]
    assert AXIS @ normals[0] > 0


def test_shipped_targets_carry_their_designed_lenses():
    """Every reflector of a shipped target gets the lens of its design (the return
    half-angle of scenes/data/target_optics.toml at 850 nm, the same focal length at
    808 nm); a rough template keeps lens-less cubes; a template with a lens keeps it."""
    from avgsim.pipeline.targets import load_target
    from avgsim.scenes import designed_cubes, target_design

    for name in ("oe_srt", "oe_lrt", "dart_srt", "dart_lrt"):
        target = load_target(name)
        theta = target_design(name)["divergence_rad"]
        fg = designed_cubes(target, CornerCube(0.01, kind="solid_metal"))
        bg = designed_cubes(target, CornerCube(0.01, kind="solid_metal", band_nm=808.0))
        assert len(fg) == len(target.p_target)
        for c850, c808 in zip(fg, bg, strict=True):
            assert c850.radius == pytest.approx(target.reflector_diameter / 2)
            assert c850.return_divergence == pytest.approx(theta, rel=TOL["roundoff_amplified"])
            assert c808.lens_focal_length == c850.lens_focal_length
    target = load_target("oe_srt")
    rough = designed_cubes(target, CornerCube(0.01, spread_alpha=0.05))
    assert all(c.lens_focal_length is None for c in rough)
    own = designed_cubes(target, CornerCube(0.01, lens_focal_length=-2.0))
    assert all(c.lens_focal_length == -2.0 for c in own)


def test_no_light_slips_out_of_the_glass_past_the_window():
    """The return needs five interactions (window, three faces, window) before the laser;
    rendered with paths one interaction shorter, the reflectors must stay dark. Before the
    bezel, reflections at a face where it met the window plane (within Mitsuba's spawn
    offset of it) started rays outside the glass: one camera ray in 1e5 went straight to
    the laser, unfiltered, and those fireflies (2,990 W m^-2 sr^-1 in a pixel of this pose
    against the return's ~130) moved the SRT's centroids by a pixel at 2.5 m."""
    from avgsim.calibration.tasks import tilted_pose
    from avgsim.optics.camera import CameraModel
    from avgsim.pipeline.iload import default_iload
    from avgsim.render.layers import render_layers
    from avgsim.sim.config import ApproachConfig

    il = default_iload()
    geometry = ApproachConfig(sun=False, face="none").geometry()
    R, t = tilted_pose(2.45, 1.7, 265.0, -164.5)  # where the fireflies were found
    R_ws = np.asarray(R).T
    t_ws = -R_ws @ np.asarray(t)
    box = (377, 514, 437, 574)  # SRT 1's spot
    kw = dict(R_world_sensor=R_ws, t_world_sensor=t_ws, bands=(850.0,), spp=64, rois=[box])
    cam = CameraModel.pinhole(il.imager.fl)
    short = render_layers(geometry, cam, max_depth=5, seed=3, **kw)["laser.850"]
    full = render_layers(geometry, cam, max_depth=8, seed=3, **kw)["laser.850"]
    lit = full[full > 0]
    assert np.median(lit) > 10.0  # the return is there...
    assert short.max() < 1e-3 * np.median(lit)  # ...and nothing shorter reaches the laser
