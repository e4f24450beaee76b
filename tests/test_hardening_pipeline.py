"""Hardened inputs of the flight pipeline: commands (JSON and packets), ILOAD TOML, PNG and
npy frames.

Every bad input gets its module's own error (MessageError, IloadError, FrameError) naming what
was wrong and what is expected. The property tests mutate valid inputs and judge each outcome
by the rules restated here (``_fits``, ``_BASE64``, the type classes of the shipped ILOAD's
values), not by the decoders themselves.
"""

import base64
import json
import math
import re
import struct
import tomllib
import tracemalloc
import zlib
from dataclasses import fields
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avgsim.pipeline import messages as msg
from avgsim.pipeline.frames import MAX_SIDE, FrameError, read_frame
from avgsim.pipeline.iload import Iload, IloadError, spot_iload
from avgsim.pipeline.sensor import Sensor
from helpers import toml_text

IL = spot_iload()
PROPERTY = settings(max_examples=150, deadline=None)
SHIPPED = {
    name: resources.files("avgsim.pipeline").joinpath(f"data/{name}").read_text()
    for name in ("iload_oe.toml", "iload_spots.toml")
}

# -- the documented rules, restated -------------------------------------------------------------

_B64 = "[A-Za-z0-9+/]"
#: Standard padded base64 as b64encode writes it: the unused low bits before '=' are zero.
_BASE64 = re.compile(rf"(?:{_B64}{{4}})*(?:{_B64}[AQgw]==|{_B64}{{2}}[AEIMQUYcgkosw048]=)?")
#: Integers from here up round to infinity as a float64 (the largest double is 2^1024 - 2^971).
_FLOAT_OVERFLOW = 2**1024 - 2**970
_WIDTH = {"u8": (0, 2**8), "u16": (0, 2**16), "u32": (0, 2**32), "i64": (-(2**63), 2**63)}


def _integer(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _fits(kind, v):
    """Whether JSON value ``v`` is a valid field of encoding ``kind`` (messages docstring)."""
    if kind in _WIDTH:
        low, end = _WIDTH[kind]
        return _integer(v) and low <= v < end
    if kind == "f64":
        return isinstance(v, float) or (_integer(v) and abs(v) < _FLOAT_OVERFLOW)
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str) and not any(0xD800 <= ord(c) <= 0xDFFF for c in v)
    if kind == "bytes":
        return isinstance(v, str) and _BASE64.fullmatch(v) is not None
    k = int(kind[4:-1])
    return isinstance(v, list) and all(
        isinstance(row, list) and len(row) == k and all(_fits("f64", x) for x in row) for row in v
    )


def _kinds(cls):
    return {f.name: f.metadata["kind"] for f in fields(cls)}


def _decodes(obj):
    """Whether the JSON object ``obj`` is a message: a known type, exactly its fields, each
    fitting its encoding."""
    if not isinstance(obj, dict):
        return False
    name = obj.get("type")
    cls = {c.__name__: c for c in msg.TYPES.values()}.get(name) if isinstance(name, str) else None
    if cls is None:
        return False
    kinds = _kinds(cls)
    return set(obj) == {"type", *kinds} and all(_fits(k, obj[n]) for n, k in kinds.items())


def _same_field(kind, decoded, sent):
    """A decoded field against the JSON value it came from."""
    if kind == "bytes":
        return decoded == base64.b64decode(sent)
    if kind.startswith("f64["):
        want = np.array([[float(x) for x in row] for row in sent]).reshape(-1, int(kind[4:-1]))
        return np.array_equal(decoded, want, equal_nan=True)
    if kind == "f64":
        return type(decoded) is float and (
            decoded == float(sent) or (math.isnan(decoded) and math.isnan(sent))
        )
    return type(decoded) is type(sent) and decoded == sent


# -- strategies -----------------------------------------------------------------------------------

_EDGES = [-1, 0, 1, 255, 256, 2**16 - 1, 2**16, 2**32 - 1, 2**32, 2**63 - 1, 2**63, -(2**63)]
_EDGES += [-(2**63) - 1, _FLOAT_OVERFLOW - 1, _FLOAT_OVERFLOW, 10**400]
json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.sampled_from(_EDGES),
    st.floats(),
    st.text(max_size=12),
    st.binary(max_size=9).map(lambda b: base64.b64encode(b).decode()),
    st.binary(min_size=1, max_size=9).map(lambda b: base64.b64encode(b).decode()[:-1] + "A"),
    st.sampled_from(["QR==", "QUJD====", "QU JD", "!!!!", "\u00c4\u00c4\u00c4\u00c4", "\ud800"]),
)
json_values = st.recursive(
    json_scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=10,
)
_numbers = st.floats() | st.integers(-(2**60), 2**60)


