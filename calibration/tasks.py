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

from avgsim.calibration.bound import CENTROID_SIGMA_PX, crlb_row, cycle_sigmas
from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import invert_pose
from avgsim.pipeline.iload import Iload
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.render.layers import LayerScenes, render_layers
from avgsim.render.trace import render_image
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, settings_sensor
from avgsim.sim.trajectory import aim_points, tracked_aim
from avgsim.sim.truth import (
    WRONG_ATTITUDE_DEG,
    WRONG_RANGE,
    pose_errors,
    pose_wrong,
    reflector_images,
    spot_boxes,
)

__all__ = [
    "acquire",
    "bearing_error_deg",
    "difference_peaks",
    "match_spots",
    "oct_signal",
    "pose_correct",
    "spot_neighbourhood",
    "sun_glare",
    "task_iload",
    "tilted_pose",
]


def tilted_pose(range_m, tilt_deg, tilt_azimuth_deg=0.0, roll_deg=0.0, *, aim=None):
    """``(R_sensor_target, t_sensor)`` of a target on the boresight at ``range_m``, tilted
    by ``tilt_deg`` about the axis at ``tilt_azimuth_deg`` and rolled by ``roll_deg``.

    The boresight passes through the aim point ``a`` of the target frame at ``range_m``
    along it: ``t_sensor = (range_m, 0, 0) - R_sensor_target a``. ``aim``: a (3,) point,
    metres, or a callable of range (``sim.tracked_aim``: the target a host tracks there);
    default the target frame's origin."""

    phi = math.radians(tilt_azimuth_deg)
    axis = np.array([0.0, math.cos(phi), math.sin(phi)])
    R = (
        Rotation.from_rotvec(math.radians(tilt_deg) * axis)
        * Rotation.from_rotvec([math.radians(roll_deg), 0.0, 0.0])
    ).as_matrix()
    t = np.array([float(range_m), 0.0, 0.0])
    if aim is not None:
        t = t - R @ aim_points("tilted_pose", aim, np.array([float(range_m)]))[0]
    return R, t


