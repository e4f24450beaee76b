"""The analytic envelope against one rendered point (docs/envelope.md).

``calibration.envelope.envelope`` on the default sensor over its default grid (200 ranges,
1-1000 m) for 5 values of ``laser.power_w`` (1,000 range points per target), against
``render_point`` at 30 m (the two targets on their sunlit plates, ``render_layers`` with
adaptive spots at 2% render noise, the way ``--check`` renders), in the same process.

Each is run once to warm up (imports, Mitsuba's kernels), then timed as the best of three;
the first, cold call is printed too. The issue's target: the 5 x 200 envelope under 10 s
on two cores.

    .venv/bin/python bench/bench_envelope.py
"""

import time

import numpy as np

from avgsim.calibration.envelope import DEFAULT_RANGES_M, envelope, render_point
from avgsim.sim.description import default_sensor

POWERS_W = (5.0, 10.0, 20.0, 40.0, 80.0)
RENDER_RANGE_M = 30.0


def timed(f, repeat=3):
    """(the first call's seconds, the best of ``repeat`` more)."""
    t0 = time.perf_counter()
    f()
    cold = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return cold, best


def main():
    sensor = default_sensor()
    n = len(DEFAULT_RANGES_M) * len(POWERS_W)
    env_cold, env = timed(lambda: envelope(sensor, vary=("laser.power_w", POWERS_W)))
    point_cold, point = timed(lambda: render_point(sensor, RENDER_RANGE_M))
    print("| what | points | first call (s) | best of 3 (s) | per point (ms) |")
    print("|---|---|---|---|---|")
    print(
        f"| envelope, {len(DEFAULT_RANGES_M)} ranges x {len(POWERS_W)} laser.power_w | {n} | "
        f"{env_cold:.2f} | {env:.3f} | {1e3 * env / n:.2f} |"
    )
    print(
        f"| render_point at {RENDER_RANGE_M:g} m | 1 | {point_cold:.2f} | {point:.3f} | "
        f"{1e3 * point:.0f} |"
    )
    print()
    print(
        f"The whole {len(DEFAULT_RANGES_M)} x {len(POWERS_W)} envelope costs "
        f"{env / point:.2f} rendered points; one analytic point is "
        f"{point / (env / n):.0f}x cheaper than one rendered (target: envelope < 10 s)."
    )


if __name__ == "__main__":
    main()
