"""The spacecraft around the target and the light of the sun, per band (plain data).

Materials are evaluated at the band: MLI is a rough aluminium conductor (the crinkled
blanket as a wide Beckmann lobe), paint and solar cells are diffuse with per-band
reflectances. The values are illustrative parameters of the scene, not measurements: the NIR
reflectance of aluminised Kapton is not published (thermal-control tables give only its solar
absorptance and thermal emittance, e.g. Fortescue, Swinerd and Stark, *Spacecraft Systems
Engineering*, 4th ed., Wiley 2011, table 11.3).
"""

import numpy as np

from avgsim.optics.spectra import metal_ior, solar_irradiance
from avgsim.scenes.cornercube import MeshSpec

__all__ = [
    "EARTH_ALBEDO",
    "EARTH_RADIUS",
    "MATERIALS",
    "earth",
    "material_bsdf",
    "panel",
    "strut",
    "sun_emitter",
]

#: name -> {"kind": ..., band -> reflectance or parameters}
MATERIALS = {
    "paint_white": {"kind": "diffuse", 808.0: 0.86, 850.0: 0.85},
    "solar_cell": {"kind": "diffuse", 808.0: 0.08, 850.0: 0.10},
    "black": {"kind": "diffuse", 808.0: 0.03, 850.0: 0.03},
    "mli": {"kind": "roughconductor", "metal": "Al", "alpha": 0.25},
}


def material_bsdf(name, band_nm):
    """Mitsuba BSDF description of a spacecraft material at a band (nm).

    Parameters
    ----------
    name : str
        A key of ``MATERIALS``.
    band_nm : float
        Band wavelength, nanometres; for a diffuse material one of those it is tabulated
        at (808 and 850 nm).

    Returns
    -------
    dict
        A ``"diffuse"`` BSDF with its reflectance, or a Beckmann ``"roughconductor"`` with
        the metal's ``eta`` and ``k`` at the band.
    """
    if name not in MATERIALS:
        raise ValueError(f"material_bsdf(): unknown material {name!r}; known: {sorted(MATERIALS)}")
    m = MATERIALS[name]
    if m["kind"] == "diffuse":
        if float(band_nm) not in m:
            raise ValueError(
                f"material_bsdf(): {name} has reflectances at "
                f"{sorted(k for k in m if k != 'kind')} nm, not {band_nm}"
            )
        return {"type": "diffuse", "reflectance": float(m[float(band_nm)])}
    n = complex(metal_ior(m["metal"], band_nm))
    return {
        "type": "roughconductor",
        "distribution": "beckmann",
        "alpha": m["alpha"],
        "eta": n.real,
        "k": n.imag,
    }


def panel(name, material, centre, normal, size, band_nm, up=(0.0, 0.0, 1.0)):
    """A flat rectangular panel (two triangles) facing ``normal``, ``size = (w, h)`` metres.

    Parameters
    ----------
    name : str
        Label of the mesh.
    material : str
        A key of ``MATERIALS``.
    centre : (3,) array_like
        Centre of the panel, metres, world frame.
    normal : (3,) array_like
        Direction the panel faces, world frame; normalised here.
    size : (2,) sequence of float
        Width and height ``(w, h)``, metres; the width runs along ``up x normal``, the
        height across it.
    band_nm : float
        Band wavelength, nanometres (``material_bsdf``).
    up : (3,) array_like
        Direction the panel's height runs toward (projected onto its plane), world frame;
        world +X where it is parallel to ``normal``.

    Returns
    -------
    MeshSpec
        Four vertices, two triangles, the material's BSDF.
    """
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    up = np.asarray(up, float)
    e1 = np.cross(up, normal)
    if np.linalg.norm(e1) < 1e-9:
        e1 = np.cross([1.0, 0.0, 0.0], normal)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    w, h = size
    c = np.asarray(centre, float)
    v = np.array(
        [
            c - w / 2 * e1 - h / 2 * e2,
            c + w / 2 * e1 - h / 2 * e2,
            c + w / 2 * e1 + h / 2 * e2,
            c - w / 2 * e1 + h / 2 * e2,
        ]
    )
    return MeshSpec(name, v, np.array([[0, 1, 2], [0, 2, 3]]), material_bsdf(material, band_nm))


