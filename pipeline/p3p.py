"""The three-reflector range problem (seed 002 eq 16; seed 000): three solvers, batched.

Given unit sensor-frame directions ``u_i`` to three reflectors and the distances ``d_ij``
between them, find the ranges ``R_i > 0`` with (law of cosines, eq 16)

    d_ij^2 = R_i^2 + R_j^2 - 2 R_i R_j cos(theta_ij).

Everything here works in chord form: with ``w_ij = |u_i - u_j|^2 = 2 - 2 cos(theta_ij)``,
``d_ij^2 = (R_i - R_j)^2 + R_i R_j w_ij``, which keeps full precision when the reflectors
subtend milliradians at hundreds of metres (``1 - cos`` would lose ten digits).

Three solvers, on arrays that broadcast over leading dimensions (compiled per problem):

- :func:`ranges_newton`: Newton-Raphson on eq 16, the flight method (seed 002).
- :func:`ranges_fixed_point`: seed 000's alternate method.
- :func:`ranges_closed_form`: every real root, from one quartic (Ferrari's formula),
  polished by Newton steps.

Pairs are always in the order of eqs 14-16: (1, 2), (1, 3), (2, 3).
"""

import numba
import numpy as np

__all__ = [
    "PAIRS",
    "chords",
    "mirror_seed",
    "ranges_closed_form",
    "ranges_fixed_point",
    "ranges_newton",
    "seed_midpoint",
]

PAIRS = ((0, 1), (0, 2), (1, 2))
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


def chords(u):
    """Squared chords ``w_ij = |u_i - u_j|^2`` of unit directions, PAIRS order.

    Parameters
    ----------
    u : (..., 3, 3) ndarray
        Unit directions, one per row (sensor frame).

    Returns
    -------
    w : (..., 3) ndarray
        ``w_12, w_13, w_23``, dimensionless (``2 - 2 cos(theta_ij)``).
    """
    return np.stack([np.sum((u[..., j, :] - u[..., i, :]) ** 2, axis=-1) for i, j in PAIRS], -1)


# ---------------------------------------------------------------------------------------------
# Scalar kernels


@numba.njit(**_JIT)
def _residual(R1, R2, R3, w12, w13, w23, e12, e13, e23):
    return (
        (R1 - R2) ** 2 + R1 * R2 * w12 - e12,
        (R1 - R3) ** 2 + R1 * R3 * w13 - e13,
        (R2 - R3) ** 2 + R2 * R3 * w23 - e23,
    )


@numba.njit(**_JIT)
def _step(R1, R2, R3, w12, w13, w23, e12, e13, e23):
    """Newton step on eq 16; J = [[a11, a12, 0], [a21, 0, a23], [0, a32, a33]] by Cramer."""
    F1, F2, F3 = _residual(R1, R2, R3, w12, w13, w23, e12, e13, e23)
    a11 = 2.0 * (R1 - R2) + R2 * w12
    a12 = -2.0 * (R1 - R2) + R1 * w12
    a21 = 2.0 * (R1 - R3) + R3 * w13
    a23 = -2.0 * (R1 - R3) + R1 * w13
    a32 = 2.0 * (R2 - R3) + R3 * w23
    a33 = -2.0 * (R2 - R3) + R2 * w23
    inv = 1.0 / (-a11 * a23 * a32 - a12 * a21 * a33)
    s1 = (-F1 * a23 * a32 - a12 * F2 * a33 + a12 * a23 * F3) * inv
    s2 = (a11 * F2 * a33 - a11 * a23 * F3 - F1 * a21 * a33) * inv
    s3 = (-a11 * F2 * a32 - a12 * a21 * F3 + F1 * a21 * a32) * inv
    return R1 - s1, R2 - s2, R3 - s3, s1, s2, s3


@numba.njit(**_JIT)
def _newton_one(w12, w13, w23, e12, e13, e23, R1, R2, R3, max_iter, rtol):
    for k in range(max_iter):
        R1, R2, R3, s1, s2, s3 = _step(R1, R2, R3, w12, w13, w23, e12, e13, e23)
        if not (np.isfinite(R1) and np.isfinite(R2) and np.isfinite(R3)):
            return R1, R2, R3, max_iter
        if abs(s1) <= rtol * abs(R1) and abs(s2) <= rtol * abs(R2) and abs(s3) <= rtol * abs(R3):
            return R1, R2, R3, k + 1
    return R1, R2, R3, max_iter


