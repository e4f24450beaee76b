"""Camera model on mrcal: round trips, flight-equation consistency, solid angles, rays."""

import numpy as np
import pytest

from avgsim.optics.camera import EQ345_CAMERA_FROM_SENSOR, CameraModel
from avgsim.pipeline import (
    Correction,
    ImagerCalibration,
    RadialCorrection,
    azel_to_xy,
    v_sensor_from_azel,
    xy_to_azel,
)
from helpers import TOL


def grid(n=33, w=1024, h=1024):
    return np.stack(np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n)), -1).reshape(
        -1, 2
    )


def test_project_unproject_round_trip_over_the_imager():
    cam = CameraModel.default()
    q = grid()
    np.testing.assert_allclose(cam.project(cam.unproject(q)), q, atol=TOL["xy_roundtrip_px"])
    v = cam.unproject(q)
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 1.0, atol=TOL["roundoff_long"])
    assert np.all(v[:, 0] > 0.98)  # every pixel looks forward (+X), within the 16 deg FOV


def test_pinhole_agrees_with_flight_eqs_3_to_5():
    # Distortion-free camera with the eq 3-5 axis mapping: project() and the pipeline's
    # azel_to_xy() must agree to 1e-9 rad (here compared in pixels and angles).
    cam = CameraModel.pinhole(3643.0)
    cal = ImagerCalibration(fl=3643.0, x0=511.5, y0=511.5)
    q = grid()
    az, el = xy_to_azel(q[:, 0], q[:, 1], cal)
    v = v_sensor_from_azel(az, el)
    np.testing.assert_allclose(cam.project(v), q, atol=TOL["camera_vs_flight_rad"] * 3643)
    v2 = cam.unproject(q)
    np.testing.assert_allclose(v2, v, atol=TOL["camera_vs_flight_rad"])
    assert np.linalg.det(EQ345_CAMERA_FROM_SENSOR) == pytest.approx(-1.0)  # a mirror image


class ModelCorrection(Correction):
    """Eq 4 done exactly by a camera model (the flight correction derived from it)."""

    def __init__(self, cam):
        self.cam = cam
        self.c = cam.intrinsics[2:4]

    def apply(self, x_m, y_m):
        q = self.cam.ideal_from_measured(np.stack([x_m + self.c[0], y_m + self.c[1]], -1))
        return q[..., 0] - self.c[0], q[..., 1] - self.c[1]

    def invert(self, x_c, y_c):
        q = self.cam.measured_from_ideal(np.stack([x_c + self.c[0], y_c + self.c[1]], -1))
        return q[..., 0] - self.c[0], q[..., 1] - self.c[1]


def test_flight_correction_derived_from_a_distorted_model():
    cam = CameraModel.default()  # OPENCV8, k1 = -0.05
    q = grid()
    truth = cam.unproject(q)
    plain = ImagerCalibration(fl=cam.fl)
    exact = ImagerCalibration(fl=cam.fl, correction=ModelCorrection(cam))
    (k1, k2, k3), fit_px = cam.fit_radial_correction()
    radial = ImagerCalibration(fl=cam.fl, correction=RadialCorrection(k1, k2, k3, scale=cam.fl))

    def error(cal):
        v = v_sensor_from_azel(*xy_to_azel(q[:, 0], q[:, 1], cal))
        cross = np.linalg.norm(np.cross(v, truth), axis=-1)
        return np.max(np.arctan2(cross, np.sum(v * truth, -1)))  # precise at small angles

    without = error(plain)
    assert without > 1.0 / cam.fl  # the uncorrected flight equations are off by > 1 px
    assert error(exact) < 1e-9  # the model's own correction: numerically exact
    assert error(radial) < 1e-8 and fit_px < 1e-6  # the fitted polynomial: a reported residual
    # and the corrected flight equations invert back to the measured pixel
    x, y = azel_to_xy(*xy_to_azel(q[:, 0], q[:, 1], exact), exact)
    np.testing.assert_allclose(np.stack([x, y], -1), q, atol=TOL["xy_roundtrip_px"])