def sun_emitter(direction, band_nm, bandwidth_nm):
    """The sun as a directional emitter (a Mitsuba emitter description).

    Parameters
    ----------
    direction : (3,) array_like
        Where the sunlight travels, world frame; normalised here.
    band_nm : float or LaserLine
        Band wavelength, nanometres (701-1000 nm, ``solar_irradiance``).
    bandwidth_nm : float
        The sensor's optical bandwidth for that band, nanometres.

    Returns
    -------
    dict
        A ``"directional"`` emitter: the unit ``direction`` and the ``irradiance``, the
        ASTM E490 spectral irradiance at the band times the bandwidth, W m^-2.
    """
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    E = float(solar_irradiance(band_nm)) * float(bandwidth_nm)
    return {"type": "directional", "direction": d.tolist(), "irradiance": E}


EARTH_RADIUS = 6.371e6  # m, mean
EARTH_ALBEDO = {808.0: 0.30, 850.0: 0.30}  # illustrative mean NIR albedo (clouds and sea)


def earth(nadir, altitude, band_nm, albedo=None):
    """The Earth as a large diffuse sphere (a Mitsuba shape description, not a mesh).

    Float32 intersections on a 6371 km sphere are good to about a metre, which a diffuse
    background does not notice.

    Parameters
    ----------
    nadir : (3,) array_like
        Direction toward the Earth's centre, world frame; normalised here.
    altitude : float
        Height of the world origin (the target) above the surface, metres.
    band_nm : float
        Band wavelength, nanometres; with ``albedo`` None, a key of ``EARTH_ALBEDO``.
    albedo : float or None
        Diffuse reflectance, 0-1; None: ``EARTH_ALBEDO`` at the band.

    Returns
    -------
    dict
        A Mitsuba ``"sphere"`` of radius ``EARTH_RADIUS`` (metres) with a diffuse BSDF.
    """
    n = np.asarray(nadir, float) / np.linalg.norm(nadir)
    a = EARTH_ALBEDO[float(band_nm)] if albedo is None else float(albedo)
    if not 0.0 <= a <= 1.0:
        raise ValueError(f"earth(): albedo is {a}; expected 0-1")
    return {
        "type": "sphere",
        "center": (n * (EARTH_RADIUS + float(altitude))).tolist(),
        "radius": EARTH_RADIUS,
        "bsdf": {"type": "diffuse", "reflectance": a},
    }


def strut(name, start, end, radius, material, band_nm, segments=16):
    """A cylindrical strut between two points (open tube, triangles), as a MeshSpec.

    Parameters
    ----------
    name : str
        Label of the mesh.
    start, end : (3,) array_like
        Centres of the tube's two ends, metres, world frame (distinct points).
    radius : float
        Tube radius, metres.
    material : str
        A key of ``MATERIALS``.
    band_nm : float
        Band wavelength, nanometres (``material_bsdf``).
    segments : int
        Vertices around each end ring.

    Returns
    -------
    MeshSpec
        ``2 * segments`` vertices and ``2 * segments`` triangles, normals outward.
    """
    p0, p1 = np.asarray(start, float), np.asarray(end, float)
    axis = p1 - p0
    length = np.linalg.norm(axis)
    axis /= length
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    ang = np.arange(segments) * 2 * np.pi / segments
    ring = radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    verts = np.vstack([p0 + ring, p1 + ring])
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [(i, j, segments + j), (i, segments + j, segments + i)]  # outward normals
    return MeshSpec(name, verts, np.array(faces), material_bsdf(material, band_nm))
