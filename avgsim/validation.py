"""Boundary checks shared by every public function of avgsim.

Each check names the calling function, the argument, what it got and what it expects, so
that an error reads like ``line_segments(): fg has dtype float64; expected uint8 (an 8-bit
frame)``. Inputs are validated once, at the public boundary; inner code trusts them. No check
modifies the caller's array.

Inputs read key by key (configuration, sensor and scene descriptions, ILOADs, calibration
plans) declare their scalar keys as a schema, ``{key: Field(...)}``, read with
:func:`read_table` (or checked on an object with :func:`value_problems`); every problem is
collected as ``"<dotted path> <problem>"`` (docs/validation.md, "One validation style").
"""

import dataclasses
import errno
import math
import numbers
import os
import stat
from collections.abc import Callable, Mapping
from dataclasses import KW_ONLY, dataclass
from types import MappingProxyType

import numpy as np

__all__ = [
    "MAX_DATA_FILE_BYTES",
    "MAX_TEXT_FILE_BYTES",
    "REQUIRED",
    "Field",
    "InputFileError",
    "ProblemsError",
    "Replaceable",
    "check_finite",
    "check_frame",
    "check_input_file",
    "check_integer",
    "check_rectangles",
    "dataclass_default",
    "dataclass_schema",
    "describe",
    "integer_problem",
    "key_path",
    "read_input_file",
    "read_table",
    "real_array_problem",
    "real_problem",
    "text_problem",
    "value_problems",
]


class Replaceable:
    """A dataclass's ``replace``: a copy with some fields changed, through its constructor
    (a class that validates on construction validates the copy)."""

    def replace(self, **changes):
        """A copy with some fields changed.

        Parameters
        ----------
        **changes
            New values of fields, by name (the class's Parameters).

        Returns
        -------
        object
            The copy, of this class.
        """
        return dataclasses.replace(self, **changes)


#: The largest text file a reader takes, bytes (a TOML description, configuration, ILOAD,
#: Target Matrix or plan, a trajectory CSV, a camera model, a JSON record): the largest
#: shipped is 0.1 MiB.
MAX_TEXT_FILE_BYTES = 64 * 2**20
#: The largest data file a reader takes, bytes (a frame, a layer file, a sweep's NetCDF): a
#: 4096 x 4096 frame is 16 MiB, a 1024 x 1024 layer file of ten float32 layers 40 MiB.
MAX_DATA_FILE_BYTES = 2**30


class InputFileError(OSError):
    """A path that names no regular file within a reader's size bound: a device, a FIFO,
    a socket, or a file over the bound. An ``OSError`` whose ``strerror`` says which, so
    that a reader's ``except OSError`` reports it like any file it cannot read."""