def _valid(kind):
    """Values of ``kind`` that fit it."""
    if kind in _WIDTH:
        low, end = _WIDTH[kind]
        return st.integers(low, end - 1)
    if kind == "f64":
        return _numbers
    if kind == "bool":
        return st.booleans()
    if kind == "str":
        return st.text(max_size=20)
    if kind == "bytes":
        return st.binary(max_size=40).map(lambda b: base64.b64encode(b).decode())
    k = int(kind[4:-1])
    return st.lists(st.lists(_numbers, min_size=k, max_size=k), max_size=3)


MESSAGE_CLASSES = sorted(msg.TYPES.values(), key=lambda c: c.TYPE)
COMMAND_CLASSES = [c for c in MESSAGE_CLASSES if c.__name__.endswith("Command")]


@st.composite
def json_objects(draw, classes=MESSAGE_CLASSES):
    """A message's JSON object, each field either valid or any JSON value; sometimes a field
    missing, one too many, or the type itself mangled."""
    cls = draw(st.sampled_from(classes))
    obj = {"type": cls.__name__}
    for name, kind in _kinds(cls).items():
        obj[name] = draw(st.one_of(_valid(kind), _valid(kind), json_values))
    change = draw(st.sampled_from(["none", "none", "none", "drop", "add", "type"]))
    if change == "drop" and len(obj) > 1:
        del obj[draw(st.sampled_from(sorted(set(obj) - {"type"})))]
    elif change == "add":
        obj[draw(st.text(max_size=8))] = draw(json_values)
    elif change == "type":
        obj["type"] = draw(json_values)
    return obj


# -- defect 1: mistyped command fields get an ErrorResponse ---------------------------------------

GOOD = {
    "SpotCommand": {"fg_power": 1.0, "bg_power": 1.0, "exposure": 1e-3, "threshold": 9},
    "AcquisitionCommand": {"range_estimate": 50.0},
    "ResetCommand": {"scope": 0},
    "UploadChunkCommand": {"offset": 0, "data": "QUJD"},
    "UploadEndCommand": {"length": 3, "crc32": 0},
}


def _sensor_for(name):
    """A sensor in a mode where command ``name`` is allowed, with some state to keep."""
    s = Sensor(IL)
    if name.startswith("Upload"):
        s.command(msg.MaintenanceCommand())
    else:
        s.command(msg.AcquisitionCommand(range_estimate=50.0))
    return s


def _state(sensor):
    """What a refused command must leave as it was."""
    return (
        sensor.mode,
        sensor.iload,
        sensor.staged,
        sensor.range_estimate,
        sensor.request(),
        sensor.time,
    )


BAD_FIELDS = [
    ("SpotCommand", "fg_power", "1.0", r"SpotCommand\.fg_power is str '1\.0'; expected a number"),
    ("SpotCommand", "bg_power", None, r"SpotCommand\.bg_power is NoneType None; expected a num"),
    ("SpotCommand", "exposure", [1e-3], r"SpotCommand\.exposure is list \[0\.001\]; expected a"),
    ("SpotCommand", "threshold", True, r"threshold is bool True; expected an integer in \[0, 255"),
    ("SpotCommand", "threshold", 9.0, r"threshold is float 9\.0; expected an integer in \[0, 255"),
    ("SpotCommand", "threshold", 256, r"threshold is int 256; expected an integer in \[0, 255\]"),
    ("SpotCommand", "threshold", {"dn": 9}, r"threshold is dict \{'dn': 9\}; expected an integ"),
    ("AcquisitionCommand", "range_estimate", "50", r"range_estimate is str '50'; expected a n"),
    ("AcquisitionCommand", "range_estimate", 10**400, r"range_estimate is int of 1329 bits; e"),
    ("ResetCommand", "scope", -1, r"ResetCommand\.scope is int -1; expected an integer in \[0,"),
    ("ResetCommand", "scope", False, r"ResetCommand\.scope is bool False; expected an integer"),
    ("UploadChunkCommand", "offset", 2**32, r"offset is int 4294967296; expected an integer in"),
    ("UploadChunkCommand", "data", 5, r"UploadChunkCommand\.data is int 5; expected a base64 s"),
    ("UploadChunkCommand", "data", ["QUJD"], r"UploadChunkCommand\.data is list \['QUJD'\]; e"),
    ("UploadEndCommand", "length", "3", r"UploadEndCommand\.length is str '3'; expected an int"),
    ("UploadEndCommand", "crc32", 2**32, r"UploadEndCommand\.crc32 is int 4294967296; expected"),
]


@pytest.mark.parametrize(
    ("name", "key", "value", "match"), BAD_FIELDS, ids=[f"{n}.{k}" for n, k, _, _ in BAD_FIELDS]
)
def test_mistyped_json_field_is_refused_by_name(name, key, value, match):
    text = json.dumps({"type": name, **GOOD[name], key: value})
    with pytest.raises(msg.MessageError, match=match) as info:
        msg.from_json(text)
    assert str(info.value).startswith("from_json(): ")
    s = _sensor_for(name)
    before = _state(s)
    r = s.command(text)
    assert isinstance(r, msg.ErrorResponse) and re.search(match, r.reason), r
    assert r.command == 0 and _state(s) == before


