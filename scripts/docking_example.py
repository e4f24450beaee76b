"""A docking approach closed on the simulated sensor's measurements (docs/interface.md).

    .venv/bin/python scripts/docking_example.py [--server tcp://127.0.0.1:5555]
        [--frames drawn|rendered] [--start 100] [--end 1] [--out docking-out]

The chaser starts on the target's V-bar, ``--start`` metres behind it, and flies the
Clohessy-Wiltshire relative dynamics of a circular low Earth orbit (mean motion 0.00113
rad/s) in the target's Hill frame (x radial, y along-track, z cross-track). Its sensor looks
along +y at the target's docking face. A guidance law closes it on the sensor's Track
solutions alone: the closing speed commanded from the measured range (0.05 m/s plus 4% of
the range per second, at most 1 m/s: it brakes to 0.09 m/s at 1 m), the lateral offset and
its rate by a PD law, accelerations limited to 0.05 m/s^2 per axis; the velocity comes from
an alpha-beta filter on the measured positions. It ends at ``--end`` metres from the
target's origin (1 m, the near end of the sensor's range: contact for the ports) or after
``--max-time`` seconds.

Without ``--server`` the sensor is served in this process (``SensorService``, the same
protocol); ``--frames drawn`` (the default here) draws the spots, which is fast,
``rendered`` renders them. Writes ``docking.csv`` (truth, estimate, command per cycle) and
``docking.png`` (the trajectory, the range, the sensor's range and lateral errors).
"""

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

N_LEO = 0.00113  # mean motion, rad/s (a ~92 min orbit)
PERIOD_S = 0.1  # the simulation's step: the sensor's Track cycle
A_MAX = 0.05  # m/s^2 per axis
#: the closing speed commanded at range d: min(V_MAX, V_CONTACT + K_BRAKE d)
V_MAX, V_CONTACT, K_BRAKE = 1.0, 0.05, 0.04  # m/s, m/s, 1/s
#: sensor axes in the Hill frame: +X (boresight) along +y, +Y along +z, +Z along +x
R_SENSOR_HILL = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def cw_step(r, v, a, dt, n=N_LEO):
    """One step of the Clohessy-Wiltshire equations (x radial, y along-track, z cross)
    with a constant acceleration ``a`` over ``dt``: the linear system's exact transition
    (matrix exponential), so the dynamics do not drift with the step."""
    from scipy.linalg import expm

    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3, 0], A[3, 4] = 3 * n * n, 2 * n
    A[4, 3] = -2 * n
    A[5, 2] = -n * n
    B = np.zeros((6, 3))
    B[3:, :] = np.eye(3)
    M = np.zeros((9, 9))
    M[:6, :6], M[:6, 6:] = A * dt, B * dt
    E = expm(M)
    x = E[:6, :6] @ np.concatenate([r, v]) + E[:6, 6:] @ a
    return x[:3], x[3:]


def states(r_chaser):
    """The chaser's and the target's states ``(r_BN_N, sigma_BN)`` in the Hill frame (N)
    for ``avgsim.interfaces.basilisk.SensorAdapter``: the sensor frame is the chaser's
    body (its attitude [BN] = R_SENSOR_HILL), the target frame the target's body, at the
    origin and parallel to it (``basilisk.truth_pose``: R_sensor_target = I, and
    t_sensor = R_SENSOR_HILL (-r_chaser))."""
    from avgsim.interfaces.basilisk import mrp_from_dcm

    sigma = mrp_from_dcm(R_SENSOR_HILL)
    return (np.asarray(r_chaser, float), sigma), (np.zeros(3), sigma)


def guidance(r_est, v_est, n=N_LEO):
    """The acceleration command: close along y at V_CONTACT plus K_BRAKE of the range per
    second (at most V_MAX: 1 m/s down to 24 m, 0.09 m/s at 1 m), hold x and z on the
    approach axis by PD, the Clohessy-Wiltshire accelerations of the estimated state
    cancelled (so the radial coupling 2 n v_y leaves no offset), limited to A_MAX per axis."""
    rng = float(np.linalg.norm(r_est))
    v_close = min(V_CONTACT + K_BRAKE * rng, V_MAX)
    cw = np.array([3 * n * n * r_est[0] + 2 * n * v_est[1], -2 * n * v_est[0], -n * n * r_est[2]])
    a = np.array(
        [
            -0.04 * r_est[0] - 0.4 * v_est[0],
            0.4 * (v_close - v_est[1]),  # +y: toward the target
            -0.04 * r_est[2] - 0.4 * v_est[2],
        ]
    )
    return np.clip(a - cw, -A_MAX, A_MAX)


