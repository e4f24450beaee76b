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
5. **The fitted ILOAD** (``lens_iload``): an ILOAD whose imager calibration is the fit's
   (FL, centre, eq 4), against the true lens in the sensor frame once the boresight is
   aligned (a board does not measure it), and as the board leaves it.

``board="rendered"`` runs the campaign on frames rendered by Mitsuba
(``calibration.lens_board``: emissive discs through the lens, its pupil and focus) instead
of drawn spots, and measures the feature bias that real dots carry (detected centroid
minus the true projection of the dot centre) next to the drawn spots' on the same poses.
"""

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from avgsim.calibration import lens_board
from avgsim.calibration.lens_board import (
    BOARD_DISC_RADIUS_M,
    BOARD_FRAMES,
    BOARD_NX,
    BOARD_NY,
    BOARD_SPACING_M,
    BOARD_SPP,
    board_points,
)
from avgsim.files import save_figure, write_text
from avgsim.optics.camera import EQ345_CAMERA_FROM_SENSOR, CameraModel
from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline.azel import (
    ImagerCalibration,
    RadialCorrection,
    azel_from_v_sensor,
    azel_to_xy,
    xy_to_azel,
)
from avgsim.pipeline.iload import Iload, default_iload
from avgsim.pipeline.synthetic import gaussian_spots
from avgsim.validation import check_integer

__all__ = ["LensResult", "campaign", "fit_lens", "lens_iload", "lens_study", "splined_for"]

#: The campaigns ``lens_study(board=...)`` runs.
BOARDS = ("drawn", "rendered")


def campaign(
    camera,
    *,
    n_frames=BOARD_FRAMES,
    nx=BOARD_NX,
    ny=BOARD_NY,
    spacing=BOARD_SPACING_M,
    noise_dn=1.0,
    seed=1,
    poses=None,
):
    """Simulated observations: (observations (n, ny, nx, 3) [x, y, weight],
    rt_cam_board_true (n, 6)). Camera frame = mrcal's (x right, y down, z forward).
    ``poses``: (n, 6) mrcal rt_cam_board to draw the board at instead of drawing poses
    (``n_frames`` is then ``len(poses)``; the noise still comes from ``seed``)."""
    import mrcal

    rng = np.random.default_rng(seed)
    w, h = camera.imagersize
    pts = board_points(nx, ny, spacing)
    centre = pts.reshape(-1, 3).mean(0)
    half_fov = math.atan(0.5 * w / camera.intrinsics[0])
    if poses is not None:
        poses = np.asarray(poses, float)
        if poses.ndim != 2 or poses.shape[1] != 6:
            raise ValueError(
                f"campaign(): poses has shape {poses.shape}; expected (n, 6) rt_cam_board"
            )
        n_frames = len(poses)
    obs = np.zeros((n_frames, ny, nx, 3))
    rts = np.zeros((n_frames, 6))
    for k in range(n_frames):
        if poses is not None:
            R = Rotation.from_rotvec(poses[k, :3]).as_matrix()
            t = poses[k, 3:]
        else:
            dist = rng.uniform(2.5, 5.0)
            ax, ay = rng.uniform(-0.6, 0.6, 2) * half_fov  # board centre over the field
            target = dist * np.array([math.tan(ax), math.tan(ay), 1.0])
            euler = rng.uniform(-30, 30, 3) * [1, 1, 0.3]
            R = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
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
    #: which campaign: "drawn" (Gaussian spots at the true projections) or "rendered"
    board: str = "drawn"
    #: what the campaign drew or rendered (dots, pitch, disc radius, focus, spp, ...)
    board_settings: dict = field(default_factory=dict)
    #: lens_board.FeatureBias of this campaign's features, and (board "rendered") of the
    #: drawn spots on the same poses and board (noise and the pixel-phase bias of a small
    #: spot cut by the threshold; no perspective)
    feature_bias: object = None
    feature_bias_drawn: object = None
    #: lens_iload of the fit: the board's frame taken as the sensor frame, and the same
    #: with the boresight aligned (the fit's R10, which a separate alignment measures)
    iload_fitted: object = None
    iload_fitted_aligned: object = None
    #: their imager calibrations against the true lens in the sensor frame, (33, 33):
    #: aligned, Az/El residual (urad) and image offset (px); as the board leaves it (urad)
    azel_fitted_iload_urad: np.ndarray | None = None
    xy_fitted_iload_px: np.ndarray | None = None
    azel_fitted_iload_unaligned_urad: np.ndarray | None = None
    timings_s: dict = field(default_factory=dict)  # "campaign", "fits", "total"


#: The draw ``_fit_one`` gives ``mrcal.projection_diff``'s rotation fit to start from.
PROJECTION_DIFF_SEED = 0


def _fit_one(obs, true, lensmodel, *, spacing=BOARD_SPACING_M):
    import mrcal

    w, h = true.imagersize
    _, rms, inputs = fit_lens(obs, spacing, true.imagersize, lensmodel, true.intrinsics[0])
    m_fit = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
    m_true = mrcal.cameramodel(intrinsics=(true.lensmodel, true.intrinsics), imagersize=(w, h))
    # mrcal.projection_diff starts its fit of the implied rotation at a draw of numpy's
    # global generator (np.random.random), and where that fit stops moves the figures by
    # several percent from run to run: a fixed draw, the caller's generator left as it was
    state = np.random.get_state()  # noqa: NPY002 (the generator mrcal draws from)
    try:
        np.random.seed(PROJECTION_DIFF_SEED)  # noqa: NPY002
        difflen, _, _, Rt10 = mrcal.projection_diff(
            (m_fit, m_true), gridn_width=32, use_uncertainties=False
        )
    finally:
        np.random.set_state(state)  # noqa: NPY002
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


def lens_iload(iload, result, *, R_camera_fit=None, name=None):
    """``iload`` with its imager calibration (eqs 3-5) replaced by the lens fit's.

    FL is the OPENCV8 fit's fx, eq 4 its radial correction (``result.radial``,
    ``RadialCorrection(k1, k2, k3, scale=FL)``), the frame size its imager's. The centre
    and roll (X_0, Y_0, theta) carry the boresight, which a board does not measure: the
    fit's camera frame is only known up to a small rotation that the board poses absorb
    (``LensFit.R10``, found by ``mrcal.projection_diff`` against the true lens).

    - ``R_camera_fit`` None: the board's frame is taken as the sensor frame, as a lab
      board alone leaves it: (X_0, Y_0) is the fit's optical centre, theta 0. The
      boresight is then off by the fit's frame rotation (``LensFit.alignment_urad``).
    - ``R_camera_fit`` given (a boresight alignment measured otherwise; in a simulation
      the fit's R10): X_0, Y_0 and theta are fitted (least squares over the imager, FL and
      eq 4 held) so that eqs 3-5 give the fitted lens's directions rotated by it, i.e. the
      alignment is folded into eq 3's offset and roll, the only boresight terms the
      ILOAD has. Eq 4 stays centred on (X_0, Y_0), as eqs 3-4 put it.

    Parameters
    ----------
    iload : avgsim.pipeline.iload.Iload
        The ILOAD to start from (targets, OCT, parameters are kept).
    result : LensResult
        ``lens_study``'s result (its OPENCV8 fit).
    R_camera_fit : (3, 3) array_like, optional
        Rotation from the fitted camera frame to the sensor's camera frame (camera axes
        of eqs 3-5: ``EQ345_CAMERA_FROM_SENSOR``), p_camera = R p_fit.
    name : str, optional
        The new ILOAD's name (default: the old one's, with what changed).

    Returns
    -------
    avgsim.pipeline.iload.Iload
    """
    import mrcal

    func = "lens_iload"
    if not isinstance(iload, Iload):
        raise TypeError(f"{func}(): iload is {type(iload).__name__}; expected an Iload")
    fit = getattr(result, "fits", {}).get("LENSMODEL_OPENCV8")
    if fit is None:
        raise ValueError(
            f"{func}(): result has no LENSMODEL_OPENCV8 fit; expected lens_study()'s result "
            f"(eq 4 comes from the OPENCV8 fit)"
        )
    lensmodel, intr = fit.fitted.intrinsics()
    w, h = (int(v) for v in fit.fitted.imagersize())
    fl, cx, cy = float(intr[0]), float(intr[2]), float(intr[3])
    k1, k2, k3 = result.radial
    cal = ImagerCalibration(fl=fl, x0=cx, y0=cy, correction=RadialCorrection(k1, k2, k3, scale=fl))
    what = "imager calibration from the lens fit"
    if R_camera_fit is not None:
        R = np.asarray(R_camera_fit, float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
            raise ValueError(
                f"{func}(): R_camera_fit has shape {R.shape} or is not a rotation; expected "
                f"a (3, 3) orthogonal matrix (LensFit.R10)"
            )
        gx, gy = np.meshgrid(np.linspace(0, w - 1, 17), np.linspace(0, h - 1, 17))
        q = np.stack([gx, gy], -1).reshape(-1, 2)
        v_fit = mrcal.unproject(np.ascontiguousarray(q), lensmodel, intr, normalize=True)
        az_t, el_t = azel_from_v_sensor((v_fit @ R.T) @ EQ345_CAMERA_FROM_SENSOR)

        def residual(p):
            c = replace(cal, x0=p[0], y0=p[1], theta=p[2])
            az, el = xy_to_azel(q[:, 0], q[:, 1], c)
            return fl * np.concatenate([az - az_t, el - el_t])  # ~ pixels

        x0, y0, theta = least_squares(residual, [cx, cy, 0.0], x_scale=[1, 1, 1e-3]).x
        cal = replace(cal, x0=float(x0), y0=float(y0), theta=float(theta))
        what += ", boresight aligned"
    return iload.replace(name=name or f"{iload.name}, {what}", imager=cal, rows=h, cols=w)


def _iload_residual(imager, v_sensor, q):
    """Eqs 3-5 of ``imager`` against true sensor directions ``v_sensor`` at pixels ``q``:
    Az/El residual magnitude (urad) and image offset (px)."""

    az_t, el_t = azel_from_v_sensor(v_sensor)
    az, el = xy_to_azel(q[..., 0], q[..., 1], imager)
    x, y = azel_to_xy(az_t, el_t, imager)
    return 1e6 * np.hypot(az - az_t, el - el_t), np.hypot(x - q[..., 0], y - q[..., 1])


def lens_study(
    camera=None,
    *,
    iload=None,
    lensmodels=("LENSMODEL_OPENCV8", SPLINED),
    n_frames=BOARD_FRAMES,
    seed=1,
    out=None,
    notes=(),
    board="drawn",
    nx=BOARD_NX,
    ny=BOARD_NY,
    spacing=BOARD_SPACING_M,
    disc_radius=BOARD_DISC_RADIUS_M,
    focus_m=None,
    spp=BOARD_SPP,
):
    """Campaign, fits, comparison with the true lens, flight corrections, fitted ILOAD.

    Parameters
    ----------
    camera : CameraModel, optional
        The true lens; default ``CameraModel.default()``.
    iload : Iload, optional
        The flown ILOAD: its imager calibration is compared with the true lens, and the
        fitted ILOADs (``lens_iload``) start from it (default: the shipped one).
    lensmodels : tuple of str
        mrcal models to fit; the first must be OPENCV8 (eq 4 comes from it); ``SPLINED``
        stands for ``splined_for(camera)``.
    n_frames : int
        Board poses.
    seed : int
        Every random draw of the campaign derives from it.
    out : path, optional
        Folder for ``lens.png``, ``fitted-*.cameramodel`` and ``summary.md``.
    notes : sequence of str
        Lines added to the summary.
    board : {"drawn", "rendered"}
        The campaign: ``campaign`` (Gaussian spots at the dots' true projections) or
        ``lens_board.rendered_campaign`` (discs rendered through the lens, its pupil and
        focus); with "rendered" the drawn campaign also runs on the same poses and board,
        for its feature bias.
    nx, ny, spacing : int, int, float
        The board's dots per row and column, and its pitch, metres.
    disc_radius : float
        Rendered discs' radius, metres (< spacing / 2).
    focus_m : float, optional
        Rendered: the focus distance, metres; None: the camera's own (as flown).
    spp : int
        Rendered: rays per pixel.

    Returns
    -------
    LensResult
    """
    import mrcal

    t_start = time.perf_counter()
    if lensmodels[0] != "LENSMODEL_OPENCV8":
        raise ValueError(f"lens_study(): lensmodels {lensmodels}; the first must be OPENCV8")
    if board not in BOARDS:
        raise ValueError(f"lens_study(): board is {board!r}; expected one of {BOARDS}")
    n_frames = check_integer("lens_study", "n_frames", n_frames, low=1)
    true = camera or CameraModel.default()
    # SPLINED stands for the splined model over this camera's field of view
    lensmodels = tuple(splined_for(true) if m == SPLINED else m for m in lensmodels)
    w, h = true.imagersize
    board_kw = dict(nx=nx, ny=ny, spacing=spacing)
    drawn = {"spot_sigma_px": 1.2, "spot_total_dn": 2500.0, "noise_dn": 1.0}
    if board == "rendered":
        focus = true.focus_distance if focus_m is None else float(focus_m)
        obs, rts = lens_board.rendered_campaign(
            true,
            n_frames=n_frames,
            radius=disc_radius,
            focus_m=focus_m,
            spp=spp,
            seed=seed,
            **board_kw,
        )
        t_campaign = time.perf_counter() - t_start
        bias = lens_board.feature_bias(obs, rts, true, spacing=spacing, radius=disc_radius)
        obs_drawn, _ = campaign(true, poses=rts, seed=seed, **board_kw)
        bias_drawn = lens_board.feature_bias(obs_drawn, rts, true, spacing=spacing)
        R = Rotation.from_rotvec(rts[:, :3]).as_matrix()
        pts = board_points(nx, ny, spacing).reshape(-1, 3)
        z = (np.einsum("fij,kj->fki", R, pts) + rts[:, None, 3:])[..., 2]  # dot depths
        focused = replace(true, focus_distance=focus)
        blur = [2 * lens_board.blur_radius_px(focused, d) for d in (z.min(), z.max())]
        settings = {
            "disc_radius_m": float(disc_radius),
            "focus_m": focus,
            "focus_as_flown": focus_m is None or focus == true.focus_distance,
            "f_number": true.f_number,
            "pupil_mm": 1e3 * true.pupil_diameter,
            "blur_diameter_px": tuple(float(b) for b in blur),
            "spp": int(spp),
        }
    else:
        obs, rts = campaign(true, n_frames=n_frames, seed=seed, **board_kw)
        t_campaign = time.perf_counter() - t_start
        bias = lens_board.feature_bias(obs, rts, true, spacing=spacing)
        bias_drawn, settings = None, dict(drawn)
    settings = {"dots": (int(nx), int(ny)), "spacing_m": float(spacing), **settings}
    t_fits = time.perf_counter()
    fits = {m: _fit_one(obs, true, m, spacing=spacing) for m in lensmodels}
    t_fits = time.perf_counter() - t_fits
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
    result = LensResult(
        fits,
        (k1, k2, k3),
        maps[0],
        maps[1],
        board=board,
        board_settings=settings,
        feature_bias=bias,
        feature_bias_drawn=bias_drawn,
    )
    # the ILOAD flies eqs 3-5 in the sensor frame: compare with the true lens there
    v_sensor = v_true_cam @ true.R_camera_sensor
    if iload is not None:
        result.azel_iload_urad, result.xy_iload_px = _iload_residual(iload.imager, v_sensor, qm)
        result.iload_name = iload.name
    start = iload if iload is not None else default_iload()
    result.iload_fitted = lens_iload(start, result)
    result.iload_fitted_aligned = lens_iload(start, result, R_camera_fit=base.R10)
    result.azel_fitted_iload_urad, result.xy_fitted_iload_px = _iload_residual(
        result.iload_fitted_aligned.imager, v_sensor, qm
    )
    result.azel_fitted_iload_unaligned_urad, _ = _iload_residual(
        result.iload_fitted.imager, v_sensor, qm
    )
    result.timings_s = {
        "campaign": t_campaign,
        "fits": t_fits,
        "total": time.perf_counter() - t_start,
    }
    if out is not None:
        _write(result, out, true, notes)
    return result


def _write(result, out, true, notes=()):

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
    if result.azel_fitted_iload_urad is not None:
        maps.append((result.azel_fitted_iload_urad, "the fitted ILOAD, boresight aligned"))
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
        _board_line(result),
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
    lines += _fitted_iload_lines(result)
    lines += _feature_bias_lines(result)
    t = result.timings_s
    if t:
        lines += [
            "",
            f"Run time: campaign {t['campaign']:.1f} s, fits {t['fits']:.1f} s, "
            f"total {t['total']:.1f} s.",
        ]
    if result.iload_fitted_aligned is not None:
        lines += [
            "",
            "The fitted imager calibration as ILOADs: iload_lens.toml (the boresight aligned: "
            "the fit's frame rotation folded into X_0, Y_0 and theta, standing for an alignment "
            "measured apart from the board) and iload_lens_board_frame.toml (the board's frame "
            "taken as the sensor's).",
        ]
        head = f"# avgsim distortion lens ({result.board} board): the fitted imager calibration"
        write_text(
            out / "iload_lens.toml",
            f"{head}, the boresight aligned\n" + result.iload_fitted_aligned.to_toml(),
        )
        write_text(
            out / "iload_lens_board_frame.toml",
            f"{head}, the board's frame as the sensor's\n" + result.iload_fitted.to_toml(),
        )
    lines += ["", *notes] if notes else []
    write_text(out / "summary.md", "\n".join(lines) + "\n")


def _board_line(result):
    s = result.board_settings
    nx, ny = s.get("dots", (BOARD_NX, BOARD_NY))
    pitch = 1e3 * s.get("spacing_m", BOARD_SPACING_M)
    if result.board != "rendered":
        return (
            f"Board: drawn, {nx} x {ny} dots at {pitch:g} mm: each dot a pixel-integrated "
            f"Gaussian spot (sigma {s.get('spot_sigma_px', 1.2):g} px, "
            f"{s.get('spot_total_dn', 2500):g} DN, {s.get('noise_dn', 1):g} DN of noise) at "
            "its true projection."
        )
    focus = "as flown" if s["focus_as_flown"] else "refocused for the board"
    b0, b1 = s["blur_diameter_px"]
    return (
        f"Board: rendered (Mitsuba), {nx} x {ny} emissive discs of "
        f"{1e3 * s['disc_radius_m']:g} mm radius at {pitch:g} mm, through the lens with its "
        f"thin-lens pupil (f/{s['f_number']:g}, {s['pupil_mm']:.1f} mm), focused at "
        f"{s['focus_m']:g} m ({focus}; blur circle {b0:.1f} px across at the nearest dot, "
        f"{b1:.1f} px at the farthest), {s['spp']} rays per pixel; the imager model's "
        "electrons, noise and 8-bit frames, the board's light on and off."
    )


def _fitted_iload_lines(result):
    if result.azel_fitted_iload_urad is None:
        return []
    il, ila = result.iload_fitted, result.iload_fitted_aligned
    c, ca = il.imager, ila.imager
    a, p = result.azel_fitted_iload_urad, result.xy_fitted_iload_px
    u = result.azel_fitted_iload_unaligned_urad
    k = c.correction
    return [
        "",
        f"The fitted ILOAD (`lens_iload`): FL {c.fl:.2f} px, eq 4 k1 {k.k1:.5g}, k2 "
        f"{k.k2:.5g}, k3 {k.k3:.5g}. The board's frame as the sensor frame (X_0 {c.x0:.3f}, "
        f"Y_0 {c.y0:.3f} px, theta 0): Az/El residual against the true lens median "
        f"{np.median(u):.1f} urad, max {u.max():.1f} urad, the boresight the board does not "
        f"measure. Boresight aligned (the fit's frame rotation folded into X_0 {ca.x0:.3f}, "
        f"Y_0 {ca.y0:.3f} px, theta {1e6 * ca.theta:.1f} urad): median {np.median(a):.2f} "
        f"urad, max {a.max():.2f} urad ({a.max() * c.fl / 1e6:.3f} px); image offset median "
        f"{np.median(p):.3f} px, max {p.max():.3f} px.",
    ]


def _num(v, digits):
    return "-" if not np.isfinite(v) else f"{v:.{digits}f}"


def _feature_bias_lines(result):
    fb, fd = result.feature_bias, result.feature_bias_drawn
    if fb is None:
        return []
    cols = [(result.board, fb)] + ([("drawn, same poses", fd)] if fd is not None else [])
    lines = [
        "",
        "Feature bias: detected centroid minus the true projection of the dot centre "
        "(|.|, px, matched dots); the perspective prediction is the area centroid of the "
        "disc's image (`lens_board.disc_image_centroid`), 0 for drawn spots.",
        "",
        "| board | dots | median | RMS | max | perspective prediction, median | "
        "slope on it | RMS after it |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, f in cols:
        lines.append(
            f"| {name} | {f.n} | {f.median_px:.4f} | {f.rms_px:.4f} | {f.max_px:.4f} | "
            f"{f.perspective_median_px:.4f} | {_num(f.perspective_slope, 3)} | "
            f"{_num(f.residual_rms_px, 4)} |"
        )
    for title, key in (
        ("incidence (deg)", "by_incidence"),
        ("distance from the centre (px)", "by_field"),
    ):
        rows = [getattr(f, key) for _, f in cols]
        head = " | ".join(
            f"{lo:g}-{hi:g}" if np.isfinite(hi) else f"over {lo:g}" for lo, hi, _, _ in rows[0]
        )
        lines += ["", f"| median bias (px) by {title} | {head} |"]
        lines.append("|---" * (len(rows[0]) + 1) + "|")
        for (name, _), r in zip(cols, rows, strict=True):
            cells = " | ".join(f"{_num(m, 4)} ({n})" for *_, n, m in r)
            lines.append(f"| {name} | {cells} |")
    return lines
