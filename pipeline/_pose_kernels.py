"""Compiled per-problem kernels of the inverse perspective (numba).

The public wrappers in ``pose.py`` validate and broadcast; these loop over problems and
candidate roots with scalar arithmetic, so no temporaries of batch size are made.
"""

import numba
import numpy as np

from avgsim.pipeline.p3p import _mirror_one, _newton_one

__all__ = []

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT)
def _frame(p0, p1, p2, E):
    """Columns e1, e2, e3 of the triad of (p1 - p0, (p1 - p0) x (p2 - p0)) into E."""
    a0, a1, a2 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    b0, b1, b2 = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
    na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    e10, e11, e12 = a0 / na, a1 / na, a2 / na
    n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    e30, e31, e32 = n0 / nn, n1 / nn, n2 / nn
    e20 = e31 * e12 - e32 * e11
    e21 = e32 * e10 - e30 * e12
    e22 = e30 * e11 - e31 * e10
    E[0, 0], E[1, 0], E[2, 0] = e10, e11, e12
    E[0, 1], E[1, 1], E[2, 1] = e20, e21, e22
    E[0, 2], E[1, 2], E[2, 2] = e30, e31, e32


@numba.njit(**_JIT)
def _pose_score(u, p, r, Et, face, pk, ak, use_check, P, Es, R_out, t_out):
    """Pose of one root and its root-choice score; returns (tolerance angle, score).

    Eq 20 as printed inverts [r12 r13 r23], which is singular (r23 = r13 - r12). For the
    congruent triangles that eq 16's roots give, the triad of (r12, r12 x r13) built in both
    frames yields the one rotation exactly and orthonormal by construction:
    T = E_sensor E_target^T (``Et`` is the target triad, computed once per problem).

    The score is minus the Spot Tolerance Angle (eqs 24-26) with a check spot, else the
    cosine between the target's face normal and the direction back to the sensor.
    """
    for j in range(3):
        for c in range(3):
            P[j, c] = r[j] * u[j, c]
    _frame(P[0], P[1], P[2], Es)
    for a in range(3):
        for c in range(3):
            R_out[a, c] = Es[a, 0] * Et[c, 0] + Es[a, 1] * Et[c, 1] + Es[a, 2] * Et[c, 2]
    for a in range(3):  # eq 22: R = R_1 - T r_1
        t_out[a] = P[0, a] - (R_out[a, 0] * p[0, 0] + R_out[a, 1] * p[0, 1] + R_out[a, 2] * p[0, 2])
    if use_check:
        q0, q1, q2 = t_out[0], t_out[1], t_out[2]
        for c in range(3):  # eq 24
            q0 += R_out[0, c] * pk[c]
            q1 += R_out[1, c] * pk[c]
            q2 += R_out[2, c] * pk[c]
        az = np.arctan2(q1, q0)  # eq 25, with the reflector's own range
        el = np.arcsin(-q2 / np.sqrt(q0 * q0 + q1 * q1 + q2 * q2))
        d_az = ak[0] - az
        d_az = (d_az + np.pi) % (2.0 * np.pi) - np.pi
        tol = np.sqrt(d_az * d_az + (ak[1] - el) ** 2)  # eq 26
        return tol, -tol
    c0 = (P[0, 0] + P[1, 0] + P[2, 0]) / 3.0
    c1 = (P[0, 1] + P[1, 1] + P[2, 1]) / 3.0
    c2 = (P[0, 2] + P[1, 2] + P[2, 2]) / 3.0
    nc = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    n0 = R_out[0, 0] * face[0] + R_out[0, 1] * face[1] + R_out[0, 2] * face[2]
    n1 = R_out[1, 0] * face[0] + R_out[1, 1] * face[1] + R_out[1, 2] * face[2]
    n2 = R_out[2, 0] * face[0] + R_out[2, 1] * face[1] + R_out[2, 2] * face[2]
    return np.nan, -(n0 * c0 + n1 * c1 + n2 * c2) / nc


