"""Lens calibration on rendered boards: Mitsuba-rendered dot discs through the lens, its
pupil and focus, detected by the pipeline, fitted with mrcal; the dots' centroid bias
against closed forms and a second algorithm; the fitted ILOAD against the true lens."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avgsim.calibration.lens import SPLINED, lens_iload, lens_study
from avgsim.calibration.lens_board import (
    blur_radius_px,
    board_scene,
    disc_image_centroid,
    dot_board_mesh,
    feature_bias,
    render_board,
    rendered_campaign,
)
from avgsim.optics.camera import CameraModel
from avgsim.pipeline.azel import RadialCorrection
from avgsim.pipeline.iload import default_iload
from helpers import TOL

N_FRAMES = 8  # frames of a rendered disc (TOL["disc_centroid_px"])
D_M, R_M, TILT_DEG = 2.5, 0.02, 30.0  # a 20 mm disc at 2.5 m, tilted by 30 deg


def ellipse_offset_px(fl, r, d, a):
    """Image of a circle of radius r at distance d on the axis, tilted by a about the
    camera's x axis, through a pinhole of focal length fl: the centre of the ellipse (its
    area centroid) is off the image of the circle's centre by -fl r^2 sin a cos a /
    (d^2 - r^2 sin^2 a) along y (the mid-point of the images of the nearest and farthest
    points of the circle, y = +-fl r cos a / (d +- r sin a)), toward the near side."""
    return -fl * r * r * math.sin(a) * math.cos(a) / (d * d - r * r * math.sin(a) ** 2)


def area_centroid_px(camera, rt, p_board, radius, n_r=48, n_t=256):
    """Area centroid of a disc's image by quadrature over the disc's area (Gauss-Legendre
    in radius, uniform in angle), each point weighted by the image's area element: the
    determinant of the projection's Jacobian (mrcal's gradients) on the board plane. A
    second algorithm to disc_image_centroid's boundary polygon."""
    import mrcal

    R = Rotation.from_rotvec(rt[:3]).as_matrix()
    x, wx = np.polynomial.legendre.leggauss(n_r)
    rho = 0.5 * radius * (x + 1.0)
    w_rho = 0.5 * radius * wx * rho  # r dr
    th = np.arange(n_t) * 2 * math.pi / n_t
    rr, tt = np.meshgrid(rho, th)
    w = np.broadcast_to(w_rho, rr.shape)
    p = np.stack([rr * np.cos(tt), rr * np.sin(tt), np.zeros_like(rr)], -1) + p_board
    p_cam = p.reshape(-1, 3) @ R.T + rt[3:]
    q, dq_dp, _ = mrcal.project(p_cam, camera.lensmodel, camera.intrinsics, get_gradients=True)
    J = dq_dp @ R[:, :2]  # d q / d (board x, board y)
    area = np.abs(np.linalg.det(J)) * w.ravel()
    return (q * area[:, None]).sum(0) / area.sum()


@pytest.fixture(scope="module")
def camera():
    return CameraModel.default()


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("lens_study")


@pytest.fixture(scope="module")
def study(study_dir):
    """The study's defaults (14 x 10 discs of 15 mm at 80 mm, 64 rays per pixel, the camera
    focused as flown, 30 m) at 12 poses instead of 24: one study for the tests below (their
    xdist group keeps them on one worker, which runs it once)."""
    return lens_study(
        board="rendered", lensmodels=("LENSMODEL_OPENCV8", SPLINED), n_frames=12, out=study_dir
    )


RENDERED_STUDY = pytest.mark.xdist_group("lens_board_rendered_study")


@pytest.mark.slow
@RENDERED_STUDY
def test_the_fit_recovers_the_true_lens(study):
    for name, fit in study.fits.items():
        assert fit.diff_median_px <= TOL["lens_fit_median_px"], name
    assert study.board == "rendered"
    assert study.board_settings["focus_m"] == CameraModel.default().focus_distance


@pytest.mark.slow
@RENDERED_STUDY
def test_the_fitted_iload_follows_the_true_lens(study, camera):
    # eqs 3-5 of the fitted ILOAD (boresight aligned) against the true lens's directions,
    # in the sensor frame, over a 33 x 33 grid of the imager
    residual_px = study.azel_fitted_iload_urad * camera.fl / 1e6
    assert residual_px.max() < TOL["lens_iload_max_px"]
    assert study.xy_fitted_iload_px.max() < TOL["lens_iload_max_px"]
    # folding the fit's frame rotation into eq 3 puts the centre on the true lens's
    aligned = study.iload_fitted_aligned.imager
    np.testing.assert_allclose(
        [aligned.x0, aligned.y0], camera.intrinsics[2:4], atol=TOL["lens_aligned_centre_px"]
    )
    # without the alignment the boresight is off by the fit's frame rotation
    off = np.median(study.azel_fitted_iload_unaligned_urad)
    assert off == pytest.approx(
        study.fits["LENSMODEL_OPENCV8"].alignment_urad, rel=TOL["unaligned_boresight_rel"]
    )


