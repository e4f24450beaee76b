"""Lens calibration on rendered boards: the dot-board campaign of ``calibration.lens`` with
every frame rendered by Mitsuba through the camera model (docs/distortion.md).

The drawn campaign (``lens.campaign``) puts a Gaussian spot at each dot's true projection,
so its centroids carry no perspective (only noise and the pixel-phase bias of a small spot
cut by the threshold). A real dot is a disc: its image is the
perspective projection of a circle (whose area centroid is not the projection of the
circle's centre), blurred by the thin lens when the board is out of focus, weighted by the
pixels' solid angles and cut by the pipeline's threshold. ``rendered_campaign`` renders
those effects and returns observations in ``lens.campaign``'s format, so that
``lens.fit_lens`` fits them unchanged; ``feature_bias`` measures what they do to the
features (detected centroid minus the true projection of the dot centre).

The board (``dot_board_mesh``) is a backlit dot board: one emissive disc per dot, a
Lambertian area emitter facing the camera (the board frame's -z: mrcal's board convention,
the camera looks along +z at it). The black, non-emissive board around the discs adds
nothing to an emission-only render (a ray that misses every disc returns zero radiance),
so only the discs are traced. The scene's world frame is the board frame moved to the
board's centre (Mitsuba offsets spawned rays by about 1e-4 (1 + |p|)); the camera is
placed at the inverse of each board pose. Only pixels near the dots' predicted images are
traced.

Frames: board frame (x, y in the board plane, z = 0 on it), camera frame = mrcal's (x
right, y down, z forward), pixel centres as in docs/conventions.md.
"""

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from avgsim.optics.imager import ImagerModel
from avgsim.pipeline import group_spots, line_segments
from avgsim.render.build import scene_from_specs
from avgsim.render.trace import render_pixels
from avgsim.scenes.cornercube import MeshSpec
from avgsim.validation import check_finite, check_integer

__all__ = [
    "FeatureBias",
    "blur_radius_px",
    "board_points",
    "board_poses",
    "board_scene",
    "disc_image_centroid",
    "dot_board_mesh",
    "feature_bias",
    "render_board",
    "rendered_campaign",
]

#: The calibration board (the defaults of every function here and of ``lens.lens_study``):
#: dots per row and column, their pitch and radius (metres), the board poses of a campaign,
#: and the samples per pixel of a rendered frame.
BOARD_NX, BOARD_NY = 14, 10
BOARD_SPACING_M = 0.08
BOARD_DISC_RADIUS_M = 0.015
BOARD_FRAMES = 24
BOARD_SPP = 64

#: Pixels of margin around each dot's predicted image (blur included) that are traced.
ROI_MARGIN_PX = 2.5
#: Largest distance from a dot's true projection at which a spot is matched to it, pixels.
MATCH_PX = 3.0
#: Pixels of a dot's traced disc that must lie inside the imager for it to be observed.
EDGE_PX = 1.0


def board_points(nx=BOARD_NX, ny=BOARD_NY, spacing=BOARD_SPACING_M):
    """Dot centres in the board frame (ny, nx, 3), metres, z = 0."""
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing)
    return np.stack([x, y, np.zeros_like(x)], -1)


def _check_board(func, nx, ny, spacing, radius):
    nx = check_integer(func, "nx", nx, low=1)
    ny = check_integer(func, "ny", ny, low=1)
    spacing = float(check_finite(func, "spacing", spacing, positive=True))
    radius = float(check_finite(func, "radius", radius, positive=True))
    if radius >= 0.5 * spacing:
        raise ValueError(
            f"{func}(): disc radius {radius:g} m is not below half the pitch "
            f"({0.5 * spacing:g} m of {spacing:g} m); neighbouring discs would touch: expected "
            f"radius < spacing / 2 (a lab board has e.g. 15-20 mm discs at 80 mm)"
        )
    return nx, ny, spacing, radius


