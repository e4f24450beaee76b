"""The paced mode of ``avgsim serve``: the sensor on its own clock, CCSDS space packets
over UDP (docs/interface.md, "Paced").

Where the lockstep server (:mod:`avgsim.interfaces.serve`) images only when a client asks, a
:class:`PacedServer` runs the sensor as hardware runs: on a clock of its own, at the
imaging period of its mode (0.1 s in Track, 0.2 s in the other imaging modes), each
exposure taken at the truth of the latest state message. Everything on the link is a CCSDS
space packet (CCSDS 133.0-B-2) carried one per UDP datagram:

* telecommands in: an AVGS command packet (APID ``0x0A1``) or a truth state (``0x0A2``);
* telemetry out: the sensor's AVGS response packets (``0x0A1``), housekeeping once a second
  (``0x0A3``) and events, the named errors and overruns (``0x0A4``).

Each packet has the secondary header flag set and a CDS short time code (CCSDS 301.0-B-4,
1958 epoch, 7 bytes) as its secondary header; a telemetry packet's time code is the sensor
time of what it reports (an exposure, a command's handling), ``epoch + sensor time``.

Plain space packets, not PUS (ECSS-E-ST-70-41C): the AVGS packets already carry their
message type and a CRC-32, so PUS's service types and packet error control would say the
same twice; a PUS ground segment can still route them by APID.

:class:`SensorService` stays the one place that validates a truth and steps the sensor:
the server hands it the same requests a lockstep client would (a command packet, or a
pose), so both transports share one behaviour. :class:`PacedClient` is the other end, for
tests and users.
"""

import datetime
import json
import logging
import math
import select
import socket
import struct
import threading
import time as _time
from collections import deque
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from spacepackets.ccsds import PacketType, SequenceFlags, SpacePacket, SpacePacketHeader
from spacepackets.ccsds.time import CdsShortTimestamp

from avgsim.interfaces.serve import SensorService, ServeError
from avgsim.pipeline import messages as msg
from avgsim.pipeline.sensor import MODES, PERIOD

__all__ = [
    "APID_AVGS",
    "APID_EVENT",
    "APID_HOUSEKEEPING",
    "APID_STATE",
    "CCSDS_EPOCH",
    "HOUSEKEEPING",
    "STATE",
    "Event",
    "EventReport",
    "Housekeeping",
    "PacedClient",
    "PacedError",
    "PacedServer",
    "Packet",
    "Telemetry",
    "TimeCode",
    "pack_packet",
    "parse_addresses",
    "parse_packet",
    "serve_paced",
]

log = logging.getLogger("avgsim.paced")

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

#: The sensor's base tick, Hz: exposures fall on multiples of 0.1 s of sensor time.
TICK_HZ = 10
#: An exposure the loop reaches more than this late is missed (an overrun), s.
LATE_S = 0.05
_EPS = 1e-6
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
    """An event packet's contents (APID 0x0A4): its :class:`Event` and text."""

    event: Event
    text: str

    @property
    def name(self):
        return self.event.name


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


# -- the server ------------------------------------------------------------------------------


def _grid(t):
    """The first 10 Hz tick at or after sensor time ``t`` (its index)."""
    return math.ceil(t * TICK_HZ - _EPS * TICK_HZ)


def _text(s):
    raw = s.encode("utf-8")[:_MAX_TEXT]
    return raw.decode("utf-8", "ignore").encode("utf-8")


