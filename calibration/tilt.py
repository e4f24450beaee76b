"""Tilt-angle limits (``avgsim tilt``): how far a target may turn away from the sensor and
still be acquired, per cube kind, against the cube's optics (docs/tilt.md).

One sweep of ``tasks.acquire`` over cube kind x range x tilt x tilt azimuth: at each pose
the sensor (the ILOAD given, by default the shipped one) runs one Acquisition on a rendered
frame pair. The limit at a (cube, range, azimuth) is the largest tilt up to which every
tilt of the grid succeeded. The target it measures follows the range rules: below 8 m the
sensor searches only the SRT, above 30 m only the LRT (which also needs an SRT spot beside
it). The predictions it is compared with (``cube_limits``):

- the geometric cut-off of the cube's active area (circular aperture): 35.26 deg hollow,
  asin(n sin 35.26 deg) for a solid cube (57 deg, fused silica);
- total internal reflection for an uncoated solid cube: the tilt at which a face's
  incidence inside the glass reaches the critical angle, per tilt azimuth (``tir_limit``);
- the ILOAD's pattern-recognition envelope (``max_tilt_rad``, 40 deg by default).
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avgsim.calibration.sweep import Sweep, run_sweep
from avgsim.calibration.tasks import acquire, tilted_pose
from avgsim.files import save_figure, write_text
from avgsim.scenes import CornerCube, cube_to_world, tir_holds
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, iload_sensor

__all__ = ["TILT_OUTPUTS", "TiltResult", "cube_limits", "tilt_limits", "tilt_study", "tir_limit"]

TILT_OUTPUTS = (
    "success",
    "srt_found",
    "lrt_found",
    "srt_seen",
    "lrt_seen",
    "srt_peak_min_dn",
    "lrt_peak_min_dn",
    "range_error_rel",
    "attitude_error_deg",
)

#: Default tilt grid, deg.
TILTS_DEG = tuple(float(t) for t in np.arange(0.0, 47.5, 5.0))

#: The limits seed 002 quotes for the flight targets (deg).
SEED_LIMITS_DEG = {"srt": 18.0, "lrt": 27.0}


def tilt_task(cube, range_m, tilt_deg, tilt_azimuth_deg, *, seed, scene=None, **kw):
    """``tasks.acquire`` with the scene's cube kind replaced by ``cube``."""

    scene = dict(scene or {}) | {"cube": cube}
    return acquire(range_m, tilt_deg, tilt_azimuth_deg, seed=seed, scene=scene, **kw)


def tir_limit(tilt_azimuth_deg, n, *, step_deg=0.05, max_deg=60.0):
    """The tilt (deg) at which total internal reflection first fails in the OE-like
    targets' solid cubes (oriented as ``scenes.target_meshes`` builds them) tilted at
    ``tilt_azimuth_deg`` (``tasks.tilted_pose``), for glass of index ``n``; None if it
    holds to ``max_deg``. The incoming ray is refracted at the front face, then each face's
    incidence is checked (``scenes.tir_holds``)."""

    R_cube = cube_to_world(np.array([-1.0, 0.0, 0.0]))  # world (target) <- cube frame
    axis_cube = np.ones(3) / np.sqrt(3.0)
    for tilt in np.arange(0.0, max_deg + step_deg, step_deg):
        R, t = tilted_pose(1.0, tilt, tilt_azimuth_deg)
        # the laser light travels from the sensor to the target: R^T t in the target frame
        d = R.T @ t
        d /= np.linalg.norm(d)
        d_cube = R_cube.T @ d
        # refraction into the front face (normal: the cube axis, pointing out)
        cos_i = -d_cube @ axis_cube
        s = d_cube + cos_i * axis_cube  # tangential part
        s_in = s / n
        d_in = s_in - math.sqrt(max(1.0 - s_in @ s_in, 0.0)) * axis_cube
        if not tir_holds(d_in, n):
            return float(tilt)
    return None


