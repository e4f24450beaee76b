"""Adaptive sampling of reflector spots until their render noise is small.

A cube far away covers a sliver of a pixel: few camera rays hit it and a fixed sample count
leaves its spot total noisy (docs/render.md). The renderer knows where each reflector
projects, so it renders those pixels in independent batches until the spread of the batch
totals says the mean is known to a target relative error.
"""

import numpy as np

from avgsim.render.trace import render_pixels

__all__ = ["render_spot"]


def render_spot(
    scene,
    camera,
    box,
    *,
    R_world_sensor,
    t_world_sensor,
    rel_error=0.01,
    batch_spp=256,
    min_batches=4,
    max_batches=256,
    seed=0,
):
    """Render the pixels of ``box`` until the spot total's standard error is below
    ``rel_error`` of the total.

    Parameters
    ----------
    box : (x_min, y_min, x_max, y_max)
        Pixels around the reflector's projection (inclusive).
    rel_error : float
        Target standard error of the spot total, relative.
    batch_spp : int
        Rays per pixel per batch (a perfect square stratifies them).
    min_batches, max_batches : int
        At least / at most this many batches (independent seeds).

    Returns
    -------
    image : (h, w) ndarray
        Mean radiance of the box's pixels over the batches, W m^-2 sr^-1.
    total : float
        Sum of the mean radiance over the box (pixels), W m^-2 sr^-1.
    rel_se : float
        Estimated relative standard error of ``total`` (from the batch-to-batch spread).
    spp : int
        Rays per pixel spent.
    """
    x0, y0, x1, y1 = (int(v) for v in box)
    ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
    pixels = np.stack([xs.ravel(), ys.ravel()], -1)
    batches = []
    totals = []
    rel_se = np.inf
    for k in range(int(max_batches)):
        L = render_pixels(
            scene,
            camera,
            pixels,
            R_world_sensor=R_world_sensor,
            t_world_sensor=t_world_sensor,
            spp=batch_spp,
            seed=int(seed) * 100003 + k,
        )
        batches.append(L)
        totals.append(L.sum())
        if len(totals) >= min_batches:
            mean = np.mean(totals)
            se = np.std(totals, ddof=1) / np.sqrt(len(totals))
            rel_se = se / mean if mean > 0 else np.inf
            if rel_se <= rel_error:
                break
    image = np.mean(batches, axis=0).reshape(ys.shape)
    return image, float(image.sum()), float(rel_se), len(batches) * int(batch_spp)
