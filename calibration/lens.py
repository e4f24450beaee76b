"""Lens distortion (``avgsim distortion lens``): a simulated calibration campaign fitted
with mrcal, compared with the true lens, and turned into the flight corrections (eq 4).

1. **Campaign** (``campaign``): a planar dot board (default 14 x 10 dots, 8 cm pitch) at
   ``n_frames`` poses a lab would use: 2.5-5 m away, its centre spread over the field of
   view, tilted up to 30 deg. Each frame is drawn as the imager would see it: the dots'
   true projections through the true lens (mrcal), pixel-integrated Gaussian spots of
   1.2 px, noise; the pipeline's line segments, spots and centroids (eqs 1-2) detect them,
   each matched to its dot by the nearest true projection (as a lab's grid detector
   orders them); dots off the imager or unmatched are outliers.
2. **Fit** (``fit_lens``): mrcal.optimize in two stages (intrinsics core and board poses
   from OpenCV solvePnP seeds, then everything with the distortion), for a lens model
   (OPENCV8 or a splined model): RMS reprojection error; the fitted model's difference
   from the true one over the imager (``mrcal.projection_diff``); the projection
   uncertainty (``mrcal.projection_uncertainty``, 1-sigma worst direction) at a grid.
3. **Flight corrections**: eq 4's radial polynomial fitted to the fitted model
   (``CameraModel.fit_radial_correction``), and Az/El residual maps (eqs 3-5 against the
   true lens's directions) without and with it.
4. **The flown ILOAD** (``iload=``, e.g. a sensor description's): its imager calibration
   (eqs 3-5 with its eq 4 correction) against the true lens, in the sensor frame: the
   Az/El residual and the image offset in pixels over the imager.
"""

import math
from dataclasses import dataclass

import numpy as np

from avgsim.files import save_figure, write_text

__all__ = ["LensResult", "campaign", "fit_lens", "lens_study", "splined_for"]


def board_points(nx=14, ny=10, spacing=0.08):
    """Dot centres in the board frame (ny, nx, 3), metres, z = 0."""
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing)
    return np.stack([x, y, np.zeros_like(x)], -1)


def campaign(camera, *, n_frames=24, nx=14, ny=10, spacing=0.08, noise_dn=1.0, seed=1):
    """Simulated observations: (observations (n, ny, nx, 3) [x, y, weight],
    rt_cam_board_true (n, 6)). Camera frame = mrcal's (x right, y down, z forward)."""
    import mrcal
    from scipy.spatial.transform import Rotation

    from avgsim.pipeline import group_spots, line_segments
    from avgsim.pipeline.synthetic import gaussian_spots

    rng = np.random.default_rng(seed)
    w, h = camera.imagersize
    pts = board_points(nx, ny, spacing)
    centre = pts.reshape(-1, 3).mean(0)
    half_fov = math.atan(0.5 * w / camera.intrinsics[0])
    obs = np.zeros((n_frames, ny, nx, 3))
    rts = np.zeros((n_frames, 6))
    for k in range(n_frames):
        dist = rng.uniform(2.5, 5.0)
        ax, ay = rng.uniform(-0.6, 0.6, 2) * half_fov  # board centre over the field
        target = dist * np.array([math.tan(ax), math.tan(ay), 1.0])
        tilt = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3) * [1, 1, 0.3], degrees=True)
        R = tilt.as_matrix()
        t = target - R @ centre
        p_cam = pts.reshape(-1, 3) @ R.T + t
        q = mrcal.project(np.ascontiguousarray(p_cam), camera.lensmodel, camera.intrinsics)
        inside = (q[:, 0] > 3) & (q[:, 0] < w - 4) & (q[:, 1] > 3) & (q[:, 1] < h - 4)
        img = gaussian_spots((h, w), q[inside, 0], q[inside, 1], sigma=1.2, total=2500.0)
        img = img + rng.normal(0.0, noise_dn, img.shape) + 3.0
        fg = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        bg = np.full_like(fg, 3)
        found = group_spots(line_segments(fg, bg, 12))
        c = np.stack([found["x_centroid"], found["y_centroid"]], -1)
        o = np.zeros((nx * ny, 3))
        o[:, 2] = -1.0  # outlier unless matched
        for i in np.flatnonzero(inside):
            d = np.hypot(*(c - q[i]).T) if len(c) else np.array([np.inf])
            j = int(np.argmin(d))
            if d[j] < 2.0:
                o[i] = (*c[j], 1.0)
        obs[k] = o.reshape(ny, nx, 3)
        rts[k] = np.concatenate([Rotation.from_matrix(R).as_rotvec(), t])
    return obs, rts


