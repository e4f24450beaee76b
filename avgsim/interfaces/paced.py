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

:class:`SensorService` stays the one place that steps the sensor: the server calls its
``step`` with each command packet, and with the latest state (a ``serve.Pose``, validated
once, when it arrives) at each exposure, so both transports share one behaviour. The
packets and time codes are :mod:`avgsim.interfaces.ccsds`'s. :class:`PacedClient` is the
other end, for tests and users.
"""

import datetime
import logging
import math
import select
import socket
import threading
import time as _time
from collections import deque

import numpy as np
from spacepackets.ccsds import PacketType
from spacepackets.ccsds.time import CdsShortTimestamp

from avgsim.interfaces.ccsds import (
    APID_AVGS,
    APID_EVENT,
    APID_HOUSEKEEPING,
    APID_STATE,
    SEQUENCE_MODULO,
    STATE,
    Event,
    EventReport,
    Housekeeping,
    PacedError,
    Telemetry,
    TimeCode,
    pack_packet,
    parse_packet,
)
from avgsim.interfaces.serve import Pose, SensorService, ServeError
from avgsim.pipeline import messages as msg
from avgsim.pipeline.sensor import PERIOD

__all__ = ["LATE_S", "TICK_HZ", "PacedClient", "PacedServer", "parse_addresses", "serve_paced"]

log = logging.getLogger("avgsim.paced")

#: The sensor's base tick, Hz: exposures fall on multiples of 0.1 s of sensor time.
TICK_HZ = 10
#: An exposure the loop reaches more than this late is missed (an overrun), s.
LATE_S = 0.05
#: A state tagged more than this ahead of the sensor clock is refused, s: a host's state
#: is a measurement, not a forecast, and one accepted from far ahead would make every
#: current state older than it (stale) until a restart.
MAX_STATE_LEAD_S = 1.0
_EPS = 1e-6


# -- the server ------------------------------------------------------------------------------


def _grid(t):
    """The first 10 Hz tick at or after sensor time ``t`` (its index)."""
    return math.ceil(t * TICK_HZ - _EPS * TICK_HZ)


class _Endpoint:
    """A UDP socket's owner (``_sock``): closed by ``close`` or on leaving a ``with``."""

    def close(self):
        """Close the socket."""
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class PacedServer(_Endpoint):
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
        self._state = None  # (Pose, time tag) of the latest state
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
        self._hold_sensor_clock(t)
        start = self._clock()
        try:
            result = self.service.step(self._state[0])
        except Exception as e:  # a failed cycle is reported, never the end of the loop
            self._event(Event.STEP_FAILED, f"exposure at t={t:.3f} s: {type(e).__name__}: {e}", t)
        else:
            self.exposures += 1
            self.state_age_s = t - self._state[1]
            for response in result.responses:
                self._send(APID_AVGS, t, msg.encode(response))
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
        # sent as an event
        try:
            result = self.service.step(commands=[packet.data])
        except Exception as e:
            text = f"command at t={now:.3f} s: {type(e).__name__}: {e}"
            self._event(Event.STEP_FAILED, text, now)
            return
        for response in result.responses:
            self._send(APID_AVGS, now, msg.encode(response))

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
        try:
            pose = Pose.of((values[:9].reshape(3, 3), values[9:]))
        except ServeError as e:
            self._reject(PacedError(Event.STATE, str(e)), addr, now)
            return
        tag = self.time_code.seconds(packet.time_code)
        if not tag <= now + MAX_STATE_LEAD_S:
            self._reject(
                PacedError(
                    Event.STATE,
                    f"state at t={tag:.3f} s is over {MAX_STATE_LEAD_S:g} s ahead of the "
                    f"sensor clock (t={now:.3f} s); ignored",
                ),
                addr,
                now,
            )
            return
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
        self._state = (pose, tag)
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
        self._send(APID_EVENT, t, EventReport(Event(event), text).pack(), to=to)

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


# -- the client ------------------------------------------------------------------------------


class PacedClient(_Endpoint):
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
                message = EventReport.unpack(p.data)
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