@pytest.mark.parametrize(
    "command",
    [
        msg.SpotCommand(fg_power="1.0", bg_power=1.0, exposure=1e-3, threshold=9),
        msg.SpotCommand(fg_power=1.0, bg_power=1.0, exposure=None, threshold=9),
        msg.AcquisitionCommand(range_estimate=[50.0]),
        msg.ResetCommand(scope=True),
        msg.UploadChunkCommand(offset=0, data="QUJD"),
        msg.UploadEndCommand(length=2**32, crc32=0),
    ],
)
def test_mistyped_command_object_is_refused(command):
    s = _sensor_for(type(command).__name__)
    before = _state(s)
    r = s.command(command)
    assert isinstance(r, msg.ErrorResponse) and r.command == command.TYPE
    assert r.reason.startswith(f"validate(): {type(command).__name__}.")
    assert _state(s) == before


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(("name", "key"), [("SpotCommand", "exposure"),
                                           ("SpotCommand", "fg_power"),
                                           ("AcquisitionCommand", "range_estimate")])  # fmt: skip
def test_non_finite_settings_are_refused(name, key, value):
    # NaN and infinities are doubles the packet carries (responses report NaN for a target
    # not found), so they decode; the command's handler refuses them as settings.
    text = json.dumps({"type": name, **GOOD[name], key: value})  # NaN, Infinity, -Infinity
    assert not math.isfinite(getattr(msg.from_json(text), key))
    s = _sensor_for(name)
    before = _state(s)
    r = s.command(text)
    assert isinstance(r, msg.ErrorResponse) and "must be finite and > 0" in r.reason
    assert _state(s) == before


def test_json_edge_cases_are_message_errors():
    cases = {
        '{"type": ["SpotCommand"]}': r"'type' is list \['SpotCommand'\]; expected an object",
        '["SpotCommand"]': r"the JSON is list \['SpotCommand'\]; expected an object",
        "[" * 100_000 + "]" * 100_000: "nested too deeply",
        '{"type": "ResetCommand", "scope": 1' + "0" * 5000 + "}": "not JSON",
        '{"type": "ErrorResponse", "time": 0.0, "command": 0, "reason": "\\ud800"}': (
            r"ErrorResponse\.reason is str '\\ud800', which UTF-8 cannot encode"
        ),
        '{"type": "SpotResponse", "time": 0, "spots": [[1, 2, 3]], "cluster": []}': (
            r"SpotResponse\.spots has shape \(1, 3\); expected rows of 6 numbers"
        ),
        '{"type": "SpotResponse", "time": 0, "spots": [1, 2, 3, 4, 5, 6], "cluster": []}': (
            r"SpotResponse\.spots has int 1; expected 2-level nested lists of numbers"
        ),
        '{"type": "TrackResponse", "time": 0, "targets": [[null, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]]}': (
            r"TrackResponse\.targets has an entry at \[0, 0\] that is NoneType None"
        ),
    }
    for text, match in cases.items():
        with pytest.raises(msg.MessageError, match=match) as info:
            msg.from_json(text)
        assert str(info.value).startswith("from_json(): ")


def test_packet_bool_is_one_byte_zero_or_one():
    m = msg.AcquisitionResponse(time=0.0, range_estimate=5.0, n_spots=3, srt_found=True,
                                lrt_found=False, srt_status="found", lrt_status="")  # fmt: skip
    packet = bytearray(msg.encode(m))
    pos = 7 + 8 + 8 + 2  # header, time, range_estimate, n_spots: srt_found
    assert packet[pos] == 1
    packet[pos] = 2
    packet[-4:] = struct.pack("<I", zlib.crc32(bytes(packet[2:-4])))
    with pytest.raises(msg.MessageError, match=r"srt_found is byte 2; expected 0 or 1 \(bool\)"):
        msg.decode(bytes(packet))


# -- defect 2: an upload chunk of invalid base64 is refused ---------------------------------------


@pytest.mark.parametrize(
    "data", ["!!!!", "QUJ", "QR==", "QUJD====", "QU JD", "QUJD\n", "\u00c4" * 4]
)
def test_upload_chunk_with_invalid_base64_is_refused(data):
    new = IL.replace(name="second load")
    image = new.to_bytes()
    half = len(image) // 2
    s = Sensor(IL)
    s.command(msg.MaintenanceCommand())
    first = msg.to_json(msg.UploadChunkCommand(offset=0, data=image[:half]))
    assert isinstance(s.command(first), msg.AckResponse)
    bad = json.dumps({"type": "UploadChunkCommand", "offset": half, "data": data})
    r = s.command(bad)
    assert isinstance(r, msg.ErrorResponse), r
    assert "UploadChunkCommand.data" in r.reason and "base64" in r.reason
    # the upload is as it was: the rest, at the same offset, completes the image
    rest = msg.to_json(msg.UploadChunkCommand(offset=half, data=image[half:]))
    assert isinstance(s.command(rest), msg.AckResponse)
    end = msg.UploadEndCommand(length=len(image), crc32=zlib.crc32(image))
    assert isinstance(s.command(end), msg.AckResponse)
    assert s.staged == new and s.iload == IL


