"""A reflector target as geometry: one corner cube per Target Matrix reflector.

The reflector positions of ``avgsim.pipeline.targets.Target`` are taken as the centres of
the cubes' front faces; each cube's axis points along the target's -X (toward the sensor
at zero attitude), so the pose solver and the renderer share one truth (docs/render.md).
"""

import dataclasses
import functools
import tomllib
from importlib import resources

import numpy as np

from avgsim.scenes.cornercube import cube_to_world
from avgsim.scenes.spacecraft import panel

__all__ = [
    "PLATE_MARGIN_M",
    "SHIPPED",
    "designed_cubes",
    "plate_extent",
    "spacecraft_face",
    "target_design",
    "target_meshes",
]

DESIGN_BAND_NM = 850.0  # the lenses are designed for the foreground band
#: How far a target's mounting plate reaches beyond its cubes on each side, m.
PLATE_MARGIN_M = 0.15


@functools.cache
def _designs():
    text = resources.files("avgsim.scenes").joinpath("data/target_optics.toml").read_text()
    return tomllib.loads(text)


def target_design(name):
    """The designed optics of a shipped target (``scenes/data/target_optics.toml``).

    Parameters
    ----------
    name : str
        The target's name (``avgsim.pipeline.targets.load_target``).

    Returns
    -------
    dict or None
        The design (``divergence_rad``: the return half-angle in radians, one value or
        one per reflector), or None for a target with no design (then its cubes are used
        as given).
    """
    design = _designs().get(name)
    return None if design is None else dict(design)


#: ``design=SHIPPED``: the target's design in scenes/data/target_optics.toml, by its name.
SHIPPED = "shipped"


def designed_cubes(target, cube, design=SHIPPED):
    """One CornerCube per reflector of ``target``, with its designed lens.

    The template ``cube`` at the target's clear aperture, with the negative lens its
    design gives it (the focal length for the design divergence at 850 nm, the same lens
    at every band). The template is used as it is (radius aside) when it already has a
    lens, when it is rough (``spread_alpha > 0``: lens-less cubes spread by their surface),
    or when the target has no design.

    Parameters
    ----------
    target : avgsim.pipeline.targets.Target
        The reflectors and their clear aperture (``reflector_diameter``, metres).
    cube : CornerCube
        The template; its radius is replaced by half the target's reflector diameter.
    design : dict, None or SHIPPED
        A dict like ``target_design``'s (``divergence_rad``: one value or one per
        reflector, radians), None (no lens), or ``SHIPPED``: the shipped design of the
        target's name.

    Returns
    -------
    list of CornerCube
        One per reflector, in the target's order.
    """
    n = len(target.p_target)
    base = dataclasses.replace(cube, radius=0.5 * target.reflector_diameter)
    if design == SHIPPED:
        design = target_design(target.name)
    if design is None or cube.lens_focal_length is not None or cube.spread_alpha > 0:
        return [base] * n
    div = np.broadcast_to(np.asarray(design["divergence_rad"], float), (n,))
    out = []
    for theta in div:
        at_design = dataclasses.replace(base, band_nm=DESIGN_BAND_NM).with_divergence(theta)
        out.append(dataclasses.replace(base, lens_focal_length=at_design.lens_focal_length))
    return out


def target_meshes(
    target,
    cube,
    R_world_target,
    t_world_target,
    *,
    radius=None,
    plate=None,
    margin=PLATE_MARGIN_M,
    optics="designed",
    design=SHIPPED,
):
    """Mesh specifications of every reflector of ``target`` in the world.

    Parameters
    ----------
    target : avgsim.pipeline.targets.Target
        Reflector positions (target frame, metres) and their clear aperture.
    cube : CornerCube
        The cube kind, aperture, band and spread; its radius is replaced by half the
        target's reflector diameter unless ``radius`` is given.
    R_world_target, t_world_target : (3, 3), (3,) array_like
        The target's pose in the world: p_world = R p_target + t (t in metres).
    radius : float or None
        Aperture radius of every cube, metres; None: half the target's reflector diameter.
    plate : str or None
        Material (avgsim.scenes.MATERIALS) of a mounting plate behind the cubes: a flat
        panel in the plane of the cubes' vertices, facing the sensor, covering the
        reflectors' extent plus ``margin`` metres on each side. None: no plate.
    margin : float
        The plate's margin, metres: it reaches a cube diameter plus ``margin`` beyond the
        outermost reflector centres.
    optics : {"designed", "template"}
        "designed": each reflector gets its target's designed lens (``designed_cubes``);
        "template": every reflector is ``cube`` as given.
    design : dict, None or SHIPPED
        With "designed": the design ``designed_cubes`` builds the lenses from.

    Returns
    -------
    list of MeshSpec
        Every cube's meshes, world frame, named ``"<reflector name>_<mesh name>"``, then
        the ``"plate"`` if there is one.
    """
    if optics not in ("designed", "template"):
        raise ValueError(
            f"target_meshes(): optics is {optics!r}; expected 'designed' or 'template'"
        )
    R = np.asarray(R_world_target, float)
    t = np.asarray(t_world_target, float)
    r = 0.5 * target.reflector_diameter if radius is None else radius
    cube = dataclasses.replace(cube, radius=r)
    cubes = designed_cubes(target, cube, design) if optics == "designed" else None
    if cubes is not None and radius is not None:
        cubes = [dataclasses.replace(c, radius=r) for c in cubes]
    axis = R @ np.array([-1.0, 0.0, 0.0])
    R_cube = cube_to_world(axis)
    out = []
    for k, p in enumerate(np.asarray(target.p_target)):
        centre = R @ p + t
        c = cube if cubes is None else cubes[k]
        vertex = centre - axis * c.depth
        for m in c.meshes(R_cube, vertex):
            m.name = f"{target.names[k]}_{m.name}"
            out.append(m)
    if plate is not None:
        out.append(_plate(target, cube, R, t, axis, plate, margin))
    return out


