"""Commands to the sensor and its responses: typed messages, binary and JSON forms.

Binary packet (little-endian)::

    offset  size  field
    0       2     sync 0xA5 0x5A
    2       1     message type (see TYPES)
    3       4     payload length N, bytes (uint32)
    7       N     payload: the message's fields in declaration order
    7+N     4     CRC-32 (zlib) of bytes 2 .. 7+N-1

Field encodings: ``u8 u16 u32 i64`` integers, ``f64`` IEEE doubles, ``bool`` one byte,
``str`` and ``bytes`` a uint32 length then the bytes (UTF-8 for str), ``f64[k]`` an array of
rows of k doubles: a uint32 row count then the values row by row. The JSON form is an
object with ``"type"`` (the class name) and one key per field (arrays as nested lists,
bytes as base64). ``decode(encode(m)) == m`` and ``from_json(to_json(m)) == m`` for every
message; a malformed packet raises :class:`MessageError` naming what was wrong.

Decoding checks every field against its encoding (:func:`validate` does the same for a
message built in Python): an integer is an integer (not a bool, not a float) inside its
field's range, ``f64`` a number (any IEEE double: NaN and infinities are values the binary
form carries; a command's handler decides which values it accepts), ``bool`` true/false
(one byte 0 or 1 in a packet), ``str`` text UTF-8 can encode, ``bytes`` standard padded
base64 in JSON, ``f64[k]`` a list of rows of k numbers.
"""

import base64
import json
import math
import struct
import zlib
from dataclasses import dataclass, field, fields

import numpy as np

from avgsim.pipeline.attitude import matrix_from_quaternion
from avgsim.validation import (
    describe,
    integer_problem,
    real_array_problem,
    real_problem,
    text_problem,
)

__all__ = [
    "TRACK_COLUMNS",
    "TYPES",
    "AckResponse",
    "AcquisitionCommand",
    "AcquisitionResponse",
    "DiagnosticCommand",
    "DiagnosticResponse",
    "ErrorResponse",
    "MaintenanceCommand",
    "Message",
    "MessageError",
    "ResetCommand",
    "SegmentCommand",
    "SegmentResponse",
    "SpotCommand",
    "SpotResponse",
    "StandbyCommand",
    "TargetVector",
    "TrackResponse",
    "UploadChunkCommand",
    "UploadEndCommand",
    "decode",
    "encode",
    "from_json",
    "to_json",
    "validate",
]

SYNC = b"\xa5\x5a"
_HEADER = struct.Struct("<2sBI")


class MessageError(ValueError):
    """A packet or JSON message that cannot be decoded."""


def _f(kind, default=None):
    """A message field with its wire encoding."""
    if default is None:
        return field(metadata={"kind": kind})
    return field(default_factory=default, metadata={"kind": kind})


@dataclass(eq=False)
class Message:
    """Base of all commands and responses."""

    TYPE = 0

    def __eq__(self, other):
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True):
                    return False
            elif isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
                continue
            elif a != b:
                return False
        return True

    __hash__ = None


# -- commands (host -> sensor) ----------------------------------------------------------------


@dataclass(eq=False)
class StandbyCommand(Message):
    """Enter Standby: lasers off, no imaging."""

    TYPE = 0x01


@dataclass(eq=False)
class SpotCommand(Message):
    """Enter Spot mode with every laser and imager setting given (seed 002).

    Parameters
    ----------
    fg_power : float
        Foreground laser power, W (f64).
    bg_power : float
        Background laser power, W (f64).
    exposure : float
        Exposure time, s (f64).
    threshold : int
        Pixel Intensity Threshold, DN (u8).
    """

    TYPE = 0x02
    fg_power: float = _f("f64")  # foreground laser power, W
    bg_power: float = _f("f64")  # background laser power, W
    exposure: float = _f("f64")  # s
    threshold: int = _f("u8")  # Pixel Intensity Threshold, DN


