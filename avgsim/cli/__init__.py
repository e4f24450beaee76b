"""The avgsim command line."""

import contextlib
import math
import os
import platform
import shutil
import signal
import time
from importlib import metadata
from pathlib import Path
from typing import Annotated

import typer

from avgsim.files import save_figure, write_text
from avgsim.sim.config import SEED_MAX, ApproachConfig

__all__ = ["app", "main"]

app = typer.Typer(
    help="avgsim: simulation and calibration of AVGS-class video guidance sensors.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _finite(value):
    # click's FloatRange lets nan and inf through (every comparison with nan is false)
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value!r} is not a finite number.")
    return value


def _float(help, *flags, min=None, max=None, **kwargs):
    """A float option that refuses nan and inf, with optional bounds."""
    return typer.Option(*flags, min=min, max=max, callback=_finite, help=help, **kwargs)


def _seed(help):
    """A seed option: an integer 0 to SEED_MAX (the EXR header's int32 attribute)."""
    return typer.Option(min=0, max=SEED_MAX, help=help)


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


@app.command()
def cycle(
    seed: Annotated[int, _seed("Seed of the generated frame pair.")] = 1,
    spots: Annotated[int, typer.Option(min=1, max=50, help="Reflector spots to generate.")] = 8,
    threshold: Annotated[
        int, typer.Option(min=0, max=255, help="Pixel Intensity Threshold, DN.")
    ] = 12,
    noise: Annotated[float, _float("Frame noise, DN RMS.", min=0.0, max=255.0)] = 1.5,
):
    """Run the image processing cycle on a generated frame pair and print the spot table."""
    import numpy as np

    from avgsim.pipeline import (
        ImagerCalibration,
        cluster_centroid,
        group_spots,
        line_segments,
        xy_to_azel,
    )

    fg, bg, x_true, y_true = _demo_frames(seed, spots, noise)
    cal = ImagerCalibration()
    group_spots(line_segments(fg, bg, threshold))  # compile or load the kernels before timing
    t0 = time.perf_counter()
    segments = line_segments(fg, bg, threshold)
    found = group_spots(segments)
    cycle_s = time.perf_counter() - t0
    az, el = xy_to_azel(found["x_centroid"], found["y_centroid"], cal)

    typer.echo(
        f"Image processing cycle on a generated {fg.shape[1]}x{fg.shape[0]} frame pair "
        f"(seed {seed}, threshold {threshold} DN): {segments.size} line segments, "
        f"{found.size} spots in {cycle_s * 1e3:.2f} ms"
    )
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


@contextlib.contextmanager
def _sweep_bar(label, unit, total=None):
    """A progress bar for a sweep; yields the ``progress(done, total)`` callback."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn(f"[bold]{label}"), BarColumn(),
        TextColumn(f"{{task.completed}}/{{task.total}} {unit}"), TimeElapsedColumn(),
    ) as bar:  # fmt: skip
        task = bar.add_task(label, total=total)
        yield lambda done, n: bar.update(task, completed=done, total=n)


def _fail(message):
    typer.echo(f"avgsim: {message}", err=True)
    raise typer.Exit(2)


#: What each run command writes into its folder (``--overwrite`` removes exactly these).
APPROACH_FILES = (
    "cycles.csv", "cycles.parquet", "summary.md", "range.png", "errors.png", "modes.png",
    "spots.png", "config.toml", "sensor.toml", "trajectory.csv", "timing.json", "frames",
)  # fmt: skip
RENDER_FILES = ("layers.exr", "fg.png", "bg.png", "preview.png", "sensor.toml")
LENS_FILES = (
    "summary.md",
    "lens.png",
    "fitted-*.cameramodel",
    "sensor.toml",
    "iload_lens.toml",
    "iload_lens_board_frame.toml",
)


def _out_folder(command, out, *, run_files=None, overwrite=False):
    """Make the output folder ready before any work: create it (with its parents), refuse
    a file in its place and, for a command that writes a new run (``run_files`` given), a
    folder that is not empty unless ``overwrite``, which removes what the previous run
    wrote (``run_files``; other files are left). Commands whose runs resume pass no
    ``run_files``."""
    if out.exists() and not out.is_dir():
        _fail(f"{command}: {out} exists and is not a folder")
    if run_files is not None and out.is_dir() and any(out.iterdir()):
        if not overwrite:
            _fail(
                f"{command}: {out} exists and is not empty; choose another folder or pass "
                "--overwrite to replace the run there"
            )
        for pattern in run_files:
            for p in out.glob(pattern):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        _fail(f"{command}: cannot create the output folder {out}: {e.strerror}")
    if not os.access(out, os.W_OK | os.X_OK):
        _fail(f"{command}: the output folder {out} is not writable")


class _Interrupted:
    """Which signal ended the work (None: none), and whether a signal still interrupts."""

    def __init__(self):
        self.signum = None
        self.armed = True

    def disarm(self):
        """From here on (the run writing its files), a signal is recorded, not raised."""
        self.armed = False

    @property
    def exit_code(self):
        """130 after SIGINT, 143 after SIGTERM (128 + the signal), None without one."""
        return None if self.signum is None else 128 + self.signum


@contextlib.contextmanager
def _interruptible():
    """SIGINT and SIGTERM both end the work the way Ctrl-C does (KeyboardInterrupt, which
    the runs catch to write what they have); a signal after ``disarm()``, or a second one,
    is only recorded, so that the run's files are finished. Yields an _Interrupted."""
    import threading

    state = _Interrupted()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def handler(signum, frame):
        first = state.signum is None
        state.signum = state.signum or signum
        if first and state.armed:
            raise KeyboardInterrupt
        typer.echo("avgsim: interrupted; finishing the run's files", err=True)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield state
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _study(command, out, errors=()):
    """The body of a resumable study writing to ``out``: its SweepError (and ``errors``)
    become a usage error; SIGINT or SIGTERM stops it with the results so far saved (the
    sweep engine checkpoints on the way out) and exits 130 or 143."""
    from avgsim.calibration.sweep import SweepError

    with _interruptible() as stop:
        try:
            yield
        except KeyboardInterrupt:
            typer.echo(
                f"avgsim: {command}: interrupted; the results so far are in {out}; the same "
                "command resumes the run",
                err=True,
            )
            raise typer.Exit(stop.exit_code or 130) from None
        except (SweepError, *errors) as e:
            _fail(f"{command}: {e}")


