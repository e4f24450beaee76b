"""Tracing the project's camera rays with Mitsuba's integrator.

The scene's world frame is centred on the target (Mitsuba offsets spawned rays by about
1e-4 (1 + |p|), millimetres at 100 m); the sensor sits at ``T_world_sensor``. Rays are made
by ``CameraModel.camera_rays`` in the sensor frame, moved to the world, traced in one
wavefront per call, and averaged per pixel (docs/render.md).
"""

import os

import numpy as np

from avgsim.llvm import require_llvm

__all__ = ["render_image", "render_pixels", "trace_rays", "use_variant"]

_VARIANT = None


def use_variant(prefer_gpu=True):
    """Select and return the Mitsuba variant: ``cuda_ad_mono`` if a GPU works, else
    ``llvm_ad_mono`` (after locating LLVM >= 16 for Dr.Jit's CPU backend)."""
    global _VARIANT
    if _VARIANT is not None:
        return _VARIANT
    import mitsuba as mi

    variant = None
    if prefer_gpu and os.path.exists("/dev/nvidia0"):
        try:
            mi.set_variant("cuda_ad_mono")
            variant = "cuda_ad_mono"
        except Exception:
            variant = None
    if variant is None:
        require_llvm()
        mi.set_variant("llvm_ad_mono")
        variant = "llvm_ad_mono"
    _VARIANT = variant
    return variant


def _mi():
    use_variant()
    import mitsuba as mi

    return mi


def trace_rays(scene, origins, directions, *, seed=0):
    """Radiance (W m^-2 sr^-1, mono) arriving back along each ray, one sample per ray.

    Parameters
    ----------
    scene : mitsuba.Scene
    origins, directions : (n, 3) array_like
        World-frame ray origins (metres) and unit directions.
    seed : int
        Sampler seed; the same seed gives bit-identical results.

    Returns
    -------
    radiance : (n,) float64 ndarray
    """
    mi = _mi()
    o = np.ascontiguousarray(origins, np.float32)
    d = np.ascontiguousarray(directions, np.float32)
    n = o.shape[0]
    if o.shape != (n, 3) or d.shape != (n, 3):
        raise ValueError(
            f"trace_rays(): origins {o.shape} and directions {d.shape}; expected two (n, 3)"
        )
    if n == 0:
        return np.zeros(0)
    ray = mi.Ray3f(
        mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
        mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))),
    )
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(seed), n)
    L = scene.integrator().sample(scene, sampler, ray)[0]
    return np.asarray(L.numpy(), np.float64).reshape(-1)[:n]


def _stratified(spp, rng):
    """spp sub-pixel offsets in (-0.5, 0.5)^2 and pupil samples in (0, 1)^2, stratified."""
    k = int(np.ceil(np.sqrt(spp)))
    cells = (np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2))[:spp]
    jitter = (cells + rng.random((spp, 2))) / k - 0.5
    pupil = (cells[rng.permutation(spp)] + rng.random((spp, 2))) / k
    return jitter, pupil


def render_pixels(scene, camera, pixels, *, R_world_sensor, t_world_sensor, spp=16, seed=0):
    """Mean radiance of given pixels, each from ``spp`` camera rays.

    Parameters
    ----------
    scene : mitsuba.Scene
    camera : avgsim.optics.CameraModel
    pixels : (k, 2) int array_like
        Pixel (x, y) indices (docs/conventions.md: pixel (0, 0) is centred at (0, 0)).
    R_world_sensor, t_world_sensor : (3, 3), (3,)
        The sensor's pose in the scene: p_world = R p_sensor + t.
    spp : int
        Rays per pixel: stratified positions inside the pixel and on the pupil.
    seed : int

    Returns
    -------
    radiance : (k,) float64 ndarray, W m^-2 sr^-1
    """
    q = np.asarray(pixels, np.float64).reshape(-1, 2)
    if q.size == 0:
        return np.zeros(0)
    rng = np.random.default_rng([seed, 7])
    jitter, pupil = _stratified(int(spp), rng)
    qs = (q[:, None, :] + jitter[None]).reshape(-1, 2)
    uv = np.broadcast_to(pupil[None], (q.shape[0], spp, 2)).reshape(-1, 2)
    o_s, d_s = camera.camera_rays(qs, uv)
    R = np.asarray(R_world_sensor, np.float64)
    o_w = o_s @ R.T + np.asarray(t_world_sensor, np.float64)
    d_w = d_s @ R.T
    L = trace_rays(scene, o_w, d_w, seed=seed)
    return L.reshape(q.shape[0], spp).mean(axis=1)


def render_image(scene, camera, *, R_world_sensor, t_world_sensor, spp=16, seed=0, rois=None):
    """A radiance image (height, width) float32; only pixels inside ``rois`` are traced.

    ``rois``: rectangles (x_min, y_min, x_max, y_max), inclusive; None renders every pixel.
    Pixels outside are 0. Generating rays only for the ROI pixels avoids re-compiling
    Mitsuba's kernels for new film crops.
    """
    w, h = camera.imagersize
    mask = np.zeros((h, w), bool)
    if rois is None:
        mask[:] = True
    else:
        for x0, y0, x1, y1 in rois:
            mask[max(y0, 0) : min(y1, h - 1) + 1, max(x0, 0) : min(x1, w - 1) + 1] = True
    ys, xs = np.nonzero(mask)
    img = np.zeros((h, w), np.float32)
    img[ys, xs] = render_pixels(
        scene,
        camera,
        np.stack([xs, ys], -1),
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        spp=spp,
        seed=seed,
    )
    return img