@dataclass(eq=False)
class AcquisitionCommand(Message):
    """Enter Acquisition mode with a range estimate (settings come from the OCT).

    Parameters
    ----------
    range_estimate : float
        Range to the target, m (f64): the OCT row and the range gate it selects.
    """

    TYPE = 0x03
    range_estimate: float = _f("f64")


@dataclass(eq=False)
class SegmentCommand(SpotCommand):
    """Enter Segment mode (raw line segments reported), with the Spot-mode settings: the
    parameters and packet fields of :class:`SpotCommand`."""

    TYPE = 0x04


@dataclass(eq=False)
class DiagnosticCommand(Message):
    """Enter Diagnostic mode: imager and processing health each cycle."""

    TYPE = 0x05


@dataclass(eq=False)
class ResetCommand(Message):
    """Reboot the AP or the whole sensor; activates a staged ILOAD.

    Parameters
    ----------
    scope : int
        0 reboots the AP, 1 the whole sensor (u8).
    """

    TYPE = 0x06
    scope: int = _f("u8")


@dataclass(eq=False)
class MaintenanceCommand(Message):
    """Enter Maintenance mode to upload a new ILOAD."""

    TYPE = 0x07


@dataclass(eq=False)
class UploadChunkCommand(Message):
    """One chunk of an ILOAD image, at a byte offset (Maintenance mode only).

    Parameters
    ----------
    offset : int
        Where the chunk starts in the image, bytes (u32); chunks come in order.
    data : bytes
        The chunk's bytes.
    """

    TYPE = 0x08
    offset: int = _f("u32")
    data: bytes = _f("bytes")


@dataclass(eq=False)
class UploadEndCommand(Message):
    """End of upload: total length and CRC-32 of the image; verified, then staged.

    Parameters
    ----------
    length : int
        Total length of the uploaded image, bytes (u32).
    crc32 : int
        CRC-32 (zlib) of the whole image (u32).
    """

    TYPE = 0x09
    length: int = _f("u32")
    crc32: int = _f("u32")


# -- responses (sensor -> host) -----------------------------------------------------------------


@dataclass(eq=False)
class AckResponse(Message):
    """A command was accepted.

    Parameters
    ----------
    time : float
        Sensor time of the response, s (f64).
    command : int
        ``TYPE`` of the accepted command (u8).
    mode : str
        The sensor's mode after the command (a ``Mode`` value).
    """

    TYPE = 0x81
    time: float = _f("f64")
    command: int = _f("u8")  # TYPE of the command
    mode: str = _f("str")  # mode after the command


@dataclass(eq=False)
class ErrorResponse(Message):
    """A command was refused, or a packet could not be decoded; nothing changed.

    Parameters
    ----------
    time : float
        Sensor time of the response, s (f64).
    command : int
        ``TYPE`` of the refused command, 0 when it could not be decoded (u8).
    reason : str
        Why it was refused.
    """

    TYPE = 0x82
    time: float = _f("f64")
    command: int = _f("u8")  # TYPE of the command (0 when it could not be decoded)
    reason: str = _f("str")


#: Columns of SpotResponse.spots.
SPOT_COLUMNS = ("n_pixels", "sum_i", "x", "y", "azimuth", "elevation")


@dataclass(eq=False)
class SpotResponse(Message):
    """Spot mode, 5 Hz: up to 20 spots by decreasing size and the cluster centroid.

    Parameters
    ----------
    time : float
        Sensor time of the exposure, s (f64).
    spots : (m, 6) float ndarray
        One row per spot, columns ``SPOT_COLUMNS``: pixel count, sum of intensities (DN),
        X and Y centroid (pixels, imager frame), azimuth and elevation (rad, sensor frame;
        docs/conventions.md).
    cluster : (1, 6) float ndarray
        The Spot Cluster Centroid (seed 002, eqs 6-12) in the same columns, except that
        the second is the mean pixel intensity (eq 8), DN.
    """

    TYPE = 0x83
    time: float = _f("f64")
    # SPOT_COLUMNS per spot, and one row of eqs 6-12 for the cluster
    spots: np.ndarray = _f("f64[6]", lambda: np.zeros((0, 6)))  # noqa: RUF009
    cluster: np.ndarray = _f("f64[6]", lambda: np.zeros((0, 6)))  # noqa: RUF009


