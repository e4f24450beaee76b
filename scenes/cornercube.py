"""Corner-cube retroreflectors as geometry (docs/render.md), not as a BRDF.

In the cube's own frame the vertex is at the origin and the three faces lie in the
coordinate planes of the positive octant; the symmetry axis ``a = (1, 1, 1) / sqrt(3)``
points out of the cube, toward the light. The front (aperture) plane is ``a . p = L``; the
three faces are the octant cut by it (right triangles). With depth ``L = sqrt(2) R (1 + b)``
the front face is an equilateral triangle whose inscribed circle has radius ``R (1 + b)``:
the window of radius R leaves a bezel ``b = BEZEL`` (2%) of mount between its rim and the
faces, so that no reflection off a face happens within Mitsuba's spawn offset of the window
plane (the 0.36-0.54 mm it puts between them is several offsets; where a face touched the
rim, rays reflected there slipped out of the glass unrefracted and unfiltered):

- ``aperture="triangular"``: the whole front triangle is open;
- ``aperture="circular"``: an absorbing stop in the front plane leaves a circle of radius R
  open: the cylindrically cut cube of the closed-form references (which have b = 0: the
  bezel moves the active area by 0.01 or less);
- ``aperture="hexagonal"``: the stop leaves the regular hexagon of apothem R.

Kinds: ``"hollow"`` (three metal mirrors in air), ``"solid_tir"`` (a glass tetrahedron,
total internal reflection at the faces), ``"solid_metal"`` (glass with metal-coated faces).
Metals and glass are evaluated at the band wavelength; ``metal=None`` gives perfect mirrors
(for geometric validation).
"""

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from avgsim.optics.spectra import glass_index, metal_ior
from avgsim.validation import check_finite

__all__ = [
    "APERTURES",
    "KINDS",
    "LASER_DIVERGENCE_RAD",
    "LASER_MAX_DUTY",
    "LASER_MAX_GATE_S",
    "LASER_MAX_POWER_W",
    "LASER_MIN_POWER_W",
    "LASER_OFFSET_M",
    "LASER_RADIUS_M",
    "CornerCube",
    "Laser",
    "MeshSpec",
    "cube_to_world",
    "disc_emitter",
    "effective_area_fraction",
    "face_normals",
    "laser_radiance",
    "tir_holds",
]

KINDS = ("hollow", "solid_tir", "solid_metal")
APERTURES = ("circular", "triangular", "hexagonal")
AXIS = np.ones(3) / np.sqrt(3.0)
MOUNT_RADIUS = 2.1  # the absorbing mount around a window, in aperture radii
BEZEL = 0.02  # the faces' inscribed circle is 1 + BEZEL times the window's radius
SQRT2 = float(np.sqrt(2.0))  # depth over radius of the aperture inscribed in the corner


