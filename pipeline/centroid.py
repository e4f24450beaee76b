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
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_BIAS_PX", "MAX_HARMONICS", "CentroidCorrection", "harmonic_basis"]

#: The largest coefficient a correction holds, pixels: a bias of a pixel is a wrong spot,
#: not a centroid to correct.
MAX_BIAS_PX = 1.0
#: The most harmonics of the sub-pixel phase a correction holds.
MAX_HARMONICS = 4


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
            for k in ("range_m", "x", "y")
        )

    __hash__ = None

    def __repr__(self):
        return (
            f"CentroidCorrection({self.range_m.size} ranges {self.range_m[0]:g}-"
            f"{self.range_m[-1]:g} m, {self.harmonics} harmonics)"
        )