def dot_board_mesh(
    nx=BOARD_NX,
    ny=BOARD_NY,
    spacing=BOARD_SPACING_M,
    radius=BOARD_DISC_RADIUS_M,
    *,
    segments=256,
    radiance=1.0,
):
    """The backlit dot board as one emissive MeshSpec, in the scene's world frame.

    Parameters
    ----------
    nx, ny : int
        Dots per row and per column.
    spacing : float
        Pitch, metres.
    radius : float
        Disc radius, metres (< spacing / 2).
    segments : int
        Sides of each disc's polygon; its vertices sit on a circle slightly larger than
        ``radius`` so that the polygon has the disc's area (its centroid is the centre).
    radiance : float
        Emitted radiance, W m^-2 sr^-1 (Lambertian, toward the board frame's -z).

    Returns
    -------
    avgsim.scenes.cornercube.MeshSpec
        World frame = board frame (``board_points``) minus the board's centre (the
        mean of the dot centres): p_world = p_board - centre.
    """

    nx, ny, spacing, radius = _check_board("dot_board_mesh", nx, ny, spacing, radius)
    segments = check_integer("dot_board_mesh", "segments", segments, low=8)
    pts = board_points(nx, ny, spacing).reshape(-1, 3)
    centres = pts - pts.mean(0)
    step = 2.0 * math.pi / segments
    r_poly = radius * math.sqrt(step / math.sin(step))  # the polygon of the disc's area
    ang = np.arange(segments) * step
    ring = r_poly * np.stack([np.cos(ang), np.sin(ang), np.zeros(segments)], -1)
    verts = np.concatenate([np.vstack([c + ring, c]) for c in centres])
    i = np.arange(segments)
    # (centre, i + 1, i): clockwise seen from +z, so each face's normal is -z (the camera)
    one = np.stack([np.full(segments, segments), (i + 1) % segments, i], -1)
    faces = np.concatenate([one + k * (segments + 1) for k in range(len(centres))])
    return MeshSpec(
        "dot_board",
        verts,
        faces,
        {"type": "diffuse", "reflectance": 0.0},
        emitter={"type": "area", "radiance": float(radiance)},
    )


def board_scene(
    nx=BOARD_NX, ny=BOARD_NY, spacing=BOARD_SPACING_M, radius=BOARD_DISC_RADIUS_M, *, radiance=1.0
):
    """The Mitsuba scene of ``dot_board_mesh``: the discs alone, traced for their emission
    (a path tracer of depth 1: nothing else reaches the camera)."""

    return scene_from_specs(
        [dot_board_mesh(nx, ny, spacing, radius, radiance=radiance)],
        integrator={"type": "path", "max_depth": 1},
        merge=False,
    )


def board_poses(
    camera,
    n_frames,
    *,
    nx=BOARD_NX,
    ny=BOARD_NY,
    spacing=BOARD_SPACING_M,
    distance_m=(2.5, 5.0),
    tilt_deg=30.0,
    seed=1,
):
    """Board poses a lab would use, as ``lens.campaign`` draws them, from their own seed.

    Each board centre is ``distance_m`` away (uniform), spread over 60% of the field of
    view on both axes, the board tilted about its x and y axes by up to ``tilt_deg`` and
    rolled by up to 0.3 of it (uniform Euler angles).

    Parameters
    ----------
    camera : CameraModel
    n_frames : int
    nx, ny, spacing
        The board (``board_points``).
    distance_m : (float, float)
        Range of the board centre's distance along the boresight, metres.
    tilt_deg : float
        Largest tilt, degrees.
    seed : int or sequence of int

    Returns
    -------
    rt_cam_board : (n_frames, 6) ndarray
        mrcal rt (Rodrigues vector, translation in metres): p_cam = R p_board + t.
    """

    n_frames = check_integer("board_poses", "n_frames", n_frames, low=1)
    lo, hi = (float(v) for v in check_finite("board_poses", "distance_m", distance_m))
    if not 0 < lo <= hi:
        raise ValueError(f"board_poses(): distance_m is {distance_m}; expected 0 < near <= far")
    rng = np.random.default_rng(seed)
    centre = board_points(nx, ny, spacing).reshape(-1, 3).mean(0)
    half_fov = math.atan(0.5 * camera.imagersize[0] / camera.intrinsics[0])
    rts = np.zeros((n_frames, 6))
    for k in range(n_frames):
        dist = rng.uniform(lo, hi)
        ax, ay = rng.uniform(-0.6, 0.6, 2) * half_fov
        target = dist * np.array([math.tan(ax), math.tan(ay), 1.0])
        euler = rng.uniform(-tilt_deg, tilt_deg, 3) * [1, 1, 0.3]
        R = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
        rts[k] = np.concatenate([Rotation.from_matrix(R).as_rotvec(), target - R @ centre])
    return rts


