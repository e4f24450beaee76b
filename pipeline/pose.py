"""Inverse perspective (seed 002, eqs 13-26): target pose from three reflector spots, and more.

:func:`inverse_perspective` is the flight algorithm: the azimuth and elevation of three
spots (eq 13), the law-of-cosines ranges (eqs 14-16, solved by one of three methods), the
target-to-sensor rotation (eqs 17-20, fitted orthonormally), its quaternion (eq 21), the
target origin vector (eq 22), range, azimuth and elevation (eq 23) and the Spot Tolerance
Angle of a fourth, unused reflector (eqs 24-26). :func:`refine_pose` goes beyond the flight
method with a least-squares fit over every visible reflector, and :func:`pose_crlb` gives
the Cramer-Rao bound any solver is held to. Deviations from the printed equations are
listed in docs/inverse-perspective.md.
"""

import enum
from dataclasses import dataclass

import numpy as np

from avgsim.pipeline.attitude import euler_pyr_from_matrix, quaternion_from_matrix
from avgsim.pipeline.azel import azel_from_v_sensor, v_sensor_from_azel

__all__ = [
    "METHODS",
    "SEEDS",
    "PoseCRLB",
    "PoseSolution",
    "PoseStatus",
    "RefinedPose",
    "apparent_points",
    "fan_offset",
    "inverse_perspective",
    "pose_crlb",
    "predict_azel",
    "refine_pose",
    "spot_tolerance_angle",
]

METHODS = ("newton", "fixed_point", "closed_form")
SEEDS = ("range", "midpoint")
MIN_CHORD2 = 1e-24  # spots closer than 1e-12 rad are one spot to double precision
MIN_SPREAD = 1e-10  # |det(u1, u2, u3)| / max chord^2 below this: the three rays are coplanar


class PoseStatus(enum.IntEnum):
    """Per-problem outcome of a pose solution (never an exception inside a batch).

    Parameters
    ----------
    *values : int
        The code to look up: ``PoseStatus(0)`` is ``PoseStatus.OK`` (an IntEnum).
    """

    OK = 0
    NOT_CONVERGED = 1  # the iteration did not converge to a positive root
    NO_SOLUTION = 2  # no real root with positive ranges
    DEGENERATE = 3  # coincident spots or three coplanar rays (collinear image points)
    BAD_INPUT = 4  # NaN or infinite angles or positions, range estimate <= 0
    AMBIGUOUS = 5  # more than one root passes the root-choice rule equally well


@dataclass(frozen=True)
class PoseSolution:
    """Target pose in the sensor frame, one per problem (arrays over the batch shape).

    Parameters
    ----------
    R_sensor_target, t_sensor : (..., 3, 3) and (..., 3) ndarray
        The pose (docs/conventions.md): target-to-sensor rotation (seed 002's T); sensor-frame
        vector to the target origin, metres (eq 22).
    quaternion : (..., 4) ndarray
        Eq 21 quaternion ``(q1, q2, q3, q4)`` (avgsim.pipeline.attitude).
    range, azimuth, elevation : (...) ndarray
        Eq 23: range to the target origin, metres; its azimuth and elevation, radians,
        sensor frame.
    pitch, yaw, roll : (...) ndarray
        Classic Euler pitch-yaw-roll, radians.
    tolerance_angle : (...) ndarray
        Spot Tolerance Angle of the check reflector (eq 26), radians; NaN without one.
    converged : (...) bool ndarray
        The solver converged for the chosen root.
    iterations : (...) int ndarray
        Iterations of the solver for the chosen root (0 for the closed form).
    fallback : (...) bool ndarray
        The closed-form roots were added to Newton's (see ``inverse_perspective``).
    n_roots : (...) int ndarray
        Distinct positive roots the method produced.
    status : (...) int ndarray
        :class:`PoseStatus` values; outputs are NaN where the status is not OK or AMBIGUOUS.
    """

    R_sensor_target: np.ndarray
    t_sensor: np.ndarray
    quaternion: np.ndarray
    range: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    roll: np.ndarray
    tolerance_angle: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    fallback: np.ndarray
    n_roots: np.ndarray
    status: np.ndarray


def _as_array(func, name, value, tail):
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape[arr.ndim - len(tail) :] != tail or arr.ndim < len(tail):
        want = "(..., " + ", ".join(str(t) for t in tail) + ")"
        raise ValueError(f"{func}(): {name} has shape {arr.shape}; expected {want}")
    return arr


