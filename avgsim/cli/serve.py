"""The serve command: the simulated sensor served to GN&C simulations, lockstep over ZeroMQ
or paced over UDP (docs/interface.md)."""

import contextlib
import signal
import threading
from typing import Annotated

import typer

from avgsim.cli.common import (
    DEFAULTS,
    SceneConfigOption,
    SensorOption,
    config_from,
    config_help,
    fail,
    library_default,
    sensor_from,
)

__all__ = ["serve_command"]


def _serve():
    from avgsim.interfaces.serve import serve

    return serve


def _sensor_service():
    from avgsim.interfaces.serve import SensorService

    return SensorService


def serve_command(
    ctx: typer.Context,
    bind: Annotated[
        str, typer.Option(help="ZeroMQ endpoint to bind, e.g. tcp://127.0.0.1:5555.")
    ] = library_default(_serve, "bind"),
    config: SceneConfigOption = None,
    frames: Annotated[
        str,
        typer.Option(help="rendered (Mitsuba, the sensor's camera and imager) or drawn spots."),
    ] = library_default(_sensor_service, "frames"),
    seed: Annotated[int, typer.Option(help=config_help("seed"))] = DEFAULTS.seed,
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
    from avgsim.interfaces.serve import SensorService, ServeError, serve

    cfg = config_from(ctx, config, {"seed": seed})
    desc = sensor_from("serve", sensor)
    if paced is not None:
        from avgsim.interfaces.paced import parse_addresses

        try:
            paced_bind, paced_to = parse_addresses(paced)
        except ValueError as e:
            fail(f"serve: {e}")
    try:
        service = SensorService(desc, cfg, frames=frames)
    except ServeError as e:
        fail(str(e))

    def bound(endpoint):
        typer.echo(
            f"avgsim serve: {desc.name} ({frames} frames, seed {cfg.seed}) on {endpoint}; "
            "SIGINT or SIGTERM stops it",
            err=True,
        )

    with _stop_on_signals() as stop:
        try:
            if paced is not None:
                from avgsim.interfaces.paced import serve_paced

                hk = serve_paced(
                    service, paced_bind, telemetry_to=paced_to, stop=stop, on_bound=bound
                )
                typer.echo(
                    f"avgsim serve: stopped after {hk.exposures} exposures, {hk.commands} "
                    f"commands, {hk.overruns} overruns, {hk.rejected} datagrams rejected",
                    err=True,
                )
                return
            serve(service, bind, stop=stop, on_bound=bound)
        except Exception as e:  # a bind that fails: the address in use, a bad endpoint
            if type(e).__module__.startswith("zmq") or (paced and isinstance(e, OSError)):
                fail(f"serve: cannot serve on {paced or bind}: {e}")
            raise
    typer.echo(f"avgsim serve: stopped after {service.requests} requests", err=True)


@contextlib.contextmanager
def _stop_on_signals():
    """Yield a threading.Event that SIGINT and SIGTERM set (the server's stop); the previous
    handlers are restored on the way out."""
    stop = threading.Event()
    old = {sg: signal.signal(sg, lambda *_: stop.set()) for sg in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sg, h in old.items():
            signal.signal(sg, h)