@dataclass(eq=False)
class AcquisitionResponse(Message):
    """Acquisition mode, 5 Hz: spot and tracking status, no target vectors.

    Parameters
    ----------
    time : float
        Sensor time of the exposure, s (f64).
    range_estimate : float
        The range the cycle searched about, m (f64).
    n_spots : int
        Spots found in the frame, those on a saturated background excluded (u16).
    srt_found, lrt_found : bool
        Whether the Short and the Long Range Target were recognised.
    srt_status, lrt_status : str
        Each target's search outcome: ``"found"``, ``"not searched"`` or why it was not
        found.
    """

    TYPE = 0x84
    time: float = _f("f64")
    range_estimate: float = _f("f64")
    n_spots: int = _f("u16")
    srt_found: bool = _f("bool")
    lrt_found: bool = _f("bool")
    srt_status: str = _f("str")
    lrt_status: str = _f("str")


#: Columns of TrackResponse.targets, one row per target (row 0 SRT, row 1 LRT).
TRACK_COLUMNS = (
    "found",
    "confidence",
    "range",
    "azimuth",
    "elevation",
    "q1",
    "q2",
    "q3",
    "q4",
    "tolerance_angle",
    "n_spots",
)


@dataclass(frozen=True)
class TargetVector:
    """One target's row of a TrackResponse, by name (TRACK_COLUMNS; angles in radians).

    ``check_lost(n_reflectors)``: found from three spots of a four-reflector target (no
    check reflector, no tolerance angle; docs/flight-sensor.md, "Three of four").

    Parameters
    ----------
    found : bool
        Whether the target was solved this report.
    confidence : bool
        The Pattern Confidence flag.
    range : float
        Range to the target origin, ``|t_sensor|``, m; NaN when not found.
    azimuth, elevation : float
        Line of sight to the target origin, rad, sensor frame (seed 002, eq 23;
        docs/conventions.md); NaN when not found.
    quaternion : (4,) float ndarray
        ``(q1, q2, q3, q4)`` of the target-to-sensor rotation (seed 002, eq 21;
        avgsim.pipeline.attitude); NaN when not found.
    tolerance_angle : float
        The check reflector's Spot Tolerance Angle, rad; NaN when solved without one.
    n_spots : int
        Spots the pose was solved from; 0 when not found.
    """

    found: bool
    confidence: bool
    range: float
    azimuth: float
    elevation: float
    quaternion: np.ndarray  # (q1, q2, q3, q4), avgsim.pipeline.attitude
    tolerance_angle: float
    n_spots: int

    def row(self):
        """This vector as its TrackResponse row.

        Returns
        -------
        (11,) float64 ndarray
            The row in ``TRACK_COLUMNS`` order; ``found``, ``confidence`` as 0/1.
        """
        return np.array(
            [
                float(self.found),
                float(self.confidence),
                self.range,
                self.azimuth,
                self.elevation,
                *np.asarray(self.quaternion, float),
                self.tolerance_angle,
                float(self.n_spots),
            ]
        )

    def check_lost(self, n_reflectors):
        """Whether the target was solved without its check reflector.

        Parameters
        ----------
        n_reflectors : int
            The target's reflector count (3 or 4).

        Returns
        -------
        bool
            True when the row is found, ``n_reflectors`` is 4 and the row used 3 spots.
        """
        return bool(self.found and n_reflectors == 4 and self.n_spots == 3)

    @property
    def R_sensor_target(self):
        """(3, 3) float ndarray: the attitude of ``quaternion`` as a rotation matrix,
        target frame to sensor frame (docs/conventions.md)."""
        return matrix_from_quaternion(self.quaternion)


