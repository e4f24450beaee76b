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
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from avgsim.calibration.plots import approach_plots
from avgsim.calibration.summary import summary_markdown
from avgsim.files import atomic_path, toml_value, write_text
from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import euler_pyr_from_matrix, invert_pose, rotation_angle
from avgsim.pipeline.azel import azel_from_v_sensor
from avgsim.pipeline.frames import write_png
from avgsim.pipeline.pose import pose_crlb, predict_azel
from avgsim.pipeline.spots import centroid_scatter
from avgsim.pipeline.track import pair_average, solve_target
from avgsim.provenance import versions
from avgsim.render.exr import render_metadata, write_layers
from avgsim.sim.host import HostModel
from avgsim.sim.truth import pose_wrong, reflector_images

__all__ = [
    "CENTROID_SIGMA_PX",
    "COLUMNS",
    "ApproachResult",
    "crlb_row",
    "cycle_row",
    "cycle_sigmas",
    "ideal_pair_error",
    "pair_sigma",
    "run_approach",
    "spot_crop",
    "spot_sigmas",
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

#: Centroid noise per axis and exposure the Cramer-Rao columns assume for a frame source that
#: cannot draw its noise again (no ``noise_draws``), or when asked to: the scatter of
#: rendered spot centroids over render and noise seeds at a fixed pose (docs/approach.md).
CENTROID_SIGMA_PX = 0.025

#: Read-outs of each spot's window over which the per-cycle centroid noise is measured
#: (the spread of 48 draws is known to about 10%).
NOISE_DRAWS = 48


def cycle_row(cycle, time_s, epoch_s, mode, responses, R_true, t_true, *, srt_below_m=10.0):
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
    if not track:
        return row
    srt, lrt = track[-1].srt, track[-1].lrt
    if not (srt.found or lrt.found):
        return row
    role = "srt" if srt.found and (not lrt.found or srt.range < srt_below_m) else "lrt"
    est = srt if role == "srt" else lrt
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


def crlb_row(iload, role, R_true, t_true, centroid_sigma_px=CENTROID_SIGMA_PX, *, exposures=2):
    """The Cramer-Rao bound of a Track estimate of ``role``'s pose at the truth, as the
    table's ``range_crlb_m`` and ``attitude_crlb_deg``.

    ``centroid_sigma_px`` is the centroid noise per axis and exposure: one value, or one per
    reflector (NaN: a reflector without a spot, which informs nothing). The estimate averages
    ``exposures`` exposures (a Track response: its pair), so the noise is divided by their
    square root. The bound is over the flight solution's reflector triples with every
    reflector seen, the smallest of them (whichever triple the sensor picks, its error cannot
    beat it); NaN when no triple is seen whole."""

    target = getattr(iload, role)
    p = np.asarray(target.p_target, float)
    given = np.asarray(centroid_sigma_px, float)
    if given.ndim > 1 or given.size not in (1, p.shape[0]) or np.any(given < 0):
        raise ValueError(
            f"crlb_row(): centroid_sigma_px is {given!r}; expected one noise >= 0 px or one per "
            f"reflector of the {role.upper()} ({p.shape[0]})"
        )
    # noiseless spots (0) are floored far below any noise a frame has: the bound stays defined
    sigma = np.maximum(np.broadcast_to(given, (p.shape[0],)), 1e-9)
    triples = np.array([t for t in target.triples if np.all(np.isfinite(sigma[list(t)]))])
    if triples.size == 0:
        return {"range_crlb_m": math.nan, "attitude_crlb_deg": math.nan}
    sigma_rad = sigma[triples] / iload.imager.fl / math.sqrt(exposures)
    b = pose_crlb(R_true, t_true, p[triples], sigma_rad, per_reflector=True)
    return {
        "range_crlb_m": float(np.nanmin(b.sigma_range)),
        "attitude_crlb_deg": math.degrees(float(np.nanmin(b.sigma_rotation))),
    }


def pair_sigma(first, second):
    """Per reflector, the noise of the pair average of two cycles' centroids (Track's
    ``pair_average``): ``sqrt(s1^2 + s2^2) / 2`` where both cycles saw it, the one cycle's
    ``s`` where only one did (the average takes that one), NaN where neither did."""
    a, b = np.asarray(first, float), np.asarray(second, float)
    both = 0.5 * np.sqrt(a**2 + b**2)
    return np.where(np.isnan(a), b, np.where(np.isnan(b), a, both))


def spot_sigmas(
    fg, bg, threshold, source, truth, role, R_sensor_target, t_sensor, *, rois=None, draws=None
):
    """Centroid noise of each of ``role``'s reflector spots in a frame pair, pixels per axis.

    The pair's spots (line segments above ``threshold`` inside ``rois``, grouped) are
    matched to where ``truth`` images the reflectors at the pose of the exposure
    (``reflector_images``): the spot whose rectangle, grown by 2 px, holds the image, the
    nearest if several. Each one's noise is the spread of its centroid over ``draws``
    (default NOISE_DRAWS) more read-outs of its rectangle and a 2 px border with the same
    mean electrons (``source.noise_draws``; ``pipeline.spots.centroid_scatter``), as the
    RMS of x and y. NaN for a reflector no spot holds, and for reflectors sharing one spot
    (merged: no centroid of their own).

    Returns
    -------
    (n,) float64 ndarray
    """

    draws = NOISE_DRAWS if draws is None else int(draws)
    x, y, _ = reflector_images(truth, role, R_sensor_target, t_sensor)
    spots = group_spots(line_segments(fg, bg, threshold, rois=rois))
    match = np.full(x.shape, -1)
    for k, (xi, yi) in enumerate(zip(x, y, strict=True)):
        holds = (
            (spots["x_min"] - 2 <= xi)
            & (xi <= spots["x_max"] + 2)
            & (spots["y_min"] - 2 <= yi)
            & (yi <= spots["y_max"] + 2)
        )
        if holds.any():
            idx = np.flatnonzero(holds)
            d = np.hypot(spots["x_centroid"][idx] - xi, spots["y_centroid"][idx] - yi)
            match[k] = idx[np.argmin(d)]
    out = np.full(x.shape, np.nan)
    used, counts = np.unique(match[match >= 0], return_counts=True)
    rows, cols = fg.shape
    for m in used[counts == 1]:
        s = spots[m]
        box = (
            max(int(s["x_min"]) - 2, 0),
            max(int(s["y_min"]) - 2, 0),
            min(int(s["x_max"]) + 2, cols - 1),
            min(int(s["y_max"]) + 2, rows - 1),
        )
        sigma, _ = centroid_scatter(*source.noise_draws(box, draws), threshold)
        out[match == m] = np.sqrt(np.mean(sigma**2))
    return out


def cycle_sigmas(fg, bg, request, source, truth, R_sensor_target, t_sensor):
    """The centroid noise of every reflector spot of a frame pair, per axis and exposure:
    ``{role: (frame, render)}``, each (n,) pixels. ``frame`` is ``spot_sigmas``'s (photon,
    dark and read noise, rounding, the threshold: the frame noise as the imager makes it);
    ``render`` the render noise of a rendered source's spots (``centroid_render_sigma``;
    zeros for a source without one). NaN where a reflector has no spot of its own."""

    render = getattr(source, "centroid_render_sigma", None)
    out = {}
    for role in ("srt", "lrt"):
        frame = spot_sigmas(
            fg,
            bg,
            request.threshold,
            source,
            truth,
            role,
            R_sensor_target,
            t_sensor,
            rois=request.rois,
        )
        x, y, _ = reflector_images(truth, role, R_sensor_target, t_sensor)
        rendered = np.zeros(x.shape) if render is None else render(x, y)
        out[role] = (frame, np.where(np.isfinite(frame), rendered, np.nan))
    return out


def ideal_pair_error(iload, role, exposures, R_true, t_true):
    """The error of the flight solution on ideal spots, as the table's
    ``range_ideal_error_m`` and ``attitude_ideal_error_deg``.

    The spots are where the ILOAD's own model puts the reflectors (the apparent points,
    through eqs 22-25) at each of the pair's exposures ``[(R, t), (R, t)]``, without noise;
    their pair average is solved as Track solves it (``track.solve_target``) and compared
    with the truth at the pair's epoch. What is left is the solution's own error at this
    motion: the pair average of a closing target measures the harmonic mean of its two
    ranges (docs/approach.md), not the range at the epoch. NaN when it cannot be solved.
    """

    target = getattr(iload, role)
    ae = []
    for R, t in exposures:
        az, el = predict_azel(R, t, target.apparent_points(R, t))
        ae.append(np.stack([az, el], -1))
    rng = float(np.linalg.norm(t_true))
    sol = solve_target(iload, role, pair_average(ae), rng)
    if sol is None:
        return {"range_ideal_error_m": math.nan, "attitude_ideal_error_deg": math.nan}
    return {
        "range_ideal_error_m": float(np.linalg.norm(sol[1])) - rng,
        "attitude_ideal_error_deg": math.degrees(float(rotation_angle(sol[0], R_true))),
    }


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
        ``source(request) -> (fg, bg)``: a RenderedFrameSource (or any frame source).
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
    t_start = trajectory.start
    cycle = 0
    t_prev = None
    host = HostModel() if host is None else host
    host_rng = host.rng()
    in_acquisition = 0
    fixed_sigma = centroid_sigma_px is not None or not hasattr(source, "noise_draws")
    truth = getattr(source, "truth", None) or getattr(source, "iload", None) or sensor.iload
    previous = {}  # role -> the last cycle's spot noise (a Track response averages a pair)
    try:
        while max_cycles is None or cycle < max_cycles:
            request = sensor.request()
            if request is None or t_start + request.time > trajectory.end:
                break
            t_abs = t_start + request.time
            t0 = time.perf_counter()
            fg, bg = source(_shifted(request, t_abs))
            t1 = time.perf_counter()
            mode = sensor.mode
            responses = sensor.step(fg, bg)
            t2 = time.perf_counter()
            timing["render_compose_s"] += t1 - t0
            timing["pipeline_s"] += t2 - t1
            paired = any(isinstance(r, msg.TrackResponse) for r in responses)
            epoch = 0.5 * (t_prev + t_abs) if paired and t_prev is not None else t_abs
            R, t = trajectory(epoch)
            row = cycle_row(cycle, t_abs, epoch, mode, responses, R, t)
            role = row["target"] or ("srt" if row["range_true_m"] < 10.0 else "lrt")
            if fixed_sigma:
                sigma = CENTROID_SIGMA_PX if centroid_sigma_px is None else centroid_sigma_px
            else:
                # the noise of each spot in this pair, at the pose the frames were made at;
                # a Track response averages its pair: the RMS of its two cycles' noise
                t3 = time.perf_counter()
                seen = cycle_sigmas(fg, bg, request, source, truth, *trajectory(t_abs))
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
            # the host: re-send Acquisition after N cycles without a target
            in_acquisition = in_acquisition + 1 if sensor.mode == "acquisition" else 0
            n_host = host.reacquire_after_cycles
            if n_host and in_acquisition >= n_host:
                est_host = host.estimate(trajectory.range(t_abs), host_rng)
                sensor.command(msg.AcquisitionCommand(range_estimate=est_host))
                row["host_range_command_m"] = est_host
                in_acquisition = 0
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
                layers = getattr(source, "layers", None)
                if layers:
                    _write_layers(out / "frames" / f"cycle{cycle:05d}.exr", layers, source, R, t)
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


def _shifted(request, t_abs):

    return dataclasses.replace(request, time=t_abs)


def _write_layers(path, layers, source, R_sensor_target, t_sensor):

    R_world_sensor, t_world_sensor = invert_pose(
        R_sensor_target, t_sensor
    )  # the target at the world origin
    meta = render_metadata(
        camera=source.camera,
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        spp=source.spp,
        seed=source.seed,
    )
    write_layers(path, layers, metadata=meta)
