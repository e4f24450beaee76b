"""Image processing cycle per frame pair, next to OpenCV and a naive scipy.ndimage pipeline.

All three run on the same frames, one core each (cv2.setNumThreads(1); the numba kernels are
serial), in one run. The ratios are what to read: timings on shared machines are noisy.

    .venv/bin/python bench/bench_cycle.py [--repeat N]
"""

import argparse
import statistics
import time

import cv2
import numpy as np
from scipy import ndimage

from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline.synthetic import gaussian_spots, synthetic_frame_pair

SHAPE = (1024, 1024)
THRESHOLD = 12


def sparse_pair(rng):
    """8-20 reflector spots (a few hundred lit pixels), sunlit structure in both exposures."""
    n = rng.integers(8, 21)
    signal = gaussian_spots(
        SHAPE,
        rng.uniform(50, 974, n),
        rng.uniform(50, 974, n),
        sigma=rng.uniform(0.8, 1.6, n),
        total=rng.uniform(800, 3000, n),
    )
    common = np.zeros(SHAPE)
    common[600:700, 100:400] = 90.0
    return synthetic_frame_pair(signal, common=common, offset=3.0, noise_dn=1.5, seed=rng)


def cluttered_pair(rng, fraction=0.05):
    """Random blobs of 1-6 px until about ``fraction`` of the frame is lit."""
    signal = np.zeros(SHAPE)
    lit = 0
    while lit < fraction * signal.size:
        h, w = rng.integers(1, 7, 2)
        y, x = rng.integers(0, SHAPE[0] - h), rng.integers(0, SHAPE[1] - w)
        lit += int(np.count_nonzero(signal[y : y + h, x : x + w] == 0))
        signal[y : y + h, x : x + w] = rng.uniform(40, 200)
    return synthetic_frame_pair(signal, offset=3.0, noise_dn=1.5, seed=rng)


def avgsim_cycle(fg, bg):
    return group_spots(line_segments(fg, bg, THRESHOLD))


def opencv_cycle(fg, bg):
    diff = cv2.subtract(fg, bg)  # saturating: the difference floored at 0
    _, binary = cv2.threshold(diff, THRESHOLD, 255, cv2.THRESH_BINARY)  # > threshold
    return cv2.connectedComponentsWithStats(binary, connectivity=8)


def scipy_cycle(fg, bg):
    diff = np.maximum(fg.astype(np.int16) - bg, 0)
    lit = diff > THRESHOLD
    labels, n = ndimage.label(lit, structure=np.ones((3, 3)))
    idx = np.arange(1, n + 1)
    w = np.where(lit, diff, 0)
    yy, xx = np.indices(fg.shape)
    sums = [ndimage.sum_labels(a, labels, idx) for a in (lit, w, w * xx, w * yy)]
    return sums, ndimage.find_objects(labels)


def best_time(func, pairs, repeat):
    """Median over ``repeat`` passes of the mean time per pair, seconds."""
    for fg, bg in pairs:
        func(fg, bg)  # warm up (numba compile or cache load, allocator)
    passes = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for fg, bg in pairs:
            func(fg, bg)
        passes.append((time.perf_counter() - t0) / len(pairs))
    return statistics.median(passes)


def main(repeat=20, n_frames=8, seed=0):
    cv2.setNumThreads(1)
    rng = np.random.default_rng(seed)
    cases = {
        "sparse": [sparse_pair(rng) for _ in range(n_frames)],
        "cluttered 5%": [cluttered_pair(rng) for _ in range(max(2, n_frames // 4))],
    }
    print(
        f"Image processing cycle, {SHAPE[1]}x{SHAPE[0]} frame pairs, "
        f"threshold {THRESHOLD}, one core"
    )
    print(
        f"{'case':<14}{'lit px':>9}{'spots':>7}{'avgsim ms':>11}{'OpenCV ms':>11}{'scipy ms':>10}"
        f"{'avgsim/OpenCV':>15}{'avgsim/scipy':>14}"
    )
    rows = {}
    for name, pairs in cases.items():
        lit = np.mean([np.count_nonzero(cv2.subtract(f, b) > THRESHOLD) for f, b in pairs])
        spots = np.mean([avgsim_cycle(f, b).size for f, b in pairs])
        t_ours = best_time(avgsim_cycle, pairs, repeat)
        t_cv = best_time(opencv_cycle, pairs, repeat)
        t_sp = best_time(scipy_cycle, pairs, max(3, repeat // 5))
        rows[name] = (t_ours, t_cv, t_sp)
        print(
            f"{name:<14}{lit:>9.0f}{spots:>7.0f}{t_ours * 1e3:>11.3f}{t_cv * 1e3:>11.3f}"
            f"{t_sp * 1e3:>10.2f}{t_ours / t_cv:>15.3f}{t_ours / t_sp:>14.4f}"
        )
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--frames", type=int, default=8)
    args = parser.parse_args()
    main(args.repeat, args.frames)