def fit_lens(observations, spacing, imagersize, lensmodel, fl_seed):
    """mrcal calibration of one camera from board observations; returns
    (intrinsics, rms_px, optimization_inputs)."""
    import cv2
    import mrcal

    n, ny, nx, _ = observations.shape
    w, h = imagersize
    pts = board_points(nx, ny, spacing).reshape(-1, 3)
    K = np.array([[fl_seed, 0, (w - 1) / 2], [0, fl_seed, (h - 1) / 2], [0, 0, 1.0]])
    rt = np.zeros((n, 6))
    for k in range(n):  # board poses seeded by PnP through a pinhole, as a lab would
        ok = observations[k].reshape(-1, 3)[:, 2] > 0
        _, rvec, tvec = cv2.solvePnP(
            pts[ok], observations[k].reshape(-1, 3)[ok, :2], K, None, flags=cv2.SOLVEPNP_ITERATIVE
        )
        rt[k] = np.concatenate([rvec.ravel(), tvec.ravel()])
    n_params = mrcal.lensmodel_num_params(lensmodel)
    intrinsics = np.zeros((1, n_params))
    intrinsics[0, :4] = (fl_seed, fl_seed, (w - 1) / 2, (h - 1) / 2)
    inputs = dict(
        intrinsics=intrinsics,
        rt_ref_frame=np.ascontiguousarray(rt),
        observations_board=np.ascontiguousarray(observations),
        indices_frame_camintrinsics_camextrinsics=np.ascontiguousarray(
            np.stack([np.arange(n), np.zeros(n), -np.ones(n)], -1).astype(np.int32)
        ),
        lensmodel=lensmodel,
        imagersizes=np.array([[w, h]], np.int32),
        calibration_object_spacing=float(spacing),
        rt_cam_ref=np.zeros((0, 6)),
        points=None,
        observations_point=None,
        indices_point_camintrinsics_camextrinsics=None,
        calobject_warp=None,
        do_apply_outlier_rejection=False,
        do_optimize_calobject_warp=False,
        do_optimize_intrinsics_core=True,
        do_optimize_extrinsics=False,
        do_optimize_frames=True,
        do_apply_regularization=True,
        verbose=False,
    )
    first = inputs | {"do_optimize_intrinsics_distortions": False}  # core and poses
    mrcal.optimize(**first)
    inputs["do_optimize_intrinsics_distortions"] = True
    stats = mrcal.optimize(**inputs)  # everything
    return inputs["intrinsics"][0].copy(), float(stats["rms_reproj_error__pixels"]), inputs


SPLINED = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=12_Ny=12_fov_x_deg=18"


def splined_for(camera):
    """The splined model of ``SPLINED``'s order and knots over ``camera``'s horizontal
    field of view plus 2 deg (the knots must reach the imager's edges: 18 deg for the
    default 16 deg camera)."""
    w = camera.imagersize[0]
    cx = float(camera.intrinsics[2])
    half = max(cx + 0.5, w - 0.5 - cx)  # the farther edge from the centre, pixels
    fov = 2.0 * math.degrees(math.atan(half / camera.fl))
    return SPLINED.replace("fov_x_deg=18", f"fov_x_deg={math.ceil(fov - 0.01) + 2}")


@dataclass
class LensFit:
    """One lens model fitted to the campaign."""

    lensmodel: str
    rms_px: float
    diff_median_px: float  # fitted vs true projection over the imager (projection_diff)
    diff_max_px: float
    uncertainty_median_px: float  # projection_uncertainty, worst direction, 1 sigma
    alignment_urad: float  # the fitted camera frame's rotation from the true one
    R10: np.ndarray
    fitted: object  # mrcal.cameramodel