@numba.njit(**_JIT)
def _mirror_one(u, R, out):
    """Depths of a root reflected about their mean along the mean ray (see mirror_seed)."""
    a0 = u[0, 0] + u[1, 0] + u[2, 0]
    a1 = u[0, 1] + u[1, 1] + u[2, 1]
    a2 = u[0, 2] + u[1, 2] + u[2, 2]
    na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    c0 = (u[0, 0] * a0 + u[0, 1] * a1 + u[0, 2] * a2) / na
    c1 = (u[1, 0] * a0 + u[1, 1] * a1 + u[1, 2] * a2) / na
    c2 = (u[2, 0] * a0 + u[2, 1] * a1 + u[2, 2] * a2) / na
    mean = (R[0] * c0 + R[1] * c1 + R[2] * c2) / 3.0
    out[0] = (2.0 * mean - R[0] * c0) / c0
    out[1] = (2.0 * mean - R[1] * c1) / c1
    out[2] = (2.0 * mean - R[2] * c2) / c2


@numba.njit(**_JIT)
def _mirror_batch(u, R, out):
    for i in range(u.shape[0]):
        _mirror_one(u[i], R[i], out[i])


@numba.njit(**_JIT)
def _newton_batch(w, d2, seed, max_iter, rtol, R, iterations):
    for n in range(w.shape[0]):
        r1, r2, r3, k = _newton_one(
            w[n, 0],
            w[n, 1],
            w[n, 2],
            d2[n, 0],
            d2[n, 1],
            d2[n, 2],
            seed[n, 0],
            seed[n, 1],
            seed[n, 2],
            max_iter,
            rtol,
        )
        R[n, 0] = r1
        R[n, 1] = r2
        R[n, 2] = r3
        iterations[n] = k


@numba.njit(**_JIT)
def _fixed_point_batch(theta, d, max_iter, rtol, R, iterations, clamped):
    for n in range(theta.shape[0]):
        t12, t13, t23 = theta[n, 0], theta[n, 1], theta[n, 2]
        d12, d13, d23 = d[n, 0], d[n, 1], d[n, 2]
        swap = t12 < t13
        if swap:  # exchange reflectors 2 and 3: pairs (12, 13, 23) -> (13, 12, 23)
            t12, t13 = t13, t12
            d12, d13 = d13, d12
        c12, s12 = np.cos(t12), np.sin(t12)
        c13, s13 = np.cos(t13), np.sin(t13)
        c23, s23 = np.cos(t23), np.sin(t23)
        r1 = 0.5 * d23 / np.tan(0.5 * t23)
        r2 = r3 = r1
        k_done = max_iter
        bad = False
        for k in range(max_iter):
            a = d12 * d12 - (r1 * s12) ** 2
            r2 = r1 * c12 + np.sqrt(max(a, 0.0))
            b = d23 * d23 - (r2 * s23) ** 2
            r3 = r2 * c23 + np.sqrt(max(b, 0.0))
            c = d13 * d13 - (r3 * s13) ** 2
            new = r3 * c13 - np.sqrt(max(c, 0.0))
            bad = a < 0.0 or b < 0.0 or c < 0.0
            change = abs(new - r1)
            r1 = new
            if not np.isfinite(r1):
                break
            if not bad and change <= rtol * abs(r1):
                k_done = k + 1
                break
        R[n, 0] = r1
        R[n, 1] = r3 if swap else r2
        R[n, 2] = r2 if swap else r3
        iterations[n] = k_done
        clamped[n] = bad


@numba.njit(**_JIT)
def _cubic_largest_root(b, c, d):
    """Largest real root of x^3 + b x^2 + c x + d."""
    p = c - b * b / 3.0
    q = 2.0 * b**3 / 27.0 - b * c / 3.0 + d
    disc = (q / 2.0) ** 2 + (p / 3.0) ** 3
    if disc < 0.0:
        r = np.sqrt(-p / 3.0)
        arg = min(max(-q / (2.0 * r**3), -1.0), 1.0)
        t = 2.0 * r * np.cos(np.arccos(arg) / 3.0)
    else:
        sq = np.sqrt(disc)
        t = np.cbrt(-q / 2.0 + sq) + np.cbrt(-q / 2.0 - sq)
    return t - b / 3.0


