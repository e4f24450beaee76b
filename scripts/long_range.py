"""Rendered Acquisitions beyond the OCT's last range against ``avgsim envelope``'s
prediction (docs/oct.md, "Beyond 300 m"): per range, random attitudes inside the tilt
envelope, the sun at each phase, the scene of the OCT (MLI face, black plates), one
Acquisition cycle each (``calibration.tasks.acquire``: rendered, the sensor's ILOAD).

    .venv/bin/python scripts/long_range.py [--sensor oe] [--ranges 250,300,...]
        [--poses 8] [--phases 0,45] [--vary KEY=VALUE] [--seed 1] [--workers 2]

Prints a Markdown table: per range and phase, how often the LRT's reflectors are seen
(all four), how often an SRT spot beside them is, how often the LRT is acquired (its
pattern recognised with its SRT companion) and the pose is right, and the LRT's dimmest
rendered peak (difference DN: min / median / max) beside the envelope's worst- and
best-phase peak at the tilt envelope's edge. ``--vary`` renders and flies a changed
description (``calibration.envelope.vary_sensor``), the ILOAD's table unchanged.
"""

import argparse
import math
import multiprocessing as mp

import numpy as np

from avgsim.calibration.envelope import envelope, vary_sensor
from avgsim.calibration.oct_table import envelope_draw
from avgsim.calibration.tasks import acquire
from avgsim.sim.description import load_sensor


def _one(args):
    sensor_dict, r, phase, seed, max_tilt = args
    tilt, azimuth, roll = envelope_draw(seed, max_tilt, 180.0)
    out = acquire(r, tilt, azimuth, roll, seed=seed, sensor=sensor_dict, sun_phase_deg=phase)
    return r, phase, out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sensor", default="oe")
    p.add_argument("--ranges", default="250,300,350,400,450,500")
    p.add_argument("--poses", type=int, default=8)
    p.add_argument("--phases", default="0,45")
    p.add_argument("--vary", default=None, help="KEY=VALUE")
    p.add_argument("--max-tilt-deg", type=float, default=15.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    sensor = load_sensor(a.sensor)
    if a.vary:
        key, value = a.vary.split("=")
        sensor, _ = vary_sensor(sensor, key, float(value))
    ranges = [float(x) for x in a.ranges.split(",")]
    phases = [float(x) for x in a.phases.split(",")]
    jobs = [
        (sensor.to_dict(), r, ph, a.seed * 100_003 + 1_000 * i + k, a.max_tilt_deg)
        for i, r in enumerate(ranges)
        for ph in phases
        for k in range(a.poses)
    ]
    ctx = mp.get_context("spawn")
    with ctx.Pool(a.workers) as pool:
        results = pool.map(_one, jobs, chunksize=1)
    gain = sensor.imager.gain
    env = envelope(sensor, ranges_m=ranges, tilt_deg=a.max_tilt_deg)
    print(f"Sensor: {sensor.provenance()}" + (f"; {a.vary}" if a.vary else ""))
    print(f"{a.poses} attitudes a range and phase (tilt to {a.max_tilt_deg:g} deg, any roll)\n")
    print(
        "| range (m) | sun phase (deg) | LRT all seen | SRT seen | LRT acquired | right pose | "
        "LRT dimmest peak, DN (min / median / max) | envelope peak, DN (worst / best) | "
        "threshold (DN) | envelope: LRT tracked / acquired |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in ranges:
        e = env.sel(range_m=r, role="lrt")
        for ph in phases:
            rows = [o for rr, pp, o in results if rr == r and pp == ph]
            n = len(rows)
            lrt_all = sum(o["lrt_seen"] >= 4 for o in rows)
            srt = sum(o["srt_seen"] >= 1 for o in rows)
            found = sum(o["lrt_found"] for o in rows)
            right = sum(o["lrt_correct"] for o in rows)
            peaks = np.array([o["lrt_peak_min_dn"] for o in rows], float)
            peaks = peaks[np.isfinite(peaks)]
            stats = (
                " / ".join(f"{v:.0f}" for v in np.percentile(peaks, [0, 50, 100]))
                if peaks.size
                else "-"
            )
            # the envelope's peaks are at full power and its cap: scaled to the ILOAD's
            # settings at the range (its last row beyond the table)
            st = sensor.iload.oct.at(r)
            scale = (
                st.fg_power_w
                * st.exposure_s
                / (float(env["power_w"]) * float(env["exposure_cap_s"].sel(range_m=r)))
            )
            worst = float(e["peak_e_worst"]) * gain * scale
            best = float(e["peak_e_best"]) * gain * scale
            print(
                f"| {r:g} | {ph:g} | {lrt_all}/{n} | {srt}/{n} | {found}/{n} | {right}/{n} | "
                f"{stats} | {worst:.0f} / {best:.0f} | {st.threshold_dn} | "
                f"{'yes' if bool(e['tracked']) else 'no'} / "
                f"{'yes' if bool(e['acquired']) else 'no'} |"
            )
    wrong = [(r, ph, o) for r, ph, o in results if o["lrt_found"] and not o["lrt_correct"]]
    if wrong:
        print("\nLRT found with its pose outside the bounds (tasks.pose_correct):\n")
        print("| range (m) | phase (deg) | range error | attitude error (deg) | its bound (deg) | "
              "bearing error (deg) | its bound (deg) |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for r, ph, o in wrong:
            print(
                f"| {r:g} | {ph:g} | {100 * o['range_error_rel']:+.2f}% | "
                f"{o['attitude_error_deg']:.2f} | {o['attitude_crlb_deg']:.2f} | "
                f"{o['bearing_error_deg']:.4f} | {o['bearing_crlb_deg']:.4f} |"
            )
    return 0 if all(math.isfinite(r) for r in ranges) else 1


if __name__ == "__main__":
    raise SystemExit(main())