@dataclass
class MeshSpec:
    """A triangle mesh and its surface, in the world frame (plain data).

    ``bsdf`` is a Mitsuba BSDF description (a dict of plain values); ``name`` labels it.

    Parameters
    ----------
    name : str
        Label of the surface (``"face0"``, ``"front"``, ``"panel"``, ...).
    vertices : (n, 3) ndarray
        Vertex positions, metres, world frame.
    faces : (m, 3) int ndarray
        Vertex indices of each triangle, counter-clockwise seen from the front.
    bsdf : dict
        Mitsuba BSDF description (default: a black diffuser).
    emitter : dict or None
        A Mitsuba emitter description (area lights); None: not an emitter.
    normals : (n, 3) ndarray or None
        Unit vertex normals, world frame (smooth shading); None: flat faces.
    """

    name: str
    vertices: np.ndarray  # (n, 3) metres
    faces: np.ndarray  # (m, 3) vertex indices, counter-clockwise seen from the front
    bsdf: dict = field(default_factory=lambda: {"type": "diffuse", "reflectance": 0.0})
    emitter: dict | None = None  # a Mitsuba emitter description (area lights)
    normals: np.ndarray | None = None  # (n, 3) vertex normals (smooth shading), or None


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
        Construction of the cube (module docstring).
    aperture : {"circular", "triangular", "hexagonal"}
        Shape of the open front (module docstring).
    band_nm : float
        Wavelength the optical constants are evaluated at, nanometres.
    metal : str or None
        Mitsuba IOR table of the mirror coating ("Al", "Au", "Ag"); None: perfect mirror.
    glass : str
        Sellmeier glass of a solid cube.
    spread_alpha : float
        Surface roughness, a manufacturing term (Beckmann alpha of a solid cube's front
        face; a hollow cube's three mirrors get ``hollow_spread_ratio`` of it). Default 0.
        Not combinable with a lens: a target's return spread is set by its lens.
    window_transmittance : float
        Transmittance of the window (filter glass) at the band per crossing (near 1 at
        850 nm, near 0 at 808 nm; see avgsim.optics.filter_transmittance). A hollow cube
        without a lens carries it in its mirrors' reflectance (T^(2/3) each, T^2 for the
        return).
    lens_focal_length : float or None
        Focal length of the negative (plano-concave) lens in the window, metres (< 0);
        None: no lens. It sets the return divergence (``return_divergence``), so that the
        camera beside the laser sees the return; see ``lobe_scale`` and docs/render.md.
    dihedral_offset : float
        Every dihedral angle between the faces is 90 deg plus this, radians: the return
        splits into six beams (docs/render.md). 0: a perfect cube.
    """

    radius: float
    kind: str = "hollow"
    aperture: str = "circular"
    band_nm: float = 850.0
    metal: str | None = "Al"
    glass: str = "fused_silica"
    spread_alpha: float = 0.0
    window_transmittance: float = 1.0
    lens_focal_length: float | None = None
    dihedral_offset: float = 0.0

    def __post_init__(self):
        check_finite("CornerCube", "radius", self.radius, positive=True)
        check_finite("CornerCube", "spread_alpha", self.spread_alpha, nonnegative=True)
        check_finite("CornerCube", "dihedral_offset", self.dihedral_offset)
        if abs(self.dihedral_offset) >= 0.05:
            raise ValueError(
                f"CornerCube(): dihedral_offset is {self.dihedral_offset} rad; expected a small "
                "angle (|offset| < 0.05 rad)"
            )
        if not 0.0 <= self.window_transmittance <= 1.0:
            raise ValueError(
                f"CornerCube(): window_transmittance is {self.window_transmittance}; expected 0-1"
            )
        if self.lens_focal_length is not None:
            f = check_finite("CornerCube", "lens_focal_length", self.lens_focal_length)
            if not f < 0.0:
                raise ValueError(
                    f"CornerCube(): lens_focal_length is {f} m; a negative (diverging) lens "
                    "has a focal length < 0 (None: no lens)"
                )
            if self.spread_alpha > 0.0:
                raise ValueError(
                    "CornerCube(): spread_alpha > 0 with a lens; the lens sets the return "
                    "spread (give spread_alpha=0)"
                )
        if self.kind not in KINDS:
            raise ValueError(f"CornerCube(): kind is {self.kind!r}; expected one of {KINDS}")
        if self.aperture not in APERTURES:
            raise ValueError(
                f"CornerCube(): aperture is {self.aperture!r}; expected one of {APERTURES}"
            )

    @property
    def depth(self):
        """Vertex-to-front-face distance L = sqrt(2) R (1 + BEZEL), metres."""
        return np.sqrt(2.0) * self.radius * (1.0 + BEZEL)

    @property
    def hollow_spread_ratio(self):
        """Mirror roughness per unit of ``spread_alpha`` for a hollow cube (no front face).

        A solid cube's facet tilted by s deviates a ray crossing the glass face twice by
        (n - 1) s each way (sqrt 2 (n - 1) s in all, independent) and a ray off a mirror by
        2 s, three times (2 sqrt 3 s); the ratio makes both returns about as wide
        (0.185 for fused silica at 850 nm). Dimensionless.
        """
        n = float(glass_index(self.glass, self.band_nm))
        return np.sqrt(2.0) * (n - 1.0) / (2.0 * np.sqrt(3.0))

    @property
    def n_glass(self):
        """Refractive index inside the cube at the band: the glass's, 1 for a hollow cube."""
        return float(glass_index(self.glass, self.band_nm)) if self.kind != "hollow" else 1.0

    @property
    def lobe_scale(self):
        """The lens's return spread per unit of exit-point offset, k (1/m), paraxial.

        A ray entering the window at x (from the lens axis) is deflected by x / |f| (a thin
        negative lens: tangential direction cosines change by x / |f|), travels the cube's
        depth L twice at slope 1/n of that, leaves at -x (1 + 2 L / (n |f|)) and is deflected
        again: its return direction is off the retroreflected one by
        ``k x_exit`` with ``k = (2 / |f|) (1 + L / (n |f|)) / (1 + 2 L / (n |f|))``.
        Over the aperture the return is a top hat of half-angle ``k R``
        (``return_divergence``). 0 without a lens.
        """
        if self.lens_focal_length is None:
            return 0.0
        F = abs(float(self.lens_focal_length))
        a = self.depth / (self.n_glass * F)
        return 2.0 / F * (1.0 + a) / (1.0 + 2.0 * a)

    @property
    def lobe_gain(self):
        """Fraction of the light entering the active area that the lens returns.

        ``1 / (1 + 2 L / (n |f|))^2``: rays entering near the rim walk outward inside the
        cube (the lens diverged them) and leave beyond the window, onto the mount. 1
        without a lens.
        """
        if self.lens_focal_length is None:
            return 1.0
        a = self.depth / (self.n_glass * abs(float(self.lens_focal_length)))
        return 1.0 / (1.0 + 2.0 * a) ** 2

    @property
    def return_divergence(self):
        """Half-angle of the return cone at normal incidence, radians (k R).

        0 without a lens (then diffraction and the aperture set the spread,
        docs/render.md).
        """
        return self.lobe_scale * self.radius

    def with_divergence(self, divergence):
        """This cube with the negative lens whose return half-angle is ``divergence``.

        The lens's focal length is the one that inverts ``lobe_scale`` exactly.

        Parameters
        ----------
        divergence : float
            Return half-angle at normal incidence (``return_divergence``), radians
            (> 0, and < 0.3: the paraxial lens model).

        Returns
        -------
        CornerCube
            A copy with that ``lens_focal_length`` (metres, < 0) and ``spread_alpha = 0``.
        """

        theta = check_finite("CornerCube.with_divergence", "divergence", divergence, positive=True)
        if theta >= 0.3:
            raise ValueError(
                f"CornerCube.with_divergence(): {theta} rad is outside the paraxial lens model "
                "(expected < 0.3 rad)"
            )

        def miss(log_f):
            c = dataclasses.replace(self, lens_focal_length=-np.exp(log_f), spread_alpha=0.0)
            return c.return_divergence - theta

        from scipy.optimize import brentq  # here: importing the scenes stays light

        log_f = brentq(miss, np.log(1e-4), np.log(1e6), xtol=1e-14, rtol=1e-14)
        return dataclasses.replace(self, lens_focal_length=-float(np.exp(log_f)), spread_alpha=0.0)

    def window_bsdf(self):
        """The window's BSDF description: Mitsuba's ``avgsim_retrolobe``.

        The plugin is registered by ``avgsim.render``; it carries the filter and the lens's
        return lobe.

        Returns
        -------
        dict
            The BSDF description (plain values): indices, per-crossing ``transmittance``,
            ``lobe_k`` (1/m), ``lobe_gain``, and the cube's ``radius`` and ``depth``
            (metres).
        """
        return {
            "type": "avgsim_retrolobe",
            "int_ior": self.n_glass,
            "ext_ior": 1.0,
            "transmittance": float(self.window_transmittance),
            "lobe_k": float(self.lobe_scale),
            "lobe_gain": float(self.lobe_gain),
            "radius": float(self.radius),
            "depth": float(self.depth),
        }

    def _mirror_bsdf(self, outside_index):
        if self.metal is None:
            return {"type": "conductor", "material": "none"}
        n = complex(metal_ior(self.metal, self.band_nm)) / outside_index
        return {"type": "conductor", "eta": float(n.real), "k": float(n.imag)}

    def meshes(self, R_world_cube=None, t_world_cube=None, *, lens_model="lobe"):
        """Mesh specifications of the cube placed at ``p_world = R p_cube + t``.

        Parameters
        ----------
        R_world_cube : (3, 3) array_like or None
            Rotation from the cube frame (vertex at the origin, axis
            ``(1, 1, 1) / sqrt(3)`` outward) to the world; use :func:`cube_to_world` to
            point the axis along a direction. None: the identity.
        t_world_cube : (3,) array_like or None
            World position of the cube's vertex, metres. None: the origin.
        lens_model : {"lobe", "geometry"}
            ``"lobe"`` (the window BSDF spreads the return over the lens's lobe: what the
            renderer samples efficiently) or ``"geometry"`` (the lens ray traced as it is
            built: the solid cube's front face ground concave, a spherical cap of radius
            (n - 1) |f| with smooth normals, its rim in the front plane; the reference the
            lobe is validated against, solid cubes with a circular aperture only).

        Returns
        -------
        list of MeshSpec
            The three faces (``"face0"`` to ``"face2"``), then the absorbing ``"stop"``
            and the glass ``"front"`` as the aperture and kind have them, world frame.
        """
        if lens_model not in ("lobe", "geometry"):
            raise ValueError(
                f"CornerCube.meshes(): lens_model is {lens_model!r}; expected 'lobe' or 'geometry'"
            )
        geometric_lens = lens_model == "geometry" and self.lens_focal_length is not None
        if geometric_lens and (self.kind == "hollow" or self.aperture != "circular"):
            raise ValueError(
                "CornerCube.meshes(): the ray-traced lens (lens_model='geometry') is built for "
                f"solid cubes with a circular aperture; this one is {self.kind}, {self.aperture}"
            )
        L = self.depth
        normals = face_normals(self.dihedral_offset)
        # The front triangle's corners: where the edges (face-plane intersections) meet the
        # front plane; on the coordinate axes, sqrt(3) L out, for a perfect cube.
        corners = np.empty((3, 3))
        for a in range(3):
            u = np.cross(normals[(a + 1) % 3], normals[(a + 2) % 3])
            corners[a] = u * (L / (u @ AXIS))
        out = []
        faces = []
        # The faces end a little below the window plane (70% of the bezel's depth, 0.25 mm
        # for a 25.4 mm cube): a reflection closer to it than Mitsuba's spawn offset would
        # start its next ray on the far side of the plane, out of the glass.
        top = 1.0 - 0.7 * np.sqrt(2.0) * self.radius * BEZEL / L
        for a in range(3):  # the face with normal ~ e_a, through the vertex
            b, c = (a + 1) % 3, (a + 2) % 3
            faces.append(np.array([np.zeros(3), corners[b] * top, corners[c] * top]))
        lens = self.lens_focal_length is not None
        if self.kind == "hollow":
            bsdf = self._mirror_bsdf(1.0)
            if self.spread_alpha > 0:
                bsdf = bsdf | {
                    "type": "roughconductor",
                    "distribution": "beckmann",
                    "alpha": float(self.spread_alpha * self.hollow_spread_ratio),
                }
            if self.window_transmittance < 1.0 and not lens:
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
        if lens:
            # The window carries the filter and the lens's return lobe (a hollow cube's is
            # a thin window in the aperture plane): render/retrolobe.py.
            glass_face = self.window_bsdf()
        window = self.kind != "hollow" or lens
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
            # The mount: an absorbing ring out to just beyond the front triangle's corners
            # (2 R (1 + BEZEL) from the centre), so that no light enters outside the window.
            # Its inner edge overlaps the window by 1e-4 R: two shapes that only share an
            # edge leave cracks a ray can slip through (out of the glass, unrefracted,
            # unfiltered: a firefly where it meets the laser); coplanar overlap does not.
            v, f = _annulus(hole * (1.0 - 1e-4), MOUNT_RADIUS * self.radius, len(hole))
            centre = AXIS * L

            def plane(points2d):
                return centre + points2d[:, :1] * e1 + points2d[:, 1:2] * e2

            out.append(MeshSpec("stop", plane(v), f, {"type": "diffuse", "reflectance": 0.0}))
            if geometric_lens:
                out.append(self._concave_face(centre, e1, e2))
            elif window:
                k = len(hole)
                fan = np.array([(k, i, (i + 1) % k) for i in range(k)])
                verts = plane(np.vstack([hole, [[0.0, 0.0]]]))
                out.append(MeshSpec("front", verts, fan, glass_face))
        R = np.eye(3) if R_world_cube is None else np.asarray(R_world_cube, float)
        t = np.zeros(3) if t_world_cube is None else np.asarray(t_world_cube, float)
        for m in out:
            m.vertices = m.vertices @ R.T + t
            if m.normals is not None:
                m.normals = m.normals @ R.T
        return out

    def _concave_face(self, centre, e1, e2, rings=64, sectors=512):
        """The front face ground to a concave spherical cap: the plano-concave lens of
        focal length f as built, radius of curvature (n - 1) |f|, rim in the front plane,
        vertex normals toward the centre of curvature (outward, into the vacuum)."""
        n = self.n_glass
        Rc = (n - 1.0) * abs(float(self.lens_focal_length))
        R = self.radius
        if Rc <= R:
            raise ValueError(
                f"CornerCube.meshes(): a lens of focal length {self.lens_focal_length} m has a "
                f"radius of curvature {Rc} m, not larger than the aperture radius {R} m"
            )
        rho = R * np.sqrt(np.linspace(0.0, 1.0, rings + 1)[1:])  # rings of equal area
        phi = np.arange(sectors) * 2.0 * np.pi / sectors
        rr, pp = np.meshgrid(rho, phi, indexing="ij")
        depth = np.sqrt(Rc**2 - rr**2) - np.sqrt(Rc**2 - R**2)  # below the front plane
        pts = (
            centre
            + (rr * np.cos(pp))[..., None] * e1
            + (rr * np.sin(pp))[..., None] * e2
            - depth[..., None] * AXIS
        ).reshape(-1, 3)
        apex = centre - (Rc - np.sqrt(Rc**2 - R**2)) * AXIS
        verts = np.vstack([apex, pts])
        c_curv = apex + Rc * AXIS  # centre of curvature, in front of the face
        normals = c_curv - verts
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        faces = [(0, 1 + j, 1 + (j + 1) % sectors) for j in range(sectors)]
        for i in range(rings - 1):
            a, b = 1 + i * sectors, 1 + (i + 1) * sectors
            for j in range(sectors):
                jn = (j + 1) % sectors
                faces += [(a + j, b + j, b + jn), (a + j, b + jn, a + jn)]
        bsdf = {
            "type": "dielectric",
            "int_ior": n,
            "ext_ior": 1.0,
            "specular_transmittance": float(self.window_transmittance),
        }
        return MeshSpec("front", verts, np.array(faces), bsdf, normals=normals)