def cube_limits(cube, tilt_azimuths_deg, band_nm=850.0, max_tilt_deg=40.0):
    """Predicted limits of one cube kind (deg): ``geometric`` (active-area cut-off),
    ``tir`` (per azimuth; None where it does not apply or holds), ``envelope``."""

    c = CornerCube(0.01, kind=cube, band_nm=band_nm)
    n = c.n_glass
    geometric = math.degrees(math.asin(min(1.0, n * math.sin(math.atan(1 / math.sqrt(2))))))
    tir = {float(a): (tir_limit(a, n) if cube == "solid_tir" else None) for a in tilt_azimuths_deg}
    return {"geometric": geometric, "tir": tir, "envelope": max_tilt_deg}


def tilt_limits(ds):
    """Per (cube, range, azimuth): the largest tilt of the grid up to which every tilt
    succeeded (0 if the first fails), as an xarray DataArray."""
    ok = ds["success"].fillna(0) > 0.5
    tilts = ds["tilt_deg"].values
    # cumulative AND along tilt: still succeeding at every smaller tilt
    run = ok.cumprod("tilt_deg").astype(bool)
    last = run.sum("tilt_deg") - 1
    return last.copy(data=np.where(last.values >= 0, tilts[np.clip(last.values, 0, None)], np.nan))


@dataclass
class TiltResult:
    dataset: object  # xarray Dataset of the sweep
    limits: object  # DataArray (cube, range_m, tilt_azimuth_deg)
    predictions: dict  # cube -> cube_limits(...)
    out: Path | None = None


def tilt_study(
    out=None,
    *,
    ranges=(5.0, 50.0),
    cubes=("hollow", "solid_tir", "solid_metal"),
    tilts_deg=TILTS_DEG,
    tilt_azimuths_deg=(0.0, 45.0, 90.0),
    config=None,
    sensor=None,
    iload=None,
    seed=1,
    workers=None,
    scheduler=None,
    progress=None,
    spot_rel_error=0.03,
):
    """Run the tilt sweep (spots rendered to ``spot_rel_error``); with ``out``, keep it as
    ``tilt.nc`` (resumable) and write ``tilt.png`` (success maps), ``signal.png`` (the
    dimmest spot vs tilt), ``summary.md`` and ``sensor.toml``. The frames are rendered
    through the sensor description ``sensor`` (default: the shipped one) and flown by
    ``iload`` (default: its ILOAD). ``progress(done, total)``."""

    cfg = config or ApproachConfig()
    sensor = sensor or (default_sensor() if iload is None else iload_sensor(iload))
    il = iload or sensor.iload
    scene = cfg.scene_settings(spot_rel_error=spot_rel_error)
    out = None if out is None else Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    sweep = Sweep(
        name="tilt",
        task="avgsim.calibration.tilt:tilt_task",
        coords={
            "cube": list(cubes),
            "range_m": [float(r) for r in ranges],
            "tilt_deg": [float(t) for t in tilts_deg],
            "tilt_azimuth_deg": [float(a) for a in tilt_azimuths_deg],
        },
        outputs=TILT_OUTPUTS,
        settings={"iload_toml": il.to_toml(), "scene": scene, "sensor": sensor.to_dict()},
        seed=seed,
    )
    ds = run_sweep(
        sweep,
        None if out is None else out / "tilt.nc",
        workers=workers,
        scheduler=scheduler,
        progress=progress,
    )
    limits = tilt_limits(ds)
    preds = {
        c: cube_limits(c, tilt_azimuths_deg, max_tilt_deg=math.degrees(il.max_tilt_rad))
        for c in cubes
    }
    result = TiltResult(ds, limits, preds, out)
    if out is not None:
        _write(result, il, sensor)
    return result


def _role(il, r):
    roles = il.targets_to_search(r)
    return roles[0] if len(roles) == 1 else "srt+lrt"