@numba.njit(**_JIT)
def candidate_poses(u, p, cand, valid, face, pk, ak, use_check, R_out, t_out, tol, score):
    """Pose (eqs 17-20, 22) and root-choice score of every candidate root (_pose_score)."""
    n, K = valid.shape
    Es = np.empty((3, 3))
    Et = np.empty((3, 3))
    P = np.empty((3, 3))
    for i in range(n):
        _frame(p[i, 0], p[i, 1], p[i, 2], Et)
        for k in range(K):
            if not valid[i, k]:
                score[i, k] = -np.inf
                tol[i, k] = np.nan
                continue
            tol[i, k], score[i, k] = _pose_score(
                u[i],
                p[i],
                cand[i, k],
                Et,
                face,
                pk[i],
                ak[i],
                use_check,
                P,
                Es,
                R_out[i, k],
                t_out[i, k],
            )


@numba.njit(**_JIT)
def geometry(az_el, p, est, ak, pk, min_chord2, min_spread, w, d2, status):
    """Unit directions (eq 13), squared chords and distances, and the status of each problem.

    ``status``: 4 (bad input) for non-finite values or a range estimate <= 0 (``est`` and the
    check arrays may have zero rows when unused), 3 (degenerate) for coincident spots or
    reflectors, or coplanar rays (|det(u1, u2, u3)| / max chord^2 < ``min_spread``), else 0.
    """
    n = az_el.shape[0]
    u = np.empty((n, 3, 3))
    for i in range(n):
        finite = True
        for j in range(3):
            az = az_el[i, j, 0]
            el = az_el[i, j, 1]
            finite &= np.isfinite(az) and np.isfinite(el)
            for c in range(3):
                finite &= np.isfinite(p[i, j, c])
            u[i, j, 0] = np.cos(el) * np.cos(az)
            u[i, j, 1] = np.cos(el) * np.sin(az)
            u[i, j, 2] = -np.sin(el)
        if est.shape[0]:
            finite &= np.isfinite(est[i]) and est[i] > 0.0
        if ak.shape[0]:
            finite &= np.isfinite(ak[i, 0]) and np.isfinite(ak[i, 1])
            finite &= np.isfinite(pk[i, 0]) and np.isfinite(pk[i, 1]) and np.isfinite(pk[i, 2])
        if not finite:
            status[i] = 4
            continue
        wmin = np.inf
        wmax = 0.0
        dmin = np.inf
        for m, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
            s = 0.0
            t = 0.0
            for c in range(3):
                s += (u[i, b, c] - u[i, a, c]) ** 2
                t += (p[i, b, c] - p[i, a, c]) ** 2
            w[i, m] = s
            d2[i, m] = t
            wmin = min(wmin, s)
            wmax = max(wmax, s)
            dmin = min(dmin, t)
        det = (
            u[i, 0, 0] * (u[i, 1, 1] * u[i, 2, 2] - u[i, 1, 2] * u[i, 2, 1])
            - u[i, 0, 1] * (u[i, 1, 0] * u[i, 2, 2] - u[i, 1, 2] * u[i, 2, 0])
            + u[i, 0, 2] * (u[i, 1, 0] * u[i, 2, 1] - u[i, 1, 1] * u[i, 2, 0])
        )
        if wmin < min_chord2 or dmin <= 0.0 or not abs(det) >= min_spread * wmax:
            status[i] = 3
        else:
            status[i] = 0
    return u


