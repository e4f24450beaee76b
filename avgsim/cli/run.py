"""The commands that fly the sensor: cycle (one image processing cycle), approach and demo
(the closed-loop run), render (one pose) and process (recorded frames)."""

import contextlib
import json
import os
import time
import tomllib
import types
from pathlib import Path
from typing import Annotated

import typer

from avgsim.cli.common import (
    APPROACH_FILES,
    DEFAULTS,
    RENDER_FILES,
    CubeOption,
    FaceOption,
    SceneConfigOption,
    SensorOption,
    SunOption,
    SunPhaseOption,
    config_from,
    config_help,
    fail,
    float_option,
    interruptible,
    out_folder,
    seed_option,
    sensor_from,
)
from avgsim.files import save_figure, write_text
from avgsim.sim.config import ApproachConfig
from avgsim.validation import read_input_file

__all__ = ["approach", "cycle", "demo", "process", "render"]


def cycle(
    seed: Annotated[int, seed_option("Seed of the generated frame pair.")] = 1,
    spots: Annotated[int, typer.Option(min=1, max=50, help="Reflector spots to generate.")] = 8,
    threshold: Annotated[
        int, typer.Option(min=0, max=255, help="Pixel Intensity Threshold, DN.")
    ] = 12,
    noise: Annotated[float, float_option("Frame noise, DN RMS.", min=0.0, max=255.0)] = 1.5,
):
    """Run the image processing cycle on a generated frame pair and print the spot table."""
    fg, bg, x_true, y_true = _demo_frames(seed, spots, noise)
    segments, found, cycle_s = _timed_cycle(fg, bg, threshold)
    typer.echo(
        f"Image processing cycle on a generated {fg.shape[1]}x{fg.shape[0]} frame pair "
        f"(seed {seed}, threshold {threshold} DN): {segments.size} line segments, "
        f"{found.size} spots in {cycle_s * 1e3:.2f} ms"
    )
    _echo_spots(found, x_true, y_true)


def _demo_frames(seed, n_spots, noise_dn):
    """A generated 1024x1024 pair: reflector spots, sunlit clutter in both, a hot pixel."""
    import numpy as np

    from avgsim.pipeline.synthetic import gaussian_spots, synthetic_frame_pair

    rng = np.random.default_rng(seed)
    shape = (1024, 1024)
    centre = rng.uniform(300, 724, 2)
    x = centre[0] + rng.uniform(-120, 120, n_spots)
    y = centre[1] + rng.uniform(-120, 120, n_spots)
    sigma = rng.uniform(0.8, 1.6, n_spots)
    total = rng.uniform(800, 3000, n_spots)
    signal = gaussian_spots(shape, x, y, sigma=sigma, total=total)
    common = np.zeros(shape)
    common[600:700, 100:400] = 90.0  # a sunlit panel seen alike by both exposures
    common[200, 900] = 255.0  # a hot pixel
    fg, bg = synthetic_frame_pair(signal, common=common, offset=3.0, noise_dn=noise_dn, seed=rng)
    return fg, bg, x, y


def _timed_cycle(fg, bg, threshold):
    """The cycle's line segments and spots, and its time in s (the kernels compiled first)."""
    from avgsim.pipeline import group_spots, line_segments

    group_spots(line_segments(fg, bg, threshold))  # compile or load the kernels before timing
    t0 = time.perf_counter()
    segments = line_segments(fg, bg, threshold)
    found = group_spots(segments)
    return segments, found, time.perf_counter() - t0


