"""Compiled kernels of the image processing cycle (numba, no Python per pixel).

These functions trust their inputs: the public wrappers in ``segments.py`` and ``spots.py``
validate them once. Segment kernels write into a caller-supplied ``(capacity, 5)`` int64
buffer, in the field order of ``SEGMENT_DTYPE``, that holds the worst case (a segment for
every other pixel): its pages are only touched as segments are written, so a sparse frame
costs no more than its segments.
"""

import math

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


@numba.njit(**_JIT)
def _solve5(a, b):
    """Solve the 5x5 system ``a x = b`` in place (Gaussian elimination, partial pivoting);
    False where it is singular."""
    n = 5
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if not abs(a[p, c]) > 1e-300:
            return False
        if p != c:
            for k in range(n):
                a[c, k], a[p, k] = a[p, k], a[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            f = a[r, c] / a[c, c]
            for k in range(c, n):
                a[r, k] -= f * a[c, k]
            b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        s = b[c]
        for k in range(c + 1, n):
            s -= a[c, k] * b[k]
        b[c] = s / a[c, c]
    return True


@numba.njit(**_JIT)
def _pixel_gaussian(u, x0, s, e, de_dx, de_ds):
    """A unit Gaussian of centre ``x0`` and width ``s`` integrated over the pixels centred
    at ``u`` (edges at u +- 1/2), with its derivatives in ``x0`` and ``s``."""
    k = 1.0 / math.sqrt(2.0)
    g = 1.0 / math.sqrt(2.0 * math.pi)
    for i in range(u.size):
        a = (u[i] - 0.5 - x0) / s
        b = (u[i] + 0.5 - x0) / s
        pa = g * math.exp(-0.5 * a * a)
        pb = g * math.exp(-0.5 * b * b)
        e[i] = 0.5 * (math.erf(b * k) - math.erf(a * k))
        de_dx[i] = (pa - pb) / s
        de_ds[i] = (a * pa - b * pb) / s


@numba.njit(**_JIT)
def gaussian_fit(fg, bg, image, cx, cy, width, n_fit, half, max_shift, iterations, out):
    """Least-squares fit of a pixel-integrated Gaussian spot (centre, width, total and a
    constant) to each spot's ``fg - bg`` in the ``(2 half + 1)^2`` pixels about its start
    ``(cx, cy)`` in frame ``image`` (Levenberg-Marquardt). A spot's ``width`` > 0 holds its
    width at that value (the centre, total and constant fitted); 0 fits it too. A pixel is
    left out where it is off the frame, saturated in either exposure, or nearer another
    spot of the same frame. Only the first ``n_fit`` spots are fitted; the others are
    neighbours whose pixels are left out. ``out`` rows: x, y, width, total, constant,
    converged (1) or not (0)."""
    n = cx.size
    h, w = fg.shape[1], fg.shape[2]
    m = 2 * half + 1
    u = np.empty(m)
    v = np.empty(m)
    ex = np.empty(m)
    ey = np.empty(m)
    dxx = np.empty(m)
    dxs = np.empty(m)
    dyy = np.empty(m)
    dys = np.empty(m)
    d = np.empty((m, m))
    use = np.empty((m, m), np.bool_)
    jt = np.empty(5)
    a = np.empty((5, 5))
    a2 = np.empty((5, 5))
    a0 = np.empty((5, 5))
    g = np.empty(5)
    g0 = np.empty(5)
    step = np.empty(5)
    p = np.empty(5)
    q = np.empty(5)
    for s in range(n_fit):
        out[s, :] = np.nan
        out[s, 5] = 0.0
        f = image[s]
        x0 = math.floor(cx[s] + 0.5) - half
        y0 = math.floor(cy[s] + 0.5) - half
        count = 0
        total = 0.0
        for j in range(m):
            for i in range(m):
                x, y = x0 + i, y0 + j
                ok = 0 <= x < w and 0 <= y < h
                if ok:
                    ok = fg[f, y, x] < 255 and bg[f, y, x] < 255
                if ok:
                    r2 = (x - cx[s]) ** 2 + (y - cy[s]) ** 2
                    for o in range(n):
                        if o != s and image[o] == f:
                            if (x - cx[o]) ** 2 + (y - cy[o]) ** 2 < r2:
                                ok = False
                                break
                use[j, i] = ok
                d[j, i] = np.float64(fg[f, y, x]) - np.float64(bg[f, y, x]) if ok else 0.0
                if ok:
                    count += 1
                    total += d[j, i]
        if count < 9 or not total > 0.0:
            continue
        for i in range(m):
            u[i] = x0 + i
            v[i] = y0 + i
        # the start: the given centre, the given width or a pixel, the window's sum, no
        # constant
        fixed = width[s] > 0.0
        p[0], p[1], p[2], p[3], p[4] = cx[s], cy[s], width[s] if fixed else 1.0, total, 0.0
        lam = 1e-3
        chi2 = np.inf
        converged = False
        for _ in range(iterations):
            _pixel_gaussian(u, p[0], p[2], ex, dxx, dxs)
            _pixel_gaussian(v, p[1], p[2], ey, dyy, dys)
            a[:, :] = 0.0
            g[:] = 0.0
            c2 = 0.0
            for j in range(m):
                for i in range(m):
                    if not use[j, i]:
                        continue
                    r = d[j, i] - (p[3] * ey[j] * ex[i] + p[4])
                    c2 += r * r
                    jt[0] = p[3] * ey[j] * dxx[i]
                    jt[1] = p[3] * dyy[j] * ex[i]
                    jt[2] = 0.0 if fixed else p[3] * (dys[j] * ex[i] + ey[j] * dxs[i])
                    jt[3] = ey[j] * ex[i]
                    jt[4] = 1.0
                    for k in range(5):
                        g[k] += jt[k] * r
                        for kk in range(k, 5):
                            a[k, kk] += jt[k] * jt[kk]
            for k in range(5):
                for kk in range(k):
                    a[k, kk] = a[kk, k]
            if fixed:  # the width's row and column: a unit diagonal, a zero step
                a[2, 2] = 1.0
            if c2 > chi2:  # the step made it worse: back to the last point, damp harder
                lam *= 10.0
                if lam > 1e8:
                    break
            else:
                if chi2 < np.inf:  # a step that helped: damp less
                    lam = max(lam * 0.1, 1e-9)
                chi2 = c2
                for k in range(5):
                    q[k] = p[k]
                    g0[k] = g[k]
                    for kk in range(5):
                        a0[k, kk] = a[k, kk]
            for k in range(5):
                for kk in range(5):
                    a2[k, kk] = a0[k, kk]
                a2[k, k] *= 1.0 + lam
                step[k] = g0[k]
            if not _solve5(a2, step):
                break
            for k in range(5):
                p[k] = q[k] + step[k]
            if p[2] < 0.2 and not fixed:
                p[2] = 0.2
            if abs(step[0]) < 1e-6 and abs(step[1]) < 1e-6 and lam <= 1.0:
                converged = True
                break
        if not converged:
            continue
        if (
            abs(p[0] - cx[s]) > max_shift
            or abs(p[1] - cy[s]) > max_shift
            or not p[3] > 0.0
            or not (fixed or 0.2 < p[2] < half)
        ):
            continue
        for k in range(5):
            out[s, k] = p[k]
        out[s, 5] = 1.0


@numba.njit(cache=True, nogil=True)
def png_unfilter(raw, rows, cols):
    """Undo PNG's per-row filters (1 byte per pixel)."""
    out = np.zeros((rows, cols), np.uint8)
    stride = cols + 1
    for y in range(rows):
        ftype = raw[y * stride]
        line = raw[y * stride + 1 : (y + 1) * stride]
        for x in range(cols):
            a = np.int32(out[y, x - 1]) if x > 0 else 0
            b = np.int32(out[y - 1, x]) if y > 0 else 0
            c = np.int32(out[y - 1, x - 1]) if (x > 0 and y > 0) else 0
            v = np.int32(line[x])
            if ftype == 1:
                v += a
            elif ftype == 2:
                v += b
            elif ftype == 3:
                v += (a + b) // 2
            elif ftype == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                v += a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
            elif ftype != 0:
                return out, y + 1  # error marker: row with an unknown filter
            out[y, x] = v & 0xFF
    return out, 0
