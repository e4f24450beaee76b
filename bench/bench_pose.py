"""Inverse perspective: solver speed and accuracy next to OpenCV and the Cramer-Rao bound.

10^5 random poses of the OE-like LRT at 5-300 m (tilt <= 40 deg, any roll, in a 16 deg field
of view), each reflector's direction with 0.05 px of isotropic noise on the default imager
(FL = 3643 px). One run prints:

1. time per problem: the three batched solvers next to cv2.solveP3P (AP3P) and cv2.solvePnP
   (SQPNP) called once per problem (on a subset, since they are per-call);
2. accuracy per range band: RMS rotation and translation error of the flight 3-spot solution,
   the all-reflector refinement and OpenCV SQPNP + LM, each as a ratio to the RMS Cramer-Rao
   bound, and the fraction of problems OpenCV refuses;
3. where seed 000's fixed-point method converges.

    .venv/bin/python bench/bench_pose.py [--n 100000]
"""

import argparse
import time

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from avgsim.pipeline import (
    PoseStatus,
    inverse_perspective,
    load_target,
    pose_crlb,
    predict_azel,
    refine_pose,
    v_sensor_from_azel,
)
from avgsim.pipeline.synthetic import random_poses

FL = 3643.0
SIGMA = 0.05 / FL
TRIPLE, CHECK = [3, 0, 1], 2  # LRT 4, 1, 2 solved, LRT 3 checks (one of seed 002's 412/413/423)
BANDS = [(5, 10), (10, 30), (30, 71), (71, 150), (150, 300)]
M_CV_SENSOR = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
K = np.array([[FL, 0, 511.5], [0, FL, 511.5], [0, 0, 1.0]])


def make_problems(n, seed=0):
    t = load_target("oe_lrt")
    R, tt = random_poses(n, range_m=(5.0, 300.0), seed=seed)
    az, el = predict_azel(R[:, None], tt[:, None], t.p_target)
    rng = np.random.default_rng(seed + 1)
    az = az + rng.normal(0, SIGMA, az.shape) / np.cos(el)
    el = el + rng.normal(0, SIGMA, el.shape)
    est = np.linalg.norm(tt, axis=-1) * rng.uniform(0.75, 1.25, n)
    return t, R, tt, np.stack([az, el], -1), est


def pixels(ae):
    v = v_sensor_from_azel(ae[..., 0], ae[..., 1]) @ M_CV_SENSOR.T
    return v[..., :2] / v[..., 2:] * FL + 511.5


def per_call(func, items):
    t0 = time.perf_counter()
    out = [func(*x) for x in items]
    return (time.perf_counter() - t0) / len(items), out


def rot_err(Ra, Rb):
    return np.linalg.norm(Rotation.from_matrix(Ra @ np.swapaxes(Rb, -1, -2)).as_rotvec(), axis=-1)


