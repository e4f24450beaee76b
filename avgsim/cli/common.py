"""What the commands share: the usage error, the output folder, signals, progress bars, the
configuration and sensor options, comma-separated grids and the defaults read from the
library."""

import contextlib
import dataclasses
import functools
import inspect
import math
import os
import shutil
import signal
from pathlib import Path
from typing import Annotated

import typer

from avgsim.sim.config import SEED_MAX, ApproachConfig

__all__ = [
    "APPROACH_FILES",
    "DEFAULTS",
    "LENS_FILES",
    "MAX_GRID",
    "RENDER_FILES",
    "CubeOption",
    "FaceOption",
    "Interrupted",
    "LibraryDefault",
    "ResumedOut",
    "SceneConfigOption",
    "SchedulerOption",
    "SensorOption",
    "SunOption",
    "SunPhaseOption",
    "WorkersOption",
    "config_from",
    "config_help",
    "fail",
    "float_option",
    "interruptible",
    "library_default",
    "out_folder",
    "parse_floats",
    "run_study",
    "seed_option",
    "sensor_from",
    "study",
    "sweep_bar",
]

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

#: The most values one grid option (--ranges, --tilts, ...) takes.
MAX_GRID = 1000

#: The approach configuration's defaults, which every scene option shows.
DEFAULTS = ApproachConfig()


def fail(message):
    """Print ``avgsim: message`` to stderr and exit 2 (a usage error)."""
    typer.echo(f"avgsim: {message}", err=True)
    raise typer.Exit(2)


def _finite(value):
    # click's FloatRange lets nan and inf through (every comparison with nan is false)
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value!r} is not a finite number.")
    return value


def float_option(help, *flags, min=None, max=None, **kwargs):
    """A float option that refuses nan and inf, with optional bounds."""
    return typer.Option(*flags, min=min, max=max, callback=_finite, help=help, **kwargs)


def seed_option(help):
    """A seed option: an integer 0 to SEED_MAX (the EXR header's int32 attribute)."""
    return typer.Option(min=0, max=SEED_MAX, help=help)


class LibraryDefault:
    """An option's default read from the library when first needed: called for a run that
    leaves the option out, printed (``str``) by the command's --help. Building the command
    line, as ``avgsim --help`` does, so imports no library module for it."""

    def __init__(self, read):
        self._read = functools.cache(read)

    def __call__(self):
        return self._read()

    def __str__(self):
        return str(self())


def _number_text(v):
    # the shortest text that reads back as v: 5.0 -> "5", 0.015 -> "0.015"
    text = f"{v:g}"
    return text if float(text) == v else repr(v)


def library_default(source, name, *, text=False):
    """The library's default of ``name``: ``source()`` returns a function or class (the
    default in its signature) or an instance (its attribute: a dataclass's defaults). With
    ``text``, a tuple is rendered as the comma-separated text the option takes ("3,6")."""

    def read():
        obj = source()
        if callable(obj):
            value = inspect.signature(obj).parameters[name].default
        else:
            value = getattr(obj, name)
        if text:
            value = ",".join(v if isinstance(v, str) else _number_text(v) for v in value)
        return value

    return LibraryDefault(read)