#: The row of a target that is not found: no pose (NaN), no spots.
TargetVector.NOT_FOUND = TargetVector(
    False, False, math.nan, math.nan, math.nan, np.full(4, math.nan), math.nan, 0
)
TargetVector.NOT_FOUND.quaternion.setflags(write=False)  # shared: nobody may change it


@dataclass(eq=False)
class TrackResponse(Message):
    """Track mode, 5 Hz: a 6-DOF target vector per tracked target.

    ``srt`` / ``lrt`` / ``target(role)`` read a row by name (``TargetVector``).

    Parameters
    ----------
    time : float
        Sensor time of the report (the second exposure of the averaged pair), s (f64).
    targets : (2, 11) float ndarray
        One row per target, row 0 the SRT, row 1 the LRT, columns ``TRACK_COLUMNS``:
        found and Pattern Confidence (0/1), range (m), azimuth and elevation (rad, sensor
        frame), the eq 21 quaternion ``q1..q4``, the Spot Tolerance Angle (rad) and the
        spots used; see ``TargetVector``.
    """

    TYPE = 0x85
    time: float = _f("f64")
    targets: np.ndarray = _f("f64[11]", lambda: np.zeros((2, 11)))  # noqa: RUF009

    @classmethod
    def of(cls, time, srt, lrt):
        """A TrackResponse from its two targets' vectors, by name.

        Parameters
        ----------
        time : float
            The response's time, s.
        srt, lrt : TargetVector
            Each target's row (``TargetVector.NOT_FOUND`` for one not found).

        Returns
        -------
        TrackResponse
        """
        return cls(time=time, targets=np.stack([srt.row(), lrt.row()]))

    def target(self, role):
        """The row of one target, by name.

        Parameters
        ----------
        role : str
            ``"srt"`` (row 0) or ``"lrt"`` (row 1).

        Returns
        -------
        TargetVector
            The row's fields; ``n_spots`` 0 where the row holds NaN.

        Raises
        ------
        ValueError
            For any other ``role``.
        """
        rows = {"srt": 0, "lrt": 1}
        if role not in rows:
            raise ValueError(f"TrackResponse.target(): role is {role!r}; expected 'srt' or 'lrt'")
        r = np.asarray(self.targets, float)[rows[role]]
        return TargetVector(
            found=bool(r[0] > 0),
            confidence=bool(r[1] > 0),
            range=float(r[2]),
            azimuth=float(r[3]),
            elevation=float(r[4]),
            quaternion=r[5:9].copy(),
            tolerance_angle=float(r[9]),
            n_spots=int(r[10]) if np.isfinite(r[10]) else 0,
        )

    @property
    def srt(self):
        """TargetVector: the Short Range Target's row (``target("srt")``)."""
        return self.target("srt")

    @property
    def lrt(self):
        """TargetVector: the Long Range Target's row (``target("lrt")``)."""
        return self.target("lrt")


@dataclass(eq=False)
class SegmentResponse(Message):
    """Segment mode: the raw line-segment packets.

    Parameters
    ----------
    time : float
        Sensor time of the exposure, s (f64).
    segments : (m, 5) float ndarray
        One row per segment (``SEGMENT_DTYPE``): row Y and first and last X (pixel
        indices, inclusive), sum of intensities (DN) and sum of X times intensity
        (pixel DN).
    """

    TYPE = 0x86
    time: float = _f("f64")
    segments: np.ndarray = _f("f64[5]", lambda: np.zeros((0, 5)))  # noqa: RUF009