def face_normals(dihedral_offset=0.0):
    """Inward unit normals of the three faces, cube frame.

    ``e_a`` for a perfect cube; with a dihedral offset each normal is tilted within its
    plane with the cube axis, all three alike, so that every dihedral angle between two
    faces is 90 deg + offset (their normals then meet at 90 deg - offset).

    Parameters
    ----------
    dihedral_offset : float
        Dihedral angle error, radians (0: a perfect cube).

    Returns
    -------
    (3, 3) ndarray
        Row ``a`` is the unit normal of the face near the plane ``x_a = 0``, cube frame.
    """
    e = np.eye(3)
    w = AXIS - e / np.sqrt(3.0)  # rows: toward the axis, perpendicular to e_a
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    offset = float(dihedral_offset)
    if offset == 0.0:
        return e

    def tilted(eps):
        return np.cos(eps) * e + np.sin(eps) * w

    # dihedral 90 deg + offset <=> n_0 . n_1 = sin(offset); tilting toward the axis
    # (eps > 0) closes the corner (n_0 . n_1 > 0 means the faces open wider than 90 deg)
    from scipy.optimize import brentq

    eps = brentq(lambda x: tilted(x)[0] @ tilted(x)[1] - np.sin(offset), -0.2, 0.2, xtol=1e-15)
    return tilted(eps)


