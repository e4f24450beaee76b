"""Flight sensor cycle times: Track (ROI segments -> spots -> pose) and Acquisition (20 spots).

Frames are made beforehand by SpotFrameSource and replayed (not timed); each cycle's time
is the sensor's own work on one frame pair, on one core.

    .venv/bin/python bench/bench_sensor.py
"""

import dataclasses
import statistics
import time

import numpy as np

from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import matrix_from_euler_pyr
from avgsim.pipeline.iload import spot_iload
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource


def _glints(n):
    def extras(t, rng):
        return (
            rng.uniform(0, 1023, n),
            rng.uniform(0, 1023, n),
            rng.uniform(500, 3000, n),
            np.ones(n, bool),
        )

    return extras


def _recorded(il, source, pose, command, cycles):
    """Frames a first sensor asks for (the truth ``pose(time)``), for replay."""
    s = Sensor(il)
    s.command(command)
    frames = []
    for _ in range(cycles):
        request = s.request()
        fg, bg = source(request, pose(request.time))
        s.step(fg, bg)
        frames.append((fg, bg))
    return frames


def _timed(il, command, frames, centroid="moments"):
    """Replay recorded frames into a fresh sensor; per-cycle times and responses."""
    s = Sensor(il, centroid=centroid)
    s.command(command)
    out = []
    for fg, bg in frames:
        t0 = time.perf_counter()
        responses = s.step(fg, bg)
        out.append((time.perf_counter() - t0, s.mode, responses))
    return out


def main(cycles=60):
    il = spot_iload()  # drawn spots: the OCT that suits them
    R = matrix_from_euler_pyr(0.08, -0.05, 0.3)

    def pose(t):
        return R, np.array([50.0 - 0.5 * t, 0.3, -0.2])

    # Frames are made first and replayed, so that the timing is the sensor's alone.
    # Acquisition with ~20 candidate spots: the reflector spots and 15 glints, the range
    # estimate 40% off so that the search runs to its end every cycle.
    acq_cmd = msg.AcquisitionCommand(range_estimate=50.0 / 1.4)
    frames = _recorded(il, SpotFrameSource(il, extras=_glints(15), seed=1), pose, acq_cmd, 20)
    _timed(il, acq_cmd, frames[:2])  # compile / load kernels
    rows = _timed(il, acq_cmd, frames)
    acq = [dt for dt, _, _ in rows]
    n_spots = rows[-1][2][0].n_spots

    trk_cmd = msg.AcquisitionCommand(range_estimate=50.0)
    frames = _recorded(
        il, SpotFrameSource(il, extras=_glints(12), seed=2), pose, trk_cmd, cycles + 1
    )
    rows = _timed(il, trk_cmd, frames)
    # Track cycles only (a glint on a reflector can cost a cycle of re-acquisition).
    track = [
        (dt, out)
        for (dt, mode, out), (_, before, _) in zip(rows[1:], rows[:-1], strict=True)
        if before == "track" and mode == "track"
    ]
    imaging = [dt for dt, out in track if not out]
    solving = [dt for dt, out in track if out]
    med = statistics.median
    per_cycle = 0.5 * (med(imaging) + med(solving))
    print("Flight sensor cycles, one core, replayed frames (median over cycles)")
    print(
        f"  Acquisition, {n_spots} spots, full 1024x1024 frame: {med(acq) * 1e3:7.3f} ms"
        f"   (target < 20 ms: {med(acq) / 0.020:.2f} of it)"
    )
    print(
        f"  Track, imaging-only 10 Hz cycle (ROI segments -> spots): {med(imaging) * 1e3:7.3f} ms"
    )
    print(f"  Track, 10 Hz cycle with pattern check and pose:     {med(solving) * 1e3:7.3f} ms")
    print(
        f"  Track, mean per 10 Hz cycle:                        {per_cycle * 1e3:7.3f} ms"
        f"   (target < 1 ms: {per_cycle / 0.001:.2f} of it)"
    )
    # The same Track frames through ILOADs with the corrections of docs/distortion.md: a
    # centroid correction of both targets (32 range rows, 2 harmonics), eq 4's radial
    # polynomial, an eq 4 grid (7 x 7 control points) and the corner-cube correction of
    # both targets (apparent points with the near-field fan, three solves more a target),
    # against the plain ILOAD, in turns so that drift cancels; and the fitted (Gaussian)
    # centroid estimator.
    from avgsim.calibration.cube_distortion import corrected_iload
    from avgsim.pipeline import CentroidCorrection, GridCorrection, RadialCorrection
    from avgsim.scenes import CornerCube

    cubes = il
    for role in ("srt", "lrt"):
        radius = 0.5 * getattr(il, role).reflector_diameter
        cubes = corrected_iload(cubes, role, CornerCube(radius, kind="solid_metal"), 1.0)

    rng = np.random.default_rng(0)
    ranges = np.geomspace(5.0, 300.0, 32)
    centroid = {
        role: CentroidCorrection(ranges, *rng.normal(0.0, 0.02, (2, 32, 5)))
        for role in ("srt", "lrt")
    }
    grid = GridCorrection(-512.0, -512.0, 256.0, *rng.normal(0.0, 0.3, (2, 7, 7)))
    # the same tables with every row's fixed-width fit calibrated (the drawn spots' width)
    fitted = {
        role: CentroidCorrection(c.range_m, c.x, c.y, np.full(c.range_m.size, 1.2))
        for role, c in centroid.items()
    }
    variants = {
        "plain": il,
        "centroid": il.replace(centroid=centroid),
        "fixed-width fit": il.replace(centroid=fitted),
        "eq 4 radial": il.replace(
            imager=dataclasses.replace(il.imager, correction=RadialCorrection(0.05))
        ),
        "eq 4 grid": il.replace(imager=dataclasses.replace(il.imager, correction=grid)),
        "corner-cube": cubes,
    }
    # per variant, the smallest of 7 rounds' mean Track cycle: the machine's interference
    # only adds
    cycle = {name: [] for name in (*variants, "gaussian")}
    for _ in range(7):
        for name in cycle:
            iload, estimator = (
                variants.get(name, il),
                "gaussian" if name == "gaussian" else "moments",
            )
            rows = _timed(iload, trk_cmd, frames, estimator)
            times = [dt for (dt, mode, _), (_, before, _) in zip(rows[1:], rows[:-1],
                     strict=True) if before == "track" and mode == "track"]  # fmt: skip
            cycle[name].append(statistics.mean(times))
    base = min(cycle["plain"])
    for name in ("centroid", "fixed-width fit", "eq 4 radial", "eq 4 grid", "corner-cube",
                 "gaussian"):  # fmt: skip
        extra = min(cycle[name]) - base
        what = {"gaussian": "fitted Gaussian centroids",
                "fixed-width fit": "the correction's fixed-width fit"}.get(
            name, f"the {name} correction")  # fmt: skip
        # the 0.2 ms of the centroid-bias issue applies to its corrections and estimator;
        # the corner-cube correction (the shipped ILOAD flies it) is reported against plain
        target = "" if name == "corner-cube" else f"; target <= 0.2 ms: {extra / 2e-4:.2f} of it"
        print(
            f"  Track with {what}: {extra * 1e3:+7.3f} ms a cycle "
            f"({min(cycle[name]) / base:.2f} x plain{target})"
        )
    return {
        "acquisition_s": med(acq),
        "track_imaging_s": med(imaging),
        "track_solving_s": med(solving),
    }


if __name__ == "__main__":
    main()
