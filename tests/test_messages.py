"""Commands and responses: binary and JSON round trips, malformed packets, and hardened
command input.

Every bad input gets a MessageError naming what was wrong and what is expected, and the
sensor answers it with an ErrorResponse, changing nothing. The property tests mutate valid
inputs and judge each outcome by the rules restated in tests/helpers.py (``fits``,
``BASE64``), not by the decoders themselves.
"""

import base64
import json
import math
import re
import struct
import zlib
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.pipeline import messages as msg
from avgsim.pipeline.sensor import Sensor
from helpers import (
    PROPERTY,
    field_kinds,
    is_message,
    json_objects,
    json_values,
    mangled_packets,
    sensor_state,
    spot_iload,
)

IL = spot_iload()


def _value(kind, draw):
    if kind == "u8":
        return draw(st.integers(0, 255))
    if kind == "u16":
        return draw(st.integers(0, 2**16 - 1))
    if kind == "u32":
        return draw(st.integers(0, 2**32 - 1))
    if kind == "f64":
        return draw(st.floats(allow_nan=True, allow_infinity=True))
    if kind == "bool":
        return draw(st.booleans())
    if kind == "str":
        return draw(st.text(max_size=40))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    k = int(kind[4:-1])
    rows = draw(st.integers(0, 6))
    seed = draw(st.integers(0, 2**31))
    return np.random.default_rng(seed).normal(size=(rows, k)) * 1e3


@st.composite
def messages(draw):
    cls = draw(st.sampled_from(sorted(msg.TYPES.values(), key=lambda c: c.TYPE)))
    return cls(**{f.name: _value(f.metadata["kind"], draw) for f in fields(cls)})


@given(messages())
def test_binary_round_trip(m):
    packet = msg.encode(m)
    assert packet[:2] == msg.SYNC and packet[2] == m.TYPE
    assert msg.decode(packet) == m


@given(messages())
def test_json_round_trip(m):
    assert msg.from_json(msg.to_json(m)) == m


def test_layout_is_documented_little_endian():
    m = msg.AcquisitionCommand(range_estimate=42.5)
    p = msg.encode(m)
    assert p[:2] == b"\xa5\x5a" and p[2] == 0x03
    assert struct.unpack("<I", p[3:7]) == (8,)
    assert struct.unpack("<d", p[7:15]) == (42.5,)
    assert len(p) == 7 + 8 + 4


@pytest.mark.parametrize(
    ("mangle", "match"),
    [
        (lambda p: p[:5], "shorter than a header"),
        (lambda p: b"\x00\x00" + p[2:], "sync"),
        (lambda p: p[:-1], "header announces"),
        (lambda p: p[:-4] + bytes(4), "CRC-32 mismatch"),
        (lambda p: p[:7] + bytes([p[7] ^ 1]) + p[8:], "CRC-32 mismatch"),
    ],
)
def test_malformed_packets_are_named(mangle, match):
    packet = msg.encode(msg.SpotCommand(fg_power=1.0, bg_power=1.0, exposure=1e-3, threshold=9))
    with pytest.raises(msg.MessageError, match=match):
        msg.decode(mangle(packet))


def test_unknown_type_and_bad_payloads():
    import zlib

    def packet(mtype, payload):
        body = struct.pack("<BI", mtype, len(payload)) + payload
        return b"\xa5\x5a" + body + struct.pack("<I", zlib.crc32(body))

    with pytest.raises(msg.MessageError, match="unknown message type 0x7f"):
        msg.decode(packet(0x7F, b""))
    with pytest.raises(msg.MessageError, match="truncated"):
        msg.decode(packet(msg.AcquisitionCommand.TYPE, b"\x00\x01"))
    with pytest.raises(msg.MessageError, match="extra bytes"):
        msg.decode(packet(msg.StandbyCommand.TYPE, b"\x00"))
    with pytest.raises(msg.MessageError, match="not UTF-8"):
        msg.decode(packet(msg.ErrorResponse.TYPE, struct.pack("<dBI", 0.0, 1, 2) + b"\xff\xfe"))


def test_bad_json_is_named():
    with pytest.raises(msg.MessageError, match="not JSON"):
        msg.from_json("{")
    with pytest.raises(msg.MessageError, match="expected an object with 'type'"):
        msg.from_json('{"type": "LaunchCommand"}')
    with pytest.raises(
        msg.MessageError, match=r"has no \['range_estimate'\]; expected exactly the fields"
    ):
        msg.from_json('{"type": "AcquisitionCommand"}')


def test_values_that_do_not_fit_their_field():
    with pytest.raises(ValueError, match=r"SpotCommand.threshold = 300 does not fit u8"):
        msg.encode(msg.SpotCommand(fg_power=1.0, bg_power=1.0, exposure=1.0, threshold=300))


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
    before = sensor_state(s)
    r = s.command(text)
    assert isinstance(r, msg.ErrorResponse) and re.search(match, r.reason), r
    assert r.command == 0 and sensor_state(s) == before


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
    before = sensor_state(s)
    r = s.command(command)
    assert isinstance(r, msg.ErrorResponse) and r.command == command.TYPE
    assert r.reason.startswith(f"validate(): {type(command).__name__}.")
    assert sensor_state(s) == before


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
    before = sensor_state(s)
    r = s.command(text)
    assert isinstance(r, msg.ErrorResponse) and "must be finite and > 0" in r.reason
    assert sensor_state(s) == before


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


# -- property: JSON messages and packets -------------------------------------------------------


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


@PROPERTY
@given(st.one_of(json_objects(), json_values))
def test_json_decodes_by_the_rules_or_is_a_message_error(obj):
    text = json.dumps(obj)
    try:
        m = msg.from_json(text)
    except msg.MessageError as e:
        assert str(e).startswith("from_json(): ")
        assert not is_message(obj), f"{text} was refused: {e}"
        return
    assert is_message(obj), f"{text} was accepted"
    for name, kind in field_kinds(type(m)).items():
        assert _same_field(kind, getattr(m, name), obj[name]), name
    assert msg.from_json(msg.to_json(m)) == m
    assert msg.decode(msg.encode(m)) == m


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