def plate_extent(target, margin=PLATE_MARGIN_M, diameter=None):
    """The mounting plate's rectangle across the target's boresight, target frame.

    It covers the reflectors' extent plus a cube diameter and the margin on each side.

    Parameters
    ----------
    target : avgsim.pipeline.targets.Target
        The reflectors (``p_target``, ``reflector_diameter``), metres.
    margin : float or mapping
        Metres beyond the cubes: one value for every side, or per side ``{"sides": m,
        "top": m, "bottom": m}`` (top toward the target frame's -Z, which is up; sides
        along +-Y; a side left out takes ``PLATE_MARGIN_M``).
    diameter : float, optional
        The cubes' diameter, metres (default the target's ``reflector_diameter``).

    Returns
    -------
    lo, hi : (2,) ndarray
        The (Y, Z) corners, metres.

    Examples
    --------
    >>> from avgsim.pipeline import load_target
    >>> lo, hi = plate_extent(load_target("dart_lrt"), {"sides": 0.3, "top": 0.04})
    >>> np.round(lo, 4).tolist(), np.round(hi, 4).tolist()
    ([-0.3254, -0.4211], [0.3254, 0.5311])
    """
    p = np.asarray(target.p_target, float)
    side, top, bottom = _plate_margins(margin)
    d = float(target.reflector_diameter if diameter is None else diameter)
    lo = p[:, 1:].min(axis=0) - d - np.array([side, top])
    hi = p[:, 1:].max(axis=0) + d + np.array([side, bottom])
    return lo, hi


def _plate_margins(margin):
    """A plate margin's sides.

    Parameters
    ----------
    margin : float or mapping
        One value for every side, or ``{"sides": m, "top": m, "bottom": m}`` metres (a side
        left out takes ``PLATE_MARGIN_M``; ``plate_extent``).

    Returns
    -------
    (float, float, float)
        ``(sides, top, bottom)``, metres.

    Raises
    ------
    ValueError
        For a side other than those three.
    """
    if isinstance(margin, dict):
        unknown = set(margin) - {"sides", "top", "bottom"}
        if unknown:
            raise ValueError(
                f"plate_extent(): unknown sides {sorted(unknown)}; expected sides, top, bottom"
            )
        return tuple(float(margin.get(k, PLATE_MARGIN_M)) for k in ("sides", "top", "bottom"))
    return (float(margin),) * 3


def _plate(target, cube, R, t, axis, material, margin):
    p = np.asarray(target.p_target, float)
    lo, hi = plate_extent(target, margin, diameter=2.0 * cube.radius)
    size = hi - lo
    mid = np.array([p[:, 0].max(), *(0.5 * (lo + hi))])
    # the plate sits a hair behind the deepest vertex so it never cuts a cube
    centre = R @ mid + t - axis * (cube.depth * 1.001 + 1e-5)
    return panel("plate", material, centre, axis, tuple(size), cube.band_nm, up=R @ [0.0, 0.0, 1.0])


def spacecraft_face(targets, material, band_nm, *, margin=0.4, gap=0.05, cube_depth=0.02):
    """The spacecraft face the targets are mounted on (target frame).

    At zero attitude the face's normal is -X, toward the sensor. A rectangular panel
    ``gap`` metres behind the deepest reflector of all ``targets`` (plus ``cube_depth`` for
    its cube), covering their extent plus ``margin`` metres on each side: the sunlit,
    laser-lit background the difference image has to cancel.

    Parameters
    ----------
    targets : sequence of avgsim.pipeline.targets.Target
        The targets on the face, in one target frame.
    material : str
        A key of ``MATERIALS``.
    band_nm : float
        Band wavelength, nanometres (``material_bsdf``).
    margin : float
        Extent beyond the outermost reflectors on each side, metres.
    gap : float
        Distance behind the deepest cube, metres.
    cube_depth : float
        Depth of a cube behind its reflector position, metres.

    Returns
    -------
    MeshSpec
        The panel ``"face"``, target frame.
    """
    p = np.concatenate([np.asarray(t.p_target, float) for t in targets])
    lo, hi = p[:, 1:].min(axis=0) - margin, p[:, 1:].max(axis=0) + margin
    centre = np.array([p[:, 0].max() + cube_depth + gap, *(0.5 * (lo + hi))])
    return panel("face", material, centre, (-1.0, 0.0, 0.0), tuple(hi - lo), band_nm)
