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


_CAMERA_CACHE = {}


def _camera_grid(camera):
    """The camera's image-plane grid (CameraModel._plane_grid) as Dr.Jit arrays, cached."""
    mi = _mi()
    key = id(camera)
    hit = _CAMERA_CACHE.get(key)
    if hit is None or hit[0] is not camera:
        g = camera._plane_grid()
        hit = (
            camera,
            mi.Float(np.ascontiguousarray(g, np.float32).ravel()),
            None,
            g.shape[1],
            g.shape[0],
        )  # interleaved (x/z, y/z): one gather per corner
        _CAMERA_CACHE.clear()
        _CAMERA_CACHE[key] = hit
    return hit[1:]


def render_pixels(scene, camera, pixels, *, R_world_sensor, t_world_sensor, spp=16, seed=0):
    """Mean radiance of given pixels, each from ``spp`` camera rays.

    The rays are made on Dr.Jit's side, in the same wavefront Mitsuba traces: per sample a
    position inside the pixel and on the pupil, the chief ray by bilinear interpolation of
    the camera model's image-plane grid (``CameraModel.unproject_fast``), the thin-lens ray
    through the focus plane, the sensor's pose. Same geometry as
    ``CameraModel.camera_rays``, without a round trip through numpy.

    Parameters
    ----------
    scene : mitsuba.Scene
    camera : avgsim.optics.CameraModel
    pixels : (k, 2) int array_like
        Pixel (x, y) indices (docs/conventions.md: pixel (0, 0) is centred at (0, 0)).
    R_world_sensor, t_world_sensor : (3, 3), (3,)
        The sensor's pose in the scene: p_world = R p_sensor + t.
    spp : int
        Rays per pixel, independent samples of the pixel area and the pupil.
    seed : int
        The same seed gives bit-identical results.

    Returns
    -------
    radiance : (k,) float64 ndarray, W m^-2 sr^-1
    """
    mi = _mi()
    import drjit as dr

    q = np.asarray(pixels, np.float64).reshape(-1, 2)
    k, spp = q.shape[0], int(spp)
    if k == 0:
        return np.zeros(0)
    gx_arr, _, w2, h2 = _camera_grid(camera)
    n = k * spp
    # Independent samples: Mitsuba's stratified sampler, fed this wavefront layout, gave
    # batch totals correlated across seeds (spot totals 10-20% apart at "1%" error).
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(seed), n)
    pix = dr.arange(mi.UInt32, n) // spp
    px = dr.gather(mi.Float, mi.Float(q[:, 0].astype(np.float32)), pix)
    py = dr.gather(mi.Float, mi.Float(q[:, 1].astype(np.float32)), pix)
    jitter = sampler.next_2d()
    uv = sampler.next_2d()
    # Bilinear interpolation of the image-plane grid (which has a one-pixel border).
    gx = dr.clip(px + jitter.x - 0.5 + 1.0, 0.0, w2 - 1.001)
    gy = dr.clip(py + jitter.y - 0.5 + 1.0, 0.0, h2 - 1.001)
    x0 = mi.UInt32(dr.floor(gx))
    y0 = mi.UInt32(dr.floor(gy))
    fx = gx - mi.Float(x0)
    fy = gy - mi.Float(y0)
    i00 = y0 * w2 + x0

    def bilinear(arr):
        a00 = dr.gather(mi.Point2f, arr, i00)
        a01 = dr.gather(mi.Point2f, arr, i00 + 1)
        a10 = dr.gather(mi.Point2f, arr, i00 + w2)
        a11 = dr.gather(mi.Point2f, arr, i00 + w2 + 1)
        return (1 - fy) * ((1 - fx) * a00 + fx * a01) + fy * ((1 - fx) * a10 + fx * a11)

    if camera.lensmodel == "LENSMODEL_PINHOLE":  # closed form: no table lookups
        fx_, fy_, cx_, cy_ = (float(v) for v in camera.intrinsics)
        plane = mi.Point2f((px + jitter.x - 0.5 - cx_) / fx_, (py + jitter.y - 0.5 - cy_) / fy_)
    else:
        plane = bilinear(gx_arr)
    chief = mi.Vector3f(plane.x, plane.y, 1.0)  # camera frame, z = 1
    focus = chief * camera.focus_distance
    disc = mi.warp.square_to_uniform_disk_concentric(uv) * (0.5 * camera.pupil_diameter)
    origin_c = mi.Vector3f(disc.x, disc.y, 0.0)
    d_c = dr.normalize(focus - origin_c)
    M = np.asarray(R_world_sensor, np.float64) @ camera.R_camera_sensor.T  # camera -> world
    t = np.asarray(t_world_sensor, np.float64)

    def to_world(v, offset):
        return mi.Vector3f(
            *(
                float(M[r, 0]) * v.x
                + float(M[r, 1]) * v.y
                + float(M[r, 2]) * v.z
                + float(offset[r])
                for r in range(3)
            )
        )

    ray = mi.Ray3f(mi.Point3f(to_world(origin_c, t)), to_world(d_c, np.zeros(3)))
    L = scene.integrator().sample(scene, sampler, ray)[0]
    per_pixel = dr.block_sum(mi.Float(L[0]), spp) / spp
    return np.asarray(per_pixel.numpy(), np.float64)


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