@contextlib.contextmanager
def sweep_bar(label, unit, total=None):
    """A progress bar for a sweep; yields the ``progress(done, total)`` callback."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn(f"[bold]{label}"), BarColumn(),
        TextColumn(f"{{task.completed}}/{{task.total}} {unit}"), TimeElapsedColumn(),
    ) as bar:  # fmt: skip
        task = bar.add_task(label, total=total)
        yield lambda done, n: bar.update(task, completed=done, total=n)


def out_folder(command, out, *, run_files=None, overwrite=False):
    """Make the output folder ready before any work: create it (with its parents), refuse
    a file in its place and, for a command that writes a new run (``run_files`` given), a
    folder that is not empty unless ``overwrite``, which removes what the previous run
    wrote (``run_files``; other files are left). Commands whose runs resume pass no
    ``run_files``."""
    if out.exists() and not out.is_dir():
        fail(f"{command}: {out} exists and is not a folder")
    if run_files is not None and out.is_dir() and any(out.iterdir()):
        if not overwrite:
            fail(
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
        fail(f"{command}: cannot create the output folder {out}: {e.strerror}")
    if not os.access(out, os.W_OK | os.X_OK):
        fail(f"{command}: the output folder {out} is not writable")


class Interrupted:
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
def interruptible():
    """SIGINT and SIGTERM both end the work the way Ctrl-C does (KeyboardInterrupt, which
    the runs catch to write what they have); a signal after ``disarm()``, or a second one,
    is only recorded, so that the run's files are finished. Yields an Interrupted."""
    import threading

    state = Interrupted()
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
def study(command, out, errors=()):
    """The body of a resumable study writing to ``out``: its SweepError (and ``errors``)
    become a usage error; SIGINT or SIGTERM stops it with the results so far saved (the
    sweep engine checkpoints on the way out) and exits 130 or 143."""
    from avgsim.calibration.sweep import SweepError

    with interruptible() as stop:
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
            fail(f"{command}: {e}")


def run_study(command, out, function, *, wrote, bar=None, errors=(), **kwargs):
    """Run a resumable study into ``out`` and report it: the folder made ready
    (``out_folder``), ``function(out, **kwargs)`` inside ``study`` (with ``progress=``
    from the context manager ``bar``, if given), then its ``summary.md`` and ``Wrote
    OUT/: wrote`` printed (``wrote(out)`` when it is a function of what was written).
    Returns what ``function`` returned."""
    out_folder(command, out)
    with study(command, out, errors), bar or contextlib.nullcontext() as progress:
        if bar is not None:
            kwargs["progress"] = progress
        result = function(out, **kwargs)
    typer.echo((out / "summary.md").read_text())
    typer.echo(f"Wrote {out}/: {wrote(out) if callable(wrote) else wrote}")
    return result


def config_help(name):
    """An option's help text from ApproachConfig's field (one source for both)."""
    m = next(f for f in dataclasses.fields(ApproachConfig) if f.name == name).metadata
    unit = f", {m['unit']}" if m["unit"] else ""
    choices = f" One of: {', '.join(m['choices']())}." if m["choices"] else ""
    return m["help"] + unit + "." + choices


def config_from(ctx, config, options):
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
        fail(str(e))


def sensor_from(command, value, flag="--sensor "):
    """The sensor description of ``--sensor`` (default: the shipped one), or a usage error
    listing every problem of the file."""
    from avgsim.sim.description import SensorDescriptionError, default_sensor, load_sensor

    if value is None:
        return default_sensor()
    try:
        return load_sensor(value)
    except SensorDescriptionError as e:
        fail(f"{command}: {flag}{e}")


def parse_floats(name, text, *, positive=False):
    """Comma-separated finite numbers, distinct (and > 0 if ``positive``)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        fail(f"{name} is {text!r}; expected numbers separated by commas")
    if not all(math.isfinite(v) for v in values):
        fail(f"{name} is {text!r}; expected finite numbers")
    if positive and min(values) <= 0:
        fail(f"{name} is {text!r}; expected numbers > 0")
    if len(set(values)) != len(values):
        fail(f"{name} {values}: values repeat")
    if len(values) > MAX_GRID:
        fail(f"{name} has {len(values)} values; expected at most {MAX_GRID}")
    return values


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
        "docs/sensor.md), or a shipped one: oe (the default), oe-cw, dart. `avgsim sensor show` "
        "prints it.",
    ),
]

#: The scene options several commands share (help, bounds and defaults from ApproachConfig).
CubeOption = Annotated[str, typer.Option(help=config_help("cube"))]
FaceOption = Annotated[str, typer.Option(help=config_help("face"))]
SunOption = Annotated[bool, typer.Option(help=config_help("sun"))]
SunPhaseOption = Annotated[float, typer.Option(help=config_help("sun_phase_deg"))]