def _echo_spots(found, x_true, y_true):
    """The table of the first 20 spots (Az/El, offset from the nearest true spot), then
    their Spot Cluster Centroid."""
    import numpy as np

    from avgsim.pipeline import ImagerCalibration, cluster_centroid, xy_to_azel

    cal = ImagerCalibration()
    az, el = xy_to_azel(found["x_centroid"], found["y_centroid"], cal)
    typer.echo(
        f"{'#':>3} {'N':>5} {'sum I':>7} {'X':>9} {'Y':>9} {'Az deg':>8} {'El deg':>8}  "
        f"{'bounding box':<22} {'truth offset px':>15}"
    )
    for k, s in enumerate(found[:20]):
        nearest = np.min(np.hypot(x_true - s["x_centroid"], y_true - s["y_centroid"]))
        box = f"[{s['x_min']}..{s['x_max']}] x [{s['y_min']}..{s['y_max']}]"
        typer.echo(
            f"{k + 1:>3} {s['n_pixels']:>5} {s['sum_i']:>7} {s['x_centroid']:>9.3f} "
            f"{s['y_centroid']:>9.3f} {np.degrees(az[k]):>8.4f} {np.degrees(el[k]):>8.4f}  "
            f"{box:<22} {nearest:>15.3f}"
        )
    c = cluster_centroid(found[:20])
    caz, cel = xy_to_azel(c.x_centroid, c.y_centroid, cal)
    typer.echo(
        f"Spot Cluster Centroid (eqs 6-12): {c.n_pixels} lit pixels, mean intensity "
        f"{c.mean_intensity:.1f} DN, X {c.x_centroid:.3f}, Y {c.y_centroid:.3f}, "
        f"Az {np.degrees(caz):.4f} deg, El {np.degrees(cel):.4f} deg"
    )


def approach(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option(help="Output folder (must be new or empty).")] = Path(
        "approach-out"
    ),
    config: Annotated[
        Path | None,
        typer.Option(help="Configuration TOML (`avgsim config show` prints every key)."),
    ] = None,
    start_range: Annotated[
        float, typer.Option(help=config_help("start_range"))
    ] = DEFAULTS.start_range,
    end_range: Annotated[float, typer.Option(help=config_help("end_range"))] = DEFAULTS.end_range,
    duration: Annotated[float, typer.Option(help=config_help("duration"))] = DEFAULTS.duration,
    trajectory: Annotated[Path | None, typer.Option(help=config_help("trajectory"))] = None,
    aim: Annotated[str, typer.Option(help=config_help("aim"))] = DEFAULTS.aim,
    range_estimate: Annotated[
        float | None, typer.Option(help=config_help("range_estimate"))
    ] = None,
    cube: CubeOption = DEFAULTS.cube,
    spread_alpha: Annotated[
        float, typer.Option(help=config_help("spread_alpha"))
    ] = DEFAULTS.spread_alpha,
    plate: Annotated[str, typer.Option(help=config_help("plate"))] = DEFAULTS.plate,
    face: FaceOption = DEFAULTS.face,
    sun: SunOption = DEFAULTS.sun,
    sun_phase_deg: SunPhaseOption = DEFAULTS.sun_phase_deg,
    spp: Annotated[int, typer.Option(help=config_help("spp"))] = DEFAULTS.spp,
    host_reacquire_cycles: Annotated[
        int, typer.Option(help=config_help("host_reacquire_cycles"))
    ] = DEFAULTS.host_reacquire_cycles,
    host_range_error: Annotated[
        float, typer.Option(help=config_help("host_range_error"))
    ] = DEFAULTS.host_range_error,
    centroid: Annotated[str, typer.Option(help=config_help("centroid"))] = DEFAULTS.centroid,
    save_every: Annotated[int, typer.Option(help=config_help("save_every"))] = DEFAULTS.save_every,
    max_cycles: Annotated[int | None, typer.Option(help=config_help("max_cycles"))] = None,
    seed: Annotated[int, typer.Option(help=config_help("seed"))] = DEFAULTS.seed,
    sensor: SensorOption = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace the run in a non-empty output folder.")
    ] = False,
):
    """Fly the flight sensor through an approach on rendered frames; write the per-cycle
    truth-vs-estimate table, frames, layers, plots and a summary to OUT (docs/approach.md).
    Defaults come from ApproachConfig (`avgsim config show`), then --config FILE, then the
    options given here."""
    options = dict(locals())
    for k in ("ctx", "out", "config", "overwrite", "sensor"):
        options.pop(k)
    cfg = config_from(ctx, config, options)
    desc = sensor_from("approach", sensor)
    _warn_other_sensor(config, desc)
    _run_approach(cfg, out, overwrite=overwrite, sensor=desc)


