"""Earth shine: a diffuse sphere at the band's albedo, against an independent quadrature."""

import numpy as np
import pytest
from scipy import integrate

from avgsim.optics.camera import CameraModel
from avgsim.render import render_pixels
from avgsim.render.build import scene_from_specs
from avgsim.scenes import EARTH_RADIUS, MeshSpec, earth, strut
from helpers import TOL


def earth_irradiance(albedo, e_sun, d, R=EARTH_RADIUS):
    """Irradiance on a plate facing a Lambertian sphere (radius R, centre at distance d) that
    is lit from directly behind the plate: integral over the visible cap of
    L(alpha) cos(theta_plate) dOmega, with L = albedo E_sun cos(alpha) / pi."""

    def ring(alpha):
        r2 = (d - R * np.cos(alpha)) ** 2 + (R * np.sin(alpha)) ** 2
        r = np.sqrt(r2)
        cos_e = (d * np.cos(alpha) - R) / r  # emission angle at the surface
        cos_p = (d - R * np.cos(alpha)) / r  # incidence angle on the plate
        L = albedo * e_sun * np.cos(alpha) / np.pi
        return L * cos_p * cos_e / r2 * 2 * np.pi * R**2 * np.sin(alpha)

    return integrate.quad(ring, 0.0, np.arccos(R / d), epsabs=0, epsrel=1e-10)[0]


@pytest.mark.parametrize("altitude", [400e3, 2.0 * EARTH_RADIUS])  # low orbit, far
def test_plate_lit_by_the_earth_matches_the_quadrature(altitude):
    """Measured: within 0.1% (400 km) and 0.2% (two Earth radii up) at 8192 spp."""
    albedo, e_sun, rho = 0.3, 9.66, 0.8  # E490 at 850 nm over a 10 nm band
    d = EARTH_RADIUS + altitude  # the world origin's distance from the Earth's centre
    nadir = np.array([0.0, 0.0, -1.0])
    plate = MeshSpec(
        "plate",
        np.array([[-1.0, -1, 0], [-1, 1, 0], [1, 1, 0], [1, -1, 0]]),
        np.array([[0, 1, 2], [0, 2, 3]]),
        {"type": "diffuse", "reflectance": rho},
    )
    # the plate faces the Earth (normal -z); the sun shines down toward the Earth
    scene = scene_from_specs(
        [plate, earth(nadir, d - EARTH_RADIUS, 850.0, albedo=albedo)],
        emitters={"sun": {"type": "directional", "direction": nadir.tolist(), "irradiance": e_sun}},
        integrator={"type": "path", "max_depth": 3},
    )
    # a camera 10 m below the plate looking up at its Earth-facing side
    R_ws = np.column_stack([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    cam = CameraModel.pinhole(3643.0)
    ys, xs = np.mgrid[508:516, 508:516]
    L = render_pixels(
        scene,
        cam,
        np.stack([xs.ravel(), ys.ravel()], -1),
        R_world_sensor=R_ws,
        t_world_sensor=[0.0, 0.0, -10.0],
        spp=8192,
        seed=3,
    )
    expected = rho * earth_irradiance(albedo, e_sun, d) / np.pi
    assert L.mean() == pytest.approx(expected, rel=TOL["earth_render_rel"])


def test_strut_geometry():
    s = strut("s", [0, 0, 0], [0, 0, 2.0], 0.05, "black", 850.0)
    r = np.hypot(s.vertices[:, 0], s.vertices[:, 1])
    np.testing.assert_allclose(r, 0.05)
    assert set(np.round(s.vertices[:, 2], 9)) == {0.0, 2.0}
    tri = s.vertices[s.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(axis=1)
    assert np.all(np.sum(n[:, :2] * centre[:, :2], axis=1) > 0)  # normals point outward
