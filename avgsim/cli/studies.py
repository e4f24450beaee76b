"""The studies: oct (Optical Calibration Table generation), calibrate (the calibration
campaign: lens, OCT, both targets' corner cubes, into one ILOAD), campaign (the sequence
fault campaign), tilt (tilt-angle limits), distortion lens and distortion cornercube. Their
grid, size and seed defaults are the library's own (the functions' signatures,
``CalibrationPlan``)."""

import contextlib
import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from avgsim.cli.common import (
    DEFAULTS,
    LENS_FILES,
    CubeOption,
    FaceOption,
    ResumedOut,
    SceneConfigOption,
    SchedulerOption,
    SensorOption,
    SunOption,
    SunPhaseOption,
    WorkersOption,
    config_from,
    fail,
    float_option,
    library_default,
    out_folder,
    parse_floats,
    run_study,
    seed_option,
    sensor_from,
    sweep_bar,
)

__all__ = [
    "calibrate",
    "campaign",
    "distortion_centroid",
    "distortion_cornercube",
    "distortion_lens",
    "oct_command",
    "tilt",
]


# The library objects whose defaults the options show, imported when first needed.
def _generate_oct():
    from avgsim.calibration.oct_table import generate_oct

    return generate_oct


def _oct_criteria():
    from avgsim.calibration.oct_table import OctCriteria

    return OctCriteria()


def _run_campaign():
    from avgsim.calibration.campaign import run_campaign

    return run_campaign


def _tilt_study():
    from avgsim.calibration.tilt import tilt_study

    return tilt_study


def _lens_study():
    from avgsim.calibration.lens import lens_study

    return lens_study


def _centroid_study():
    from avgsim.calibration.centroid_bias import centroid_study

    return centroid_study


def _distortion_study():
    from avgsim.calibration.cube_distortion import distortion_study

    return distortion_study


# The OCT's options, shared by oct and calibrate's OCT stage (each with its own help).
def _oct_ranges_option(help):
    return Annotated[str | None, typer.Option(help=help)]


def _validation_poses_option(help):
    return Annotated[int, typer.Option(min=1, max=100_000, help=help)]


def _max_tilt_option(help):
    return Annotated[float, float_option(help, min=0.0, max=60.0)]


def oct_command(
    ctx: typer.Context,
    out: ResumedOut = Path("oct-out"),
    config: SceneConfigOption = None,
    ranges: _oct_ranges_option(
        "Table ranges, m, comma-separated (default: 19 from 1.5 to 300 m)."
    ) = None,
    validation_poses: _validation_poses_option(
        "Acquisitions between the table's ranges."
    ) = library_default(_generate_oct, "validation_poses"),
    max_tilt_deg: _max_tilt_option("Tilt envelope of sizes and validation, deg.") = library_default(
        _oct_criteria, "max_tilt_deg"
    ),
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cube: CubeOption = DEFAULTS.cube,
    face: FaceOption = DEFAULTS.face,
    sun: SunOption = DEFAULTS.sun,
    sun_phase_deg: SunPhaseOption = DEFAULTS.sun_phase_deg,
    seed: Annotated[int, seed_option("Render, noise and validation seed.")] = library_default(
        _generate_oct, "seed"
    ),
    sensor: SensorOption = None,
):
    """Generate an Optical Calibration Table from renders of the scene (docs/oct.md): laser
    powers, exposure, threshold and spot-size gates per range, the DART-style polynomial
    fit, plots, and Acquisition validated between the table's ranges. Writes
    OUT/iload_oct.toml (tabulated) and OUT/iload_oct_fitted.toml (fitted), ILOADs ready
    for the sensor, with oct.png, summary.md and the sweeps as NetCDF."""
    from avgsim.calibration.oct_table import OCT_RANGES, OctCriteria, generate_oct

    options = {"cube": cube, "face": face, "sun": sun, "sun_phase_deg": sun_phase_deg}
    cfg = config_from(ctx, config, options)
    desc = sensor_from("oct", sensor)
    grid = OCT_RANGES if ranges is None else parse_floats("oct: --ranges", ranges, positive=True)
    if len(grid) < 3 or min(grid) <= 0 or len(set(grid)) != len(grid):
        fail(f"oct: --ranges {grid}: expected at least three distinct positive ranges")
    criteria = dataclasses.replace(OctCriteria(), max_tilt_deg=max_tilt_deg)
    result = run_study(
        "oct",
        out,
        generate_oct,
        wrote="iload_oct.toml, iload_oct_fitted.toml, oct.png, summary.md, signal.nc, "
        "sizes.nc, validation.nc, sensor.toml",
        bar=_stages_bar(),
        errors=(ValueError,),
        config=cfg,
        sensor=desc,
        ranges=grid,
        criteria=criteria,
        validation_poses=validation_poses,
        seed=seed,
        workers=workers,
        scheduler=scheduler,
    )
    if result.success_rate < criteria.required_success:
        raise typer.Exit(1)