@dataclass(eq=False)
class DiagnosticResponse(Message):
    """Diagnostic mode: imager and processing health.

    Parameters
    ----------
    time : float
        Sensor time of the exposure, s (f64).
    cycles : int
        Imaging cycles before this one since start-up or the last Reset (u32).
    fg_mean, bg_mean : float
        Mean of the foreground and the background frame, DN (f64).
    saturated : int
        Pixels at 255 DN in either frame (u32).
    lit : int
        Pixels lit at the current threshold: those in the line segments (u32).
    iload : str
        Name of the active ILOAD.
    iload_crc32 : int
        CRC-32 (zlib) of the active ILOAD's binary image (u32).
    """

    TYPE = 0x87
    time: float = _f("f64")
    cycles: int = _f("u32")
    fg_mean: float = _f("f64")  # mean DN of the foreground frame
    bg_mean: float = _f("f64")
    saturated: int = _f("u32")  # pixels at 255 in either frame
    lit: int = _f("u32")  # lit pixels at the current threshold
    iload: str = _f("str")  # active ILOAD name
    iload_crc32: int = _f("u32")


TYPES = {
    cls.TYPE: cls
    for cls in (
        StandbyCommand,
        SpotCommand,
        AcquisitionCommand,
        SegmentCommand,
        DiagnosticCommand,
        ResetCommand,
        MaintenanceCommand,
        UploadChunkCommand,
        UploadEndCommand,
        AckResponse,
        ErrorResponse,
        SpotResponse,
        AcquisitionResponse,
        TrackResponse,
        SegmentResponse,
        DiagnosticResponse,
    )
}
_BY_NAME = {cls.__name__: cls for cls in TYPES.values()}
_SCALAR = {"u8": "<B", "u16": "<H", "u32": "<I", "i64": "<q", "f64": "<d", "bool": "<?"}
_INTEGER_RANGE = {"u8": (0, 2**8 - 1), "u16": (0, 2**16 - 1), "u32": (0, 2**32 - 1),
                  "i64": (-(2**63), 2**63 - 1)}  # fmt: skip
_MAX_LENGTH = 2**32 - 1  # str, bytes and array row counts: a uint32


def _field_problem(kind, value):
    """Why ``value`` does not fit a field of encoding ``kind``, or None."""
    if kind in _INTEGER_RANGE:
        low, high = _INTEGER_RANGE[kind]
        return integer_problem(value, low=low, high=high)
    if kind == "f64":
        return real_problem(value, finite=False)
    if kind == "bool":
        if isinstance(value, bool | np.bool_):
            return None
        return f"is {describe(value)}; expected true or false"
    if kind == "str":
        return text_problem(value, max_bytes=_MAX_LENGTH)
    if kind == "bytes":
        if not isinstance(value, bytes | bytearray):
            return f"is {describe(value)}; expected bytes"
        if len(value) > _MAX_LENGTH:
            return f"has {len(value)} bytes; expected at most {_MAX_LENGTH}"
        return None
    k = int(kind[4:-1])
    problem = real_array_problem(value, ndim=2, width=k, finite=False)
    if problem is None and len(value) > _MAX_LENGTH:
        problem = f"has {len(value)} rows; expected at most {_MAX_LENGTH}"
    return problem


def validate(message):
    """Check every field of a message against its wire encoding (the module docstring).

    The Sensor runs this on every command it is handed.

    Parameters
    ----------
    message : Message
        A command or response built in Python.

    Raises
    ------
    MessageError
        Naming the first field that does not fit.
    TypeError
        For an object that is not an avgsim message.
    """
    cls = type(message)
    if cls not in _BY_NAME.values():
        raise TypeError(f"validate(): {cls.__name__} is not an avgsim message")
    for f in fields(cls):
        kind = f.metadata["kind"]
        problem = _field_problem(kind, getattr(message, f.name))
        if problem:
            raise MessageError(f"validate(): {cls.__name__}.{f.name} {problem} ({kind})")