@pytest.mark.slow
@RENDERED_STUDY
def test_lens_iload_takes_the_fit(study):
    fit = study.fits["LENSMODEL_OPENCV8"]
    intr = fit.fitted.intrinsics()[1]
    il = lens_iload(default_iload(), study)
    c = il.imager
    assert (c.fl, c.x0, c.y0, c.theta) == (intr[0], intr[2], intr[3], 0.0)
    assert c.correction == RadialCorrection(*study.radial, scale=intr[0])
    assert (il.rows, il.cols) == (1024, 1024)
    assert il.srt == default_iload().srt  # the rest of the ILOAD is kept


@pytest.mark.slow
@RENDERED_STUDY
def test_rendered_features_carry_the_perspective_bias(study):
    fb, fd = study.feature_bias, study.feature_bias_drawn
    # the rendered dots' bias follows the disc's image centroid (slope ~1); the drawn
    # spots' is noise, the same at every incidence
    assert fb.perspective_slope == pytest.approx(1.0, abs=TOL["perspective_slope_abs"])
    assert fb.residual_rms_px < fb.rms_px
    steep, face_on = fb.by_incidence[-1][3], fb.by_incidence[0][3]
    assert steep > 1.5 * face_on
    drawn = [m for *_, m in fd.by_incidence]
    assert max(drawn) < 1.3 * min(drawn)
    assert fd.perspective_median_px == 0.0


@pytest.mark.slow
@RENDERED_STUDY
def test_the_summary_states_the_board(study, study_dir):
    text = (study_dir / "summary.md").read_text()
    assert "Board: rendered (Mitsuba)" in text
    assert "focused at 30 m (as flown" in text
    assert "drawn, same poses" in text


def _disc_frames(camera, tilt_deg, seed=3):
    rv = Rotation.from_euler("x", tilt_deg, degrees=True).as_rotvec()
    poses = np.tile(np.r_[rv, 0.0, 0.0, D_M], (N_FRAMES, 1))
    obs, _ = rendered_campaign(
        camera, poses=poses, nx=1, ny=1, radius=R_M, focus_m=D_M, spp=256, seed=seed
    )
    assert (obs[..., 2] > 0).all()
    return obs[:, 0, 0, :2]


@pytest.mark.slow
def test_fronto_parallel_disc_on_the_axis_is_centred(camera):
    # symmetry: the image of a disc facing the camera on its axis is symmetric about the
    # optical centre, and so is its centroid
    q = _disc_frames(camera, 0.0)
    np.testing.assert_allclose(q.mean(0), camera.intrinsics[2:4], atol=TOL["disc_centroid_px"])


@pytest.mark.slow
def test_tilted_disc_centroid_has_the_perspective_bias(camera):
    q = _disc_frames(camera, TILT_DEG)
    expected = ellipse_offset_px(camera.intrinsics[1], R_M, D_M, math.radians(TILT_DEG))
    assert expected < -0.09  # toward the near side, a tenth of a pixel
    bias = q.mean(0) - camera.intrinsics[2:4]
    np.testing.assert_allclose(bias, [0.0, expected], atol=TOL["disc_centroid_px"])


def test_disc_image_centroid_against_two_references(camera):
    a = math.radians(TILT_DEG)
    rv = Rotation.from_euler("x", TILT_DEG, degrees=True).as_rotvec()
    pin = CameraModel.pinhole(camera.fl)
    q = disc_image_centroid(pin, np.r_[rv, 0, 0, D_M], [0, 0, 0], R_M)
    np.testing.assert_allclose(
        q - 511.5, [0, ellipse_offset_px(pin.fl, R_M, D_M, a)], atol=TOL["disc_geometry_px"]
    )
    # off the axis, through the distorted lens, tilted about two axes
    rt = np.r_[Rotation.from_euler("xy", [30, -20], degrees=True).as_rotvec(), 0.3, 0.2, D_M]
    p = np.array([0.01, -0.02, 0.0])
    np.testing.assert_allclose(
        disc_image_centroid(camera, rt, p, R_M),
        area_centroid_px(camera, rt, p, R_M),
        atol=TOL["disc_geometry_px"],
    )


