"""Eqs 3-5 (imager X, Y <-> azimuth, elevation) and eq 13 (direction of an Az/El)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.pipeline import (
    Correction,
    GridCorrection,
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
        st.builds(
            lambda seed, amplitude: GridCorrection(
                -520.0,
                -520.0,
                130.0,
                *np.random.default_rng(seed).normal(0.0, amplitude, (2, 11, 11)),
            ),
            st.integers(0, 2**32 - 1),
            st.floats(0.0, 5.0),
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


# -- the grid correction (GridCorrection) ------------------------------------------------------


def _cubic_offset(x, y):
    """An offset field that is a bicubic polynomial: a uniform cubic B-spline grid holds it
    exactly (cubic B-splines reproduce every polynomial of degree 3 per axis)."""
    u, v = x / 500.0, y / 500.0
    return (
        0.3 + 2.0 * u - 1.5 * u**2 * v + 0.7 * u**3 - 0.2 * (u * v) ** 3,
        -0.4 + 1.1 * v + 0.9 * u * v**2 - 0.6 * v**3 + 0.3 * u**3 * v,
    )


@pytest.mark.parametrize("cells", [1, 3, 8])
def test_grid_fit_holds_a_bicubic_offset_exactly(cells, rng):
    grid = GridCorrection.fit(_cubic_offset, (-512.0, 512.0), (-400.0, 380.0), cells)
    x, y = rng.uniform(-512.0, 512.0, 2000), rng.uniform(-400.0, 380.0, 2000)
    x_c, y_c = grid.apply(x, y)
    dx, dy = _cubic_offset(x, y)
    np.testing.assert_allclose(x_c - x, dx, atol=1e-9)
    np.testing.assert_allclose(y_c - y, dy, atol=1e-9)
    # beyond the grid the edge cells' cubics continue: a cubic is still held
    x, y = rng.uniform(-600.0, 600.0, 200), rng.uniform(-500.0, 450.0, 200)
    x_c, y_c = grid.apply(x, y)
    np.testing.assert_allclose((x_c - x, y_c - y), _cubic_offset(x, y), atol=1e-8)


def test_grid_inverse_is_newtons_and_refuses_a_fold(rng):
    # a smooth, strong correction (a 3% scale change and a twist) inverts to round-off...
    def offset(x, y):
        return 0.03 * x - 2e-5 * y * y, 0.03 * y + 1e-5 * x * y

    grid = GridCorrection.fit(offset, (-512.0, 512.0), (-512.0, 512.0), 8)
    x, y = rng.uniform(-512.0, 512.0, (2, 5000))
    x_m, y_m = grid.invert(*grid.apply(x, y))
    np.testing.assert_allclose(x_m, x, atol=TOL["xy_roundtrip_px"])
    np.testing.assert_allclose(y_m, y, atol=TOL["xy_roundtrip_px"])
    # ...and a correction that folds the image over (x_c = -1.5 x: orientation reversed)
    # has no measured point: NaN, not a wrong one
    folded = GridCorrection.fit(lambda x, y: (-2.5 * x, 0.0 * y), (-512, 512), (-512, 512), 2)
    x_m, _ = folded.invert(np.array([10.0, 200.0]), np.array([0.0, 30.0]))
    assert np.all(np.isnan(x_m))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dx": np.zeros((3, 8))}, "dx has shape \\(3, 8\\)"),
        ({"dy": np.zeros((8, 7))}, "expected the same grid"),
        ({"dx": np.full((8, 8), np.nan)}, "dx is not finite"),
        ({"step": 0.0}, "step"),
        ({"x_start": np.inf}, "x_start"),
    ],
)
def test_grid_correction_refuses_bad_grids(kwargs, match):
    args = {"x_start": -512.0, "y_start": -512.0, "step": 200.0,
            "dx": np.zeros((8, 8)), "dy": np.zeros((8, 8))} | kwargs  # fmt: skip
    with pytest.raises(ValueError, match=match):
        GridCorrection(**args)


def test_grid_correction_keeps_its_own_copy():
    dx = np.zeros((5, 5))
    grid = GridCorrection(0.0, 0.0, 10.0, dx, dx)
    dx[2, 2] = 1.0  # the caller's array changes; the correction does not
    assert grid.dx[2, 2] == 0.0 and not grid.dx.flags.writeable
    assert grid == GridCorrection(0.0, 0.0, 10.0, np.zeros((5, 5)), np.zeros((5, 5)))
    assert grid != GridCorrection(0.0, 0.0, 11.0, np.zeros((5, 5)), np.zeros((5, 5)))
