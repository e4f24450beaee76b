"""The closed-loop approach: the flight sensor flies a trajectory on rendered frames.

``run_approach`` is the main job: cycle by cycle on the simulated clock the sensor says
what it wants (OCT settings, ROIs in Track), the renderer produces the layers for the pose
at that time, the imager composes the commanded pair, and the sensor steps. The run starts
in Standby and commands Acquisition with a range estimate, as a host computer would.
Every cycle becomes a row of truth against estimate (``COLUMNS``); the output folder gets
the table, selected frames and layers, the trajectory, the inputs and a summary
(docs/approach.md).
"""

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from avgsim.calibration.bound import (
    CENTROID_SIGMA_PX,
    crlb_row,
    cycle_sigmas,
    ideal_pair_error,
    pair_sigma,
)
from avgsim.calibration.plots import approach_plots
from avgsim.calibration.summary import summary_markdown
from avgsim.files import atomic_path, toml_value, write_text
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import euler_pyr_from_matrix, rotation_angle
from avgsim.pipeline.azel import azel_from_v_sensor
from avgsim.pipeline.frames import write_png
from avgsim.pipeline.iload import SRT_PREFERRED_BELOW_M
from avgsim.provenance import versions
from avgsim.sim.host import fly, select_target
from avgsim.sim.truth import pose_wrong

__all__ = [
    "COLUMNS",
    "ApproachResult",
    "cycle_row",
    "run_approach",
    "spot_crop",
    "write_run_inputs",
]

#: Columns of the per-cycle table; angles in degrees, lengths in metres, errors estimate
#: minus truth (attitude_error_deg: the angle of R_est R_true^T). ``time_s`` is the cycle's
#: exposure, ``epoch_s`` the time the truth columns (and the estimate) refer to: a Track
#: response solves the Az/El averaged over its pair of 10 Hz cycles, so its epoch is the
#: middle of the pair's exposures.
COLUMNS = (
    "cycle",
    "time_s",
    "epoch_s",
    "mode",
    "target",
    "found",
    "confidence",
    "n_spots",
    "tolerance_angle_deg",
    "range_true_m",
    "range_est_m",
    "range_error_m",
    "azimuth_true_deg",
    "azimuth_est_deg",
    "elevation_true_deg",
    "elevation_est_deg",
    "pitch_true_deg",
    "pitch_est_deg",
    "yaw_true_deg",
    "yaw_est_deg",
    "roll_true_deg",
    "roll_est_deg",
    "attitude_error_deg",
    "range_crlb_m",
    "attitude_crlb_deg",
    "centroid_sigma_px",
    "render_sigma_px",
    "range_ideal_error_m",
    "attitude_ideal_error_deg",
    "wrong_pose",
    "host_range_command_m",
)


def cycle_row(
    cycle, time_s, epoch_s, mode, responses, R_true, t_true, *, srt_below_m=SRT_PREFERRED_BELOW_M
):
    """One table row: the truth at ``epoch_s``, and the estimate of the cycle's
    Track response (the SRT's row when it is found and the LRT's is not, or when the range
    is below ``srt_below_m``; the LRT's otherwise)."""
    az, el = azel_from_v_sensor(t_true)
    pyr = np.degrees(euler_pyr_from_matrix(R_true))
    rng = float(np.linalg.norm(t_true))
    row = dict.fromkeys(COLUMNS, math.nan)
    row.update(
        cycle=cycle,
        time_s=time_s,
        epoch_s=epoch_s,
        mode=mode,
        target="",
        found=0,
        confidence=0,
        range_true_m=rng,
        azimuth_true_deg=math.degrees(az),
        elevation_true_deg=math.degrees(el),
        pitch_true_deg=pyr[0],
        yaw_true_deg=pyr[1],
        roll_true_deg=pyr[2],
        wrong_pose=0,
    )
    track = [r for r in responses if isinstance(r, msg.TrackResponse)]
    acq = [r for r in responses if isinstance(r, msg.AcquisitionResponse)]
    if acq:
        row["n_spots"] = acq[-1].n_spots
        row["found"] = int(acq[-1].srt_found or acq[-1].lrt_found)
    chosen = select_target(track[-1], srt_below_m) if track else None
    if chosen is None:
        return row
    role, est = chosen
    R_est = est.R_sensor_target
    pyr_est = np.degrees(euler_pyr_from_matrix(R_est))
    att_err = math.degrees(float(rotation_angle(R_est, R_true)))
    row.update(
        target=role,
        found=1,
        confidence=int(est.confidence),
        n_spots=est.n_spots,
        tolerance_angle_deg=math.degrees(est.tolerance_angle),
        range_est_m=est.range,
        range_error_m=est.range - rng,
        azimuth_est_deg=math.degrees(est.azimuth),
        elevation_est_deg=math.degrees(est.elevation),
        pitch_est_deg=pyr_est[0],
        yaw_est_deg=pyr_est[1],
        roll_est_deg=pyr_est[2],
        attitude_error_deg=att_err,
        wrong_pose=int(est.confidence and pose_wrong(abs(est.range - rng) / rng, att_err)),
    )
    return row