@pytest.mark.slow
def test_rendered_radiance_centroid_off_the_axis(camera):
    # the renderer's image of a tilted disc off the axis, through the distorted lens, in
    # focus: its radiance centroid is the area centroid of the disc's image (quadrature)
    import dataclasses

    cam = dataclasses.replace(camera, focus_distance=D_M)
    rt = np.r_[Rotation.from_euler("xy", [30, -20], degrees=True).as_rotvec(), 0.3, 0.2, D_M]
    image, q, observed = render_board(
        board_scene(1, 1, 0.08, R_M), cam, rt, np.zeros((1, 3)), R_M, spp=1024, seed=2
    )
    assert observed.all()
    ys, xs = np.nonzero(image)
    c = np.array([(image[ys, xs] * xs).sum(), (image[ys, xs] * ys).sum()]) / image.sum()
    expected = area_centroid_px(cam, rt, np.zeros(3), R_M)
    assert np.hypot(*(expected - q[0])) > 0.05  # a bias worth measuring
    np.testing.assert_allclose(c, expected, atol=TOL["radiance_centroid_px"])


def test_blur_circle_follows_the_thin_lens_equation(camera):
    # Gaussian thin lens of focal length f focused at s: a point at z images at
    # v = f z / (z - f), the imager sits at v_s = f s / (s - f); the blur circle on it is
    # D |v - v_s| / v across (similar triangles), in pixels over the pitch
    f, D, s = camera.focal_length, camera.pupil_diameter, camera.focus_distance
    for z in (2.5, 5.0, 100.0):
        v, v_s = f * z / (z - f), f * s / (s - f)
        expected = D * abs(v - v_s) / v / camera.pixel_pitch
        assert 2 * blur_radius_px(camera, z) == pytest.approx(
            expected, rel=TOL["blur_diameter_rel"]
        )


@pytest.mark.slow
def test_rendered_campaign_is_seeded(camera):
    kw = dict(n_frames=2, nx=4, ny=3, spp=16, pupil_groups=8)
    a, rt_a = rendered_campaign(camera, seed=5, **kw)
    b, rt_b = rendered_campaign(camera, seed=5, **kw)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(rt_a, rt_b)
    assert (a[..., 2] > 0).sum() > 6
    c, _ = rendered_campaign(camera, seed=6, **kw)
    assert not np.array_equal(a, c)
    fb = feature_bias(a, rt_a, camera, radius=0.015)
    assert fb.n == int((a[..., 2] > 0).sum())


def test_study_figures_repeat():
    # mrcal.projection_diff starts its rotation fit at a random draw: the study fixes it,
    # so that the figures (and the aligned ILOAD built on R10) repeat, and leaves numpy's
    # global generator as it was
    state = np.random.get_state()[1].copy()  # noqa: NPY002 (the generator mrcal draws from)
    a, b = (lens_study(lensmodels=("LENSMODEL_OPENCV8",), n_frames=8) for _ in range(2))
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # noqa: NPY002
    fa, fb = a.fits["LENSMODEL_OPENCV8"], b.fits["LENSMODEL_OPENCV8"]
    assert (fa.diff_median_px, fa.diff_max_px) == (fb.diff_median_px, fb.diff_max_px)
    np.testing.assert_array_equal(fa.R10, fb.R10)
    assert a.iload_fitted_aligned == b.iload_fitted_aligned


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda c: rendered_campaign(c, radius=0.04), r"rendered_campaign\(\): disc radius .*"),
        (lambda c: rendered_campaign(c, n_frames=0), r"rendered_campaign\(\): n_frames is 0"),
        (lambda c: rendered_campaign(c, spp=20), r"rendered_campaign\(\): spp 20 is not a"),
        (lambda c: rendered_campaign(c, fill=1.5), r"rendered_campaign\(\): fill is 1.5"),
        (lambda c: rendered_campaign(c, poses=np.zeros((2, 3))), r"\(n, 6\)"),
        (lambda c: dot_board_mesh(radius=0.05), r"dot_board_mesh\(\): disc radius"),
        (lambda c: lens_study(c, board="painted"), r"lens_study\(\): board is 'painted'"),
        (lambda c: lens_study(c, n_frames=0), r"lens_study\(\): n_frames is 0"),
        (lambda c: lens_iload(default_iload(), None), r"lens_iload\(\): result has no"),
    ],
)
def test_bad_input_is_refused(camera, call, match):
    with pytest.raises(ValueError, match=match):
        call(camera)