def cube_to_world(axis_world, roll=0.0):
    """Rotation taking the cube axis (1, 1, 1) / sqrt(3) to ``axis_world``, then a roll.

    Parameters
    ----------
    axis_world : (3,) array_like
        Direction of the cube axis (out of the cube, toward the light), world frame;
        normalised here.
    roll : float
        Rotation of the cube about that axis, radians (the tilt azimuth of its faces).

    Returns
    -------
    R_world_cube : (3, 3) ndarray
        Rotation matrix from the cube frame to the world (for :meth:`CornerCube.meshes`).
    """

    axis_world = np.asarray(axis_world, float)
    axis_world = axis_world / np.linalg.norm(axis_world)
    from scipy.spatial.transform import Rotation

    align, _ = Rotation.align_vectors(axis_world[None], AXIS[None])
    return (Rotation.from_rotvec(axis_world * roll) * align).as_matrix()


#: The illustrative sensor's laser: its aperture centre beside the lens (sensor frame, m),
#: the aperture radius (m) and the beam's half-angle (rad), wide enough to light a target
#: across the 16 deg field. render_layers, the scene files and the link budget read these.
LASER_OFFSET_M = (0.0, 0.03, 0.0)
LASER_RADIUS_M = 0.005
LASER_DIVERGENCE_RAD = 0.14
#: The power range (W) the illustrative sensor's OCT may command of each laser: a pulsed
#: diode array's peak power (docs/sensor.md).
LASER_MAX_POWER_W = 40.0
LASER_MIN_POWER_W = 0.001
#: The longest exposure a laser may be lit for, s (the pulse the exposure is gated to), and
#: the fraction of the time it may be lit: 10 ms once per 0.1 s Track period.
LASER_MAX_GATE_S = 0.01
LASER_MAX_DUTY = 0.1


