"""Corner-cube distortion (``avgsim distortion cornercube``): where a solid cube's spot
appears, and the pose error it causes, corrected inside the pose solution (docs/distortion.md).

A solid cube seen at incidence theta does not return light from its front-face centre
(where the Target Matrix puts the reflector): sideways it looks as if its vertex were at
depth d(theta) = L cos(theta) tan(theta_r) / sin(theta) ~ L / n behind the face, along
its axis (lateral offset L cos(theta) tan(theta_r), the centre of the active area in H. D.
Eckhardt, "Simple model of corner reflector phenomena", Appl. Opt. 10, 1559-1566, 1971),
theta_r the refracted angle. The **apparent-point model** puts each reflector there, with one
fitted scale k on d: ``apparent_points(p_face, R_sensor_target, t_sensor, depth, n, k)``.

The study renders the targets over range x tilt x tilt azimuth (``distortion_task``): the
sensor's Acquisition settings, the frame pair, the spots matched to their reflectors
(by the truth, so that the measurement is of the optics, not of the recognition); per
pose the measured lateral offset of each spot from its face centre's projection (metres
at the target, along the tilt) against the model's; then the flight triple's pose solved
from the face centres and again from the apparent points, iterated from the first
solution (pose -> incidence per reflector -> apparent points -> pose, the flight software's
``track.APPARENT_POINT_PASSES``).
``fit_scale`` fits k on the offsets; the report is the pose error with and without.
"""

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avgsim.calibration.sweep import Sweep, run_sweep
from avgsim.calibration.tasks import match_spots, task_iload, tilted_pose
from avgsim.files import save_figure, write_text
from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import rotation_angle
from avgsim.pipeline.azel import xy_to_azel
from avgsim.pipeline.pose import PoseStatus, inverse_perspective, predict_azel
from avgsim.pipeline.pose import apparent_points as flight_apparent_points
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.track import APPARENT_POINT_PASSES
from avgsim.scenes import CornerCube
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, settings_sensor

__all__ = [
    "DISTORTION_OUTPUTS",
    "apparent_points",
    "corrected_iload",
    "distortion_study",
    "distortion_task",
]

DISTORTION_OUTPUTS = (
    "seen",
    "offset_measured_mm",
    "offset_model_mm",
    "range_error_face_rel",
    "range_error_corrected_rel",
    "attitude_error_face_deg",
    "attitude_error_corrected_deg",
)


def apparent_points(p_face, R_sensor_target, t_sensor, depth, n, scale=1.0, radius=None):
    """``pose.apparent_points`` (the flight software's corner-cube correction, with the
    near-field fan across the aperture ``radius``) with the model depth scaled by
    ``scale``: the study fits that scale."""

    return flight_apparent_points(
        p_face, R_sensor_target, t_sensor, scale * depth, n, radius=radius
    )


