"""Imager X, Y to sensor azimuth and elevation (seed 002, eqs 3-5), and back.

Eq 3 removes the image plane's offset and small roll misalignment, eq 4 applies the
distortion correction (f, g), eq 5 turns corrected pixels into azimuth and elevation. The
equations are implemented exactly as printed; docs/conventions.md spells out what they imply
(the sensor-frame direction of a pixel is proportional to (FL, -Y_C, -X_C): a mirrored
image).
"""

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from avgsim.validation import check_finite

__all__ = [
    "Correction",
    "GridCorrection",
    "IdentityCorrection",
    "ImagerCalibration",
    "RadialCorrection",
    "azel_from_v_sensor",
    "azel_to_xy",
    "v_sensor_from_azel",
    "xy_to_azel",
]


class Correction(ABC):
    """A distortion correction of eq 4: ``(X_M, Y_M) -> (X_C, Y_C)`` in pixels, and back.

    Subclasses implement both directions on broadcasting arrays; ``invert(*apply(x, y))``
    must return ``(x, y)``. Plug one into :class:`ImagerCalibration`.
    """

    @abstractmethod
    def apply(self, x_m, y_m):
        """Corrected pixel coordinates (X_C, Y_C) of measured ones (X_M, Y_M).

        Parameters
        ----------
        x_m, y_m : array_like, broadcasting
            Measured imager coordinates after eq 3 (relative to the optical centre, derolled),
            pixels.

        Returns
        -------
        x_c, y_c : ndarray
            Corrected imager coordinates, pixels; the broadcast shape of the inputs.
        """

    @abstractmethod
    def invert(self, x_c, y_c):
        """Measured pixel coordinates (X_M, Y_M) whose correction is (X_C, Y_C).

        Parameters
        ----------
        x_c, y_c : array_like, broadcasting
            Corrected imager coordinates, pixels.

        Returns
        -------
        x_m, y_m : ndarray
            Measured imager coordinates (relative to the optical centre, derolled), pixels;
            the broadcast shape of the inputs.
        """


class IdentityCorrection(Correction):
    """No distortion correction: X_C = X_M, Y_C = Y_M."""

    def apply(self, x_m, y_m):
        """Corrected pixel coordinates: the measured ones unchanged.

        Parameters
        ----------
        x_m, y_m : array_like
            Measured imager coordinates after eq 3, pixels.

        Returns
        -------
        x_c, y_c : ndarray
            ``x_m, y_m`` as float64 arrays, pixels.
        """
        return np.asarray(x_m, np.float64), np.asarray(y_m, np.float64)

    def invert(self, x_c, y_c):
        """Measured pixel coordinates: the corrected ones unchanged.

        Parameters
        ----------
        x_c, y_c : array_like
            Corrected imager coordinates, pixels.

        Returns
        -------
        x_m, y_m : ndarray
            ``x_c, y_c`` as float64 arrays, pixels.
        """
        return np.asarray(x_c, np.float64), np.asarray(y_c, np.float64)

    def __eq__(self, other):
        return type(other) is IdentityCorrection

    def __hash__(self):
        return hash(IdentityCorrection)

    def __repr__(self):
        return "IdentityCorrection()"


