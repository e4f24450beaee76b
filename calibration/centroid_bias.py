"""Centroid bias (``avgsim distortion centroid``): eqs 1-2's systematic error against
sub-pixel phase and range, from renders of the sensor description, and the ILOAD's
correction fitted to it (``pipeline.centroid``, docs/distortion.md).

Each task renders one target at one range (tilted 3 deg, the sensor's OCT settings there: its
lasers' power, exposure and threshold) through a camera ``supersample`` times finer than
the sensor's (the same lens, pupil and focus; its pixels a ``supersample``-th of a pixel
across). Binning that image back to the sensor's pixels with the grid shifted by a
sub-pixel ``(a, b) / supersample`` gives the mean image of the same spot at
``supersample^2`` sub-pixel phases from one render. Each phase's window is read out by the
imager (``ImagerModel.read_out_window``: photon, dark and read noise, the fixed patterns,
8 bits) ``draws`` times, lit and dark, and eqs 1-2 find the spot (its brightest 8-connected
group above the threshold, ``pipeline.spots.window_centroids``). The bias is the mean
measured centroid less the projection of the reflector's apparent point (the ILOAD's
corner-cube correction at the pose, ``Target.apparent_points``): what is left for the
centroid's own correction. The task fits the model of ``pipeline.centroid`` (a constant and
``harmonics`` harmonics of the measured phase per axis) to its reflectors' phases and
returns the coefficients with the residuals, the standard errors and the spots' sizes.
"""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from avgsim.calibration.envelope import spot_sigma_px, target_cubes
from avgsim.calibration.oct_table import OctCriteria
from avgsim.calibration.sweep import Sweep, run_sweep
from avgsim.calibration.tasks import tilted_pose
from avgsim.files import save_figure, write_text
from avgsim.pipeline.attitude import invert_pose
from avgsim.pipeline.centroid import (
    MAX_BIAS_PX,
    MAX_FIT_WIDTH_PX,
    CentroidCorrection,
    gaussian_centroids,
    harmonic_basis,
    peak_centroids,
)
from avgsim.pipeline.spots import window_centroids
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, settings_sensor
from avgsim.sim.truth import reflector_images

__all__ = [
    "CENTROID_RANGES_M",
    "FIT_WIDTH_SCALES",
    "FIT_WIDTH_STEP",
    "STUDY_SPOT_REL_ERROR",
    "CentroidBiasResult",
    "centroid_bias_task",
    "centroid_outputs",
    "centroid_study",
    "fit_centroid_correction",
    "mortensen_sigma_px",
]

#: The ranges the study and ``avgsim calibrate`` measure by default, metres: 32 from 5 to
#: 300 m, 14% apart (3 significant digits). The S-curve's amplitude changes sign as the
#: spots shrink (the LRT: -0.016 px at 45 m, 0 at 60 m, +0.034 px at 80 m, -0.05 px at
#: 150 m), so the rows must be close for the linear interpolation between them. Closer
#: than 5 m the spots are tens of pixels across and their phase bias vanishes; what is
#: left there (the defocused pupil's light, up to 0.1 px, different for each reflector) is
#: not this model's.
CENTROID_RANGES_M = tuple(float(f"{r:.3g}") for r in np.geomspace(5.0, 300.0, 32))
#: The study's pose: a small tilt (deg, about the target's Y and Z alike), so that no flat
#: face of the housings or the plate faces the sensor squarely (at zero tilt a metal face
#: returns a specular glint into a reflector's spot).
STUDY_TILT_DEG = 3.0
#: The study's render noise: the relative standard error of each spot's total at which
#: the renders' adaptive sampling stops. The coefficients carry this noise: fitted on two
#: renders and checked on two others, the LRT's model misses by 0.024 px at 150 m and
#: 0.016 px at 104 m at 0.003, by 0.0076 and 0.0124 px at 0.001 (0.008 and 0.011 at 0.0005).
STUDY_SPOT_REL_ERROR = 0.001
#: Window margin around the spot's predicted box, sensor pixels.
_MARGIN_PX = 2
#: The step of the fixed-width fit's width scan, a share of the optical width.
FIT_WIDTH_STEP = 0.05
#: The widths the study holds the fixed-width fit at, as multiples of the spot's optical
#: width (``envelope.spot_sigma_px``), 5% apart: the one of least bias is the row's
#: calibrated width. The fit's bias is steep in the width and its least sits at 1.0-1.2 of
#: the optical width (the rendered spots' wings fall off faster than a Gaussian's): at 91 m
#: 0.0055 px at 1.1, 0.011 and 0.0073 px at 1.05 and 1.15; at 300 m 0.005 px at 1.0.
FIT_WIDTH_SCALES = np.round(np.arange(0.8, 1.5 + FIT_WIDTH_STEP / 2, FIT_WIDTH_STEP), 2)