def _not_regular(mode):
    if stat.S_ISDIR(mode):
        return None
    for test, kind in (
        (stat.S_ISFIFO, "a FIFO (a named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return kind
    return None if stat.S_ISREG(mode) else "not a regular file"


def _check_stat(st, path, max_bytes):
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(errno.EISDIR, "is a folder; expected a file", os.fspath(path))
    kind = _not_regular(st.st_mode)
    if kind is not None:
        raise InputFileError(
            errno.EINVAL, f"is {kind}, not a regular file; expected a file", os.fspath(path)
        )
    if st.st_size > max_bytes:
        raise InputFileError(
            errno.EFBIG,
            f"is {st.st_size} bytes; expected a file of at most {max_bytes} bytes",
            os.fspath(path),
        )


def check_input_file(path, max_bytes=MAX_TEXT_FILE_BYTES):
    """Check that ``path`` names a regular file of at most ``max_bytes``, before a library
    that opens it by name reads it (mrcal, OpenEXR, NetCDF).

    Nothing is opened: a device such as /dev/zero, which would be read until memory runs
    out, and a FIFO nobody writes, which would block forever, are refused by their kind.

    Parameters
    ----------
    path : path-like
        The file.
    max_bytes : int
        The largest size taken (``MAX_TEXT_FILE_BYTES``, ``MAX_DATA_FILE_BYTES``).

    Raises
    ------
    FileNotFoundError, PermissionError, NotADirectoryError
        As ``os.stat`` raises them.
    IsADirectoryError
        For a folder.
    InputFileError
        For a device, FIFO or socket, or a file over ``max_bytes``.
    ValueError
        For a path with a NUL character.
    """
    _check_stat(os.stat(path), path, max_bytes)


def read_input_file(path, max_bytes=MAX_TEXT_FILE_BYTES, *, head=None):
    """The bytes of the regular file ``path``, read only once it is known to be one of at
    most ``max_bytes`` (``check_input_file``; checked again on the open file, so that one
    swapped for a FIFO meanwhile cannot block, and read no further than the bound).

    Parameters
    ----------
    path : path-like
        The file.
    max_bytes : int
        The largest size taken.
    head : int, optional
        Read only the first ``head`` bytes (a magic number).

    Returns
    -------
    bytes

    Raises
    ------
    OSError, ValueError
        As ``check_input_file``.

    Examples
    --------
    >>> try:
    ...     read_input_file("/dev/zero")
    ... except OSError as e:
    ...     print(e.strerror)
    is a character device, not a regular file; expected a file
    """
    check_input_file(path, max_bytes)
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0)
    fd = os.open(path, flags)
    with open(fd, "rb", closefd=True) as f:
        st = os.fstat(f.fileno())
        _check_stat(st, path, max_bytes)
        if head is not None:
            return f.read(int(head))
        # in buffers of the file's size, then of 1 MiB should it grow: never the bound's
        chunks, total, want = [], 0, st.st_size + 1
        while total <= max_bytes:
            chunk = f.read(min(want, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total, want = total + len(chunk), 1 << 20
        data = b"".join(chunks)
    if len(data) > max_bytes:  # it grew while it was read
        raise InputFileError(
            errno.EFBIG, f"holds over {max_bytes} bytes; expected at most that", os.fspath(path)
        )
    return data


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


def _integers(low, high):
    """What an integer in [low, high] is called (either bound None: unbounded)."""
    if low is not None and high is not None:
        return f"an integer in [{low}, {high}]"
    if low is not None:
        return f"an integer >= {low}"
    return "an integer" if high is None else f"an integer <= {high}"


def integer_problem(value, *, low=None, high=None):
    """Why ``value`` is not an integer in [low, high] (a bool is not), or None; a bound
    left None is open.

    Examples
    --------
    >>> integer_problem(1.5, low=0, high=255)
    'is float 1.5; expected an integer in [0, 255]'
    >>> integer_problem(7, low=0, high=255) is None
    True
    >>> integer_problem(2, low=4)
    'is int 2; expected an integer >= 4'
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        return f"is {describe(value)}; expected {_integers(low, high)}"
    if (low is not None and int(value) < low) or (high is not None and int(value) > high):
        return f"is {describe(int(value))}; expected {_integers(low, high)}"
    return None


def real_problem(value, *, finite=True, low=None, high=None, low_open=False, high_open=False):
    """Why ``value`` is not a real number (a bool is not; nor an integer beyond float64), or
    None. With ``finite`` NaN and infinities are refused too; with ``low`` or ``high`` a
    value outside [low, high] (``low_open``, ``high_open``: that end excluded).

    Bounds read ``expected >= a``, ``expected > a``, ``expected at most b`` and
    ``expected < b``.

    Examples
    --------
    >>> real_problem("2.0")
    "is str '2.0'; expected a finite number"
    >>> real_problem(float("nan"), finite=False) is None
    True
    >>> real_problem(-1.0, low=0.5), real_problem(0, low=0, low_open=True)
    ('is -1.0; expected >= 0.5', 'is 0; expected > 0')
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
    if low is not None and (x < low or (low_open and x == low)):
        return f"is {_shown(value)}; expected {'>' if low_open else '>='} {low:g}"
    if high is not None and (x > high or (high_open and x == high)):
        return f"is {_shown(value)}; expected {'<' if high_open else 'at most'} {high:g}"
    return None


def _shown(value, limit=60):
    """``repr(value)``, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: max(limit - 3, 1)] + "..."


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


# -- schemas: one declarative style for inputs read key by key -----------------------------------
# A boundary declares its scalar keys as a schema, ``{key: Field(...)}``, and reads a table
# against it with read_table (or checks an object's attributes with value_problems). Every
# problem is a line ``"<dotted path> <tail>"``, the tail a Field's problem(); structured parts
# (arrays, tables of tables, files) and cross-field rules stay code that appends to the same
# problems list. docs/validation.md, "One validation style".


class _Required:
    """The default of a key that must be given (``REQUIRED``)."""

    def __repr__(self):
        return "REQUIRED"


#: The default of a Field that has none: read_table reports the key missing.
REQUIRED = _Required()

_KINDS = {
    bool: "true or false",
    int: "an integer",
    float: "a finite number",
    str: "a string",
    dict: "a table",
}


@dataclass(frozen=True)
class Field:
    """One scalar key of a schema: its kind, default, bounds or choices, unit and meaning.

    Parameters
    ----------
    kind : type
        ``bool``, ``int``, ``float`` (finite; an integer is read as the nearest float),
        ``str`` or ``dict`` (a table, whose keys its reader checks).
    default : object
        The value of a key left out; ``REQUIRED`` (the default): the key must be given.
    low, high : float or int, optional
        Bounds of an ``int`` or ``float`` (inclusive unless ``low_open``/``high_open``).
    low_open, high_open : bool
        Exclude that bound (``float`` only).
    choices : tuple or callable, optional
        The values allowed, or a function returning them (read when checked: a table
        another module fills).
    optional : bool
        None is a valid value (a setting left unset).
    max_bytes : int, optional
        A ``str``'s largest UTF-8 size, bytes.
    forbidden : str
        Characters a ``str`` may not hold.
    unit : str
        The unit, for help and generated files (``"m"``, ``"deg"``).
    help : str
        What the key means, for help and generated files.

    Examples
    --------
    >>> Field(int, 8, low=0, high=255).problem(1.5)
    'is float 1.5; expected an integer in [0, 255]'
    >>> Field(float, low=0.5, high=64.0).problem(-1.0)
    'is -1.0; expected >= 0.5'
    >>> Field(str, "a", choices=("a", "b")).problem("c")
    "is 'c'; expected one of a, b"
    """

    kind: type
    default: object = REQUIRED
    _: KW_ONLY
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple | Callable | None = None
    optional: bool = False
    max_bytes: int | None = None
    forbidden: str = ""
    unit: str = ""
    help: str = ""

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise TypeError(f"Field(): kind is {self.kind!r}; expected one of {tuple(_KINDS)}")

    def options(self):
        """The values allowed.

        Returns
        -------
        tuple or None
            ``choices`` (called, when it is a function); None when any value of the kind is.
        """
        if self.choices is None:
            return None
        return tuple(self.choices() if callable(self.choices) else self.choices)

    def expected(self):
        """What a value must be, as the end of a sentence.

        Returns
        -------
        str
            ``"a finite number"``, ``"an integer in [0, 255]"``, ``"one of a, b"``...
        """
        if self.options() is not None:
            return f"one of {', '.join(map(str, self.options()))}"
        if self.kind is int:
            return _integers(self.low, self.high)
        return _KINDS[self.kind]

    def problem(self, value):
        """Why ``value`` cannot be this key's, or None.

        Parameters
        ----------
        value : object
            The value given.

        Returns
        -------
        str or None
            The tail of a message, ``"is float 1.5; expected an integer in [0, 255]"``
            (the caller puts the key's path in front), or None when it is good.
        """
        if value is None and self.optional:
            return None
        if self.kind in (bool, dict):
            ok = isinstance(value, self.kind)
            problem = None if ok else f"is {describe(value)}; expected {_KINDS[self.kind]}"
        elif self.kind is int:
            problem = integer_problem(value, low=self.low, high=self.high)
        elif self.kind is float:
            problem = real_problem(
                value, low=self.low, high=self.high, low_open=self.low_open,
                high_open=self.high_open,
            )  # fmt: skip
        else:
            problem = text_problem(value, max_bytes=self.max_bytes, forbidden=self.forbidden)
        options = self.options()
        if problem is None and options is not None and value not in options:
            problem = f"is {_shown(value)}; expected {self.expected()}"
        return problem

    def load(self, value):
        """A good value as it is kept: an ``int`` or ``float`` as that Python type.

        Parameters
        ----------
        value : object
            A value ``problem`` found good.

        Returns
        -------
        object
            ``int(value)``, ``float(value)``, or ``value`` itself.
        """
        if value is None or self.kind not in (int, float):
            return value
        return self.kind(value)

    @property
    def metadata(self):
        """The key as dataclass field metadata (``dataclass_field``).

        Returns
        -------
        mappingproxy
            ``field`` (this Field), ``help``, ``unit``, ``low``, ``high``, ``optional`` and
            ``choices`` (a function returning the values allowed, or None).
        """
        return MappingProxyType(
            {
                "field": self,
                "help": self.help,
                "unit": self.unit,
                "low": self.low,
                "high": self.high,
                "optional": self.optional,
                "choices": None if self.choices is None else self.options,
            }
        )

    def dataclass_field(self):
        """A dataclass field of this key: its default and ``metadata``.

        Returns
        -------
        dataclasses.Field
            For a dataclass attribute, ``x: float = Field(float, 1.0, ...).dataclass_field()``.
        """
        if self.default is REQUIRED:
            return dataclasses.field(metadata=self.metadata)
        return dataclasses.field(default=self.default, metadata=self.metadata)


def dataclass_schema(cls):
    """The schema of a dataclass whose fields declare their keys as Fields
    (``Field.dataclass_field``).

    Parameters
    ----------
    cls : type
        A dataclass.

    Returns
    -------
    dict of str to Field
        Each field with a Field in its metadata, in declaration order (the others, such as
        arrays its code checks, are left out).
    """
    return {
        f.name: f.metadata["field"]
        for f in dataclasses.fields(cls)
        if isinstance(f.metadata.get("field"), Field)
    }


def key_path(where, key):
    """The dotted path of ``key`` in the table at ``where`` (``""``: the top level).

    Examples
    --------
    >>> key_path("camera", "f_number"), key_path("", "seed")
    ('camera.f_number', 'seed')
    """
    return f"{where}.{key}" if where else str(key)


def _unknown_key(key, where, known):
    place = f"in [{where}]" if where else "at the top level"
    return f"unknown key {key!r} {place}; known: {sorted(known)}"


def read_table(schema, table, problems, where="", *, others=()):
    """The values of ``table`` read against ``schema``, every problem appended to
    ``problems`` as ``"<path> <problem>"``.

    Parameters
    ----------
    schema : mapping of str to Field
        The table's scalar keys.
    table : object
        The table read (a dict; anything else is a problem).
    problems : list of str
        Where each problem goes: an unknown key (named with the known ones), a missing
        required key, a value a Field refuses.
    where : str
        The table's dotted path (``"camera"``, ``"laser.850"``); ``""`` the top level.
    others : iterable of str
        The table's other keys, which the caller reads itself (arrays, tables, files):
        known, not read.

    Returns
    -------
    dict or None
        Every key of ``schema`` with a good value: the one given (``Field.load``), or the
        default of one left out; a key with a problem is left out. None when ``table`` is
        not a table.

    Examples
    --------
    >>> problems = []
    >>> read_table({"n": Field(int, 1, low=0, high=9)}, {"n": 12, "m": 0}, problems, "t")
    {}
    >>> problems
    ["unknown key 'm' in [t]; known: ['n']", 't.n is int 12; expected an integer in [0, 9]']
    """
    if not isinstance(table, dict):
        problems.append(f"{where or 'the input'} is {describe(table)}; expected a table")
        return None
    known = (*schema, *others)
    problems.extend(_unknown_key(k, where, known) for k in table if k not in known)
    values = {}
    for key, spec in schema.items():
        path = key_path(where, key)
        if key not in table:
            if spec.default is REQUIRED:
                problems.append(f"{path} is missing; expected {spec.expected()}")
            else:
                values[key] = spec.default
            continue
        problem = spec.problem(table[key])
        if problem:
            problems.append(f"{path} {problem}")
        else:
            values[key] = spec.load(table[key])
    return values


def value_problems(schema, values, where=""):
    """The problems of values already set (an object's attributes, keyword arguments),
    checked against ``schema``.

    Parameters
    ----------
    schema : mapping of str to Field
        The keys checked.
    values : mapping or object
        Each key's value: ``values[key]``, or ``getattr(values, key)`` of an object.
    where : str
        The dotted path of the keys' table (``""``: none).

    Returns
    -------
    list of str
        ``"<path> <problem>"`` for each key a Field refuses (empty when all are good).
    """
    get = values.__getitem__ if isinstance(values, Mapping) else lambda k: getattr(values, k)
    out = []
    for key, spec in schema.items():
        problem = spec.problem(get(key))
        if problem:
            out.append(f"{key_path(where, key)} {problem}")
    return out


def dataclass_default(cls, name):
    """The default of the dataclass ``cls``'s field ``name`` (a schema refers to it, rather
    than repeating the number).

    Parameters
    ----------
    cls : type
        A dataclass.
    name : str
        One of its fields.

    Returns
    -------
    object
        The field's default, or a fresh value of its ``default_factory``.
    """
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"dataclass_default(): {cls.__name__}.{name} has no default")