def _R_t(rt):

    rt = np.asarray(rt, float)
    return Rotation.from_rotvec(rt[..., :3].reshape(-1, 3)).as_matrix().reshape(
        rt.shape[:-1] + (3, 3)
    ), rt[..., 3:]


def _project(camera, p_cam):
    import mrcal

    return mrcal.project(np.ascontiguousarray(p_cam, float), camera.lensmodel, camera.intrinsics)


def disc_image_centroid(camera, rt_cam_board, p_board, radius, *, n=512):
    """Area centroid of the image of a disc through ``camera``'s lens, pixels.

    The disc (centre ``p_board``, radius ``radius``, in the board plane z = 0) is projected
    through the lens (mrcal, the pupil's centre: in focus, no blur) by ``n`` points of its
    boundary, and the centroid of that polygon's area is taken (the shoelace formula). A
    circle's image is not centred on the image of its centre: this minus
    ``project(p_board)`` is the perspective bias of a dot's centroid.

    Parameters
    ----------
    camera : CameraModel
    rt_cam_board : (..., 6) array_like
        Board poses, mrcal rt: p_cam = R p_board + t (metres).
    p_board : (..., 3) array_like
        Disc centres, board frame, metres (z = 0); broadcasts with ``rt_cam_board``.
    radius : float
        Metres.
    n : int
        Boundary points.

    Returns
    -------
    q : (..., 2) ndarray
        Imager pixels (docs/conventions.md).

    Examples
    --------
    A disc facing the camera on its axis is imaged centred on its centre's projection:

    >>> from avgsim.optics.camera import CameraModel
    >>> cam = CameraModel.pinhole(1000.0, 511.5, 511.5)
    >>> q = disc_image_centroid(cam, [0, 0, 0, 0, 0, 2.0], [0, 0, 0], 0.02)
    >>> np.round(q, 9).tolist()
    [511.5, 511.5]
    """
    R, t = _R_t(rt_cam_board)
    p = np.asarray(p_board, float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    R = np.broadcast_to(R, shape + (3, 3))
    t = np.broadcast_to(t, shape + (3,))
    p = np.broadcast_to(p, shape + (3,))
    ang = np.arange(int(n)) * (2.0 * math.pi / int(n))
    ring = float(radius) * np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)
    rim_cam = np.einsum("...ij,...kj->...ki", R, p[..., None, :] + ring) + t[..., None, :]
    q_c = _project(camera, np.einsum("...ij,...j->...i", R, p) + t)
    d = _project(camera, rim_cam) - q_c[..., None, :]  # about the centre's image: no cancellation
    x, y = d[..., 0], d[..., 1]
    x1, y1 = np.roll(x, -1, -1), np.roll(y, -1, -1)
    cross = x * y1 - x1 * y
    area = 0.5 * cross.sum(-1)
    cx = ((x + x1) * cross).sum(-1) / (6.0 * area)
    cy = ((y + y1) * cross).sum(-1) / (6.0 * area)
    return q_c + np.stack([cx, cy], -1)


