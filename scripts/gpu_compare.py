"""The GPU variant against the CPU one: the same layers rendered with each, compared within
their render noise (scripts/gpu_check.sh runs it; docs/interface.md, "The GPU path").

    AVGSIM_VARIANT=cuda_ad_mono .venv/bin/python scripts/gpu_compare.py render cuda.npz
    AVGSIM_VARIANT=llvm_ad_mono .venv/bin/python scripts/gpu_compare.py render llvm.npz
    .venv/bin/python scripts/gpu_compare.py compare llvm.npz cuda.npz

`render` draws the default sensor's scene at a few poses (5, 30 and 150 m, 10 deg of
tilt, the sun at 45 deg) with the variant ``AVGSIM_VARIANT`` names, each reflector's box
to ``SPOT_REL_ERROR`` of render noise, and saves per pose each spot's total electrons per
joule in each laser band and each sun layer's mean over the frame. `compare` reads two
such files: a spot total passes within 4 sigma of the two renders' combined noise (2% of
relative difference at least: the adaptive sampling stops near its target, not at it), a
frame mean within 2%; it prints every row and exits 1 if any fails. Two renders of one
variant with different seeds pass (docs/interface.md); tests/test_gpu_script.py checks
the comparison's rule on files made to differ.
"""

import json
import sys
import time

import numpy as np

#: Poses compared: range (m), tilt (deg), tilt azimuth (deg).
POSES = ((5.0, 10.0, 30.0), (30.0, 10.0, 120.0), (150.0, 10.0, 250.0))
SPOT_REL_ERROR = 0.01
#: A spot total passes within this many sigma of the combined render noise ...
K_SIGMA = 4.0
#: ... or this relative difference, whichever is larger; a frame mean within FRAME_REL.
MIN_REL, FRAME_REL = 0.02, 0.02


def render(path, seed=1):
    """Render the poses with the variant ``AVGSIM_VARIANT`` names and save them."""
    from avgsim.calibration.tasks import scene_electrons, tilted_pose
    from avgsim.render import use_variant
    from avgsim.sim.config import ApproachConfig
    from avgsim.sim.description import default_sensor
    from avgsim.sim.truth import spot_boxes

    variant = use_variant()
    desc = default_sensor()
    cfg = ApproachConfig().replace(spp=2, seed=int(seed))
    out, times = {}, []
    for i, (range_m, tilt, azimuth) in enumerate(POSES):
        R, t = tilted_pose(range_m, tilt, azimuth)
        boxes = spot_boxes(desc, R, t, roles=("srt", "lrt"))
        t0 = time.perf_counter()
        e = scene_electrons(desc, cfg, R, t, boxes, spot_rel_error=SPOT_REL_ERROR)
        times.append(time.perf_counter() - t0)
        for band in ("850", "808"):
            layer = e[f"laser.{band}"]
            out[f"pose{i}_spots_{band}"] = np.array(
                [layer[y0 : y1 + 1, x0 : x1 + 1].sum(dtype=np.float64) for x0, y0, x1, y1 in boxes]
            )
            sun = e.get(f"sun.{band}")
            out[f"pose{i}_sun_{band}"] = np.array(np.nan if sun is None else sun.mean())
    meta = {"variant": variant, "seed": int(seed), "render_s": times, "poses": POSES}
    np.savez(path, meta=json.dumps(meta), **out)
    print(f"{variant}: rendered {len(POSES)} poses in {', '.join(f'{s:.1f}' for s in times)} s")


def compare(path_a, path_b):
    """Rows of (pose, quantity, a, b, passed); every spot total and frame mean."""
    a, b = np.load(path_a), np.load(path_b)
    if set(a.files) != set(b.files):
        raise SystemExit(f"gpu_compare: {path_a} and {path_b} hold different poses or spots")
    rows = []
    for key in sorted(k for k in a.files if k != "meta"):
        va, vb = np.atleast_1d(a[key]).astype(float), np.atleast_1d(b[key]).astype(float)
        if va.shape != vb.shape:
            raise SystemExit(
                f"gpu_compare: {key} has {va.size} values in one file, {vb.size} in the other"
            )
        spots = "_spots_" in key
        for j, (x, y) in enumerate(zip(va, vb, strict=True)):
            if not (np.isfinite(x) and np.isfinite(y)):
                ok = np.isnan(x) and np.isnan(y)
            elif spots:
                sigma = SPOT_REL_ERROR * np.sqrt(x**2 + y**2)
                ok = abs(x - y) <= max(K_SIGMA * sigma, MIN_REL * max(abs(x), abs(y)))
            else:
                ok = abs(x - y) <= FRAME_REL * max(abs(x), abs(y), 1e-30)
            rows.append((key + (f"[{j}]" if spots else ""), x, y, bool(ok)))
    return rows


def main(argv):
    if len(argv) >= 3 and argv[1] == "render":
        render(argv[2], seed=int(argv[3]) if len(argv) > 3 else 1)
        return 0
    if len(argv) == 4 and argv[1] == "compare":
        rows = compare(argv[2], argv[3])
        for key, x, y, ok in rows:
            rel = (
                abs(x - y) / max(abs(x), abs(y), 1e-30)
                if np.isfinite(x) and np.isfinite(y)
                else 0.0
            )
            print(f"{'ok  ' if ok else 'FAIL'} {key:24s} {x:12.5g} {y:12.5g} ({100 * rel:.2f}%)")
        failed = sum(not r[3] for r in rows)
        print(f"gpu_compare: {len(rows) - failed} of {len(rows)} within the render noise")
        return 1 if failed else 0
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