# -- defect 3: ILOAD TOML types and binary widths checked at load time -----------------------------


def _get(d, path):
    for k in path:
        d = d[k]
    return d


def _mutated(path, value, name="iload_spots.toml"):
    data = tomllib.loads(SHIPPED[name])
    _get(data, path[:-1])[path[-1]] = value
    return toml_text(data)


def test_the_test_writer_writes_the_shipped_iloads():
    for text in SHIPPED.values():
        assert Iload.from_toml(toml_text(tomllib.loads(text))) == Iload.from_toml(text)


TOML_DEFECTS = [
    (("name",), 5, r"name is int 5; expected a string"),
    (("parameters", "rows"), 2**63, r"parameters\.rows is int 9223372036854775808; expected an "
                                    r"integer in \[1, 9223372036854775807\]"),
    (("parameters", "max_spots"), -(2**70), r"parameters\.max_spots is int -11805916207174113034"),
    (("parameters", "tbav_rad_s"), True, r"parameters\.tbav_rad_s is bool True; expected a finite"),
    (("parameters", "confidence_cycles"), 5.0, r"parameters\.confidence_cycles is float 5\.0; exp"),
    (("parameters", "range_gate"), math.nan, r"parameters\.range_gate is nan; expected a finite n"),
    (("parameters",), [1, 2], r"parameters is list \[1, 2\]; expected a table"),
    (("imager", "fl"), "3643", r"imager\.fl is str '3643'; expected a finite number"),
    (("imager", "x0"), [511.5], r"imager\.x0 is list \[511\.5\]; expected a finite number"),
    (("imager", "correction"), 5, r"imager\.correction is int 5; expected a table"),
    (("imager", "correction", "kind"), ["radial"], r"imager\.correction\.kind is list \['radial'"),
    (("imager", "correction", "k1"), 0.1, r"unknown key 'k1' in \[imager\.correction\]"),
    (("targets", "srt", "name"), 7, r"targets\.srt\.name is int 7; expected a string"),
    (("targets", "srt", "description"), "a\0b", r"targets\.srt\.description contains '\\x00'; e"),
    (("targets", "srt", "names"), "ABCD", r"targets\.srt\.names is str 'ABCD'; expected a list o"),
    (("targets", "srt", "names", 2), 3, r"targets\.srt\.names\[2\] is int 3; expected a string"),
    (("targets", "srt", "reflector_diameter"), "0.0127", r"targets\.srt\.reflector_diameter is s"),
    (("targets", "srt", "p_target", 1, 2), "0.045", r"targets\.srt\.p_target has an entry at \[1,"
                                                    r" 2\] that is str '0\.045'; expected a fini"),
    (("targets", "srt", "p_target", 3), [0.0, 0.0], r"targets\.srt\.p_target has rows of differe"),
    (("targets", "srt", "p_target", 3, 0), 1e300, r"targets\.srt\.p_target has a coordinate of 1e"),
    (("targets", "lrt", "triples", 0, 2), 1.5, r"targets\.lrt\.triples\[0\]\[2\] is float 1\.5; e"),
    (("targets", "lrt", "triples", 0), 3, r"targets\.lrt\.triples\[0\] is int 3; expected three r"),
    (("targets", "spare"), {"name": "x"}, r"unknown key 'spare' in \[targets\]"),
    (("oct", "range_m", 0), "1.5", r"oct\.range_m has an entry at \[0\] that is str '1\.5'; expe"),
    (("oct", "range_m", 0), 10**400, r"oct\.range_m has an entry at \[0\] that is int of 1329 bi"),
    (("oct", "exposure_s"), [[1e-3]], r"oct\.exposure_s has an entry at \[0\] that is list \[0"),
    (("oct", "polynomial"), {"exposure_s": [[0, 0, 1e-3], [0, 0, 1e-3]]}, r"oct\.polynomial is gi"),
    (("oct", "interpolation"), "cubic", r"oct\.interpolation is 'cubic'; expected one of"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("path", "value", "match"),
    TOML_DEFECTS,
    ids=[".".join(map(str, path)) for path, _, _ in TOML_DEFECTS],
)
def test_iload_toml_types_and_widths_are_checked_at_load(tmp_path, path, value, match):
    file = tmp_path / "bad.toml"
    file.write_text(_mutated(path, value))
    with pytest.raises(IloadError, match=match) as info:
        Iload.from_toml(file)
    assert str(file) in str(info.value)


def test_an_integer_too_long_for_the_interpreter_is_named():
    text = SHIPPED["iload_spots.toml"].replace("rows = 1024", "rows = 1" + "0" * 5000)
    with pytest.raises(IloadError, match="not valid TOML: Exceeds the limit"):
        Iload.from_toml(text)


def test_a_number_for_a_float_may_be_an_integer_and_loads_as_a_float():
    il = Iload.from_toml(_mutated(("parameters", "lrt_only_above_m"), 31))
    assert type(il.lrt_only_above_m) is float and il.lrt_only_above_m == 31.0
    assert Iload.from_bytes(il.to_bytes()) == il


def test_a_linear_table_keeps_its_split_in_both_forms():
    # the binary image always carries split_m; TOML carries it where it is not the default
    il = Iload.from_toml(SHIPPED["iload_oe.toml"])
    il = il.replace(oct=type(il.oct)(il.oct.range_m, il.oct.columns, "linear", {}, 50.0))
    assert Iload.from_toml(il.to_toml()).oct.split_m == 50.0
    assert Iload.from_bytes(il.to_bytes()) == il


# -- defect 4: PNG headers and inflation bounded --------------------------------------------------


def _chunk(kind, body):
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


FRAME = (np.arange(20, dtype=np.uint8) * 13).reshape(4, 5)
_RAW = np.column_stack([np.zeros(4, np.uint8), FRAME]).tobytes()  # filter type 0 on each row
_SIG = b"\x89PNG\r\n\x1a\n"


def _png(*, header=(5, 4, 8, 0, 0, 0, 0), idat=None, chunks=None, tail=b""):
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", *header))
    idat = _chunk(b"IDAT", zlib.compress(_RAW) if idat is None else idat)
    if chunks is None:
        chunks = [ihdr, idat]
    return _SIG + b"".join(chunks) + _chunk(b"IEND", b"") + tail


def _bad_crc(chunk):
    return chunk[:-4] + bytes(b ^ 0xFF for b in chunk[-4:])


IHDR = _chunk(b"IHDR", struct.pack(">IIBBBBB", 5, 4, 8, 0, 0, 0, 0))
IDAT = _chunk(b"IDAT", zlib.compress(_RAW))
BAD_PNGS = {
    "signature": (b"\x89PNG\r\n\x1a\x0b" + _png()[8:], r"is not a PNG file \(bad signature\)"),
    "short IHDR": (_png(chunks=[_chunk(b"IHDR", bytes(12)), IDAT]), "IHDR chunk has 12 bytes; ex"),
    "long IHDR": (_png(chunks=[_chunk(b"IHDR", bytes(14)), IDAT]), "IHDR chunk has 14 bytes; ex"),
    "IHDR CRC": (_png(chunks=[_bad_crc(IHDR), IDAT]), r"CRC mismatch in a b'IHDR' chunk"),
    "no IHDR": (_SIG + _chunk(b"IEND", b""), "has no IHDR chunk"),
    "IDAT first": (_png(chunks=[IDAT, IHDR]), r"b'IDAT' chunk before IHDR; expected IHDR first"),
    "two IHDR": (_png(chunks=[IHDR, IHDR, IDAT]), "more than one IHDR chunk"),
    "depth 16": (_png(header=(5, 4, 16, 0, 0, 0, 0)), "bit depth 16, colour type 0, interlace 0;"),
    "palette": (_png(header=(5, 4, 8, 3, 0, 0, 0)), "bit depth 8, colour type 3, interlace 0; ex"),
    "interlaced": (_png(header=(5, 4, 8, 0, 0, 0, 1)), "colour type 0, interlace 1; expected an 8"),
    "compression": (_png(header=(5, 4, 8, 0, 1, 0, 0)), "declares compression method 1 and filter"),
    "filter method": (_png(header=(5, 4, 8, 0, 0, 1, 0)), "method 1; PNG defines only 0 for both"),
    "no width": (_png(header=(0, 4, 8, 0, 0, 0, 0)), "declares a 0 x 4 frame; expected 1 to 8192"),
    "huge": (_png(header=(100_000, 100_000, 8, 0, 0, 0, 0)), "declares a 100000 x 100000 frame"),
    "critical chunk": (_png(chunks=[IHDR, _chunk(b"PLTE", bytes(3)), IDAT]), r"critical chunk b'P"),
    "after IEND": (_png(tail=b"\x00"), "has 1 bytes after its IEND chunk"),
    "truncated": (_png()[:-2], r"truncated inside a b'IEND' chunk"),
    "extra data": (_png(idat=zlib.compress(_RAW) + b"junk"), "4 bytes after the end of the zlib s"),
    "short stream": (_png(idat=zlib.compress(_RAW)[:-6]), "image data ends before its zlib stream"),
    "too much": (_png(idat=zlib.compress(_RAW + bytes(6))), "inflates to more than the 24 bytes"),
    "too little": (_png(idat=zlib.compress(_RAW[:-6])), "image data has 18 bytes; expected 24"),
    "corrupt": (_png(idat=b"\x78\x9c" + bytes(range(40))), "corrupt image data"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_PNGS))
def test_malformed_png_is_named(tmp_path, case):
    data, match = BAD_PNGS[case]
    path = tmp_path / "f.png"
    path.write_bytes(data)
    with pytest.raises(FrameError, match=match) as info:
        read_frame(path)
    assert str(info.value).startswith(f"read_frame(): {path}")


def test_png_reference_frame_and_ancillary_chunks_are_read(tmp_path):
    # the builder's own frame, and one with a tEXt chunk (ancillary: skipped)
    path = tmp_path / "f.png"
    for data in (_png(), _png(chunks=[IHDR, _chunk(b"tEXt", b"k\0v"), IDAT])):
        path.write_bytes(data)
        np.testing.assert_array_equal(read_frame(path), FRAME)


def _zeros_stream(mib):
    """A valid zlib stream of ``mib`` MiB of zeros, about 1 kB per MiB (deflate's best
    ratio is ~1032:1). After a full flush the compressor starts afresh, so every 1 MiB block
    compresses to the same bytes: the stream is built from two compressed blocks."""
    c = zlib.compressobj(9)
    block = bytes(2**20)
    first = c.compress(block) + c.flush(zlib.Z_FULL_FLUSH)
    middle = c.compress(block) + c.flush(zlib.Z_FULL_FLUSH)
    end = c.flush()[:-4]  # the final block, without the Adler-32 of two blocks
    n = mib * 2**20
    adler = ((n % 65521) << 16) | 1  # Adler-32 of n zeros: A stays 1, B adds 1 per byte
    return first + middle * (mib - 1) + end + struct.pack(">I", adler)


def test_zeros_stream_is_what_it_claims():
    assert zlib.decompress(_zeros_stream(3)) == bytes(3 * 2**20)


def test_decompression_bomb_is_refused_in_bounded_memory(tmp_path):
    # under 1 MB that inflates to 0.94 GiB, behind the header of a 64 x 64 frame
    data = _png(header=(64, 64, 8, 0, 0, 0, 0), idat=_zeros_stream(960))
    assert len(data) < 1_000_000
    path = tmp_path / "bomb.png"
    path.write_bytes(data)
    tracemalloc.start()
    try:
        with pytest.raises(FrameError) as info:
            read_frame(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20  # the file and a copy of its IDAT, not the gigabyte
    assert "image data inflates to more than the 4160 bytes its IHDR declares" in str(info.value)


def test_largest_frame_is_read_and_one_more_pixel_refused(tmp_path):
    raw = bytes(MAX_SIDE + 1)  # one row of MAX_SIDE pixels after its filter byte
    path = tmp_path / "wide.png"
    path.write_bytes(_png(header=(MAX_SIDE, 1, 8, 0, 0, 0, 0), idat=zlib.compress(raw)))
    assert read_frame(path).shape == (1, MAX_SIDE)
    path.write_bytes(_png(header=(MAX_SIDE + 1, 1, 8, 0, 0, 0, 0), idat=zlib.compress(raw + b"0")))
    with pytest.raises(FrameError, match=f"declares a {MAX_SIDE + 1} x 1 frame"):
        read_frame(path)


def _npy(header, body):
    import io

    stream = io.BytesIO()
    np.lib.format.write_array_header_1_0(stream, header)
    return stream.getvalue() + body


@pytest.mark.parametrize(
    ("header", "body", "match"),
    [
        ({"descr": "|u1", "fortran_order": False, "shape": (100_000, 100_000)}, bytes(10),
         r"has shape \(100000, 100000\); expected a 2-D frame of 1 to 8192"),
        ({"descr": "|u1", "fortran_order": False, "shape": (4, 5)}, bytes(10),
         r"has 10 bytes of data; its header's \(4, 5\) frame has 20"),
        ({"descr": "|u1", "fortran_order": False, "shape": (20,)}, bytes(20),
         r"has shape \(20,\); expected a 2-D frame"),
        ({"descr": "|O", "fortran_order": False, "shape": (2, 2)}, bytes(40), "dtype object"),
    ],
    ids=["huge", "short", "1-D", "object"],
)  # fmt: skip
def test_npy_header_is_checked_before_allocating(tmp_path, header, body, match):
    path = tmp_path / "f.npy"
    path.write_bytes(_npy(header, body))
    with pytest.raises(FrameError, match=match):
        read_frame(path)


def test_npy_fortran_order_and_garbage(tmp_path):
    path = tmp_path / "f.npy"
    np.save(path, np.asfortranarray(FRAME))
    np.testing.assert_array_equal(read_frame(path), FRAME)
    path.write_bytes(b"\x93NUMPY\x01\x00garbage")
    with pytest.raises(FrameError, match=r"is not a readable \.npy file"):
        read_frame(path)


# -- property: ILOAD TOML mutations ----------------------------------------------------------------


def _paths(d, prefix=()):
    """Every path into parsed TOML: tables, arrays, their entries."""
    for k, v in d.items() if isinstance(d, dict) else enumerate(d):
        yield (*prefix, k)
        if isinstance(v, dict | list):
            yield from _paths(v, (*prefix, k))


#: The ILOAD's integer fields; every other number is a float, whatever the TOML writes (the
#: shipped OCT has entries like ``2``).
_INTEGER_PARAMETERS = {"confidence_cycles", "max_spots", "roi_margin_px", "rows", "cols"}


def _integer_field(path):
    return (path[0] == "parameters" and path[1] in _INTEGER_PARAMETERS) or (
        path[0] == "targets" and len(path) == 5 and path[2] == "triples"
    )


def _type_class(v, path=None):
    """What may replace value ``v`` (at ``path`` of the ILOAD): an integer field takes only an
    integer, a float field any number."""
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int | float):
        return "int" if path is not None and _integer_field(path) else "number"
    return {str: "str", list: "list", dict: "table"}[type(v)]


def _accepts(cls, v):
    if cls == "int":
        return _integer(v)
    return _type_class(v) == cls


def _required(path):
    """Whether deleting ``path`` of a shipped ILOAD must fail: a section, a target, an OCT
    column or entry, a p_target, a reflector's entry of names/roles/p_target, one index of a
    triple. (Parameters, imager values, a target's other keys and a whole triple have
    defaults, or are one of several.)"""
    if len(path) == 1 or (path[0] == "targets" and len(path) == 2):
        return True
    if path[0] == "oct":
        return path[1] != "interpolation"
    if path[0] == "targets":
        key = path[2]
        return (
            (key == "p_target")
            or (len(path) >= 4 and key in ("names", "roles", "p_target"))
            or (key == "triples" and len(path) == 5)
        )
    return False


toml_scalars = st.one_of(
    st.integers(-(2**70), 2**70),
    st.sampled_from([0, 1, 3, 255, 256, 2**16, 2**63 - 1, 2**63, -(2**63) - 1, 10**400]),
    st.floats(),
    st.floats(1e-6, 1e6),
    st.booleans(),
    st.text(max_size=8),
    st.sampled_from(["radial", "identity", "plane", "pole", "piecewise_polynomial", "a\0b"]),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=8,
)


@st.composite
def iload_mutations(draw):
    name = draw(st.sampled_from(sorted(SHIPPED)))
    data = tomllib.loads(SHIPPED[name])
    path = draw(st.sampled_from(list(_paths(data))))
    parent, key = _get(data, path[:-1]), path[-1]
    op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
    old = parent[key]
    value = None
    if op == "replace":
        like = {"int": st.integers(-5, 2**64), "number": st.floats() | st.integers(-5, 2**64),
                "str": st.text(max_size=8)}.get(_type_class(old, path), toml_values)  # fmt: skip
        value = draw(st.one_of(like, toml_values))
        parent[key] = value
    elif op == "delete":
        del parent[key]
    else:
        table = old if isinstance(old, dict) else parent if isinstance(parent, dict) else None
        if table is None:
            parent.append(draw(toml_values))
            op = "append"
        else:
            extra = draw(st.text(max_size=6).filter(lambda k, t=table: k not in t))
            table[extra] = draw(toml_values)
    return toml_text(data), op, path, old, value


@PROPERTY
@given(iload_mutations())
def test_mutated_iload_loads_and_round_trips_or_is_refused(mutation):
    text, op, path, old, value = mutation
    try:
        il = Iload.from_toml(text)
    except IloadError as e:
        assert e.problems and all(isinstance(p, str) and p for p in e.problems)
        return
    # it loaded: the rules say it could
    assert op != "add", "an unknown key was accepted"
    assert not (op == "delete" and _required(path)), f"deleting {path} was accepted"
    if op == "replace":
        expected = _type_class(old, path)
        assert _accepts(expected, value), f"{path} = {value!r} was accepted"
        if not isinstance(value, list | dict):
            got = _get(il.to_dict(), path)
            if expected == "number":  # an integer is read as the nearest float
                assert type(got) is float and got == float(value)
            else:
                assert type(got) is type(value) and got == value
    # and it writes, and reads back equal, in both forms
    assert Iload.from_bytes(il.to_bytes()) == il
    assert Iload.from_toml(il.to_toml()) == il


@PROPERTY
@given(st.sampled_from(sorted(SHIPPED)), st.data())
def test_mangled_iload_text_is_loaded_or_refused(name, data):
    text = SHIPPED[name]
    start = data.draw(st.integers(0, len(text)))
    cut = data.draw(st.integers(0, 12))
    insert = data.draw(st.text(max_size=6) | st.sampled_from(["]", "[", "=", '"', "\n[x]\n"]))
    mangled = text[:start] + insert + text[start + cut :]
    try:
        il = Iload.from_toml(mangled)
    except IloadError:
        return
    assert Iload.from_bytes(il.to_bytes()) == il


@st.composite
def mangled_images(draw):
    """A shipped ILOAD's binary image with bytes flipped, cut or inserted, and its CRC-32 made
    good again: only the loader's own checks stand between it and the sensor."""
    body = bytearray(Iload.from_toml(SHIPPED[draw(st.sampled_from(sorted(SHIPPED)))]).to_bytes())
    del body[-4:]
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["flip", "flip", "cut", "insert"]))
        at = draw(st.integers(4, len(body)))  # the magic is checked before the CRC
        if op == "flip" and at < len(body):
            body[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del body[at : at + draw(st.integers(1, 9))]
        else:
            body[at:at] = draw(st.binary(min_size=1, max_size=9))
    return bytes(body) + struct.pack("<I", zlib.crc32(body))


@PROPERTY
@given(mangled_images())
def test_mangled_iload_image_loads_and_round_trips_or_is_refused(image):
    try:
        il = Iload.from_bytes(image)
    except IloadError as e:
        assert str(e).startswith("Iload.from_bytes(): invalid ILOAD")
        return
    assert Iload.from_bytes(il.to_bytes()) == il
    assert Iload.from_toml(il.to_toml()) == il


# -- property: JSON messages and the sensor --------------------------------------------------------


@PROPERTY
@given(st.one_of(json_objects(), json_values))
def test_json_decodes_by_the_rules_or_is_a_message_error(obj):
    text = json.dumps(obj)
    try:
        m = msg.from_json(text)
    except msg.MessageError as e:
        assert str(e).startswith("from_json(): ")
        assert not _decodes(obj), f"{text} was refused: {e}"
        return
    assert _decodes(obj), f"{text} was accepted"
    for name, kind in _kinds(type(m)).items():
        assert _same_field(kind, getattr(m, name), obj[name]), name
    assert msg.from_json(msg.to_json(m)) == m
    assert msg.decode(msg.encode(m)) == m


@st.composite
def mangled_packets(draw):
    cls = draw(st.sampled_from(MESSAGE_CLASSES))
    m = cls(**{name: draw(_valid(kind)) for name, kind in _kinds(cls).items()})
    m = msg.from_json(msg.to_json(m))  # bytes from base64, arrays as arrays
    payload = bytearray(msg.encode(m)[7:-4])
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["flip", "cut", "insert"]))
        at = draw(st.integers(0, len(payload)))
        if op == "flip" and at < len(payload):
            payload[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del payload[at : at + draw(st.integers(1, 9))]
        else:
            payload[at:at] = draw(st.binary(min_size=1, max_size=9))
    body = struct.pack("<BI", cls.TYPE, len(payload)) + payload
    return b"\xa5\x5a" + body + struct.pack("<I", zlib.crc32(body))


@PROPERTY
@given(mangled_packets())
def test_packet_decodes_to_its_one_encoding_or_is_a_message_error(packet):
    # a packet with a good header and CRC but a mangled payload: what decodes is canonical
    try:
        m = msg.decode(packet)
    except msg.MessageError as e:
        assert str(e).startswith("decode(): ")
        return
    assert msg.encode(m) == packet


def _command_in(mode):
    s = Sensor(IL)
    s.command(
        {
            "standby": msg.StandbyCommand(),
            "maintenance": msg.MaintenanceCommand(),
            "acquisition": msg.AcquisitionCommand(range_estimate=50.0),
            "spot": msg.SpotCommand(fg_power=1.0, bg_power=0.5, exposure=1e-3, threshold=12),
        }[mode]
    )
    assert s.mode == mode
    return s


@PROPERTY
@given(
    st.sampled_from(["standby", "maintenance", "acquisition", "spot"]),
    st.lists(
        json_objects(COMMAND_CLASSES) | json_values | mangled_packets(), min_size=1, max_size=6
    ),
)
def test_sensor_answers_every_input_and_changes_nothing_on_an_error(mode, inputs):
    s = _command_in(mode)
    for item in inputs:
        command = item if isinstance(item, bytes) else json.dumps(item)
        before = _state(s)
        r = s.command(command)
        assert isinstance(r, msg.AckResponse | msg.ErrorResponse)
        if isinstance(r, msg.ErrorResponse):
            assert r.reason and _state(s) == before
        else:
            assert r.mode == s.mode
        if not isinstance(item, bytes) and not _decodes(item):
            assert isinstance(r, msg.ErrorResponse) and r.command == 0, (command, r)
