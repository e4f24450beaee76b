"""Spots and the Spot Cluster Centroid (seed 002, eqs 1-2 and 6-12)."""

from typing import NamedTuple

import numpy as np

from avgsim.pipeline.centroid import gaussian_centroids
from avgsim.pipeline.segments import SEGMENT_DTYPE

__all__ = [
    "SPOT_DTYPE",
    "ClusterCentroid",
    "centroid_scatter",
    "cluster_centroid",
    "group_spots",
    "spot_span",
    "window_centroids",
]

#: One spot: adjacent lit pixels lumped together (seed 002). Sums are of difference
#: intensities (DN); the bounding rectangle is inclusive; centroids are eqs 1-2, in imager
#: pixel coordinates (docs/conventions.md).
SPOT_DTYPE = np.dtype(
    [
        ("n_pixels", np.int64),  # N, number of lit pixels
        ("sum_i", np.int64),  # sum of pixel intensities
        ("sum_xi", np.int64),  # sum of X times pixel intensity
        ("sum_yi", np.int64),  # sum of Y times pixel intensity
        ("x_min", np.int64),  # bounding rectangle, inclusive
        ("y_min", np.int64),
        ("x_max", np.int64),
        ("y_max", np.int64),
        ("x_centroid", np.float64),  # eq 1
        ("y_centroid", np.float64),  # eq 2
    ]
)


def _check_segments(func, segments):
    if not isinstance(segments, np.ndarray) or segments.dtype.names is None:
        raise TypeError(
            f"{func}(): segments is {type(segments).__name__}; expected a structured array with "
            f"fields {SEGMENT_DTYPE.names} (as line_segments() returns)"
        )
    missing = [f for f in SEGMENT_DTYPE.names if f not in segments.dtype.names]
    if missing or segments.ndim != 1:
        raise ValueError(
            f"{func}(): segments has fields {segments.dtype.names} and shape {segments.shape}; "
            f"expected a 1-D array with fields {SEGMENT_DTYPE.names}"
        )
    cols = {f: np.ascontiguousarray(segments[f], dtype=np.int64) for f in SEGMENT_DTYPE.names}
    if np.any(cols["x_start"] > cols["x_end"]) or np.any(cols["x_start"] < 0):
        raise ValueError(
            f"{func}(): segments contain x_start > x_end or negative columns; expected "
            f"0 <= x_start <= x_end"
        )

    def in_order(c):  # sorted by (y, x_start) and disjoint within each row
        y, xs, xe = c["y"], c["x_start"], c["x_end"]
        return bool(np.all((y[1:] > y[:-1]) | ((y[1:] == y[:-1]) & (xs[1:] > xe[:-1]))))

    if not in_order(cols):
        order = np.lexsort((cols["x_start"], cols["y"]))
        cols = {f: c[order] for f, c in cols.items()}
        if not in_order(cols):
            raise ValueError(
                f"{func}(): segments overlap within a row; expected disjoint runs as "
                f"line_segments() produces"
            )
    return cols


def group_spots(segments):
    """Lump line segments that touch into spots (seed 002, eqs 1-2).

    Segments in the same row that abut, or in adjacent rows whose pixels touch by an edge or
    a corner (8-connectivity), belong to the same spot. Each spot carries its pixel count N,
    the sums of I, XI and YI, its bounding rectangle and its centroid.

    Parameters
    ----------
    segments : (n,) ndarray of SEGMENT_DTYPE
        Line-segment packets, in any order.

    Returns
    -------
    spots : (m,) ndarray of SPOT_DTYPE
        Ordered by decreasing size N; ties go to the larger sum I, then to the spot met
        first in raster order (its top row, then its left-most segment there), so the order
        is fully determined and ``spots[:20]`` is the Spot-mode report.

    Examples
    --------
    >>> from avgsim.pipeline import line_segments
    >>> fg = np.zeros((5, 5), np.uint8); bg = np.zeros_like(fg)
    >>> fg[1, 1:3] = 10; fg[2, 3] = 30        # diagonal contact: one spot
    >>> spot = group_spots(line_segments(fg, bg, 0))[0]
    >>> int(spot["n_pixels"]), float(spot["x_centroid"]), float(spot["y_centroid"])
    (3, 2.4, 1.6)
    """
    cols = _check_segments("group_spots", segments)
    from avgsim.pipeline import _kernels  # numba, on first use

    stats = _kernels.group_segments(
        cols["y"], cols["x_start"], cols["x_end"], cols["sum_i"], cols["sum_xi"]
    )
    # The kernel lists spots in raster order of their first segment; a stable sort keeps it.
    order = np.lexsort((-stats[:, 1], -stats[:, 0]))
    stats = stats[order]
    spots = np.empty(stats.shape[0], SPOT_DTYPE)
    for k, name in enumerate(SPOT_DTYPE.names[:8]):
        spots[name] = stats[:, k]
    with np.errstate(invalid="ignore", divide="ignore"):
        spots["x_centroid"] = stats[:, 2] / stats[:, 1]
        spots["y_centroid"] = stats[:, 3] / stats[:, 1]
    return spots


