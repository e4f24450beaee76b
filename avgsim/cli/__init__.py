"""The avgsim command line: the typer app, every command and sub-app registered here, in
the order ``avgsim --help`` lists them.

Modules
-------
common
    What the commands share: the usage error, the output folder, signals, progress bars,
    the configuration and sensor options, grids, the defaults read from the library.
run
    cycle, approach, demo, render, process: the commands that fly the sensor.
studies
    oct, calibrate (the calibration campaign), campaign, tilt, distortion lens, distortion
    cornercube, distortion centroid.
serve
    serve: the sensor served to GN&C simulations.
describe
    config show, sensor show, info.

Each command parses its options, checks them, calls the library and reports. The library
is imported inside the commands, and the studies' defaults are read from it only when a
command needs them (common.library_default): building the command line (``avgsim
--help``) imports no more of it than avgsim.sim.config, whose ApproachConfig gives the
scene options their help and defaults.
"""

import typer

from avgsim.cli import describe, envelope, run, serve, studies

__all__ = ["app", "main"]

app = typer.Typer(
    help="avgsim: simulation and calibration of AVGS-class video guidance sensors.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

app.command()(run.cycle)
app.command()(run.approach)
app.command()(run.demo)
app.command()(run.render)
app.command()(run.process)
app.command("oct")(studies.oct_command)
app.command()(studies.calibrate)
app.command("serve")(serve.serve_command)
app.command()(studies.campaign)
app.command()(studies.tilt)
app.command("envelope")(envelope.envelope_command)

distortion_app = typer.Typer(
    help="Distortion studies: the lens (mrcal), corner cubes and centroid bias.",
    no_args_is_help=True,
)
distortion_app.command("lens")(studies.distortion_lens)
distortion_app.command("cornercube")(studies.distortion_cornercube)
distortion_app.command("centroid")(studies.distortion_centroid)
app.add_typer(distortion_app, name="distortion")

config_app = typer.Typer(
    help="The approach configuration: defaults and files.", no_args_is_help=True
)
config_app.command("show")(describe.config_show)
app.add_typer(config_app, name="config")

sensor_app = typer.Typer(
    help="The sensor description: camera, imager, lasers, ILOAD, targets (docs/sensor.md).",
    no_args_is_help=True,
)
sensor_app.command("show")(describe.sensor_show)
app.add_typer(sensor_app, name="sensor")

app.command()(describe.info)


def main():
    """Run the command line (the ``avgsim`` script). A renderer that cannot run here (no
    LLVM for Dr.Jit's CPU backend, an ``AVGSIM_VARIANT`` that cannot be set) is reported
    as ``avgsim: <what>`` with exit status 2, not a traceback."""
    from avgsim.llvm import LLVMNotFoundError, VariantError, forced_variant

    try:
        forced_variant()  # a name it does not know: refused before any command runs
        app()
    except (LLVMNotFoundError, VariantError) as e:
        typer.echo(f"avgsim: {e}", err=True)
        raise SystemExit(2) from None