@numba.njit(**_JIT)
def _quartic_roots(A4, A3, A2, A1, A0, out):
    """Ferrari: the four complex roots of A4 x^4 + ... + A0 into ``out``."""
    a, b, c, d = A3 / A4, A2 / A4, A1 / A4, A0 / A4
    p = b - 3.0 * a * a / 8.0
    q = c - a * b / 2.0 + a**3 / 8.0
    r = d - a * c / 4.0 + a * a * b / 16.0 - 3.0 * a**4 / 256.0
    shift = -a / 4.0
    # Resolvent cubic m^3 + p m^2 + (p^2/4 - r) m - q^2/8 = 0; its largest root is >= 0.
    m = max(_cubic_largest_root(p, p * p / 4.0 - r, -q * q / 8.0), 0.0)
    if m > 0.0:
        s = np.sqrt(2.0 * m)
        half = q / (2.0 * s)
        k = 0
        for sign in (1.0, -1.0):
            bb = -sign * s
            cc = p / 2.0 + m + sign * half
            disc = np.sqrt(complex(bb * bb - 4.0 * cc))
            out[k] = (-bb + disc) / 2.0 + shift
            out[k + 1] = (-bb - disc) / 2.0 + shift
            k += 2
    else:  # biquadratic: y^4 + p y^2 + r
        z = np.sqrt(complex(p * p - 4.0 * r))
        y1 = np.sqrt((-p + z) / 2.0)
        y2 = np.sqrt((-p - z) / 2.0)
        out[0] = y1 + shift
        out[1] = -y1 + shift
        out[2] = y2 + shift
        out[3] = -y2 + shift


@numba.njit(**_JIT)
def _closed_form_batch(w, d2, polish, imag_tol, R, valid):
    roots = np.empty(4, np.complex128)
    for n in range(w.shape[0]):
        w12, w13, w23 = w[n, 0], w[n, 1], w[n, 2]
        s2 = max(w12, w13, w23)
        s = np.sqrt(s2)
        W12, W13, W23 = w12 / s2, w13 / s2, w23 / s2
        dmax = max(d2[n, 0], d2[n, 1], d2[n, 2])
        e12, e13, e23 = d2[n, 0] / dmax, d2[n, 1] / dmax, d2[n, 2] / dmax
        # With R2 = (1 + sX) R1, R3 = (1 + sY) R1, eq 16 becomes P(X) = Q(X) = 0 with
        #   P = e13 X^2 + B X + C,  Q = e13 X^2 + E X + F,
        #   B = b1,  C = c2 Y^2 + c1 Y + c0,  E = f1 Y + f0,  F = g2 Y^2 + g1 Y + g0.
        b1 = s * e13 * W12
        c2, c1, c0 = -e12, -s * e12 * W13, e13 * W12 - e12 * W13
        f1, f0 = e13 * (-2.0 + s2 * W23), s * e13 * W23
        g2, g1, g0 = e13 - e23, s * (e13 * W23 - e23 * W13), e13 * W23 - e23 * W13
        # Resultant in X / e13:  e13 (F - C)^2 - (E - B)(B F - C E)
        h2, h1, h0 = g2 - c2, g1 - c1, g0 - c0  # F - C
        k1, k0 = f1, f0 - b1  # E - B
        # B F - C E = b1 (g2 Y^2 + g1 Y + g0) - (c2 Y^2 + c1 Y + c0)(f1 Y + f0)
        m3 = -c2 * f1
        m2 = b1 * g2 - c2 * f0 - c1 * f1
        m1 = b1 * g1 - c1 * f0 - c0 * f1
        m0 = b1 * g0 - c0 * f0
        A4 = e13 * h2 * h2 - k1 * m3
        A3 = e13 * 2.0 * h2 * h1 - (k1 * m2 + k0 * m3)
        A2 = e13 * (h1 * h1 + 2.0 * h2 * h0) - (k1 * m1 + k0 * m2)
        A1 = e13 * 2.0 * h1 * h0 - (k1 * m0 + k0 * m1)
        A0 = e13 * h0 * h0 - k0 * m0
        _quartic_roots(A4, A3, A2, A1, A0, roots)
        for i in range(4):
            Y = roots[i].real
            ok = abs(roots[i].imag) <= imag_tol * max(1.0, abs(Y))
            X = -(h2 * Y * Y + h1 * Y + h0) / (k1 * Y + k0)  # P - Q = 0 is linear in X
            x = 1.0 + s * X
            y = 1.0 + s * Y
            r1 = np.sqrt(d2[n, 1] / ((1.0 - y) ** 2 + y * w13))
            r2, r3 = x * r1, y * r1
            for _ in range(polish):
                r1, r2, r3, _s1, _s2, _s3 = _step(
                    r1, r2, r3, w12, w13, w23, d2[n, 0], d2[n, 1], d2[n, 2]
                )
            F1, F2, F3 = _residual(r1, r2, r3, w12, w13, w23, d2[n, 0], d2[n, 1], d2[n, 2])
            res = max(abs(F1), abs(F2), abs(F3)) / (d2[n, 0] + d2[n, 1] + d2[n, 2])
            ok = ok and r1 > 0.0 and r2 > 0.0 and r3 > 0.0 and res < 1e-9
            for j in range(i):  # a double root comes out twice: keep one copy
                if valid[n, j] and (
                    abs(r1 - R[n, j, 0]) <= 1e-9 * r1
                    and abs(r2 - R[n, j, 1]) <= 1e-9 * r2
                    and abs(r3 - R[n, j, 2]) <= 1e-9 * r3
                ):
                    ok = False
            valid[n, i] = ok
            R[n, i, 0] = r1 if ok else np.nan
            R[n, i, 1] = r2 if ok else np.nan
            R[n, i, 2] = r3 if ok else np.nan