def _help(name):
    """An option's help text from ApproachConfig's field (one source for both)."""
    import dataclasses

    m = next(f for f in dataclasses.fields(ApproachConfig) if f.name == name).metadata
    unit = f", {m['unit']}" if m["unit"] else ""
    choices = f" One of: {', '.join(m['choices']())}." if m["choices"] else ""
    return m["help"] + unit + "." + choices


def _config_from(ctx, config, options):
    """The run's configuration: defaults, then the file, then the options given explicitly."""
    from avgsim.sim.config import ConfigError, load_config

    try:
        cfg = load_config(config) if config is not None else ApproachConfig()
        given = {
            k: (str(v) if isinstance(v, Path) else v)
            for k, v in options.items()
            if getattr(ctx.get_parameter_source(k), "name", "") == "COMMANDLINE"
        }
        return cfg.replace(**given).validated("command line")
    except ConfigError as e:
        _fail(str(e))


_D = ApproachConfig()  # the defaults every option shows


def _default(name):
    return getattr(_D, name)


#: Options the studies share.
SceneConfigOption = Annotated[
    Path | None, typer.Option(help="Approach configuration TOML for the scene keys.")
]
WorkersOption = Annotated[
    int | None,
    typer.Option(min=0, max=256, help="Local worker processes (0: in this process)."),
]
SchedulerOption = Annotated[
    str | None, typer.Option(help="Dask scheduler address, tcp://HOST:PORT.")
]
ResumedOut = Annotated[Path, typer.Option(help="Output folder (a run there is resumed).")]

#: The sensor description every simulating command reads.
SensorOption = Annotated[
    str | None,
    typer.Option(
        help="Sensor description TOML (camera, imager, lasers, ILOAD, targets; "
        "docs/sensor.md), or a shipped one: oe (the default), dart. `avgsim sensor show` "
        "prints it.",
    ),
]


def _sensor(command, value, flag="--sensor "):
    """The sensor description of ``--sensor`` (default: the shipped one), or a usage error
    listing every problem of the file."""
    from avgsim.sim.description import SensorDescriptionError, default_sensor, load_sensor

    if value is None:
        return default_sensor()
    try:
        return load_sensor(value)
    except SensorDescriptionError as e:
        _fail(f"{command}: {flag}{e}")


#: The scene options several commands share (help, bounds and defaults from ApproachConfig).
CubeOption = Annotated[str, typer.Option(help=_help("cube"))]
FaceOption = Annotated[str, typer.Option(help=_help("face"))]
SunOption = Annotated[bool, typer.Option(help=_help("sun"))]
SunPhaseOption = Annotated[float, typer.Option(help=_help("sun_phase_deg"))]


@app.command()
def approach(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option(help="Output folder (must be new or empty).")] = Path(
        "approach-out"
    ),
    config: Annotated[
        Path | None,
        typer.Option(help="Configuration TOML (`avgsim config show` prints every key)."),
    ] = None,
    start_range: Annotated[float, typer.Option(help=_help("start_range"))] = _default(
        "start_range"
    ),
    end_range: Annotated[float, typer.Option(help=_help("end_range"))] = _default("end_range"),
    duration: Annotated[float, typer.Option(help=_help("duration"))] = _default("duration"),
    trajectory: Annotated[Path | None, typer.Option(help=_help("trajectory"))] = None,
    range_estimate: Annotated[float | None, typer.Option(help=_help("range_estimate"))] = None,
    cube: CubeOption = _D.cube,
    spread_alpha: Annotated[float, typer.Option(help=_help("spread_alpha"))] = _default(
        "spread_alpha"
    ),
    plate: Annotated[str, typer.Option(help=_help("plate"))] = _default("plate"),
    face: FaceOption = _D.face,
    sun: SunOption = _D.sun,
    sun_phase_deg: SunPhaseOption = _D.sun_phase_deg,
    spp: Annotated[int, typer.Option(help=_help("spp"))] = _default("spp"),
    host_reacquire_cycles: Annotated[
        int, typer.Option(help=_help("host_reacquire_cycles"))
    ] = _default("host_reacquire_cycles"),
    host_range_error: Annotated[float, typer.Option(help=_help("host_range_error"))] = _default(
        "host_range_error"
    ),
    save_every: Annotated[int, typer.Option(help=_help("save_every"))] = _default("save_every"),
    max_cycles: Annotated[int | None, typer.Option(help=_help("max_cycles"))] = None,
    seed: Annotated[int, typer.Option(help=_help("seed"))] = _default("seed"),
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
    cfg = _config_from(ctx, config, options)
    desc = _sensor("approach", sensor)
    _warn_other_sensor(config, desc)
    _run_approach(cfg, out, overwrite=overwrite, sensor=desc)


