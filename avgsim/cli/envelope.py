"""envelope: the sensor's envelope as a trade study, analytic (docs/envelope.md). Its
defaults are the library's own (``calibration.envelope.envelope``'s signature)."""

from pathlib import Path
from typing import Annotated

import typer

from avgsim.cli.common import (
    SensorOption,
    fail,
    float_option,
    library_default,
    out_folder,
    sensor_from,
)

__all__ = ["envelope_command"]

#: The ``--ranges`` default: ``calibration.envelope.DEFAULT_RANGES_M``.
DEFAULT_RANGES = "1:1000:200"
#: The ratio of analytic to rendered that ``--check`` accepts, either way.
CHECK_TOLERANCE = 0.10


def _envelope():
    from avgsim.calibration.envelope import envelope

    return envelope


def envelope_command(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("envelope-out"),
    sensor: SensorOption = None,
    vary: Annotated[
        str | None,
        typer.Option(
            help="KEY=V1,V2,...: the envelope for each value of one key: laser.power_w, "
            "laser.gate_s, filter.bandwidth_nm, plate.reflectance, plate.margin_m, srt.aperture_m, "
            "lrt.aperture_m, srt.divergence_rad, lrt.divergence_rad, camera.focal_length_mm."
        ),
    ] = None,
    sun_incidence_deg: Annotated[
        float,
        float_option(
            "The sun's angle from the plates' normal, deg (0: the worst; 90: no sun).",
            min=0.0,
            max=90.0,
        ),
    ] = library_default(_envelope, "sun_incidence_deg"),
    tilt_deg: Annotated[
        float,
        float_option("The targets' tilt toward the laser's side, deg.", min=0.0, max=60.0),
    ] = library_default(_envelope, "tilt_deg"),
    ranges: Annotated[
        str,
        typer.Option(help="Ranges, m: FIRST:LAST:N (N geometrically spaced) or comma-separated."),
    ] = DEFAULT_RANGES,
    phase: Annotated[
        str,
        typer.Option(
            help="The spots' sub-pixel phase the margins and limits are made at: worst (a "
            "corner, what every attitude is sure of) or mean (a random attitude's typical case)."
        ),
    ] = library_default(_envelope, "phase"),
    check: Annotated[
        bool,
        typer.Option(
            help="Also render 10, 30 and 100 m with Mitsuba (the description as given) and "
            "print the analytic / rendered ratios; exit 1 if a spot standing alone is off "
            "by more than 10%."
        ),
    ] = False,
    overwrite: Annotated[
        bool, typer.Option(help="Replace the envelope in a non-empty output folder.")
    ] = False,
):
    """The sensor's envelope as a trade study, analytic, in seconds (docs/envelope.md): per
    range and target, the dimmest reflector's spot and peak pixel (worst and best pixel
    phase) at full laser power and the exposure cap at the worst tilt, the sun on the
    black plates, the threshold, the SNR and margins, and the ranges each target is
    acquired and tracked at; with --vary, for each value of one key. Writes
    OUT/envelope.nc, envelope.md, envelope.png, sensor.toml (and check.md with --check)."""
    from avgsim.calibration.envelope import (
        ENVELOPE_FILES,
        check_envelope,
        check_table,
        check_worst,
        envelope,
        envelope_table,
        parse_ranges,
        parse_vary,
        write_envelope,
    )
    from avgsim.files import write_text

    desc = sensor_from("envelope", sensor)
    try:
        varied = None if vary is None else parse_vary(vary)
    except ValueError as e:
        fail(f"envelope: --vary {vary!r}: {e}")
    try:
        grid = parse_ranges(ranges)
    except ValueError as e:
        fail(f"envelope: --ranges {str(e).removeprefix('ranges: ')}")
    try:
        ds = envelope(
            desc,
            ranges_m=grid,
            tilt_deg=tilt_deg,
            sun_incidence_deg=sun_incidence_deg,
            vary=varied,
            phase=phase,
        )
    except ValueError as e:
        fail(f"envelope: {e}")
    out_folder("envelope", out, run_files=(*ENVELOPE_FILES, "check.md"), overwrite=overwrite)
    write_envelope(ds, out, sensor=desc)
    typer.echo(envelope_table(ds))
    wrote = "envelope.nc, envelope.md, envelope.png, sensor.toml"
    if not check:
        typer.echo(f"Wrote {out}/: {wrote}")
        return
    rows = check_envelope(desc, tilt_deg=tilt_deg, sun_incidence_deg=sun_incidence_deg)
    text = (
        f"Check: {desc.provenance()}\n\nAnalytic / rendered (Mitsuba), tilt {tilt_deg:g} deg, "
        f"sun at {sun_incidence_deg:g} deg, the description as given.\n\n" + check_table(rows)
    )
    write_text(out / "check.md", text)
    typer.echo(text)
    typer.echo(f"Wrote {out}/: {wrote}, check.md")
    worst = check_worst(rows)
    if any(abs(v - 1.0) > CHECK_TOLERANCE for v in worst.values() if v == v):
        typer.echo(
            f"avgsim: envelope --check: a ratio is beyond {CHECK_TOLERANCE:.0%} of 1", err=True
        )
        raise typer.Exit(1)