@dataclass(frozen=True)
class RadialCorrection(Correction):
    """Polynomial radial correction about the optical centre.

    ``(X_C, Y_C) = (X_M, Y_M) * (1 + k1 rho^2 + k2 rho^4 + k3 rho^6)`` with
    ``rho^2 = (X_M^2 + Y_M^2) / scale^2``. The inverse is solved by Newton's method on rho; a
    point where the polynomial is not invertible (it folds over) maps to NaN.

    Parameters
    ----------
    k1, k2, k3 : float
        Radial coefficients, dimensionless.
    scale : float
        Normalising radius, pixels (the focal length is the usual choice).
    """

    k1: float
    k2: float = 0.0
    k3: float = 0.0
    scale: float = 3643.0

    def __post_init__(self):
        for name in ("k1", "k2", "k3"):
            check_finite("RadialCorrection", name, getattr(self, name))
        check_finite("RadialCorrection", "scale", self.scale, positive=True)

    def _factor(self, rho2):
        return 1.0 + rho2 * (self.k1 + rho2 * (self.k2 + rho2 * self.k3))

    def apply(self, x_m, y_m):
        """Corrected pixel coordinates ``(X_M, Y_M) * (1 + k1 rho^2 + k2 rho^4 + k3 rho^6)``.

        Parameters
        ----------
        x_m, y_m : array_like, broadcasting
            Measured imager coordinates after eq 3 (relative to the optical centre), pixels.

        Returns
        -------
        x_c, y_c : ndarray
            Corrected imager coordinates, pixels; the broadcast shape of the inputs.
        """
        x_m = np.asarray(x_m, np.float64)
        y_m = np.asarray(y_m, np.float64)
        s = self._factor((x_m * x_m + y_m * y_m) / self.scale**2)
        return x_m * s, y_m * s

    def invert(self, x_c, y_c):
        """Measured pixel coordinates of corrected ones, by Newton's method on rho.

        Parameters
        ----------
        x_c, y_c : array_like, broadcasting
            Corrected imager coordinates (relative to the optical centre), pixels.

        Returns
        -------
        x_m, y_m : ndarray
            Measured imager coordinates, pixels; the broadcast shape of the inputs. NaN where
            the polynomial is not invertible (it folds over).
        """
        x_c = np.asarray(x_c, np.float64)
        y_c = np.asarray(y_c, np.float64)
        rho_c = np.hypot(x_c, y_c) / self.scale
        rho = rho_c.copy()
        for _ in range(50):
            r2 = rho * rho
            g = rho * self._factor(r2) - rho_c
            dg = 1.0 + r2 * (3.0 * self.k1 + r2 * (5.0 * self.k2 + r2 * 7.0 * self.k3))
            rho = rho - g / dg
        r2 = rho * rho
        dg = 1.0 + r2 * (3.0 * self.k1 + r2 * (5.0 * self.k2 + r2 * 7.0 * self.k3))
        ok = (np.abs(rho * self._factor(r2) - rho_c) <= 1e-13 * (1.0 + rho_c)) & (dg > 0)
        s = np.where(rho_c > 0, rho / np.where(rho_c > 0, rho_c, 1.0), 1.0)
        s = np.where(ok, s, np.nan)
        return x_c * s, y_c * s


#: The uniform cubic B-spline's four weights as polynomials of t in [0, 1):
#: ``[1, t, t^2, t^3] @ _BSPLINE``, and their derivatives ``[1, t, t^2] @ _DBSPLINE``.
_BSPLINE = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]]) / 6.0
_DBSPLINE = np.array([[-3, 0, 3, 0], [6, -12, 6, 0], [-3, 9, -9, 3]]) / 6.0


def _bspline_weights(u, n):
    """Uniform cubic B-spline: first control point and weights (and their derivatives).

    ``u`` is the coordinate in cells from the grid's start; the segment is clipped to the
    ``n`` control points, so that beyond the grid the edge segment's cubic continues.
    """
    k = np.clip(np.floor(u), 0, n - 4).astype(np.int64)
    t = (u - k)[..., None] ** np.arange(4)
    return k, t @ _BSPLINE, t[..., :3] @ _DBSPLINE


def _bspline_basis(u, n):
    """The (len(u), n) matrix of the n uniform cubic B-splines at ``u`` (cells)."""
    k, w, _ = _bspline_weights(np.asarray(u, np.float64), n)
    b = np.zeros((len(u), n))
    rows = np.arange(len(u))[:, None]
    np.add.at(b, (rows, k[:, None] + np.arange(4)), w)
    return b