def _warn_other_sensor(config, desc):
    """A run's config.toml names the sensor it flew ([run] sensor): say so when this run
    flies another (the configuration holds no sensor; --sensor OUT/sensor.toml does)."""
    import tomllib

    if config is None:
        return
    try:
        flown = tomllib.loads(Path(config).read_text()).get("run", {}).get("sensor")
    except (OSError, ValueError, AttributeError):
        return  # load_config has already read it; nothing more to say
    if isinstance(flown, str) and flown != desc.name:
        typer.echo(
            f"avgsim: approach: {config} was flown with the sensor {flown!r}; this run flies "
            f"{desc.name!r} (pass --sensor with that run's sensor.toml to fly the same)",
            err=True,
        )


def _run_approach(cfg, out, *, overwrite, sensor, title="avgsim approach"):
    from avgsim.calibration import run_approach
    from avgsim.calibration.approach import write_run_inputs
    from avgsim.pipeline.sensor import PERIOD, Mode, Sensor
    from avgsim.sim import HostModel, TrajectoryError, load_trajectory
    from avgsim.sim import approach as make_approach

    command = title.removeprefix("avgsim ")
    try:
        if cfg.trajectory is not None:
            tr = load_trajectory(cfg.trajectory)
        else:
            tr = make_approach(cfg.start_range, cfg.end_range, cfg.duration, seed=cfg.seed)
    except TrajectoryError as e:
        _fail(str(e))
    problems = cfg.trajectory_problems(tr)
    if problems:
        _fail(f"{command}: trajectory {cfg.trajectory}: " + "; ".join(problems))
    _out_folder(command, out, run_files=APPROACH_FILES, overwrite=overwrite)
    from avgsim.render import use_variant

    variant = use_variant()
    il = sensor.iload
    source = cfg.frame_source(il, tr, keep_layers=cfg.save_every > 0, sensor=sensor)
    write_run_inputs(out, cfg, tr, il, title=title, variant=variant, sensor=sensor)

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    n_expected = cfg.max_cycles or int((tr.end - tr.start) / PERIOD[Mode.TRACK]) + 1
    t0 = time.perf_counter()
    with (
        _interruptible() as stop,
        Progress(
            TextColumn(f"[bold]{command}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} cycles"),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            transient=False,
        ) as bar,
    ):
        task = bar.add_task("cycles", total=n_expected, info="")

        def progress(cycle, t, mode):
            rate = cycle / max(time.perf_counter() - t0, 1e-9)
            rng = float(tr.range(t))
            bar.update(task, completed=cycle, info=f"{mode:<11} {rng:6.1f} m  {rate:.2f} cyc/s")

        # SIGINT or SIGTERM ends the loop; the run then writes the table, Parquet, plots,
        # timing and summary of the cycles flown (signals no longer interrupt: finishing)
        result = run_approach(
            tr,
            source,
            Sensor(il),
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


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Output folder (must be new or empty).")] = Path(
        "demo-out"
    ),
    max_cycles: Annotated[int | None, typer.Option(min=1, help="Stop after N cycles.")] = None,
    seed: Annotated[int, _seed("Trajectory, render and noise seed.")] = 1,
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
        cfg, out, overwrite=overwrite, sensor=_sensor("demo", sensor), title="avgsim demo"
    )


@app.command()
def render(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option(help="Output folder (must be new or empty).")] = Path(
        "render-out"
    ),
    range_m: Annotated[
        float, _float("Range to the target origin, m.", "--range", min=1.0, max=1000.0)
    ] = 30.0,
    az: Annotated[float, _float("Azimuth of the target, deg (eq 5).")] = 0.0,
    el: Annotated[float, _float("Elevation of the target, deg (eq 5).")] = 0.0,
    pitch: Annotated[float, _float("Target pitch, deg (docs/conventions.md).")] = 0.0,
    yaw: Annotated[float, _float("Target yaw, deg.")] = 0.0,
    roll: Annotated[float, _float("Target roll, deg.")] = 0.0,
    config: SceneConfigOption = None,
    cube: CubeOption = _D.cube,
    face: FaceOption = _D.face,
    sun: SunOption = _D.sun,
    sun_phase_deg: SunPhaseOption = _D.sun_phase_deg,
    spp: Annotated[int, typer.Option(help=_help("spp"))] = _default("spp"),
    seed: Annotated[int, typer.Option(help=_help("seed"))] = _default("seed"),
    sensor: SensorOption = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace the render in a non-empty output folder.")
    ] = False,
):
    """Render one pose: the linear layers to OUT/layers.exr (with the pose and camera in its
    header) and the pair the sensor would command at that range (Acquisition settings of
    the OCT) as OUT/fg.png, OUT/bg.png, with OUT/preview.png (fg, bg, difference)."""
    import numpy as np

    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.attitude import invert_pose, matrix_from_euler_pyr
    from avgsim.pipeline.azel import v_sensor_from_azel
    from avgsim.pipeline.frames import write_png
    from avgsim.pipeline.sensor import Sensor

    options = {
        "cube": cube,
        "face": face,
        "sun": sun,
        "sun_phase_deg": sun_phase_deg,
        "spp": spp,
        "seed": seed,
    }
    cfg = _config_from(ctx, config, options)  # defaults < --config < options, spp too
    desc = _sensor("render", sensor)
    _out_folder("render", out, run_files=RENDER_FILES, overwrite=overwrite)
    R = matrix_from_euler_pyr(*np.radians([pitch, yaw, roll]))
    t = range_m * v_sensor_from_azel(np.radians(az), np.radians(el))
    from avgsim.render import use_variant
    from avgsim.render.exr import render_metadata, write_layers

    variant = use_variant()
    il = desc.iload
    source = cfg.frame_source(il, lambda time: (R, t), keep_layers=True, sensor=desc)
    sensor = Sensor(il)
    sensor.command(msg.AcquisitionCommand(range_estimate=range_m))
    request = sensor.request()
    t0 = time.perf_counter()
    fg, bg = source(request)
    wall = time.perf_counter() - t0
    R_world_sensor, t_world_sensor = invert_pose(R, t)  # the target at the world origin
    meta = render_metadata(
        camera=source.camera,
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        spp=cfg.spp,
        seed=cfg.seed,
        variant=variant,
    )
    write_layers(out / "layers.exr", source.layers, metadata=meta)
    desc.write(out, ["avgsim render: the sensor description of this render"])
    write_png(out / "fg.png", fg)
    write_png(out / "bg.png", bg)
    _preview(out / "preview.png", fg, bg, request.threshold)
    responses = sensor.step(fg, bg)
    acq = next(r for r in responses if isinstance(r, msg.AcquisitionResponse))
    typer.echo(
        f"Rendered {il.cols}x{il.rows} at {range_m:g} m (az {az:g}, el {el:g}, pitch {pitch:g}, "
        f"yaw {yaw:g}, roll {roll:g} deg) in {wall:.1f} s, {variant}: "
        f"layers {', '.join(sorted(source.layers))}"
    )
    typer.echo(
        f"Commanded: fg {request.fg_power:.3g} W, bg {request.bg_power:.3g} W, exposure "
        f"{request.exposure * 1e3:.3g} ms, threshold {request.threshold} DN; frames: fg max "
        f"{fg.max()} DN, bg max {bg.max()} DN; Acquisition found {acq.n_spots} spots "
        f"(SRT {'yes' if acq.srt_found else 'no'}, LRT {'yes' if acq.lrt_found else 'no'})"
    )
    typer.echo(desc.provenance())
    typer.echo(f"Wrote {out}/: layers.exr, fg.png, bg.png, preview.png, sensor.toml")


