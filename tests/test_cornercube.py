"""Corner cubes as geometry: effective area against the closed form (Eckhardt 1971)."""

import numpy as np
import pytest

from avgsim.render.build import scene_from_specs
from avgsim.render.specular import trace_specular
from avgsim.scenes import CornerCube, cube_to_world, effective_area_fraction
from avgsim.scenes.cornercube import BEZEL
from helpers import TOL


def eta_closed_form(theta, n=1.0):
    """The closed form for the rendered cubes' own depth: sqrt(2) R with the bezel."""
    return float(effective_area_fraction(theta, n, np.sqrt(2.0) * (1 + BEZEL)))


def fresnel_transmittance(theta, n):
    """Unpolarised Fresnel transmittance into glass of index n (the same on the way out)."""
    ct = np.sqrt(1 - (np.sin(theta) / n) ** 2)
    ci = np.cos(theta)
    rs = (ci - n * ct) / (ci + n * ct)
    rp = (n * ci - ct) / (n * ci + ct)
    return 1 - 0.5 * (rs**2 + rp**2)


def retro_beams(cube, degs, roll=0.3, n=100_000, seed=0):
    """Trace parallel beams at the incidences ``degs`` (degrees, in the world x-z plane)
    onto a cube whose axis is world +z, all in one trace_specular call (its cost is mostly
    the kernels' compilation, the same for one beam or five); returns, per incidence, the
    beam, the one-pass retro rays and their exit points. Each beam's n rays are drawn from
    its own seeded generator, so a beam is the same whichever others share its call."""
    R = cube_to_world([0.0, 0.0, 1.0], roll=roll)
    scene = scene_from_specs(cube.meshes(R, np.zeros(3)))
    centre = R @ (np.ones(3) / np.sqrt(3) * cube.depth)
    rs = 1.3 * cube.radius
    beams, origins, directions = [], [], []
    for deg in degs:
        theta = np.radians(deg)
        d_in = -np.array([np.sin(theta), 0.0, np.cos(theta)])
        e1 = np.cross(d_in, [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d_in, e1)
        rng = np.random.default_rng([seed, round(1000 * deg)])
        r = rs * np.sqrt(rng.random(n))
        a = 2 * np.pi * rng.random(n)
        o = centre + (r * np.cos(a))[:, None] * e1 + (r * np.sin(a))[:, None] * e2 - 0.05 * d_in
        beams.append({"d_in": d_in, "e1": e1, "centre": centre, "rs": rs})
        origins.append(o)
        directions.append(np.broadcast_to(d_in, o.shape))
    one_pass = 3 if cube.kind == "hollow" else 5
    # one interaction more than a pass, in which the ray leaves: what the rays counted need
    # (a longer path is never counted; each further bounce costs a larger compiled kernel)
    o_out, d_out, w, bounces = trace_specular(
        scene,
        np.concatenate(origins),
        np.concatenate(directions),
        max_bounces=one_pass + 1,
        seed=seed,
    )
    # trace_specular returns unit directions, so the cosine measures the angle alone
    np.testing.assert_allclose(
        np.linalg.norm(d_out, axis=-1), 1.0, rtol=0, atol=TOL["unit_norm_float64"]
    )
    out = {}
    for k, (deg, b) in enumerate(zip(degs, beams, strict=True)):
        s = slice(k * n, (k + 1) * n)
        # straight back to float32 precision (TOL["retro_cos_float32"]: 64 roundoffs of angle)
        retro = (d_out[s] @ -b["d_in"] > 1 - TOL["retro_cos_float32"]) & (bounces[s] == one_pass)
        out[deg] = b | {"w": w[s] * retro, "exit": o_out[s]}
    return out


def retro_fraction(cube, beam):
    """Fraction of a parallel beam sent straight back by one pass through the cube (three
    mirror reflections, and the two front-face crossings of a solid cube: the front-face
    glint and repeated internal passes do not count), per aperture area."""
    return float(np.mean(beam["w"])) * (beam["rs"] / cube.radius) ** 2


# One call per cube traces the five incidences that the effective-area and apparent-point
# tests share (the module's xdist group keeps them on one worker, which traces each once).
pytestmark = pytest.mark.xdist_group("cornercube_beams")
DEGS = (0, 10, 20, 30, 40)
HOLLOW = CornerCube(0.01, kind="hollow", metal=None)
SOLID = CornerCube(0.01, kind="solid_metal", metal=None, glass="fused_silica")


@pytest.fixture(scope="module")
def beams():
    return {"hollow": retro_beams(HOLLOW, DEGS), "solid_metal": retro_beams(SOLID, DEGS)}


@pytest.mark.slow
@pytest.mark.parametrize("deg", DEGS)
def test_hollow_cube_effective_area(beams, deg):
    # Perfect mirrors isolate the geometry. The measured fraction is (1.3 R / R)^2 times a
    # binomial mean of 100,000 rays: its Monte Carlo error is at most 1.69 x 0.5 /
    # sqrt(1e5) = 0.0027 (p = 1/2), and Mitsuba's ~1e-4 m spawn offsets bias a 1 cm cube by
    # about +0.005; the tolerance 0.02 is that bias and over 5 sigma.
    theta = np.radians(deg)
    measured = retro_fraction(HOLLOW, beams["hollow"][deg])
    assert measured == pytest.approx(eta_closed_form(theta), abs=TOL["cube_area_fraction"])


@pytest.mark.slow
@pytest.mark.parametrize("deg", DEGS)
def test_metal_backed_fused_silica_cube_effective_area(beams, deg):
    # Glass refracts (theta_r inside) and the front face transmits T(theta) each way.
    theta = np.radians(deg)
    measured = retro_fraction(SOLID, beams["solid_metal"][deg])
    measured /= fresnel_transmittance(theta, SOLID.n_glass) ** 2
    expected = eta_closed_form(theta, SOLID.n_glass)
    assert measured == pytest.approx(expected, abs=TOL["cube_area_fraction"])


@pytest.mark.slow
@pytest.mark.parametrize("deg", [10, 20, 30])
@pytest.mark.parametrize("kind", ["hollow", "solid_metal"])
def test_apparent_reflection_point(beams, kind, deg):
    """The returned beam's centroid, seen from the source, sits L cos(theta) tan(theta_r)
    to the side of the front-face centre (hollow: the vertex, L sin(theta)); within 3% of L.
    That is the centre of the active area, the vertex's projection, in H. D. Eckhardt,
    "Simple model of corner reflector phenomena", Appl. Opt. 10, 1559-1566 (1971). This is
    the corner-cube distortion the flight software corrects."""
    cube = HOLLOW if kind == "hollow" else SOLID
    theta = np.radians(deg)
    b = beams[kind][deg]
    w = b["w"]
    # Lateral position (along e1, perpendicular to the beam) of the exit points relative to
    # the front-face centre: every exit ray is parallel to the beam, so this is the apparent
    # position an imaging sensor on the beam sees.
    lateral = ((b["exit"] - b["centre"]) @ b["e1"] * w).sum() / w.sum()
    theta_r = np.arcsin(np.sin(theta) / cube.n_glass)
    expected = cube.depth * np.cos(theta) * np.tan(theta_r)
    assert abs(abs(lateral) - expected) < 0.03 * cube.depth, (lateral, expected)


def test_geometry_of_the_cube():
    cube = CornerCube(0.0127 / 2, kind="solid_tir", aperture="triangular")
    faces = [m for m in cube.meshes() if m.name.startswith("face")]
    normals = [
        np.cross(f.vertices[1] - f.vertices[0], f.vertices[2] - f.vertices[0]) for f in faces
    ]
    normals = [n / np.linalg.norm(n) for n in normals]
    for i in range(3):  # mutually perpendicular faces
        for j in range(i + 1, 3):
            assert abs(normals[i] @ normals[j]) < 1e-12
    front = next(m for m in cube.meshes() if m.name == "front")
    centre = front.vertices.mean(axis=0)
    assert np.linalg.norm(centre) == pytest.approx(cube.depth)  # L = sqrt(2) R (1 + bezel)
    # the inscribed circle of the front triangle has radius R (1 + bezel): a circular
    # window of radius R keeps the bezel clear of the faces
    edge_mid = 0.5 * (front.vertices[0] + front.vertices[1])
    assert np.linalg.norm(edge_mid - centre) == pytest.approx(cube.radius * (1 + BEZEL))
    assert cube.depth == pytest.approx(np.sqrt(2.0) * np.linalg.norm(edge_mid - centre))


def test_bad_cubes():
    with pytest.raises(ValueError, match="kind"):
        CornerCube(0.01, kind="prism")
    with pytest.raises(ValueError, match="aperture"):
        CornerCube(0.01, aperture="square")
    with pytest.raises(ValueError, match="radius"):
        CornerCube(-0.01)


def test_effective_area_closed_form_matches_the_published_values():
    """The aperture-overlap model of H. D. Eckhardt, "Simple model of corner reflector
    phenomena", Appl. Opt. 10, 1559-1566 (1971), for the circle inscribed in the corner
    (L = sqrt(2) R), tabulated at 0/10/20/30/40 deg: hollow 1.000, 0.675, 0.352, 0.079, 0 and
    fused silica (metal-backed, n = 1.4525 at 850 nm, Malitson 1965) 1.000, 0.772, 0.538,
    0.321, 0.146."""
    deg = np.radians([0, 10, 20, 30, 40])
    np.testing.assert_allclose(
        effective_area_fraction(deg),
        [1.0, 0.675, 0.352, 0.079, 0.0],
        atol=TOL["eckhardt_table_abs"],
    )
    np.testing.assert_allclose(
        effective_area_fraction(deg, 1.4525),
        [1.0, 0.772, 0.538, 0.321, 0.146],
        atol=TOL["eckhardt_table_abs"],
    )
    assert effective_area_fraction(np.radians(35.3)) == 0.0  # hollow cut-off 35.26 deg


def test_tir_holds_until_a_face_sees_the_critical_angle():
    from avgsim.scenes import tir_holds

    n = 1.4525
    axis = np.ones(3) / np.sqrt(3)
    assert tir_holds(axis, n)  # on axis every face sees 54.7 deg > 43.5 deg
    # tilting toward a face normal: TIR fails where that face's incidence reaches asin(1/n)
    e = np.array([1.0, 0.0, 0.0])
    perp = e - axis * (axis @ e)
    perp /= np.linalg.norm(perp)
    ang = np.radians(np.linspace(0, 30, 3001))
    d = np.cos(ang)[:, None] * axis + np.sin(ang)[:, None] * perp
    first_fail = ang[np.argmin(tir_holds(d, n))]
    # closed form: the x face's incidence, 54.74 deg on axis, falls by the tilt and
    # reaches the critical angle asin(1/n) = 43.53 deg after 11.2 deg
    expected = np.arccos(1 / np.sqrt(3)) - np.arcsin(1 / n)
    assert abs(first_fail - expected) < np.radians(0.02)


@pytest.mark.slow
def test_a_hollow_cubes_filter_scales_its_return_by_t_squared(beams):
    """The band filter of a hollow cube (folded into its mirrors) scales the one-pass
    return by T^2, as a window crossed twice would: the same rays as the clear cube's beam
    at 10 deg (drawn from the same seed), the same paths (perfect mirrors sample nothing),
    so the ratio is T^2 up to float32 products of the three mirrors' factors."""
    filtered = CornerCube(0.01, kind="hollow", metal=None, window_transmittance=0.5)
    (beam,) = retro_beams(filtered, [10]).values()
    ratio = retro_fraction(filtered, beam) / retro_fraction(HOLLOW, beams["hollow"][10])
    assert ratio == pytest.approx(0.25, rel=TOL["float32"])