@contextlib.contextmanager
def _stages_bar():
    """A progress bar per stage of the OCT generation; yields the ``progress(stage, done,
    total)`` callback."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]oct {task.fields[stage]:<10}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} tasks"),
        TimeElapsedColumn(),
    ) as bar:
        tasks = {}

        def progress(stage, done, total):
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total, stage=stage)
            bar.update(tasks[stage], completed=done, total=total)

        yield progress


def campaign(
    out: ResumedOut = Path("campaign-out"),
    approaches: Annotated[
        int,
        typer.Option(min=1, max=1_000_000, help="Seeded approaches (the fault classes in turn)."),
    ] = library_default(_run_campaign, "n_approaches"),
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    seed: Annotated[int, seed_option("Campaign seed.")] = library_default(_run_campaign, "seed"),
):
    """The sequence fault campaign (docs/flight-sensor.md): the flight sensor over seeded
    approaches on drawn spots (OE-like and DART targets, 1.5-300 m), one fault class each
    (glints, hot pixels, occlusions, dropouts, flares, the field's edge, range estimates
    off, the sun in the field). Writes OUT/campaign.nc and summary.md; exits 1 if any
    confident pose was wrong."""
    from avgsim.calibration.campaign import run_campaign

    ds = run_study(
        "campaign",
        out,
        run_campaign,
        wrote="campaign.nc, summary.md",
        bar=sweep_bar("campaign", "approaches", approaches),
        n_approaches=approaches,
        seed=seed,
        workers=workers,
        scheduler=scheduler,
    )
    if int(ds["confident_wrong"].sum()) > 0:
        raise typer.Exit(1)


def tilt(
    ctx: typer.Context,
    out: ResumedOut = Path("tilt-out"),
    config: SceneConfigOption = None,
    ranges: Annotated[
        str, typer.Option(help="Ranges, m (below 8 m the SRT is studied, above 30 m the LRT).")
    ] = library_default(_tilt_study, "ranges", text=True),
    cubes: Annotated[str, typer.Option(help="Cube kinds, comma-separated.")] = library_default(
        _tilt_study, "cubes", text=True
    ),
    tilts: Annotated[str, typer.Option(help="Tilts, deg.")] = library_default(
        _tilt_study, "tilts_deg", text=True
    ),
    azimuths: Annotated[
        str, typer.Option(help="Tilt azimuths, deg (0: pitch, 90: yaw).")
    ] = library_default(_tilt_study, "tilt_azimuths_deg", text=True),
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    face: FaceOption = DEFAULTS.face,
    sun: SunOption = DEFAULTS.sun,
    seed: Annotated[int, seed_option("Render and noise seed.")] = library_default(
        _tilt_study, "seed"
    ),
    sensor: SensorOption = None,
):
    """Tilt-angle limits (docs/tilt.md): Acquisition over cube kind x range x tilt x tilt
    azimuth on rendered frames; the limit per target and cube against the active-area
    cut-off, the TIR limit and seed 002's ~18 deg (SRT) / ~27 deg (LRT). Writes
    OUT/tilt.nc, tilt.png, signal.png, summary.md."""
    from avgsim.calibration.tilt import tilt_study

    cfg = config_from(ctx, config, {"face": face, "sun": sun})
    desc = sensor_from("tilt", sensor)
    kinds = _cube_kinds(cubes)
    grid = _sweep_grid("tilt", ranges, tilts, azimuths)
    if not 0 <= min(grid["tilts_deg"]) <= max(grid["tilts_deg"]) < 90:
        fail(f"tilt: --tilts is {tilts!r}; expected tilts from 0 to below 90 deg")
    run_study(
        "tilt",
        out,
        tilt_study,
        wrote="tilt.nc, tilt.png, signal.png, summary.md, sensor.toml",
        bar=sweep_bar("tilt", "poses"),
        cubes=kinds,
        config=cfg,
        sensor=desc,
        seed=seed,
        workers=workers,
        scheduler=scheduler,
        **grid,
    )


def _cube_kinds(cubes):
    """``--cubes`` as a tuple of cube kinds, or a usage error."""
    from avgsim.scenes import KINDS

    kinds = tuple(c.strip() for c in cubes.split(","))
    bad = [c for c in kinds if c not in KINDS]
    if bad:
        fail(f"tilt: --cubes has {bad}; expected kinds among {', '.join(KINDS)}")
    return kinds


def _sweep_grid(command, ranges, tilts, azimuths):
    """``--ranges``, ``--tilts`` and ``--azimuths`` as the study's grid keywords."""
    return {
        "ranges": parse_floats(f"{command}: --ranges", ranges, positive=True),
        "tilts_deg": parse_floats(f"{command}: --tilts", tilts),
        "tilt_azimuths_deg": parse_floats(f"{command}: --azimuths", azimuths),
    }