@dataclass(frozen=True)
class Laser:
    """One illuminator beside the lens (the defaults: the illustrative sensor's).

    Parameters
    ----------
    offset_m : (3,) tuple of float
        The emitting disc's centre beside the lens, sensor frame, m; it points along the
        boresight.
    radius_m : float
        The emitting disc's radius (its aperture), m.
    divergence_rad : float
        The beam's half-angle, rad.
    max_power_w, min_power_w : float
        The power range the OCT may command, W (the renderer draws every laser at 1 W); for
        a pulsed laser, its peak power.
    max_gate_s : float
        The longest exposure the laser may light, s: the gate of a pulsed laser, the
        exposure the imaging period leaves a CW one. The OCT's exposure column stays below it.
    max_duty : float
        The fraction of the time the laser may be lit, in (0, 1] (1 for CW): its gate once
        per imaging period is at most this fraction of the period.
    """

    offset_m: tuple = LASER_OFFSET_M
    radius_m: float = LASER_RADIUS_M
    divergence_rad: float = LASER_DIVERGENCE_RAD
    max_power_w: float = LASER_MAX_POWER_W
    min_power_w: float = LASER_MIN_POWER_W
    max_gate_s: float = LASER_MAX_GATE_S
    max_duty: float = LASER_MAX_DUTY


