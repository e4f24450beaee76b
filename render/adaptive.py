"""Adaptive sampling of reflector spots until their render noise is small.

A cube far away covers a sliver of a pixel: few camera rays hit it and a fixed sample count
leaves its spot total noisy (docs/render.md). The renderer knows where each reflector
projects, so it renders those pixels in independent batches until the spread of the batch
totals says the mean is known to a target relative error.
"""

from typing import NamedTuple

import numpy as np

from avgsim.render.trace import render_pixels

__all__ = ["SpotRender", "render_spot", "render_spots"]

#: Pixels of a box below this fraction of its brightest count for nothing in the render
#: noise of its centroid (a threshold of the difference image cuts them off likewise).
CENTROID_FLOOR = 0.02


class SpotRender(NamedTuple):
    """One box of ``render_spots``.

    Parameters
    ----------
    image : (h, w) ndarray
        Mean radiance over the batches, W m^-2 sr^-1, indexed ``[y - y_min, x - x_min]``.
    total : float
        Sum of ``image`` over the box, W m^-2 sr^-1.
    rel_se : float
        Relative standard error of ``total`` (batch-to-batch spread); inf when unknown.
    spp : int
        Rays per pixel spent.
    centroid_se : (k, 4) ndarray
        Per spot in the box (a connected region of the mean image above ``CENTROID_FLOOR``
        of its peak): its centroid x, y and the standard errors of x and y, pixels (the
        batch-to-batch spread of that spot's centroid); no rows with one batch.
    """

    image: np.ndarray  # (h, w) mean radiance over the batches, W m^-2 sr^-1
    total: float  # sum of image over the box
    rel_se: float  # relative standard error of total (batch-to-batch spread)
    spp: int  # rays per pixel spent
    #: per spot in the box: centroid x, y and its standard errors (x, y), pixels
    centroid_se: np.ndarray = np.zeros((0, 4))


def render_spot(scene, camera, box, **kwargs):
    """Render the pixels of ``box`` until the spot total's standard error is small.

    ``render_spots`` for one box: until the standard error is below ``rel_error`` of the
    total.

    Parameters
    ----------
    scene : mitsuba.Scene
        With its integrator, as for ``render_spots``.
    camera : avgsim.optics.camera.CameraModel
    box : (x_min, y_min, x_max, y_max)
        Pixel indices, inclusive (docs/conventions.md).
    **kwargs
        The keywords of ``render_spots`` (``R_world_sensor`` and ``t_world_sensor`` are
        required).

    Returns
    -------
    SpotRender
        The mean image, its total, the total's relative standard error, the rays per
        pixel spent and the render noise of the spot's centroid.
    """
    return render_spots(scene, camera, [box], **kwargs)[0]