def distortion_task(
    range_m,
    tilt_deg,
    tilt_azimuth_deg,
    *,
    seed,
    role="srt",
    scene=None,
    sensor=None,
    iload_toml=None,
    scale=1.0,
):
    """One pose: measured and modelled apparent offsets, and the flight triple's pose
    errors from face centres and from apparent points (``scale`` x the model depth), on
    frames rendered through the sensor description ``sensor`` (its ``to_dict()``;
    default: the shipped one)."""

    desc = settings_sensor(sensor)
    il = task_iload(iload_toml, desc)
    cfg = ApproachConfig.from_settings(scene).replace(seed=int(seed) % 2**31)
    R, t = tilted_pose(range_m, tilt_deg, tilt_azimuth_deg)
    src = cfg.frame_source(il, sensor=desc)
    sensor = Sensor(il)
    sensor.command(msg.AcquisitionCommand(range_estimate=range_m))
    request = sensor.request()
    fg, bg = src(request, (R, t))
    spots = group_spots(line_segments(fg, bg, request.threshold_dn))
    target = desc.targets[role].target  # as built (the ILOAD's, unless it is wrong)
    idx = match_spots(spots, desc, role, R, t, fg.shape)
    out = dict.fromkeys(DISTORTION_OUTPUTS, math.nan)
    out["seen"] = int(np.sum(idx >= 0))
    if np.any(idx < 0):
        return out
    s = spots[idx]
    az, el = xy_to_azel(s["x_centroid"], s["y_centroid"], il.imager)
    ae = np.stack([az, el], -1)

    # the cubes target_meshes builds: radius half the reflector diameter, and their depth
    # L = sqrt(2) R (1 + BEZEL) with the bezel between the window's rim and the faces
    cube = CornerCube(0.5 * target.reflector_diameter, kind=cfg.cube)
    depth, n = cube.depth, cube.n_glass
    # lateral offsets at the target: measured spot direction vs the face centre's
    pa, pe = predict_azel(R, t, target.p_target)
    qa, qe = predict_azel(
        R, t, apparent_points(target.p_target, R, t, depth, n, radius=cube.radius)
    )
    rng = np.linalg.norm(target.p_target @ R.T + t, axis=-1)
    measured = rng * np.hypot(az - pa, (el - pe))
    model = rng * np.hypot(qa - pa, qe - pe)
    out["offset_measured_mm"] = 1e3 * float(np.mean(measured))
    out["offset_model_mm"] = 1e3 * float(np.mean(model))
    flown = getattr(il, role)  # the flight solution's first triple and its check
    tri = list(flown.triples[0])
    chk = flown.check_of(tri)

    def solve(p):
        check = None if chk is None else (ae[chk], p[chk])
        sol = inverse_perspective(ae[tri], p[tri], range_estimate=range_m, check=check)
        return (sol.R_sensor_target, sol.t_sensor) if sol.status == PoseStatus.OK else None

    def errors(pose):
        if pose is None:
            return math.nan, math.nan
        R_e, t_e = pose
        att = math.degrees(float(rotation_angle(R_e, R)))
        return (np.linalg.norm(t_e) - range_m) / range_m, att

    pose = solve(np.asarray(flown.p_target, float))
    out["range_error_face_rel"], out["attitude_error_face_deg"] = errors(pose)
    corrected = pose
    for _ in range(APPARENT_POINT_PASSES):  # pose -> incidence -> apparent points -> pose
        if corrected is None:
            break
        corrected = solve(
            apparent_points(flown.p_target, *corrected, depth, n, scale, radius=cube.radius)
        )
    out["range_error_corrected_rel"], out["attitude_error_corrected_deg"] = errors(corrected)
    return out


def fit_scale(ds):
    """Least-squares k in measured offset = k x model offset, over every pose seen."""
    m = ds["offset_measured_mm"].values.ravel()
    p = ds["offset_model_mm"].values.ravel()
    ok = np.isfinite(m) & np.isfinite(p)
    return float(np.sum(m[ok] * p[ok]) / np.sum(p[ok] ** 2)) if ok.any() else math.nan


@dataclass
class DistortionResult:
    dataset: object
    scale: float
    out: Path | None = None
    #: the sensor's ILOAD with the fitted corner-cube correction on the studied target
    #: (None when no pose was seen)
    iload: object = None


def corrected_iload(iload, role, cube, scale):
    """``iload`` with ``role``'s corner-cube correction: the apparent depth ``scale`` x the
    depth of ``cube`` (a CornerCube of the target's aperture) and its glass index."""

    target = dataclasses.replace(
        getattr(iload, role),
        apparent_depth_m=float(scale * cube.depth),
        refractive_index=float(cube.n_glass),
    )
    return iload.replace(
        name=f"{iload.name}, {role.upper()} corner-cube correction", **{role: target}
    )


def distortion_study(
    out=None,
    *,
    role="srt",
    ranges=(3.0, 6.0),
    tilts_deg=(0.0, 10.0, 20.0, 30.0),
    tilt_azimuths_deg=(0.0, 90.0),
    config=None,
    sensor=None,
    scale=1.0,
    seed=1,
    workers=None,
    scheduler=None,
    progress=None,
):
    """Run the sweep on the sensor description ``sensor`` (default: the shipped one); with
    ``out``, keep it as ``cornercube.nc`` and write ``cornercube.png`` and ``summary.md``."""

    cfg = config or ApproachConfig()
    sensor = sensor or default_sensor()
    scene = cfg.scene_settings()
    out = None if out is None else Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    sweep = Sweep(
        name=f"cornercube-{role}",
        task="avgsim.calibration.cube_distortion:distortion_task",
        coords={
            "range_m": [float(r) for r in ranges],
            "tilt_deg": [float(t) for t in tilts_deg],
            "tilt_azimuth_deg": [float(a) for a in tilt_azimuths_deg],
        },
        outputs=DISTORTION_OUTPUTS,
        settings={
            "role": role,
            "scene": scene,
            "sensor": sensor.to_dict(),
            "scale": float(scale),
        },
        seed=seed,
    )
    ds = run_sweep(
        sweep,
        None if out is None else out / "cornercube.nc",
        workers=workers,
        scheduler=scheduler,
        progress=progress,
    )
    result = DistortionResult(ds, fit_scale(ds), out)
    if math.isfinite(result.scale) and result.scale > 0:
        truth = sensor.targets[role].target
        cube = CornerCube(0.5 * truth.reflector_diameter, kind=cfg.cube)
        result.iload = corrected_iload(sensor.iload, role, cube, result.scale)
    if out is not None:
        _write(result, role, cfg, sensor)
    return result