class ClusterCentroid(NamedTuple):
    """The Summation of Spot Centroid parameters (seed 002, eqs 6-12), imager pixels.

    Parameters
    ----------
    n_pixels : int
        Eq 6, total number of lit pixels.
    sum_i : int
        Eq 7, sum of pixel (difference) intensities, DN.
    mean_intensity : float
        Eq 8, average pixel intensity, DN (NaN with no lit pixel).
    sum_xi, sum_yi : int
        Eqs 9-10, sums of X (Y) times pixel intensity, pixel DN.
    x_centroid, y_centroid : float
        Eqs 11-12, the intensity-weighted centre, imager pixels (docs/conventions.md; NaN
        with no lit pixel).
    """

    n_pixels: int  # eq 6, total number of lit pixels
    sum_i: int  # eq 7, sum of pixel intensities
    mean_intensity: float  # eq 8, average pixel intensity (NaN with no lit pixel)
    sum_xi: int  # eq 9
    sum_yi: int  # eq 10
    x_centroid: float  # eq 11 (NaN with no lit pixel)
    y_centroid: float  # eq 12 (NaN with no lit pixel)


def cluster_centroid(spots):
    """Spot Cluster Centroid of a spot list (seed 002, eqs 6-12).

    The geometric centre of all lit pixels of the listed spots, weighted by intensity. Pass
    the list the report covers (``spots[:20]`` in Spot mode). An empty list gives zero sums
    and NaN averages and centroids.

    Parameters
    ----------
    spots : (m,) ndarray of SPOT_DTYPE
        The spots the report covers (only their sums are used).

    Returns
    -------
    ClusterCentroid
        Sums in DN and pixel DN, the centroid in imager pixels.

    Examples
    --------
    >>> from avgsim.pipeline import group_spots, line_segments
    >>> fg = np.zeros((4, 9), np.uint8); bg = np.zeros_like(fg)
    >>> fg[1, 1] = 10; fg[2, 7] = 30
    >>> c = cluster_centroid(group_spots(line_segments(fg, bg, 0)))
    >>> c.n_pixels, c.mean_intensity, c.x_centroid, c.y_centroid
    (2, 20.0, 5.5, 1.75)
    """
    if not isinstance(spots, np.ndarray) or spots.dtype.names is None:
        raise TypeError(
            f"cluster_centroid(): spots is {type(spots).__name__}; expected a structured array "
            f"with fields {SPOT_DTYPE.names} (as group_spots() returns)"
        )
    missing = [f for f in ("n_pixels", "sum_i", "sum_xi", "sum_yi") if f not in spots.dtype.names]
    if missing:
        raise ValueError(
            f"cluster_centroid(): spots lacks fields {missing}; expected the fields of SPOT_DTYPE"
        )
    n = int(np.sum(spots["n_pixels"], dtype=np.int64))  # eq 6
    si = int(np.sum(spots["sum_i"], dtype=np.int64))  # eq 7
    sxi = int(np.sum(spots["sum_xi"], dtype=np.int64))  # eq 9
    syi = int(np.sum(spots["sum_yi"], dtype=np.int64))  # eq 10
    nan = float("nan")
    return ClusterCentroid(
        n_pixels=n,
        sum_i=si,
        mean_intensity=si / n if n else nan,  # eq 8
        sum_xi=sxi,
        sum_yi=syi,
        x_centroid=sxi / si if si else nan,  # eq 11
        y_centroid=syi / si if si else nan,  # eq 12
    )


def _draws(func, fg, bg):
    fg, bg = np.asarray(fg), np.asarray(bg)
    if fg.shape != bg.shape or fg.ndim != 3:
        raise ValueError(
            f"{func}(): fg {fg.shape} and bg {bg.shape}; expected equal (draws, h, w) stacks"
        )
    return fg, bg


