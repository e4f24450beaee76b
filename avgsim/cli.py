"""The avgsim command line."""

import os
import platform
import time
from importlib import metadata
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
def demo(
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