def fly(client, *, start=100.0, end=1.0, max_time=240.0, seed=0):
    """Fly the approach with ``client`` (a SensorClient, or a LocalClient in this process)
    stepped by the host of ``avgsim.interfaces.basilisk.SensorAdapter`` on this
    simulation's clock (the sensor's own periods, the pair epochs, the row the host
    navigates with, re-acquisition); return the per-cycle rows."""
    from avgsim.interfaces.basilisk import Mount, SensorAdapter

    rng = np.random.default_rng(seed)
    r = np.array([0.3, -start, -0.2]) + rng.normal(0.0, 0.05, 3)
    v = np.array([0.0, 0.0, 0.0])
    sensor = SensorAdapter(client, Mount(), Mount(), range_estimate=float(np.linalg.norm(r)))
    r_f, v_f, a, rows, t, r_prev = None, np.zeros(3), np.zeros(3), [], 0.0, r.copy()
    while t < max_time and np.linalg.norm(r) > end:
        solution = sensor.update(t, *states(r))
        est = solution if solution is not None and solution.valid else None
        if est is not None:
            # a Track solution is the pose at its pair's mid epoch, half a cycle ago
            z = -R_SENSOR_HILL.T @ est.t_sensor + v_f * (0.5 * PERIOD_S)
            if r_f is None:
                r_f = z
            else:  # alpha-beta filter at the 5 Hz report rate
                dt = 2 * PERIOD_S
                pred = r_f + v_f * dt
                res = z - pred
                r_f, v_f = pred + 0.5 * res, v_f + 0.3 * res / dt
            a = guidance(r_f, v_f)
        rows.append(
            {
                "time_s": t,
                "mode": sensor.mode,
                **{f"r_{k}_m": r[i] for i, k in enumerate("xyz")},
                **{f"v_{k}_m_s": v[i] for i, k in enumerate("xyz")},
                **{
                    f"r_est_{k}_m": (np.nan if r_f is None else r_f[i]) for i, k in enumerate("xyz")
                },
                "range_m": float(np.linalg.norm(r)),
                "range_est_m": np.nan if est is None else est.range,
                # the truth the estimate refers to: the middle of its pair's exposures
                "range_epoch_m": float(np.linalg.norm(0.5 * (r + r_prev))),
                **{f"a_{k}_m_s2": a[i] for i, k in enumerate("xyz")},
            }
        )
        r_prev = r
        r, v = cw_step(r, v, a, PERIOD_S)
        t += PERIOD_S
    return rows


def write(rows, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "docking.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    col = {k: np.array([r[k] for r in rows]) for k in rows[0] if k != "mode"}
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(7, 8), layout="constrained")
    a1.plot(col["r_y_m"], col["r_x_m"], label="radial x")
    a1.plot(col["r_y_m"], col["r_z_m"], label="cross-track z")
    a1.set(xlabel="along-track y (m)", ylabel="offset (m)", title="Chaser in the Hill frame")
    a1.legend(fontsize="small")
    a2.plot(col["time_s"], col["range_m"], "-", color="0.5", label="truth")
    a2.plot(col["time_s"], col["range_est_m"], ".", ms=2, label="sensor")
    a2.set(xlabel="time (s)", ylabel="range (m)", yscale="log")
    a2.legend(fontsize="small")
    ok = np.isfinite(col["range_est_m"])
    a3.plot(col["range_m"][ok], 1e3 * (col["range_est_m"] - col["range_epoch_m"])[ok], ".",
            ms=2, label="range error (at the pair's epoch)")  # fmt: skip
    lat = np.hypot(col["r_est_x_m"] - col["r_x_m"], col["r_est_z_m"] - col["r_z_m"])
    a3.plot(col["range_m"], 1e3 * lat, "-", lw=0.8, label="lateral error (filtered)")
    a3.set(xlabel="range (m)", ylabel="error (mm)", xscale="log")
    a3.invert_xaxis()
    a3.legend(fontsize="small")
    fig.savefig(out / "docking.png", dpi=90)
    plt.close(fig)


def arguments(description, *, max_time, out):
    """The options the docking scripts share: the sensor (a server, or one in this process
    with drawn or rendered frames), the start range, time limit, seed and output folder."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--server", help="an avgsim serve endpoint (default: in this process)")
    p.add_argument("--frames", choices=("drawn", "rendered"), default="drawn")
    p.add_argument("--start", type=float, default=100.0, help="separation at start, m")
    p.add_argument("--max-time", type=float, default=max_time)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=out)
    return p


def client_of(args):
    """The sensor the options name: a SensorClient on ``--server``, else a LocalClient."""
    from avgsim.interfaces.client import SensorClient, in_process_client

    return SensorClient(args.server) if args.server else in_process_client(args.frames)


def main(argv=None):
    p = arguments(__doc__.split("\n\n")[0], max_time=240.0, out="docking-out")
    p.add_argument("--end", type=float, default=1.0)
    args = p.parse_args(argv)
    client = client_of(args)
    rows = fly(client, start=args.start, end=args.end, max_time=args.max_time, seed=args.seed)
    client.close()
    write(rows, args.out)
    last = rows[-1]
    summary = {
        "cycles": len(rows),
        "time_s": round(last["time_s"], 1),
        "final_range_m": round(last["range_m"], 3),
        "final_lateral_m": round(math.hypot(last["r_x_m"], last["r_z_m"]), 4),
        "final_closing_m_s": round(last["v_y_m_s"], 4),
        "tracked_cycles": int(sum(np.isfinite(r["range_est_m"]) for r in rows)),
    }
    print(json.dumps(summary))
    return 0 if last["range_m"] <= args.end + 0.2 else 1


if __name__ == "__main__":
    sys.exit(main())