def window_centroids(fg, bg, threshold):
    """Eqs 1-2 centroid of the brightest spot in each draw of a window.

    Each draw is a foreground/background pair of the same window; its lit pixels
    (``fg - bg`` above ``threshold``) are lumped as ``group_spots`` does (8-connected), and
    the brightest spot's centroid is taken (the window is the spot's, grown a little).

    Parameters
    ----------
    fg, bg : (draws, h, w) uint8 ndarray
        The draws (``ImagerModel.read_out_window``), DN.
    threshold : int
        The Pixel Intensity Threshold, DN.

    Returns
    -------
    xy : (draws, 2) float64 ndarray
        The centroid (x, y) of each draw, pixels from the window's corner pixel; NaN where
        nothing is lit.
    n_pixels : (draws,) int64 ndarray
        Lit pixels of that spot (0 where nothing is lit).
    """
    fg, bg = _draws("window_centroids", fg, bg)
    xy = np.full((fg.shape[0], 2), np.nan)
    n_pixels = np.zeros(fg.shape[0], np.int64)
    d = np.maximum(fg.astype(np.int64) - bg.astype(np.int64), 0)
    lit = d > threshold
    structure = np.zeros((3, 3, 3), bool)
    structure[1] = True  # 8-connected within a draw, never across draws
    from scipy import ndimage  # here: importing the pipeline stays light

    labels, n = ndimage.label(lit, structure=structure)
    if n == 0:
        return xy, n_pixels
    flat = labels.ravel()
    zz, yy, xx = np.indices(d.shape)
    wgt = np.where(lit, d, 0).ravel().astype(np.float64)
    total = np.bincount(flat, wgt, n + 1)[1:]
    sx = np.bincount(flat, wgt * xx.ravel(), n + 1)[1:]
    sy = np.bincount(flat, wgt * yy.ravel(), n + 1)[1:]
    count = np.bincount(flat, None, n + 1)[1:]
    draw_of = np.zeros(n + 1, np.int64)
    draw_of[flat] = zz.ravel()
    draw_of = draw_of[1:]
    order = np.lexsort((-total, draw_of))  # by draw, brightest first
    first = order[np.r_[True, draw_of[order][1:] != draw_of[order][:-1]]]
    xy[draw_of[first]] = np.stack([sx[first] / total[first], sy[first] / total[first]], -1)
    n_pixels[draw_of[first]] = count[first]
    return xy, n_pixels


def spot_span(spots):
    """Each spot's lit extent, pixels: the larger side of its rectangle (``SPOT_DTYPE``).

    Parameters
    ----------
    spots : (m,) SPOT_DTYPE ndarray, or one of its records

    Returns
    -------
    (m,) int64 ndarray, or int
    """
    return np.maximum(spots["x_max"] - spots["x_min"], spots["y_max"] - spots["y_min"]) + 1


def centroid_scatter(fg, bg, threshold, width=None):
    """Spread of a spot's centroid (eqs 1-2) over draws of the frame noise of its window.

    Each draw's brightest spot is taken (``window_centroids``); draws where nothing is lit
    do not count. With ``width``, the spread of the fixed-width fit started there
    (``centroid.gaussian_centroids(..., width=)``, the flown centroid where the ILOAD's
    correction calibrates it; draws where it fails do not count).

    Parameters
    ----------
    fg, bg : (draws, h, w) uint8 ndarray
        The draws (``ImagerModel.read_out_window``), DN.
    threshold : int
        The Pixel Intensity Threshold, DN.
    width : float, optional
        The fit's width, pixels (> 0).

    Returns
    -------
    sigma : (2,) float64 ndarray
        Standard deviation (x, y) of the centroid, pixels, imager frame (NaN with under two
        lit draws).
    found : int
        Draws with a spot.
    """
    fg, bg = _draws("centroid_scatter", fg, bg)
    xy, _ = window_centroids(fg, bg, threshold)
    if width is not None:
        lit = np.flatnonzero(np.isfinite(xy[:, 0]))
        xy, _ = gaussian_centroids(fg, bg, xy[lit], image=lit, width=width)
    xy = xy[np.isfinite(xy[:, 0])]
    if xy.shape[0] < 2:
        return np.full(2, np.nan), int(xy.shape[0])
    return np.std(xy, axis=0, ddof=1), int(xy.shape[0])
