"""Lockstep latency of `avgsim serve` in Track, against the 100 ms of a 10 Hz cycle.

A server in a thread on loopback, a client stepping it along the demo's approach (after
Acquisition, only Track cycles are timed): per request, the render and compose, the flight
software and the rest (transport, JSON, packets) as the client sees it; median and 99th
percentile, and the real-time factor (100 ms over the median request). Three qualities in
one run: the demo's (rendered, `ApproachConfig()`), a faster rendered one (1 ray per pixel
away from the spots, the spots' totals to 10% render noise in batches of 16 rays per pixel,
no sun layers), and drawn spots (the flight logic alone). Timings on shared machines are
noisy; the split and the ratios are what to read.

    .venv/bin/python bench/bench_serve.py [--cycles N]
"""

import argparse
import threading
import time

import numpy as np

from avgsim.interfaces.client import SensorClient, in_process_client
from avgsim.interfaces.serve import serve
from avgsim.pipeline import messages as msg
from avgsim.sim import approach
from avgsim.sim.config import ApproachConfig

PERIOD_MS = 100.0


def run(service, cycles, tr):
    stop, ep = threading.Event(), []
    th = threading.Thread(
        target=serve, args=(service, "tcp://127.0.0.1:*"),
        kwargs={"stop": stop, "on_bound": ep.append}, daemon=True,
    )  # fmt: skip
    th.start()
    while not ep:
        time.sleep(0.01)
    rows, errors = [], []
    with SensorClient(ep[0], timeout_s=120) as c:
        reply = c.step(commands=[msg.AcquisitionCommand(range_estimate=float(tr.range(tr.start)))])
        t = reply.time_s
        while len(rows) < cycles and tr.start + t <= tr.end:
            t0 = time.perf_counter()
            reply = c.step(pose=tr(tr.start + t))
            total = 1e3 * (time.perf_counter() - t0)
            if reply.imaged is not None and reply.mode == "track" and t > 0.5:
                r, f = reply.timing["render_compose_ms"], reply.timing["flight_software_ms"]
                rows.append((total, r, f, total - r - f))
                for resp in reply.responses:
                    if isinstance(resp, msg.TrackResponse):
                        # the range against the truth: a report averages its two cycles,
                        # so it is of the time between them, half a period before its own
                        v = resp.lrt if resp.lrt.found else resp.srt
                        if v.found:
                            at = resp.time - 0.5 * PERIOD_MS / 1e3
                            truth = np.linalg.norm(tr(tr.start + at)[1])
                            errors.append(1e3 * abs(v.range - truth))
            t = reply.time_s
    stop.set()
    th.join()
    return np.array(rows), np.array(errors)


#: name, frames, configuration changes from the demo's
CASES = [
    ("rendered, the demo's quality", "rendered", {}),
    (
        "rendered, fast (spp 1, spots to 10% in batches of 16, no sun)",
        "rendered",
        {"spp": 1, "spot_rel_error": 0.1, "spot_batch_spp": 16, "sun": False},
    ),
    ("drawn spots", "drawn", {}),
]


def case(index, cycles):
    """One quality's rows, in this process: (median, p99) of each column and the range
    error."""
    _, frames, changes = CASES[index]
    service = in_process_client(frames, config=ApproachConfig().replace(**changes)).service
    a, err = run(service, cycles, approach(40.0, 10.0, 8.0, seed=1))
    return {
        "n": len(a),
        "median": np.median(a, axis=0).tolist(),
        "p99": np.percentile(a, 99, axis=0).tolist(),
        "error_mm": float(np.median(err)),
        "reports": len(err),
    }


def main(argv=None):
    import json
    import subprocess
    import sys

    p = argparse.ArgumentParser()
    p.add_argument("--cycles", type=int, default=30)
    p.add_argument("--case", type=int, help=argparse.SUPPRESS)  # one case, as JSON
    args = p.parse_args(argv)
    if args.case is not None:
        print(json.dumps(case(args.case, args.cycles)))
        return
    print(
        "| quality | requests | request median / p99 (ms) | render + compose | flight software "
        "| transport and packets | real-time factor | range error, median (mm) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for k, (name, _, _) in enumerate(CASES):
        # Each quality in a process of its own: Dr.Jit traces a virtual call (a BSDF, an
        # emitter) over every live instance of its kind, so one service's scenes alive
        # beside another's make the other's launches slower (110 against 76 ms measured).
        out = subprocess.run(
            [sys.executable, __file__, "--case", str(k), "--cycles", str(args.cycles)],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        r = json.loads(out.stdout.strip().splitlines()[-1])
        med, p99 = r["median"], r["p99"]
        print(
            f"| {name} | {r['n']} | {med[0]:.1f} / {p99[0]:.1f} | {med[1]:.1f} / {p99[1]:.1f} "
            f"| {med[2]:.1f} / {p99[2]:.1f} | {med[3]:.2f} / {p99[3]:.2f} "
            f"| {PERIOD_MS / med[0]:.2f} | {r['error_mm']:.1f} ({r['reports']} reports) |"
        )


if __name__ == "__main__":
    main()