def demo(
    out: Annotated[Path, typer.Option(help="Output folder (must be new or empty).")] = Path(
        "demo-out"
    ),
    max_cycles: Annotated[int | None, typer.Option(min=1, help="Stop after N cycles.")] = None,
    seed: Annotated[int, seed_option("Trajectory, render and noise seed.")] = 1,
    sensor: SensorOption = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace the run in a non-empty output folder.")
    ] = False,
):
    """The main job with its embedded default: an Orbital Express-like approach from 120 m
    to 3 m in 10 simulated seconds (about 100 cycles), sunlit, rendered, flown by the flight
    sensor; the output goes to OUT (`avgsim config show` lists the configuration,
    `avgsim approach --help` every option)."""
    cfg = ApproachConfig(max_cycles=max_cycles, seed=seed).validated("demo")
    _run_approach(
        cfg, out, overwrite=overwrite, sensor=sensor_from("demo", sensor), title="avgsim demo"
    )


def _warn_other_sensor(config, desc):
    """A run's config.toml names the sensor it flew ([run] sensor): say so when this run
    flies another (the configuration holds no sensor; --sensor OUT/sensor.toml does)."""
    if config is None:
        return
    try:
        flown = tomllib.loads(read_input_file(config).decode()).get("run", {}).get("sensor")
    except (OSError, ValueError, AttributeError, RecursionError):
        return  # load_config has already read it; nothing more to say
    if isinstance(flown, str) and flown != desc.name:
        typer.echo(
            f"avgsim: approach: {config} was flown with the sensor {flown!r}; this run flies "
            f"{desc.name!r} (pass --sensor with that run's sensor.toml to fly the same)",
            err=True,
        )


def _trajectory(cfg, command, iload):
    """The run's trajectory (``ApproachConfig.flown_trajectory``); a usage error if it
    cannot be made or does not fit the configuration."""
    from avgsim.sim import TrajectoryError

    try:
        tr = cfg.flown_trajectory(iload)
    except TrajectoryError as e:
        fail(str(e))
    problems = cfg.trajectory_problems(tr)
    if problems:
        fail(f"{command}: trajectory {cfg.trajectory}: " + "; ".join(problems))
    return tr


def _run_approach(cfg, out, *, overwrite, sensor, title="avgsim approach"):
    """Fly ``cfg`` with the description ``sensor`` into ``out`` with a progress bar; exits
    130 or 143 when a signal ended the run (its files written)."""
    from avgsim.calibration import run_approach
    from avgsim.calibration.approach import write_run_inputs
    from avgsim.pipeline.sensor import PERIOD, Mode, Sensor
    from avgsim.sim import HostModel

    command = title.removeprefix("avgsim ")
    tr = _trajectory(cfg, command, sensor.iload)
    out_folder(command, out, run_files=APPROACH_FILES, overwrite=overwrite)
    from avgsim.render import use_variant

    variant = use_variant()
    il = sensor.iload
    source = cfg.frame_source(il, keep_layers=cfg.save_every > 0, sensor=sensor)
    write_run_inputs(out, cfg, tr, il, title=title, variant=variant, sensor=sensor)

    n_expected = cfg.max_cycles or int((tr.end - tr.start) / PERIOD[Mode.TRACK]) + 1
    with interruptible() as stop, _cycles_bar(command, n_expected, tr.range) as progress:
        # SIGINT or SIGTERM ends the loop; the run then writes the table, Parquet, plots,
        # timing and summary of the cycles flown (signals no longer interrupt: finishing)
        result = run_approach(
            tr,
            source,
            Sensor(il, centroid=cfg.centroid),
            range_estimate=cfg.range_estimate,
            max_cycles=cfg.max_cycles,
            out=out,
            save_every=cfg.save_every,
            progress=progress,
            centroid_sigma_px=cfg.crlb_centroid_px,
            host=HostModel(cfg.host_reacquire_cycles, cfg.host_range_error, seed=cfg.seed),
            title=title,
            notes=[cfg.describe(tr, variant), sensor.provenance() + " (sensor.toml)."],
            finishing=stop.disarm,
        )
    typer.echo(result.summary)
    typer.echo(f"Wrote {out}/: " + ", ".join(f + "/" * (f == "frames") for f in APPROACH_FILES))
    if result.interrupted or stop.signum is not None:
        raise typer.Exit(stop.exit_code or 130)


