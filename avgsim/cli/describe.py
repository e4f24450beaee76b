"""The commands that describe without simulating: config show (the approach
configuration), sensor show (a sensor description) and info (versions, LLVM, GPU)."""

import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Annotated

import typer

from avgsim.cli.common import fail, sensor_from
from avgsim.validation import read_input_file

__all__ = ["config_show", "info", "sensor_show"]


def config_show(
    config: Annotated[
        Path | None, typer.Option(help="Show this file merged over the defaults (validated).")
    ] = None,
):
    """Print the approach configuration as TOML: every key with its default, unit, bounds
    and meaning (with --config: the file's values, after validation)."""
    from avgsim.sim.config import ApproachConfig, ConfigError, load_config

    try:
        cfg = load_config(config) if config is not None else ApproachConfig()
    except ConfigError as e:
        fail(str(e))
    typer.echo(cfg.to_toml())


def sensor_show(
    sensor: Annotated[
        str,
        typer.Argument(help="A sensor description TOML, or a shipped one: oe, oe-cw, dart."),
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

    desc = sensor_from("sensor show", sensor, flag="")
    if resolved:
        typer.echo(desc.to_toml([f"avgsim sensor show --resolved {sensor}"]), nl=False)
    elif sensor in SHIPPED_SENSORS:
        typer.echo(shipped_text(sensor), nl=False)
    else:
        typer.echo(read_input_file(sensor).decode("utf-8"), nl=False)
    typer.echo(f"# {desc.provenance()}", err=True)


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