# ---------------------------------------------------------------------------------------------
# Public, broadcasting wrappers


def _flat(*arrays, last=3):
    shape = np.broadcast_shapes(*(np.shape(a)[:-1] for a in arrays))
    flat = [
        np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), shape + (last,))).reshape(
            -1, last
        )
        for a in arrays
    ]
    return shape, flat


def ranges_newton(w, d2, seed, *, max_iter=30, rtol=1e-8, restarts=True):
    """Newton-Raphson on eq 16 from a seed (seed 002's flight method).

    From equal ranges, Newton starts at the branch point between the two far-field roots;
    for about one problem in 10^4 (small tilts, ~10 m) it cycles there. With ``restarts``,
    such a problem is started again from the seed moved by half the target's size along
    each range axis in turn, and the first start that converges is kept.

    Parameters
    ----------
    w : (..., 3) array_like
        Squared chords of the unit directions (:func:`chords`).
    d2 : (..., 3) array_like
        Squared reflector distances ``d_ij^2``, metres^2.
    seed : (..., 3) array_like
        Initial ranges, metres.
    max_iter : int
        Iteration limit of each start.
    rtol : float
        Converged once a step is below ``rtol`` times its range; convergence being
        quadratic, the error left after that step is of order ``rtol^2`` (1e-16).
    restarts : bool
        Start a problem that did not converge again from moved seeds (above).

    Returns
    -------
    R : (..., 3) ndarray
        Ranges, metres.
    iterations : (...) int ndarray
        Steps until convergence, over every start (``max_iter`` when it did not converge).
    converged : (...) bool ndarray
        Converged to a finite root with all three ranges positive.
    """
    shape, (w, d2, seed) = _flat(w, d2, seed)
    R = np.empty_like(w)
    iterations = np.empty(w.shape[0], np.int64)
    _newton_batch(w, d2, seed, int(max_iter), float(rtol), R, iterations)
    converged = (iterations < max_iter) & np.all(R > 0, axis=-1)
    if restarts and not converged.all():
        retry = np.flatnonzero(~converged)
        half_size = 0.5 * np.sqrt(np.max(d2[retry], axis=-1))
        spent = iterations[retry].copy()
        for axis in range(3):
            for sign in (1.0, -1.0):
                if retry.size == 0:
                    break
                start = seed[retry].copy()
                start[:, axis] += sign * half_size
                Rr = np.empty_like(start)
                it = np.empty(retry.size, np.int64)
                _newton_batch(w[retry], d2[retry], start, int(max_iter), float(rtol), Rr, it)
                ok = (it < max_iter) & np.all(Rr > 0, axis=-1)
                spent += it
                R[retry[ok]] = Rr[ok]
                iterations[retry[ok]] = spent[ok]
                converged[retry[ok]] = True
                retry, half_size, spent = retry[~ok], half_size[~ok], spent[~ok]
        iterations[retry] = max_iter
    return R.reshape(shape + (3,)), iterations.reshape(shape), converged.reshape(shape)