def spot_crop(fg, bg, iload, role, R_true, t_true, *, pad=6):
    """The clipped difference image (fg - bg, uint8) around ``role``'s reflectors at the
    truth: a square holding every projected reflector plus ``pad`` pixels and the spot
    radius; None when no reflector falls inside the frame."""
    target = getattr(iload, role)
    x, y = target.project(R_true, t_true, iload.imager)
    inside = (x >= 0) & (x < fg.shape[1]) & (y >= 0) & (y < fg.shape[0])
    if not inside.any():
        return None
    r = pad + target.image_radius_px(iload.imager.fl, float(np.linalg.norm(t_true)))
    half = int(np.ceil(max(np.ptp(x[inside]), np.ptp(y[inside])) / 2 + r))
    cx, cy = (int(np.rint(np.mean(v[inside]))) for v in (x, y))
    x0, x1 = max(cx - half, 0), min(cx + half + 1, fg.shape[1])
    y0, y1 = max(cy - half, 0), min(cy + half + 1, fg.shape[0])
    d = fg[y0:y1, x0:x1].astype(np.int16) - bg[y0:y1, x0:x1]
    return np.clip(d, 0, 255).astype(np.uint8)


@dataclass
class ApproachResult:
    """What a run produced: the per-cycle rows, timings, and whether it was interrupted."""

    rows: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    crops: list = field(default_factory=list)  # (cycle, range_m, role, difference image)
    interrupted: bool = False
    out: Path | None = None
    summary: str | None = None  # summary.md's text, when the run wrote one

    def column(self, name):
        return np.array([r[name] for r in self.rows])


def write_parquet(path, rows):
    """The per-cycle table as Parquet (typed columns: ``mode`` and ``target`` strings,
    flags and counts integers, the rest float64)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    text = ("mode", "target")
    ints = ("cycle", "found", "confidence", "wrong_pose")
    arrays = {}
    for k in COLUMNS:
        v = [r[k] for r in rows]
        if k in text:
            arrays[k] = pa.array(v, pa.string())
        elif k in ints:
            arrays[k] = pa.array(v, pa.int64())
        else:
            arrays[k] = pa.array(np.asarray(v, float), pa.float64())
    with atomic_path(path) as tmp:
        pq.write_table(pa.table(arrays), tmp)


def write_table(path, rows):
    """The per-cycle table as CSV (``COLUMNS``; NaN where a cycle has no estimate)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in r.items()})