def encode(message):
    """The binary packet of a message (see the module docstring).

    Parameters
    ----------
    message : Message
        One of the message types of ``TYPES``.

    Returns
    -------
    bytes
        Sync, type, payload length, payload and CRC-32.

    Raises
    ------
    TypeError
        For an object that is not an avgsim message.
    ValueError
        For a field whose value does not fit its encoding.
    """
    if not isinstance(message, Message) or type(message) not in TYPES.values():
        raise TypeError(f"encode(): {type(message).__name__} is not an avgsim message")
    out = bytearray()
    for f in fields(message):
        kind = f.metadata["kind"]
        value = getattr(message, f.name)
        try:
            if kind in _SCALAR:
                out += struct.pack(_SCALAR[kind], value)
            elif kind in ("str", "bytes"):
                raw = value.encode("utf-8") if kind == "str" else bytes(value)
                out += struct.pack("<I", len(raw)) + raw
            else:
                k = int(kind[4:-1])
                arr = np.asarray(value, "<f8").reshape(-1, k)
                out += struct.pack("<I", arr.shape[0]) + arr.tobytes()
        except (struct.error, ValueError, TypeError) as e:
            raise ValueError(
                f"encode(): {type(message).__name__}.{f.name} = {value!r} does not fit {kind}: {e}"
            ) from None
    head = _HEADER.pack(SYNC, message.TYPE, len(out))
    body = head[2:] + out
    return head + bytes(out) + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def decode(packet):
    """The message of a binary packet.

    Parameters
    ----------
    packet : bytes-like
        One whole packet, as ``encode`` writes it.

    Returns
    -------
    Message
        The message of the packet's type, arrays as float64 ndarrays.

    Raises
    ------
    MessageError
        For anything malformed (sync, length, CRC, type, a field), naming it.
    """
    packet = bytes(packet)
    if len(packet) < _HEADER.size + 4:
        raise MessageError(f"decode(): packet of {len(packet)} bytes is shorter than a header")
    sync, mtype, n = _HEADER.unpack_from(packet)
    if sync != SYNC:
        raise MessageError(f"decode(): sync is {sync.hex()}; expected {SYNC.hex()}")
    if len(packet) != _HEADER.size + n + 4:
        raise MessageError(
            f"decode(): packet has {len(packet)} bytes; its header announces {_HEADER.size + n + 4}"
        )
    (crc,) = struct.unpack_from("<I", packet, _HEADER.size + n)
    if zlib.crc32(packet[2 : _HEADER.size + n]) & 0xFFFFFFFF != crc:
        raise MessageError("decode(): CRC-32 mismatch")
    cls = TYPES.get(mtype)
    if cls is None:
        raise MessageError(f"decode(): unknown message type 0x{mtype:02x}")
    payload = packet[_HEADER.size : _HEADER.size + n]
    pos = 0
    values = {}
    try:
        for f in fields(cls):
            kind = f.metadata["kind"]
            if kind == "bool":
                (byte,) = struct.unpack_from("<B", payload, pos)
                if byte > 1:
                    raise MessageError(
                        f"decode(): {cls.__name__}.{f.name} is byte {byte}; expected 0 or 1 (bool)"
                    )
                values[f.name] = bool(byte)
                pos += 1
            elif kind in _SCALAR:
                (values[f.name],) = struct.unpack_from(_SCALAR[kind], payload, pos)
                pos += struct.calcsize(_SCALAR[kind])
            elif kind in ("str", "bytes"):
                (m,) = struct.unpack_from("<I", payload, pos)
                raw = payload[pos + 4 : pos + 4 + m]
                if len(raw) != m:
                    raise MessageError(f"decode(): {cls.__name__}.{f.name} is truncated")
                values[f.name] = raw.decode("utf-8") if kind == "str" else bytes(raw)
                pos += 4 + m
            else:
                k = int(kind[4:-1])
                (rows,) = struct.unpack_from("<I", payload, pos)
                size = 8 * k * rows
                if pos + 4 + size > len(payload):
                    raise MessageError(f"decode(): {cls.__name__}.{f.name} is truncated")
                arr = np.frombuffer(payload, "<f8", k * rows, pos + 4).reshape(rows, k)
                values[f.name] = arr.astype(np.float64)
                pos += 4 + size
    except struct.error:
        raise MessageError(f"decode(): {cls.__name__} payload is truncated") from None
    except UnicodeDecodeError:
        raise MessageError(f"decode(): {cls.__name__} has a text field that is not UTF-8") from None
    if pos != len(payload):
        raise MessageError(f"decode(): {len(payload) - pos} extra bytes after {cls.__name__}")
    return cls(**values)


