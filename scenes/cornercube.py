"""Corner-cube retroreflectors as geometry (docs/render.md), not as a BRDF.

In the cube's own frame the vertex is at the origin and the three faces lie in the
coordinate planes of the positive octant; the symmetry axis ``a = (1, 1, 1) / sqrt(3)``
points out of the cube, toward the light. The front (aperture) plane is ``a . p = L``; the
three faces are the octant cut by it (right triangles). With depth ``L = sqrt(2) R`` the
front face is an equilateral triangle whose inscribed circle has radius R:

- ``aperture="triangular"``: the whole front triangle is open;
- ``aperture="circular"``: an absorbing stop in the front plane leaves the inscribed circle
  (radius R) open: the cylindrically cut cube of the closed-form references;
- ``aperture="hexagonal"``: the stop leaves the regular hexagon inscribed in that circle.

Kinds: ``"hollow"`` (three metal mirrors in air), ``"solid_tir"`` (a glass tetrahedron,
total internal reflection at the faces), ``"solid_metal"`` (glass with metal-coated faces).
Metals and glass are evaluated at the band wavelength; ``metal=None`` gives perfect mirrors
(for geometric validation).
"""

from dataclasses import dataclass, field

import numpy as np

from avgsim.optics.spectra import glass_index, metal_ior
from avgsim.validation import check_finite

__all__ = [
    "APERTURES",
    "KINDS",
    "CornerCube",
    "MeshSpec",
    "cube_to_world",
    "disc_emitter",
    "effective_area_fraction",
    "laser_radiance",
    "tir_holds",
]

KINDS = ("hollow", "solid_tir", "solid_metal")
APERTURES = ("circular", "triangular", "hexagonal")
AXIS = np.ones(3) / np.sqrt(3.0)


@dataclass
class MeshSpec:
    """A triangle mesh and its surface, in the world frame (plain data).

    ``bsdf`` is a Mitsuba BSDF description (a dict of plain values); ``name`` labels it.
    """

    name: str
    vertices: np.ndarray  # (n, 3) metres
    faces: np.ndarray  # (m, 3) vertex indices, counter-clockwise seen from the front
    bsdf: dict = field(default_factory=lambda: {"type": "diffuse", "reflectance": 0.0})
    emitter: dict | None = None  # a Mitsuba emitter description (area lights)


def _facing(tri, direction):
    """The triangle's vertices ordered so that its normal has a positive ``direction``
    component."""
    normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    return tri if normal @ direction > 0 else tri[[0, 2, 1]]


def _annulus(inner, outer, n):
    """Triangles of a flat ring in the z = 0 plane between polygon ``inner`` (k, 2) and a
    circle of radius ``outer``, normal +z."""
    k = len(inner)
    ang = np.arctan2(inner[:, 1], inner[:, 0])
    outer_pts = outer * np.stack([np.cos(ang), np.sin(ang)], -1)
    v = np.concatenate([inner, outer_pts])
    f = []
    for i in range(k):
        j = (i + 1) % k
        f += [(i, k + i, k + j), (i, k + j, j)]
    return np.column_stack([v, np.zeros(len(v))]), np.array(f)


