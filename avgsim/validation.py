"""Boundary checks shared by every public function of avgsim.

Each check names the calling function, the argument, what it got and what it expects, so
that an error reads like ``line_segments(): fg has dtype float64; expected uint8 (an 8-bit
frame)``. Inputs are validated once, at the public boundary; inner code trusts them. No check
modifies the caller's array.
"""

import numbers

import numpy as np

__all__ = ["check_finite", "check_frame", "check_integer", "check_rectangles"]


def _describe(value):
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape} and dtype {value.dtype}"
    return f"{type(value).__name__} {value!r}"


def check_frame(func, name, frame, *, dtype=np.uint8):
    """Return ``frame`` as a C-contiguous 2-D array of ``dtype``, or raise.

    Raises TypeError for a non-array or a wrong dtype (frames are never converted silently)
    and ValueError for a wrong number of dimensions or an empty frame.
    """
    if not isinstance(frame, np.ndarray):
        raise TypeError(
            f"{func}(): {name} is {_describe(frame)}; expected a 2-D numpy array of "
            f"{np.dtype(dtype)}"
        )
    if frame.dtype != dtype:
        raise TypeError(
            f"{func}(): {name} has dtype {frame.dtype}; expected {np.dtype(dtype)} "
            f"(an 8-bit frame as the imager reads it out)"
        )
    if frame.ndim != 2:
        raise ValueError(
            f"{func}(): {name} has shape {frame.shape}; expected a 2-D frame (rows, columns)"
        )
    if frame.size == 0:
        raise ValueError(f"{func}(): {name} has shape {frame.shape}; expected a non-empty frame")
    return np.ascontiguousarray(frame)


def check_integer(func, name, value, *, low=None, high=None):
    """Return ``value`` as a Python int inside [low, high], or raise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{func}(): {name} is {_describe(value)}; expected an integer")
    value = int(value)
    if (low is not None and value < low) or (high is not None and value > high):
        lo = "-inf" if low is None else low
        hi = "inf" if high is None else high
        raise ValueError(f"{func}(): {name} is {value}; expected an integer in [{lo}, {hi}]")
    return value


def check_finite(func, name, value, *, positive=False, nonnegative=False):
    """Return ``value`` as a float64 array (or scalar) with only finite entries, or raise
    (also when ``positive`` and not all > 0, or ``nonnegative`` and not all >= 0)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{func}(): {name} is {_describe(value)}; expected real numbers") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{func}(): {name} contains NaN or infinity; expected finite numbers")
    if positive and not np.all(arr > 0):
        raise ValueError(f"{func}(): {name} is {value!r}; expected a value > 0")
    if nonnegative and not np.all(arr >= 0):
        raise ValueError(f"{func}(): {name} is {value!r}; expected a value >= 0")
    return arr[()] if arr.ndim == 0 else arr


def check_rectangles(func, name, rects, shape):
    """Return rectangles as an (n, 4) int64 array ``(x_min, y_min, x_max, y_max)``, or raise.

    Bounds are inclusive pixel indices (docs/conventions.md); every rectangle must lie inside
    a frame of ``shape`` (rows, columns) and have ``min <= max`` on both axes.
    """
    try:
        arr = np.asarray(rects)
    except ValueError:
        arr = None
    if arr is not None and arr.size == 0:
        return np.zeros((0, 4), dtype=np.int64)
    if arr is None or arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(
            f"{func}(): {name} has shape {getattr(arr, 'shape', '?')}; expected a sequence of "
            f"(x_min, y_min, x_max, y_max) rectangles, shape (n, 4)"
        )
    if not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"{func}(): {name} has dtype {arr.dtype}; expected integer pixel indices")
    arr = arr.astype(np.int64)
    rows, cols = shape
    for i, (x0, y0, x1, y1) in enumerate(arr):
        if x0 > x1 or y0 > y1:
            raise ValueError(
                f"{func}(): {name}[{i}] = {tuple(int(v) for v in (x0, y0, x1, y1))} has min > "
                f"max; expected x_min <= x_max and y_min <= y_max (inclusive bounds)"
            )
        if x0 < 0 or y0 < 0 or x1 >= cols or y1 >= rows:
            raise ValueError(
                f"{func}(): {name}[{i}] = {tuple(int(v) for v in (x0, y0, x1, y1))} lies outside "
                f"the {cols}x{rows} frame; expected 0 <= x <= {cols - 1} and 0 <= y <= {rows - 1}"
            )
    return arr