@dataclass
class LensResult:
    fits: dict  # lensmodel -> LensFit
    radial: tuple  # eq 4's (k1, k2, k3) fitted to the OPENCV8 calibration
    azel_before_urad: np.ndarray  # (33, 33) residual magnitude without eq 4's correction
    azel_after_urad: np.ndarray  # with it
    #: the flown ILOAD's imager calibration (eqs 3-5 with its eq 4 correction) against the
    #: true lens in the sensor frame: Az/El residual (urad) and image offset (px), (33, 33)
    azel_iload_urad: np.ndarray | None = None
    xy_iload_px: np.ndarray | None = None
    iload_name: str = ""


def _fit_one(obs, true, lensmodel):
    import mrcal
    from scipy.spatial.transform import Rotation

    w, h = true.imagersize
    _, rms, inputs = fit_lens(obs, 0.08, true.imagersize, lensmodel, true.intrinsics[0])
    m_fit = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
    m_true = mrcal.cameramodel(intrinsics=(true.lensmodel, true.intrinsics), imagersize=(w, h))
    difflen, _, _, Rt10 = mrcal.projection_diff(
        (m_fit, m_true), gridn_width=32, use_uncertainties=False
    )
    # A board fixes the lens, not where the camera frame points: the fit may come out turned
    # by a small rotation (absorbed by the board poses) that projection_diff finds and
    # removes; the boresight's alignment to the sensor frame is a calibration of its own.
    R10 = Rt10[:3, :]
    gx, gy = np.meshgrid(np.linspace(20, w - 21, 12), np.linspace(20, h - 21, 12))
    q = np.stack([gx, gy], -1).reshape(-1, 2)
    v = mrcal.unproject(np.ascontiguousarray(q), *m_fit.intrinsics(), normalize=True)
    unc = mrcal.projection_uncertainty(v * 4.0, model=m_fit, what="worstdirection-stdev")
    return LensFit(
        lensmodel,
        rms,
        float(np.median(difflen)),
        float(np.max(difflen)),
        float(np.median(unc)),
        1e6 * float(np.linalg.norm(Rotation.from_matrix(R10).as_rotvec())),
        R10,
        m_fit,
    )


def lens_study(
    camera=None,
    *,
    iload=None,
    lensmodels=("LENSMODEL_OPENCV8", SPLINED),
    n_frames=24,
    seed=1,
    out=None,
    notes=(),
):
    """Campaign, fits (the first model must be OPENCV8: the flight correction comes from
    it), comparison with the true ``camera`` (default: CameraModel.default()), flight
    corrections, and with ``iload`` the residuals of its imager calibration against the
    true lens; with ``out``, ``lens.png``, ``fitted-*.cameramodel`` and ``summary.md``
    (``notes``: lines added to it)."""
    import mrcal

    from avgsim.optics.camera import CameraModel
    from avgsim.pipeline.azel import (
        ImagerCalibration,
        RadialCorrection,
        azel_from_v_sensor,
        azel_to_xy,
        xy_to_azel,
    )

    if lensmodels[0] != "LENSMODEL_OPENCV8":
        raise ValueError(f"lens_study(): lensmodels {lensmodels}; the first must be OPENCV8")
    true = camera or CameraModel.default()
    # SPLINED stands for the splined model over this camera's field of view
    lensmodels = tuple(splined_for(true) if m == SPLINED else m for m in lensmodels)
    w, h = true.imagersize
    obs, _ = campaign(true, n_frames=n_frames, seed=seed)
    fits = {m: _fit_one(obs, true, m) for m in lensmodels}
    base = fits["LENSMODEL_OPENCV8"]
    intr = base.fitted.intrinsics()[1]
    fitted = CameraModel(
        "LENSMODEL_OPENCV8", intr, imagersize=(w, h), R_camera_sensor=true.R_camera_sensor
    )
    (k1, k2, k3), _ = fitted.fit_radial_correction()
    # Az/El residual maps: eqs 3-5 against the true lens's direction for each pixel, in the
    # fitted camera's frame
    mx, my = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 33))
    qm = np.stack([mx, my], -1)
    v_true_cam = mrcal.unproject(np.ascontiguousarray(qm), true.lensmodel, true.intrinsics)
    az_t, el_t = azel_from_v_sensor((v_true_cam @ base.R10) @ true.R_camera_sensor)
    fl, cx, cy = fitted.fl, fitted.intrinsics[2], fitted.intrinsics[3]
    maps = []
    for corr in (None, RadialCorrection(k1, k2, k3, scale=fl)):
        kw = {} if corr is None else {"correction": corr}
        az, el = xy_to_azel(qm[..., 0], qm[..., 1], ImagerCalibration(fl=fl, x0=cx, y0=cy, **kw))
        maps.append(1e6 * np.hypot(az - az_t, el - el_t))
    result = LensResult(fits, (k1, k2, k3), maps[0], maps[1])
    if iload is not None:
        # the ILOAD flies eqs 3-5 in the sensor frame: compare with the true lens there
        v_sensor = v_true_cam @ true.R_camera_sensor
        az_t, el_t = azel_from_v_sensor(v_sensor)
        az, el = xy_to_azel(qm[..., 0], qm[..., 1], iload.imager)
        result.azel_iload_urad = 1e6 * np.hypot(az - az_t, el - el_t)
        x, y = azel_to_xy(az_t, el_t, iload.imager)
        result.xy_iload_px = np.hypot(x - qm[..., 0], y - qm[..., 1])
        result.iload_name = iload.name
    if out is not None:
        _write(result, out, true, notes)
    return result