def distortion_lens(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("lens-out"),
    frames: Annotated[
        int, typer.Option(min=4, max=1000, help="Board poses in the campaign.")
    ] = library_default(_lens_study, "n_frames"),
    splined: Annotated[bool, typer.Option(help="Also fit a splined model.")] = True,
    board: Annotated[
        str,
        typer.Option(
            help="drawn: Gaussian spots at the dots' true projections; rendered: the backlit "
            "board rendered through the lens, its pupil and focus."
        ),
    ] = library_default(_lens_study, "board"),
    disc_radius: Annotated[
        float, float_option("Dot radius of the rendered board, m.", min=0.001, max=0.039)
    ] = library_default(_lens_study, "disc_radius"),
    focus: Annotated[
        float | None,
        float_option("Focus distance for the rendered board, m (default: the camera's).", min=0.1),
    ] = None,
    seed: Annotated[int, seed_option("Campaign seed.")] = library_default(_lens_study, "seed"),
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

    desc = sensor_from("distortion lens", sensor)
    if board not in ("drawn", "rendered"):
        fail(f"distortion lens: --board is {board!r}; expected drawn or rendered")
    models = ("LENSMODEL_OPENCV8", SPLINED) if splined else ("LENSMODEL_OPENCV8",)
    out_folder("distortion lens", out, run_files=LENS_FILES, overwrite=overwrite)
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
        fail(f"distortion lens: {e}")
    typer.echo((out / "summary.md").read_text())
    typer.echo(
        f"Wrote {out}/: summary.md, lens.png, fitted-*.cameramodel, iload_lens.toml, "
        "iload_lens_board_frame.toml, sensor.toml"
    )


def distortion_cornercube(
    ctx: typer.Context,
    out: ResumedOut = Path("cornercube-out"),
    config: SceneConfigOption = None,
    target: Annotated[str, typer.Option(help="srt or lrt.")] = library_default(
        _distortion_study, "role"
    ),
    ranges: Annotated[str, typer.Option(help="Ranges, m.")] = library_default(
        _distortion_study, "ranges", text=True
    ),
    tilts: Annotated[str, typer.Option(help="Tilts, deg.")] = library_default(
        _distortion_study, "tilts_deg", text=True
    ),
    azimuths: Annotated[str, typer.Option(help="Tilt azimuths, deg.")] = library_default(
        _distortion_study, "tilt_azimuths_deg", text=True
    ),
    cube: CubeOption = DEFAULTS.cube,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    seed: Annotated[int, seed_option("Render and noise seed.")] = library_default(
        _distortion_study, "seed"
    ),
    sensor: SensorOption = None,
):
    """Corner-cube distortion (docs/distortion.md): spot offsets of solid cubes vs incidence from
    renders against the apparent-point model, its fitted scale, and the pose error with the
    correction applied inside the pose solution and without. Writes OUT/cornercube.nc,
    cornercube.png, summary.md."""
    from avgsim.calibration.cube_distortion import distortion_study

    cfg = config_from(ctx, config, {"cube": cube})
    desc = sensor_from("distortion cornercube", sensor)
    if target not in ("srt", "lrt"):
        fail(f"distortion cornercube: --target is {target!r}; expected srt or lrt")
    if cfg.cube == "hollow":
        fail("distortion cornercube: hollow cubes have no refraction; choose a solid --cube")
    grid = _sweep_grid("distortion cornercube", ranges, tilts, azimuths)

    def wrote(out):
        fitted = ", iload_cornercube.toml" if (out / "iload_cornercube.toml").is_file() else ""
        return "cornercube.nc, cornercube.png, summary.md, sensor.toml" + fitted

    run_study(
        "distortion cornercube",
        out,
        distortion_study,
        wrote=wrote,
        role=target,
        config=cfg,
        sensor=desc,
        seed=seed,
        workers=workers,
        scheduler=scheduler,
        **grid,
    )


def distortion_centroid(
    ctx: typer.Context,
    out: ResumedOut = Path("centroid-out"),
    config: SceneConfigOption = None,
    ranges: Annotated[str, typer.Option(help="Ranges, m.")] = library_default(
        _centroid_study, "ranges", text=True
    ),
    targets: Annotated[str, typer.Option(help="Targets: srt, lrt or srt,lrt.")] = "srt,lrt",
    supersample: Annotated[
        int, typer.Option(min=2, max=16, help="Sub-pixel phases per axis (one render).")
    ] = library_default(_centroid_study, "supersample"),
    draws: Annotated[
        int, typer.Option(min=2, max=4096, help="Frame-noise draws per phase.")
    ] = library_default(_centroid_study, "draws"),
    harmonics: Annotated[
        int, typer.Option(min=0, max=4, help="Harmonics of the sub-pixel phase in the model.")
    ] = library_default(_centroid_study, "harmonics"),
    renders: Annotated[
        int, typer.Option(min=1, max=64, help="Renders pooled per target and range.")
    ] = library_default(_centroid_study, "renders"),
    spot_rel_error: Annotated[
        float,
        typer.Option(
            min=1e-4, max=0.1, help="Render noise of each spot's total the renders stop at."
        ),
    ] = library_default(_centroid_study, "spot_rel_error"),
    cube: CubeOption = DEFAULTS.cube,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    seed: Annotated[int, seed_option("Render and noise seed.")] = library_default(
        _centroid_study, "seed"
    ),
    sensor: SensorOption = None,
):
    """Centroid bias (docs/distortion.md): eqs 1-2's systematic error against sub-pixel
    phase and range, from renders of the sensor at its OCT settings (--renders pooled a
    target and range, each binned at every phase; the imager's noise redrawn), against the
    reflectors' apparent points; the ILOAD's correction fitted to it. Writes
    OUT/centroid.nc, centroid.png, summary.md, iload_centroid.toml, sensor.toml."""
    from avgsim.calibration.centroid_bias import centroid_study

    cfg = config_from(ctx, config, {"cube": cube})
    desc = sensor_from("distortion centroid", sensor)
    roles = tuple(r.strip() for r in targets.split(",") if r.strip())
    if not roles or any(r not in ("srt", "lrt") for r in roles) or len(set(roles)) < len(roles):
        fail(f"distortion centroid: --targets is {targets!r}; expected srt, lrt or srt,lrt")
    run_study(
        "distortion centroid",
        out,
        centroid_study,
        wrote="centroid.nc, centroid.png, summary.md, iload_centroid.toml, sensor.toml",
        ranges=parse_floats("distortion centroid: --ranges", ranges, positive=True),
        roles=roles,
        config=cfg,
        sensor=desc,
        supersample=supersample,
        draws=draws,
        harmonics=harmonics,
        renders=renders,
        spot_rel_error=spot_rel_error,
        seed=seed,
        workers=workers,
        scheduler=scheduler,
    )


# -- calibrate ----------------------------------------------------------------------------


def _default_plan():
    from avgsim.calibration.calibrate import CalibrationPlan

    return CalibrationPlan()


def _plan(name, *, text=False):
    """The option's default: the field ``name`` of the default CalibrationPlan."""
    return library_default(_default_plan, name, text=text)


def calibrate(
    ctx: typer.Context,
    out: ResumedOut = Path("calibrate-out"),
    config: SceneConfigOption = None,
    board: Annotated[
        str, typer.Option(help="Lens stage: rendered (the board through the lens) or drawn.")
    ] = _plan("lens_board"),
    lens_frames: Annotated[
        int, typer.Option(min=4, max=1000, help="Lens stage: board poses.")
    ] = _plan("lens_frames"),
    oct_ranges: _oct_ranges_option(
        "OCT stage: table ranges, m (default: 19 from 1.5 to 300 m)."
    ) = None,
    validation_poses: _validation_poses_option("OCT stage: acquisitions between ranges.") = _plan(
        "oct_validation_poses"
    ),
    max_tilt_deg: _max_tilt_option("OCT stage: tilt envelope, deg.") = _plan("oct_max_tilt_deg"),
    srt_ranges: Annotated[str, typer.Option(help="SRT corner-cube stage: ranges, m.")] = _plan(
        "srt_ranges", text=True
    ),
    lrt_ranges: Annotated[str, typer.Option(help="LRT corner-cube stage: ranges, m.")] = _plan(
        "lrt_ranges", text=True
    ),
    tilts: Annotated[str, typer.Option(help="Corner-cube stages: tilts, deg.")] = _plan(
        "cube_tilts_deg", text=True
    ),
    azimuths: Annotated[str, typer.Option(help="Corner-cube stages: tilt azimuths, deg.")] = _plan(
        "cube_tilt_azimuths_deg", text=True
    ),
    oct_signal_rel_error: Annotated[
        float,
        typer.Option(min=1e-4, max=0.2, help="OCT stage: signal renders' noise on each spot."),
    ] = _plan("oct_signal_rel_error"),
    centroid_ranges: Annotated[
        str | None, typer.Option(help="Centroid stage: ranges, m (default: 32 from 5 to 300 m).")
    ] = None,
    centroid_draws: Annotated[
        int, typer.Option(min=2, max=4096, help="Centroid stage: noise draws per phase.")
    ] = _plan("centroid_draws"),
    centroid_renders: Annotated[
        int, typer.Option(min=1, max=64, help="Centroid stage: renders pooled a range.")
    ] = _plan("centroid_renders"),
    centroid_spot_rel_error: Annotated[
        float,
        typer.Option(min=1e-4, max=0.1, help="Centroid stage: render noise of each spot's total."),
    ] = _plan("centroid_spot_rel_error"),
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    cube: CubeOption = DEFAULTS.cube,
    face: FaceOption = DEFAULTS.face,
    sun: SunOption = DEFAULTS.sun,
    sun_phase_deg: SunPhaseOption = DEFAULTS.sun_phase_deg,
    seed: Annotated[int, seed_option("Every stage's seed.")] = _plan("seed"),
    sensor: SensorOption = None,
):
    """The calibration campaign (docs/calibrate.md): lens calibration on a board, OCT
    generation, the corner-cube corrections of both targets and the centroid bias
    correction for one sensor description,
    each stage on the ILOAD the ones before made, into one validated ILOAD with
    provenance. Each stage has its folder under OUT and resumes (the same command picks
    up where it stopped; local workers or Dask). Writes OUT/iload_calibrated.toml,
    iload_calibrated.bin, summary.md, sensor.toml."""
    from avgsim.calibration.calibrate import CalibrationError, CalibrationPlan
    from avgsim.calibration.calibrate import calibrate as run_calibration

    options = {"cube": cube, "face": face, "sun": sun, "sun_phase_deg": sun_phase_deg}
    cfg = config_from(ctx, config, options)
    desc = sensor_from("calibrate", sensor)
    if cfg.cube == "hollow":
        fail("calibrate: hollow cubes have no refraction to correct; choose a solid --cube")
    try:
        plan = CalibrationPlan(
            lens_board=board,
            lens_frames=lens_frames,
            oct_ranges=None
            if oct_ranges is None
            else parse_floats("calibrate: --oct-ranges", oct_ranges, positive=True),
            oct_validation_poses=validation_poses,
            oct_max_tilt_deg=max_tilt_deg,
            srt_ranges=parse_floats("calibrate: --srt-ranges", srt_ranges, positive=True),
            lrt_ranges=parse_floats("calibrate: --lrt-ranges", lrt_ranges, positive=True),
            cube_tilts_deg=parse_floats("calibrate: --tilts", tilts),
            cube_tilt_azimuths_deg=parse_floats("calibrate: --azimuths", azimuths),
            **(
                {}
                if centroid_ranges is None
                else {
                    "centroid_ranges": parse_floats(
                        "calibrate: --centroid-ranges", centroid_ranges, positive=True
                    )
                }
            ),
            oct_signal_rel_error=oct_signal_rel_error,
            centroid_draws=centroid_draws,
            centroid_renders=centroid_renders,
            centroid_spot_rel_error=centroid_spot_rel_error,
            seed=seed,
        )
    except CalibrationError as e:
        fail(f"calibrate: {e}")

    def progress(stage, message):
        typer.echo(f"calibrate {stage}: {message}", err=True)

    run_study(
        "calibrate",
        out,
        run_calibration,
        wrote="iload_calibrated.toml, iload_calibrated.bin, summary.md, sensor.toml, and a "
        "folder per stage (lens, oct, cornercube-srt, cornercube-lrt, centroid)",
        errors=(CalibrationError,),
        sensor=desc,
        config=cfg,
        plan=plan,
        workers=workers,
        scheduler=scheduler,
        progress=progress,
    )
