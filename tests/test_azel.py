"""Eqs 3-5 (imager X, Y <-> azimuth, elevation) and eq 13 (direction of an Az/El)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.pipeline import (
    Correction,
    IdentityCorrection,
    ImagerCalibration,
    RadialCorrection,
    azel_from_v_sensor,
    azel_to_xy,
    v_sensor_from_azel,
    xy_to_azel,
)
from helpers import TOL

calibrations = st.builds(
    ImagerCalibration,
    fl=st.floats(500.0, 20000.0),
    x0=st.floats(400.0, 600.0),
    y0=st.floats(400.0, 600.0),
    theta=st.floats(-0.05, 0.05),
    correction=st.one_of(
        st.just(IdentityCorrection()),
        st.builds(
            RadialCorrection,
            k1=st.floats(-0.2, 0.2),
            k2=st.floats(-0.05, 0.05),
            scale=st.just(3643.0),
        ),
    ),
)


@given(calibrations, st.integers(0, 2**32 - 1))
def test_xy_azel_round_trip(cal, seed):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 1023, (2, 500))
    az, el = xy_to_azel(x, y, cal)
    x2, y2 = azel_to_xy(az, el, cal)
    np.testing.assert_allclose(x2, x, atol=TOL["xy_roundtrip_px"])
    np.testing.assert_allclose(y2, y, atol=TOL["xy_roundtrip_px"])
    az2, el2 = xy_to_azel(x2, y2, cal)
    np.testing.assert_allclose(az2, az, atol=TOL["azel_roundtrip_rad"], rtol=0)
    np.testing.assert_allclose(el2, el, atol=TOL["azel_roundtrip_rad"], rtol=0)


def test_pixel_direction_is_the_mirrored_pinhole_ray(rng):
    # Eqs 3-5 as printed give a sensor direction proportional to (FL, -Y_C, -X_C): a pinhole
    # camera whose imager +X is sensor -Z (up) and +Y is sensor -Y (docs/conventions.md).
    cal = ImagerCalibration(fl=3643.0, x0=511.5, y0=511.5)
    x, y = rng.uniform(0, 1023, (2, 1000))
    v = v_sensor_from_azel(*xy_to_azel(x, y, cal))
    ray = np.stack([np.full_like(x, cal.fl), -(y - cal.y0), -(x - cal.x0)], axis=-1)
    np.testing.assert_allclose(
        v, ray / np.linalg.norm(ray, axis=-1, keepdims=True), atol=TOL["roundoff"]
    )


def test_roll_misalignment_rotates_about_the_optical_centre():
    # With theta, the measured offset is rotated by +theta (eq 3): a point at +X_M on the
    # sensor axis appears, in raw pixels, at angle -theta.
    theta = np.radians(2.0)
    cal = ImagerCalibration(fl=1000.0, x0=500.0, y0=400.0, theta=theta)
    r = 100.0
    x = 500.0 + r * np.cos(-theta)
    y = 400.0 + r * np.sin(-theta)
    az, el = xy_to_azel(x, y, cal)
    assert az == pytest.approx(0.0, abs=TOL["roundoff_chain"])
    assert el == pytest.approx(np.arctan(r / 1000.0), abs=TOL["roundoff_chain"])


def test_known_angles():
    cal = ImagerCalibration(fl=1000.0, x0=0.0, y0=0.0)
    az, el = xy_to_azel([0.0, 0.0, 1000.0], [0.0, -1000.0, 0.0], cal)
    np.testing.assert_allclose(np.degrees(az), [0.0, 45.0, 0.0], atol=TOL["roundoff_long"])
    np.testing.assert_allclose(np.degrees(el), [0.0, 0.0, 45.0], atol=TOL["roundoff_long"])


def test_v_sensor_and_azel_are_inverse(rng):
    az = rng.uniform(-1.5, 1.5, 200)
    el = rng.uniform(-1.5, 1.5, 200)
    v = 7.5 * v_sensor_from_azel(az, el)
    az2, el2 = azel_from_v_sensor(v)
    np.testing.assert_allclose(az2, az, atol=TOL["roundoff_long"])
    np.testing.assert_allclose(el2, el, atol=TOL["roundoff_long"])
    # eq 13 is a unit vector along +X for zero angles, +Y for Az = 90 deg, -Z for El = 90 deg
    np.testing.assert_allclose(
        v_sensor_from_azel([0, np.pi / 2, 0], [0, 0, np.pi / 2]),
        [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
        atol=TOL["roundoff"],
    )


def test_broadcasting_shapes():
    cal = ImagerCalibration()
    az, el = xy_to_azel(np.zeros((3, 1)), np.zeros((1, 4)), cal)
    assert az.shape == el.shape == (3, 4)
    assert v_sensor_from_azel(az, el).shape == (3, 4, 3)


def test_radial_correction_round_trip_and_fold_over():
    c = RadialCorrection(k1=0.05, k2=-0.01, scale=1000.0)
    x, y = np.meshgrid(np.linspace(-700, 700, 31), np.linspace(-700, 700, 31))
    xc, yc = c.apply(x, y)
    xm, ym = c.invert(xc, yc)
    np.testing.assert_allclose(xm, x, atol=TOL["roundoff_amplified"])
    np.testing.assert_allclose(ym, y, atol=TOL["roundoff_amplified"])
    # Strong barrel distortion folds over beyond rho = 1/sqrt(3 |k1|): no inverse there.
    fold = RadialCorrection(k1=-0.5, scale=1.0)
    assert np.isnan(fold.invert(np.array([0.6]), np.array([0.0]))[0]).all()


def test_custom_correction_plugs_in():
    class Shift(Correction):
        def apply(self, x_m, y_m):
            return np.asarray(x_m) + 2.0, np.asarray(y_m) - 1.0

        def invert(self, x_c, y_c):
            return np.asarray(x_c) - 2.0, np.asarray(y_c) + 1.0

    cal = ImagerCalibration(fl=1000.0, x0=0.0, y0=0.0, correction=Shift())
    plain = ImagerCalibration(fl=1000.0, x0=0.0, y0=0.0)
    np.testing.assert_allclose(
        xy_to_azel(3.0, 4.0, cal), xy_to_azel(5.0, 3.0, plain), atol=TOL["roundoff"]
    )
    np.testing.assert_allclose(
        azel_to_xy(*xy_to_azel(3.0, 4.0, cal), cal), (3.0, 4.0), atol=TOL["roundoff_amplified"]
    )


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"fl": 0.0}, ValueError, r"ImagerCalibration\(\): fl is 0.0; expected a value > 0"),
        ({"fl": -5.0}, ValueError, "fl"),
        ({"x0": float("nan")}, ValueError, "x0 contains NaN"),
        ({"theta": "small"}, TypeError, "theta is str"),
        ({"correction": lambda x, y: (x, y)}, TypeError, "expected a Correction"),
    ],
)
def test_bad_calibration(kwargs, error, match):
    with pytest.raises(error, match=match):
        ImagerCalibration(**kwargs)


def test_bad_direction_shape():
    with pytest.raises(ValueError, match=r"azel_from_v_sensor\(\): v_sensor has shape \(4, 2\)"):
        azel_from_v_sensor(np.zeros((4, 2)))