@numba.njit(**_JIT)
def quaternion_eq21(R, q):
    """Eq 21 quaternions of rotation matrices by Shepperd's method (JGCD 1, 1978).

    Takes the square root of the largest of 1 + trace, 1 + 2 T11 - trace, ... so that no
    division is by a small number: exact for every rotation, 180 degrees included. The sign
    convention is eq 21's (q1 with the sign of T23 - T32), q4 >= 0.
    """
    for i in range(R.shape[0]):
        t00, t11, t22 = R[i, 0, 0], R[i, 1, 1], R[i, 2, 2]
        tr = t00 + t11 + t22
        d23 = R[i, 1, 2] - R[i, 2, 1]
        d31 = R[i, 2, 0] - R[i, 0, 2]
        d12 = R[i, 0, 1] - R[i, 1, 0]
        s12 = R[i, 0, 1] + R[i, 1, 0]
        s13 = R[i, 0, 2] + R[i, 2, 0]
        s23 = R[i, 1, 2] + R[i, 2, 1]
        big = max(tr, t00, t11, t22)
        if big == tr:
            q4 = 0.5 * np.sqrt(1.0 + tr)
            f = 0.25 / q4
            q1, q2, q3 = d23 * f, d31 * f, d12 * f
        elif big == t00:
            q1 = 0.5 * np.sqrt(1.0 + 2.0 * t00 - tr)
            f = 0.25 / q1
            q2, q3, q4 = s12 * f, s13 * f, d23 * f
        elif big == t11:
            q2 = 0.5 * np.sqrt(1.0 + 2.0 * t11 - tr)
            f = 0.25 / q2
            q1, q3, q4 = s12 * f, s23 * f, d31 * f
        else:
            q3 = 0.5 * np.sqrt(1.0 + 2.0 * t22 - tr)
            f = 0.25 / q3
            q1, q2, q4 = s13 * f, s23 * f, d12 * f
        if q4 < 0.0:
            q1, q2, q3, q4 = -q1, -q2, -q3, -q4
        norm = np.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4)
        q[i, 0], q[i, 1], q[i, 2], q[i, 3] = q1 / norm, q2 / norm, q3 / norm, q4 / norm


@numba.njit(**_JIT)
def newton_candidates(
    u,
    p,
    w,
    d2,
    seed,
    face,
    pk,
    ak,
    use_check,
    max_iter,
    rtol,
    cand,
    valid,
    iters,
    R_best,
    t_best,
    tol_best,
    best,
    n_roots,
    facing,
):
    """The flight Newton path for a batch, in one pass (method="newton").

    Per problem: Newton from ``seed``, restarted from the seed moved by half the target's
    size along each range axis if it cycles; a second Newton from the first root's mirrored
    depths; the pose and score of each distinct converged root (_pose_score); the best one.
    Outputs: ``cand`` (n, 2, 3), ``valid`` (n, 2), ``iters`` (n, 2), and for the chosen root
    ``R_best``, ``t_best``, ``tol_best``, ``best`` (0 or 1), with ``n_roots`` and ``facing``
    (roots with a positive facing score).
    """
    Es = np.empty((3, 3))
    Et = np.empty((3, 3))
    P = np.empty((3, 3))
    R_k = np.empty((2, 3, 3))
    t_k = np.empty((2, 3))
    m = np.empty(3)
    for i in range(u.shape[0]):
        w12, w13, w23 = w[i, 0], w[i, 1], w[i, 2]
        e12, e13, e23 = d2[i, 0], d2[i, 1], d2[i, 2]
        r1, r2, r3, k = _newton_one(
            w12, w13, w23, e12, e13, e23, seed[i, 0], seed[i, 1], seed[i, 2], max_iter, rtol
        )
        spent = k
        ok = k < max_iter and r1 > 0 and r2 > 0 and r3 > 0
        if not ok:  # cycling at the branch point: restart from nearby seeds
            half = 0.5 * np.sqrt(max(e12, e13, e23))
            for axis in range(3):
                for sign in (1.0, -1.0):
                    if ok:
                        break
                    s0, s1, s2 = seed[i, 0], seed[i, 1], seed[i, 2]
                    if axis == 0:
                        s0 += sign * half
                    elif axis == 1:
                        s1 += sign * half
                    else:
                        s2 += sign * half
                    r1, r2, r3, k = _newton_one(
                        w12, w13, w23, e12, e13, e23, s0, s1, s2, max_iter, rtol
                    )
                    spent += k
                    ok = k < max_iter and r1 > 0 and r2 > 0 and r3 > 0
        cand[i, 0, 0], cand[i, 0, 1], cand[i, 0, 2] = r1, r2, r3
        valid[i, 0] = ok
        iters[i, 0] = spent if ok else max_iter
        _mirror_one(u[i], cand[i, 0], m)
        q1, q2, q3, k = _newton_one(w12, w13, w23, e12, e13, e23, m[0], m[1], m[2], max_iter, rtol)
        ok_b = k < max_iter and q1 > 0 and q2 > 0 and q3 > 0
        if (
            ok_b
            and ok
            and (
                abs(q1 - r1) <= 1e-9 * r1
                and abs(q2 - r2) <= 1e-9 * r2
                and abs(q3 - r3) <= 1e-9 * r3
            )
        ):
            ok_b = False  # the same root twice
        cand[i, 1, 0], cand[i, 1, 1], cand[i, 1, 2] = q1, q2, q3
        valid[i, 1] = ok_b
        iters[i, 1] = k
        _frame(p[i, 0], p[i, 1], p[i, 2], Et)
        best_score = -np.inf
        best[i] = 0
        n_roots[i] = 0
        facing[i] = 0
        tol_best[i] = np.nan
        for c in range(2):
            if not valid[i, c]:
                continue
            tol, score = _pose_score(
                u[i], p[i], cand[i, c], Et, face, pk[i], ak[i], use_check, P, Es, R_k[c], t_k[c]
            )
            n_roots[i] += 1
            facing[i] += score > 0
            if score > best_score:
                best_score = score
                best[i] = c
                tol_best[i] = tol
        if n_roots[i] > 0:
            R_best[i] = R_k[best[i]]
            t_best[i] = t_k[best[i]]
        else:
            R_best[i] = np.nan
            t_best[i] = np.nan