def mirror_seed(u, R):
    """Seed for the other root of a pair: the depths reflected about their mean.

    Far from the camera the two positive solutions of eq 16 are mirror images of each
    other in the plane perpendicular to the line of sight (the Necker reversal of the
    target). Starting Newton from the reflected depths of one root finds the other.

    Parameters
    ----------
    u : (..., 3, 3) array_like
        Unit directions to the three reflectors, one per row (sensor frame).
    R : (..., 3) array_like
        One solution, ranges in metres.

    Returns
    -------
    seed : (..., 3) ndarray
        Ranges to start the other root from, metres.
    """
    shape = np.broadcast_shapes(np.shape(u)[:-2], np.shape(R)[:-1])
    u = np.ascontiguousarray(np.broadcast_to(u, shape + (3, 3)), np.float64).reshape(-1, 3, 3)
    R = np.ascontiguousarray(np.broadcast_to(R, shape + (3,)), np.float64).reshape(-1, 3)
    out = np.empty_like(R)
    _mirror_batch(u, R, out)
    return out.reshape(shape + (3,))


def seed_midpoint(u, d, post_height):
    """Seed 000's mid-point approximation for a post target (reflector 1 on the post).

    The image of the post's base, the mid-point of reflectors 2 and 3, is taken to be the
    mid-point of their images. That makes reflectors 2 and 3 equally deep along the bisector
    of their rays, fixing ``R_2 / R_3``; their distance ``d_23`` fixes the scale; and ``R_1``
    is eq 16's root for pair (1, 2) nearer the base's range minus the post height.

    Parameters
    ----------
    u : (..., 3, 3) ndarray
        Unit directions to reflectors 1 (post), 2 and 3, one per row (sensor frame).
    d : (..., 3) ndarray
        Reflector distances ``d_12, d_13, d_23``, metres.
    post_height : (...) array_like
        Distance of reflector 1 from the mid-point of 2 and 3, metres.

    Returns
    -------
    seed : (..., 3) ndarray
        Approximate ranges, metres.
    """
    u1, u2, u3 = u[..., 0, :], u[..., 1, :], u[..., 2, :]
    axis = u2 + u3
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    k2 = 1.0 / np.sum(u2 * axis, -1)
    k3 = 1.0 / np.sum(u3 * axis, -1)
    scale = d[..., 2] / np.linalg.norm(k2[..., None] * u2 - k3[..., None] * u3, axis=-1)
    R2, R3 = scale * k2, scale * k3
    base = 0.5 * np.linalg.norm(R2[..., None] * u2 + R3[..., None] * u3, axis=-1)
    c12 = np.sum(u1 * u2, -1)
    root = np.sqrt(np.maximum(d[..., 0] ** 2 - R2**2 * (1.0 - c12**2), 0.0))
    lo, hi = R2 * c12 - root, R2 * c12 + root
    want = base - np.asarray(post_height, np.float64)
    R1 = np.where(np.abs(lo - want) < np.abs(hi - want), lo, hi)
    return np.stack([R1, R2, R3], axis=-1)


