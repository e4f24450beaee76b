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

from avgsim.calibration import approach
from avgsim.calibration.config import ApproachConfig
from avgsim.calibration.description import default_sensor
from avgsim.client import SensorClient
from avgsim.pipeline import messages as msg
from avgsim.pipeline.iload import spot_iload
from avgsim.serve import SensorService, serve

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


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--cycles", type=int, default=30)
    args = p.parse_args(argv)
    tr = approach(40.0, 10.0, 8.0, seed=1)
    demo = ApproachConfig()
    fast = demo.replace(spp=1, spot_rel_error=0.1, spot_batch_spp=16, sun=False)
    cases = [
        ("rendered, the demo's quality", SensorService(default_sensor(), demo)),
        (
            "rendered, fast (spp 1, spots to 10% in batches of 16, no sun)",
            SensorService(default_sensor(), fast),
        ),
        (
            "drawn spots",
            SensorService(default_sensor().replace(iload=spot_iload()), demo, frames="drawn"),
        ),
    ]
    print(
        "| quality | requests | request median / p99 (ms) | render + compose | flight software "
        "| transport and packets | real-time factor | range error, median (mm) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, service in cases:
        a, err = run(service, args.cycles, tr)
        med, p99 = np.median(a, axis=0), np.percentile(a, 99, axis=0)
        print(
            f"| {name} | {len(a)} | {med[0]:.1f} / {p99[0]:.1f} | {med[1]:.1f} / {p99[1]:.1f} "
            f"| {med[2]:.1f} / {p99[2]:.1f} | {med[3]:.2f} / {p99[3]:.2f} "
            f"| {PERIOD_MS / med[0]:.2f} | {np.median(err):.1f} ({len(err)} reports) |"
        )


if __name__ == "__main__":
    main()
