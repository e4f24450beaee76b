"""Mitsuba objects from the plain scene descriptions of ``avgsim.scenes``."""

import json

import numpy as np

from avgsim.render.retrolobe import PLUGIN, aim_lobes
from avgsim.render.retrolobe import register as register_plugins
from avgsim.render.trace import _mi
from avgsim.scenes.cornercube import MeshSpec

__all__ = ["merge_by_surface", "mesh_from_spec", "scene_from_specs"]


def mesh_from_spec(spec):
    """A Mitsuba triangle mesh (with its BSDF) from a :class:`avgsim.scenes.MeshSpec`.

    Parameters
    ----------
    spec : avgsim.scenes.MeshSpec
        Vertices (metres, world frame), faces, BSDF, optional emitter and vertex normals.

    Returns
    -------
    mitsuba.Mesh
        The mesh, vertices in float32, with its BSDF and emitter loaded.
    """
    mi = _mi()
    import drjit as dr

    register_plugins()
    v = np.ascontiguousarray(spec.vertices, np.float32)
    f = np.ascontiguousarray(spec.faces, np.uint32)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(spec.bsdf)
    if spec.emitter is not None:
        props["emitter"] = mi.load_dict(spec.emitter)
    normals = getattr(spec, "normals", None)
    mesh = mi.Mesh(
        spec.name,
        vertex_count=len(v),
        face_count=len(f),
        props=props,
        has_vertex_normals=normals is not None,
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
    params["faces"] = dr.ravel(mi.Vector3u(f[:, 0], f[:, 1], f[:, 2]))
    if normals is not None:
        nv = np.ascontiguousarray(normals, np.float32)
        params["vertex_normals"] = dr.ravel(mi.Normal3f(nv[:, 0], nv[:, 1], nv[:, 2]))
    params.update()
    return mesh


def merge_by_surface(specs):
    """The specifications with every non-emitting mesh of the same BSDF merged into one.

    The geometry (each triangle and its winding) is unchanged; what changes is the number
    of shapes and BSDF instances, which Dr.Jit traces one by one on every launch: the two
    OE-like targets are 42 meshes of 4 surfaces (launch tracing 120 -> 40 ms).
    Emitting meshes and analytic shapes (dicts) are kept as they are, in order.

    Parameters
    ----------
    specs : iterable of MeshSpec or dict
        Mesh specifications and analytic Mitsuba shape descriptions.

    Returns
    -------
    list of MeshSpec or dict
        The emitting meshes and shape dicts first, in their order, then one mesh per BSDF
        (a merged one named ``"<first name>_and_<n>_more"``).
    """

    groups, out = {}, []
    for spec in specs:
        if isinstance(spec, dict) or spec.emitter is not None:
            out.append(spec)
            continue
        key = json.dumps(spec.bsdf, sort_keys=True, default=repr)
        groups.setdefault(key, []).append(spec)
    for members in groups.values():
        if len(members) == 1:
            out.append(members[0])
            continue
        offsets = np.cumsum([0] + [len(m.vertices) for m in members[:-1]])
        out.append(
            MeshSpec(
                f"{members[0].name}_and_{len(members) - 1}_more",
                np.concatenate([m.vertices for m in members]),
                np.concatenate([m.faces + o for m, o in zip(members, offsets, strict=True)]),
                members[0].bsdf,
            )
        )
    return out


def _aim_at_the_laser(specs):
    """Reflector windows not yet aimed (``aim_lobes``) are aimed at the scene's one
    emitting mesh (the laser disc: the mean of its vertices is its centre), if it has
    exactly one; otherwise they are left with the far-field lobe."""

    lasers = [s for s in specs if not isinstance(s, dict) and s.emitter is not None]
    unaimed = [
        s
        for s in specs
        if not isinstance(s, dict) and s.bsdf.get("type") == PLUGIN and "source_x" not in s.bsdf
    ]
    if len(lasers) != 1 or not unaimed:
        return specs
    return aim_lobes(specs, np.asarray(lasers[0].vertices, float).mean(axis=0))


def scene_from_specs(specs, *, emitters=None, integrator=None, merge=True):
    """A Mitsuba scene of mesh specifications (or plain shape dicts), emitters, integrator.

    Reflector windows that were not aimed at a source (``render.aim_lobes``) are aimed at
    the one emitting mesh of ``specs`` if there is exactly one (the laser), for their
    near-field lobe (docs/render.md).

    Parameters
    ----------
    specs : iterable of MeshSpec or dict
        Meshes (world frame, metres) and analytic Mitsuba shape descriptions (such as the
        Earth's sphere).
    emitters : dict of str -> dict, optional
        Further Mitsuba emitter descriptions by name (such as the sun's).
    integrator : dict, optional
        Mitsuba integrator description. The default is a path tracer deep enough for
        three reflections plus a window and two glass interfaces (max_depth 12).
    merge : bool
        Merge the meshes of one surface (``merge_by_surface``).

    Returns
    -------
    mitsuba.Scene
        The loaded scene, in the variant ``use_variant`` selected.
    """
    mi = _mi()
    register_plugins()
    specs = _aim_at_the_laser(list(specs))
    d = {"type": "scene", "integrator": integrator or {"type": "path", "max_depth": 12}}
    for k, spec in enumerate(merge_by_surface(specs) if merge else specs):
        if isinstance(spec, dict):  # an analytic Mitsuba shape (e.g. the Earth's sphere)
            shape = dict(spec)
            if isinstance(shape.get("bsdf"), dict):
                shape["bsdf"] = mi.load_dict(shape["bsdf"])
            d[f"shape_{k}"] = mi.load_dict(shape)
        else:
            d[f"{spec.name}_{k}"] = mesh_from_spec(spec)
    for name, e in (emitters or {}).items():
        d[name] = e
    return mi.load_dict(d)
