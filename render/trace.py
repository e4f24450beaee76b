"""Tracing the project's camera rays with Mitsuba's integrator.

The scene's world frame is centred on the target (Mitsuba offsets spawned rays by about
1e-4 (1 + |p|), millimetres at 100 m); the sensor sits at ``T_world_sensor``. Rays are made
by ``CameraModel.camera_rays`` in the sensor frame, moved to the world, traced in one
wavefront per call, and averaged per pixel (docs/render.md).
"""

import os

import numpy as np

from avgsim.llvm import VariantError, forced_variant, require_llvm
from avgsim.optics.camera import _concentric_disc

__all__ = ["render_image", "render_pixels", "trace_rays", "use_variant"]

_VARIANT = None


def use_variant(prefer_gpu=True):
    """Select and return the Mitsuba variant.

    ``cuda_ad_mono`` if a GPU works, else ``llvm_ad_mono`` (after locating LLVM >= 16 for
    Dr.Jit's CPU backend). The environment variable ``AVGSIM_VARIANT`` (``llvm_ad_mono``
    or ``cuda_ad_mono``) names the variant instead; one that cannot be set is an error,
    never a quiet fall back. The first call decides: later calls return its choice.

    Parameters
    ----------
    prefer_gpu : bool
        Try ``cuda_ad_mono`` first; False goes straight to ``llvm_ad_mono``.

    Returns
    -------
    str
        The variant set, ``"cuda_ad_mono"`` or ``"llvm_ad_mono"``.
    """
    global _VARIANT
    if _VARIANT is not None:
        return _VARIANT
    import mitsuba as mi

    forced = forced_variant()
    if forced:
        if forced == "llvm_ad_mono":
            require_llvm()
        try:
            mi.set_variant(forced)
        except Exception as exc:
            raise VariantError(
                f"use_variant(): AVGSIM_VARIANT={forced} cannot be set on this machine: {exc}"
            ) from exc
        _VARIANT = forced
        return forced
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
        The scene, with its integrator.
    origins, directions : (n, 3) array_like
        World-frame ray origins (metres) and unit directions.
    seed : int
        Sampler seed; the same seed gives bit-identical results.

    Returns
    -------
    radiance : (n,) float64 ndarray
        Radiance along each ray, W m^-2 sr^-1.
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
    sampler.seed(int(seed) % 2**32, n)  # Mitsuba seeds are 32-bit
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


MAX_WAVEFRONT = 1 << 22  # rays per Mitsuba launch: bounds memory (~0.5 GB a launch)


