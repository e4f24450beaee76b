"""Compiled kernel of ``envelope.pixel_fraction``: the spot's share of a pixel, summed over
the quadrature nodes without numpy's temporaries (numba, compiled on first use)."""

import math

import numba


@numba.njit(cache=True, nogil=True, fastmath=False)
def _segment(x):
    # integral_0^x sqrt(1 - t^2) dt, x in [-1, 1]
    return 0.5 * (x * math.sqrt(max(1.0 - x * x, 0.0)) + math.asin(x))


@numba.njit(cache=True, nogil=True)
def _quadrant(u, v):
    # fraction of the unit disc with X <= u and Y <= v (envelope._quadrant)
    u = min(max(u, -1.0), 1.0)
    v = min(max(v, -1.0), 1.0)
    c = math.sqrt(max(1.0 - v * v, 0.0))
    m = min(max(u, -c), c)
    chords = v * (m + c) + _segment(m) - _segment(-c)
    if v >= 0.0:
        chords += 2.0 * (_segment(min(u, -c)) - _segment(-1.0))
        chords += 2.0 * (_segment(max(u, c)) - _segment(c))
    return chords / math.pi


@numba.njit(cache=True, nogil=True)
def disc_in_pixel(dx, dy, big, small, nx, ny, nw, gx, gy, out):
    """``out[i] = sum_k nw[k] * (area of the disc of radius big[i] centred at (dx[i] +
    small[i] nx[k] + gx[k], dy[i] + small[i] ny[k] + gy[k]) inside the unit pixel) /
    (pi big[i]^2)``, clipped to [0, 1]."""
    for i in range(dx.size):
        inv = 1.0 / big[i]
        total = 0.0
        for k in range(nx.size):
            cx = dx[i] + small[i] * nx[k] + gx[k]
            cy = dy[i] + small[i] * ny[k] + gy[k]
            x0, x1 = (-0.5 - cx) * inv, (0.5 - cx) * inv
            y0, y1 = (-0.5 - cy) * inv, (0.5 - cy) * inv
            total += nw[k] * (
                _quadrant(x1, y1) - _quadrant(x0, y1) - _quadrant(x1, y0) + _quadrant(x0, y0)
            )
        out[i] = min(max(total, 0.0), 1.0)