def _preview(path, fg, bg, threshold):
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


@app.command()
def process(
    frames: Annotated[
        Path,
        typer.Argument(
            help="Folder of recorded pairs (*fg*/*bg* .png, .raw or .npy) or of layer "
            "files (*.exr, composed at the commanded settings)."
        ),
    ],
    range_estimate: Annotated[
        float, _float("Host's range estimate for Acquisition, m.", min=0.1, max=1000.0)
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
    seed: Annotated[int, _seed("Frame noise seed for layer files.")] = 1,
    sensor: SensorOption = None,
):
    """Run the flight pipeline on recorded frames: the sensor (the description's ILOAD, and
    its imager for layer files) starts in Standby, is commanded to Acquisition with
    RANGE_ESTIMATE, and steps once per pair; every response is written to OUT as a JSON
    line {cycle, mode, response} (messages.to_json), the sensor description beside it as
    OUT with the suffix .sensor.toml."""
    import json

    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.frames import FrameError, RecordedFrames
    from avgsim.pipeline.sensor import Sensor

    desc = _sensor("process", sensor)
    sensor_file = out.with_name(out.stem + ".sensor.toml")
    if out.exists():
        _fail(f"process: {out} exists; choose another responses file")
    if sensor_file.exists():
        _fail(f"process: {sensor_file} exists; choose another responses file")
    if not out.parent.is_dir() or not os.access(out.parent, os.W_OK | os.X_OK):
        _fail(f"process: cannot write {out}: {out.parent} is not a writable folder")
    if not frames.is_dir():
        _fail(f"process: {frames} is not a folder of frames")
    rows_cols = None
    if shape is not None:
        parts = shape.lower().split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() and int(p) > 0 for p in parts):
            _fail(f"process: --shape is {shape!r}; expected ROWSxCOLS such as 1024x1024")
        rows_cols = tuple(int(p) for p in parts)
    exr = sorted(frames.glob("*.exr"))
    recorded = [p for p in frames.iterdir() if p.suffix.lower() in (".png", ".raw", ".npy")]
    if layers is None:
        layers = bool(exr) and not recorded
    if layers and not exr:
        _fail(f"process: --layers: {frames} holds no .exr layer files")
    try:
        if layers:
            from avgsim.render.exr import LayerFileError
            from avgsim.sim.source import RecordedLayers

            source = RecordedLayers(exr, imager=desc.imager, seed=seed)
            errors = (FrameError, LayerFileError)
        else:
            source, errors = RecordedFrames(frames, shape=rows_cols), (FrameError,)
    except FrameError as e:
        _fail(f"process: {e}")
    sensor = Sensor(desc.iload)
    shape = (sensor.iload.rows, sensor.iload.cols)
    sensor.command(msg.AcquisitionCommand(range_estimate=range_estimate))
    lines, counts = [], {}
    for cycle in range(len(source)):
        request = sensor.request()
        mode = sensor.mode
        try:
            fg, bg = source(request)
        except errors as e:
            _fail(f"process: cycle {cycle}: {e}")
        if fg.shape != shape or bg.shape != shape:
            files = source.paths[cycle] if layers else " and ".join(map(str, source.pairs[cycle]))
            _fail(
                f"process: cycle {cycle}: {files} hold frames of shapes {fg.shape} and "
                f"{bg.shape}; expected {shape}, the ILOAD's imager (rows, columns)"
            )
        responses = sensor.step(fg, bg)
        counts[mode] = counts.get(mode, 0) + 1
        for r in responses:
            lines.append(
                json.dumps({"cycle": cycle, "mode": mode, "response": json.loads(msg.to_json(r))})
            )
    write_text(out, "".join(line + "\n" for line in lines))
    desc.write_to(sensor_file, [f"avgsim process: the sensor description of {out.name}"])
    typer.echo(
        f"Processed {len(source)} pairs from {frames} ("
        + ", ".join(f"{m} {n}" for m, n in counts.items())
        + f"): {len(lines)} responses, final mode {sensor.mode}; wrote {out} and {sensor_file}"
    )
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