@dataclass(frozen=True)
class CornerCube:
    """One corner-cube reflector.

    Parameters
    ----------
    radius : float
        Aperture radius R (inscribed circle of the front triangle), metres.
    kind : {"hollow", "solid_tir", "solid_metal"}
    aperture : {"circular", "triangular", "hexagonal"}
    band_nm : float
        Wavelength the optical constants are evaluated at.
    metal : str or None
        Mitsuba IOR table of the mirror coating ("Al", "Au", "Ag"); None: perfect mirror.
    glass : str
        Sellmeier glass of a solid cube.
    spread_alpha : float
        Return spread: the Beckmann roughness of a solid cube's front face (0: polished);
        a hollow cube's three mirrors get ``hollow_spread_ratio`` of it.
        A perfect cube returns light exactly to its source, so a lens beside the laser sees
        nothing; a slightly rough front face spreads the return into a lobe whose width
        grows with alpha (docs/render.md).
    window_transmittance : float
        Transmittance of the front face at the band per crossing (the filter: near 1 at
        850 nm, near 0 at 808 nm; see avgsim.optics.filter_transmittance). A hollow cube
        carries it in its mirrors' reflectance (T^(2/3) each, T^2 for the return).
    """

    radius: float
    kind: str = "hollow"
    aperture: str = "circular"
    band_nm: float = 850.0
    metal: str | None = "Al"
    glass: str = "fused_silica"
    spread_alpha: float = 0.0
    window_transmittance: float = 1.0

    def __post_init__(self):
        check_finite("CornerCube", "radius", self.radius, positive=True)
        if self.kind not in KINDS:
            raise ValueError(f"CornerCube(): kind is {self.kind!r}; expected one of {KINDS}")
        if self.aperture not in APERTURES:
            raise ValueError(
                f"CornerCube(): aperture is {self.aperture!r}; expected one of {APERTURES}"
            )

    @property
    def depth(self):
        """Vertex-to-front-face distance L = sqrt(2) R, metres."""
        return np.sqrt(2.0) * self.radius

    @property
    def hollow_spread_ratio(self):
        """Mirror roughness per unit of ``spread_alpha`` for a hollow cube, which has no
        front face: a facet tilted by s deviates a ray crossing the glass face twice by
        (n - 1) s each way (sqrt 2 (n - 1) s in all, independent) and a ray off a mirror by
        2 s, three times (2 sqrt 3 s); the ratio makes both returns about as wide
        (0.185 for fused silica at 850 nm)."""
        n = float(glass_index(self.glass, self.band_nm))
        return np.sqrt(2.0) * (n - 1.0) / (2.0 * np.sqrt(3.0))

    @property
    def n_glass(self):
        return float(glass_index(self.glass, self.band_nm)) if self.kind != "hollow" else 1.0

    def _mirror_bsdf(self, outside_index):
        if self.metal is None:
            return {"type": "conductor", "material": "none"}
        n = complex(metal_ior(self.metal, self.band_nm)) / outside_index
        return {"type": "conductor", "eta": float(n.real), "k": float(n.imag)}

    def meshes(self, R_world_cube=None, t_world_cube=None):
        """Mesh specifications of the cube placed at ``p_world = R p_cube + t``.

        ``R_world_cube`` maps the cube frame (axis ``(1, 1, 1) / sqrt(3)`` outward) to the
        world; use :func:`cube_to_world` to point the axis along a direction.
        """
        L = self.depth
        s = np.sqrt(3.0) * L  # the front triangle's corners on the coordinate axes
        corners = np.eye(3) * s
        out = []
        faces = []
        for a in range(3):  # the face in the plane x_a = 0
            b, c = (a + 1) % 3, (a + 2) % 3
            faces.append(np.array([np.zeros(3), corners[b], corners[c]]))
        if self.kind == "hollow":
            bsdf = self._mirror_bsdf(1.0)
            if self.spread_alpha > 0:
                bsdf = bsdf | {
                    "type": "roughconductor",
                    "distribution": "beckmann",
                    "alpha": float(self.spread_alpha * self.hollow_spread_ratio),
                }
            if self.window_transmittance < 1.0:
                # The band filter over the aperture, crossed twice by every path in and out,
                # folded into the three mirrors (T^(2/3) each: exact for the three-reflection
                # return). A window surface would block the renderer's emitter sampling from
                # the last mirror toward the laser and leave only paths that hit it by chance.
                bsdf["specular_reflectance"] = float(self.window_transmittance ** (2.0 / 3.0))
        elif self.kind == "solid_tir":
            bsdf = {"type": "dielectric", "int_ior": self.n_glass, "ext_ior": 1.0}
        else:
            bsdf = self._mirror_bsdf(self.n_glass)
        for a, tri in enumerate(faces):
            # Winding so that the normal points into the octant (toward the light): mirrors
            # are one-sided and face the light. A TIR face is a glass-vacuum interface,
            # whose normal must point to its exterior (vacuum), out of the octant.
            normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            inward = (normal[a] > 0) != (self.kind == "solid_tir")
            order = [0, 1, 2] if inward else [0, 2, 1]
            out.append(MeshSpec(f"face{a}", tri[order], np.array([[0, 1, 2]]), dict(bsdf)))
        glass_face = {
            "type": "dielectric",
            "int_ior": self.n_glass,
            "ext_ior": 1.0,
            "specular_transmittance": float(self.window_transmittance),
        }
        if self.spread_alpha > 0:
            glass_face = glass_face | {
                "type": "roughdielectric",
                "distribution": "beckmann",
                "alpha": float(self.spread_alpha),
            }
        window = self.kind != "hollow"
        if self.aperture == "triangular":
            if window:  # the whole front triangle is the glass face
                out.append(
                    MeshSpec("front", _facing(corners, AXIS), np.array([[0, 1, 2]]), glass_face)
                )
        else:
            # The front plane is split into the open window (circle or hexagon: glass for a
            # solid cube, nothing for a hollow one) and an absorbing stop around it. Both
            # lie exactly in the plane: a stop set in front of a glass face would be
            # skipped by rays leaving the glass (Mitsuba offsets spawned rays by ~1e-4 m).
            e1 = np.array([1.0, -1.0, 0.0]) / np.sqrt(2.0)
            e2 = np.cross(AXIS, e1)
            if self.aperture == "circular":
                ang = np.arange(512) * 2 * np.pi / 512
                rad = self.radius
            else:
                # The regular hexagon whose alternate sides lie on the triangle's sides: its
                # apothem is R, so its corners are 2R / sqrt(3) out, 30 deg from a corner.
                rel = corners - AXIS * L
                corner_angle = np.arctan2(rel[0] @ e2, rel[0] @ e1)
                ang = corner_angle + np.pi / 6 + np.arange(6) * np.pi / 3
                rad = 2.0 * self.radius / np.sqrt(3.0)
            hole = rad * np.stack([np.cos(ang), np.sin(ang)], -1)
            v, f = _annulus(hole, 4.0 * self.radius, len(hole))
            centre = AXIS * L

            def plane(points2d):
                return centre + points2d[:, :1] * e1 + points2d[:, 1:2] * e2

            out.append(MeshSpec("stop", plane(v), f, {"type": "diffuse", "reflectance": 0.0}))
            if window:
                k = len(hole)
                fan = np.array([(k, i, (i + 1) % k) for i in range(k)])
                verts = plane(np.vstack([hole, [[0.0, 0.0]]]))
                out.append(MeshSpec("front", verts, fan, glass_face))
        R = np.eye(3) if R_world_cube is None else np.asarray(R_world_cube, float)
        t = np.zeros(3) if t_world_cube is None else np.asarray(t_world_cube, float)
        for m in out:
            m.vertices = m.vertices @ R.T + t
        return out