def blur_radius_px(camera, z):
    """Radius of the thin lens's blur circle of a point at depth ``z``, pixels.

    A ray from pupil point o to the point at depth z reaches the focus plane (distance s)
    at a chief direction o (1/s - 1/z) away: the blur's radius is
    ``0.5 * pupil_diameter * fl * |1/z - 1/s|``.

    Parameters
    ----------
    camera : CameraModel
        Pupil (``pupil_diameter``), focal length and ``focus_distance``.
    z : array_like
        Depths along the boresight, metres.

    Examples
    --------
    >>> from avgsim.optics.camera import CameraModel
    >>> cam = CameraModel.default()  # f/2.8, 7.2 mm pupil, focused at 30 m
    >>> round(float(2 * blur_radius_px(cam, 2.5)), 1)  # the blur circle's diameter, px
    9.6
    """
    return 0.5 * camera.pupil_diameter * camera.fl * np.abs(1.0 / z - 1.0 / camera.focus_distance)


def render_board(
    scene, camera, rt_cam_board, points_board, radius, *, spp=BOARD_SPP, pupil_groups=32, seed=0
):
    """Radiance image of a dot board at one pose; only pixels near the dots are traced.

    Parameters
    ----------
    scene : mitsuba.Scene
        The board's scene (``board_scene``).
    camera : CameraModel
        The lens, pupil (``f_number``) and focus (``focus_distance``) the rays sample.
    rt_cam_board : (6,) array_like
        The board's pose, mrcal rt (p_cam = R p_board + t).
    points_board : (n, 3) array_like
        Dot centres, board frame (``board_points``); the world frame of ``scene`` is
        this frame moved to their mean.
    radius : float
        Disc radius, metres.
    spp : int
        Rays per pixel (pixel area and pupil, ``render.render_pixels``).
    pupil_groups : int, optional
        Coherent pupil sampling (``render.render_pixels``): the ``spp`` rays of a pixel in
        this many groups, each at a pupil point shared by all the pixels of a launch,
        stratified over the pupil in antithetic pairs: the mean of a defocused dot's images
        over the pupil points is then centred on its in-focus image (to first order), and
        the centroid's render noise comes mostly from the pixel sampling. None: an
        independent pupil point per ray (about twice the centroid noise at 64 rays).
    seed : int

    Returns
    -------
    radiance : (height, width) float32 ndarray
        W m^-2 sr^-1; 0 outside the traced pixels.
    q_true : (n, 2) ndarray
        The dot centres' projections (mrcal, the pupil's centre).
    observed : (n,) bool ndarray
        Dots in front of the camera whose whole traced disc lies on the imager; only these
        are traced.
    """

    w, h = camera.imagersize
    pts = np.asarray(points_board, float).reshape(-1, 3)
    R, t = _R_t(rt_cam_board)
    p_cam = pts @ R.T + t
    q = np.full((len(pts), 2), np.nan)
    ahead = p_cam[:, 2] > 0
    q[ahead] = _project(camera, p_cam[ahead])
    # the traced disc: the image of the disc's boundary, the blur circle and a margin
    ang = np.arange(16) * (2.0 * math.pi / 16)
    ring = radius * np.stack([np.cos(ang), np.sin(ang), np.zeros(16)], -1)
    rim = (pts[:, None, :] + ring) @ R.T + t
    reach = np.full(len(pts), np.inf)
    ok = ahead & (rim[..., 2] > 0).all(-1)
    if ok.any():
        q_rim = _project(camera, rim[ok])
        reach[ok] = (
            np.hypot(*(q_rim - q[ok][:, None, :]).transpose(2, 0, 1)).max(-1)
            + blur_radius_px(camera, p_cam[ok, 2])
            + ROI_MARGIN_PX
        )
    with np.errstate(invalid="ignore"):
        observed = (
            ok
            & (q[:, 0] - reach >= EDGE_PX - 0.5)
            & (q[:, 0] + reach <= w - 0.5 - EDGE_PX)
            & (q[:, 1] - reach >= EDGE_PX - 0.5)
            & (q[:, 1] + reach <= h - 0.5 - EDGE_PX)
        )
    mask = np.zeros((h, w), bool)
    for (x, y), r in zip(q[observed], reach[observed], strict=True):
        x0, x1 = math.floor(x - r), math.ceil(x + r)
        y0, y1 = math.floor(y - r), math.ceil(y + r)
        yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        mask[y0 : y1 + 1, x0 : x1 + 1] |= (xx - x) ** 2 + (yy - y) ** 2 <= r * r
    image = np.zeros((h, w), np.float32)
    ys, xs = np.nonzero(mask)
    if len(xs):
        # p_world = p_board - centre = R^T (p_cam - t) - centre, p_cam = R_camera_sensor p
        centre = pts.mean(0)
        image[ys, xs] = render_pixels(
            scene,
            camera,
            np.stack([xs, ys], -1),
            R_world_sensor=R.T @ camera.R_camera_sensor,
            t_world_sensor=-R.T @ t - centre,
            spp=spp,
            seed=seed,
            pupil_groups=pupil_groups,
        )
    return image, q, observed


