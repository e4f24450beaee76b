"""The centroid bias correction: eqs 1-2's systematic error removed before eqs 3-5.

The first moment of a thresholded spot (eqs 1-2) is not the spot's centre. Its error
depends on where the spot falls on the pixel grid (the sub-pixel phase: an undersampled
spot's centroid is pulled along a periodic "S-curve"), on the spot's size and threshold
(set, in flight, by range through the OCT), and at close range on the defocused pupil
image the laser beside the lens lights unevenly (a shift of the whole spot). Seed 002's
eq 4 step corrects X, Y "for spherical lens and corner cube distortion effects"; this is
the centroid's own calibration, an extension beyond seed 002 (docs/distortion.md).

The model, per target and imager axis, at a range row: the bias of the measured centroid
as a Fourier series in its measured sub-pixel phase ``phi = x - round(x)`` (pixel centres
at integers, docs/conventions.md),

    b(phi) = c0 + sum_k a_k sin(2 pi k phi) + b_k cos(2 pi k phi),

coefficients ``[c0, a_1, b_1, a_2, b_2, ...]`` in pixels, linear in range between rows
(clamped at the ends, as the OCT). The corrected centroid is ``x - b_x(phi_x)``,
``y - b_y(phi_y)``.

Where the spots are a few pixels across (far off), the harmonics cannot follow the bias of
a thresholded moment (the LRT at 300 m: 0.068 px, 0.052 px after them). There a row may
instead calibrate a width: the flight software then centres the target's small spots by a
pixel-integrated Gaussian of that width fitted within the ROI, without the threshold
(``gaussian_centroids(..., width=)``; 0.005 px of bias at 300 m). The width is the
calibration's: a free width trades against the centre of an undersampled spot.
"""

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CENTROID_ESTIMATORS",
    "FIT_HALF_WIDTH_PX",
    "FIT_MAX_SPAN_PX",
    "MAX_BIAS_PX",
    "MAX_FIT_WIDTH_PX",
    "MAX_HARMONICS",
    "CentroidCorrection",
    "gaussian_centroids",
    "harmonic_basis",
    "peak_centroids",
]

#: The largest coefficient a correction holds, pixels: a bias of a pixel is a wrong spot,
#: not a centroid to correct.
MAX_BIAS_PX = 1.0
#: The most harmonics of the sub-pixel phase a correction holds.
MAX_HARMONICS = 4
#: The widest spot the fixed-width fit is calibrated for, pixels (sigma): wider spots keep
#: eqs 1-2 (``FIT_MAX_SPAN_PX``).
MAX_FIT_WIDTH_PX = 2.0


def harmonic_basis(phase, harmonics):
    """The model's basis at sub-pixel phases: ``[1, sin 2 pi phi, cos 2 pi phi, ...]``.

    Parameters
    ----------
    phase : (...) array_like
        Sub-pixel phases, pixels (any real: the basis has period 1).
    harmonics : int
        Harmonics of the phase, 0 to ``MAX_HARMONICS``.

    Returns
    -------
    (..., 1 + 2 harmonics) ndarray
        The basis functions at each phase.
    """
    w = 2.0 * np.pi * np.asarray(phase, np.float64)[..., None] * np.arange(1, harmonics + 1)
    out = np.empty(w.shape[:-1] + (1 + 2 * harmonics,))
    out[..., 0] = 1.0
    out[..., 1::2] = np.sin(w)
    out[..., 2::2] = np.cos(w)
    return out