def main(n=100_000, n_calls=3000):
    cv2.setNumThreads(1)
    t, R, tt, ae, est = make_problems(n)
    p3 = t.p_target[TRIPLE]
    check = (ae[:, CHECK], t.p_target[CHECK])
    args = (ae[:, TRIPLE], p3)

    def timed(repeat=3, **kw):
        """Best of ``repeat`` batched calls (the first also compiles or loads kernels)."""
        best = np.inf
        for _ in range(repeat + 1):
            t0 = time.perf_counter()
            sol = inverse_perspective(*args, **kw)
            best = min(best, time.perf_counter() - t0)
        return best / n, sol

    t_newton, flight = timed(range_estimate=est, check=check)
    t_closed, _ = timed(method="closed_form", check=check)
    t_fixed, fixed = timed(method="fixed_point", check=check, max_iter=200)

    obj3 = np.ascontiguousarray(p3).reshape(3, 1, 3)
    obj4 = np.ascontiguousarray(t.p_target).reshape(4, 1, 3)
    px = pixels(ae)
    sub = np.arange(min(n_calls, n))
    t_ap3p, _ = per_call(
        lambda q: cv2.solveP3P(obj3, q[TRIPLE].reshape(3, 1, 2), K, None, cv2.SOLVEPNP_AP3P),
        [(px[k],) for k in sub],
    )

    def sqpnp(q):
        try:
            ok, rvec, tvec = cv2.solvePnP(
                obj4, q.reshape(4, 1, 2), K, None, flags=cv2.SOLVEPNP_SQPNP
            )
        except cv2.error:
            return None
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(obj4, q.reshape(4, 1, 2), K, None, rvec, tvec)
        return cv2.Rodrigues(rvec)[0], tvec.ravel()

    t_sqpnp, _ = per_call(sqpnp, [(px[k],) for k in sub])

    print(f"Inverse perspective, OE-like LRT, {n} problems at 5-300 m, one core")
    print(f"{'solver':<34}{'us/problem':>12}{'vs AP3P':>10}")
    for name, tp in [
        ("newton (flight, batched)", t_newton),
        ("closed_form (all roots, batched)", t_closed),
        ("fixed_point (seed 000, batched)", t_fixed),
        ("cv2.solveP3P AP3P (per call)", t_ap3p),
        ("cv2.solvePnP SQPNP + LM (per call)", t_sqpnp),
    ]:
        print(f"{name:<34}{tp * 1e6:>12.2f}{tp / t_ap3p:>10.3f}")

    # Accuracy per range band.
    ref = refine_pose(ae, t.p_target, flight.R_sensor_target, flight.t_sensor, sigma=SIGMA)
    bound = pose_crlb(R, tt, t.p_target, SIGMA)
    rng_m = np.linalg.norm(tt, axis=-1)
    print()
    print("RMS error / RMS Cramer-Rao bound per range band (rotation | translation), 0.05 px noise")
    print(
        f"{'band m':<10}{'n':>7}{'3-spot':>15}{'refined':>15}{'SQPNP+LM':>15}{'SQPNP refused':>15}"
    )
    rows = {}
    for lo, hi in BANDS:
        idx = np.flatnonzero((rng_m >= lo) & (rng_m < hi))
        ok = np.isin(flight.status[idx], (PoseStatus.OK, PoseStatus.AMBIGUOUS))
        b_rot = np.sqrt(np.mean(bound.sigma_rotation[idx] ** 2))
        b_tr = np.sqrt(np.mean(bound.sigma_translation[idx] ** 2))

        def ratio(Rs, ts, sel, b_rot=b_rot, b_tr=b_tr):
            er = np.sqrt(np.mean(rot_err(Rs, R[sel]) ** 2)) / b_rot
            et = np.sqrt(np.mean(np.sum((ts - tt[sel]) ** 2, -1))) / b_tr
            return er, et

        s3 = ratio(flight.R_sensor_target[idx[ok]], flight.t_sensor[idx[ok]], idx[ok])
        sr = ratio(ref.R_sensor_target[idx[ok]], ref.t_sensor[idx[ok]], idx[ok])
        cv_idx = idx[: min(len(idx), 600)]
        res = [sqpnp(px[k]) for k in cv_idx]
        good = [k for k, r in zip(cv_idx, res, strict=True) if r is not None]
        refused = 1.0 - len(good) / len(cv_idx)
        if good:
            Rcv = np.stack([M_CV_SENSOR.T @ r[0] for r in res if r is not None])
            tcv = np.stack([M_CV_SENSOR.T @ r[1] for r in res if r is not None])
            good = np.asarray(good)
            er = np.sqrt(np.mean(rot_err(Rcv, R[good]) ** 2)) / np.sqrt(
                np.mean(bound.sigma_rotation[good] ** 2)
            )
            et = np.sqrt(np.mean(np.sum((tcv - tt[good]) ** 2, -1))) / np.sqrt(
                np.mean(bound.sigma_translation[good] ** 2)
            )
            scv = f"{er:6.2f} | {et:5.2f}"
        else:
            scv = "   all refused"
        rows[(lo, hi)] = (s3, sr, refused)
        print(
            f"{lo:>3}-{hi:<6}{len(idx):>7}{s3[0]:>8.2f} | {s3[1]:<5.2f}"
            f"{sr[0]:>8.2f} | {sr[1]:<5.2f}{scv:>15}{refused:>15.1%}"
        )

    # Seed 000's fixed point: where it converges.
    print()
    print("Seed 000 fixed point (max 200 iterations), converged | true root | median iterations")
    fx_ok = fixed.status == PoseStatus.OK
    fx_true = fx_ok & (
        rot_err(np.where(fx_ok[:, None, None], fixed.R_sensor_target, np.eye(3)), R) < 1e-3
    )
    dart = load_target("dart_lrt")
    Rd, td = random_poses(20000, range_m=(5.0, 300.0), seed=3)
    azd, eld = predict_azel(Rd[:, None], td[:, None], dart.p_target)
    fd = inverse_perspective(
        np.stack([azd, eld], -1), dart.p_target, method="fixed_point", max_iter=200
    )
    fd_ok = fd.status == PoseStatus.OK
    fd_true = fd_ok & (
        rot_err(np.where(fd_ok[:, None, None], fd.R_sensor_target, np.eye(3)), Rd) < 1e-6
    )
    rd = np.linalg.norm(td, axis=-1)
    for label, ok_, true_, it_, r_ in [
        ("OE LRT 4-1-2 (noisy)", fx_ok, fx_true, fixed.iterations, rng_m),
        ("DART LRT (exact)", fd_ok, fd_true, fd.iterations, rd),
    ]:
        cells = []
        for lo, hi in BANDS:
            sel = (r_ >= lo) & (r_ < hi)
            med = np.median(it_[sel & ok_]) if np.any(sel & ok_) else np.nan
            cells.append(f"{ok_[sel].mean():4.0%} {true_[sel].mean():4.0%} {med:4.0f}")
        print(
            f"{label:<22}"
            + "  ".join(f"{lo}-{hi}: {c}" for (lo, hi), c in zip(BANDS, cells, strict=True))
        )
    return {"newton_us": t_newton * 1e6, "closed_us": t_closed * 1e6, "rows": rows}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000)
    args = parser.parse_args()
    main(args.n)