@app.command("oct")
def oct_command(
    ctx: typer.Context,
    out: ResumedOut = Path("oct-out"),
    config: SceneConfigOption = None,
    ranges: Annotated[
        str | None,
        typer.Option(help="Table ranges, m, comma-separated (default: 19 from 1.5 to 300 m)."),
    ] = None,
    validation_poses: Annotated[
        int, typer.Option(min=1, max=100_000, help="Acquisitions between the table's ranges.")
    ] = 160,
    max_tilt_deg: Annotated[
        float, _float("Tilt envelope of sizes and validation, deg.", min=0.0, max=60.0)
    ] = 15.0,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cube: CubeOption = _D.cube,
    face: FaceOption = _D.face,
    sun: SunOption = _D.sun,
    sun_phase_deg: SunPhaseOption = _D.sun_phase_deg,
    seed: Annotated[int, _seed("Render, noise and validation seed.")] = 1,
    sensor: SensorOption = None,
):
    """Generate an Optical Calibration Table from renders of the scene (docs/oct.md): laser
    powers, exposure, threshold and spot-size gates per range, the DART-style polynomial
    fit, plots, and Acquisition validated between the table's ranges. Writes
    OUT/iload_oct.toml (tabulated) and OUT/iload_oct_fitted.toml (fitted), ILOADs ready
    for the sensor, with oct.png, summary.md and the sweeps as NetCDF."""
    import dataclasses

    from avgsim.calibration.oct_table import OCT_RANGES, OctCriteria, generate_oct

    options = {"cube": cube, "face": face, "sun": sun, "sun_phase_deg": sun_phase_deg}
    cfg = _config_from(ctx, config, options)
    desc = _sensor("oct", sensor)
    grid = OCT_RANGES if ranges is None else _floats("oct: --ranges", ranges, positive=True)
    if len(grid) < 3 or min(grid) <= 0 or len(set(grid)) != len(grid):
        _fail(f"oct: --ranges {grid}: expected at least three distinct positive ranges")
    _out_folder("oct", out)
    criteria = dataclasses.replace(OctCriteria(), max_tilt_deg=max_tilt_deg)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with (
        _study("oct", out, errors=(ValueError,)),
        Progress(
            TextColumn("[bold]oct {task.fields[stage]:<10}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} tasks"),
            TimeElapsedColumn(),
        ) as bar,
    ):
        tasks = {}

        def progress(stage, done, total):
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total, stage=stage)
            bar.update(tasks[stage], completed=done, total=total)

        result = generate_oct(
            out,
            config=cfg,
            sensor=desc,
            ranges=grid,
            criteria=criteria,
            validation_poses=validation_poses,
            seed=seed,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
        )
    typer.echo((out / "summary.md").read_text())
    typer.echo(
        f"Wrote {out}/: iload_oct.toml, iload_oct_fitted.toml, oct.png, summary.md, "
        "signal.nc, sizes.nc, validation.nc, sensor.toml"
    )
    if result.success_rate < criteria.required_success:
        raise typer.Exit(1)


@app.command()
def calibrate(
    ctx: typer.Context,
    out: ResumedOut = Path("calibrate-out"),
    config: SceneConfigOption = None,
    board: Annotated[
        str, typer.Option(help="Lens stage: rendered (the board through the lens) or drawn.")
    ] = "rendered",
    lens_frames: Annotated[
        int, typer.Option(min=4, max=1000, help="Lens stage: board poses.")
    ] = 24,
    oct_ranges: Annotated[
        str | None,
        typer.Option(help="OCT stage: table ranges, m (default: 19 from 1.5 to 300 m)."),
    ] = None,
    validation_poses: Annotated[
        int, typer.Option(min=1, max=100_000, help="OCT stage: acquisitions between ranges.")
    ] = 160,
    max_tilt_deg: Annotated[
        float, _float("OCT stage: tilt envelope, deg.", min=0.0, max=60.0)
    ] = 15.0,
    srt_ranges: Annotated[str, typer.Option(help="SRT corner-cube stage: ranges, m.")] = "3,6",
    lrt_ranges: Annotated[str, typer.Option(help="LRT corner-cube stage: ranges, m.")] = "10,30",
    tilts: Annotated[str, typer.Option(help="Corner-cube stages: tilts, deg.")] = "0,10,20,30",
    azimuths: Annotated[str, typer.Option(help="Corner-cube stages: tilt azimuths, deg.")] = "0,90",
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cube: CubeOption = _D.cube,
    face: FaceOption = _D.face,
    sun: SunOption = _D.sun,
    sun_phase_deg: SunPhaseOption = _D.sun_phase_deg,
    seed: Annotated[int, _seed("Every stage's seed.")] = 1,
    sensor: SensorOption = None,
):
    """The calibration campaign (docs/calibrate.md): lens calibration on a board, OCT
    generation and the corner-cube corrections of both targets for one sensor description,
    each stage on the ILOAD the ones before made, into one validated ILOAD with
    provenance. Each stage has its folder under OUT and resumes (the same command picks
    up where it stopped; local workers or Dask). Writes OUT/iload_calibrated.toml,
    iload_calibrated.bin, summary.md, sensor.toml."""
    from avgsim.calibration.calibrate import CalibrationError, CalibrationPlan
    from avgsim.calibration.calibrate import calibrate as run_calibration

    options = {"cube": cube, "face": face, "sun": sun, "sun_phase_deg": sun_phase_deg}
    cfg = _config_from(ctx, config, options)
    desc = _sensor("calibrate", sensor)
    if cfg.cube == "hollow":
        _fail("calibrate: hollow cubes have no refraction to correct; choose a solid --cube")
    try:
        plan = CalibrationPlan(
            lens_board=board,
            lens_frames=lens_frames,
            oct_ranges=None
            if oct_ranges is None
            else _floats("calibrate: --oct-ranges", oct_ranges, positive=True),
            oct_validation_poses=validation_poses,
            oct_max_tilt_deg=max_tilt_deg,
            srt_ranges=_floats("calibrate: --srt-ranges", srt_ranges, positive=True),
            lrt_ranges=_floats("calibrate: --lrt-ranges", lrt_ranges, positive=True),
            cube_tilts_deg=_floats("calibrate: --tilts", tilts),
            cube_tilt_azimuths_deg=_floats("calibrate: --azimuths", azimuths),
            seed=seed,
        )
    except CalibrationError as e:
        _fail(f"calibrate: {e}")
    _out_folder("calibrate", out)

    def progress(stage, message):
        typer.echo(f"calibrate {stage}: {message}", err=True)

    with _study("calibrate", out, errors=(CalibrationError,)):
        run_calibration(
            out,
            sensor=desc,
            config=cfg,
            plan=plan,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
        )
    typer.echo((out / "summary.md").read_text())
    typer.echo(
        f"Wrote {out}/: iload_calibrated.toml, iload_calibrated.bin, summary.md, sensor.toml, "
        "and a folder per stage (lens, oct, cornercube-srt, cornercube-lrt)"
    )


