"""Sweep tasks: one pose of a study, rendered and measured (``calibration.sweep``).

Each task is a plain function of keywords returning a dict of scalars, so that it runs the
same in this process, in a spawned worker or on a Dask worker. The scene comes as the
fields of an ``ApproachConfig`` (``scene=``) and the sensor's ILOAD as TOML text
(``iload_toml=``), both JSON-serialisable settings of the sweep.

Poses are given as the target's tilt: the angle between its boresight (-X, the way the
reflectors face) and the line of sight, about an axis at ``tilt_azimuth_deg`` in the
target's Y-Z plane (0: about +Y, i.e. pitch; 90: about +Z, yaw), then ``roll_deg`` about
the line of sight; the target sits on the sensor boresight at ``range_m``.
"""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import invert_pose
from avgsim.pipeline.iload import Iload
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.render.layers import render_layers
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, settings_sensor
from avgsim.sim.truth import pose_errors, pose_wrong, reflector_images, spot_boxes

__all__ = ["acquire", "match_spots", "oct_signal", "task_iload", "tilted_pose"]


def tilted_pose(range_m, tilt_deg, tilt_azimuth_deg=0.0, roll_deg=0.0):
    """``(R_sensor_target, t_sensor)`` of a target on the boresight at ``range_m``, tilted
    by ``tilt_deg`` about the axis at ``tilt_azimuth_deg`` and rolled by ``roll_deg``."""

    phi = math.radians(tilt_azimuth_deg)
    axis = np.array([0.0, math.cos(phi), math.sin(phi)])
    R = (
        Rotation.from_rotvec(math.radians(tilt_deg) * axis)
        * Rotation.from_rotvec([math.radians(roll_deg), 0.0, 0.0])
    ).as_matrix()
    return R, np.array([float(range_m), 0.0, 0.0])


def task_iload(iload_toml, sensor=None):
    """The ILOAD a sweep task flies: its settings' TOML text, or the ILOAD of ``sensor``
    (a SensorDescription; default: the shipped one)."""

    if iload_toml is None:
        return (sensor or default_sensor()).iload
    return Iload.from_toml(iload_toml)


def match_spots(spots, truth, role, R, t, frame_shape):
    """Indices of the found spots nearest each of ``role``'s reflectors in view (-1: none
    within the spot radius + 3 px; -2: outside the frame), the reflectors placed by
    ``truth`` (a SensorDescription, or an ILOAD: ``source.reflector_images``)."""

    x, y, r = reflector_images(truth, role, R, t)
    r = 3.0 + r
    out = np.full(len(x), -1)
    for k, (xi, yi) in enumerate(zip(x, y, strict=True)):
        if not (0 <= xi < frame_shape[1] and 0 <= yi < frame_shape[0]) or spots.size == 0:
            out[k] = -2  # outside the frame
            continue
        d = np.hypot(spots["x_centroid"] - xi, spots["y_centroid"] - yi)
        j = int(np.argmin(d))
        if d[j] <= r:
            out[k] = j
    return out


def acquire(
    range_m,
    tilt_deg=0.0,
    tilt_azimuth_deg=0.0,
    roll_deg=0.0,
    *,
    seed,
    iload_toml=None,
    scene=None,
    sensor=None,
    source="render",
    range_estimate_factor=1.0,
):
    """One Acquisition cycle at a tilted pose: what the sensor found and the spots it saw.

    The sensor (``iload_toml``, default: the description's ILOAD) starts in Standby, is
    commanded to Acquisition with ``range_estimate_factor`` x the true range, and images
    one frame pair: rendered from ``scene`` through the sensor description ``sensor``
    (its ``to_dict()``; default: the shipped one) with ``source="render"``, or drawn as
    Gaussian spots (``"spots"``, no radiometry; fast). Returns

    - ``success``: 1 if a target was found and every found target's pose is within 5% and
      5 deg of the truth; ``srt_found``, ``lrt_found``, ``srt_correct``, ``lrt_correct``;
    - ``n_spots`` in the frame; per target, the spots matched to its reflectors in view:
      ``<role>_seen`` (how many), ``<role>_size_min`` / ``_size_max`` (pixels) and
      ``<role>_peak_min_dn`` (the dimmest spot's brightest difference pixel), NaN when
      none is seen;
    - ``range_error_rel`` and ``attitude_error_deg`` of the found pose (SRT if both).
    """

    desc = settings_sensor(sensor)
    il = task_iload(iload_toml, desc)
    R, t = tilted_pose(range_m, tilt_deg, tilt_azimuth_deg, roll_deg)
    if source == "render":
        src = (
            ApproachConfig.from_settings(scene)
            .replace(seed=int(seed) % 2**31)
            .frame_source(il, sensor=desc)
        )
    elif source == "spots":
        src = SpotFrameSource(il, seed=seed)
    else:
        raise ValueError(f"acquire(): source is {source!r}; expected 'render' or 'spots'")
    sensor = Sensor(il)
    sensor.command(msg.AcquisitionCommand(range_estimate=range_estimate_factor * range_m))
    request = sensor.request()
    fg, bg = src(request, (R, t))
    responses = sensor.step(fg, bg)
    acq = next(r for r in responses if isinstance(r, msg.AcquisitionResponse))
    out = {"srt_found": int(acq.srt_found), "lrt_found": int(acq.lrt_found)}
    out["n_spots"] = int(acq.n_spots)
    errors = {role: pose_errors(*pose, R, t) for role, pose in sensor.tracks.items()}
    for role in ("srt", "lrt"):
        e = errors.get(role)
        out[f"{role}_correct"] = int(e is not None and not pose_wrong(*e))
    found = [r for r in ("srt", "lrt") if out[f"{r}_found"]]
    out["success"] = int(bool(found) and all(out[f"{r}_correct"] for r in found))
    best = "srt" if "srt" in errors else ("lrt" if "lrt" in errors else None)
    out["range_error_rel"] = errors[best][0] if best else math.nan
    out["attitude_error_deg"] = errors[best][1] if best else math.nan
    spots = group_spots(line_segments(fg, bg, request.threshold_dn))
    diff = fg.astype(np.int16) - bg
    for role in ("srt", "lrt"):
        idx = match_spots(spots, desc if source == "render" else il, role, R, t, fg.shape)
        seen = idx[idx >= 0]
        out[f"{role}_seen"] = int(seen.size)
        if seen.size:
            s = spots[seen]
            peaks = [
                int(
                    diff[s["y_min"][k] : s["y_max"][k] + 1, s["x_min"][k] : s["x_max"][k] + 1].max()
                )
                for k in range(seen.size)
            ]
            out[f"{role}_size_min"] = int(s["n_pixels"].min())
            out[f"{role}_size_max"] = int(s["n_pixels"].max())
            out[f"{role}_peak_min_dn"] = min(peaks)
        else:
            out[f"{role}_size_min"] = out[f"{role}_size_max"] = math.nan
            out[f"{role}_peak_min_dn"] = math.nan
    return out


