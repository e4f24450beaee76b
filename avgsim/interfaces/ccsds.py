"""CCSDS space packets and CDS time codes, as the paced mode of ``avgsim serve`` carries
them (docs/interface.md, "Paced"; :mod:`avgsim.interfaces.paced` runs the link).

Every packet is a CCSDS space packet (CCSDS 133.0-B-2), one per UDP datagram, with the
secondary header flag set and a CDS short time code (CCSDS 301.0-B-4, 1958 epoch, 7 bytes)
as its secondary header: ``pack_packet`` and ``parse_packet`` (which names what is wrong
with a packet by its :class:`Event`), ``TimeCode`` (sensor time against an epoch), the
APIDs and the user data of states and housekeeping (``STATE``, ``Housekeeping``), the event
reports and the decoded telemetry a client receives.
"""

import datetime
import struct
from dataclasses import dataclass
from enum import IntEnum

from spacepackets.ccsds import PacketType, SequenceFlags, SpacePacket, SpacePacketHeader
from spacepackets.ccsds.time import CdsShortTimestamp

from avgsim.pipeline.sensor import MODES

__all__ = [
    "APID_AVGS",
    "APID_EVENT",
    "APID_HOUSEKEEPING",
    "APID_NAMES",
    "APID_STATE",
    "CCSDS_EPOCH",
    "HOUSEKEEPING",
    "STATE",
    "Event",
    "EventReport",
    "Housekeeping",
    "PacedError",
    "Packet",
    "Telemetry",
    "TimeCode",
    "pack_packet",
    "parse_packet",
]

#: TC: one AVGS command packet; TM: one AVGS response packet.
APID_AVGS = 0x0A1
#: TC: the truth state (:data:`STATE`).
APID_STATE = 0x0A2
#: TM: housekeeping (:data:`HOUSEKEEPING`), once a second of sensor time.
APID_HOUSEKEEPING = 0x0A3
#: TM: an event (:class:`Event` code, then UTF-8 text).
APID_EVENT = 0x0A4
APID_NAMES = {
    APID_AVGS: "AVGS",
    APID_STATE: "state",
    APID_HOUSEKEEPING: "housekeeping",
    APID_EVENT: "event",
}
#: The CDS epoch of CCSDS 301.0-B-4 (the P-field's epoch bit 0): 1958-01-01T00:00:00 UTC.
CCSDS_EPOCH = datetime.datetime(1958, 1, 1, tzinfo=datetime.UTC)
MS_PER_DAY = 86_400_000
#: The CDS short time code's P-field: CDS (100), 1958 epoch, 16-bit day, no sub-ms field.
CDS_PFIELD = 0x40
CDS_SIZE = 7
PRIMARY_HEADER_SIZE = 6
#: The largest datagram a UDP socket sends over IPv4: 65,535 less the IP and UDP headers.
MAX_DATAGRAM = 65_507
SEQUENCE_MODULO = 1 << 14
#: A state's user data: R_sensor_target (row by row) and t_sensor (metres), 12 big-endian
#: IEEE doubles.
STATE = struct.Struct(">12d")
#: Housekeeping's user data (big-endian; the fields of :class:`Housekeeping` in order).
HOUSEKEEPING = struct.Struct(">7sBB9Iffd")
_MAX_TEXT = 1024


class Event(IntEnum):
    """The events the server publishes (APID 0x0A4): what was wrong, by name."""

    NOT_A_PACKET = 1  # shorter than a primary header, or a packet version other than 0
    LENGTH = 2  # the datagram's length is not what its primary header announces
    PACKET_TYPE = 3  # a telemetry packet sent to the sensor
    APID = 4  # an APID the sensor does not take
    SEGMENTED = 5  # sequence flags other than 11 (unsegmented)
    NO_TIME_TAG = 6  # no secondary header, or a data field shorter than a CDS time code
    TIME_CODE = 7  # a secondary header that is not a CDS short time code
    STATE = 8  # a state of the wrong size, or not a pose (not a rotation, not in front)
    STALE_STATE = 9  # a state time-tagged before the one held
    OVERRUN = 10  # an exposure missed: a cycle longer than its period, or the loop late
    STEP_FAILED = 11  # the frame source or the sensor failed on an exposure or a command
    TOO_LARGE = 12  # a response too large for one space packet in one datagram


class PacedError(ValueError):
    """A packet that cannot be taken, named by its :class:`Event`."""

    def __init__(self, event, detail):
        super().__init__(f"{Event(event).name}: {detail}")
        self.event = Event(event)
        self.detail = detail


# -- time codes ---------------------------------------------------------------------------