class PacedServer:
    """One :class:`SensorService` run on its own clock, over UDP (the module docstring).

    Parameters
    ----------
    service : SensorService
    bind : (host, port)
        The UDP address telecommands and states come to (port 0: any free one; the bound
        address is ``address``).
    telemetry_to : (host, port), optional
        Where telemetry goes; default the address the last valid packet came from (nothing
        is sent before one has come, except an event answering a bad datagram, which goes
        to its sender).
    epoch : datetime.datetime, optional
        The UTC instant of sensor time 0; default now, when the server is made.
    clock, sleep : callable, optional
        ``clock() -> s`` (default ``time.monotonic``) and ``sleep(s)``: the server's time.
        Sensor time is ``clock() - clock()`` at construction. The default sleep waits on the
        socket (a datagram ends it early); an injected one (with an injected clock) lets a
        test run faster than real time.
    stop : threading.Event, optional
        Set it to end :meth:`run` (a signal handler can): the loop checks it at least every
        ``poll_s`` and after each cycle.
    housekeeping_s : float
        The housekeeping period, s of sensor time.
    """

    def __init__(
        self,
        service,
        *,
        bind=("127.0.0.1", 0),
        telemetry_to=None,
        epoch=None,
        clock=None,
        sleep=None,
        stop=None,
        housekeeping_s=1.0,
        poll_s=0.05,
    ):
        if not isinstance(service, SensorService):
            raise TypeError(
                f"PacedServer(): service is {type(service).__name__}; expected SensorService"
            )
        if not (math.isfinite(housekeeping_s) and housekeeping_s > 0):
            raise ValueError(f"PacedServer(): housekeeping_s is {housekeeping_s}; expected > 0")
        if not (math.isfinite(poll_s) and poll_s > 0):
            raise ValueError(f"PacedServer(): poll_s is {poll_s}; expected seconds > 0")
        self.service = service
        self.stop = stop if stop is not None else threading.Event()
        self._clock = clock or _time.monotonic
        self._sleep = sleep
        self.housekeeping_s, self.poll_s = float(housekeeping_s), float(poll_s)
        if epoch is None:
            epoch = datetime.datetime.now(datetime.UTC)
        self.time_code = TimeCode(epoch)
        self.epoch = self.time_code.epoch
        self.telemetry_to = None if telemetry_to is None else (str(telemetry_to[0]),
                                                               int(telemetry_to[1]))  # fmt: skip
        self._to = self.telemetry_to
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((str(bind[0]), int(bind[1])))
            self._sock.setblocking(False)
        except BaseException:
            self._sock.close()
            raise
        self.address = self._sock.getsockname()
        self._t0 = self._clock()
        self._counts = {a: 0 for a in (APID_AVGS, APID_HOUSEKEEPING, APID_EVENT)}
        self._state = None  # ((R_sensor_target, t_sensor) as lists, time tag)
        self._next = 0  # the 10 Hz tick of the next exposure
        self._idle = True  # not imaging at the last pass (a mode that does not, no state)
        self._hk_next = 0.0
        self.events = deque(maxlen=1000)  # (sensor time, Event, text), the latest
        self.exposures = self.overruns = self.skipped = 0
        self.received = self.rejected = self.commands = self.states = 0
        self.sent = self.send_failures = 0
        self.last_cycle_ms = self.max_cycle_ms = 0.0
        self.state_age_s = math.nan

    # -- clock -------------------------------------------------------------------------

    def now(self):
        """Sensor time, s: the server's clock since it was made."""
        return self._clock() - self._t0

    def _hold_sensor_clock(self, t):
        # The Sensor keeps a simulated clock that advances only when it images; here it
        # follows the server's, so that every packet's time field (Ack, Error, each cycle's
        # response) is the time of its handling or exposure.
        self.service.sensor.time = t

    # -- the loop -----------------------------------------------------------------------

    def run(self):
        """Serve until ``stop`` is set; bad input, lost peers and failed cycles are counted
        and published, never raised."""
        while not self.stop.is_set():
            self.run_once()

    def run_once(self):
        """One pass of the loop: take the datagrams waiting, publish housekeeping when due,
        make the exposure when due, else wait (at most ``poll_s``) for the next thing."""
        self._drain()
        now = self.now()
        if now + _EPS >= self._hk_next:
            self._housekeeping(now)
            self._hk_next = (math.floor(now / self.housekeeping_s + _EPS) + 1) * self.housekeeping_s
        sensor = self.service.sensor
        imaging = sensor.mode in PERIOD and self._state is not None
        if not imaging:
            self._idle = True
        else:
            if self._idle:  # the first exposure after idling: the first tick from now on
                self._next, self._idle = max(self._next, _grid(now)), False
            due = self._next / TICK_HZ
            if now + _EPS >= due:
                if now - due > LATE_S:
                    self._missed(now, f"the loop reached it {1e3 * (now - due):.0f} ms late")
                else:
                    self._cycle()
                return
        # wait for a datagram (a command, a state), housekeeping or the next exposure
        wait = min(self._hk_next - now, self.poll_s)
        if imaging:
            wait = min(wait, self._next / TICK_HZ - now)
        self._wait(max(wait, 0.0))

    def _wait(self, dt):
        if self._sleep is not None:
            self._sleep(dt)
        else:
            select.select([self._sock], [], [], dt)

    def _cycle(self):
        k = self._next
        t = k / TICK_HZ
        sensor = self.service.sensor
        p = round(PERIOD[sensor.mode] * TICK_HZ)  # the exposure's period, ticks
        R, tv = self._state[0]
        header = {"pose": {"R_sensor_target": R, "t_sensor": tv}}
        self._hold_sensor_clock(t)
        start = self._clock()
        try:
            frames = self.service.handle([json.dumps(header).encode("utf-8")])
            head = json.loads(frames[0])
            if not head.get("ok"):
                raise ServeError(head.get("error"))
        except Exception as e:  # a failed cycle is reported, never the end of the loop
            self._event(Event.STEP_FAILED, f"exposure at t={t:.3f} s: {type(e).__name__}: {e}", t)
        else:
            self.exposures += 1
            self.state_age_s = t - self._state[1]
            for packet in frames[1:]:
                self._send(APID_AVGS, t, packet)
        self.last_cycle_ms = 1e3 * (self._clock() - start)
        self.max_cycle_ms = max(self.max_cycle_ms, self.last_cycle_ms)
        self._next = k + p
        end = self.now()
        if end > self._next / TICK_HZ + _EPS:
            self._missed(
                end,
                f"the cycle at t={t:.3f} s took {self.last_cycle_ms:.0f} ms, over its "
                f"{1e3 * p / TICK_HZ:.0f} ms period",
                period=p,
            )

    def _missed(self, now, why, period=None):
        """An overrun: the exposures due before ``now`` are skipped (not made late) and the
        next one is on the first 10 Hz tick after it."""
        p = period or round(PERIOD.get(self.service.sensor.mode, 0.1) * TICK_HZ)
        new = max(_grid(now), self._next + 1)
        skipped = math.ceil((new - self._next) / p)
        self.overruns += 1
        self.skipped += skipped
        self._next = new
        self._event(
            Event.OVERRUN,
            f"{why}; {skipped} exposure(s) skipped, the next at t={new / TICK_HZ:.3f} s",
            now,
        )

    # -- input ----------------------------------------------------------------------------

    def _drain(self, limit=256):
        for _ in range(limit):
            try:
                data, addr = self._sock.recvfrom(1 << 16)
            except BlockingIOError:
                return
            except OSError:  # an ICMP error reported on the socket (a peer gone)
                continue
            self._datagram(data, addr)

    def _datagram(self, data, addr):
        self.received += 1
        now = round(self.now() * 1000) / 1000  # to the millisecond of the time codes
        try:
            packet = parse_packet(data, ptype=PacketType.TC, apids=(APID_AVGS, APID_STATE))
        except PacedError as e:
            self._reject(e, addr, now)
            return
        if self.telemetry_to is None:
            self._to = addr
        if packet.apid == APID_AVGS:
            self._command(packet, now)
        else:
            self._take_state(packet, addr, now)

    def _reject(self, error, addr, now):
        self.rejected += 1
        text = f"{error} (from {addr[0]}:{addr[1]})"
        self._event(error.event, text, now, to=self._to or addr)

    def _command(self, packet, now):
        """One AVGS command, handed to the sensor now: its Ack or Error goes out at once (a
        packet the sensor cannot decode gets the sensor's own ErrorResponse)."""
        self.commands += 1
        self._hold_sensor_clock(now)
        # the sensor refuses bad commands itself (its ErrorResponse); a failure inside it is
        # the service's error reply (SensorService.handle never raises), sent as an event
        frames = self.service.handle([b'{"op": "step"}', packet.data])
        head = json.loads(frames[0])
        if not head.get("ok"):
            self._event(Event.STEP_FAILED, f"command at t={now:.3f} s: {head.get('error')}", now)
            return
        for response in frames[1:]:
            self._send(APID_AVGS, now, response)

    def _take_state(self, packet, addr, now):
        if len(packet.data) != STATE.size:
            self._reject(
                PacedError(
                    Event.STATE,
                    f"state has {len(packet.data)} bytes of user data; expected {STATE.size} "
                    f"(R_sensor_target row by row and t_sensor: 12 big-endian doubles)",
                ),
                addr,
                now,
            )
            return
        values = np.array(STATE.unpack(packet.data))
        R, t = values[:9].reshape(3, 3).tolist(), values[9:].tolist()
        try:
            self.service.pose_of({"pose": {"R_sensor_target": R, "t_sensor": t}})
        except ServeError as e:
            self._reject(PacedError(Event.STATE, str(e)), addr, now)
            return
        tag = self.time_code.seconds(packet.time_code)
        if self._state is not None and tag < self._state[1]:
            self._reject(
                PacedError(
                    Event.STALE_STATE,
                    f"state at t={tag:.3f} s is older than the one held (t="
                    f"{self._state[1]:.3f} s); ignored",
                ),
                addr,
                now,
            )
            return
        self._state = ((R, t), tag)
        self.states += 1

    # -- output ---------------------------------------------------------------------------

    def _send(self, apid, t, data, to=None):
        """Publish one telemetry packet (a sequence count is used only by a packet that goes
        out; one lost in the socket still uses its count, as on a link)."""
        to = to or self._to
        if to is None:
            return
        try:
            raw = pack_packet(PacketType.TM, apid, self._counts[apid], self.time_code.pack(t), data)
        except PacedError as e:
            if apid != APID_EVENT:
                kind = type(msg.decode(data)).__name__ if apid == APID_AVGS else "housekeeping"
                self._event(e.event, f"{kind} at t={t:.3f} s not sent: {e.detail}", t)
            return
        self._counts[apid] = (self._counts[apid] + 1) % SEQUENCE_MODULO
        try:
            self._sock.sendto(raw, to)
            self.sent += 1
        except OSError as e:  # a peer gone, a full buffer: counted, never fatal
            self.send_failures += 1
            if self.send_failures == 1 or self.send_failures % 1000 == 0:
                log.warning("paced: telemetry to %s:%s failed (%s)", to[0], to[1], e)

    def _event(self, event, text, t, to=None):
        text = f"{Event(event).name}: {text}" if not text.startswith(Event(event).name) else text
        self.events.append((t, Event(event), text))
        log.log(logging.WARNING if event == Event.OVERRUN else logging.INFO, "paced: %s", text)
        self._send(APID_EVENT, t, bytes([int(event)]) + _text(text), to=to)

    def housekeeping(self):
        """The housekeeping now (what the next 0x0A3 packet would carry)."""
        return Housekeeping(
            epoch=self.epoch,
            mode=str(self.service.sensor.mode),
            state_held=self._state is not None,
            configured_destination=self.telemetry_to is not None,
            exposures=self.exposures,
            overruns=self.overruns,
            skipped=self.skipped,
            received=self.received,
            rejected=self.rejected,
            commands=self.commands,
            states=self.states,
            sent=self.sent,
            send_failures=self.send_failures,
            last_cycle_ms=self.last_cycle_ms,
            max_cycle_ms=self.max_cycle_ms,
            state_age_s=self.state_age_s,
        )

    def _housekeeping(self, now):
        self._send(APID_HOUSEKEEPING, now, self.housekeeping().pack())

    # -- lifetime ---------------------------------------------------------------------------

    def close(self):
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- the client ------------------------------------------------------------------------------


