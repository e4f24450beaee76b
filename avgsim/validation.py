"""Boundary checks shared by every public function of avgsim.

Each check names the calling function, the argument, what it got and what it expects, so
that an error reads like ``line_segments(): fg has dtype float64; expected uint8 (an 8-bit
frame)``. Inputs are validated once, at the public boundary; inner code trusts them. No check
modifies the caller's array.
"""

import math
import numbers

import numpy as np

__all__ = [
    "ProblemsError",
    "check_finite",
    "check_frame",
    "check_integer",
    "check_rectangles",
    "describe",
    "integer_problem",
    "real_array_problem",
    "real_problem",
    "text_problem",
]


class ProblemsError(ValueError):
    """An input with problems, all found at once; ``problems`` lists each. Subclasses name
    the input (``what``): ``<where>: invalid <what> (<n> problems):`` then one line each."""

    what = "input"

    def __init__(self, where, problems):
        self.problems = list(problems)
        n = len(self.problems)
        super().__init__(
            f"{where}: invalid {self.what} ({n} problem{'s' * (n != 1)}):\n"
            + "\n".join(f"  - {p}" for p in self.problems)
        )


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


# -- problems as text ---------------------------------------------------------------------------
# For inputs checked field by field (files, commands), where the caller collects or wraps the
# reasons in its own error: each helper returns the tail of a message, ``"is float 1.5;
# expected an integer in [0, 255]"``, or None when the value is good. The caller puts the
# field's name in front (``f"parameters.rows {problem}"``).


def describe(value, *, limit=60):
    """A short description of ``value`` for an error message: ``int 5``, ``str 'abc'``.

    A long repr is cut to ``limit`` characters; an integer too long to print is described by
    its size.

    Examples
    --------
    >>> describe(5), describe("x" * 100, limit=12)
    ('int 5', "str 'xxxxxxxx...")
    """
    if isinstance(value, np.ndarray):
        return _describe(value)
    if isinstance(value, int) and value.bit_length() > 128:
        return f"{type(value).__name__} of {value.bit_length()} bits"
    try:
        text = repr(value)
    except ValueError:  # it holds an integer beyond the interpreter's limit on digits
        return f"{type(value).__name__} holding an integer too long to print"
    if len(text) > limit:
        text = text[: max(limit - 3, 1)] + "..."
    return f"{type(value).__name__} {text}"


def integer_problem(value, *, low, high):
    """Why ``value`` is not an integer in [low, high] (a bool is not), or None.

    Examples
    --------
    >>> integer_problem(1.5, low=0, high=255)
    'is float 1.5; expected an integer in [0, 255]'
    >>> integer_problem(7, low=0, high=255) is None
    True
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        return f"is {describe(value)}; expected an integer in [{low}, {high}]"
    if not low <= int(value) <= high:
        return f"is {describe(int(value))}; expected an integer in [{low}, {high}]"
    return None


def real_problem(value, *, finite=True):
    """Why ``value`` is not a real number (a bool is not; nor an integer beyond float64), or
    None. With ``finite`` NaN and infinities are refused too.

    Examples
    --------
    >>> real_problem("2.0")
    "is str '2.0'; expected a finite number"
    >>> real_problem(float("nan"), finite=False) is None
    True
    """
    expected = "a finite number" if finite else "a number"
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        return f"is {describe(value)}; expected {expected}"
    try:
        x = float(value)
    except OverflowError:
        return f"is {describe(value)}; expected {expected} that fits a 64-bit float"
    if finite and not math.isfinite(x):
        return f"is {x}; expected {expected}"
    return None


def text_problem(value, *, max_bytes=None, forbidden=""):
    """Why ``value`` is not text that UTF-8 encodes in at most ``max_bytes`` bytes without
    any character of ``forbidden``, or None.

    Examples
    --------
    >>> text_problem(5)
    'is int 5; expected a string'
    >>> text_problem("a/b", forbidden="/")
    "contains '/'; expected text without it"
    """
    if not isinstance(value, str):
        return f"is {describe(value)}; expected a string"
    try:
        size = len(value.encode("utf-8"))
    except UnicodeEncodeError:
        return f"is {describe(value)}, which UTF-8 cannot encode; expected Unicode text"
    if max_bytes is not None and size > max_bytes:
        return f"is {size} bytes of UTF-8; expected at most {max_bytes}"
    for ch in forbidden:
        if ch in value:
            return f"contains {ch!r}; expected text without it"
    return None


def real_array_problem(value, *, ndim, width=None, finite=True):
    """Why ``value`` is not an ``ndim``-dimensional array of real numbers, or None.

    ``value`` is nested lists (as TOML and JSON carry arrays), every level of one length, or
    a numpy array of integers or floats; with ``width`` a non-empty array's last axis has
    that length. Entries follow :func:`real_problem` (``finite`` likewise), so that after
    None ``np.asarray(value, np.float64)`` converts it.

    Examples
    --------
    >>> real_array_problem([[1.0, 2.0], [3.0]], ndim=2)
    'has rows of different lengths; expected a regular 2-D array'
    >>> real_array_problem([[1, 2, 3]], ndim=2, width=3) is None
    True
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            return f"is {describe(value)}; expected an array of real numbers"
        shape = value.shape
        entries = value.ravel()
        bad = np.flatnonzero(~np.isfinite(entries)) if finite and entries.size else ()
        entries = entries[bad[:1]].tolist() if len(bad) else []
        first = int(bad[0]) if len(bad) else 0
    else:
        shape, level = [], [value]
        for depth in range(ndim):
            for item in level:
                if not isinstance(item, list | tuple):
                    got = f"is {describe(value)}" if depth == 0 else f"has {describe(item)}"
                    return f"{got}; expected {ndim}-level nested lists of numbers"
            lengths = {len(item) for item in level}
            if len(lengths) > 1:
                return f"has rows of different lengths; expected a regular {ndim}-D array"
            shape.append(lengths.pop() if lengths else 0)
            level = [x for item in level for x in item]
        shape, entries, first = tuple(shape), level, 0
    if len(shape) != ndim:
        return f"has shape {shape}; expected a {ndim}-D array"
    if width is not None and shape[0] and shape[-1] != width:
        return f"has shape {shape}; expected rows of {width} numbers"
    for i, x in enumerate(entries, first):
        problem = real_problem(x, finite=finite)
        if problem:
            index = [int(k) for k in np.unravel_index(i, shape)]
            return f"has an entry at {index} that {problem}"
    return None