def cube_to_world(axis_world, roll=0.0):
    """Rotation taking the cube axis (1, 1, 1) / sqrt(3) to ``axis_world`` (unit), then
    rolling the cube about it by ``roll`` radians (the tilt azimuth of its faces)."""
    from scipy.spatial.transform import Rotation

    axis_world = np.asarray(axis_world, float)
    axis_world = axis_world / np.linalg.norm(axis_world)
    align, _ = Rotation.align_vectors(axis_world[None], AXIS[None])
    return (Rotation.from_rotvec(axis_world * roll) * align).as_matrix()


def disc_emitter(name, centre, normal, radius, radiance, segments=64):
    """A flat disc area emitter (Lambertian, one-sided toward ``normal``) as a MeshSpec."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    ang = np.arange(segments) * 2 * np.pi / segments
    ring = np.asarray(centre, float) + radius * (
        np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    )
    verts = np.vstack([ring, centre])
    faces = np.array([(segments, i, (i + 1) % segments) for i in range(segments)])
    # e1 x e2 = normal, so this winding faces the normal
    return MeshSpec(
        name,
        verts,
        faces,
        {"type": "diffuse", "reflectance": 0.0},
        emitter={"type": "area", "radiance": float(radiance)},
    )


def laser_radiance(power, radius, divergence):
    """Radiance (W m^-2 sr^-1) of a Lambertian disc that puts a laser's on-axis irradiance
    on a target inside its beam: a top-hat beam of half-angle ``divergence`` from an
    aperture of ``radius`` gives E = P / (pi (R divergence)^2) at range R, and a disc of
    radiance L and area A gives E = L A / R^2, so L = P / (pi A divergence^2)."""
    area = np.pi * radius**2
    return power / (np.pi * area * divergence**2)


def effective_area_fraction(theta, n=1.0):
    """Active area of a circular-aperture cube (depth sqrt(2) R) at incidence ``theta``
    (radians), as a fraction of its aperture: the overlap of the aperture with its copy
    point-reflected through the projected vertex, times cos(theta), with the refracted
    angle inside a solid cube of index ``n`` (1: hollow). Zero once tan(theta_r) >=
    1/sqrt(2): 35.26 deg for a hollow cube, 57.1 deg for fused silica at 850 nm.
    Front-face Fresnel losses are not included."""
    theta = np.asarray(theta, float)
    t = np.tan(np.arcsin(np.sin(theta) / n))
    mu = np.sqrt(np.clip(1.0 - 2.0 * t * t, 0.0, None))
    eta = 2.0 / np.pi * (np.arcsin(mu) - np.sqrt(2.0) * mu * t) * np.cos(theta)
    return np.where(2.0 * t * t >= 1.0, 0.0, eta)


def tir_holds(d_inside_cube, n):
    """Whether a ray travelling along ``d_inside_cube`` (unit, the cube's own frame, after
    refraction at the front face) is totally reflected at all three faces of a solid cube
    of index ``n``. The faces' normals are the frame's axes and each reflection flips one
    component of the direction, so the incidence cosine on face i is |d_i| throughout:
    TIR holds while every |d_i| < cos(asin(1/n))."""
    d = np.asarray(d_inside_cube, float)
    return np.all(np.abs(d) < np.sqrt(1.0 - 1.0 / n**2), axis=-1)
