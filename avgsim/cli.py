"""The avgsim command line."""

import os
import platform
import time
from importlib import metadata
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["app", "main"]

app = typer.Typer(
    help="avgsim: simulation and calibration of AVGS-class video guidance sensors.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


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
    seed: Annotated[int, typer.Option(help="Seed of the generated frame pair.")] = 1,
    spots: Annotated[int, typer.Option(min=1, max=50, help="Reflector spots to generate.")] = 8,
    threshold: Annotated[
        int, typer.Option(min=0, max=255, help="Pixel Intensity Threshold, DN.")
    ] = 12,
    noise: Annotated[float, typer.Option(min=0.0, help="Frame noise, DN RMS.")] = 1.5,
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


def _versions():
    out = {}
    for dist in ("avgsim", "numpy", "scipy", "numba", "mitsuba", "drjit", "mrcal"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _fail(message):
    typer.echo(f"avgsim: {message}", err=True)
    raise typer.Exit(2)


@app.command()
def approach(
    out: Annotated[Path, typer.Option(help="Output folder (must be new or empty).")] = Path(
        "approach-out"
    ),
    start_range: Annotated[float, typer.Option(min=1.5, max=300.0, help="Start range, m.")] = 120.0,
    end_range: Annotated[float, typer.Option(min=1.5, max=300.0, help="End range, m.")] = 3.0,
    duration: Annotated[float, typer.Option(min=0.2, help="Simulated seconds.")] = 12.0,
    trajectory: Annotated[
        Path | None,
        typer.Option(help="Trajectory CSV (time_s, x_m, y_m, z_m, pitch/yaw/roll_deg) instead."),
    ] = None,
    range_estimate: Annotated[
        float | None,
        typer.Option(help="Host's range estimate for Acquisition, m (default: truth)."),
    ] = None,
    cube: Annotated[str, typer.Option(help="Reflector kind: hollow, solid_tir, solid_metal.")] = (
        "solid_metal"
    ),
    spread_alpha: Annotated[float, typer.Option(min=0.0, help="Return spread (Beckmann).")] = 0.06,
    spp: Annotated[int, typer.Option(min=1, help="Rays per pixel away from the spots.")] = 4,
    save_every: Annotated[
        int, typer.Option(min=0, help="Save frames every N cycles (0: none).")
    ] = 20,
    max_cycles: Annotated[int | None, typer.Option(min=1, help="Stop after N cycles.")] = None,
    seed: Annotated[int, typer.Option(help="Trajectory, render and noise seed.")] = 1,
    overwrite: Annotated[bool, typer.Option(help="Write into a non-empty output folder.")] = False,
):
    """Fly the flight sensor through an approach on rendered frames; write the per-cycle
    truth-vs-estimate table, frames, layers and a summary to OUT (docs/approach.md)."""
    from avgsim.calibration import TrajectoryError, load_trajectory, run_approach
    from avgsim.calibration import approach as make_approach
    from avgsim.calibration.summary import summary_markdown
    from avgsim.pipeline.iload import default_iload
    from avgsim.pipeline.sensor import Sensor
    from avgsim.scenes import KINDS, CornerCube

    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not overwrite)):
        _fail(f"approach: {out} exists and is not an empty folder; choose another or --overwrite")
    if cube not in KINDS:
        _fail(f"approach: --cube is {cube!r}; expected one of {', '.join(KINDS)}")
    try:
        if trajectory is not None:
            tr = load_trajectory(trajectory)
        else:
            tr = make_approach(start_range, end_range, duration, seed=seed)
    except TrajectoryError as e:
        _fail(str(e))
    from avgsim.render import use_variant
    from avgsim.render.source import RenderedFrameSource, iload_geometry

    variant = use_variant()
    il = default_iload()
    geometry = iload_geometry(il, CornerCube(0.01, kind=cube, spread_alpha=spread_alpha))
    source = RenderedFrameSource(geometry, il, tr, spp=spp, seed=seed, keep_layers=save_every > 0)
    out.mkdir(parents=True, exist_ok=True)
    tr.to_csv(out / "trajectory.csv")
    config = {
        "start_range": start_range,
        "end_range": end_range,
        "duration": duration,
        "trajectory": str(trajectory) if trajectory else "",
        "range_estimate": range_estimate if range_estimate is not None else "",
        "cube": cube,
        "spread_alpha": spread_alpha,
        "spp": spp,
        "save_every": save_every,
        "max_cycles": max_cycles or 0,
        "seed": seed,
        "iload": il.name,
        "variant": variant,
    }
    text = "# avgsim approach: the inputs of this run\n[config]\n"
    text += "".join(f"{k} = {_toml(v)}\n" for k, v in config.items())
    text += "\n[versions]\n" + "".join(f'{k} = "{v}"\n' for k, v in _versions().items())
    (out / "config.toml").write_text(text)

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    n_expected = max_cycles or int(10 * (tr.end - tr.start)) + 1
    t0 = time.perf_counter()
    with Progress(
        TextColumn("[bold]approach"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} cycles"),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        transient=False,
    ) as bar:
        task = bar.add_task("cycles", total=n_expected, info="")

        def progress(cycle, t, mode):
            rate = cycle / max(time.perf_counter() - t0, 1e-9)
            rng = float(tr.range(t))
            bar.update(task, completed=cycle, info=f"{mode:<11} {rng:6.1f} m  {rate:.2f} cyc/s")

        result = run_approach(
            tr,
            source,
            Sensor(il),
            range_estimate=range_estimate,
            max_cycles=max_cycles,
            out=out,
            save_every=save_every,
            progress=progress,
        )
    wall = time.perf_counter() - t0
    notes = [
        f"Trajectory: {'file ' + str(trajectory) if trajectory else 'approach'} "
        f"{tr.range(tr.start):.1f} m to {tr.range(tr.end):.1f} m over {tr.end - tr.start:g} s; "
        f"cube {cube}, spread alpha {spread_alpha:g}, seed {seed}, {variant}; "
        f"wall time {wall:.1f} s.",
    ]
    md = summary_markdown(
        result.rows,
        title="avgsim approach",
        timing=result.timing,
        interrupted=result.interrupted,
        notes=notes,
    )
    (out / "summary.md").write_text(md)
    typer.echo(md)
    typer.echo(
        f"Wrote {out}/: cycles.csv, cycles.parquet, summary.md, range.png, errors.png, "
        "modes.png, config.toml, trajectory.csv, frames/"
    )
    if result.interrupted:
        raise typer.Exit(130)


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Output folder (replaced files only).")] = Path(
        "demo-out"
    ),
    max_cycles: Annotated[int | None, typer.Option(min=1, help="Stop after N cycles.")] = None,
    seed: Annotated[int, typer.Option(help="Trajectory, render and noise seed.")] = 1,
):
    """The main job with its embedded default: an Orbital Express-like approach from 120 m
    to 3 m in 10 simulated seconds (about 100 cycles), rendered, flown by the flight
    sensor; the output goes to OUT (see `avgsim approach --help` for every option)."""
    approach(
        out=out,
        start_range=120.0,
        end_range=3.0,
        duration=10.0,
        trajectory=None,
        range_estimate=None,
        cube="solid_metal",
        spread_alpha=0.06,
        spp=4,
        save_every=20,
        max_cycles=max_cycles,
        seed=seed,
        overwrite=True,
    )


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