@dataclass(frozen=True, eq=False)
class CentroidCorrection:
    """A target's centroid bias against range and sub-pixel phase (the module docstring).

    Parameters
    ----------
    range_m : (n,) array_like
        The rows' ranges, metres, strictly increasing.
    x, y : (n, 1 + 2 h) array_like
        Each row's coefficients ``[c0, a_1, b_1, ...]`` of the bias along imager X and Y,
        pixels; ``h`` harmonics (0 to ``MAX_HARMONICS``), each at most ``MAX_BIAS_PX``.
    fit_width_px : (n,) array_like, optional
        Each row's calibrated spot width, pixels: where it is > 0 the flight software
        centres the target's small spots there by a pixel-integrated Gaussian of that width
        (``gaussian_centroids(..., width=)``) instead of eqs 1-2 and the harmonics
        (``fit_width``); 0 (the default, every row) keeps eqs 1-2 with the correction.

    Examples
    --------
    >>> c = CentroidCorrection([10.0, 100.0], [[0.0, 0.04, 0.0]] * 2, [[0.01, 0.0, 0.0]] * 2)
    >>> x, y = c.apply(200.25, 300.0, 50.0)   # phase 0.25: the S-curve's crest
    >>> round(float(x), 6), round(float(y), 6)
    (200.21, 299.99)
    """

    range_m: np.ndarray
    x: np.ndarray
    y: np.ndarray
    fit_width_px: np.ndarray = None

    def __post_init__(self):
        r = np.array(self.range_m, np.float64)
        if r.ndim != 1 or r.size < 1 or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError(
                f"CentroidCorrection(): range_m has shape {r.shape}; expected one or more "
                f"finite ranges > 0, metres"
            )
        if np.any(np.diff(r) <= 0):
            raise ValueError("CentroidCorrection(): range_m is not strictly increasing")
        for name in ("x", "y"):
            c = np.array(getattr(self, name), np.float64)
            width = c.shape[-1] if c.ndim == 2 else 0
            if c.ndim != 2 or c.shape[0] != r.size or width % 2 != 1:
                raise ValueError(
                    f"CentroidCorrection(): {name} has shape {c.shape}; expected ({r.size}, "
                    f"1 + 2 h): one row of [c0, a_1, b_1, ...] per range"
                )
            if width > 1 + 2 * MAX_HARMONICS:
                raise ValueError(
                    f"CentroidCorrection(): {name} has {(width - 1) // 2} harmonics; expected "
                    f"at most {MAX_HARMONICS}"
                )
            if not np.all(np.isfinite(c)) or np.any(np.abs(c) > MAX_BIAS_PX):
                raise ValueError(
                    f"CentroidCorrection(): {name} has a coefficient that is not finite or "
                    f"above {MAX_BIAS_PX} px in magnitude"
                )
            c.setflags(write=False)
            object.__setattr__(self, name, c)
        if self.x.shape != self.y.shape:
            raise ValueError(
                f"CentroidCorrection(): x has shape {self.x.shape} and y {self.y.shape}; "
                f"expected the same"
            )
        r.setflags(write=False)
        object.__setattr__(self, "range_m", r)
        w = np.zeros(r.size) if self.fit_width_px is None else np.array(self.fit_width_px, float)
        if w.shape != r.shape or not np.all(np.isfinite(w) & (w >= 0) & (w <= MAX_FIT_WIDTH_PX)):
            raise ValueError(
                f"CentroidCorrection(): fit_width_px has shape {w.shape}; expected ({r.size},) "
                f"widths of 0 (eqs 1-2) or up to {MAX_FIT_WIDTH_PX} px"
            )
        w.setflags(write=False)
        object.__setattr__(self, "fit_width_px", w)

    @property
    def fits(self):
        """Whether any row centres its spots by the fixed-width fit."""
        return bool(np.any(self.fit_width_px > 0))

    def fit_width(self, range_m):
        """The fixed-width fit's width at a range, pixels, or 0 where eqs 1-2 serve.

        Between two rows that both fit, the width is linear in range; where either of
        them keeps eqs 1-2, so does the range between them (no width is interpolated from
        a row that has none). Clamped at the ends, as the coefficients.

        Parameters
        ----------
        range_m : float
            Range, metres.

        Returns
        -------
        float
        """
        r, rows, w = float(range_m), self.range_m, self.fit_width_px
        if r <= rows[0]:
            return float(w[0])
        if r >= rows[-1]:
            return float(w[-1])
        i = int(np.searchsorted(rows, r))  # rows[i - 1] < r <= rows[i]
        if r == rows[i]:
            return float(w[i])
        if w[i - 1] <= 0 or w[i] <= 0:
            return 0.0
        return float(np.interp(r, rows[i - 1 : i + 1], w[i - 1 : i + 1]))

    @property
    def harmonics(self):
        """Harmonics of the sub-pixel phase the model holds."""
        return (self.x.shape[1] - 1) // 2

    def coefficients(self, range_m):
        """The coefficients at a range: linear between rows, clamped at the ends.

        Parameters
        ----------
        range_m : float
            Range, metres.

        Returns
        -------
        cx, cy : (1 + 2 h,) ndarray
            X and Y coefficients, pixels.
        """
        r = float(range_m)
        return tuple(
            np.array([np.interp(r, self.range_m, c[:, k]) for k in range(c.shape[1])])
            for c in (self.x, self.y)
        )

    def bias(self, x, y, range_m):
        """The bias of measured centroids at a range.

        Parameters
        ----------
        x, y : array_like, broadcasting
            Measured centroids (eqs 1-2), imager pixels.
        range_m : float
            The sensor's range estimate for the target, metres.

        Returns
        -------
        bx, by : ndarray
            The bias along X and Y, pixels.
        """
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        cx, cy = self.coefficients(range_m)
        h = self.harmonics
        return harmonic_basis(x - np.round(x), h) @ cx, harmonic_basis(y - np.round(y), h) @ cy

    def apply(self, x, y, range_m):
        """Corrected centroids: the measured ones less their bias.

        Parameters
        ----------
        x, y : array_like, broadcasting
            Measured centroids (eqs 1-2), imager pixels.
        range_m : float
            The sensor's range estimate for the target, metres.

        Returns
        -------
        x, y : ndarray
            The corrected centroids, imager pixels.
        """
        bx, by = self.bias(x, y, range_m)
        return np.asarray(x, np.float64) - bx, np.asarray(y, np.float64) - by

    def __eq__(self, other):
        if type(other) is not CentroidCorrection:
            return NotImplemented
        return all(
            getattr(self, k).shape == getattr(other, k).shape
            and np.array_equal(getattr(self, k), getattr(other, k))
            for k in ("range_m", "x", "y", "fit_width_px")
        )

    __hash__ = None

    def __repr__(self):
        fits = int(np.count_nonzero(self.fit_width_px))
        return (
            f"CentroidCorrection({self.range_m.size} ranges {self.range_m[0]:g}-"
            f"{self.range_m[-1]:g} m, {self.harmonics} harmonics"
            + (f", {fits} fitted rows)" if fits else ")")
        )