def _write(result, il, sensor):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds, out = result.dataset, result.out
    cubes, ranges = list(ds["cube"].values), list(ds["range_m"].values)
    tilts, azs = ds["tilt_deg"].values, ds["tilt_azimuth_deg"].values
    fig, axes = plt.subplots(
        len(cubes), len(ranges), figsize=(4.2 * len(ranges), 2.4 * len(cubes)),
        squeeze=False, layout="constrained",
    )  # fmt: skip
    for i, c in enumerate(cubes):
        p = result.predictions[c]
        for j, r in enumerate(ranges):
            ax = axes[i, j]
            img = ds["success"].sel(cube=c, range_m=r).transpose("tilt_azimuth_deg", "tilt_deg")
            step = tilts[1] - tilts[0] if len(tilts) > 1 else 1.0
            ax.imshow(
                img.values, aspect="auto", origin="lower", cmap="RdYlGn", vmin=0, vmax=1,
                extent=(tilts[0] - step / 2, tilts[-1] + step / 2, -0.5, len(azs) - 0.5),
            )  # fmt: skip
            ax.set_yticks(range(len(azs)), [f"{a:g}" for a in azs])
            ax.axvline(p["geometric"], color="k", ls="--", lw=0.8)
            for k, a in enumerate(azs):
                if p["tir"].get(float(a)) is not None:
                    ax.plot([p["tir"][float(a)]] * 2, [k - 0.5, k + 0.5], color="b", lw=1.5)
            role = _role(il, r).upper()
            ax.set_title(f"{c}, {r:g} m ({role})", fontsize="small")
            ax.set(xlabel="tilt (deg)", ylabel="tilt azimuth (deg)")
    fig.suptitle("Acquisition success (green); dashed: active-area cut-off; blue: TIR limit")
    save_figure(fig, out / "tilt.png", dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(ranges), figsize=(5 * len(ranges), 3.6), squeeze=False,
                             layout="constrained")  # fmt: skip
    for j, r in enumerate(ranges):
        ax = axes[0, j]
        role = il.targets_to_search(r)[0]
        for c in cubes:
            peak = ds[f"{role}_peak_min_dn"].sel(cube=c, range_m=r).mean("tilt_azimuth_deg")
            ax.plot(tilts, peak, "o-", ms=3, label=c)
        ax.axhline(il.settings(r).threshold_dn, color="0.5", lw=0.8, label="threshold")
        ax.set(
            xlabel="tilt (deg)", ylabel="dimmest spot peak (DN)", title=f"{role.upper()} {r:g} m"
        )
        ax.legend(fontsize="small")
    save_figure(fig, out / "signal.png", dpi=90)
    plt.close(fig)

    lines = [
        "# avgsim tilt",
        "",
        "Largest tilt (deg) up to which every grid tilt was acquired, per tilt azimuth; "
        "predictions: active-area cut-off, TIR limit (uncoated solid cubes), the ILOAD's "
        "pattern-recognition envelope; seed 002 quotes ~18 deg (SRT) and ~27 deg (LRT).",
        "",
        "| cube | range (m) | target | azimuth (deg) | limit (deg) | cut-off | TIR | envelope |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cubes:
        p = result.predictions[c]
        for r in ranges:
            for a in azs:
                lim = float(result.limits.sel(cube=c, range_m=r, tilt_azimuth_deg=a))
                tir = p["tir"].get(float(a))
                lines.append(
                    f"| {c} | {r:g} | {_role(il, r).upper()} | {a:g} | {lim:g} | "
                    f"{p['geometric']:.1f} | {'-' if tir is None else format(tir, '.1f')} | "
                    f"{p['envelope']:g} |"
                )
    lines += [
        "",
        "Sweep: " + json.loads(ds.attrs["sweep"])["name"] + f", {ds['success'].size} poses.",
        "",
        sensor.provenance() + " (sensor.toml).",
    ]
    sensor.write(out, ["avgsim tilt: the sensor description of this study"])
    write_text(out / "summary.md", "\n".join(lines) + "\n")