def _aim(aim, iload):
    """``acquire``'s ``aim``: ``"tracked"`` made ``tracked_aim(iload)``; others as given."""
    if isinstance(aim, str):
        if aim != "tracked":
            raise ValueError(f"acquire(): aim is {aim!r}; expected 'tracked', a (3,) point or None")
        return tracked_aim(iload)
    return aim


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
    sun_phase_deg=None,
    aim=None,
):
    """One Acquisition cycle at a tilted pose: what the sensor found and the spots it saw.

    The sensor (``iload_toml``, default: the description's ILOAD) starts in Standby, is
    commanded to Acquisition with ``range_estimate_factor`` x the true range, and images
    one frame pair: rendered from ``scene`` through the sensor description ``sensor``
    (its ``to_dict()``; default: the shipped one) with ``source="render"``, or drawn as
    Gaussian spots (``"spots"``, no radiometry; fast). Returns

    - ``success``: 1 if a target was found and every found target's pose is right
      (``pose_correct``: within 5% and 5 deg of the truth, or, where the cycle's Cramer-Rao
      bound on attitude is above 5 deg, range, bearing and attitude within their bounds);
      ``srt_found``, ``lrt_found``, ``srt_correct``, ``lrt_correct``;
    - ``n_spots`` in the frame; per target, the spots matched to its reflectors in view:
      ``<role>_seen`` (how many), ``<role>_size_min`` / ``_size_max`` (pixels) and
      ``<role>_peak_min_dn`` (the dimmest spot's brightest difference pixel), NaN when
      none is seen;
    - ``range_error_rel``, ``attitude_error_deg`` and ``bearing_error_deg`` of the found
      pose (SRT if both), ``attitude_crlb_deg`` and ``bearing_crlb_deg`` its per-cycle
      bounds (``bound.crlb_row`` with each spot's frame noise, ``cycle_sigmas``; the fixed
      ``CENTROID_SIGMA_PX`` on drawn spots), ``attitude_observable`` (bound <= 5 deg);
    - ``n_false_spots``: spots matched to no reflector; ``sun_glare``: 1 where the sensor
      sits inside the reflectors' return of the sun (``sun_glare``).

    ``sun_phase_deg`` replaces the scene's. ``aim`` is where the boresight points
    (``tilted_pose``): None for the target frame's origin, ``"tracked"`` for the target
    the ILOAD's sensor tracks at the range (``sim.tracked_aim``), or a (3,) point.
    """

    desc = settings_sensor(sensor)
    il = task_iload(iload_toml, desc)
    R, t = tilted_pose(range_m, tilt_deg, tilt_azimuth_deg, roll_deg, aim=_aim(aim, il))
    cfg = ApproachConfig.from_settings(scene).replace(seed=int(seed) % 2**31)
    if sun_phase_deg is not None:
        cfg = cfg.replace(sun_phase_deg=float(sun_phase_deg))
    if source == "render":
        src = cfg.frame_source(il, sensor=desc)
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
    bounds, pixel_deg = {}, math.degrees(1.0 / il.imager.fl)
    sigmas = (
        cycle_sigmas(fg, bg, request, src, desc, R, t, il)
        if source == "render" and sensor.tracks
        else {}
    )
    for role, (_, t_est) in sensor.tracks.items():
        sigma = sigmas[role][0] if role in sigmas else CENTROID_SIGMA_PX
        bounds[role] = crlb_row(il, role, R, t, sigma, exposures=1, bearing=True)
        bounds[role]["bearing_error_deg"] = bearing_error_deg(t_est, t)
    for role in ("srt", "lrt"):
        e = errors.get(role)
        out[f"{role}_correct"] = int(e is not None and pose_correct(*e, bounds[role], pixel_deg))
    found = [r for r in ("srt", "lrt") if out[f"{r}_found"]]
    out["success"] = int(bool(found) and all(out[f"{r}_correct"] for r in found))
    best = "srt" if "srt" in errors else ("lrt" if "lrt" in errors else None)
    out["range_error_rel"] = errors[best][0] if best else math.nan
    out["attitude_error_deg"] = errors[best][1] if best else math.nan
    for key in ("attitude_crlb_deg", "bearing_crlb_deg", "bearing_error_deg"):
        out[key] = bounds[best][key] if best else math.nan
    out["attitude_observable"] = (
        int(not out["attitude_crlb_deg"] > WRONG_ATTITUDE_DEG) if best else math.nan
    )
    spots = group_spots(line_segments(fg, bg, request.threshold_dn))
    diff = fg.astype(np.int16) - bg
    matched = set()
    out["sun_glare"] = int(sun_glare(desc, cfg, R, t))
    for role in ("srt", "lrt"):
        idx = match_spots(spots, desc if source == "render" else il, role, R, t, fg.shape)
        seen = idx[idx >= 0]
        matched |= {int(k) for k in seen}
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
    out["n_false_spots"] = int(len(spots) - len(matched))
    return out


def layer_scenes(desc, cfg):
    """The Mitsuba scenes of ``cfg`` through ``desc`` (``render.LayerScenes``), built once
    for the renders of one pose."""
    return LayerScenes(
        cfg.geometry(desc),
        lasers=desc.lasers,
        sun_direction=cfg.sun_direction(),
        sun_bandwidth_nm=desc.filter_bandwidth_nm,
    )