def render_pixels(
    scene,
    camera,
    pixels,
    *,
    R_world_sensor,
    t_world_sensor,
    spp=16,
    seed=0,
    pupil_groups=None,
    pupil_period=None,
    blur_px=0.0,
):
    """Mean radiance of given pixels, each from ``spp`` camera rays (see _render_wavefront).

    Large requests are split into launches of at most ``MAX_WAVEFRONT`` rays (rectangles by
    rows, pixel lists by runs), each with its own seed derived from ``seed``.

    Parameters
    ----------
    scene : mitsuba.Scene
        The scene, with its integrator.
    camera : avgsim.optics.camera.CameraModel
        Lens model, pupil and focus the rays are made with.
    pixels : (k, 2) int array_like, or (a list of) tuples (x0, y0, width, height)
        Pixel (x, y) indices (docs/conventions.md: pixel (0, 0) is centred at (0, 0)), or
        rectangles of them, each in raster order (cheaper: no index lookups).
    R_world_sensor, t_world_sensor : (3, 3), (3,)
        The sensor's pose in the scene: p_world = R p_sensor + t.
    spp : int
        Rays per pixel, independent samples of the pixel area and the pupil.
    seed : int
        The same seed gives bit-identical results.
    pupil_groups : int, optional
        Coherent pupil sampling for spot totals: the ``spp`` rays of a pixel come in this
        many groups, each group at one pupil point shared by every pixel of a block of
        ``pupil_period`` pixels (antithetic pairs, stratified over the pupil) and
        stratified in the pixel. A small reflector's defocused image then only moves with
        the pupil point, and its total over the block keeps the pixel stratification's
        low noise (docs/render.md). None: an independent pupil sample per ray.
    pupil_period : int, optional
        Pixels per block sharing pupil points with ``pupil_groups``, counted in the order
        the pixels are given; None: one block of all the pixels of a launch.
    blur_px : float
        An image-plane blur, pixels (1 sigma per axis, Gaussian): each ray's point in its
        pixel is moved by a normal draw of this spread, so that a pixel integrates the
        scene through the blur convolved with its square (``CameraModel.blur_sigma_px``:
        the lens's diffraction). 0: none.

    Returns
    -------
    radiance : (k,) float64 ndarray, W m^-2 sr^-1
        Mean radiance of each pixel, in the order given (rectangles: one after another,
        each in raster order).
    """
    if not (np.isfinite(blur_px) and blur_px >= 0):
        raise ValueError(f"render_pixels(): blur_px is {blur_px!r}; expected a spread >= 0 pixels")
    kw = dict(
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        spp=spp,
        pupil_groups=pupil_groups,
        pupil_period=pupil_period,
        blur_px=blur_px,
    )
    per_launch = max(MAX_WAVEFRONT // max(int(spp), 1), 1)  # pixels per launch
    if isinstance(pixels, tuple) and len(pixels) == 4 and np.ndim(pixels[0]) == 0:
        pixels = [pixels]
    if isinstance(pixels, list) and pixels and all(isinstance(b, tuple) for b in pixels):
        chunks, batch, size = [], [], 0
        for x0, y0, bw, bh in (tuple(int(v) for v in b) for b in pixels):
            rows = max(per_launch // bw, 1)
            for r0 in range(0, bh, rows):
                part = (x0, y0 + r0, bw, min(rows, bh - r0))
                if size + part[2] * part[3] > per_launch and batch:
                    chunks.append(batch)
                    batch, size = [], 0
                batch.append(part)
                size += part[2] * part[3]
        chunks.append(batch)
    else:
        q = np.asarray(pixels, np.float64).reshape(-1, 2)
        chunks = [q[i : i + per_launch] for i in range(0, len(q), per_launch)] or [q]
    if len(chunks) == 1:
        return _render_wavefront(scene, camera, chunks[0], seed=seed, **kw)
    return np.concatenate(
        [
            _render_wavefront(scene, camera, c, seed=seed * 7919 + i, **kw)
            for i, c in enumerate(chunks)
        ]
    )


def _pupil_points(count, groups, seed):
    """(count * groups, 2) points of the unit disc: per block, ``groups`` points
    stratified over the disc (concentric map of a stratified square) in antithetic pairs
    (p, -p), so that their mean is the pupil's centre."""

    rng = np.random.default_rng([int(seed) % 2**63, 7451])
    half = max(groups // 2, 1)
    rows = max(d for d in range(1, int(half**0.5) + 1) if half % d == 0)
    cols = half // rows
    cells = np.stack([np.arange(half) % cols, np.arange(half) // cols], -1).astype(float)
    uv = (cells[None] + rng.random((count, half, 2))) / np.array([cols, rows], float)
    p = _concentric_disc(uv)
    if groups >= 2:
        p = np.concatenate([p, -p], axis=1)[:, :groups]
    return p.reshape(-1, 2)


def _render_wavefront(scene, camera, pixels, *, R_world_sensor, t_world_sensor, spp, seed,
                      pupil_groups, pupil_period, blur_px=0.0):  # fmt: skip
    """One Mitsuba launch of render_pixels (its parameters, all given).

    The rays are made on Dr.Jit's side, in the same wavefront Mitsuba traces: per sample a
    position inside the pixel and on the pupil, the chief ray by bilinear interpolation of
    the camera model's image-plane grid (``CameraModel.unproject_fast``), the thin-lens ray
    through the focus plane, the sensor's pose. Same geometry as
    ``CameraModel.camera_rays``, without a round trip through numpy.
    """
    mi = _mi()
    import drjit as dr

    if isinstance(pixels, tuple) and len(pixels) == 4 and np.ndim(pixels[0]) == 0:
        pixels = [pixels]
    if isinstance(pixels, list) and pixels and all(isinstance(b, tuple) for b in pixels):
        boxes = [tuple(int(v) for v in b) for b in pixels]  # (x0, y0, width, height) each
        k, q, box = sum(b[2] * b[3] for b in boxes), None, boxes
    else:
        q = np.asarray(pixels, np.float64).reshape(-1, 2)
        box, k = None, q.shape[0]
    spp = int(spp)
    if k == 0:
        return np.zeros(0)
    gx_arr, _, w2, h2 = _camera_grid(camera)
    n = k * spp
    # Independent samples: Mitsuba's stratified sampler, fed this wavefront layout, gave
    # batch totals correlated across seeds (spot totals 10-20% apart at "1%" error).
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(seed) % 2**32, n)  # Mitsuba seeds are 32-bit
    pix = dr.arange(mi.UInt32, n) // spp

    # Everything that changes from launch to launch (pose, boxes) enters the kernel as an
    # opaque variable, not a literal: a literal would make every new pose a new kernel, and
    # compiling the path tracer costs ~140 ms, against ~4 ms for a launch from the cache.
    def opaque_u(v):
        return dr.opaque(mi.UInt32, int(v))

    if box is not None:  # rectangles in raster order: coordinates by arithmetic, no gathers
        px, py = dr.zeros(mi.Float, n), dr.zeros(mi.Float, n)
        start = 0
        # the kernel unrolls one step per rectangle, so each count of rectangles is a kernel
        # of its own (~0.2 s to compile, against ~0.03 s a launch from the cache): padded
        # with empty ones (one pixel wide, none high: no division by zero) to a power of two,
        # a few kernels serve every count
        box = box + [(0, 0, 1, 0)] * ((1 << (len(box) - 1).bit_length()) - len(box))
        for x0, y0, bw, bh in box:
            s0, s1, w_ = opaque_u(start), opaque_u(start + bw * bh), opaque_u(bw)
            local = pix - s0  # wraps for pixels before this box; masked below
            inside = (pix >= s0) & (pix < s1)
            px = dr.select(inside, mi.Float(local % w_ + opaque_u(x0)), px)
            py = dr.select(inside, mi.Float(local // w_ + opaque_u(y0)), py)
            start += bw * bh
    else:
        px = dr.gather(mi.Float, mi.Float(q[:, 0].astype(np.float32)), pix)
        py = dr.gather(mi.Float, mi.Float(q[:, 1].astype(np.float32)), pix)
    jitter = sampler.next_2d()
    uv = sampler.next_2d()
    per_group = spp
    pupil_xy = None
    if pupil_groups is not None and int(pupil_groups) > 1:
        groups = int(pupil_groups)
        if spp % groups:
            raise ValueError(
                f"render_pixels(): spp {spp} is not a multiple of pupil_groups {groups}"
            )
        per_group = spp // groups
        period = int(pupil_period or k)
        blocks = -(-k // period)
        pts = _pupil_points(blocks, groups, seed).astype(np.float32)
        group = dr.arange(mi.UInt32, n) % spp // opaque_u(per_group)
        index = (pix // opaque_u(period)) * opaque_u(groups) + group
        pupil_xy = (
            dr.gather(mi.Float, mi.Float(pts[:, 0]), index),
            dr.gather(mi.Float, mi.Float(pts[:, 1]), index),
        )
    rows = max(d for d in range(1, int(per_group**0.5) + 1) if per_group % d == 0)
    cols = per_group // rows
    if per_group > 1 and rows * 4 >= cols:
        # Stratified in the pixel: sample s of a pixel in cell (s % cols, s // cols) of a
        # cols x rows grid, at an independent uniform offset inside it. A reflector far
        # away covers a sliver of a pixel, and its coverage is what the spot total's noise
        # is made of: stratification takes that noise down by a large factor (docs/render.md).
        s = dr.arange(mi.UInt32, n) % spp % per_group
        cell = mi.Point2f(mi.Float(s % cols), mi.Float(s // cols))
        jitter = mi.Point2f((cell.x + jitter.x) * (1.0 / cols), (cell.y + jitter.y) * (1.0 / rows))
    if blur_px > 0:
        # the image-plane blur: the ray's point in the pixel moved by a normal draw (its
        # own sample dimension, after the pupil's: the other draws stay as they were); the
        # spread is opaque, so every band and lens shares one kernel
        offset = mi.warp.square_to_std_normal(sampler.next_2d()) * dr.opaque(mi.Float, blur_px)
        jitter = mi.Point2f(jitter.x + offset.x, jitter.y + offset.y)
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
    if pupil_xy is None:
        disc = mi.warp.square_to_uniform_disk_concentric(uv) * (0.5 * camera.pupil_diameter)
    else:
        disc = mi.Point2f(*pupil_xy) * (0.5 * camera.pupil_diameter)
    origin_c = mi.Vector3f(disc.x, disc.y, 0.0)
    d_c = dr.normalize(focus - origin_c)
    M = np.asarray(R_world_sensor, np.float64) @ camera.R_camera_sensor.T  # camera -> world
    t = np.asarray(t_world_sensor, np.float64)

    Mo = [[dr.opaque(mi.Float, float(M[r, c])) for c in range(3)] for r in range(3)]
    to = [dr.opaque(mi.Float, float(t[r])) for r in range(3)]

    def to_world(v, offset=None):
        return mi.Vector3f(
            *(
                Mo[r][0] * v.x
                + Mo[r][1] * v.y
                + Mo[r][2] * v.z
                + (0.0 if offset is None else offset[r])
                for r in range(3)
            )
        )

    ray = mi.Ray3f(mi.Point3f(to_world(origin_c, to)), to_world(d_c))
    L = scene.integrator().sample(scene, sampler, ray)[0]
    per_pixel = dr.block_sum(mi.Float(L[0]), spp) / spp
    return np.asarray(per_pixel.numpy(), np.float64)


def render_image(
    scene, camera, *, R_world_sensor, t_world_sensor, spp=16, seed=0, rois=None, blur_px=0.0
):
    """A radiance image (height, width) float32; only pixels inside ``rois`` are traced.

    Generating rays only for the ROI pixels avoids re-compiling Mitsuba's kernels for new
    film crops.

    Parameters
    ----------
    scene : mitsuba.Scene
        The scene, with its integrator.
    camera : avgsim.optics.camera.CameraModel
        Lens model, imager size, pupil and focus.
    R_world_sensor, t_world_sensor : (3, 3), (3,) array_like
        The sensor's pose in the scene: p_world = R p_sensor + t (t in metres).
    spp : int
        Rays per pixel.
    seed : int
        The same seed gives bit-identical results.
    rois : sequence of (x_min, y_min, x_max, y_max), optional
        Rectangles of pixel indices, inclusive (docs/conventions.md), clipped to the
        imager; None renders every pixel.
    blur_px : float
        Image-plane blur, pixels (``render_pixels``).

    Returns
    -------
    image : (height, width) float32 ndarray
        Mean radiance per pixel, W m^-2 sr^-1, indexed ``[y, x]``; 0 outside ``rois``.
    """
    w, h = camera.imagersize
    kw = dict(
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        spp=spp,
        seed=seed,
        blur_px=blur_px,
    )
    rects = (
        [(0, 0, w - 1, h - 1)]
        if rois is None
        else [(max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)) for x0, y0, x1, y1 in rois]
    )
    img = np.zeros((h, w), np.float32)
    rects = [r for r in rects if r[2] >= r[0] and r[3] >= r[1]]
    disjoint = all(
        a[2] < b[0] or b[2] < a[0] or a[3] < b[1] or b[3] < a[1]
        for i, a in enumerate(rects)
        for b in rects[i + 1 :]
    )
    if disjoint:  # rectangles: pixel coordinates by arithmetic
        boxes = [(x0, y0, x1 - x0 + 1, y1 - y0 + 1) for x0, y0, x1, y1 in rects]
        L = render_pixels(scene, camera, boxes, **kw) if boxes else np.zeros(0)
        start = 0
        for x0, y0, bw, bh in boxes:
            img[y0 : y0 + bh, x0 : x0 + bw] = L[start : start + bw * bh].reshape(bh, bw)
            start += bw * bh
        return img
    mask = np.zeros((h, w), bool)  # overlapping ROIs: each pixel once
    for x0, y0, x1, y1 in rects:
        mask[y0 : y1 + 1, x0 : x1 + 1] = True
    ys, xs = np.nonzero(mask)
    img[ys, xs] = render_pixels(scene, camera, np.stack([xs, ys], -1), **kw)
    return img