def to_json(message):
    """The JSON form of a message.

    Parameters
    ----------
    message : Message
        A command or response.

    Returns
    -------
    str
        A JSON object: ``"type"`` (the class name) and one key per field (arrays as
        nested lists, bytes as base64).
    """
    out = {"type": type(message).__name__}
    for f in fields(message):
        v = getattr(message, f.name)
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, bytes):
            v = base64.b64encode(v).decode("ascii")
        out[f.name] = v
    return json.dumps(out)


def from_json(text):
    """The message of a JSON form.

    Every field is checked against its encoding (the module docstring): ``{"type":
    "SpotCommand", "threshold": "9", ...}`` is refused, not converted.

    Parameters
    ----------
    text : str
        A JSON object as ``to_json`` writes it, with exactly the type's fields.

    Returns
    -------
    Message
        The message named by ``"type"``.

    Raises
    ------
    MessageError
        Naming what was wrong (not JSON, unknown type, missing or unknown fields, a field
        that does not fit its encoding).
    """
    try:
        data = json.loads(text)
    except RecursionError:
        raise MessageError("from_json(): not JSON that can be read: nested too deeply") from None
    except (ValueError, TypeError) as e:  # json.JSONDecodeError is a ValueError
        raise MessageError(f"from_json(): not JSON: {e}") from None
    if not isinstance(data, dict):
        raise MessageError(
            f"from_json(): the JSON is {describe(data)}; expected an object with 'type' one of "
            f"{sorted(_BY_NAME)}"
        )
    name = data.get("type")
    if not isinstance(name, str) or name not in _BY_NAME:
        got = "missing" if "type" not in data else describe(name)
        raise MessageError(
            f"from_json(): 'type' is {got}; expected an object with 'type' one of "
            f"{sorted(_BY_NAME)}"
        )
    cls = _BY_NAME[name]
    kinds = {f.name: f.metadata["kind"] for f in fields(cls)}
    unknown = set(data) - set(kinds) - {"type"}
    missing = set(kinds) - set(data)
    if unknown or missing:
        parts = [f"unknown fields {sorted(unknown)}"] * bool(unknown)
        parts += [f"no {sorted(missing)}"] * bool(missing)
        raise MessageError(
            f"from_json(): {cls.__name__} has {' and '.join(parts)}; expected exactly the "
            f"fields {sorted(kinds)}"
        )
    values = {}
    for field_name, kind in kinds.items():
        v = data[field_name]
        problem = None
        if kind == "bytes":
            v, problem = _from_base64(v)
        if problem is None:
            problem = _field_problem(kind, v)
        if problem:
            raise MessageError(f"from_json(): {cls.__name__}.{field_name} {problem} ({kind})")
        if kind == "f64":
            v = float(v)
        elif kind.startswith("f64["):
            v = np.asarray(v, np.float64).reshape(-1, int(kind[4:-1]))
        values[field_name] = v
    return cls(**values)


def _from_base64(text):
    """``(bytes, None)`` for base64 as to_json() writes it (standard alphabet, padded), else
    ``(None, problem)``."""
    if not isinstance(text, str):
        return None, f"is {describe(text)}; expected a base64 string"
    try:
        raw = base64.b64decode(text, validate=True)
    except ValueError as e:  # binascii.Error, and non-ASCII text
        return None, f"is {describe(text)}, not base64 ({e}); expected standard padded base64"
    if base64.b64encode(raw).decode("ascii") != text:
        return None, f"is {describe(text)}, not canonical base64; expected standard padded base64"
    return raw, None