class TimeCode:
    """CDS short time codes of sensor time: ``epoch + t`` seconds, to the millisecond.

    Parameters
    ----------
    epoch : datetime.datetime
        The UTC instant of sensor time 0 (timezone-aware; rounded down to the millisecond).
        Days and milliseconds of day are counted as Python counts them (no leap seconds).
    """

    def __init__(self, epoch):
        if not isinstance(epoch, datetime.datetime) or epoch.utcoffset() is None:
            raise ValueError(f"TimeCode(): epoch is {epoch!r}; expected an aware datetime (UTC)")
        self.epoch_ms = (epoch - CCSDS_EPOCH) // datetime.timedelta(milliseconds=1)
        if not 0 <= self.epoch_ms < 65536 * MS_PER_DAY:
            raise ValueError(f"TimeCode(): epoch {epoch} is outside 1958-2137 (16-bit CDS days)")
        self.epoch = CCSDS_EPOCH + datetime.timedelta(milliseconds=self.epoch_ms)

    def pack(self, t):
        """The 7-byte time code of sensor time ``t`` (s): P-field, day, ms of day."""
        total = self.epoch_ms + round(float(t) * 1000)
        if not 0 <= total < 65536 * MS_PER_DAY:
            raise PacedError(Event.TIME_CODE, f"sensor time {t} s is outside the 16-bit CDS days")
        days, ms = divmod(total, MS_PER_DAY)
        return CdsShortTimestamp(days, ms, init_dt_unix_stamp=False).pack()

    def seconds(self, code):
        """The sensor time (s) of a time code."""
        days, ms = self.unpack(code)
        return (days * MS_PER_DAY + ms - self.epoch_ms) / 1000

    @staticmethod
    def unpack(code):
        """``(days since 1958-01-01, ms of day)`` of a time code; PacedError (TIME_CODE) for
        anything but a CDS short code on the 1958 epoch."""
        code = bytes(code)
        if len(code) != CDS_SIZE:
            raise PacedError(Event.TIME_CODE, f"time code has {len(code)} bytes; expected 7")
        if code[0] != CDS_PFIELD:
            raise PacedError(
                Event.TIME_CODE,
                f"P-field is 0x{code[0]:02x}; expected 0x40 (CDS, 1958 epoch, 16-bit day, no "
                f"sub-millisecond field)",
            )
        days, ms = CdsShortTimestamp.unpack_from_raw(code)
        if ms >= MS_PER_DAY + 1000:  # a leap second's day has 86,400,999 ms at most
            raise PacedError(Event.TIME_CODE, f"ms of day is {ms}; expected below 86401000")
        return days, ms

    @classmethod
    def utc(cls, code):
        """The UTC datetime of a time code."""
        days, ms = cls.unpack(code)
        return CCSDS_EPOCH + datetime.timedelta(days=days, milliseconds=ms)


# -- space packets -------------------------------------------------------------------------


@dataclass(frozen=True)
class Packet:
    """One space packet: type, APID, sequence count, CDS time code and user data."""

    type: PacketType
    apid: int
    count: int
    time_code: bytes
    data: bytes


def pack_packet(ptype, apid, count, time_code, data):
    """A space packet (CCSDS 133.0-B-2): the primary header (version 0, ``ptype``, secondary
    header flag 1, ``apid``, unsegmented, ``count``, data length = octets of the data field
    less one), the 7-byte time code, then ``data``."""
    size = PRIMARY_HEADER_SIZE + CDS_SIZE + len(data)
    if size > MAX_DATAGRAM:
        raise PacedError(
            Event.TOO_LARGE,
            f"a packet of {size} bytes does not fit one UDP datagram ({MAX_DATAGRAM} bytes)",
        )
    header = SpacePacketHeader(
        PacketType(ptype),
        apid,
        count % SEQUENCE_MODULO,
        data_len=CDS_SIZE + len(data) - 1,
        sec_header_flag=True,
        seq_flags=SequenceFlags.UNSEGMENTED,
    )
    return bytes(SpacePacket(header, bytes(time_code), bytes(data)).pack())