def render_spots(
    scene,
    camera,
    boxes,
    *,
    R_world_sensor,
    t_world_sensor,
    rel_error=0.01,
    abs_error=0.0,
    batch_spp=256,
    min_batches=4,
    max_batches=256,
    seed=0,
    pupil_groups=2,
    batches=None,
    blur_px=0.0,
):
    """Render the pixels of every box, in shared batches, until each spot total is known.

    Batches continue until each box's spot total has a standard error below
    ``max(rel_error * total, abs_error)``; a box that has converged leaves the batches.
    Batches come ``min_batches`` to a launch.

    Parameters
    ----------
    scene : mitsuba.Scene
        The scene, with its integrator.
    camera : avgsim.optics.camera.CameraModel
        The camera the rays are made with.
    boxes : list of (x_min, y_min, x_max, y_max)
        Pixels around the reflectors' projections (inclusive pixel indices,
        docs/conventions.md).
    R_world_sensor, t_world_sensor : (3, 3), (3,) array_like
        The sensor's pose in the scene: p_world = R p_sensor + t (t in metres).
    rel_error : float
        Target standard error of each spot total, relative.
    abs_error : float or (n,) array
        Standard error (radiance summed over the box) that is good enough whatever the
        total: a spot the filter blocks need not be known to 1% of almost nothing.
    batch_spp : int
        Rays per pixel per batch (a perfect square stratifies them).
    min_batches, max_batches : int
        At least / at most this many batches per box (independent seeds).
    seed : int
        Seed of the batches (each launch derives its own); the same seed gives the same
        camera rays.
    pupil_groups : int or None
        Coherent pupil sampling (``render_pixels``): each batch's rays share this many
        pupil points per box, in antithetic pairs; a spot's total then carries only the
        pixel-stratification noise. None: independent pupil samples.
    batches : list of int, optional
        Exactly this many batches per box, whatever their noise (``rel_error`` and
        ``abs_error`` are then not used): another band rendered with the same batches and
        seed draws the same camera rays and choices, so that what both bands see alike
        (a window's own glint) cancels in their difference instead of leaving render
        noise (``render_layers`` does this for the bands after the first).
    blur_px : float
        Image-plane blur, pixels (``render_pixels``: the lens's diffraction).

    Returns
    -------
    list of SpotRender
        One per box, in the order of ``boxes``, as ``render_spot``.
    """
    boxes = [tuple(int(v) for v in b) for b in boxes]
    floor = np.broadcast_to(np.asarray(abs_error, float), (len(boxes),))
    grids = []
    for x0, y0, x1, y1 in boxes:
        ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        grids.append((ys.shape, np.stack([xs.ravel(), ys.ravel()], -1)))
    target = None if batches is None else [int(b) for b in batches]
    if target is not None and len(target) != len(boxes):
        raise ValueError(f"render_spots(): batches has {len(target)} counts for {len(boxes)} boxes")
    batches = [[] for _ in boxes]
    rel_se = np.full(len(boxes), np.inf)
    active = list(range(len(boxes)))
    k = 0
    # Each launch holds min_batches replicas of the active boxes' pixels: the replicas get
    # independent samples (their ray indices differ), so they are independent batches, and
    # one launch instead of min_batches saves the integrator's per-launch tracing (~70 ms).
    limit = [int(max_batches)] * len(boxes) if target is None else target
    active = [i for i in active if limit[i] > 0]
    while active and len(batches[active[0]]) < limit[active[0]]:
        reps = min(int(min_batches), limit[active[0]] - len(batches[active[0]]))
        block = np.concatenate([grids[i][1] for i in active])
        L = render_pixels(
            scene,
            camera,
            np.tile(block, (reps, 1)),
            R_world_sensor=R_world_sensor,
            t_world_sensor=t_world_sensor,
            spp=batch_spp,
            seed=int(seed) * 100003 + k,
            pupil_groups=pupil_groups,
            pupil_period=len(block),
            blur_px=blur_px,
        ).reshape(reps, len(block))
        k += 1
        still = []
        start = 0
        for i in active:
            n = len(grids[i][1])
            batches[i].extend(L[:, start : start + n])
            start += n
            if len(batches[i]) >= min(min_batches, limit[i]) and len(batches[i]) > 1:
                totals = [b.sum() for b in batches[i]]
                mean = np.mean(totals)
                se = np.std(totals, ddof=1) / np.sqrt(len(totals))
                rel_se[i] = se / mean if mean > 0 else np.inf
                if target is None and se <= max(rel_error * mean, floor[i]):
                    continue
            if len(batches[i]) >= limit[i]:
                continue
            still.append(i)
        active = still
    out = []
    for i, (shape, xy) in enumerate(grids):
        if not batches[i]:
            out.append(SpotRender(np.zeros(shape), 0.0, float(rel_se[i]), 0))
            continue
        stack = np.asarray(batches[i])
        image = stack.mean(axis=0).reshape(shape)
        spp = len(batches[i]) * int(batch_spp)
        out.append(
            SpotRender(image, float(image.sum()), float(rel_se[i]), spp, _centroid_se(stack, xy))
        )
    return out


def _centroid_se(stack, xy):
    """Each spot's centroid in a box and its standard error, from the spread of the
    batches' centroids of that spot: ``(k, 4)`` rows of x, y, se_x, se_y (pixels).

    A spot is a connected region (8-neighbour) of the mean image above ``CENTROID_FLOOR``
    of its peak. Per spot, not over the box: at long range a box holds its neighbours'
    spots or wings too, and the batch-to-batch shares of light between them move the box's
    centroid by their separation times those shares' noise, which is no spot's centroid
    noise (the OE LRT at 300 m: the boxes' centroids read 0.02-0.10 px, their spots' own
    0.015-0.03)."""
    from scipy import ndimage

    mean = stack.mean(axis=0)
    if stack.shape[0] < 2 or not mean.max() > 0:
        return np.zeros((0, 4))
    h = int(xy[:, 1].max() - xy[:, 1].min()) + 1
    w = int(xy[:, 0].max() - xy[:, 0].min()) + 1
    labels, n = ndimage.label(
        (mean >= CENTROID_FLOOR * mean.max()).reshape(h, w), structure=np.ones((3, 3))
    )
    labels = labels.ravel()
    rows = []
    for k in range(1, n + 1):
        keep = labels == k
        wts = stack[:, keep]
        totals = wts.sum(axis=1)
        if not np.all(totals > 0):
            continue
        c = (wts @ xy[keep].astype(float)) / totals[:, None]  # (batches, 2)
        se = np.std(c, axis=0, ddof=1) / np.sqrt(stack.shape[0])
        rows.append((*c.mean(axis=0), *se))
    return np.asarray(rows, float).reshape(-1, 4)