@app.command("serve")
def serve_command(
    ctx: typer.Context,
    bind: Annotated[
        str, typer.Option(help="ZeroMQ endpoint to bind, e.g. tcp://127.0.0.1:5555.")
    ] = "tcp://127.0.0.1:5555",
    config: SceneConfigOption = None,
    frames: Annotated[
        str,
        typer.Option(help="rendered (Mitsuba, the sensor's camera and imager) or drawn spots."),
    ] = "rendered",
    seed: Annotated[int, typer.Option(help=_help("seed"))] = _default("seed"),
    sensor: SensorOption = None,
    paced: Annotated[
        str | None,
        typer.Option(
            metavar="HOST:PORT[,HOST:PORT]",
            help="Paced instead of lockstep: the sensor on its own clock, CCSDS space packets "
            "over UDP bound to HOST:PORT; telemetry to the second address if given, else to "
            "the last sender (docs/interface.md, Paced).",
        ),
    ] = None,
):
    """Serve the simulated sensor to GN&C simulations (docs/interface.md): lockstep over
    ZeroMQ REQ/REP, each request the truth of the next exposure and AVGS command packets,
    each reply the sensor's response packets; or, with --paced, on the sensor's own clock
    over UDP. Runs until SIGINT or SIGTERM."""
    import threading

    from avgsim.interfaces.serve import SensorService, ServeError, serve

    cfg = _config_from(ctx, config, {"seed": seed})
    desc = _sensor("serve", sensor)
    if paced is not None:
        from avgsim.interfaces.paced import parse_addresses

        try:
            paced_bind, paced_to = parse_addresses(paced)
        except ValueError as e:
            _fail(f"serve: {e}")
    try:
        service = SensorService(desc, cfg, frames=frames)
    except ServeError as e:
        _fail(str(e))
    stop = threading.Event()
    old = {sg: signal.signal(sg, lambda *_: stop.set()) for sg in (signal.SIGINT, signal.SIGTERM)}

    def bound(endpoint):
        typer.echo(
            f"avgsim serve: {desc.name} ({frames} frames, seed {cfg.seed}) on {endpoint}; "
            "SIGINT or SIGTERM stops it",
            err=True,
        )

    try:
        if paced is not None:
            from avgsim.interfaces.paced import serve_paced

            hk = serve_paced(service, paced_bind, telemetry_to=paced_to, stop=stop, on_bound=bound)
            typer.echo(
                f"avgsim serve: stopped after {hk.exposures} exposures, {hk.commands} commands, "
                f"{hk.overruns} overruns, {hk.rejected} datagrams rejected",
                err=True,
            )
            return
        serve(service, bind, stop=stop, on_bound=bound)
    except Exception as e:  # a bind that fails: the address in use, a bad endpoint
        if type(e).__module__.startswith("zmq") or (paced and isinstance(e, OSError)):
            _fail(f"serve: cannot serve on {paced or bind}: {e}")
        raise
    finally:
        for sg, h in old.items():
            signal.signal(sg, h)
    typer.echo(f"avgsim serve: stopped after {service.requests} requests", err=True)


#: The most values one grid option (--ranges, --tilts, ...) takes.
MAX_GRID = 1000