def parse_packet(datagram, *, ptype, apids):
    """The :class:`Packet` of one datagram, checked in the order of :class:`Event`:
    a primary header of version 0, the length it announces, the packet type ``ptype``, an
    APID of ``apids``, unsegmented, and a CDS short time code as secondary header.
    Raises PacedError naming the first thing wrong."""
    data = bytes(datagram)
    if len(data) < PRIMARY_HEADER_SIZE:
        raise PacedError(
            Event.NOT_A_PACKET,
            f"datagram of {len(data)} bytes is shorter than a space packet's 6-byte primary header",
        )
    version = data[0] >> 5
    if version != 0:
        raise PacedError(
            Event.NOT_A_PACKET, f"packet version is {version}; expected 0 (CCSDS 133.0-B)"
        )
    header = SpacePacketHeader.unpack(data)
    if len(data) != header.packet_len:
        raise PacedError(
            Event.LENGTH,
            f"datagram has {len(data)} bytes; its primary header announces {header.packet_len} "
            f"(data length field {header.data_len} + 7)",
        )
    if header.packet_type != ptype:
        raise PacedError(
            Event.PACKET_TYPE,
            f"a {header.packet_type.name} packet; expected {PacketType(ptype).name}",
        )
    if header.apid not in apids:
        names = " or ".join(f"0x{a:03X} ({APID_NAMES.get(a, '?')})" for a in apids)
        raise PacedError(Event.APID, f"APID 0x{header.apid:03X}; expected {names}")
    if header.seq_flags != SequenceFlags.UNSEGMENTED:
        raise PacedError(
            Event.SEGMENTED,
            f"sequence flags {header.seq_flags.value:02b}; expected 11 (unsegmented)",
        )
    if not header.sec_header_flag:
        raise PacedError(
            Event.NO_TIME_TAG,
            "the secondary header flag is 0; expected 1 and a 7-byte CDS time code",
        )
    body = data[PRIMARY_HEADER_SIZE:]
    if len(body) < CDS_SIZE:
        raise PacedError(
            Event.NO_TIME_TAG,
            f"data field of {len(body)} bytes is shorter than a 7-byte CDS time code",
        )
    TimeCode.unpack(body[:CDS_SIZE])
    return Packet(header.packet_type, header.apid, header.seq_count, body[:CDS_SIZE], body[7:])


# -- telemetry contents ----------------------------------------------------------------------


@dataclass(frozen=True)
class Housekeeping:
    """The server's state and counters (APID 0x0A3, :data:`HOUSEKEEPING`).

    ``epoch`` the UTC instant of sensor time 0; ``mode`` the sensor's; ``state_held``
    whether a truth state has arrived; ``configured_destination`` whether telemetry goes to
    a configured address (else to the last sender); then counts since the start: exposures
    made, overruns, exposures skipped by them, datagrams received and rejected (each with
    an event), commands handled, states accepted, telemetry packets sent and sends that
    failed; the last and the longest cycle (ms, the server's clock); the state's age at
    the last exposure (exposure time less the state's time tag, s; NaN before one)."""

    epoch: datetime.datetime
    mode: str
    state_held: bool
    configured_destination: bool
    exposures: int
    overruns: int
    skipped: int
    received: int
    rejected: int
    commands: int
    states: int
    sent: int
    send_failures: int
    last_cycle_ms: float
    max_cycle_ms: float
    state_age_s: float

    def pack(self):
        epoch_ms = (self.epoch - CCSDS_EPOCH) // datetime.timedelta(milliseconds=1)
        days, ms = divmod(epoch_ms, MS_PER_DAY)
        flags = int(self.state_held) | int(self.configured_destination) << 1
        counts = (
            self.exposures, self.overruns, self.skipped, self.received, self.rejected,
            self.commands, self.states, self.sent, self.send_failures,
        )  # fmt: skip
        return HOUSEKEEPING.pack(
            CdsShortTimestamp(days, ms, init_dt_unix_stamp=False).pack(),
            MODES.index(str(self.mode)),
            flags,
            *(c % (1 << 32) for c in counts),
            self.last_cycle_ms,
            self.max_cycle_ms,
            self.state_age_s,
        )

    @classmethod
    def unpack(cls, data):
        if len(data) != HOUSEKEEPING.size:
            raise ValueError(f"housekeeping has {len(data)} bytes; expected {HOUSEKEEPING.size}")
        code, mode, flags, *counts, last, longest, age = HOUSEKEEPING.unpack(data)
        return cls(TimeCode.utc(code), MODES[mode], bool(flags & 1), bool(flags & 2),
                   *counts, last, longest, age)  # fmt: skip


@dataclass(frozen=True)
class EventReport:
    """An event packet's contents (APID 0x0A4): its :class:`Event` code byte, then its text
    in UTF-8 (at most 1,024 bytes, cut at a character).

    Parameters
    ----------
    event : Event
    text : str
    """

    event: Event
    text: str

    @property
    def name(self):
        """The event's name (``Event.name``)."""
        return self.event.name

    def pack(self):
        """The packet's user data.

        Returns
        -------
        bytes
        """
        raw = self.text.encode("utf-8")[:_MAX_TEXT]
        return bytes([int(self.event)]) + raw.decode("utf-8", "ignore").encode("utf-8")

    @classmethod
    def unpack(cls, data):
        """An EventReport from a packet's user data.

        Parameters
        ----------
        data : bytes

        Returns
        -------
        EventReport
        """
        return cls(Event(data[0]), bytes(data[1:]).decode("utf-8"))


@dataclass(frozen=True)
class Telemetry:
    """One telemetry packet as received: APID, sequence count, time tag (``time`` the
    sensor time, s, once the client knows the epoch, else None; ``utc`` its UTC datetime),
    ``kind`` ("response", "housekeeping" or "event"), the decoded ``message`` (an AVGS
    Message, a Housekeeping or an EventReport) and the raw datagram."""

    apid: int
    count: int
    time: float | None
    utc: datetime.datetime
    kind: str
    message: object
    raw: bytes