def run_approach(
    trajectory,
    source,
    sensor,
    *,
    range_estimate=None,
    max_cycles=None,
    out=None,
    save_every=0,
    progress=None,
    centroid_sigma_px=None,
    host=None,
    title=None,
    notes=(),
    finishing=None,
):
    """Fly ``trajectory`` with ``sensor`` on frames from ``source``.

    Parameters
    ----------
    trajectory : avgsim.calibration.Trajectory
        The truth; the run ends at its last sample (or after ``max_cycles``).
    source : callable
        ``source(request, pose) -> (fg, bg)``: a RenderedFrameSource (or any frame
        source, ``sim.host.fly``).
    sensor : avgsim.pipeline.sensor.Sensor
        In Standby; the run commands Acquisition.
    range_estimate : float, optional
        The host's range estimate for the Acquisition command (default: the true range at
        the start).
    out : path, optional
        Output folder: ``cycles.csv`` (rewritten as the run goes, so an interrupted run
        leaves a valid table), ``cycles.parquet`` and the plots (``range.png``,
        ``errors.png``, ``modes.png``) at the end, ``frames/`` (PNG pairs, and the layers
        as EXR when the source keeps them, every ``save_every`` cycles; 0: none).
    progress : callable, optional
        ``progress(cycle, time_s, mode)`` after each cycle.
    centroid_sigma_px : float, optional
        The centroid noise per axis and exposure the Cramer-Rao columns assume
        (``crlb_row``). Default: each cycle's, each spot's own in the frames
        (``cycle_sigmas``: its frame noise redrawn by the source's ``noise_draws``, and its
        render noise; a source without ``noise_draws`` gets ``CENTROID_SIGMA_PX``); the
        table's ``centroid_sigma_px`` is the mean over the target's spots.
    host : HostModel, optional
        When and with what range the host re-sends Acquisition commands (default
        ``HostModel()``: after 10 cycles in Acquisition, its range 5% off at 1 sigma);
        ``HostModel(0)`` never re-sends. A cycle after which the host commanded carries the
        commanded range in ``host_range_command_m``.
    title, notes : str, sequence of str, optional
        With ``out``: also write ``summary.md`` (calibration.summary.summary_markdown) under
        this title, with these notes and the wall time.
    finishing : callable, optional
        Called once the cycles end (done or interrupted), before the files are written (the
        command line stops signals from interrupting the writing there).

    Returns
    -------
    ApproachResult
    """

    if sensor.mode != "standby":
        raise ValueError(f"run_approach(): the sensor is in {sensor.mode} mode; expected standby")
    est = float(trajectory.range(trajectory.start)) if range_estimate is None else range_estimate
    sensor.command(msg.AcquisitionCommand(range_estimate=est))
    out = None if out is None else Path(out)
    if out is not None:
        (out / "frames").mkdir(parents=True, exist_ok=True)
    result = ApproachResult(out=out)
    t_wall = time.perf_counter()
    timing = {"render_compose_s": 0.0, "pipeline_s": 0.0}
    cycle = 0
    t_prev = None
    fixed_sigma = centroid_sigma_px is not None or not hasattr(source, "noise_draws")
    truth = getattr(source, "truth", None) or getattr(source, "iload", None) or sensor.iload
    previous = {}  # role -> the last cycle's spot noise (a Track response averages a pair)
    try:
        for c in fly(sensor, source, trajectory, host=host, max_cycles=max_cycles):
            timing["render_compose_s"] += c.frames_s
            timing["pipeline_s"] += c.flight_s
            fg, bg, t_abs, mode = c.fg, c.bg, c.time_s, c.mode
            paired = c.track is not None
            R, t = trajectory(c.epoch_s)
            row = cycle_row(cycle, t_abs, c.epoch_s, mode, c.responses, R, t)
            role = row["target"] or (
                "srt" if row["range_true_m"] < SRT_PREFERRED_BELOW_M else "lrt"
            )
            if fixed_sigma:
                sigma = CENTROID_SIGMA_PX if centroid_sigma_px is None else centroid_sigma_px
            else:
                # the noise of each spot in this pair, at the pose the frames were made at;
                # a Track response averages its pair: the RMS of its two cycles' noise
                t3 = time.perf_counter()
                # the flown ILOAD's fixed-width fit, where the reference estimator flies it
                flown = sensor.iload if sensor.centroid == "moments" else None
                seen = cycle_sigmas(fg, bg, c.request, source, truth, *c.pose, flown)
                timing["bound_s"] = timing.get("bound_s", 0.0) + time.perf_counter() - t3
                frame, rendered = seen[role]
                first = previous.get(role) if paired else None
                first = (frame, rendered) if first is None else first  # alike, if unknown
                total = pair_sigma(np.hypot(*first), np.hypot(frame, rendered))
                sigma = np.sqrt(2.0) * total  # per exposure, as the column gives it
                finite = np.isfinite(total)
                if finite.any():
                    render = np.sqrt(2.0) * pair_sigma(first[1], rendered)
                    row["render_sigma_px"] = float(np.mean(render[finite]))
                previous = seen
            row.update(
                crlb_row(sensor.iload, role, R, t, np.asarray(sigma) / np.sqrt(2.0), exposures=1)
            )
            finite = np.isfinite(np.asarray(sigma, float))
            if finite.any():
                row["centroid_sigma_px"] = float(np.mean(np.asarray(sigma, float)[finite]))
            if row["target"]:
                first = t_prev if paired and t_prev is not None else t_abs
                exposures = [trajectory(first), trajectory(t_abs)]
                row.update(ideal_pair_error(sensor.iload, role, exposures, R, t))
            if c.command is not None:  # the host re-sent Acquisition after this cycle
                row["host_range_command_m"] = c.command.range_estimate
            result.rows.append(row)
            t_prev = t_abs
            if cycle % (save_every or 10) == 0:
                crop = spot_crop(fg, bg, sensor.iload, role, R, t)
                if crop is not None:
                    result.crops.append((cycle, row["range_true_m"], role, crop))
            saved = out is not None and save_every and cycle % save_every == 0
            if saved:
                write_png(out / "frames" / f"cycle{cycle:05d}_fg.png", fg)
                write_png(out / "frames" / f"cycle{cycle:05d}_bg.png", bg)
                if getattr(source, "layers", None):  # the layers at the exposure's pose
                    source.write_layers(out / "frames" / f"cycle{cycle:05d}.exr", c.pose)
            cycle += 1
            if progress is not None:
                progress(cycle, t_abs, mode)
            if out is not None and (saved or cycle % 10 == 0):
                # the table covers every saved frame, even if the run is killed
                write_table(out / "cycles.csv", result.rows)
    except KeyboardInterrupt:
        result.interrupted = True
    if finishing is not None:
        finishing()
    timing["cycles"] = cycle
    timing.update(getattr(source, "timing", {}))  # a RenderedFrameSource's render / compose split
    result.timing = timing
    if out is not None:
        write_table(out / "cycles.csv", result.rows)
        write_parquet(out / "cycles.parquet", result.rows)
        fixed = CENTROID_SIGMA_PX if centroid_sigma_px is None else centroid_sigma_px
        label = f"{fixed:g} px centroids" if fixed_sigma else "each spot's noise in the frames"
        approach_plots(result.rows, out, crops=result.crops, bound_label=label)
        write_text(out / "timing.json", json.dumps(timing, indent=2) + "\n")
        if title is not None:
            wall = f"Wall time {time.perf_counter() - t_wall:.1f} s."
            result.summary = summary_markdown(
                result.rows,
                title=title,
                timing=timing,
                interrupted=result.interrupted,
                notes=[*notes, wall] if notes else [wall],
            )
            write_text(out / "summary.md", result.summary)
    return result


def write_run_inputs(out, config, trajectory, iload, *, title, variant, sensor=None):
    """The inputs of an approach run, written to ``out`` before it flies: ``trajectory.csv``,
    ``config.toml`` (the configuration, ``[run]`` with the ILOAD, variant and sensor
    description, the package versions), which ``avgsim approach --config`` reads back, and
    ``sensor.toml`` (the self-contained description, which ``--sensor`` reads back)."""

    out = Path(out)
    trajectory.to_csv(out / "trajectory.csv")
    text = config.to_toml(header=f"{title}: the inputs of this run", table="config")
    text += f"\n[run]\niload = {toml_value(iload.name)}\nvariant = {toml_value(variant)}\n"
    if sensor is not None:
        text += f"sensor = {toml_value(sensor.name)}\n"
        text += "".join(
            f"{toml_value(what + ' sha256')} = {toml_value(digest)}\n"
            for what, (_, digest) in sensor.files.items()
        )
        sensor.write(out, [f"{title}: the sensor description of this run"])
    text += "\n[versions]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in versions().items())
    write_text(out / "config.toml", text)