def centroid_outputs(harmonics):
    """The task's output names for a model of ``harmonics`` harmonics."""
    names = ["c0"] + [f"{t}{k}" for k in range(1, harmonics + 1) for t in ("a", "b")]
    return (
        *(f"x_{n}" for n in names),
        *(f"y_{n}" for n in names),
        "rms_before_px",
        "rms_after_px",
        "max_before_px",
        "se_px",
        "noise_px",
        "crlb_px",
        "n_pixels",
        "peak_dn",
        "threshold_dn",
        "found",
        "phase_rms_px",
        "fit_rms_px",
        "fit_phase_rms_px",
        "fit_noise_px",
        "fit_found",
        "peak_rms_px",
        "peak_noise_px",
        "wfit_width_px",
        "wfit_rms_px",
        "wfit_noise_px",
        "wfit_found",
        "wfit_rms_5pct_px",
        "wfit_tilt_rel",
    )


def _windows(desc, role, R, t):
    """Each reflector's analysis window: its image radius, 3 px of blur and ``_MARGIN_PX``
    about its projection, but at most half-way to the nearest other reflector, so that a
    window holds its own spot only (far off, a target's reflectors are a few pixels apart)."""
    x, y, r_px = reflector_images(desc, role, R, t)
    q = np.stack([x, y], -1)
    d = np.linalg.norm(q[:, None] - q[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    out = []
    for (xi, yi), nearest in zip(q, d.min(axis=1), strict=True):
        half = max(1, min(int(np.ceil(r_px)) + 3 + _MARGIN_PX, int(np.floor(nearest / 2 - 0.5))))
        cx, cy = int(np.round(xi)), int(np.round(yi))
        out.append((cx - half, cy - half, cx + half, cy + half))
    return out


def _fine_camera(camera, k):
    """The camera with pixels ``k`` times finer: same lens, pupil and focus."""
    if camera.lensmodel != "LENSMODEL_PINHOLE" and not camera.lensmodel.startswith(
        "LENSMODEL_OPENCV"
    ):
        raise ValueError(
            f"centroid_bias_task(): the {camera.lensmodel} lens cannot be resampled finer; "
            "expected a PINHOLE or OPENCV lens (their distortion is in normalised "
            "coordinates)"
        )
    intr = np.array(camera.intrinsics, float)
    intr[:2] *= k
    intr[2:4] = k * (intr[2:4] + 0.5) - 0.5  # pixel centres at integers at both scales
    w, h = camera.imagersize
    return replace(
        camera, intrinsics=intr, imagersize=(k * w, k * h), pixel_pitch=camera.pixel_pitch / k
    )


def mortensen_sigma_px(electrons, background_e, read_noise_e):
    """The Cramer-Rao bound on a spot's centre per axis, one exposure (Mortensen et al.
    2010, Nature Methods 7, 377: a pixelated Gaussian of the spot's own second moment, the
    read noise folded into the background, ../shared/data): ``var = (s_a^2 / N) / [1 +
    int_0^1 ln(t) / (1 + t / tau) dt]``, ``tau = 2 pi s_a^2 (b + r^2) / N``, ``s_a^2`` the
    spot's second moment (its PSF's variance plus a pixel's 1/12).

    Parameters
    ----------
    electrons : (h, w) array_like
        The spot's mean signal electrons per pixel.
    background_e : float
        Background electrons per pixel (dark current in the exposure).
    read_noise_e : float
        Read noise per pixel, electrons RMS (quantisation folded in by the caller).

    Returns
    -------
    float
        The bound's standard deviation per axis, pixels (NaN without light).
    """
    from scipy.integrate import quad

    e = np.asarray(electrons, np.float64)
    n = float(e.sum())
    if not n > 0:
        return math.nan
    yy, xx = np.indices(e.shape)
    mx, my = (e * xx).sum() / n, (e * yy).sum() / n
    s2 = 0.5 * ((e * (xx - mx) ** 2).sum() + (e * (yy - my) ** 2).sum()) / n
    tau = 2.0 * math.pi * s2 * (background_e + read_noise_e**2) / n
    integral = 0.0  # photon-limited (tau = 0): s_a^2 / N
    if tau > 0:
        integral, _ = quad(lambda t: math.log(t) / (1.0 + t / tau) if t > 0 else 0.0, 0, 1)
    return math.sqrt(s2 / n / (1.0 + integral))


def _phase_samples(desc, cfg, fine, k, role, R, t, boxes, s, draws, spot_rel_error, seed, widths):
    """One render's samples, one dict per reflector and sub-pixel phase: the share of
    draws with a spot (``found``) and their mean peak (``peak``, DN); where two or more
    found it, the mean eqs 1-2 centroid's ``bias`` and measured ``phase`` (x, y; px), the
    spread over the draws (``noise``), their number (``n``), the spot's per-exposure bound
    (``crlb``, px) and its lit pixels (``n_pixels``); and the fitted estimators' bias and
    noise (``fit_*``, ``peak_*``, and ``w<i>_*`` for the fit held at ``widths[i]``)."""
    from avgsim.render.layers import render_layers

    cam = desc.camera
    im = desc.imager
    # eqs 1-2 see fg - bg: both frames' dark and read noise, the read noise with the 8-bit
    # quantisation (1/12 DN^2) folded in, electrons
    read_e = math.sqrt(2.0 * (im.read_noise**2 + 1.0 / (12.0 * im.gain**2)))
    dark_e = 2.0 * im.dark_current * s.exposure_s
    samples = []
    fine_boxes = [(k * (x0 - 1), k * (y0 - 1), k * (x1 + 2) - 1, k * (y1 + 2) - 1)
                  for x0, y0, x1, y1 in boxes]  # fmt: skip
    R_world_sensor, t_world_sensor = invert_pose(R, t)
    stream = np.random.SeedSequence([*seed, 1 + ("srt", "lrt").index(role), round(1e3 * t[0])])
    render_seed, stream = (int(v) for v in stream.generate_state(2) % (2**31))
    layer = render_layers(
        cfg.geometry(desc),
        fine,
        R_world_sensor=R_world_sensor,
        t_world_sensor=t_world_sensor,
        bands=(850.0,),
        lasers=desc.lasers,
        spp=1,
        seed=render_seed,
        rois=fine_boxes,
        spots=fine_boxes,
        spot_rel_error=spot_rel_error,
    )["laser.850"]
    q_true = cam.project(getattr(desc.iload, role).apparent_points(R, t) @ np.asarray(R).T + t)
    energy = s.fg_power_w * s.exposure_s
    threshold = int(s.threshold_dn)
    for r, ((x0, y0, x1, y1), q) in enumerate(zip(boxes, q_true, strict=True)):
        shape = (y1 - y0 + 1, x1 - x0 + 1)
        dark = desc.imager.read_out_window(
            np.zeros(shape, np.float32), s.exposure_s, [[stream, r, j, 1] for j in range(draws)],
            (x0, y0, x1, y1), f_number=cam.f_number, pixel_pitch=cam.pixel_pitch,
        )  # fmt: skip
        for a in range(k):
            for b in range(k):
                # sensor pixel i takes fine cells k i - a .. k i - a + k - 1: the image
                # moves by +a / k px
                cells = layer[k * y0 - b : k * (y1 + 1) - b, k * x0 - a : k * (x1 + 1) - a]
                radiance = cells.reshape(shape[0], k, shape[1], k).mean(axis=(1, 3))
                e = desc.imager.signal_electrons(
                    radiance, 850.0, energy, cam, window=(x0, y0, x1, y1)
                )
                lit = desc.imager.read_out_window(
                    e, s.exposure_s, [[stream, r, j, 0, a, b] for j in range(draws)],
                    (x0, y0, x1, y1), f_number=cam.f_number, pixel_pitch=cam.pixel_pitch,
                )  # fmt: skip
                xy, n = window_centroids(lit, dark, threshold)
                ok = np.isfinite(xy[:, 0])
                sample = {
                    "found": ok.mean(),
                    "peak": float(np.mean((lit.astype(int) - dark).max(axis=(1, 2)))),
                }
                truth = (q[0] + a / k, q[1] + b / k)
                if ok.sum() >= 2:
                    # the fitted estimators from the same draws, started at eqs 1-2's
                    found = np.flatnonzero(ok)
                    fixed = [
                        (f"w{i}", gaussian_centroids(lit, dark, xy[ok], found, width=w)[0])
                        for i, w in enumerate(widths)
                    ]
                    for prefix, estimated in (
                        ("fit", gaussian_centroids(lit, dark, xy[ok], found)[0]),
                        ("peak", peak_centroids(lit, dark, xy[ok], found)),
                        *fixed,
                    ):
                        kept = estimated[np.all(np.isfinite(estimated), axis=1)]
                        if prefix != "peak":
                            sample[f"{prefix}_found"] = kept.shape[0] / draws
                        if kept.shape[0] >= 2:
                            sample |= {
                                f"{prefix}_bias": kept.mean(axis=0) + (x0, y0) - truth,
                                f"{prefix}_noise": kept.std(axis=0, ddof=1),
                            }
                    measured = xy[ok].mean(axis=0) + (x0, y0)
                    sample |= {
                        "bias": measured - truth,
                        "phase": measured - np.round(measured),
                        "noise": xy[ok].std(axis=0, ddof=1),
                        "n": int(ok.sum()),
                        "crlb": mortensen_sigma_px(e, dark_e, read_e),
                        "n_pixels": n[ok].mean(),
                    }
                samples.append(sample)
    return samples


def centroid_bias_task(
    range_m,
    role,
    *,
    sensor,
    scene=None,
    supersample=4,
    draws=32,
    harmonics=2,
    renders=4,
    spot_rel_error=STUDY_SPOT_REL_ERROR,
    seed=0,
):
    """One target at one range: its centroid bias model fitted to renders (module docstring).

    Parameters
    ----------
    range_m : float
        Range of the target origin, m (tilted by ``STUDY_TILT_DEG``, ``tasks.tilted_pose``).
    role : str
        ``"srt"`` or ``"lrt"``; a target the ILOAD's range rules do not search at this
        range, or whose spots are not all inside the imager, returns NaN.
    sensor : dict
        The sensor description (``SensorDescription.to_dict()``).
    scene : dict, optional
        ``ApproachConfig.scene_settings()`` (its cube, plate, seed); the sun and the
        spacecraft face are left out: they cancel in the difference image but for noise.
    supersample : int
        The fine camera's pixels per sensor pixel and axis (phases per axis).
    draws : int
        Frame-noise read-outs per phase.
    harmonics : int
        Harmonics of the sub-pixel phase in the model.
    renders : int
        Independent renders pooled (each its own seed, the target moved by a fraction of a
        fine pixel): the model's coefficients carry a render's noise over its root
        (one render at 80 m: the first harmonic 0.037-0.046 px over three seeds).
    spot_rel_error : float
        Relative render noise of each spot's total at which adaptive sampling stops.
    seed : int
        Render and frame-noise seed.

    Returns
    -------
    dict of str to float
        ``centroid_outputs(harmonics)``: the coefficients (px; the constant is fitted with
        the harmonics but not flown, ``fit_centroid_correction``), the RMS bias over the
        phases before and after the harmonics (px), the largest before, the RMS standard
        error of the phase means, eqs 1-2's noise per exposure and the spot's Cramer-Rao
        bound per exposure (``mortensen_sigma_px``; RMS over phases, px), the mean lit
        pixels and peak DN, the threshold, and the fraction of draws with a spot. Then the
        fitted estimators measured on the same draws (docs/distortion.md, "Fitted
        estimators"): eqs 1-2's bias with its mean over phases out (``phase_rms_px``);
        ``gaussian_centroids``' RMS bias, the same with its mean out, its noise per
        exposure and the share of draws it converged on; ``peak_centroids``' bias with its
        mean out and its noise.
    """
    names = centroid_outputs(harmonics)
    desc = settings_sensor(sensor)
    il = desc.iload
    if role not in il.targets_to_search(range_m):
        return dict.fromkeys(names, math.nan)
    k = int(supersample)
    cfg = ApproachConfig(**(scene or {})).replace(sun=False, face="none", spp=1, seed=seed)
    cam = desc.camera
    fine = _fine_camera(cam, k)
    R, t0 = tilted_pose(range_m, STUDY_TILT_DEG, 45.0)
    w, h = cam.imagersize
    s = il.settings(range_m)
    threshold = int(s.threshold_dn)
    target = getattr(il, role)
    widths = FIT_WIDTH_SCALES * float(spot_sigma_px(cam, target, range_m))
    # how much narrower the spot is at the OCT's tilt envelope than at the study's tilt
    # (the cube's active area shrinks): the fixed-width fit must bear that
    cube = target_cubes(desc.targets[role])[0]
    tilted = [float(spot_sigma_px(cam, target, range_m, cube=cube, tilt_rad=math.radians(a)))
              for a in (STUDY_TILT_DEG, OctCriteria.max_tilt_deg)]  # fmt: skip
    tilt_rel = 1.0 - tilted[1] / tilted[0]
    samples = []
    for j in range(int(renders)):
        # each render its own seed, the target moved by a fraction of a fine pixel across
        # the line of sight: other phases, independent render noise
        shift = (j + 0.5) / (renders * k) - 0.5 / k
        t = t0 + np.array([0.0, -shift, -0.7 * shift]) * range_m / cam.fl
        boxes = _windows(desc, role, R, t)
        if any(b[0] < 1 or b[1] < 1 or b[2] > w - 2 or b[3] > h - 2 for b in boxes):
            return dict.fromkeys(names, math.nan)  # not wholly in the field (the LRT close in)
        samples += _phase_samples(
            desc, cfg, fine, k, role, R, t, boxes, s, draws, spot_rel_error, [seed, j], widths
        )
    out = dict.fromkeys(names, math.nan)
    out["found"] = float(np.mean([x["found"] for x in samples]))
    out["peak_dn"] = float(np.mean([x["peak"] for x in samples]))
    out["threshold_dn"] = float(threshold)
    measured = [x for x in samples if "bias" in x]
    if len(measured) < 1 + 2 * harmonics:
        return out
    bias, phase, noise = (np.array([x[f] for x in measured]) for f in ("bias", "phase", "noise"))
    se = noise / np.sqrt([[x["n"]] for x in measured])
    after = np.empty_like(bias)
    for axis, name in enumerate("xy"):
        A = harmonic_basis(phase[:, axis], harmonics)
        c, *_ = np.linalg.lstsq(A, bias[:, axis], rcond=None)
        after[:, axis] = bias[:, axis] - A[:, 1:] @ c[1:]  # what the flown harmonics leave
        for key, v in zip(names[: 1 + 2 * harmonics], c, strict=True):
            out[f"{name}_{key[2:]}"] = float(v)
    out |= {
        "rms_before_px": float(np.sqrt(np.mean(bias**2))),
        "rms_after_px": float(np.sqrt(np.mean(after**2))),
        "max_before_px": float(np.abs(bias).max()),
        "se_px": float(np.sqrt(np.mean(se**2))),
        "noise_px": float(np.sqrt(np.mean(noise**2))),
        "crlb_px": float(np.sqrt(np.mean([x["crlb"] ** 2 for x in measured]))),
        "n_pixels": float(np.mean([x["n_pixels"] for x in measured])),
        "phase_rms_px": float(np.sqrt(np.mean((bias - bias.mean(axis=0)) ** 2))),
        "fit_found": float(np.mean([x.get("fit_found", 0.0) for x in samples])),
    }
    fit = _estimator_figures(samples, "fit")
    if fit:
        out |= {
            "fit_rms_px": fit["rms"],
            "fit_phase_rms_px": fit["phase_rms"],
            "fit_noise_px": fit["noise"],
        }
    peak = _estimator_figures(samples, "peak")
    if peak:
        out |= {"peak_rms_px": peak["phase_rms"], "peak_noise_px": peak["noise"]}
    # the fixed-width fit: the width of the scan whose bias is least (its RMS with the
    # mean in: the fit is flown without a correction)
    held = [_estimator_figures(samples, f"w{i}") for i in range(widths.size)]
    rms = np.array([f["rms"] if f else np.inf for f in held])
    if np.isfinite(rms).any():
        i = int(np.argmin(rms))
        # the worse of the widths 5% either side (inf at the scan's ends): how far the fit
        # degrades where the spot is not the study's (a tilted cube's smaller aperture: 10%
        # less radius narrows the 150 m LRT spot by 4.5%, the 300 m one by 1.6%)
        side = max(rms[i - 1] if i > 0 else np.inf, rms[i + 1] if i + 1 < rms.size else np.inf)
        out |= {
            "wfit_width_px": float(widths[i]),
            "wfit_rms_px": float(rms[i]),
            "wfit_noise_px": held[i]["noise"],
            "wfit_found": float(np.mean([x.get(f"w{i}_found", 0.0) for x in samples])),
            "wfit_rms_5pct_px": float(side),
            "wfit_tilt_rel": float(tilt_rel),
        }
    return out


def _estimator_figures(samples, prefix):
    """A fitted estimator's figures over the samples that have them (``<prefix>_bias``,
    ``<prefix>_noise``): RMS bias, the same with its mean over phases out, RMS noise, px;
    {} where none has."""
    got = [x for x in samples if f"{prefix}_bias" in x]
    if not got:
        return {}
    bias = np.array([x[f"{prefix}_bias"] for x in got])
    noise = np.array([x[f"{prefix}_noise"] for x in got])
    return {
        "rms": float(np.sqrt(np.mean(bias**2))),
        "phase_rms": float(np.sqrt(np.mean((bias - bias.mean(axis=0)) ** 2))),
        "noise": float(np.sqrt(np.mean(noise**2))),
    }


#: A range row is flown only where its harmonics take out at least this share of the RMS
#: bias (``rms_after_px <= (1 - MIN_GAIN) rms_before_px``); elsewhere its coefficients are
#: zero: the SRT at 5-7 m (spots of 130-260 pixels, peak 12-17 DN) has 0.02-0.03 px of bias
#: the phase does not explain.
MIN_GAIN = 0.25
#: A row flies the fixed-width fit only where it converged on this share of the draws
#: eqs 1-2 found the spot in (a failed fit keeps eqs 1-2's centroid in flight).
FIT_MIN_FOUND = 0.99
#: The least relative error of the calibrated width a flown fit must bear (the spot's
#: width between range rows, render noise): 1%.
FIT_MIN_WIDTH_REL = 0.01


def fit_centroid_correction(ds, harmonics=None):
    """The ILOAD's centroid corrections from a study's Dataset: each target's rows.

    The constant term is not flown (its coefficients are zero): it is what is common to the
    target's reflectors at the study's one pose, and at close range each reflector's
    defocused pupil image moves its spot its own way (+-0.01-0.09 px at 3 m), with the pose;
    a target-wide constant measured at one pose mis-corrects the others (the demo's SRT at
    5-10 m: attitude 1.27 -> 1.58 bounds with it). Rows whose harmonics gain less than
    ``MIN_GAIN`` are zero.

    Parameters
    ----------
    ds : xarray.Dataset
        ``centroid_study``'s, dimensions ``range_m`` and ``role``.
    harmonics : int, optional
        Harmonics kept (default: all the study fitted).

    Returns
    -------
    dict of str to CentroidCorrection
        Per target with at least one measured range; coefficients clipped to
        ``MAX_BIAS_PX``.
    """
    out = {}
    h_all = (sum(1 for v in ds.data_vars if v.startswith("x_")) - 1) // 2
    h = h_all if harmonics is None else min(int(harmonics), h_all)
    keys = ["c0"] + [f"{t}{k}" for k in range(1, h + 1) for t in ("a", "b")]
    for role in ds["role"].values:
        cell = ds.sel(role=role)
        ok = np.isfinite(cell["x_c0"].values) & np.isfinite(cell["y_c0"].values)
        if not ok.any():
            continue
        gain = (
            cell["rms_after_px"].values[ok] <= (1.0 - MIN_GAIN) * cell["rms_before_px"].values[ok]
        )
        coef = {}
        for axis in "xy":
            c = np.stack([cell[f"{axis}_{k}"].values[ok] for k in keys], -1)
            c[:, 0] = 0.0  # the constant: not flown
            c[~gain] = 0.0
            coef[axis] = np.clip(c, -MAX_BIAS_PX, MAX_BIAS_PX)
        out[str(role)] = CentroidCorrection(
            ds["range_m"].values[ok], coef["x"], coef["y"], _fit_widths(cell, ok, gain)
        )
    return out


def _fit_widths(cell, ok, gain):
    """Each measured row's fixed-width fit width where it is flown, else 0. A row flies the
    fit where it converged on the draws eqs 1-2 found a spot in (``FIT_MIN_FOUND`` of
    them), and its error per exposure (bias and noise in quadrature) is at most
    ``1 - MIN_GAIN`` of what eqs 1-2 leave with the row's correction at the study's pose,
    and no more than theirs where a reflector tilted to the OCT's envelope narrows the
    spot (``wfit_tilt_rel``, at least ``FIT_MIN_WIDTH_REL``): the fit's bias there is
    interpolated between the calibrated width's and the worse of the scan's 5% neighbours'
    (``wfit_rms_5pct_px``; the bias is V-shaped about its least, linear in the width's
    error). A fit good only at its exact width is not flown: at 91-230 m the LRT's doubles
    or triples 5% off, and a 15 deg tilt narrows the spot by 4-12% there. A row that fits
    between two that do not is not flown either: the fit would serve its range alone."""
    if "wfit_tilt_rel" not in cell:  # a study from before the fit was measured
        return np.zeros(int(ok.sum()))
    v = {k: cell[k].values[ok] for k in ("rms_before_px", "rms_after_px", "noise_px",
                                          "found", "wfit_width_px", "wfit_rms_px",
                                          "wfit_noise_px", "wfit_found",
                                          "wfit_rms_5pct_px", "wfit_tilt_rel")}  # fmt: skip
    moments = np.hypot(np.where(gain, v["rms_after_px"], v["rms_before_px"]), v["noise_px"])
    share = np.clip(np.maximum(v["wfit_tilt_rel"], FIT_MIN_WIDTH_REL) / FIT_WIDTH_STEP, 0, 1)
    off = v["wfit_rms_px"] + share * (v["wfit_rms_5pct_px"] - v["wfit_rms_px"])
    with np.errstate(invalid="ignore"):
        flown = (
            (np.hypot(v["wfit_rms_px"], v["wfit_noise_px"]) <= (1.0 - MIN_GAIN) * moments)
            & (np.hypot(np.maximum(v["wfit_rms_px"], off), v["wfit_noise_px"]) <= moments)
            & (v["wfit_found"] >= FIT_MIN_FOUND * v["found"])
            & (v["wfit_width_px"] <= MAX_FIT_WIDTH_PX)
        )
    alone = flown.copy()
    alone[:-1] &= ~flown[1:]
    alone[1:] &= ~flown[:-1]
    alone[[0, -1]] = False  # an end row serves the ranges beyond it (clamped)
    flown &= ~alone
    return np.where(flown, v["wfit_width_px"], 0.0)


class CentroidBiasResult:
    """``centroid_study``'s result: the Dataset, the corrections and the ILOAD with them.

    Parameters
    ----------
    dataset : xarray.Dataset
        The study (``range_m`` x ``role``, ``centroid_outputs``).
    corrections : dict of str to CentroidCorrection
        ``fit_centroid_correction(dataset)``.
    iload : Iload
        The sensor's ILOAD with the corrections.
    out : Path or None
        The output folder.
    """

    def __init__(self, dataset, corrections, iload, out):
        self.dataset, self.corrections, self.iload, self.out = dataset, corrections, iload, out


def centroid_study(
    out=None,
    *,
    ranges=CENTROID_RANGES_M,
    roles=("srt", "lrt"),
    config=None,
    sensor=None,
    supersample=4,
    draws=32,
    harmonics=2,
    renders=4,
    spot_rel_error=STUDY_SPOT_REL_ERROR,
    seed=1,
    workers=None,
    scheduler=None,
    progress=None,
):
    """Run the centroid-bias sweep on a sensor description and fit the ILOAD's correction.

    Parameters
    ----------
    out : path, optional
        Output folder: ``centroid.nc`` (resumable), ``centroid.png``, ``summary.md``,
        ``iload_centroid.toml`` (the sensor's ILOAD with the correction), ``sensor.toml``.
    ranges : sequence of float
        Ranges, m.
    roles : sequence of str
        Targets measured (each where the ILOAD's range rules search it).
    config : ApproachConfig, optional
        The scene (its cube and plate; default the demo's).
    sensor : SensorDescription, optional
        Default: the shipped one.
    supersample, draws, harmonics, renders : int
        As ``centroid_bias_task``'s.
    spot_rel_error : float
        As ``centroid_bias_task``'s (``STUDY_SPOT_REL_ERROR``).
    seed : int
        Render and noise seed.
    workers, scheduler, progress
        As ``run_sweep``'s.

    Returns
    -------
    CentroidBiasResult
    """
    cfg = config or ApproachConfig()
    sensor = sensor or default_sensor()
    out = None if out is None else Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    sweep = Sweep(
        name="centroid",
        task="avgsim.calibration.centroid_bias:centroid_bias_task",
        coords={"range_m": [float(r) for r in ranges], "role": [str(r) for r in roles]},
        outputs=centroid_outputs(harmonics),
        settings={
            "sensor": sensor.to_dict(),
            "scene": cfg.scene_settings(),
            "supersample": int(supersample),
            "draws": int(draws),
            "harmonics": int(harmonics),
            "renders": int(renders),
            "spot_rel_error": float(spot_rel_error),
        },
        seed=seed,
    )
    ds = run_sweep(
        sweep,
        None if out is None else out / "centroid.nc",
        workers=workers,
        scheduler=scheduler,
        progress=progress,
    )
    corrections = fit_centroid_correction(ds)
    iload = sensor.iload.replace(centroid=corrections)
    result = CentroidBiasResult(ds, corrections, iload, out)
    if out is not None:
        _write(result, sensor, supersample, draws)
    return result


def _write(result, sensor, supersample, draws):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds, out = result.dataset, result.out
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    for role in ds["role"].values:
        c = ds.sel(role=role)
        r = ds["range_m"].values
        a1.semilogx(r, c["rms_before_px"], "o-", ms=3, label=f"{role.upper()} eqs 1-2")
        a1.semilogx(r, c["rms_after_px"], "s--", ms=3, label=f"{role.upper()} corrected")
        a1.semilogx(r, c["wfit_rms_px"], "d:", ms=3, label=f"{role.upper()} fixed-width fit")
        amp = np.hypot(c["x_a1"], c["x_b1"])
        a2.semilogx(r, amp, "o-", ms=3, label=f"{role.upper()} |S-curve| x")
        a2.semilogx(r, c["x_c0"], "^:", ms=3, label=f"{role.upper()} constant x")
        a2.semilogx(r, c["y_c0"], "v:", ms=3, label=f"{role.upper()} constant y")
    a1.set(xlabel="range (m)", ylabel="RMS bias over phases (px)", title="Centroid bias")
    a2.set(xlabel="range (m)", ylabel="px", title="Model terms")
    a1.legend(fontsize="small")
    a2.legend(fontsize="small")
    save_figure(fig, out / "centroid.png", dpi=90)
    plt.close(fig)
    rows = []
    for r in ds["range_m"].values:
        for role in ds["role"].values:
            c = ds.sel(range_m=r, role=role)
            if not np.isfinite(float(c["rms_before_px"])):
                continue
            table = result.corrections.get(str(role))
            flown = table is not None and table.fit_width(float(r)) > 0
            rows.append(
                f"| {r:g} | {role.upper()} | {float(c['n_pixels']):.1f} | "
                f"{float(c['peak_dn']):.0f} / {float(c['threshold_dn']):.0f} | "
                f"{float(c['x_c0']):+.4f} / {float(c['y_c0']):+.4f} | "
                f"{float(np.hypot(c['x_a1'], c['x_b1'])):.4f} | "
                f"{float(c['rms_before_px']):.4f} | {float(c['rms_after_px']):.4f} | "
                f"{float(c['se_px']):.4f} | {float(c['fit_phase_rms_px']):.4f} | "
                f"{float(c['peak_rms_px']):.4f} | {float(c['wfit_width_px']):.3f} / "
                f"{float(c['wfit_rms_px']):.4f} / {float(c['wfit_noise_px']):.4f} | "
                f"{'fit' if flown else 'eqs 1-2'} |"
            )
    lines = [
        "# avgsim distortion centroid",
        "",
        f"Eqs 1-2's centroid bias from renders at {supersample} sub-pixel phases per axis "
        f"({draws} frame-noise draws each), tilt {STUDY_TILT_DEG:g} deg, the OCT's settings at "
        "each range; "
        "against the "
        "reflectors' apparent points. Model: a constant and harmonics of the measured "
        "sub-pixel phase per axis (pipeline.centroid).",
        "",
        sensor.provenance() + " (sensor.toml).",
        "",
        "| range (m) | target | lit pixels | peak / threshold (DN) | constant x / y (px) | "
        "S-curve x (px) | RMS bias (px) | after the model (px) | standard error (px) | "
        "Gaussian fit, phase part (px) | 3-point, phase part (px) | fixed-width fit: "
        "width / RMS bias / noise (px) | flown |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "iload_centroid.toml: the sensor's ILOAD with this correction (`[centroid.srt]`, "
        "`[centroid.lrt]`); Track corrects each target's centroids before eqs 3-5, and "
        "centres its small spots by the fixed-width fit at the rows marked 'fit' "
        "(`fit_width_px`; fit_centroid_correction).",
    ]
    write_text(
        out / "iload_centroid.toml",
        "# avgsim distortion centroid: the centroid bias correction fitted to the renders\n"
        f"# {sensor.provenance()}\n" + result.iload.to_toml(),
    )
    sensor.write(out, ["avgsim distortion centroid: the sensor description of this study"])
    write_text(out / "summary.md", "\n".join(lines) + "\n")