@dataclass(frozen=True, eq=False)
class GridCorrection(Correction):
    """A 2-D correction over the imager: ``(X_C, Y_C) = (X_M, Y_M) + (dx, dy)(X_M, Y_M)``.

    ``dx`` and ``dy`` are uniform bicubic B-splines (tensor products of cubic B-splines)
    whose control points lie on a square grid of ``step`` pixels; the grid's cells cover the
    imager from ``(x_start, y_start)``, eq 3's coordinates (relative to the optical centre).
    Such a grid follows any smooth lens, tangential and thin-prism terms included, where
    eq 4's radial polynomial cannot. Beyond the grid the edge cells' cubics continue. The
    inverse is solved by Newton's method; a point where it does not converge maps to NaN.

    Parameters
    ----------
    x_start, y_start : float
        Where the grid's first cell starts, pixels, eq 3's coordinates (X_M, Y_M).
    step : float
        The cell size, pixels.
    dx, dy : (ny, nx) array_like
        Control points of the X and Y offsets, pixels; at least 4 x 4 (a grid of
        ``nx - 3`` by ``ny - 3`` cells).

    Examples
    --------
    >>> g = GridCorrection(-512.0, -512.0, 256.0, np.full((7, 7), 0.5), np.zeros((7, 7)))
    >>> [float(v) for v in g.apply(10.0, 20.0)]   # a constant shift
    [10.5, 20.0]
    """

    x_start: float
    y_start: float
    step: float
    dx: np.ndarray
    dy: np.ndarray

    def __post_init__(self):
        for name in ("x_start", "y_start"):
            check_finite("GridCorrection", name, getattr(self, name))
        check_finite("GridCorrection", "step", self.step, positive=True)
        for name in ("dx", "dy"):
            a = np.array(getattr(self, name), np.float64)
            if a.ndim != 2 or min(a.shape) < 4:
                raise ValueError(
                    f"GridCorrection(): {name} has shape {a.shape}; expected (ny, nx) control "
                    f"points, at least 4 x 4"
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"GridCorrection(): {name} is not finite everywhere")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.dx.shape != self.dy.shape:
            raise ValueError(
                f"GridCorrection(): dx has shape {self.dx.shape} and dy {self.dy.shape}; "
                f"expected the same grid"
            )
        # both grids flat, for one gather of each point's 4 x 4 control points
        nx = self.dx.shape[1]
        offsets = (np.arange(4)[:, None] * nx + np.arange(4)).ravel()
        object.__setattr__(self, "_flat", np.stack([self.dx.ravel(), self.dy.ravel()]))
        object.__setattr__(self, "_offsets", offsets)

    @classmethod
    def fit(cls, offset, x_range, y_range, cells, *, samples=4):
        """The grid of ``cells`` cells on the longer side fitted to an offset by least squares.

        Parameters
        ----------
        offset : callable
            ``offset(x_m, y_m) -> (dx, dy)`` on (n,) arrays: the correction to follow,
            pixels; finite over the ranges.
        x_range, y_range : (2,) float
            The area to cover, eq 3's coordinates, pixels (the imager's edges).
        cells : int
            Cells along the longer side (at least 1).
        samples : int
            Samples per cell and axis the fit uses.

        Returns
        -------
        GridCorrection
            The fitted grid.

        Raises
        ------
        ValueError
            For an offset that is not finite at every sample.
        """
        (x0, x1), (y0, y1) = sorted(map(float, x_range)), sorted(map(float, y_range))
        step = max(x1 - x0, y1 - y0) / int(cells)
        nx, ny = (int(np.ceil((hi - lo) / step - 1e-9)) + 3 for lo, hi in ((x0, x1), (y0, y1)))
        xs = np.linspace(x0, x1, samples * (nx - 3) + 1)
        ys = np.linspace(y0, y1, samples * (ny - 3) + 1)
        xx, yy = np.meshgrid(xs, ys)
        dx, dy = (
            np.asarray(v, np.float64).reshape(xx.shape) for v in offset(xx.ravel(), yy.ravel())
        )
        if not (np.all(np.isfinite(dx)) and np.all(np.isfinite(dy))):
            raise ValueError(
                "GridCorrection.fit(): the offset is not finite at every sample; expected a "
                "correction defined over the whole area (a lens that inverts over the imager)"
            )
        bx = np.linalg.pinv(_bspline_basis((xs - x0) / step, nx))
        by = np.linalg.pinv(_bspline_basis((ys - y0) / step, ny))
        return cls(x0, y0, step, by @ dx @ bx.T, by @ dy @ bx.T)

    def _evaluate(self, x_m, y_m, jacobian=False):
        """Offsets at (X_M, Y_M): [dx, dy], with the Jacobian [dx, dx_x, dx_y, dy, dy_x, dy_y]."""
        ny, nx = self.dx.shape
        kx, wx, dwx = _bspline_weights((x_m - self.x_start) / self.step, nx)
        ky, wy, dwy = _bspline_weights((y_m - self.y_start) / self.step, ny)
        patch = self._flat[:, (ky * nx + kx)[..., None] + self._offsets]  # (2, ..., 16)
        w = (wy[..., :, None] * wx[..., None, :]).reshape(*wx.shape[:-1], 16)
        if not jacobian:
            dx, dy = np.sum(patch * w, axis=-1)
            return [dx, dy]
        w_x = (wy[..., :, None] * dwx[..., None, :]).reshape(w.shape) / self.step
        w_y = (dwy[..., :, None] * wx[..., None, :]).reshape(w.shape) / self.step
        v, v_x, v_y = (np.sum(patch * q, axis=-1) for q in (w, w_x, w_y))
        return [v[0], v_x[0], v_y[0], v[1], v_x[1], v_y[1]]

    def apply(self, x_m, y_m):
        """Corrected pixel coordinates ``(X_M, Y_M) + (dx, dy)(X_M, Y_M)``.

        Parameters
        ----------
        x_m, y_m : array_like, broadcasting
            Measured imager coordinates after eq 3 (relative to the optical centre), pixels.

        Returns
        -------
        x_c, y_c : ndarray
            Corrected imager coordinates, pixels; the broadcast shape of the inputs.
        """
        x_m, y_m = np.broadcast_arrays(np.asarray(x_m, np.float64), np.asarray(y_m, np.float64))
        dx, dy = self._evaluate(x_m, y_m)
        return x_m + dx, y_m + dy

    def invert(self, x_c, y_c):
        """Measured pixel coordinates of corrected ones, by Newton's method.

        Parameters
        ----------
        x_c, y_c : array_like, broadcasting
            Corrected imager coordinates (relative to the optical centre), pixels.

        Returns
        -------
        x_m, y_m : ndarray
            Measured imager coordinates, pixels; the broadcast shape of the inputs. NaN where
            Newton's method does not converge (a correction that folds over).
        """
        x_c, y_c = np.broadcast_arrays(np.asarray(x_c, np.float64), np.asarray(y_c, np.float64))
        dx, dy = self._evaluate(x_c, y_c)
        x, y = x_c - dx, y_c - dy  # the first fixed-point step: Newton from there
        tol = 1e-9 * (1.0 + np.hypot(x_c, y_c))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for _ in range(20):  # quadratic convergence: 2-4 steps for a lens
                dx, dxx, dxy, dy, dyx, dyy = self._evaluate(x, y, jacobian=True)
                fx, fy = x + dx - x_c, y + dy - y_c
                a, b, c, d = 1.0 + dxx, dxy, dyx, 1.0 + dyy
                det = a * d - b * c
                if np.all(np.hypot(fx, fy) <= tol):
                    break
                x = x - (d * fx - b * fy) / det
                y = y - (a * fy - c * fx) / det
            else:
                dx, dxx, dxy, dy, dyx, dyy = self._evaluate(x, y, jacobian=True)
                fx, fy = x + dx - x_c, y + dy - y_c
                det = (1.0 + dxx) * (1.0 + dyy) - dxy * dyx
            ok = (np.hypot(fx, fy) <= tol) & (det > 0)
        return np.where(ok, x, np.nan), np.where(ok, y, np.nan)

    def __eq__(self, other):
        if type(other) is not GridCorrection:
            return NotImplemented
        return (self.x_start, self.y_start, self.step) == (
            other.x_start,
            other.y_start,
            other.step,
        ) and all(np.array_equal(getattr(self, k), getattr(other, k)) for k in ("dx", "dy"))

    __hash__ = None

    def __repr__(self):
        ny, nx = self.dx.shape
        return (
            f"GridCorrection(x_start={self.x_start!r}, y_start={self.y_start!r}, "
            f"step={self.step!r}, {ny} x {nx} control points)"
        )


