"""A fast, seeded normal generator for per-pixel noise (compiled, one core).

xoshiro256** (Blackman and Vigna 2018) gives 64-bit words; normals come from the ziggurat
(Doornik's ZIGNOR, 256 layers: one word on the fast path, exact tails), drawn inside the
exposure kernel so no array of normals is ever stored. Acklam's rational inverse normal CDF
(relative error below 1.2e-9) is kept for inverse-transform uses. The state comes from
numpy's SeedSequence, so a seed (any int or sequence of ints) gives the same stream on
every machine.
"""

import numba
import numpy as np

__all__ = []

_A = np.array(
    [
        -3.969683028665376e01,
        2.209460984245205e02,
        -2.759285104469687e02,
        1.383577518672690e02,
        -3.066479806614716e01,
        2.506628277459239e00,
    ]
)
_B = np.array(
    [
        -5.447609879822406e01,
        1.615858368580409e02,
        -1.556989798598866e02,
        6.680131188771972e01,
        -1.328068155288572e01,
    ]
)
_C = np.array(
    [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e00,
        -2.549732539343734e00,
        4.374664141464968e00,
        2.938163982698783e00,
    ]
)
_D = np.array(
    [7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00]
)
_P_LOW = 0.02425


def seed_state(seed):
    """Four uint64 words of xoshiro256** state from any numpy-style seed."""
    state = np.random.SeedSequence(seed).generate_state(4, np.uint64)
    if not state.any():
        state[0] = np.uint64(1)
    return state


@numba.njit(cache=True, nogil=True, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@numba.njit(cache=True, nogil=True, inline="always")
def xoshiro_step(s0, s1, s2, s3):
    """One xoshiro256** step on a state held in locals: (output, s0, s1, s2, s3).

    Kernels keep the state in local variables (registers) and write it back at the end;
    a state in an array costs twice as much per word.
    """
    result = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    return result, s0, s1, s2, s3


@numba.njit(cache=True, nogil=True, inline="always")
def next_word(s):
    """Advance the xoshiro256** state array ``s`` (4 uint64) and return its output."""
    r, s[0], s[1], s[2], s[3] = xoshiro_step(s[0], s[1], s[2], s[3])
    return r


@numba.njit(cache=True, nogil=True, inline="always")
def next_uniform(s):
    """A uniform double in (0, 1) from the top 53 bits of the next word."""
    return (np.float64(next_word(s) >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, nogil=True, inline="always")
def inverse_normal_cdf(p):
    """Acklam's rational approximation of the standard normal quantile, p in (0, 1)."""
    if p < _P_LOW:
        q = np.sqrt(-2.0 * np.log(p))
        return (((((_C[0] * q + _C[1]) * q + _C[2]) * q + _C[3]) * q + _C[4]) * q + _C[5]) / (
            (((_D[0] * q + _D[1]) * q + _D[2]) * q + _D[3]) * q + 1.0
        )
    if p > 1.0 - _P_LOW:
        q = np.sqrt(-2.0 * np.log(1.0 - p))
        return -(((((_C[0] * q + _C[1]) * q + _C[2]) * q + _C[3]) * q + _C[4]) * q + _C[5]) / (
            (((_D[0] * q + _D[1]) * q + _D[2]) * q + _D[3]) * q + 1.0
        )
    q = p - 0.5
    r = q * q
    return ((((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5]) * q) / (
        ((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1.0
    )


@numba.njit(cache=True, nogil=True)
def fill_normal(state, out):
    """Fill a float array with standard normals from ``state`` (advanced in place)."""
    flat = out.reshape(-1)
    for i in range(flat.size):
        flat[i] = next_normal(state)


def _ziggurat_tables(layers=256, r=3.6541528853610088, v=0.00492867323399):
    """Doornik's ZIGNOR tables (x edges and ratios) for 256 layers."""
    x = np.zeros(layers + 1)
    f = np.exp(-0.5 * r * r)
    x[0] = v / f
    x[1] = r
    for i in range(2, layers):
        x[i] = np.sqrt(-2.0 * np.log(v / x[i - 1] + f))
        f = np.exp(-0.5 * x[i] * x[i])
    x[layers] = 0.0
    return x, x[1:] / x[:-1]


_ZX, _ZR = _ziggurat_tables()
_ZIG_R = 3.6541528853610088


@numba.njit(cache=True, nogil=True, inline="always")
def ziggurat_fast(w):
    """The ziggurat's fast path for word ``w``: (x, accepted). Accepted ~99% of the time."""
    i = np.int64(w & np.uint64(0xFF))
    u = 2.0 * ((np.float64(w >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)) - 1.0
    return u * _ZX[i], abs(u) < _ZR[i]


@numba.njit(cache=True, nogil=True)
def ziggurat_slow(s, w):
    """The ziggurat's slow path for a word the fast path refused: a normal, or NaN to
    draw a new word (state array ``s``)."""
    i = np.int64(w & np.uint64(0xFF))
    u = 2.0 * ((np.float64(w >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)) - 1.0
    if i == 0:  # the base strip's tail beyond R (Marsaglia 1964)
        while True:
            xt = -np.log(next_uniform(s)) / _ZIG_R
            yt = -np.log(next_uniform(s))
            if 2.0 * yt > xt * xt:
                return _ZIG_R + xt if u > 0 else -(_ZIG_R + xt)
    x = u * _ZX[i]
    f0 = np.exp(-0.5 * (_ZX[i] * _ZX[i] - x * x))
    f1 = np.exp(-0.5 * (_ZX[i + 1] * _ZX[i + 1] - x * x))
    if f1 + next_uniform(s) * (f0 - f1) < 1.0:
        return x
    return np.nan


@numba.njit(cache=True, nogil=True)
def next_normal(s):
    """A standard normal by the ziggurat (Doornik 2005, ZIGNOR, 256 layers), state array s."""
    while True:
        w = next_word(s)
        x, ok = ziggurat_fast(w)
        if ok:
            return x
        x = ziggurat_slow(s, w)
        if x == x:
            return x