def scene_electrons(
    desc, cfg, R_sensor_target, t_sensor, spots, *, spot_rel_error=0.02, scenes=None
):
    """The scene of ``cfg`` at a pose through the sensor description ``desc``, rendered
    (``render.render_layers``, the target at the world origin, adaptive ``spots``) and
    turned into mean signal electrons per unit of each source (per joule of a laser's
    energy, per second of sun; ``ImagerModel.signal_electrons``).

    Parameters
    ----------
    desc : SensorDescription
        The sensor (camera, imager, lasers, filter band, targets).
    cfg : ApproachConfig
        The scene, its sun, ``spp`` and ``seed``.
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md).
    spots : list of (x0, y0, x1, y1)
        Pixel boxes rendered to ``spot_rel_error``.
    spot_rel_error : float
        Their relative render noise.
    scenes : LayerScenes, optional
        The scenes to render (``layer_scenes``); built here if not given.

    Returns
    -------
    dict of str to (rows, cols) ndarray
        Layer name (``"laser.850"``, ``"sun.808"``, ...) to electrons.
    """
    R_world_sensor, t_world_sensor = invert_pose(R_sensor_target, t_sensor)
    layers = render_layers(
        cfg.geometry(desc),
        desc.camera,
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        lasers=desc.lasers,
        sun_direction=cfg.sun_direction(),
        sun_bandwidth_nm=desc.filter_bandwidth_nm,
        spp=cfg.spp,
        seed=cfg.seed,
        spots=spots,
        spot_rel_error=spot_rel_error,
        scenes=scenes,
    )
    return {
        name: desc.imager.signal_electrons(layer, float(name.split(".", 1)[1]), 1.0, desc.camera)
        for name, layer in layers.items()
    }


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
    sun_phase_deg=None,
    spot_rel_error=0.02,
):
    """What one range asks of the imaging settings, per unit laser energy: rendered layers
    of ``scene`` at the tilted pose through the sensor description ``sensor`` (its
    ``to_dict()``; default: the shipped one), as mean signal electrons (the imager's module
    formula).

    Returns, for each target with reflectors in view, ``<role>_peak_e_per_j`` (the
    brightest reflector's brightest pixel in the difference of the two bands,
    ``difference_peaks``, electrons per joule of 850 nm laser energy) and
    ``<role>_dim_e_per_j`` (the dimmest reflector's); the
    non-retro laser background (every pixel outside the reflector boxes) summed at each
    band, ``bg_sum_850_e_per_j`` and ``bg_sum_808_e_per_j``, and its brightest pixel
    ``bg_max_850_e_per_j``; the 99th percentile and the brightest pixel (outside the
    boxes) of the sunlit scene, ``sun_p99_<band>_e_per_s`` and ``sun_max_<band>_e_per_s``;
    ``leak_808_e_per_j``, the brightest spot pixel in the background band (what the filter
    lets through, or the lasers' glint where one falls in a box: ``difference_peaks``);
    and ``spot_sun_max_<band>_e_per_s``, the brightest sunlit pixel a
    reflector's spot can fall on (``spot_neighbourhood``): what the exposure cap and the
    threshold are made for (docs/oct.md). ``sun_phase_deg`` replaces the scene's; the
    reflectors' boxes are rendered to ``spot_rel_error`` (``OctCriteria.signal_rel_error``).
    """

    del iload_toml  # the signal is the scene's and the sensor's, whatever the ILOAD flies
    desc = settings_sensor(sensor)
    cfg = ApproachConfig.from_settings(scene).replace(spp=int(spp), seed=int(seed) % 2**31)
    if sun_phase_deg is not None:
        cfg = cfg.replace(sun_phase_deg=float(sun_phase_deg))
    R, t = tilted_pose(range_m, tilt_deg, tilt_azimuth_deg)
    camera = desc.camera
    boxes = {role: spot_boxes(desc, R, t, roles=(role,)) for role in ("srt", "lrt")}
    scenes = layer_scenes(desc, cfg)  # one build for the frame's renders and the cap's
    e = scene_electrons(
        desc, cfg, R, t, boxes["srt"] + boxes["lrt"], spot_rel_error=spot_rel_error, scenes=scenes
    )
    out = {}
    mask = np.ones(camera.imagersize[::-1], bool)
    for x0, y0, x1, y1 in boxes["srt"] + boxes["lrt"]:
        mask[y0 : y1 + 1, x0 : x1 + 1] = False
    b850, b808 = float(e["laser.850"][mask].sum()), float(e["laser.808"][mask].sum())
    ratio = b850 / b808 if b808 > 0 else 1.0  # the OCT's background power over its power
    for role in ("srt", "lrt"):
        peaks = difference_peaks(e["laser.850"], e["laser.808"], boxes[role], ratio)
        out[f"{role}_peak_e_per_j"] = max(peaks) if peaks else math.nan
        out[f"{role}_dim_e_per_j"] = min(peaks) if peaks else math.nan
    leak = [
        float(e["laser.808"][y0 : y1 + 1, x0 : x1 + 1].max())
        for b in boxes.values()
        for x0, y0, x1, y1 in b
    ]
    out["leak_808_e_per_j"] = max(leak) if leak else math.nan
    out["bg_sum_850_e_per_j"], out["bg_sum_808_e_per_j"] = b850, b808
    out["bg_max_850_e_per_j"] = float(e["laser.850"][mask].max())
    near = spot_neighbourhood(desc, R, t)
    out["sun_glare"] = int(sun_glare(desc, cfg, R, t))
    converged = (
        neighbourhood_sun(desc, cfg, R, t, near, scenes=scenes)
        if e.get("sun.850") is not None and near.any()
        else {}
    )
    for band in ("850", "808"):
        sun = e.get(f"sun.{band}")
        out[f"sun_p99_{band}_e_per_s"] = float(np.percentile(sun, 99)) if sun is not None else 0.0
        out[f"sun_max_{band}_e_per_s"] = float(sun[mask].max()) if sun is not None else 0.0
        out[f"spot_sun_max_{band}_e_per_s"] = converged.get(band, 0.0)
    return out