@contextlib.contextmanager
def _cycles_bar(command, total, range_at):
    """A progress bar over a run's cycles (mode, range, rate); yields the
    ``progress(cycle, t, mode)`` callback."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    t0 = time.perf_counter()
    with Progress(
        TextColumn(f"[bold]{command}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} cycles"),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        transient=False,
    ) as bar:
        task = bar.add_task("cycles", total=total, info="")

        def progress(cycle, t, mode):
            rate = cycle / max(time.perf_counter() - t0, 1e-9)
            rng = float(range_at(t))
            bar.update(task, completed=cycle, info=f"{mode:<11} {rng:6.1f} m  {rate:.2f} cyc/s")

        yield progress


def render(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option(help="Output folder (must be new or empty).")] = Path(
        "render-out"
    ),
    range_m: Annotated[
        float, float_option("Range to the target origin, m.", "--range", min=1.0, max=1000.0)
    ] = 30.0,
    az: Annotated[float, float_option("Azimuth of the target, deg (eq 5).")] = 0.0,
    el: Annotated[float, float_option("Elevation of the target, deg (eq 5).")] = 0.0,
    pitch: Annotated[float, float_option("Target pitch, deg (docs/conventions.md).")] = 0.0,
    yaw: Annotated[float, float_option("Target yaw, deg.")] = 0.0,
    roll: Annotated[float, float_option("Target roll, deg.")] = 0.0,
    config: SceneConfigOption = None,
    cube: CubeOption = DEFAULTS.cube,
    face: FaceOption = DEFAULTS.face,
    sun: SunOption = DEFAULTS.sun,
    sun_phase_deg: SunPhaseOption = DEFAULTS.sun_phase_deg,
    spp: Annotated[int, typer.Option(help=config_help("spp"))] = DEFAULTS.spp,
    seed: Annotated[int, typer.Option(help=config_help("seed"))] = DEFAULTS.seed,
    sensor: SensorOption = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace the render in a non-empty output folder.")
    ] = False,
):
    """Render one pose: the linear layers to OUT/layers.exr (with the pose and camera in its
    header) and the pair the sensor would command at that range (Acquisition settings of
    the OCT) as OUT/fg.png, OUT/bg.png, with OUT/preview.png (fg, bg, difference)."""
    options = {
        "cube": cube,
        "face": face,
        "sun": sun,
        "sun_phase_deg": sun_phase_deg,
        "spp": spp,
        "seed": seed,
    }
    cfg = config_from(ctx, config, options)  # defaults < --config < options, spp too
    desc = sensor_from("render", sensor)
    out_folder("render", out, run_files=RENDER_FILES, overwrite=overwrite)
    r = _render_pose(out, cfg, desc, range_m, (az, el), (pitch, yaw, roll))
    il, request, acq = desc.iload, r.request, r.acquisition
    typer.echo(
        f"Rendered {il.cols}x{il.rows} at {range_m:g} m (az {az:g}, el {el:g}, pitch {pitch:g}, "
        f"yaw {yaw:g}, roll {roll:g} deg) in {r.wall:.1f} s, {r.variant}: "
        f"layers {', '.join(sorted(r.layers))}"
    )
    typer.echo(
        f"Commanded: fg {request.fg_power_w:.3g} W, bg {request.bg_power_w:.3g} W, exposure "
        f"{request.exposure_s * 1e3:.3g} ms, threshold {request.threshold_dn} DN; frames: fg max "
        f"{r.fg.max()} DN, bg max {r.bg.max()} DN; Acquisition found {acq.n_spots} spots "
        f"(SRT {'yes' if acq.srt_found else 'no'}, LRT {'yes' if acq.lrt_found else 'no'})"
    )
    typer.echo(desc.provenance())
    typer.echo(f"Wrote {out}/: layers.exr, fg.png, bg.png, preview.png, sensor.toml")


def _render_pose(out, cfg, desc, range_m, azel_deg, pyr_deg):
    """Render the target at ``range_m`` in the direction ``azel_deg`` with the attitude
    ``pyr_deg`` at the Acquisition settings the sensor commands there; write OUT/layers.exr,
    sensor.toml, fg.png, bg.png, preview.png and step the sensor once on the pair."""
    import numpy as np

    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.attitude import matrix_from_euler_pyr
    from avgsim.pipeline.azel import v_sensor_from_azel
    from avgsim.pipeline.frames import write_png
    from avgsim.pipeline.sensor import Sensor

    R = matrix_from_euler_pyr(*np.radians(pyr_deg))
    t = range_m * v_sensor_from_azel(*np.radians(azel_deg))
    from avgsim.render import use_variant

    variant = use_variant()
    il = desc.iload
    source = cfg.frame_source(il, keep_layers=True, sensor=desc)
    flight = Sensor(il)
    flight.command(msg.AcquisitionCommand(range_estimate=range_m))
    request = flight.request()
    t0 = time.perf_counter()
    fg, bg = source(request, (R, t))
    wall = time.perf_counter() - t0
    source.write_layers(out / "layers.exr", (R, t), variant=variant)
    desc.write(out, ["avgsim render: the sensor description of this render"])
    write_png(out / "fg.png", fg)
    write_png(out / "bg.png", bg)
    _preview(out / "preview.png", fg, bg, request.threshold_dn)
    responses = flight.step(fg, bg)
    acq = next(r for r in responses if isinstance(r, msg.AcquisitionResponse))
    return types.SimpleNamespace(
        request=request,
        fg=fg,
        bg=bg,
        wall=wall,
        variant=variant,
        layers=source.layers,
        acquisition=acq,
    )


def _preview(path, fg, bg, threshold):
    """The preview figure: fg, bg and their difference with the pixels over ``threshold``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    d = np.clip(fg.astype(np.int16) - bg, 0, 255)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.4), layout="constrained")
    for ax, img, title in zip(
        axes, (fg, bg, d), ("foreground (850 nm)", "background (808 nm)", "fg - bg"), strict=True
    ):
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_title(title)
        ax.set_xticks([])
        ax.set_yticks([])
    ys, xs = np.nonzero(d > threshold)
    if xs.size:
        axes[2].plot(xs, ys, ",", color="C3")
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def process(
    frames: Annotated[
        Path,
        typer.Argument(
            help="Folder of recorded pairs (*fg*/*bg* .png, .raw or .npy) or of layer "
            "files (*.exr, composed at the commanded settings)."
        ),
    ],
    range_estimate: Annotated[
        float, float_option("Host's range estimate for Acquisition, m.", min=0.1, max=1000.0)
    ],
    out: Annotated[Path, typer.Option(help="Responses file (JSON lines; must not exist).")] = (
        Path("responses.jsonl")
    ),
    shape: Annotated[
        str | None, typer.Option(help="ROWSxCOLS of .raw frames (e.g. 1024x1024).")
    ] = None,
    layers: Annotated[
        bool | None,
        typer.Option(
            "--layers/--frames",
            help="Replay the folder's .exr layer files, or its frame pairs (default: the "
            "pairs when there are any).",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[int, seed_option("Frame noise seed for layer files.")] = 1,
    sensor: SensorOption = None,
):
    """Run the flight pipeline on recorded frames: the sensor (the description's ILOAD, and
    its imager for layer files) starts in Standby, is commanded to Acquisition with
    RANGE_ESTIMATE, and steps once per pair; every response is written to OUT as a JSON
    line {cycle, mode, response} (messages.to_json), the sensor description beside it as
    OUT with the suffix .sensor.toml."""
    desc = sensor_from("process", sensor)
    sensor_file = out.with_name(out.stem + ".sensor.toml")
    _check_process_paths(frames, out, sensor_file)
    rows_cols = None if shape is None else _rows_cols(shape)
    source, errors, layers = _recorded_source(frames, layers, rows_cols, desc, seed)
    flight, lines, counts = _replay(source, errors, layers, desc.iload, range_estimate)
    write_text(out, "".join(line + "\n" for line in lines))
    desc.write_to(sensor_file, [f"avgsim process: the sensor description of {out.name}"])
    typer.echo(
        f"Processed {len(source)} pairs from {frames} ("
        + ", ".join(f"{m} {n}" for m, n in counts.items())
        + f"): {len(lines)} responses, final mode {flight.mode}; wrote {out} and {sensor_file}"
    )
    _echo_last_track(lines)


def _check_process_paths(frames, out, sensor_file):
    """A usage error unless the responses and sensor files are new in a writable folder
    and ``frames`` is a folder."""
    if out.exists():
        fail(f"process: {out} exists; choose another responses file")
    if sensor_file.exists():
        fail(f"process: {sensor_file} exists; choose another responses file")
    if not out.parent.is_dir() or not os.access(out.parent, os.W_OK | os.X_OK):
        fail(f"process: cannot write {out}: {out.parent} is not a writable folder")
    if not frames.is_dir():
        fail(f"process: {frames} is not a folder of frames")


def _rows_cols(shape):
    """``--shape`` ROWSxCOLS as (rows, cols), or a usage error."""
    parts = shape.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() and int(p) > 0 for p in parts):
        fail(f"process: --shape is {shape!r}; expected ROWSxCOLS such as 1024x1024")
    return tuple(int(p) for p in parts)


def _recorded_source(frames, layers, rows_cols, desc, seed):
    """The folder's frame source (its .exr layer files with ``layers``; by default those
    when it holds no recorded pairs), the errors its frames raise, and ``layers`` decided."""
    from avgsim.pipeline.frames import FrameError, RecordedFrames

    exr = sorted(frames.glob("*.exr"))
    recorded = [p for p in frames.iterdir() if p.suffix.lower() in (".png", ".raw", ".npy")]
    if layers is None:
        layers = bool(exr) and not recorded
    if layers and not exr:
        fail(f"process: --layers: {frames} holds no .exr layer files")
    try:
        if layers:
            from avgsim.render.exr import LayerFileError
            from avgsim.sim.source import RecordedLayers

            source = RecordedLayers(exr, imager=desc.imager, seed=seed)
            try:
                source.check()  # every file's layers, before any work
            except LayerFileError as e:
                fail(f"process: {e}")
            errors = (FrameError, LayerFileError)
        else:
            source, errors = RecordedFrames(frames, shape=rows_cols), (FrameError,)
    except FrameError as e:
        fail(f"process: {e}")
    return source, errors, layers


def _replay(source, errors, layers, iload, range_estimate):
    """Step a sensor flying ``iload``, commanded to Acquisition at ``range_estimate``, once
    per pair of ``source``; the sensor, its responses as JSON lines and the cycles per mode."""
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.sensor import Sensor

    flight = Sensor(iload)
    expected = (flight.iload.rows, flight.iload.cols)
    flight.command(msg.AcquisitionCommand(range_estimate=range_estimate))
    lines, counts = [], {}
    for cycle in range(len(source)):
        request = flight.request()
        mode = flight.mode
        try:
            fg, bg = source(request)
        except errors as e:
            fail(f"process: cycle {cycle}: {e}")
        if fg.shape != expected or bg.shape != expected:
            files = source.paths[cycle] if layers else " and ".join(map(str, source.pairs[cycle]))
            fail(
                f"process: cycle {cycle}: {files} hold frames of shapes {fg.shape} and "
                f"{bg.shape}; expected {expected}, the ILOAD's imager (rows, columns)"
            )
        responses = flight.step(fg, bg)
        counts[mode] = counts.get(mode, 0) + 1
        for r in responses:
            lines.append(
                json.dumps({"cycle": cycle, "mode": mode, "response": json.loads(msg.to_json(r))})
            )
    return flight, lines, counts


def _echo_last_track(lines):
    """The targets of the last Track response among the JSON ``lines``, if any."""
    last = None
    for line in reversed(lines):
        d = json.loads(line)
        if d["response"]["type"] == "TrackResponse":
            last = d
            break
    if last is not None:
        for role, row in zip(("SRT", "LRT"), last["response"]["targets"], strict=True):
            if row[0] > 0:
                typer.echo(
                    f"Last Track response (cycle {last['cycle']}): {role} range {row[2]:.3f} m, "
                    f"confidence {int(row[1])}, {int(row[10])} spots"
                )