def _floats(name, text, *, positive=False):
    """Comma-separated finite numbers, distinct (and > 0 if ``positive``)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        _fail(f"{name} is {text!r}; expected numbers separated by commas")
    if not all(math.isfinite(v) for v in values):
        _fail(f"{name} is {text!r}; expected finite numbers")
    if positive and min(values) <= 0:
        _fail(f"{name} is {text!r}; expected numbers > 0")
    if len(set(values)) != len(values):
        _fail(f"{name} {values}: values repeat")
    if len(values) > MAX_GRID:
        _fail(f"{name} has {len(values)} values; expected at most {MAX_GRID}")
    return values


@app.command()
def campaign(
    out: ResumedOut = Path("campaign-out"),
    approaches: Annotated[
        int,
        typer.Option(min=1, max=1_000_000, help="Seeded approaches (the fault classes in turn)."),
    ] = 1000,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    seed: Annotated[int, _seed("Campaign seed.")] = 0,
):
    """The sequence fault campaign (docs/flight-sensor.md): the flight sensor over seeded
    approaches on drawn spots (OE-like and DART targets, 1.5-300 m), one fault class each
    (glints, hot pixels, occlusions, dropouts, flares, the field's edge, range estimates
    off, the sun in the field). Writes OUT/campaign.nc and summary.md; exits 1 if any
    confident pose was wrong."""
    from avgsim.calibration.campaign import run_campaign

    _out_folder("campaign", out)
    with (
        _study("campaign", out),
        _sweep_bar("campaign", "approaches", approaches) as progress,
    ):
        ds = run_campaign(
            out,
            approaches,
            seed=seed,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
        )
    typer.echo((out / "summary.md").read_text())
    typer.echo(f"Wrote {out}/: campaign.nc, summary.md")
    if int(ds["confident_wrong"].sum()) > 0:
        raise typer.Exit(1)


@app.command()
def tilt(
    ctx: typer.Context,
    out: ResumedOut = Path("tilt-out"),
    config: SceneConfigOption = None,
    ranges: Annotated[
        str, typer.Option(help="Ranges, m (below 8 m the SRT is studied, above 30 m the LRT).")
    ] = "5,50",
    cubes: Annotated[str, typer.Option(help="Cube kinds, comma-separated.")] = (
        "hollow,solid_tir,solid_metal"
    ),
    tilts: Annotated[str, typer.Option(help="Tilts, deg.")] = "0,5,10,15,20,25,30,35,40,45",
    azimuths: Annotated[
        str, typer.Option(help="Tilt azimuths, deg (0: pitch, 90: yaw).")
    ] = "0,45,90",
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    face: FaceOption = _D.face,
    sun: SunOption = _D.sun,
    seed: Annotated[int, _seed("Render and noise seed.")] = 1,
    sensor: SensorOption = None,
):
    """Tilt-angle limits (docs/tilt.md): Acquisition over cube kind x range x tilt x tilt
    azimuth on rendered frames; the limit per target and cube against the active-area
    cut-off, the TIR limit and seed 002's ~18 deg (SRT) / ~27 deg (LRT). Writes
    OUT/tilt.nc, tilt.png, signal.png, summary.md."""
    from avgsim.calibration.tilt import tilt_study
    from avgsim.scenes import KINDS

    cfg = _config_from(ctx, config, {"face": face, "sun": sun})
    desc = _sensor("tilt", sensor)
    kinds = tuple(c.strip() for c in cubes.split(","))
    bad = [c for c in kinds if c not in KINDS]
    if bad:
        _fail(f"tilt: --cubes has {bad}; expected kinds among {', '.join(KINDS)}")
    grid = {
        "ranges": _floats("tilt: --ranges", ranges, positive=True),
        "tilts_deg": _floats("tilt: --tilts", tilts),
        "tilt_azimuths_deg": _floats("tilt: --azimuths", azimuths),
    }
    if not 0 <= min(grid["tilts_deg"]) <= max(grid["tilts_deg"]) < 90:
        _fail(f"tilt: --tilts is {tilts!r}; expected tilts from 0 to below 90 deg")
    _out_folder("tilt", out)
    with _study("tilt", out), _sweep_bar("tilt", "poses") as progress:
        tilt_study(
            out,
            cubes=kinds,
            config=cfg,
            sensor=desc,
            seed=seed,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
            **grid,
        )
    typer.echo((out / "summary.md").read_text())
    typer.echo(f"Wrote {out}/: tilt.nc, tilt.png, signal.png, summary.md, sensor.toml")


distortion_app = typer.Typer(
    help="Distortion studies: the lens (mrcal) and corner cubes.", no_args_is_help=True
)
app.add_typer(distortion_app, name="distortion")


@distortion_app.command("lens")
def distortion_lens(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("lens-out"),
    frames: Annotated[int, typer.Option(min=4, max=1000, help="Board poses in the campaign.")] = 24,
    splined: Annotated[bool, typer.Option(help="Also fit a splined model.")] = True,
    board: Annotated[
        str,
        typer.Option(
            help="drawn: Gaussian spots at the dots' true projections; rendered: the backlit "
            "board rendered through the lens, its pupil and focus."
        ),
    ] = "drawn",
    disc_radius: Annotated[
        float, _float("Dot radius of the rendered board, m.", min=0.001, max=0.039)
    ] = 0.015,
    focus: Annotated[
        float | None,
        _float("Focus distance for the rendered board, m (default: the camera's).", min=0.1),
    ] = None,
    seed: Annotated[int, _seed("Campaign seed.")] = 1,
    sensor: SensorOption = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace the study in a non-empty output folder.")
    ] = False,
):
    """Lens distortion (docs/distortion.md): a simulated dot-board campaign through the
    sensor description's lens (drawn dots, or the board rendered), dots found by the
    pipeline's centroids, fitted with mrcal (OPENCV8 and a splined model): reprojection
    error, difference from the true lens, projection uncertainty, the dots' feature bias;
    eq 4's flight correction from the fit, the description's ILOAD calibration and the
    fitted one against the true lens; Az/El residual maps. Writes OUT/summary.md,
    lens.png, fitted-*.cameramodel, iload_lens.toml, iload_lens_board_frame.toml,
    sensor.toml."""
    from avgsim.calibration.lens import SPLINED, lens_study

    desc = _sensor("distortion lens", sensor)
    if board not in ("drawn", "rendered"):
        _fail(f"distortion lens: --board is {board!r}; expected drawn or rendered")
    models = ("LENSMODEL_OPENCV8", SPLINED) if splined else ("LENSMODEL_OPENCV8",)
    _out_folder("distortion lens", out, run_files=LENS_FILES, overwrite=overwrite)
    desc.write(out, ["avgsim distortion lens: the sensor description of this study"])
    if board == "rendered":
        from avgsim.render import use_variant

        use_variant()
    try:
        lens_study(
            desc.camera,
            iload=desc.iload,
            lensmodels=models,
            n_frames=frames,
            seed=seed,
            out=out,
            notes=[desc.provenance() + " (sensor.toml)."],
            board=board,
            disc_radius=disc_radius,
            focus_m=focus,
        )
    except ValueError as e:
        _fail(f"distortion lens: {e}")
    typer.echo((out / "summary.md").read_text())
    typer.echo(
        f"Wrote {out}/: summary.md, lens.png, fitted-*.cameramodel, iload_lens.toml, "
        "iload_lens_board_frame.toml, sensor.toml"
    )


@distortion_app.command("cornercube")
def distortion_cornercube(
    ctx: typer.Context,
    out: ResumedOut = Path("cornercube-out"),
    config: SceneConfigOption = None,
    target: Annotated[str, typer.Option(help="srt or lrt.")] = "srt",
    ranges: Annotated[str, typer.Option(help="Ranges, m.")] = "3,6",
    tilts: Annotated[str, typer.Option(help="Tilts, deg.")] = "0,10,20,30",
    azimuths: Annotated[str, typer.Option(help="Tilt azimuths, deg.")] = "0,90",
    cube: CubeOption = _D.cube,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    seed: Annotated[int, _seed("Render and noise seed.")] = 1,
    sensor: SensorOption = None,
):
    """Corner-cube distortion (docs/distortion.md): spot offsets of solid cubes vs incidence from
    renders against the apparent-point model, its fitted scale, and the pose error with the
    correction applied inside the pose solution and without. Writes OUT/cornercube.nc,
    cornercube.png, summary.md."""
    from avgsim.calibration.cube_distortion import distortion_study

    cfg = _config_from(ctx, config, {"cube": cube})
    desc = _sensor("distortion cornercube", sensor)
    if target not in ("srt", "lrt"):
        _fail(f"distortion cornercube: --target is {target!r}; expected srt or lrt")
    if cfg.cube == "hollow":
        _fail("distortion cornercube: hollow cubes have no refraction; choose a solid --cube")
    grid = {
        "ranges": _floats("distortion cornercube: --ranges", ranges, positive=True),
        "tilts_deg": _floats("distortion cornercube: --tilts", tilts),
        "tilt_azimuths_deg": _floats("distortion cornercube: --azimuths", azimuths),
    }
    _out_folder("distortion cornercube", out)
    with _study("distortion cornercube", out):
        distortion_study(
            out,
            role=target,
            config=cfg,
            sensor=desc,
            seed=seed,
            workers=workers,
            scheduler=scheduler,
            **grid,
        )
    typer.echo((out / "summary.md").read_text())
    wrote = "cornercube.nc, cornercube.png, summary.md, sensor.toml"
    if (out / "iload_cornercube.toml").is_file():
        wrote += ", iload_cornercube.toml"
    typer.echo(f"Wrote {out}/: {wrote}")


config_app = typer.Typer(
    help="The approach configuration: defaults and files.", no_args_is_help=True
)
app.add_typer(config_app, name="config")


@config_app.command("show")
def config_show(
    config: Annotated[
        Path | None, typer.Option(help="Show this file merged over the defaults (validated).")
    ] = None,
):
    """Print the approach configuration as TOML: every key with its default, unit, bounds
    and meaning (with --config: the file's values, after validation)."""
    from avgsim.sim.config import ConfigError, load_config

    try:
        cfg = load_config(config) if config is not None else ApproachConfig()
    except ConfigError as e:
        _fail(str(e))
    typer.echo(cfg.to_toml())


sensor_app = typer.Typer(
    help="The sensor description: camera, imager, lasers, ILOAD, targets (docs/sensor.md).",
    no_args_is_help=True,
)
app.add_typer(sensor_app, name="sensor")


@sensor_app.command("show")
def sensor_show(
    sensor: Annotated[
        str,
        typer.Argument(help="A sensor description TOML, or a shipped one: oe, dart."),
    ] = "oe",
    resolved: Annotated[
        bool,
        typer.Option(
            help="Print the description made self-contained (lens model, Target Matrices "
            "and ILOAD inline, the files read with their SHA-256), as runs record it."
        ),
    ] = False,
):
    """Validate a sensor description and print it: the file as written (the shipped
    default with no argument; copy it to start your own), or with --resolved everything
    it refers to inline. A description with problems is refused with every problem
    listed."""
    from avgsim.sim.description import SHIPPED_SENSORS, shipped_text

    desc = _sensor("sensor show", sensor, flag="")
    if resolved:
        typer.echo(desc.to_toml([f"avgsim sensor show --resolved {sensor}"]), nl=False)
    elif sensor in SHIPPED_SENSORS:
        typer.echo(shipped_text(sensor), nl=False)
    else:
        typer.echo(Path(sensor).read_text(), nl=False)
    typer.echo(f"# {desc.provenance()}", err=True)


@app.command()
def info():
    """Versions, the LLVM library Dr.Jit will use, and whether a GPU is visible."""
    import avgsim

    typer.echo(f"avgsim {avgsim.__version__} on Python {platform.python_version()}")
    for dist in ("numpy", "scipy", "numba", "mitsuba", "drjit", "mrcal", "opencv-python-headless"):
        try:
            typer.echo(f"  {dist:<24} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            typer.echo(f"  {dist:<24} not installed")
    typer.echo(f"  DRJIT_LIBLLVM_PATH       {os.environ.get('DRJIT_LIBLLVM_PATH', 'not found')}")
    gpu = any(os.path.exists(p) for p in ("/dev/nvidia0", "/proc/driver/nvidia/version"))
    typer.echo(f"  NVIDIA GPU               {'present' if gpu else 'none'}")


def main():
    app()