def predict_azel(R_sensor_target, t_sensor, p_target):
    """Azimuth and elevation at which reflectors are seen for a pose (eqs 24-25).

    Parameters
    ----------
    R_sensor_target, t_sensor : (..., 3, 3) and (..., 3) array_like
        The pose (docs/conventions.md): target-to-sensor rotation; sensor-frame vector to the target
        origin, metres.
    p_target : (..., 3) array_like
        Reflector position(s) in the target frame, metres.

    Returns
    -------
    az, el : (...) ndarray
        Sensor-frame azimuth and elevation, radians. Eq 25 divides by the target origin's
        range; this divides by the reflector's own range, which is what the elevation of a
        direction is.
    """
    p_sensor = np.einsum("...ij,...j->...i", R_sensor_target, p_target) + t_sensor  # eq 24
    return azel_from_v_sensor(p_sensor)


def spot_tolerance_angle(R_sensor_target, t_sensor, p_target, az_el):
    """Spot Tolerance Angle of a reflector (eq 26), radians.

    ``sqrt((Az - Az_pred)^2 + (El - El_pred)^2)``, as printed (an azimuth difference is not
    scaled by cos El; inside a 16 degree field of view that changes it by under 1%).

    Parameters
    ----------
    R_sensor_target, t_sensor : (..., 3, 3) and (..., 3) array_like
        The pose the reflector is predicted at (docs/conventions.md; metres).
    p_target : (..., 3) array_like
        The reflector's position in the target frame, metres.
    az_el : (..., 2) array_like
        Measured azimuth and elevation of its spot, radians, sensor frame.

    Returns
    -------
    angle : (...) ndarray
        Radians; the azimuth difference is wrapped to (-pi, pi].
    """
    az_p, el_p = predict_azel(R_sensor_target, t_sensor, p_target)
    az_el = np.asarray(az_el, np.float64)
    d_az = np.angle(np.exp(1j * (az_el[..., 0] - az_p)))  # wrap to (-pi, pi]
    return np.hypot(d_az, az_el[..., 1] - el_p)


def apparent_points(p_face, R_sensor_target, t_sensor, depth, n, radius=None):
    """Apparent reflection points (target frame) of solid corner cubes seen at a pose.

    The cubes' front-face centres are ``p_face`` and their axes point along the target's
    -X; seen from the sensor at the pose, each point moves d(theta) along +X (into the
    cube), with d(theta) = L cos(theta) tan(theta_r) / sin(theta) (-> L / n at normal
    incidence), L = ``depth`` metres, theta_r the refracted angle in glass of index ``n``
    (H. D. Eckhardt, Appl. Opt. 10, 1559, 1971; docs/distortion.md): the lateral offset
    L tan(theta_r) of the active area's centre, for parallel rays.

    With the aperture ``radius`` the sensor's rays are a fan from a point at distance D,
    not parallel: across the aperture the incidence changes by y / D, and with it the
    vertex's projection, so the rays entering at y leave at ``2 v0 - (1 + eps) y``, eps =
    2 L cos(theta) / (n cos^3(theta_r) D). The active area is then the aperture's overlap
    with a disc of radius R / (1 + eps) about ``2 v0 / (1 + eps)`` (``fan_offset``), not
    with its own copy about ``2 v0``: its centre lies beyond Eckhardt's by up to ~0.8 R eps
    (0.06 mm at 3 m for the 25.4 mm cubes, 0.08 px; docs/distortion.md, "Near field").

    Parameters
    ----------
    p_face : (k, 3) array_like
        Front-face centres of the cubes, target frame, metres.
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md): target-to-sensor rotation of one pose; sensor-frame vector
        to the target origin, metres.
    depth : float
        The cubes' apparent depth L, metres.
    n : float
        Refractive index of the cubes' glass, dimensionless.
    radius : float, optional
        The cubes' aperture radius, metres: the near-field fan term. None: parallel rays.

    Returns
    -------
    p_target : (k, 3) ndarray
        Apparent reflection points, target frame, metres.
    """
    from avgsim.pipeline import _pose_kernels  # numba, on first use

    p = np.ascontiguousarray(p_face, float)
    R = np.asarray(R_sensor_target, float)
    t = np.asarray(t_sensor, float)
    sensor_in_target = np.ascontiguousarray(-R.T @ t)
    d = np.empty(p.shape[0])
    r = 0.0 if radius is None else float(radius)
    _pose_kernels.apparent_depths(p, sensor_in_target, float(depth), float(n), r, d)
    out = p.copy()
    out[:, 0] += d
    return out