def ranges_fixed_point(w, d, *, max_iter=200, rtol=1e-13):
    """Seed 000's alternate (fixed-point) solution.

    Iterates, from ``R_1 = (d_23 / 2) cot(theta_23 / 2)``,

        R_2 = R_1 cos(theta_12) + sqrt(d_12^2 - R_1^2 sin^2(theta_12))
        R_3 = R_2 cos(theta_23) + sqrt(d_23^2 - R_2^2 sin^2(theta_23))
        R_1 = R_3 cos(theta_13) - sqrt(d_13^2 - R_3^2 sin^2(theta_13))

    exchanging reflectors 2 and 3 when ``theta_12 < theta_13`` (seed 000, "Alternate Solution
    Method"; written there for the isosceles D, D, L target, used here with the three
    distances of any target). A negative square-root argument (the seed's right triangles
    do not exist) is clamped to zero, and the problem is reported as not converged unless
    the iteration recovers. See docs/inverse-perspective.md for where it converges.

    Parameters
    ----------
    w : (..., 3) array_like
        Squared chords (:func:`chords`).
    d : (..., 3) array_like
        Reflector distances ``d_12, d_13, d_23``, metres.
    max_iter : int
        Iteration limit.
    rtol : float
        Converged once ``R_1`` changes by at most ``rtol`` times itself in one iteration.

    Returns
    -------
    R : (..., 3) ndarray
        Ranges, metres.
    iterations : (...) int ndarray
        Iterations until convergence (``max_iter`` when it did not converge).
    converged : (...) bool ndarray
        Converged, with no square-root argument clamped and all three ranges positive.
    """
    shape, (w, d) = _flat(w, d)
    theta = 2.0 * np.arcsin(np.clip(0.5 * np.sqrt(w), 0.0, 1.0))
    R = np.empty_like(w)
    iterations = np.empty(w.shape[0], np.int64)
    clamped = np.empty(w.shape[0], np.bool_)
    _fixed_point_batch(theta, d, int(max_iter), float(rtol), R, iterations, clamped)
    converged = (iterations < max_iter) & ~clamped & np.all(R > 0, axis=-1)
    return R.reshape(shape + (3,)), iterations.reshape(shape), converged.reshape(shape)


def ranges_closed_form(w, d2, *, polish=2, imag_tol=1e-6):
    """Every real solution of eq 16 with positive ranges, from one quartic.

    With ``R_2 = (1 + s X) R_1`` and ``R_3 = (1 + s Y) R_1``, where ``s^2 = max w_ij`` is the
    target's angular size, eq 16 in chord form becomes two conics in (X, Y) with O(1)
    coefficients, free of cancellation at any range (``W = w / s^2``):

        d13^2 [X^2 + W12 (1 + sX)]               = d12^2 [Y^2 + W13 (1 + sY)]
        d13^2 [(X - Y)^2 + W23 (1 + sX)(1 + sY)] = d23^2 [Y^2 + W13 (1 + sY)]

    Their resultant in X is a quartic in Y, solved by Ferrari's formula; X follows linearly
    from the difference of the conics, ``R_1`` from pair (1, 3), and each real root is
    polished by ``polish`` Newton steps. This is Grunert's reduction (Haralick et al.,
    IJCV 13, 1994) written about ``R_1 = R_2 = R_3``: in its usual cosine form the quartic's
    roots crowd within 1e-5 of 1 at a hundred metres and lose every digit.

    Parameters
    ----------
    w : (..., 3) array_like
        Squared chords (:func:`chords`).
    d2 : (..., 3) array_like
        Squared reflector distances ``d_ij^2``, metres^2.
    polish : int
        Newton steps on eq 16 applied to each root.
    imag_tol : float
        A quartic root counts as real when its imaginary part is at most ``imag_tol``
        times ``max(1, |real part|)`` (the root is dimensionless).

    Returns
    -------
    R : (..., 4, 3) ndarray
        Candidate ranges, metres; NaN rows for complex or unphysical roots.
    valid : (..., 4) bool ndarray
        Real roots with positive ranges that satisfy eq 16 after polishing.
    """
    shape, (w, d2) = _flat(w, d2)
    R = np.empty((w.shape[0], 4, 3))
    valid = np.zeros((w.shape[0], 4), np.bool_)
    _closed_form_batch(w, d2, int(polish), float(imag_tol), R, valid)
    return R.reshape(shape + (4, 3)), valid.reshape(shape + (4,))
