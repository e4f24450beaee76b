"""Compiled kernels of the image processing cycle (numba, no Python per pixel).

These functions trust their inputs: the public wrappers in ``segments.py`` and ``spots.py``
validate them once. Segment kernels write into a caller-supplied ``(capacity, 5)`` int64
buffer, in the field order of ``SEGMENT_DTYPE``, that holds the worst case (a segment for
every other pixel): its pages are only touched as segments are written, so a sparse frame
costs no more than its segments.
"""

import numba
import numpy as np

__all__ = []

_JIT = {"cache": True, "nogil": True, "boundscheck": False}


@numba.njit(**_JIT)
def _scan_interval(f, b, t, y, xa, xb, out, n):
    """Append the lit runs of one row between columns xa..xb (inclusive) to ``out``."""
    x = xa
    while x <= xb:
        d = np.int16(f[x]) - np.int16(b[x])
        if d > t:
            start = x
            sum_i = 0
            sum_xi = 0
            while x <= xb:
                d = np.int16(f[x]) - np.int16(b[x])
                if d <= t:
                    break
                sum_i += d
                sum_xi += d * x
                x += 1
            out[n, 0] = y
            out[n, 1] = start
            out[n, 2] = x - 1
            out[n, 3] = sum_i
            out[n, 4] = sum_xi
            n += 1
        x += 1
    return n


@numba.njit(**_JIT)
def segments_full_frame(fg, bg, t, out):
    """Line segments of a whole frame into ``out``; returns their number."""
    rows, cols = fg.shape
    n = 0
    for y in range(rows):
        f = fg[y]
        b = bg[y]
        # A branch-free maximum of the row's difference: vectorised by LLVM, it lets the
        # (usual) rows without a lit pixel cost a fraction of a nanosecond per pixel.
        peak = np.int16(0)
        for x in range(cols):
            peak = max(peak, np.int16(f[x]) - np.int16(b[x]))
        if peak > t:
            n = _scan_interval(f, b, t, y, 0, cols - 1, out, n)
    return n


@numba.njit(**_JIT)
def segments_in_rectangles(fg, bg, t, rects, out):
    """Line segments of the pixels inside the union of ``rects`` (x0, y0, x1, y1 inclusive)."""
    k = rects.shape[0]
    n = 0
    if k == 0:
        return n
    y_lo = rects[:, 1].min()
    y_hi = rects[:, 3].max()
    starts = np.empty(k, np.int64)
    ends = np.empty(k, np.int64)
    for y in range(y_lo, y_hi + 1):
        # Intervals of the rectangles that cover this row, sorted by start (insertion sort).
        m = 0
        for r in range(k):
            if rects[r, 1] <= y <= rects[r, 3]:
                s = rects[r, 0]
                e = rects[r, 2]
                j = m
                while j > 0 and starts[j - 1] > s:
                    starts[j] = starts[j - 1]
                    ends[j] = ends[j - 1]
                    j -= 1
                starts[j] = s
                ends[j] = e
                m += 1
        # Merge overlapping or touching intervals so that no pixel is processed twice and a
        # run across two touching rectangles stays one segment.
        i = 0
        while i < m:
            s = starts[i]
            e = ends[i]
            i += 1
            while i < m and starts[i] <= e + 1:
                e = max(e, ends[i])
                i += 1
            n = _scan_interval(fg[y], bg[y], t, y, s, e, out, n)
    return n


@numba.njit(**_JIT)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(**_JIT)
def _union(parent, a, b):
    ra = _find(parent, a)
    rb = _find(parent, b)
    if ra != rb:
        if ra < rb:
            parent[rb] = ra
        else:
            parent[ra] = rb


@numba.njit(**_JIT)
def group_segments(y, xs, xe, sum_i, sum_xi):
    """Lump 8-connected segments into spots.

    The segments must be sorted by (y, xs) and not overlap within a row. Two segments touch
    when they share a row and abut, or lie in adjacent rows with column ranges that overlap
    or meet diagonally (``xs_a <= xe_b + 1`` and ``xs_b <= xe_a + 1``).

    Returns
    -------
    stats : (m, 8) int64
        Per spot: pixel count, sum I, sum XI, sum YI, x_min, y_min, x_max, y_max, in order of
        each spot's first segment.
    """
    n = y.shape[0]
    parent = np.arange(n)
    p0 = 0  # previous row's block of segments is [p0, p1) when that row is y - 1
    p1 = 0
    row_start = 0
    j = 0
    for i in range(n):
        if i == 0 or y[i] != y[i - 1]:
            if i > 0 and y[i] == y[i - 1] + 1:
                p0 = row_start
                p1 = i
            else:
                p0 = i
                p1 = i
            row_start = i
            j = p0
        elif xs[i] <= xe[i - 1] + 1:
            _union(parent, i, i - 1)
        # The previous row's segments are sorted and disjoint, so those touching segment i
        # form a contiguous block starting at the first one that does not end left of it.
        while j < p1 and xe[j] < xs[i] - 1:
            j += 1
        k = j
        while k < p1 and xs[k] <= xe[i] + 1:
            _union(parent, i, k)
            k += 1

    label = np.full(n, -1, np.int64)
    m = 0
    for i in range(n):
        r = _find(parent, i)
        if label[r] < 0:
            label[r] = m
            m += 1
        label[i] = label[r]

    stats = np.zeros((m, 8), np.int64)
    stats[:, 4] = np.iinfo(np.int64).max
    stats[:, 5] = np.iinfo(np.int64).max
    stats[:, 6] = np.iinfo(np.int64).min
    stats[:, 7] = np.iinfo(np.int64).min
    for i in range(n):
        s = label[i]
        stats[s, 0] += xe[i] - xs[i] + 1
        stats[s, 1] += sum_i[i]
        stats[s, 2] += sum_xi[i]
        stats[s, 3] += y[i] * sum_i[i]
        stats[s, 4] = min(stats[s, 4], xs[i])
        stats[s, 5] = min(stats[s, 5], y[i])
        stats[s, 6] = max(stats[s, 6], xe[i])
        stats[s, 7] = max(stats[s, 7], y[i])
    return stats