@dataclass(frozen=True)
class ImagerCalibration:
    """The imager calibration that eqs 3-5 use (part of the ILOAD).

    The defaults describe an illustrative AVGS-like imager: 1024x1024 pixels and a 16 degree
    field of view, FL = 512 / tan(8 deg) = 3643 px (the real AVGS values are not public).

    Parameters
    ----------
    fl : float
        Focal length FL, pixels.
    x0, y0 : float
        Optical centre (X_0, Y_0), imager pixels (docs/conventions.md: pixel (0, 0) is centred
        at (0, 0), so the centre of a 1024-pixel axis is 511.5).
    theta : float
        Small image-plane roll misalignment, radians.
    correction : Correction
        Eq 4's distortion correction (f, g); identity by default.
    """

    fl: float = 3643.0
    x0: float = 511.5
    y0: float = 511.5
    theta: float = 0.0
    correction: Correction = field(default_factory=IdentityCorrection)

    def __post_init__(self):
        check_finite("ImagerCalibration", "fl", self.fl, positive=True)
        for name in ("x0", "y0", "theta"):
            check_finite("ImagerCalibration", name, getattr(self, name))
        if not isinstance(self.correction, Correction):
            raise TypeError(
                f"ImagerCalibration(): correction is {type(self.correction).__name__}; expected "
                f"a Correction (e.g. IdentityCorrection() or RadialCorrection(k1=...))"
            )