#: The flight software's centroid estimators: ``"moments"``, seed 002's eqs 1-2 (the
#: reference path, with the ILOAD's centroid correction and, at the ranges it calibrates
#: one, its fixed-width fit of small spots), and ``"gaussian"``, a pixel-integrated
#: Gaussian of free width fitted about each small spot (``gaussian_centroids``).
CENTROID_ESTIMATORS = ("moments", "gaussian")
#: The fit's window: ``2 FIT_HALF_WIDTH_PX + 1`` pixels square about the spot's eqs 1-2
#: centroid (+-3 widths of the undersampled spots it is for).
FIT_HALF_WIDTH_PX = 3
#: Spots whose lit pixels span more than this many pixels along either axis keep eqs 1-2:
#: their phase bias is small, and a defocused spot is not a Gaussian.
FIT_MAX_SPAN_PX = 5
#: A fitted centre further than this from its start (pixels, along either axis) is a
#: failed fit: the start is kept.
_FIT_MAX_SHIFT_PX = 1.0
_FIT_ITERATIONS = 30


def _stacked(func, fg, bg, centres, image):
    """The exposures as (m, h, w) stacks, the centres as (n, 2) and each centre's frame
    index, checked: finite centres, one frame of the stack each."""
    fg, bg = np.asarray(fg), np.asarray(bg)
    if fg.ndim == 2:
        fg, bg = fg[None], bg[None]
    if fg.ndim != 3 or fg.shape != bg.shape:
        raise ValueError(
            f"{func}(): fg has shape {fg.shape} and bg {bg.shape}; expected (h, w) or "
            f"(m, h, w) dimensions, one shape"
        )
    c = np.asarray(centres, np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(c)):
        raise ValueError(f"{func}(): centres are not all finite")
    f = np.zeros(c.shape[0], np.int64) if image is None else np.asarray(image, np.int64)
    if f.shape != (c.shape[0],) or np.any((f < 0) | (f >= fg.shape[0])):
        raise ValueError(
            f"{func}(): image has shape {f.shape} or a frame outside 0..{fg.shape[0] - 1}; "
            f"expected one frame index per centre"
        )
    return fg, bg, c, f