#: Rays per pixel of the sunlit pixels a spot can fall on (``neighbourhood_sun``).
NEIGHBOURHOOD_SUN_SPP = 256


def neighbourhood_sun(desc, cfg, R_sensor_target, t_sensor, near, *, scenes=None):
    """The brightest sunlit pixel a reflector's spot can fall on, per band, electrons per
    second: the sun layer rendered again on those pixels at ``NEIGHBOURHOOD_SUN_SPP`` rays
    a pixel.

    The frame's sun layer is rendered at the scene's few rays a pixel (``cfg.spp``), where
    one ray on a specular glint of the crinkled MLI makes its pixel tens of times its mean
    (5.5e6 against 1.2e5 e-/s at 300 m in one seed of six, with or without the lens's
    diffraction): the brightest of those pixels is the noise's, and it set the exposure cap
    of a whole OCT row. The cap is made of the pixels' means.

    Parameters
    ----------
    desc : SensorDescription
        The sensor (camera, imager, lasers, filter band).
    cfg : ApproachConfig
        The scene (its sun and ``seed``).
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md).
    near : (rows, cols) bool ndarray
        The pixels (``spot_neighbourhood``).
    scenes : LayerScenes, optional
        The scenes (``layer_scenes``); built here if not given.

    Returns
    -------
    dict of str to float
        ``{"850": e-/s, "808": e-/s}``, the brightest pixel of ``near`` in each band.
    """
    from scipy import ndimage

    labels, _ = ndimage.label(near)
    boxes = [(s[1].start, s[0].start, s[1].stop - 1, s[0].stop - 1)
             for s in ndimage.find_objects(labels)]  # fmt: skip
    R_world_sensor, t_world_sensor = invert_pose(R_sensor_target, t_sensor)
    scenes = layer_scenes(desc, cfg) if scenes is None else scenes
    out = {}
    for band in ("850", "808"):
        radiance = render_image(
            scenes.sun(float(band)),
            desc.camera,
            R_world_sensor=R_world_sensor,
            t_world_sensor=t_world_sensor,
            spp=NEIGHBOURHOOD_SUN_SPP,
            seed=cfg.seed + 7,
            rois=boxes,
            blur_px=desc.camera.blur_sigma_px(float(band)),
        )
        e = desc.imager.signal_electrons(radiance, float(band), 1.0, desc.camera)
        out[band] = float(e[near].max())
    return out


def difference_peaks(e850, e808, boxes, ratio):
    """Each box's brightest pixel in the difference of the two laser bands, per joule of
    foreground (850 nm) energy: ``e850 - ratio * e808``, with ``ratio`` the background
    laser's energy over the foreground's (the OCT's background power nulls the non-retro
    return: its background electrons at 850 nm over those at 808 nm).

    This, not the foreground band alone, is the spot the flight software thresholds and
    centroids. A specular glint of the lasers in a reflector's window or on the plate
    (the face square to the line of sight, both bands reflected alike) is the brightest
    foreground pixel at close range and nominal tilt, 16-18 times the spot at 1.5-5 m
    (docs/oct.md): it cancels in the difference, and sizing the laser energy on it left
    every spot at a sixteenth of the peak it was meant to have at every other attitude.

    Parameters
    ----------
    e850, e808 : (rows, cols) ndarray
        Electrons per joule of each band's laser energy (``scene_electrons``).
    boxes : list of (x0, y0, x1, y1)
        Pixel boxes, inclusive, one per reflector.
    ratio : float
        Background laser energy over foreground laser energy.

    Returns
    -------
    list of float
        One peak per box, electrons per joule of foreground energy.
    """
    return [
        float((e850[y0 : y1 + 1, x0 : x1 + 1] - ratio * e808[y0 : y1 + 1, x0 : x1 + 1]).max())
        for x0, y0, x1, y1 in boxes
    ]


#: The sun's angular radius, rad (1 au).
SUN_RADIUS_RAD = 4.65e-3


def bearing_error_deg(t_est, t_true):
    """The angle between an estimated and the true direction to the target origin, deg."""
    a, b = np.asarray(t_est, float), np.asarray(t_true, float)
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(max(float(c), -1.0), 1.0)))