def disc_emitter(name, centre, normal, radius, radiance, segments=64):
    """A flat disc area emitter (Lambertian, one-sided toward ``normal``) as a MeshSpec.

    Parameters
    ----------
    name : str
        Label of the mesh.
    centre : (3,) array_like
        Centre of the disc, metres, world frame.
    normal : (3,) array_like
        Direction the disc emits toward, world frame; normalised here.
    radius : float
        Disc radius, metres.
    radiance : float
        Emitted radiance, W m^-2 sr^-1 (see :func:`laser_radiance`).
    segments : int
        Vertices on the rim (the disc is a fan of ``segments`` triangles).

    Returns
    -------
    MeshSpec
        ``segments + 1`` vertices (the rim, then the centre), a black diffuse BSDF and an
        ``"area"`` emitter.
    """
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
    """Radiance of a Lambertian disc that puts a laser's on-axis irradiance on a target.

    For a target inside the beam: a top-hat beam of half-angle ``divergence`` from an
    aperture of ``radius`` gives E = P / (pi (R divergence)^2) at range R, and a disc of
    radiance L and area A gives E = L A / R^2, so L = P / (pi A divergence^2).

    Parameters
    ----------
    power : float or (...) array_like
        Laser power P, W.
    radius : float or (...) array_like
        Aperture (disc) radius, metres.
    divergence : float or (...) array_like
        Beam half-angle, radians.

    Returns
    -------
    float or (...) ndarray
        Radiance L, W m^-2 sr^-1; the arguments broadcast.
    """
    area = np.pi * radius**2
    return power / (np.pi * area * divergence**2)