def gaussian_centroids(
    fg, bg, centres, image=None, half_width=FIT_HALF_WIDTH_PX, *, width=None, neighbours=None
):
    """Spot centres by a least-squares fit of a pixel-integrated Gaussian to ``fg - bg``.

    The model of a spot's pixel ``(i, j)`` is ``N E(i; x, s) E(j; y, s) + c``, ``E`` a
    unit Gaussian of centre ``x`` and width ``s`` integrated over the pixel (edges at
    ``i +- 1/2``, docs/conventions.md), ``N`` the spot's total and ``c`` a constant. The
    width is fitted too, or held at a calibrated ``width``: an undersampled spot's free
    width trades against its centre (a 2.6-px spot at 300 m: a width 10% off moves the
    centre's RMS error from 0.02 to 0.03 px; docs/distortion.md). The model is
    fitted (Levenberg-Marquardt, unweighted) to the difference of the exposures in the
    ``(2 half_width + 1)^2`` pixels about the start, thresholded or not: the threshold that
    truncates eqs 1-2's pixels unevenly with the sub-pixel phase (their "S-curve") does not
    enter. Pixels off the frame, saturated in either exposure, or nearer another centre of
    the same frame are left out. A fit that does not converge, or that moves the centre by
    more than a pixel, gives NaN.

    Parameters
    ----------
    fg, bg : (h, w) or (m, h, w) uint8 array_like
        Exposures, DN, indexed ``[y, x]`` (a stack: one frame pair per item of ``image``).
    centres : (n, 2) array_like
        Start centres (x, y), pixels of the frame (eqs 1-2's centroids).
    image : (n,) array_like of int, optional
        The frame of the stack each centre is in (default: all in frame 0).
    half_width : int
        The window's half width, pixels.
    width : float or (n,) array_like, optional
        Each spot's Gaussian width (sigma per axis, pixels, > 0), held fixed; ``None``
        (default) fits it.
    neighbours : (k, 2) array_like, optional
        Centres (x, y) of other spots of the frame, not fitted: the pixels nearer them are
        left out as those nearer another centre are (one frame pair only).

    Returns
    -------
    xy : (n, 2) float64 ndarray
        Fitted centres, pixels (NaN where the fit failed).
    width : (n,) float64 ndarray
        Fitted (or the given) Gaussian widths, pixels (NaN where the fit failed).

    Examples
    --------
    >>> from scipy.special import erf
    >>> e = lambda u, c: 0.5 * (erf((u + 0.5 - c) / 2**0.5) - erf((u - 0.5 - c) / 2**0.5))
    >>> u = np.arange(16.0)
    >>> fg = np.rint(20 + 1000 * e(u, 7.3)[:, None] * e(u, 8.6)).astype(np.uint8)
    >>> xy, s = gaussian_centroids(fg, np.full_like(fg, 20), [[8.6, 7.3]])
    >>> np.round(xy, 2).tolist(), np.round(s, 1).tolist()
    ([[8.6, 7.3]], [1.0])
    """
    fg, bg = np.asarray(fg), np.asarray(bg)
    if fg.dtype != np.uint8 or bg.dtype != np.uint8 or fg.shape != bg.shape:
        raise ValueError(
            f"gaussian_centroids(): fg is {fg.dtype} {fg.shape} and bg {bg.dtype} "
            f"{bg.shape}; expected uint8 exposures of one shape"
        )
    fg, bg, c, f = _stacked("gaussian_centroids", fg, bg, centres, image)
    n_fit = c.shape[0]
    if neighbours is not None:
        others = np.asarray(neighbours, np.float64).reshape(-1, 2)
        if fg.shape[0] != 1 or not np.all(np.isfinite(others)):
            raise ValueError(
                f"gaussian_centroids(): neighbours go with one frame pair of finite centres; "
                f"got {fg.shape[0]} frames"
            )
        c = np.concatenate([c, others])
        f = np.concatenate([f, np.zeros(others.shape[0], np.int64)])
    half = int(half_width)
    if half < 1:
        raise ValueError(f"gaussian_centroids(): half_width is {half}; expected >= 1")
    if width is None:
        widths = np.zeros(c.shape[0])
    else:
        widths = np.asarray(width, np.float64)
        if widths.ndim == 0:
            widths = np.full(n_fit, float(widths))
        if widths.shape != (n_fit,) or not np.all(np.isfinite(widths) & (widths > 0)):
            raise ValueError(
                f"gaussian_centroids(): width is {width!r}; expected widths > 0 px, one or "
                f"one per centre"
            )
        widths = np.concatenate([widths, np.zeros(c.shape[0] - n_fit)])
    out = np.empty((c.shape[0], 6))
    from avgsim.pipeline import _kernels  # numba: compiled on the fit's first use

    _kernels.gaussian_fit(
        np.ascontiguousarray(fg), np.ascontiguousarray(bg), f,
        np.ascontiguousarray(c[:, 0]), np.ascontiguousarray(c[:, 1]), widths, n_fit,
        half, _FIT_MAX_SHIFT_PX, _FIT_ITERATIONS, out,
    )  # fmt: skip
    return out[:n_fit, :2].copy(), out[:n_fit, 2].copy()