def fan_offset(v0, radius, eps):
    """Centre of a corner cube's active area for a fan of rays, as an offset from the
    aperture's centre along Eckhardt's (``apparent_points``).

    The active area is the overlap of the aperture (radius R about 0) with the disc of
    radius R / (1 + eps) about c = 2 v0 / (1 + eps); its centroid, from the two circular
    segments the radical line cuts (area r^2 acos(h / r) - h sqrt(r^2 - h^2), centroid
    (2 / 3) (r^2 - h^2)^(3/2) / area from the centre). eps = 0 gives Eckhardt's v0; a disc
    wholly inside the aperture gives c; no overlap gives v0.

    Parameters
    ----------
    v0 : array_like
        Eckhardt's offset (>= 0), metres.
    radius : float
        Aperture radius R, metres.
    eps : array_like
        The fan's scale, 2 L cos(theta) / (n cos^3(theta_r) D) (>= 0).

    Returns
    -------
    ndarray
        The centroid's offset along v0, metres.
    """
    from avgsim.pipeline import _pose_kernels  # numba, on first use

    v0, eps = np.broadcast_arrays(np.asarray(v0, float), np.asarray(eps, float))
    out = np.empty(v0.shape)
    for i in np.ndindex(v0.shape):
        out[i] = _pose_kernels.fan_offset_one(float(v0[i]), float(radius), float(eps[i]))
    return out