@numba.njit(**_JIT)
def _segment(r, h):
    """Area and first moment (about the centre, along h) of a disc's segment beyond h."""
    q = max(r * r - h * h, 0.0)
    return r * r * np.arccos(h / r) - h * np.sqrt(q), (2.0 / 3.0) * q * np.sqrt(q)


@numba.njit(**_JIT)
def fan_offset_one(v0, radius, eps):
    """``pose.fan_offset`` of one cube (its formulas are documented there)."""
    r1, r2 = radius, radius / (1.0 + eps)
    c = 2.0 * v0 / (1.0 + eps)
    if c + r2 <= r1:
        return c
    if c <= 0.0 or c >= r1 + r2:
        return v0
    h1 = min(max((c * c + r1 * r1 - r2 * r2) / (2.0 * c), -r1), r1)
    h2 = min(max(c - h1, -r2), r2)
    a1, m1 = _segment(r1, h1)
    a2, m2 = _segment(r2, h2)
    return (m1 + a2 * c - m2) / max(a1 + a2, 1e-300)


@numba.njit(**_JIT)
def apparent_depths(p, sensor_in_target, depth, n, radius, out):
    """Each cube's move along +X (``pose.apparent_points``): Eckhardt's, with the
    near-field fan where ``radius`` > 0."""
    for k in range(p.shape[0]):
        u0 = sensor_in_target[0] - p[k, 0]
        u1 = sensor_in_target[1] - p[k, 1]
        u2 = sensor_in_target[2] - p[k, 2]
        dist = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        cos_t = min(max(-u0 / dist, -1.0), 1.0)
        sin_t = np.sqrt(max(1.0 - cos_t * cos_t, 0.0))
        sin_r = sin_t / n
        cos_r = np.sqrt(1.0 - sin_r * sin_r)
        lateral = depth * sin_r / cos_r
        if radius > 0.0:
            eps = 2.0 * depth * cos_t / (n * cos_r * cos_r * cos_r * dist)
            if sin_t > 1e-9:
                out[k] = fan_offset_one(lateral, radius, eps) * cos_t / sin_t
            else:
                out[k] = 2.0 * depth / (n * (1.0 + eps))
        else:
            out[k] = lateral * cos_t / sin_t if sin_t > 1e-9 else depth / n