def peak_centroids(fg, bg, centres, image=None):
    """Spot centres by three-point Gaussian interpolation about the brightest pixel.

    The brightest pixel of ``fg - bg`` within a pixel of each start, and its neighbours
    along each axis, fitted by a parabola in the logarithm (exact for a sampled Gaussian):
    ``x = i + (ln d[i-1] - ln d[i+1]) / (2 (ln d[i-1] - 2 ln d[i] + ln d[i+1]))``. NaN
    where a neighbour is not lit (``d <= 0``), is off the frame, or saturated.

    Parameters
    ----------
    fg, bg : (h, w) or (m, h, w) uint8 array_like
        Exposures, DN (as ``gaussian_centroids``).
    centres : (n, 2) array_like
        Start centres (x, y), pixels.
    image : (n,) array_like of int, optional
        The frame of the stack each centre is in (default 0).

    Returns
    -------
    xy : (n, 2) float64 ndarray
        Centres, pixels (NaN where it is not defined).

    Examples
    --------
    >>> fg = np.zeros((5, 5), np.uint8)
    >>> fg[2, 1:4] = [50, 200, 100]; fg[1:4, 2] = [100, 200, 100]
    >>> np.round(peak_centroids(fg, np.zeros_like(fg), [[2.0, 2.0]]), 3).tolist()
    [[2.167, 2.0]]
    """
    fg, bg, c, f = _stacked("peak_centroids", fg, bg, centres, image)
    h, w = fg.shape[1:]
    d = fg.astype(np.float64) - bg
    d[(fg == 255) | (bg == 255)] = np.nan
    d = np.pad(d, ((0, 0), (2, 2), (2, 2)), constant_values=np.nan)
    ix = np.rint(c[:, 0]).astype(np.int64) + 2
    iy = np.rint(c[:, 1]).astype(np.int64) + 2
    ix, iy = np.clip(ix, 1, w + 2), np.clip(iy, 1, h + 2)
    # the brightest of the 3x3 about the start
    off = np.array([(a, b) for b in (-1, 0, 1) for a in (-1, 0, 1)])
    vals = d[f[:, None], iy[:, None] + off[:, 1], ix[:, None] + off[:, 0]]
    best = np.argmax(np.nan_to_num(vals, nan=-np.inf), axis=1)
    ix, iy = ix + off[best, 0], iy + off[best, 1]
    out = np.full((c.shape[0], 2), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        for axis, (sx, sy) in enumerate(((1, 0), (0, 1))):
            lo, mid, hi = (np.log(d[f, iy + k * sy, ix + k * sx]) for k in (-1, 0, 1))
            curv = lo - 2.0 * mid + hi
            frac = (lo - hi) / (2.0 * curv)
            ok = np.isfinite(frac) & (curv < 0) & (np.abs(frac) <= 1.0)
            out[ok, axis] = ((ix, iy)[axis] - 2 + frac)[ok]
    return out