def test_pixel_solid_angles_sum_to_the_field_of_view():
    cam = CameraModel.pinhole(3643.0)
    omega = cam.pixel_solid_angles()
    assert omega.shape == (1024, 1024)
    # Closed form for a pinhole: the solid angle of the rectangle [-512, 512]^2 / FL.
    a = 512.0 / 3643.0
    total = 4 * np.arcsin(a * a / (1 + a * a))
    assert omega.sum() == pytest.approx(total, rel=TOL["pixel_solid_angle_rel"])
    assert omega[512, 512] == pytest.approx(1 / 3643.0**2, rel=TOL["pixel_solid_angle_rel"])
    assert omega[0, 0] < omega[512, 512]  # cos^3 fall-off off axis


@pytest.mark.slow
def test_rays_converge_on_the_focus_plane_and_fill_the_pupil(rng):
    cam = CameraModel.default(focus_distance=25.0)
    q = np.array([[100.0, 900.0]])
    uv = rng.random((2000, 2))
    o, d = cam.camera_rays(np.repeat(q, 2000, 0), uv)
    chief = cam.unproject(q)[0]
    # every ray passes through the chief ray's point at 25 m along the camera axis
    focus = chief * (25.0 / (chief @ cam.R_camera_sensor.T)[2])
    t = (focus - o) @ chief / (d @ chief)
    hit = o + d * t[:, None]
    np.testing.assert_allclose(
        hit, np.broadcast_to(focus, hit.shape), atol=TOL["roundoff_iterative"] * 25.0
    )
    r = np.linalg.norm(o, axis=-1)
    assert r.max() <= cam.pupil_diameter / 2 * (1 + 1e-12)
    assert np.mean(r**2) == pytest.approx(
        (cam.pupil_diameter / 2) ** 2 / 2, rel=TOL["pupil_fill_rel"]
    )  # uniform disc
    # the pupil in the sensor's Y-Z plane
    np.testing.assert_allclose(o[:, 0], 0.0, atol=TOL["roundoff"])


def test_cameramodel_files_round_trip(tmp_path):
    cam = CameraModel.default()
    cam.write(tmp_path / "c.cameramodel")
    back = CameraModel.read(tmp_path / "c.cameramodel", f_number=4.0)
    np.testing.assert_allclose(
        back.intrinsics, cam.intrinsics, rtol=TOL["cameramodel_file_rel"]
    )  # mrcal writes ~11 digits
    assert (
        back.lensmodel == cam.lensmodel and back.imagersize == (1024, 1024) and back.f_number == 4.0
    )
    with pytest.raises(ValueError, match="cannot read"):
        CameraModel.read(tmp_path / "missing.cameramodel")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lensmodel": "LENSMODEL_FISHEYE9000", "intrinsics": [1, 1, 0, 0]}, "unknown lens model"),
        ({"lensmodel": "LENSMODEL_PINHOLE", "intrinsics": [1, 1, 0]}, "takes 4 intrinsics"),
        ({"lensmodel": "LENSMODEL_PINHOLE", "intrinsics": [-1, 1, 0, 0]}, "must be > 0"),
        ({"lensmodel": "LENSMODEL_PINHOLE", "intrinsics": [1, 1, 0, 0], "f_number": 0}, "f_number"),
        (
            {
                "lensmodel": "LENSMODEL_PINHOLE",
                "intrinsics": [1, 1, 0, 0],
                "R_camera_sensor": np.ones((3, 3)),
            },
            "orthogonal",
        ),
        (
            {
                "lensmodel": "LENSMODEL_PINHOLE",
                "intrinsics": [1, 1, 0, 0],
                "transmittance": {850.0: 1.5},
            },
            "transmittance",
        ),
    ],
)
def test_bad_models(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CameraModel(**kwargs)