def inverse_perspective(
    az_el,
    p_target,
    *,
    range_estimate=None,
    method="newton",
    seed="range",
    check=None,
    face_normal=(-1.0, 0.0, 0.0),
    max_iter=30,
    fallback=True,
    check_limit=1e-4,
):
    """Target pose from the azimuth and elevation of three reflector spots (seed 002).

    Parameters
    ----------
    az_el : (..., 3, 2) array_like
        Azimuth and elevation of the three spots, radians, sensor frame.
    p_target : (..., 3, 3) array_like
        Target-frame positions of the three reflectors those spots belong to, metres, in the
        same order (the Target Matrix rows).
    range_estimate : (...) array_like, optional
        Range estimate, metres (the host's or the last cycle's); seeds ``seed="range"``.
    method : {"newton", "fixed_point", "closed_form"}
        ``"newton"``: Newton-Raphson on eq 16 (seed 002's flight method), from ``seed``, and a
        second Newton from the mirrored depths of the first root, so that root choice sees
        both solutions of the far-field pair. ``"fixed_point"``: seed 000's alternate method
        (one root, no choice). ``"closed_form"``: every real root (at most four).
    seed : {"range", "midpoint"}
        Newton's start: all three ranges equal to ``range_estimate`` (seed 002), or seed
        000's mid-point approximation, which needs reflector 1 of the three on a post with
        2 and 3 on the face.
    check : tuple (az_el_k, p_k), optional
        The spot of a fourth, unused reflector, ``(..., 2)`` radians, and its target-frame
        position ``(..., 3)``. Its Spot Tolerance Angle (eqs 24-26) is reported and the
        root with the smallest one is chosen.
    face_normal : (3,) array_like
        Target-frame direction the target faces (default -X, toward the sensor at zero
        attitude). Without ``check``, the root chosen is the one facing the sensor most
        squarely: seed 000's rule that the post reflector must point toward the camera.
    max_iter : int
        Iteration limit of the iterative methods.
    fallback : bool
        Newton only. Where neither Newton root converges, or (with ``check``) the better one
        leaves a Spot Tolerance Angle above ``check_limit``, add the closed-form roots to the
        candidates before choosing. Near the target, where eq 16 has four positive roots,
        the two Newton finds are sometimes both wrong (docs/inverse-perspective.md gives the
        rate); the check spot exposes that and the fallback repairs it. Adding candidates
        never makes a choice worse, so a low ``check_limit`` only costs time.
    check_limit : float
        Radians; see ``fallback``.

    Returns
    -------
    PoseSolution
        One pose per problem, over the broadcast batch shape of the inputs.

    Raises
    ------
    ValueError
        For an unknown method or seed, or arrays of the wrong shape. Bad values inside a
        batch (NaN, coincident or collinear spots, range estimate <= 0, no convergence) do
        not raise: they set that problem's status.

    Examples
    --------
    >>> from avgsim.pipeline import load_target
    >>> t = load_target("oe_lrt")
    >>> p_sensor = t.p_target + [30.0, 0.5, -0.2]           # zero attitude, 30 m ahead
    >>> az, el = azel_from_v_sensor(p_sensor)
    >>> az_el = np.stack([az, el], -1)
    >>> sol = inverse_perspective(az_el[[3, 0, 1]], t.p_target[[3, 0, 1]], range_estimate=25.0,
    ...                           check=(az_el[2], t.p_target[2]))
    >>> np.round(sol.t_sensor, 9).tolist(), bool(sol.status == PoseStatus.OK)
    ([30.0, 0.5, -0.2], True)
    """
    func = "inverse_perspective"
    if method not in METHODS:
        raise ValueError(f"{func}(): method is {method!r}; expected one of {METHODS}")
    if seed not in SEEDS:
        raise ValueError(f"{func}(): seed is {seed!r}; expected one of {SEEDS}")
    az_el = _as_array(func, "az_el", az_el, (3, 2))
    p = _as_array(func, "p_target", p_target, (3, 3))
    batch = np.broadcast_shapes(az_el.shape[:-2], p.shape[:-2])
    needs_estimate = method == "newton" and seed == "range"
    if needs_estimate:
        if range_estimate is None:
            raise ValueError(
                f"{func}(): method='newton' with seed='range' needs range_estimate (metres); "
                f"pass it, or use seed='midpoint' or method='closed_form'"
            )
        est = np.asarray(range_estimate, np.float64)
        batch = np.broadcast_shapes(batch, est.shape)
        est = np.broadcast_to(est, batch)
    if check is not None:
        az_el_k = _as_array(func, "check[0] (az_el of the check spot)", check[0], (2,))
        p_k = _as_array(func, "check[1] (p_target of the check reflector)", check[1], (3,))
        batch = np.broadcast_shapes(batch, az_el_k.shape[:-1], p_k.shape[:-1])
    n = int(np.prod(batch))
    flat = lambda a, tail: np.ascontiguousarray(  # noqa: E731
        np.broadcast_to(a, batch + tail), dtype=np.float64
    ).reshape((n, *tail))
    az_el = flat(az_el, (3, 2))
    p = flat(p, (3, 3))

    empty = np.zeros((0, 3))
    est = flat(est, ()) if needs_estimate else empty[:, 0]
    if check is not None:
        ak_all, pk_all = flat(az_el_k, (2,)), flat(p_k, (3,))
    else:
        ak_all, pk_all = empty[:, :2], empty
    w = np.empty((n, 3))
    d2 = np.empty((n, 3))
    status = np.empty(n, np.int64)
    from avgsim.pipeline import _pose_kernels  # numba, on first use
    from avgsim.pipeline.p3p import ranges_closed_form, ranges_fixed_point, seed_midpoint

    u = _pose_kernels.geometry(az_el, p, est, ak_all, pk_all, MIN_CHORD2, MIN_SPREAD, w, d2, status)
    good = np.flatnonzero(status == 0)
    # Solve only the good problems (no copies when every problem is good).
    take = (lambda a: a) if good.size == n else (lambda a: a[good])
    wg, d2g, ug, pg = take(w), take(d2), take(u), take(p)
    if check is not None:
        ak, pk = take(ak_all), take(pk_all)
    else:
        ak, pk = np.zeros((good.size, 2)), np.zeros((good.size, 3))
    assert PoseStatus.DEGENERATE == 3 and PoseStatus.BAD_INPUT == 4  # the kernel's codes
    face = np.asarray(face_normal, np.float64)
    face = face / np.linalg.norm(face)

    if method == "newton":
        if seed == "range":
            start = np.repeat(take(est)[:, None], 3, axis=1)
        else:
            height = np.linalg.norm(pg[:, 0] - 0.5 * (pg[:, 1] + pg[:, 2]), axis=-1)
            start = seed_midpoint(ug, np.sqrt(d2g), height)
        m = good.size
        cand = np.empty((m, 2, 3))
        valid = np.empty((m, 2), bool)
        iters = np.empty((m, 2), np.int64)
        R_best, t_best = np.empty((m, 3, 3)), np.empty((m, 3))
        tol_best, best = np.empty(m), np.empty(m, np.int64)
        n_roots, facing_roots = np.empty(m, np.int64), np.empty(m, np.int64)
        _pose_kernels.newton_candidates(
            ug,
            pg,
            wg,
            d2g,
            np.ascontiguousarray(start),
            face,
            pk,
            ak,
            check is not None,
            int(max_iter),
            1e-8,
            cand,
            valid,
            iters,
            R_best,
            t_best,
            tol_best,
            best,
            n_roots,
            facing_roots,
        )
        fail = PoseStatus.NOT_CONVERGED
    elif method == "fixed_point":
        R_a, it_a, ok_a = ranges_fixed_point(wg, np.sqrt(d2g), max_iter=max_iter)
        cand, valid, iters = R_a[:, None], ok_a[:, None], it_a[:, None]
        fail = PoseStatus.NOT_CONVERGED
    else:
        cand, valid = ranges_closed_form(wg, d2g)
        iters = np.zeros(valid.shape, np.int64)
        fail = PoseStatus.NO_SOLUTION

    def choose(rows, cand, valid):
        """Poses of every candidate root, their scores and the best one's index."""
        m, K = valid.shape
        Rk = np.full((m, K, 3, 3), np.nan)
        tk = np.full((m, K, 3), np.nan)
        tol_k = np.empty((m, K))
        score = np.empty((m, K))
        _pose_kernels.candidate_poses(
            ug[rows],
            pg[rows],
            np.ascontiguousarray(cand),
            valid,
            face,
            pk[rows],
            ak[rows],
            check is not None,
            Rk,
            tk,
            tol_k,
            score,
        )
        best = np.argmax(score, axis=1)
        i = np.arange(m)
        return Rk[i, best], tk[i, best], tol_k[i, best], score, best

    if method != "newton":
        R_best, t_best, tol_best, score, best = choose(slice(None), cand, valid)
        n_roots = valid.sum(axis=1)
        facing_roots = np.sum(valid & (score > 0), axis=1)
    it_best = iters[np.arange(good.size), best]
    used_fallback = np.zeros(good.size, bool)
    if method == "newton" and fallback:
        need = ~valid.any(axis=1)
        if check is not None:
            need |= ~(tol_best <= check_limit)
        if need.any():
            idx = np.flatnonzero(need)
            extra, extra_valid = ranges_closed_form(wg[idx], d2g[idx])
            c_idx = np.concatenate([cand[idx], extra], axis=1)
            v_idx = np.concatenate([valid[idx], extra_valid], axis=1)
            # The closed form also finds Newton's roots: keep the distinct ones.
            for k in range(cand.shape[1], c_idx.shape[1]):
                for j in range(k):
                    dup = np.all(np.abs(c_idx[:, k] - c_idx[:, j]) <= 1e-9 * c_idx[:, j], -1)
                    v_idx[:, k] &= ~(dup & v_idx[:, j])
            R_f, t_f, tol_f, score_f, best_f = choose(idx, c_idx, v_idx)
            R_best[idx], t_best[idx], tol_best[idx] = R_f, t_f, tol_f
            n_roots[idx] = v_idx.sum(axis=1)
            facing_roots[idx] = np.sum(v_idx & (score_f > 0), axis=1)
            it_f = np.concatenate([iters[idx], np.zeros(extra_valid.shape, np.int64)], axis=1)
            it_best[idx] = it_f[np.arange(idx.size), best_f]
            used_fallback = need

    status_g = np.where(n_roots == 0, fail, PoseStatus.OK)
    if check is None and valid.shape[1] > 1:
        status_g = np.where(
            (status_g == PoseStatus.OK) & (facing_roots > 1), PoseStatus.AMBIGUOUS, status_g
        )
    status[good] = status_g

    def scatter(values, fill=np.nan):
        out = np.full((n, *values.shape[1:]), fill, dtype=values.dtype)
        out[good] = values
        return out.reshape(batch + values.shape[1:])

    ok = status_g != fail
    R_out = scatter(np.where(ok[:, None, None], R_best, np.nan))
    t_out = scatter(np.where(ok[:, None], t_best, np.nan))
    status = status.reshape(batch)
    solved = np.isin(status, (PoseStatus.OK, PoseStatus.AMBIGUOUS))
    q = np.full(batch + (4,), np.nan)
    pitch, yaw, roll = (np.full(batch, np.nan) for _ in range(3))
    if np.any(solved):
        q[solved] = quaternion_from_matrix(R_out[solved])
        pitch[solved], yaw[solved], roll[solved] = euler_pyr_from_matrix(R_out[solved])
    az, el = azel_from_v_sensor(np.where(solved[..., None], t_out, 1.0))  # eq 23
    return PoseSolution(
        R_sensor_target=R_out,
        t_sensor=t_out,
        quaternion=q,
        range=np.linalg.norm(t_out, axis=-1),
        azimuth=np.where(solved, az, np.nan),
        elevation=np.where(solved, el, np.nan),
        pitch=pitch,
        yaw=yaw,
        roll=roll,
        tolerance_angle=scatter(np.where(ok, tol_best, np.nan)),
        converged=scatter(ok, False),
        iterations=scatter(it_best, 0),
        fallback=scatter(used_fallback, False),
        n_roots=scatter(n_roots, 0),
        status=status,
    )


