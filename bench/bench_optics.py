"""Imager: time to compose a 1024x1024 foreground/background pair from radiance layers.

Four layers (laser and sun at both bands), the default CMV12000-class imager and camera,
one core. numpy's own normal generator is timed for scale: a pair needs two million draws.

    .venv/bin/python bench/bench_optics.py
"""

import statistics
import time

import numpy as np

from avgsim.optics.camera import CameraModel
from avgsim.optics.imager import ImagerModel


def main(repeat=10):
    cam, im = CameraModel.default(), ImagerModel()
    rng = np.random.default_rng(0)
    L = rng.uniform(0, 1e-2, (1024, 1024)).astype(np.float32)
    layers = {"laser.850": L, "laser.808": 0.01 * L, "sun.850": 0.3 * L, "sun.808": 0.35 * L}
    kw = dict(fg_power_w=1.0, bg_power_w=1.0, exposure_s=1e-3)
    im.frame_pair(layers, cam, **kw)  # compile / cache the fixed patterns and solid angles

    def best(f):
        ts = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        return min(ts), statistics.median(ts)

    pair = best(lambda: im.frame_pair(layers, cam, **kw))
    normals = best(lambda: rng.standard_normal((1024, 1024), dtype=np.float32))
    print("Imager frame pair, 1024x1024, 4 radiance layers, one core (best | median, ms)")
    print(
        f"  frame pair:                {pair[0] * 1e3:7.2f} | {pair[1] * 1e3:7.2f}"
        "   (target < 20 ms)"
    )
    print(
        f"  for scale, numpy's generator alone: {normals[0] * 1e3:.2f} ms per 1M float32 normals;"
        f" the pair's 2M draws that way would be {2 * normals[0] / pair[0]:.0%} of avgsim's pair"
    )
    return {"pair_s": pair[0], "normals_s": normals[0]}


if __name__ == "__main__":
    main()