def oct_signal(
    range_m,
    tilt_deg=0.0,
    tilt_azimuth_deg=0.0,
    *,
    seed,
    iload_toml=None,
    scene=None,
    sensor=None,
    spp=2,
):
    """What one range asks of the imaging settings, per unit laser energy: rendered layers
    of ``scene`` at the tilted pose through the sensor description ``sensor`` (its
    ``to_dict()``; default: the shipped one), as mean signal electrons (the imager's module
    formula).

    Returns, for each target with reflectors in view, ``<role>_peak_e_per_j`` (the
    brightest reflector's brightest pixel in the foreground band, electrons per joule of
    850 nm laser energy) and ``<role>_dim_e_per_j`` (the dimmest reflector's); the
    non-retro laser background (every pixel outside the reflector boxes) summed at each
    band, ``bg_sum_850_e_per_j`` and ``bg_sum_808_e_per_j``, and its brightest pixel
    ``bg_max_850_e_per_j``; the 99th percentile and the brightest pixel (outside the
    boxes) of the sunlit scene, ``sun_p99_<band>_e_per_s`` and ``sun_max_<band>_e_per_s``;
    ``leak_808_e_per_j``, the brightest spot pixel in the background band (what the filter
    lets through).
    """

    del iload_toml  # the signal is the scene's and the sensor's, whatever the ILOAD flies
    desc = settings_sensor(sensor)
    cfg = ApproachConfig.from_settings(scene).replace(spp=int(spp), seed=int(seed) % 2**31)
    R, t = tilted_pose(range_m, tilt_deg, tilt_azimuth_deg)
    camera = desc.camera
    R_world_sensor, t_world_sensor = invert_pose(R, t)  # the target at the world origin
    boxes = {role: spot_boxes(desc, R, t, roles=(role,)) for role in ("srt", "lrt")}
    layers = render_layers(
        cfg.geometry(desc),
        camera,
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        lasers=desc.lasers,
        sun_direction=cfg.sun_direction(),
        sun_bandwidth_nm=desc.filter_bandwidth_nm,
        spp=cfg.spp,
        seed=cfg.seed,
        spots=boxes["srt"] + boxes["lrt"],
        spot_rel_error=0.02,
    )
    imager = desc.imager
    e = {
        name: imager.signal_electrons(layer, float(name.split(".", 1)[1]), 1.0, camera)
        for name, layer in layers.items()
    }
    out = {}
    mask = np.ones(camera.imagersize[::-1], bool)
    for role in ("srt", "lrt"):
        peaks = []
        for x0, y0, x1, y1 in boxes[role]:
            peaks.append(float(e["laser.850"][y0 : y1 + 1, x0 : x1 + 1].max()))
            mask[y0 : y1 + 1, x0 : x1 + 1] = False
        out[f"{role}_peak_e_per_j"] = max(peaks) if peaks else math.nan
        out[f"{role}_dim_e_per_j"] = min(peaks) if peaks else math.nan
    leak = [
        float(e["laser.808"][y0 : y1 + 1, x0 : x1 + 1].max())
        for b in boxes.values()
        for x0, y0, x1, y1 in b
    ]
    out["leak_808_e_per_j"] = max(leak) if leak else math.nan
    out["bg_sum_850_e_per_j"] = float(e["laser.850"][mask].sum())
    out["bg_sum_808_e_per_j"] = float(e["laser.808"][mask].sum())
    out["bg_max_850_e_per_j"] = float(e["laser.850"][mask].max())
    for band in ("850", "808"):
        sun = e.get(f"sun.{band}")
        out[f"sun_p99_{band}_e_per_s"] = float(np.percentile(sun, 99)) if sun is not None else 0.0
        out[f"sun_max_{band}_e_per_s"] = float(sun[mask].max()) if sun is not None else 0.0
    return out