def pose_correct(range_error_rel, attitude_error_deg, bound, pixel_deg):
    """Whether an Acquisition's pose is right, with its per-cycle Cramer-Rao bound ``bound``
    (``crlb_row(..., bearing=True)`` and ``bearing_error_deg``); ``pixel_deg`` is the angle
    of one pixel.

    Where the attitude is observable (its bound at most WRONG_ATTITUDE_DEG), the pose is
    right when it is not wrong (``pose_wrong``: 5% and 5 deg). Where it is not, a fixed
    5 deg cannot be met by any estimator: the pose is right when the range is within 5%,
    the bearing within the larger of 3 sigma of its bound and a tenth of a pixel, and the
    attitude within 3 sigma of its bound (reported with it)."""

    att_bound = bound["attitude_crlb_deg"]
    if not att_bound > WRONG_ATTITUDE_DEG:  # observable, or no bound (NaN): the fixed rule
        return not pose_wrong(range_error_rel, attitude_error_deg)
    bearing_ok = bound["bearing_error_deg"] <= max(3.0 * bound["bearing_crlb_deg"], 0.1 * pixel_deg)
    return range_error_rel <= WRONG_RANGE and bearing_ok and attitude_error_deg <= 3.0 * att_bound


def sun_glare(truth, config, R_sensor_target, t_sensor):
    """Whether the sensor sits inside the reflectors' return of the sunlight.

    A corner cube returns light toward its source, spread over its lens's return
    half-angle: where the sun, seen from the target, lies within that angle (plus the sun's
    radius) of the sensor, the cubes return the sun into the camera in both exposures, far
    brighter than the laser (E_sun / E_laser ~ 500 at 300 m for a 4 nm band), and no
    exposure or threshold sees the spot in the difference. The OCT's cap and threshold, and
    its validation, leave these geometries out (docs/oct.md).

    Parameters
    ----------
    truth : SensorDescription
        The targets as built (their lenses' return half-angles).
    config : ApproachConfig
        The scene: its sun (``sun_direction``, target frame).
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md).

    Returns
    -------
    bool
        True inside the return; False without sun.
    """
    travel = config.sun_direction()
    if travel is None:
        return False
    half = 0.0
    for t in truth.targets.values():
        if t.design is not None:
            half = max(half, float(np.max(t.design["divergence_rad"])))
    to_sensor = -np.asarray(R_sensor_target, float).T @ np.asarray(t_sensor, float)
    to_sensor /= np.linalg.norm(to_sensor)
    to_sun = -np.asarray(travel, float) / np.linalg.norm(travel)
    angle = math.acos(float(np.clip(to_sun @ to_sensor, -1.0, 1.0)))
    return angle < half + SUN_RADIUS_RAD


def spot_neighbourhood(truth, R_sensor_target, t_sensor, roles=("srt", "lrt")):
    """The pixels a reflector's spot can light at a pose: within its aperture image's radius
    plus the lens's blur plus one pixel (its phase) of each reflector's image.

    The blur is the thin lens's: a point at range D images as a disc of diameter
    ``fl * pupil * |1/D - 1/focus|`` pixels. The lens's diffraction (a Gaussian of 0.18 px
    for the default, ``CameraModel.blur_sigma_px``) is left to the pixel of phase: it puts
    under 1e-6 of a spot a pixel beyond the two discs. The sunlit plate and face there add to the
    spot's pixels in both exposures: the exposure cap keeps them below the full well and
    the threshold is made for their noise (docs/oct.md).

    Parameters
    ----------
    truth : SensorDescription
        The sensor (its camera and targets as built).
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md).
    roles : sequence of str
        The targets.

    Returns
    -------
    (rows, cols) bool ndarray
        True on those pixels, imager frame.
    """
    camera = truth.camera
    cols, rows = camera.imagersize
    d = float(np.linalg.norm(t_sensor))
    blur = 0.5 * camera.fl * camera.pupil_diameter * abs(1.0 / d - 1.0 / camera.focus_distance)
    out = np.zeros((rows, cols), bool)
    for role in roles:
        x, y, r_px = reflector_images(truth, role, R_sensor_target, t_sensor)
        reach = r_px + blur + 1.0
        h = math.ceil(reach)
        for xi, yi in zip(x, y, strict=True):
            if not (np.isfinite(xi) and np.isfinite(yi)):
                continue
            x0, x1 = max(math.floor(xi) - h, 0), min(math.ceil(xi) + h, cols - 1)
            y0, y1 = max(math.floor(yi) - h, 0), min(math.ceil(yi) + h, rows - 1)
            if x0 > x1 or y0 > y1:
                continue
            gy, gx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
            out[y0 : y1 + 1, x0 : x1 + 1] |= np.hypot(gx - xi, gy - yi) <= reach
    return out