def _write(result, role, cfg, sensor):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds, out = result.dataset, result.out
    tilts = ds["tilt_deg"].values
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    for r in ds["range_m"].values:
        cell = ds.sel(range_m=r).mean("tilt_azimuth_deg")
        a1.plot(tilts, cell["offset_measured_mm"], "o-", ms=3, label=f"measured {r:g} m")
        a2.plot(tilts, 100 * np.abs(cell["range_error_face_rel"]), "o-", ms=3,
                label=f"face centres {r:g} m")  # fmt: skip
        a2.plot(tilts, 100 * np.abs(cell["range_error_corrected_rel"]), "s--", ms=3,
                label=f"apparent points {r:g} m")  # fmt: skip
    model = ds["offset_model_mm"].mean(("range_m", "tilt_azimuth_deg"))
    a1.plot(tilts, model, "k-", lw=1, label="apparent-point model (k = 1)")
    a1.set(xlabel="tilt (deg)", ylabel="spot offset at the target (mm)", title="Apparent offset")
    a2.set(xlabel="tilt (deg)", ylabel="|range error| (%)", title=f"{role.upper()} pose")
    a1.legend(fontsize="small")
    a2.legend(fontsize="small")
    save_figure(fig, out / "cornercube.png", dpi=90)
    plt.close(fig)
    rows = []
    for r in ds["range_m"].values:
        for t in tilts:
            c = ds.sel(range_m=r, tilt_deg=t)
            rows.append(
                f"| {r:g} | {t:g} | {float(c['offset_measured_mm'].mean()):.2f} | "
                f"{float(c['offset_model_mm'].mean()):.2f} | "
                f"{100 * float(np.abs(c['range_error_face_rel']).mean()):.3f} | "
                f"{100 * float(np.abs(c['range_error_corrected_rel']).mean()):.3f} | "
                f"{float(c['attitude_error_face_deg'].mean()):.3f} | "
                f"{float(c['attitude_error_corrected_deg'].mean()):.3f} |"
            )
    lines = [
        "# avgsim distortion cornercube",
        "",
        f"{role.upper()} of {cfg.cube} cubes; spots matched to their reflectors by the truth; "
        f"flight triple solved from face centres and from apparent points "
        f"({APPARENT_POINT_PASSES} passes). "
        f"Fitted scale on the model depth: k = {result.scale:.3f}.",
        "",
        sensor.provenance() + " (sensor.toml).",
        "",
        "| range (m) | tilt (deg) | offset measured (mm) | model (mm) | range err face (%) | "
        "corrected (%) | attitude err face (deg) | corrected (deg) |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    if result.iload is not None:
        t = getattr(result.iload, role)
        lines += [
            "",
            f"The flight correction (iload_cornercube.toml, an extension beyond seed 002): the "
            f"{role.upper()}'s apparent depth {1e3 * t.apparent_depth_m:.2f} mm (k x the cubes' "
            f"depth), glass index {t.refractive_index:.4f}; the Sensor's Track solution "
            "moves each reflector to its apparent point at the last pose, "
            f"{APPARENT_POINT_PASSES} passes.",
        ]
        write_text(
            out / "iload_cornercube.toml",
            f"# avgsim distortion cornercube: the {role.upper()} correction fitted to the "
            f"renders (k = {result.scale:.4f})\n# {sensor.provenance()}\n" + result.iload.to_toml(),
        )
    sensor.write(out, ["avgsim distortion cornercube: the sensor description of this study"])
    write_text(out / "summary.md", "\n".join(lines) + "\n")
