"""A fast, seeded normal generator for per-pixel noise (compiled, one core).

xoshiro256** (Blackman and Vigna 2018) gives 64-bit words; each becomes a uniform
u = (w >> 11 + 0.5) 2^-53 in (0, 1), and a standard normal by the inverse normal CDF of
Acklam's rational approximation (relative error below 1.2e-9 over (0, 1), tails included).
About half the cost of numpy's generator for a frame, and drawn inside the exposure kernel
so no array of normals is ever stored. The state comes from numpy's SeedSequence, so a
seed (any int or sequence of ints) gives the same stream on every machine.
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
def next_uniform(s):
    """Advance the state ``s`` (4 uint64) and return a uniform double in (0, 1)."""
    result = _rotl(s[1] * np.uint64(5), 7) * np.uint64(9)
    t = s[1] << np.uint64(17)
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return (np.float64(result >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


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
        flat[i] = inverse_normal_cdf(next_uniform(state))