def xy_to_azel(x, y, calibration):
    """Azimuth and elevation of imager pixel coordinates (seed 002, eqs 3-5).

    Parameters
    ----------
    x, y : array_like, broadcasting
        Imager coordinates, pixels (X along a row, Y the row index).
    calibration : ImagerCalibration
        The imager's FL, optical centre, roll and distortion correction.

    Returns
    -------
    az, el : ndarray
        Azimuth and elevation in the sensor frame, radians (docs/conventions.md).

    Examples
    --------
    >>> cal = ImagerCalibration(fl=1000.0, x0=0.0, y0=0.0)
    >>> az, el = xy_to_azel(0.0, -1000.0, cal)        # Y_C = -FL: 45 degrees of azimuth
    >>> float(np.degrees(az)), float(el)
    (45.0, 0.0)
    """
    c = calibration
    dx = np.asarray(x, np.float64) - c.x0
    dy = np.asarray(y, np.float64) - c.y0
    cos_t, sin_t = np.cos(c.theta), np.sin(c.theta)
    x_m = cos_t * dx - sin_t * dy  # eq 3
    y_m = sin_t * dx + cos_t * dy
    x_c, y_c = c.correction.apply(x_m, y_m)  # eq 4
    az = np.arctan2(-y_c, c.fl)  # eq 5 (FL > 0, so this is atan(-Y_C / FL))
    el = np.arctan2(x_c, np.hypot(y_c, c.fl))
    return az, el


def azel_to_xy(az, el, calibration):
    """Imager pixel coordinates of an azimuth and elevation: the inverse of eqs 3-5.

    Parameters
    ----------
    az, el : array_like, broadcasting
        Sensor-frame azimuth and elevation, radians, each inside (-pi/2, pi/2).
    calibration : ImagerCalibration
        The imager's FL, optical centre, roll and distortion correction.

    Returns
    -------
    x, y : ndarray
        Imager coordinates, pixels; the broadcast shape of ``az, el``.
    """
    c = calibration
    az = np.asarray(az, np.float64)
    el = np.asarray(el, np.float64)
    y_c = -c.fl * np.tan(az)  # eq 5 solved for Y_C, then X_C
    x_c = np.tan(el) * np.hypot(y_c, c.fl)
    x_m, y_m = c.correction.invert(x_c, y_c)  # eq 4 undone
    cos_t, sin_t = np.cos(c.theta), np.sin(c.theta)
    x = cos_t * x_m + sin_t * y_m + c.x0  # eq 3 undone (its matrix is a rotation)
    y = -sin_t * x_m + cos_t * y_m + c.y0
    return x, y


def v_sensor_from_azel(az, el):
    """Unit sensor-frame direction of an azimuth and elevation (seed 002, eq 13).

    Parameters
    ----------
    az, el : array_like, broadcasting
        Sensor-frame azimuth and elevation, radians.

    Returns
    -------
    v_sensor : (..., 3) ndarray
        ``(cos El cos Az, cos El sin Az, -sin El)``: +X boresight, +Y positive azimuth,
        +Z down.
    """
    az = np.asarray(az, np.float64)
    el = np.asarray(el, np.float64)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], axis=-1)


def azel_from_v_sensor(v_sensor):
    """Azimuth and elevation of sensor-frame directions (seed 002, eq 23).

    Parameters
    ----------
    v_sensor : (..., 3) array_like
        Directions or points in the sensor frame, any length.

    Returns
    -------
    az, el : (...) ndarray
        ``az = atan2(v_y, v_x)``, ``el = asin(-v_z / |v|)``, radians, sensor frame.
    """
    v = np.asarray(v_sensor, np.float64)
    if v.shape[-1:] != (3,):
        raise ValueError(f"azel_from_v_sensor(): v_sensor has shape {v.shape}; expected (..., 3)")
    norm = np.linalg.norm(v, axis=-1)
    return np.arctan2(v[..., 1], v[..., 0]), np.arcsin(-v[..., 2] / norm)