class PacedClient:
    """The other end of a :class:`PacedServer`: sends telecommands and states, receives and
    decodes telemetry.

    Parameters
    ----------
    server : (host, port)
        The server's UDP address.
    epoch : datetime.datetime, optional
        The server's epoch (sensor time 0). Default: learnt from the first housekeeping
        packet (until then, telemetry ``time`` is None and :meth:`state` needs ``time`` as
        a datetime).
    bind : (host, port)
        This client's address (telemetry comes back to it).
    timeout_s : float
        How long :meth:`receive` waits by default.
    """

    def __init__(self, server, *, epoch=None, bind=("127.0.0.1", 0), timeout_s=5.0):
        self.server = (str(server[0]), int(server[1]))
        self.time_code = None if epoch is None else TimeCode(epoch)
        self.timeout_s = float(timeout_s)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((str(bind[0]), int(bind[1])))
        except BaseException:
            self._sock.close()
            raise
        self.address = self._sock.getsockname()
        self._counts = {APID_AVGS: 0, APID_STATE: 0}
        self._last_code = None

    def _code(self, time):
        if isinstance(time, datetime.datetime):
            return TimeCode(time).pack(0.0)
        if time is not None:
            if self.time_code is None:
                raise PacedError(
                    Event.TIME_CODE,
                    "PacedClient: the server's epoch is not known yet (pass epoch=, or a "
                    "datetime, or wait for a housekeeping packet)",
                )
            return self.time_code.pack(time)
        if self._last_code is not None:
            return self._last_code
        return CdsShortTimestamp.now().pack()

    def send(self, apid, data, *, time=None):
        """Send one telecommand of ``apid`` with user data ``data``, time-tagged ``time``
        (sensor s or a UTC datetime; default the latest telemetry's tag, else now)."""
        raw = pack_packet(PacketType.TC, apid, self._counts[apid], self._code(time), data)
        self._counts[apid] = (self._counts[apid] + 1) % SEQUENCE_MODULO
        self.send_raw(raw)
        return raw

    def send_raw(self, datagram):
        """Send any bytes as one datagram (a test's malformed packet)."""
        self._sock.sendto(bytes(datagram), self.server)

    def command(self, command, *, time=None):
        """Send an AVGS command (a Message or its packet) as a telecommand (APID 0x0A1)."""
        packet = command if isinstance(command, bytes | bytearray) else msg.encode(command)
        return self.send(APID_AVGS, packet, time=time)

    def state(self, R_sensor_target, t_sensor, *, time):
        """Send the truth (the target's attitude and position in the sensor frame, metres)
        valid at ``time`` (sensor s, or a UTC datetime) as a state (APID 0x0A2)."""
        R = np.asarray(R_sensor_target, float).reshape(9)
        t = np.asarray(t_sensor, float).reshape(3)
        return self.send(APID_STATE, STATE.pack(*R, *t), time=time)

    def receive(self, timeout_s=None):
        """The next telemetry packet, decoded (:class:`Telemetry`), or None after
        ``timeout_s``. Raises PacedError for a datagram that is not the server's telemetry."""
        self._sock.settimeout(self.timeout_s if timeout_s is None else timeout_s)
        try:
            data, _ = self._sock.recvfrom(1 << 16)
        except (TimeoutError, BlockingIOError):  # a timeout of 0 polls
            return None
        return self.decode(data)

    def decode(self, data):
        """The :class:`Telemetry` of one telemetry datagram."""
        p = parse_packet(data, ptype=PacketType.TM,
                         apids=(APID_AVGS, APID_HOUSEKEEPING, APID_EVENT))  # fmt: skip
        try:
            if p.apid == APID_AVGS:
                kind, message = "response", msg.decode(p.data)
            elif p.apid == APID_HOUSEKEEPING:
                kind, message = "housekeeping", Housekeeping.unpack(p.data)
                if self.time_code is None:
                    self.time_code = TimeCode(message.epoch)
            else:
                if not p.data:
                    raise ValueError("an event without a code")
                kind = "event"
                message = EventReport(Event(p.data[0]), p.data[1:].decode("utf-8"))
        except (ValueError, IndexError, msg.MessageError) as e:
            raise PacedError(Event.LENGTH, f"telemetry of APID 0x{p.apid:03X}: {e}") from None
        self._last_code = p.time_code
        t = None if self.time_code is None else self.time_code.seconds(p.time_code)
        return Telemetry(p.apid, p.count, t, TimeCode.utc(p.time_code), kind, message, bytes(data))

    def collect(self, until=None, *, timeout_s=None, limit_s=None):
        """Receive telemetry until ``until(received)`` (the list so far, the latest last) is
        true, nothing comes for ``timeout_s``, or ``limit_s`` have passed; the list
        received."""
        out = []
        end = None if limit_s is None else _time.monotonic() + limit_s
        while (tm := self.receive(timeout_s)) is not None:
            out.append(tm)
            if until is not None and until(out):
                break
            if end is not None and _time.monotonic() > end:
                break
        return out

    def close(self):
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def serve_paced(service, bind=("127.0.0.1", 0), *, telemetry_to=None, stop=None, on_bound=None):
    """Serve ``service`` paced (a :class:`PacedServer` on UDP ``bind``) until ``stop`` is
    set; returns the final :class:`Housekeeping`. ``on_bound(endpoint)`` is called once the
    socket is bound, with ``udp://HOST:PORT`` and where telemetry goes and the epoch."""
    with PacedServer(service, bind=bind, telemetry_to=telemetry_to, stop=stop) as server:
        if on_bound is not None:
            host, port = server.address
            to = "the last sender" if telemetry_to is None else "{}:{}".format(*telemetry_to)
            on_bound(
                f"udp://{host}:{port} (paced: telemetry to {to}, epoch {server.epoch.isoformat()})"
            )
        server.run()
        return server.housekeeping()


def parse_addresses(text):
    """``HOST:PORT[,HOST:PORT]`` (the ``serve --paced`` option): the address to bind and
    where telemetry goes (None: to the last sender). ValueError naming what is wrong."""
    parts = str(text).split(",")
    if len(parts) > 2:
        raise ValueError(f"--paced is {text!r}; expected HOST:PORT or HOST:PORT,HOST:PORT")
    out = []
    for part in parts:
        host, sep, port = part.strip().rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(
                f"--paced is {text!r}: {part!r} is not HOST:PORT (a port 0-65535); expected "
                f"e.g. 127.0.0.1:5556 or 127.0.0.1:5556,127.0.0.1:5557"
            )
        out.append((host, int(port)))
    if len(out) == 2 and out[1][1] == 0:
        raise ValueError(f"--paced is {text!r}: telemetry cannot go to port 0")
    return out[0], (out[1] if len(out) == 2 else None)