def effective_area_fraction(theta, n=1.0, depth_ratio=SQRT2):
    """Active area of a circular-aperture cube at incidence ``theta``, over its aperture.

    The overlap of the aperture (radius R) with its copy point-reflected through the
    projected vertex (2 L tan(theta_r) away), times cos(theta), with the refracted angle
    inside a solid cube of index ``n`` (1: hollow). With ``depth_ratio`` sqrt(2), zero once
    tan(theta_r) >= 1/sqrt(2): 35.26 deg for a hollow cube, 57.1 deg for fused silica at
    850 nm. Front-face Fresnel losses are not included.

    Parameters
    ----------
    theta : float or (...) array_like
        Incidence, the angle between the beam and the cube axis, radians.
    n : float
        Refractive index inside the cube (1: hollow).
    depth_ratio : float
        L / R: sqrt(2) for the aperture inscribed in the cube corner (the closed-form
        references), ``CornerCube.depth / CornerCube.radius`` for a cube with its bezel.

    Returns
    -------
    float or (...) ndarray
        Active area over ``pi R^2``, 0-1, with the shape of ``theta``.
    """
    theta = np.asarray(theta, float)
    c = depth_ratio * np.tan(np.arcsin(np.sin(theta) / n))  # |d| / R
    cc = np.clip(c, 0.0, 1.0)
    eta = 2.0 / np.pi * (np.arccos(cc) - cc * np.sqrt(1.0 - cc * cc)) * np.cos(theta)
    return np.where(c >= 1.0, 0.0, eta)


def tir_holds(d_inside_cube, n):
    """Whether a ray inside a solid cube is totally reflected at all three faces.

    The faces' normals are the frame's axes and each reflection flips one component of
    the direction, so the incidence cosine on face i is |d_i| throughout: TIR holds while
    every |d_i| < cos(asin(1/n)).

    Parameters
    ----------
    d_inside_cube : (..., 3) array_like
        Unit direction of the ray after refraction at the front face, the cube's own
        frame.
    n : float
        Refractive index of the cube.

    Returns
    -------
    (...) bool ndarray
        True where TIR holds at all three faces.
    """
    d = np.asarray(d_inside_cube, float)
    return np.all(np.abs(d) < np.sqrt(1.0 - 1.0 / n**2), axis=-1)