def _seed32(*words):
    return int(np.random.SeedSequence([int(w) for w in words]).generate_state(1)[0])


def rendered_campaign(
    camera,
    *,
    n_frames=BOARD_FRAMES,
    nx=BOARD_NX,
    ny=BOARD_NY,
    spacing=BOARD_SPACING_M,
    radius=BOARD_DISC_RADIUS_M,
    focus_m=None,
    spp=BOARD_SPP,
    pupil_groups=32,
    imager=None,
    fill=0.6,
    band_nm=850.0,
    exposure_s=1e-3,
    threshold=12,
    poses=None,
    seed=1,
):
    """Simulated observations of a rendered dot board, in ``lens.campaign``'s format.

    Each frame is rendered through ``camera`` (its lens, its pupil, the focus), turned into
    electrons (``ImagerModel.signal_electrons``: pupil area, pixel solid angles, QE) and an
    8-bit foreground frame with its noise (``ImagerModel.read_out``); the background frame
    is the board with its light off. The pipeline's line segments, spots and centroids
    (eqs 1-2) detect the dots; each is matched to its dot by the nearest true projection
    (within ``MATCH_PX``); dots not observed (``render_board``) or not matched are
    outliers.

    Parameters
    ----------
    camera : CameraModel
        The true lens (mrcal model), axes, pupil and imager size.
    n_frames : int
        Board poses (``board_poses`` with ``seed``); ignored when ``poses`` is given.
    nx, ny, spacing, radius
        The board: dots per row and column, pitch and disc radius, metres.
    focus_m : float, optional
        Focus distance, metres: None keeps ``camera.focus_distance`` (the lens as flown:
        30 m for ``CameraModel.default()``, so a board 2.5-5 m away is out of focus).
    spp : int
        Rays per pixel.
    pupil_groups : int, optional
        Coherent pupil sampling (``render_board``); ``spp`` must be a multiple of it.
    imager : ImagerModel, optional
        Its noise and fixed patterns (``pattern_seed``); None: ``ImagerModel()`` of the
        camera's size.
    fill : float
        Signal of an in-focus disc at the imager's centre, as a fraction of the full well:
        it sets the board's radiance.
    band_nm : float
        The backlight's band (the camera must have a transmittance there).
    exposure_s : float
        Exposure, seconds (dark current and hot pixels; the radiance follows ``fill``).
    threshold : int
        Pixel Intensity Threshold, DN.
    poses : (n, 6) array_like, optional
        Board poses (mrcal rt_cam_board) to use instead of drawing them.
    seed : int
        Poses, render and frame noise all derive from it.

    Returns
    -------
    observations : (n, ny, nx, 3) ndarray
        [x, y, weight] per dot, weight 1 or -1 (outlier), as mrcal's ``observations_board``.
    rt_cam_board : (n, 6) ndarray
        The true board poses.
    """

    func = "rendered_campaign"
    nx, ny, spacing, radius = _check_board(func, nx, ny, spacing, radius)
    spp = check_integer(func, "spp", spp, low=1)
    if pupil_groups is not None:
        pupil_groups = check_integer(func, "pupil_groups", pupil_groups, low=1)
        if spp % pupil_groups:
            raise ValueError(
                f"{func}(): spp {spp} is not a multiple of pupil_groups {pupil_groups}; "
                f"expected e.g. spp={pupil_groups * max(spp // pupil_groups, 1)}"
            )
    threshold = check_integer(func, "threshold", threshold, low=0, high=254)
    fill = float(check_finite(func, "fill", fill, positive=True))
    if fill > 1.0:
        raise ValueError(f"{func}(): fill is {fill}; expected a fraction of the full well <= 1")
    if poses is None:
        n_frames = check_integer(func, "n_frames", n_frames, low=1)
        poses = board_poses(camera, n_frames, nx=nx, ny=ny, spacing=spacing, seed=[seed, 11])
    else:
        poses = check_finite(func, "poses", poses)
        if poses.ndim != 2 or poses.shape[1] != 6 or len(poses) < 1:
            raise ValueError(
                f"{func}(): poses has shape {poses.shape}; expected (n, 6) mrcal rt_cam_board "
                f"with n >= 1"
            )
    if focus_m is not None:
        focus = float(check_finite(func, "focus_m", focus_m, positive=True))
        camera = dataclasses.replace(camera, focus_distance=focus)
    w, h = camera.imagersize
    if imager is None:
        imager = ImagerModel(rows=h, cols=w)
    elif (imager.rows, imager.cols) != (h, w):
        raise ValueError(
            f"{func}(): the imager is {imager.rows}x{imager.cols} but the camera's "
            f"imagersize is {w}x{h} (width x height); expected the same size"
        )
    # the board's radiance: ``fill`` of the full well at the imager's centre, in focus
    per_radiance = imager.signal_electrons(np.ones((h, w)), band_nm, exposure_s, camera)
    radiance = fill * imager.full_well / float(per_radiance[h // 2, w // 2])
    scene = board_scene(nx, ny, spacing, radius)
    pts = board_points(nx, ny, spacing).reshape(-1, 3)
    n = len(poses)
    obs = np.zeros((n, ny, nx, 3))
    dark = np.zeros((h, w), np.float32)
    for k in range(n):
        image, q, observed = render_board(
            scene,
            camera,
            poses[k],
            pts,
            radius,
            spp=spp,
            pupil_groups=pupil_groups,
            seed=_seed32(seed, k, 1),
        )
        e = imager.signal_electrons(image * np.float32(radiance), band_nm, exposure_s, camera)
        kw = dict(wavelength_nm=band_nm, f_number=camera.f_number, pixel_pitch=camera.pixel_pitch)
        fg = imager.read_out(e, exposure_s, [seed, k, 2], **kw)
        bg = imager.read_out(dark, exposure_s, [seed, k, 3], **kw)
        found = group_spots(line_segments(fg, bg, threshold))
        c = np.stack([found["x_centroid"], found["y_centroid"]], -1)
        o = np.zeros((nx * ny, 3))
        o[:, 2] = -1.0  # outlier unless matched
        if len(c):
            for i in np.flatnonzero(observed):
                d = np.hypot(*(c - q[i]).T)
                j = int(np.argmin(d))
                if d[j] < MATCH_PX:
                    o[i] = (*c[j], 1.0)
        obs[k] = o.reshape(ny, nx, 3)
    return obs, np.array(poses, float)


@dataclass(frozen=True)
class FeatureBias:
    """Detected dot centroids minus the true projections of the dot centres, pixels.

    Over the matched dots of a campaign (weight > 0). The ``by_*`` tuples trace the trend:
    rows ``(low, high, n, median_px)`` of the bias magnitude per bin of the dot's incidence
    (degrees between the board's normal and the line of sight) and of its distance from the
    optical centre (pixels).
    """

    n: int
    median_px: float  # |bias|
    max_px: float
    rms_px: float
    mean_px: tuple  # (x, y): the part common to all dots
    by_incidence: tuple
    by_field: tuple
    #: the perspective bias of a disc's image (``disc_image_centroid``), |.| median; 0 for
    #: point-like features (drawn spots)
    perspective_median_px: float = 0.0
    #: least-squares slope of the measured bias on the perspective prediction (NaN when
    #: there is none) and the RMS of measured minus predicted
    perspective_slope: float = math.nan
    residual_rms_px: float = math.nan


INCIDENCE_BINS_DEG = (0.0, 10.0, 20.0, 30.0, 90.0)
FIELD_BINS_PX = (0.0, 200.0, 400.0, 600.0, math.inf)


def feature_bias(observations, rt_cam_board, camera, *, spacing=BOARD_SPACING_M, radius=None):
    """What the features of a campaign carry: detected centroid minus true projection.

    Parameters
    ----------
    observations : (n, ny, nx, 3) array_like
        A campaign's observations ([x, y, weight]; weight <= 0: not used).
    rt_cam_board : (n, 6) array_like
        The true board poses.
    camera : CameraModel
        The true lens.
    spacing : float
        Pitch, metres.
    radius : float, optional
        Disc radius, metres: with it, the perspective prediction (``disc_image_centroid``)
        is compared with the measured bias.

    Returns
    -------
    FeatureBias
    """
    obs = np.asarray(observations, float)
    n, ny, nx, _ = obs.shape
    pts = board_points(nx, ny, spacing).reshape(-1, 3)
    R, t = _R_t(rt_cam_board)
    p_cam = np.einsum("fij,kj->fki", R, pts) + t[:, None, :]  # (n, dots, 3)
    used = obs.reshape(n, -1, 3)[..., 2] > 0
    q_true = _project(camera, p_cam[used])
    d = obs.reshape(n, -1, 3)[..., :2][used] - q_true
    mag = np.hypot(d[:, 0], d[:, 1])
    normal = np.broadcast_to(R[:, None, :, 2], p_cam.shape)[used]
    los = p_cam[used]
    cos_i = np.abs(np.sum(normal * los, -1)) / np.linalg.norm(los, axis=-1)
    incidence = np.degrees(np.arccos(np.clip(cos_i, 0.0, 1.0)))
    field = np.hypot(*(q_true - camera.intrinsics[2:4]).T)

    def bins(x, edges):
        rows = []
        for lo, hi in itertools.pairwise(edges):
            sel = (x >= lo) & (x < hi)
            med = float(np.median(mag[sel])) if sel.any() else math.nan
            rows.append((lo, hi, int(sel.sum()), med))
        return tuple(rows)

    if not len(mag):
        nan = math.nan
        return FeatureBias(0, nan, nan, nan, (nan, nan), (), ())
    extra = {}
    if radius is not None:
        rt = np.broadcast_to(np.asarray(rt_cam_board, float)[:, None, :], (n, len(pts), 6))
        p_b = np.broadcast_to(pts, (n, len(pts), 3))
        pred = disc_image_centroid(camera, rt[used], p_b[used], radius) - q_true
        denom = float(np.sum(pred * pred))
        extra = dict(
            perspective_median_px=float(np.median(np.hypot(pred[:, 0], pred[:, 1]))),
            perspective_slope=float(np.sum(d * pred) / denom) if denom > 0 else math.nan,
            residual_rms_px=float(np.sqrt(np.mean(np.sum((d - pred) ** 2, -1)))),
        )
    return FeatureBias(
        len(mag),
        float(np.median(mag)),
        float(np.max(mag)),
        float(np.sqrt(np.mean(mag**2))),
        tuple(float(v) for v in d.mean(0)),
        bins(incidence, INCIDENCE_BINS_DEG),
        bins(field, FIELD_BINS_PX),
        **extra,
    )
