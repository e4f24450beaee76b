"""Following rays through mirror and glass paths (corner-cube studies, validations).

Rays are traced bounce by bounce with Mitsuba's own intersection and BSDF sampling, in one
vectorised wavefront: Fresnel reflection, refraction and total internal reflection come
from the scene's conductor and dielectric BSDFs, nothing is hand-coded. Dielectric
interfaces are sampled (reflect or refract with the Fresnel probability), so results are
Monte Carlo estimates.
"""

import numpy as np

from avgsim.render.trace import _mi

__all__ = ["trace_specular"]


def trace_specular(scene, origins, directions, *, max_bounces=10, seed=0):
    """Follow rays until they leave the scene.

    Parameters
    ----------
    scene : mitsuba.Scene
        The scene whose BSDFs the rays interact with.
    origins, directions : (n, 3) array_like
        World frame, metres; unit directions.
    max_bounces : int
        Surface interactions at most per ray; a ray still inside after them counts as
        absorbed.
    seed : int
        Sampler seed (for the Fresnel choices at dielectric interfaces).

    Returns
    -------
    origins_out : (n, 3) ndarray
        Where each ray left its last surface, metres (its start if it hit nothing).
    directions_out : (n, 3) ndarray
        Direction of each ray when it left the scene, unit length (to float64 precision:
        the float32 bounces leave norms up to ~1e-6 off, refraction most).
    throughput : (n,) ndarray
        Fraction of its power that left (0 for absorbed or still inside).
    bounces : (n,) int ndarray
        Surface interactions on the way.
    """
    mi = _mi()
    import drjit as dr

    o = np.ascontiguousarray(origins, np.float32)
    d = np.ascontiguousarray(directions, np.float32)
    n = len(o)
    ray = mi.Ray3f(
        mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
        mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))),
    )
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(seed), n)
    ctx = mi.BSDFContext(mi.TransportMode.Importance)
    throughput = mi.Float(1.0)  # fraction of the ray's power still travelling
    active = mi.Bool(True)  # still inside the scene
    left = mi.Bool(False)  # has left the scene
    bounces = mi.UInt32(0)
    for _ in range(int(max_bounces)):
        si = scene.ray_intersect(ray, active)
        hit = active & si.is_valid()
        left |= active & ~si.is_valid()
        bsdf = si.bsdf(ray)
        bs, weight = bsdf.sample(ctx, si, sampler.next_1d(hit), sampler.next_2d(hit), hit)
        w = mi.Float(weight[0]) if hasattr(weight, "__getitem__") else mi.Float(weight)
        throughput = dr.select(hit, throughput * w, throughput)
        nxt = si.spawn_ray(si.to_world(bs.wo))
        ray.o = dr.select(hit, nxt.o, ray.o)
        ray.d = dr.select(hit, nxt.d, ray.d)
        bounces += dr.select(hit, 1, 0)
        active = hit & (bs.pdf > 0) & (w > 0)
        # evaluate the loop state each bounce: left lazy, every bounce's kernel would
        # recompute all the bounces before it
        sampler.schedule_state()
        dr.eval(ray.o, ray.d, throughput, left, bounces, active)
        if not dr.any(active):
            break
    throughput = dr.select(left, throughput, 0.0)

    def vec(v):
        return np.stack([np.asarray(c.numpy(), np.float64) for c in (v.x, v.y, v.z)], -1)

    d_out = vec(ray.d)
    d_out /= np.linalg.norm(d_out, axis=-1, keepdims=True)
    return (
        vec(ray.o),
        d_out,
        np.asarray(throughput.numpy(), np.float64),
        np.asarray(bounces.numpy()),
    )