def _write(result, out, true, notes=()):
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    maps = [
        (result.azel_before_urad, "eqs 3-5, no correction"),
        (result.azel_after_urad, "with eq 4 fitted to the calibration"),
    ]
    if result.azel_iload_urad is not None:
        maps.append((result.azel_iload_urad, "the flown ILOAD's calibration"))
    fig, axes = plt.subplots(1, len(maps), figsize=(5 * len(maps), 4.2), layout="constrained")
    vmax = max(float(np.max(img)) for img, _ in maps)
    for ax, (img, title) in zip(axes, maps, strict=True):
        im = ax.imshow(img, origin="upper", cmap="viridis", vmin=0, vmax=max(vmax, 1e-3))
        ax.set_title(f"Az/El residual (urad): {title}", fontsize="small")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes, shrink=0.8)
    save_figure(fig, out / "lens.png", dpi=90)
    plt.close(fig)
    lines = [
        "# avgsim distortion lens",
        "",
        f"True lens {true.lensmodel} {true.intrinsics[4:]}.",
        "",
    ]
    lines += [
        "| fitted model | RMS reprojection (px) | vs true, median (px) | max (px) | "
        "uncertainty, median (px) | frame rotation (urad) |",
        "|---|---|---|---|---|---|",
    ]
    for k, (name, f) in enumerate(result.fits.items()):
        f.fitted.write(str(out / f"fitted-{k}.cameramodel"))
        lines.append(
            f"| {name} | {f.rms_px:.3f} | {f.diff_median_px:.4f} | {f.diff_max_px:.4f} | "
            f"{f.uncertainty_median_px:.4f} | {f.alignment_urad:.0f} |"
        )
    k1, k2, k3 = result.radial
    lines += [
        "",
        f"Eq 4 radial correction fitted to the OPENCV8 calibration: k1 {k1:.5g}, k2 {k2:.5g}, "
        f"k3 {k3:.5g}. Az/El residual against the true lens (in the fitted camera frame): "
        f"max {result.azel_before_urad.max():.1f} urad without it, "
        f"{result.azel_after_urad.max():.2f} urad with it "
        f"(median {np.median(result.azel_after_urad):.2f} urad).",
    ]
    if result.azel_iload_urad is not None:
        a, p = result.azel_iload_urad, result.xy_iload_px
        lines += [
            "",
            f"The flown ILOAD ({result.iload_name!r}): its imager calibration (eqs 3-5 with its "
            f"eq 4 correction) against the true lens, sensor frame, over the imager: Az/El "
            f"residual median {np.median(a):.2f} urad, max {a.max():.2f} urad; image offset "
            f"median {np.median(p):.3f} px, max {p.max():.3f} px.",
        ]
    lines += ["", *notes] if notes else []
    write_text(out / "summary.md", "\n".join(lines) + "\n")