# ---------------------------------------------------------------------------------------------
# Least-squares refinement over every visible reflector, and the Cramer-Rao bound


def _tangent_basis(u):
    """Two unit vectors orthogonal to each unit direction u, (..., 2, 3)."""
    helper = np.where(np.abs(u[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    b1 = np.cross(u, helper)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(u, b1)
    return np.stack([b1, b2], axis=-2)


def _residuals_and_jacobian(R, t, p, u, B):
    """Angular residuals of predicted reflector directions and their Jacobian.

    The residual of reflector k is the gnomonic offset of its predicted point q_k = R p_k + t
    from the measured direction u_k, in the tangent basis B_k: r_k = B_k q_k / (u_k . q_k),
    radians to first order. The pose is perturbed as R <- exp([dtheta]x) R (dtheta in the
    sensor frame), t <- t + dt. Shapes: R (..., 3, 3), t (..., 3), p (..., n, 3),
    u (..., n, 3), B (..., n, 2, 3) -> r (..., n, 2), J (..., n, 2, 6).
    """
    Rp = np.einsum("...ij,...nj->...ni", R, p)
    q = Rp + t[..., None, :]
    depth = np.sum(u * q, axis=-1)
    r = np.einsum("...nij,...nj->...ni", B, q) / depth[..., None]
    # dr/dq = (B - r u^T) / depth;  dq/dtheta = -[Rp]x ;  dq/dt = I
    drdq = (B - r[..., :, None] * u[..., None, :]) / depth[..., None, None]
    skew = np.zeros(Rp.shape + (3,))
    skew[..., 0, 1], skew[..., 0, 2] = -Rp[..., 2], Rp[..., 1]
    skew[..., 1, 0], skew[..., 1, 2] = Rp[..., 2], -Rp[..., 0]
    skew[..., 2, 0], skew[..., 2, 1] = -Rp[..., 1], Rp[..., 0]
    J = np.concatenate([-drdq @ skew, drdq], axis=-1)
    return r, J


def _exp_so3(theta):
    """Rotation matrices of rotation vectors (Rodrigues), (..., 3) -> (..., 3, 3)."""
    a2 = np.sum(theta**2, axis=-1)
    a = np.sqrt(a2)
    small = a < 1e-4
    safe = np.where(small, 1.0, a)
    # sin(a) / a and (1 - cos a) / a^2, by their series below 1e-4 rad (error < 1e-17)
    s = np.where(small, 1.0 - a2 / 6.0, np.sin(safe) / safe)
    c = np.where(small, 0.5 - a2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    K = np.zeros(theta.shape + (3,))
    K[..., 0, 1], K[..., 0, 2] = -theta[..., 2], theta[..., 1]
    K[..., 1, 0], K[..., 1, 2] = theta[..., 2], -theta[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -theta[..., 1], theta[..., 0]
    return np.eye(3) + s[..., None, None] * K + c[..., None, None] * (K @ K)


def _solve_or_nan(a, b):
    try:
        return -np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        return np.full(6, np.nan)


@dataclass(frozen=True)
class RefinedPose:
    """Result of :func:`refine_pose` (arrays over the batch shape).

    Parameters
    ----------
    R_sensor_target, t_sensor : (..., 3, 3) and (..., 3) ndarray
        The pose (docs/conventions.md): target-to-sensor rotation; sensor-frame vector to the target
        origin, metres.
    covariance : (..., 6, 6) ndarray
        Of (rotation vector in the sensor frame, radians; translation, metres), from the
        Jacobian at the solution and ``sigma`` (or the residuals' own scale).
    rms_residual : (...) ndarray
        RMS angular residual over the visible reflectors, radians.
    n_used : (...) int ndarray
        Visible reflectors used.
    converged : (...) bool ndarray
        Gauss-Newton converged within ``max_iter``.
    """

    R_sensor_target: np.ndarray
    t_sensor: np.ndarray
    covariance: np.ndarray
    rms_residual: np.ndarray
    n_used: np.ndarray
    converged: np.ndarray


def refine_pose(
    az_el, p_target, R_sensor_target, t_sensor, *, visible=None, sigma=None, max_iter=10
):
    """Least-squares pose over every visible reflector (Gauss-Newton on angular residuals).

    Starts from a 3-spot solution (:func:`inverse_perspective`) and minimises the sum of
    squared angular residuals of all visible reflectors. With isotropic angular noise this
    is the maximum-likelihood pose; it reaches the Cramer-Rao bound (:func:`pose_crlb`) that
    the flight 3-spot solution misses by factors of 3-11 in rotation.

    Parameters
    ----------
    az_el : (..., n, 2) array_like
        Measured azimuth and elevation of the n reflectors, radians (NaN: not seen).
    p_target : (..., n, 3) array_like
        Their target-frame positions, metres.
    R_sensor_target, t_sensor : (..., 3, 3) and (..., 3) array_like
        The pose (docs/conventions.md): starting target-to-sensor rotation; starting translation
        (sensor-frame vector to the target origin), metres.
    visible : (..., n) bool array_like, optional
        Reflectors to use; default: those with finite angles.
    sigma : float or (...) array_like, optional
        Per-spot angular noise (standard deviation per axis), radians, for the covariance.
        Default: estimated from the residuals (needs more than three visible reflectors).
    max_iter : int
        Gauss-Newton iteration limit.

    Returns
    -------
    RefinedPose
        Problems with fewer than three visible reflectors keep the start pose and have
        ``converged`` False and a NaN covariance.
    """
    func = "refine_pose"
    az_el = _as_array(func, "az_el", az_el, (2,))
    if az_el.ndim < 2:
        raise ValueError(f"{func}(): az_el has shape {az_el.shape}; expected (..., n, 2)")
    n_refl = az_el.shape[-2]
    p = _as_array(func, "p_target", p_target, (n_refl, 3))
    R = _as_array(func, "R_sensor_target", R_sensor_target, (3, 3))
    t = _as_array(func, "t_sensor", t_sensor, (3,))
    batch = np.broadcast_shapes(az_el.shape[:-2], p.shape[:-2], R.shape[:-2], t.shape[:-1])
    az_el = np.broadcast_to(az_el, batch + (n_refl, 2))
    p = np.broadcast_to(p, batch + (n_refl, 3))
    R = np.array(np.broadcast_to(R, batch + (3, 3)))
    t = np.array(np.broadcast_to(t, batch + (3,)))
    seen = np.all(np.isfinite(az_el), axis=-1)
    if visible is not None:
        seen = seen & np.broadcast_to(np.asarray(visible, bool), batch + (n_refl,))
    u = v_sensor_from_azel(np.where(seen, az_el[..., 0], 0.0), np.where(seen, az_el[..., 1], 0.0))
    B = _tangent_basis(u)
    weight = seen[..., None].astype(np.float64)  # (..., n, 1): drops unseen residual rows
    n_used = seen.sum(axis=-1)
    usable = (n_used >= 3) & np.all(np.isfinite(R), axis=(-2, -1)) & np.all(np.isfinite(t), -1)
    converged = np.zeros(batch, bool)
    R = np.where(usable[..., None, None], R, np.eye(3))
    t = np.where(usable[..., None], t, [1.0, 0.0, 0.0])
    for _ in range(max_iter):
        r, J = _residuals_and_jacobian(R, t, p, u, B)
        r = r * weight
        J = J * weight[..., None]
        JtJ = np.einsum("...nik,...nil->...kl", J, J)
        Jtr = np.einsum("...nik,...ni->...k", J, r)
        JtJ = np.where(usable[..., None, None], JtJ, np.eye(6))
        try:
            step = -np.linalg.solve(JtJ, Jtr[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a singular problem: solve one by one, NaN for it
            step = np.stack(
                [
                    _solve_or_nan(a, b)
                    for a, b in zip(JtJ.reshape(-1, 6, 6), Jtr.reshape(-1, 6), strict=True)
                ]
            )
            step = step.reshape(Jtr.shape)
        step = np.where(usable[..., None] & np.all(np.isfinite(step), -1, keepdims=True), step, 0.0)
        R = _exp_so3(step[..., :3]) @ R
        t = t + step[..., 3:]
        # Converged when the step's predicted decrease of the squared residuals is negligible
        # next to them (or they are at round-off, ~1e-14 rad, for noiseless data).
        decrease = -np.sum(Jtr * step, axis=-1)
        ss = np.sum(r**2, axis=(-2, -1))
        small = decrease <= 1e-10 * ss + 1e-28
        converged |= small & usable
        if np.all(converged | ~usable):
            break
    r, J = _residuals_and_jacobian(R, t, p, u, B)
    r = r * weight
    J = J * weight[..., None]
    JtJ = np.einsum("...nik,...nil->...kl", J, J)
    ss = np.sum(r**2, axis=(-2, -1))
    dof = 2 * n_used - 6
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(ss / np.maximum(n_used, 1) / 2.0)
        if sigma is None:
            var = np.where(dof > 0, ss / np.where(dof > 0, dof, 1), np.nan)
        else:
            var = np.broadcast_to(np.asarray(sigma, np.float64) ** 2, batch)
        cov = np.linalg.inv(np.where(usable[..., None, None], JtJ, np.eye(6)))
    cov = np.where(usable[..., None, None], cov * np.asarray(var)[..., None, None], np.nan)
    R = np.where(usable[..., None, None], R, np.broadcast_to(R_sensor_target, batch + (3, 3)))
    t = np.where(usable[..., None], t, np.broadcast_to(t_sensor, batch + (3,)))
    return RefinedPose(
        R_sensor_target=R,
        t_sensor=t,
        covariance=cov,
        rms_residual=np.where(usable, rms, np.nan),
        n_used=n_used,
        converged=converged,
    )


@dataclass(frozen=True)
class PoseCRLB:
    """Cramer-Rao bound of a pose (arrays over the batch shape).

    Parameters
    ----------
    covariance : (..., 6, 6) ndarray
        Lower bound on the covariance of any unbiased estimate of (rotation vector in the
        sensor frame, radians; translation, metres).
    sigma_rotation : (...) ndarray
        sqrt(trace) of the rotation block: the RMS rotation error bound, radians.
    sigma_translation : (...) ndarray
        sqrt(trace) of the translation block, metres.
    sigma_range : (...) ndarray
        Bound on the error of the range to the target origin, metres.
    """

    covariance: np.ndarray
    sigma_rotation: np.ndarray
    sigma_translation: np.ndarray
    sigma_range: np.ndarray


def _inverse_or_unbounded(fisher):
    """The inverse of each Fisher matrix of a batch; infinite where it is singular (a pose
    direction the reflectors do not inform, e.g. the rotation about a line they lie on, or
    noise so uneven that the matrix is singular to working precision)."""
    try:
        return np.linalg.inv(fisher)
    except np.linalg.LinAlgError:
        flat = fisher.reshape(-1, *fisher.shape[-2:])
        out = np.empty_like(flat)
        for k, f in enumerate(flat):
            try:
                out[k] = np.linalg.inv(f)
            except np.linalg.LinAlgError:
                out[k] = np.inf
        return out.reshape(fisher.shape)


def pose_crlb(
    R_sensor_target, t_sensor, p_target, sigma_angle, *, visible=None, per_reflector=False
):
    """Cramer-Rao bound on the pose of a target seen with isotropic angular noise.

    Each visible reflector's direction is measured with independent Gaussian noise of
    standard deviation ``sigma_angle`` on each of two orthogonal axes (one value for every
    reflector, or with ``per_reflector`` one each). The bound is the inverse Fisher
    information ``(J^T W J)^-1`` at the true pose, with J the Jacobian of the angular
    measurements with respect to (rotation vector, translation) and W the inverse noise
    variances (``sigma^2 (J^T J)^-1`` for one sigma).

    Parameters
    ----------
    R_sensor_target, t_sensor : (..., 3, 3) and (..., 3) array_like
        The pose (docs/conventions.md): true target-to-sensor rotation; true sensor-frame vector to
        the target origin, metres.
    p_target : (..., n, 3) array_like
        Reflector positions in the target frame, metres (n >= 3).
    sigma_angle : float, (...) or, with ``per_reflector``, (..., n) array_like
        Radians (a centroid noise of s pixels is s / FL radians), > 0; inf for a reflector
        that informs nothing.
    visible : (..., n) bool array_like, optional
        Reflectors seen; an unseen one informs nothing. Default: all.
    per_reflector : bool
        ``sigma_angle``'s last axis is the reflectors'.

    Returns
    -------
    PoseCRLB
        The bound, over the broadcast batch shape of the inputs.
    """
    func = "pose_crlb"
    R = _as_array(func, "R_sensor_target", R_sensor_target, (3, 3))
    t = _as_array(func, "t_sensor", t_sensor, (3,))
    p = np.asarray(p_target, np.float64)
    if p.ndim < 2 or p.shape[-1] != 3 or p.shape[-2] < 3:
        raise ValueError(f"{func}(): p_target has shape {p.shape}; expected (..., n >= 3, 3)")
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1], p.shape[:-2])
    n_refl = p.shape[-2]
    p = np.broadcast_to(p, batch + (n_refl, 3))
    q = np.einsum("...ij,...nj->...ni", R, p) + t[..., None, :]
    u = q / np.linalg.norm(q, axis=-1, keepdims=True)
    _, J = _residuals_and_jacobian(R, t, p, u, _tangent_basis(u))
    sigma = np.asarray(sigma_angle, np.float64)
    sigma = sigma if per_reflector else sigma[..., None]
    try:
        sigma = np.broadcast_to(sigma, batch + (n_refl,))
    except ValueError:
        raise ValueError(
            f"{func}(): sigma_angle has shape {np.shape(sigma_angle)}; expected a float, the "
            f"batch shape {batch}{' + (n,)' if per_reflector else ''}"
        ) from None
    if not np.all(sigma > 0):  # NaN fails too
        raise ValueError(
            f"{func}(): sigma_angle has values <= 0 or NaN; expected noise > 0 rad (inf: a "
            f"reflector that informs nothing; or pass visible)"
        )
    with np.errstate(divide="ignore", invalid="ignore"):
        weight = 1.0 / sigma**2  # Fisher information per reflector and axis
    if visible is not None:  # an unseen reflector informs nothing, whatever its sigma
        weight = np.where(
            np.broadcast_to(np.asarray(visible, bool), batch + (n_refl,)), weight, 0.0
        )
    JtJ = np.einsum("...n,...nik,...nil->...kl", weight, J, J)
    cov = _inverse_or_unbounded(JtJ)
    unbounded = ~np.all(np.isfinite(cov), axis=(-2, -1))
    t_hat = t / np.linalg.norm(t, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore"):  # inf x 0 where unbounded: replaced below
        var_range = np.einsum("...i,...ij,...j->...", t_hat, cov[..., 3:, 3:], t_hat)
        sigmas = [
            np.sqrt(np.trace(cov[..., :3, :3], axis1=-2, axis2=-1)),
            np.sqrt(np.trace(cov[..., 3:, 3:], axis1=-2, axis2=-1)),
            np.sqrt(var_range),
        ]
    # a matrix singular to working precision inverts to negative variances: unbounded too
    rotation, translation, range_ = (np.where(unbounded | np.isnan(x), np.inf, x) for x in sigmas)
    return PoseCRLB(
        covariance=cov,
        sigma_rotation=rotation,
        sigma_translation=translation,
        sigma_range=range_,
    )
