"""Mitsuba objects from the plain scene descriptions of ``avgsim.scenes``."""

import numpy as np

from avgsim.render.trace import _mi

__all__ = ["mesh_from_spec", "scene_from_specs"]


def mesh_from_spec(spec):
    """A Mitsuba triangle mesh (with its BSDF) from a :class:`avgsim.scenes.MeshSpec`."""
    mi = _mi()
    import drjit as dr

    v = np.ascontiguousarray(spec.vertices, np.float32)
    f = np.ascontiguousarray(spec.faces, np.uint32)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(spec.bsdf)
    if spec.emitter is not None:
        props["emitter"] = mi.load_dict(spec.emitter)
    mesh = mi.Mesh(
        spec.name, vertex_count=len(v), face_count=len(f), props=props, has_vertex_normals=False
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f(v[:, 0], v[:, 1], v[:, 2]))
    params["faces"] = dr.ravel(mi.Vector3u(f[:, 0], f[:, 1], f[:, 2]))
    params.update()
    return mesh


def scene_from_specs(specs, *, emitters=None, integrator=None):
    """A Mitsuba scene of mesh specifications (or plain shape dicts), optional emitter
    dicts and an integrator.

    The default integrator is a path tracer deep enough for three reflections plus a
    window and two glass interfaces (max_depth 12).
    """
    mi = _mi()
    d = {"type": "scene", "integrator": integrator or {"type": "path", "max_depth": 12}}
    for k, spec in enumerate(specs):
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
