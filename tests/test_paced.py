"""The paced mode of `avgsim serve` (loopback only): CCSDS space packets and CDS time codes
laid out as the standards say, a session on the sensor's own clock at its rates, bad input
answered with named errors, a lost peer and overruns survived, a prompt stop
(docs/interface.md, "Paced")."""

import dataclasses
import datetime
import itertools
import signal
import socket
import struct
import threading
import time

import numpy as np
import pytest
from spacepackets.ccsds import PacketType
from spacepackets.ccsds.time import CdsShortTimestamp

from avgsim.interfaces.paced import (
    APID_AVGS,
    APID_EVENT,
    APID_HOUSEKEEPING,
    APID_STATE,
    Event,
    Housekeeping,
    PacedClient,
    PacedError,
    PacedServer,
    TimeCode,
    pack_packet,
    parse_addresses,
    parse_packet,
)
from avgsim.interfaces.serve import SensorService
from avgsim.pipeline import messages as msg
from avgsim.pipeline.iload import spot_iload
from avgsim.sim import approach
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor
from helpers import TOL, serve_until_signal

EPOCH = datetime.datetime(2030, 1, 1, tzinfo=datetime.UTC)
DRAWN = default_sensor().replace(iload=spot_iload())  # the OCT that suits drawn spots
TRAJECTORY = approach(60.0, 20.0, 3.0, seed=5)
R0, T0 = TRAJECTORY(TRAJECTORY.start)  # 60 m, near the boresight
OFF_FIELD = np.array([40.0, 40.0, 0.0])  # 45 degrees off the boresight: nothing to see


class FakeClock:
    """The server's time, advanced only by its sleeps (and by ``stall``), about 50 times
    faster than real time: rendering takes no simulated time unless a test says so."""

    def __init__(self):
        self.t, self.stall = 0.0, 0.0

    def clock(self):
        return self.t

    def sleep(self, dt):
        self.t += dt + self.stall
        self.stall = 0.0
        time.sleep(min(0.02 * dt, 0.002))


class Running:
    """A server's loop in a thread; on exit it must stop promptly and without an error."""

    def __init__(self, server):
        self.server, self.errors = server, []
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        try:
            self.server.run()
        except BaseException as e:
            self.errors.append(e)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.stop.set()
        self.thread.join(timeout=10)
        alive = self.thread.is_alive()
        self.server.close()
        assert not alive and not self.errors, self.errors


def drawn_source(seed=3):
    """The frame source a drawn service of DRAWN makes (for a test to wrap)."""
    return SensorService(DRAWN, ApproachConfig(seed=seed), frames="drawn").source


def fake_server(fake, source=None, **kw):
    service = SensorService(DRAWN, ApproachConfig(seed=3), frames="drawn", source=source)
    return PacedServer(service, epoch=EPOCH, clock=fake.clock, sleep=fake.sleep, **kw)


def responses(tms, kind=None):
    return [tm for tm in tms if tm.apid == APID_AVGS and (kind is None or
            isinstance(tm.message, kind))]  # fmt: skip


def housekeeping(tms):
    return [tm for tm in tms if tm.apid == APID_HOUSEKEEPING]


def collect(client, until):
    """Telemetry until ``until(received)``, for 30 s at most (a test does not hang)."""
    return client.collect(until, limit_s=30)


def reply(client):
    """The next telemetry packet that is not housekeeping (which comes once a second)."""
    return collect(client, lambda got: got[-1].kind != "housekeeping")[-1]


def reply_in(tms):
    return next(tm for tm in tms if tm.kind != "housekeeping")


def hk_after(got, exposures):
    """The latest packet is housekeeping that counts at least ``exposures``."""
    return got[-1].kind == "housekeeping" and got[-1].message.exposures >= exposures


def test_space_packet_headers_have_the_ccsds_bit_layout():
    code = TimeCode(EPOCH).pack(0.0)
    raw = pack_packet(PacketType.TM, 0x0A1, 5, code, b"\x01\x02\x03")
    # byte 0: version 000, type 0 (TM), secondary header 1, APID bits 10-8 000: 0000 1000
    # byte 1: APID bits 7-0: 1010 0001; bytes 2-3: sequence flags 11, count 5 (14 bits):
    # 1100 0000 0000 0101; bytes 4-5: data field 7 + 3 octets, less one: 9
    assert raw[:6] == bytes([0b0000_1000, 0b1010_0001, 0b1100_0000, 0b0000_0101, 0, 9])
    assert raw[6:] == code + b"\x01\x02\x03" and len(raw) == 6 + 9 + 1
    state = pack_packet(PacketType.TC, 0x5A5, 16383, code, bytes(96))
    # type 1 (TC), secondary header 1, APID 101 1010 0101; count 16383 fills its 14 bits;
    # data field 7 + 96 octets, less one: 102
    assert state[:6] == bytes([0b0001_1101, 0b1010_0101, 0xFF, 0xFF, 0, 102])
    # the 14-bit count wraps
    assert pack_packet(PacketType.TM, 0x0A1, 16384, code, b"")[2:4] == bytes([0b1100_0000, 0])
    p = parse_packet(state, ptype=PacketType.TC, apids=(0x5A5,))
    assert (p.type, p.apid, p.count, p.time_code, p.data) == (
        PacketType.TC, 0x5A5, 16383, code, bytes(96))  # fmt: skip
    assert (APID_AVGS, APID_STATE, APID_HOUSEKEEPING, APID_EVENT) == (0xA1, 0xA2, 0xA3, 0xA4)


def test_cds_time_codes_decode_to_the_exposure_time():
    tc = TimeCode(EPOCH)
    # 1958-01-01 to 2030-01-01: 72 years of 365 days and 18 leap days (1960, ..., 2028)
    assert tc.epoch_ms == (72 * 365 + 18) * 86_400_000
    # 01:02:03.456 on the epoch's day: P-field 0100 0000 (CDS, 1958 epoch, 16-bit day, no
    # sub-ms), day 26298 = 0x66BA, 3,723,456 ms of day = 0x0038D0C0
    code = tc.pack(3723.456)
    assert code == bytes.fromhex("4066ba0038d0c0")
    assert tc.seconds(code) == 3723.456
    assert TimeCode.unpack(code) == (26298, 3_723_456)
    # the library's own reading of it is the same instant
    assert CdsShortTimestamp.unpack(code).as_datetime() == EPOCH + datetime.timedelta(
        hours=1, minutes=2, seconds=3, milliseconds=456
    )
    assert tc.pack(86_400.1) == bytes.fromhex("4066bb00000064")  # the next day, 100 ms
    # an exposure time (k / 10 s) is its millisecond
    assert tc.pack(0.1 + 0.2) == tc.pack(0.3) and tc.seconds(tc.pack(0.1 + 0.2)) == 0.3
    # an epoch of its own: sensor time 0 is day 26298 + 1, 12:00
    noon = TimeCode(EPOCH + datetime.timedelta(days=1, hours=12))
    assert noon.pack(0.0) == bytes.fromhex("4066bb02932e00")  # 43,200,000 ms
    with pytest.raises(PacedError, match="TIME_CODE: P-field is 0x48"):
        TimeCode.unpack(b"\x48" + code[1:])  # an agency epoch
    with pytest.raises(PacedError, match="ms of day is 86401000"):
        TimeCode.unpack(b"\x40\x00\x01" + struct.pack(">I", 86_401_000))


def test_a_paced_session_runs_at_the_sensors_rates():
    fake = FakeClock()
    server = fake_server(fake)
    with Running(server), PacedClient(server.address, epoch=EPOCH) as client:
        client.command(msg.AcquisitionCommand(range_estimate=60.0))
        client.state(R0, OFF_FIELD, time=0.0)  # the target outside the field: Acquisition
        first = collect(client, lambda got: hk_after(got, 12))
        assert first[0].kind == "response" and isinstance(first[0].message, msg.AckResponse)
        ack = first[0].message
        assert ack.command == msg.AcquisitionCommand.TYPE and ack.mode == "acquisition"
        client.state(R0, T0, time=first[-1].time)  # the target in view: Track
        second = collect(client, lambda got: len(responses(got, msg.TrackResponse)) >= 12)
    tms = first + second
    # every AVGS packet's time tag is its own time field (exposure or handling), to the ms
    for tm in responses(tms):
        assert tm.time == round(tm.message.time, 3)
    acq = [tm.time for tm in responses(tms, msg.AcquisitionResponse)]
    track = [tm.time for tm in responses(tms, msg.TrackResponse)]
    assert len(acq) >= 6 and len(track) >= 12
    # exposures on the 10 Hz grid; Acquisition reports each 0.2 s exposure, Track each
    # second 0.1 s one
    assert all(abs(10 * t - round(10 * t)) < 1e-9 for t in acq + track)
    np.testing.assert_allclose(np.diff(acq), 0.2, atol=TOL["clock_s"])
    np.testing.assert_allclose(np.diff(track), 0.2, atol=TOL["clock_s"])
    assert track[0] == pytest.approx(acq[-1] + 0.3)  # Track: exposures at +0.2 and +0.3
    # housekeeping once a second: 5 exposures a second in Acquisition, 10 in Track
    hk = housekeeping(tms)
    np.testing.assert_allclose(np.diff([tm.time for tm in hk]), 1.0, atol=TOL["clock_s"])
    rates = {"acquisition": [], "track": []}
    for a, b in itertools.pairwise(hk):
        if a.message.mode == b.message.mode and a.message.exposures > 0:  # a whole second
            rates[a.message.mode].append(b.message.exposures - a.message.exposures)
    assert len(rates["acquisition"]) >= 1 and set(rates["acquisition"]) == {5}
    assert len(rates["track"]) >= 1 and set(rates["track"]) == {10}
    assert all(tm.message.epoch == EPOCH and not tm.message.configured_destination for tm in hk)
    assert hk[-1].message.overruns == 0 and hk[-1].message.state_held
    assert not any(r.message.lrt_found for r in responses(first, msg.AcquisitionResponse))
    # Track at the truth it was given
    for tm in responses(tms, msg.TrackResponse):
        est = tm.message.lrt if tm.message.lrt.found else tm.message.srt
        rel = TOL["track_range_rel"]
        assert est.found and est.range == pytest.approx(np.linalg.norm(T0), rel=rel)
    # each APID's sequence counts are consecutive from 0
    for apid in (APID_AVGS, APID_HOUSEKEEPING):
        counts = [tm.count for tm in tms if tm.apid == apid]
        assert counts == list(range(len(counts)))
    assert not [tm for tm in tms if tm.apid == APID_EVENT]


def _tc(word0, flags_count, data_field):
    """A hand-made packet: the first two header words, then the length field and data."""
    return struct.pack(">HHH", word0, flags_count, len(data_field) - 1) + data_field


class Failing:
    """A frame source that raises once when told to (a renderer that falls over)."""

    def __init__(self, source):
        self.source, self.fail_next = source, False

    def __call__(self, request, pose):
        if self.fail_next:
            self.fail_next = False
            raise RuntimeError("the renderer fell over")
        return self.source(request, pose)


def test_bad_packets_get_named_errors_and_the_server_goes_on():
    fake = FakeClock()
    source = Failing(drawn_source())
    server = fake_server(fake, source=source)
    code = TimeCode(EPOCH).pack(1.0)
    cmd = msg.encode(msg.AcquisitionCommand(range_estimate=30.0))
    good = pack_packet(PacketType.TC, APID_AVGS, 0, code, cmd)
    flipped = bytes(cmd[:-1]) + bytes([cmd[-1] ^ 0xFF])
    R_bad = np.diag([2.0, 1.0, 1.0])
    bad = [  # (datagram, event, what its text says)
        (b"", Event.NOT_A_PACKET, "datagram of 0 bytes is shorter"),
        (b"hello", Event.NOT_A_PACKET, "datagram of 5 bytes"),
        (bytes([0b0011_1000]) + good[1:], Event.NOT_A_PACKET, "packet version is 1"),
        (good[:-3], Event.LENGTH, f"datagram has {len(good) - 3} bytes; its primary header "
                                  f"announces {len(good)}"),
        (good + b"\0", Event.LENGTH, "announces"),
        (pack_packet(PacketType.TM, APID_AVGS, 0, code, cmd), Event.PACKET_TYPE,
         "a TM packet; expected TC"),
        (pack_packet(PacketType.TC, 0x0B0, 0, code, cmd), Event.APID,
         "APID 0x0B0; expected 0x0A1 (AVGS) or 0x0A2 (state)"),
        (_tc(0x1800 | APID_AVGS, 0b01 << 14, code + cmd), Event.SEGMENTED, "flags 01"),
        (_tc(0x1000 | APID_AVGS, 0b11 << 14, code + cmd), Event.NO_TIME_TAG, "flag is 0"),
        (_tc(0x1800 | APID_AVGS, 0b11 << 14, b"\x40\x00\x01"), Event.NO_TIME_TAG,
         "data field of 3 bytes"),
        (_tc(0x1800 | APID_AVGS, 0b11 << 14, b"\x48" + code[1:] + cmd), Event.TIME_CODE,
         "P-field is 0x48"),
        (pack_packet(PacketType.TC, APID_STATE, 0, code, bytes(95)), Event.STATE,
         "state has 95 bytes of user data; expected 96"),
        (pack_packet(PacketType.TC, APID_STATE, 0, code, struct.pack(">12d", *R_bad.ravel(),
         10, 0, 0)), Event.STATE, "not a rotation"),
        (pack_packet(PacketType.TC, APID_STATE, 0, code, struct.pack(">12d", *np.eye(3).ravel(),
         np.nan, 0, 0)), Event.STATE, "finite"),
        (pack_packet(PacketType.TC, APID_STATE, 0, code, struct.pack(">12d", *np.eye(3).ravel(),
         -5, 0, 0)), Event.STATE, "not in front of the sensor"),
    ]  # fmt: skip
    with Running(server), PacedClient(server.address, epoch=EPOCH, timeout_s=5) as client:
        for datagram, event, text in bad:
            client.send_raw(datagram)
            tm = reply(client)
            assert tm.kind == "event" and tm.message.event == event, (datagram, tm)
            assert tm.message.text.startswith(event.name + ": ") and text in tm.message.text
        # a state tagged a century ahead of the sensor clock is refused (MAX_STATE_LEAD_S):
        # held, it would make every current state stale
        client.state(R0, T0, time=100 * 365.25 * 86400.0)
        tm = reply(client)
        assert tm.message.event == Event.STATE and "ahead of the sensor clock" in tm.message.text
        # a state older than the one held is refused
        now = fake.t
        client.state(R0, T0, time=now + 0.5)
        client.state(R0, T0, time=now)
        tm = reply(client)
        assert tm.message.event == Event.STALE_STATE
        assert "older than the one held" in tm.message.text
        # a bad AVGS packet in a good telecommand: the sensor's own ErrorResponse
        for packet, reason in (
            (flipped, "CRC-32 mismatch"),
            (b"\xa5\x5a\x01garbage", "packet of 10 bytes is shorter"),
            (b"", "packet of 0 bytes is shorter"),
            (msg.encode(msg.UploadChunkCommand(offset=0, data=b"x")), "not allowed in standby"),
        ):
            client.command(packet)
            tm = reply(client)
            assert isinstance(tm.message, msg.ErrorResponse) and reason in tm.message.reason
        # and the sensor goes on
        client.command(msg.AcquisitionCommand(range_estimate=60.0))
        tms = collect(client, lambda got: hk_after(got, 3))
        assert isinstance(reply_in(tms).message, msg.AckResponse)
        assert responses(tms, msg.AcquisitionResponse)
        hk = tms[-1].message
        assert hk.rejected == len(bad) + 2 and hk.commands == 4 + 1 and hk.states == 1
        assert not [tm for tm in tms if tm.apid == APID_EVENT]  # nothing wrong since
        # a cycle that fails is an event, and the next exposure goes ahead
        source.fail_next = True
        tms = collect(client, lambda got: len(responses(got, msg.TrackResponse)) >= 3)
        events = [tm for tm in tms if tm.kind == "event"]
        assert len(events) == 1 and events[0].message.event == Event.STEP_FAILED
        assert "RuntimeError: the renderer fell over" in events[0].message.text
        assert len([tm for tm in responses(tms) if tm.time > events[0].time]) >= 2
        # a command that fails inside the flight software is an event too
        sensor = server.service.sensor
        command = sensor.command

        def broken(packet):
            sensor.command = command
            raise RuntimeError("the flight software fell over")

        sensor.command = broken
        client.command(msg.AcquisitionCommand(range_estimate=40.0))
        tm = collect(client, lambda got: got[-1].kind == "event")[-1]
        assert tm.message.event == Event.STEP_FAILED and "command at" in tm.message.text
        assert "RuntimeError: the flight software fell over" in tm.message.text
    assert [e[1] for e in server.events] == [e for _, e, _ in bad] + [
        Event.STATE, Event.STALE_STATE, Event.STEP_FAILED, Event.STEP_FAILED]  # fmt: skip


def test_the_server_refuses_settings_it_cannot_run_with():
    """A poll or housekeeping interval that is not a positive number of seconds would spin
    the loop or stop it: refused when the server is made."""
    service = SensorService(DRAWN, ApproachConfig(seed=3), frames="drawn")
    for kw, text in (
        ({"poll_s": 0.0}, "poll_s is 0.0"),
        ({"poll_s": float("nan")}, "poll_s is nan"),
        ({"housekeeping_s": -1.0}, "housekeeping_s is -1.0"),
    ):
        with pytest.raises(ValueError, match=text):
            PacedServer(service, **kw)


def test_a_peer_that_goes_away_does_not_stop_the_server():
    # telemetry to the last sender: a client vanishes, another takes over
    fake = FakeClock()
    server = fake_server(fake)
    with Running(server):
        with PacedClient(server.address, epoch=EPOCH) as gone:
            gone.command(msg.AcquisitionCommand(range_estimate=60.0))
            gone.state(R0, T0, time=0.0)
            assert isinstance(gone.receive().message, msg.AckResponse)
        sent = server.sent
        deadline = time.monotonic() + 5
        while server.sent < sent + 20 and time.monotonic() < deadline:
            time.sleep(0.01)  # telemetry goes on to a closed port
        with PacedClient(server.address, epoch=EPOCH) as new:
            new.state(R0, T0, time=fake.t)
            tms = collect(new, lambda got: len(housekeeping(got)) >= 2)
        assert responses(tms, msg.TrackResponse) and tms[-1].message.exposures > 20
    # telemetry to a configured address nobody listens at
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    closed = probe.getsockname()
    probe.close()
    fake = FakeClock()
    server = fake_server(fake, telemetry_to=closed)
    with Running(server), PacedClient(server.address, epoch=EPOCH) as client:
        client.command(msg.AcquisitionCommand(range_estimate=60.0))
        client.state(R0, T0, time=0.0)
        deadline = time.monotonic() + 10
        while server.exposures < 20 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert client.receive(0.1) is None  # it all went to the configured address
        hk = server.housekeeping()
        assert hk.exposures >= 20 and hk.sent + hk.send_failures > 10
        assert hk.configured_destination and hk.mode == "track"


def test_overruns_are_counted_and_skip_to_the_next_tick():
    fake = FakeClock()
    source = drawn_source()
    slow = {"left": 4}

    def slow_source(request, pose):  # the first four exposures take 250 ms of the server's time
        if slow["left"] > 0:
            slow["left"] -= 1
            fake.t += 0.25
        return source(request, pose)

    server = fake_server(fake, source=slow_source)
    with Running(server), PacedClient(server.address, epoch=EPOCH) as client:
        client.command(msg.AcquisitionCommand(range_estimate=60.0))
        client.state(R0, T0, time=0.0)
        tms = collect(client, lambda got: len(responses(got, msg.TrackResponse)) >= 3)
        fake.stall = 0.5  # the loop stalls (half a second late)
        tms += collect(client, lambda got: got[-1].kind == "event")
        tms += collect(client, lambda got: len(responses(got, msg.TrackResponse)) >= 5)
    events = [tm.message for tm in tms if tm.kind == "event"]
    assert all(e.event == Event.OVERRUN for e in events)
    took = [e.text for e in events if "took 250 ms" in e.text]
    late = [e.text for e in events if "ms late" in e.text]
    assert len(took) == 4 and len(late) == 1
    # Acquisition (period 0.2 s): the next 10 Hz tick after 250 ms is 300 ms on, one
    # exposure skipped; Track (0.1 s): 300 ms on, two skipped
    assert "over its 200 ms period; 1 exposure(s) skipped" in took[0]
    assert all("over its 100 ms period; 2 exposure(s) skipped" in t for t in took[1:])
    acq = responses(tms, msg.AcquisitionResponse)
    track = [tm.time for tm in responses(tms, msg.TrackResponse)]
    assert len(acq) == 1
    # the exposures after an overrun are on the grid, 0.3 s apart: no lag carried
    assert track[0] == pytest.approx(acq[0].time + 0.3 + 0.3)  # its pair at +0.3 and +0.6
    assert track[1] == pytest.approx(track[0] + 0.3 + 0.3)
    assert all(abs(10 * t - round(10 * t)) < 1e-9 for t in track)
    hk = server.housekeeping()
    # the stall: half a second late in Track, five 0.1 s exposures skipped
    assert hk.overruns == 5 and hk.skipped == 1 + 2 * 3 + 5 and hk.exposures > 8
    # after the overruns Track reports every 0.2 s again
    assert track[-1] - track[-2] == pytest.approx(0.2)


def test_the_stop_event_ends_the_loop_promptly():
    service = SensorService(DRAWN, ApproachConfig(seed=3), frames="drawn")
    server = PacedServer(service, epoch=EPOCH)  # the real clock
    with Running(server) as running, PacedClient(server.address) as client:
        client.command(msg.AcquisitionCommand(range_estimate=60.0))
        client.state(R0, T0, time=EPOCH)  # a UTC time tag: the client has no epoch yet
        assert isinstance(client.receive().message, msg.AckResponse)
        assert client.time_code is None
        tms = collect(client, lambda got: got[-1].kind == "housekeeping" and responses(got))
        assert client.time_code.epoch == EPOCH  # the client learnt the epoch from it
        assert tms[-1].time == pytest.approx(server.now(), abs=TOL["wall_clock_s"])
        start = time.monotonic()  # the sensor imaging in real time
        server.stop.set()
        running.thread.join(timeout=5)
        assert not running.thread.is_alive() and time.monotonic() - start < 0.5
    hk = server.housekeeping()
    assert hk.exposures > 0 and hk.commands == 1 and hk.epoch == EPOCH
    f32 = {k: float(np.float32(getattr(hk, k))) for k in ("last_cycle_ms", "max_cycle_ms")}
    assert Housekeeping.unpack(hk.pack()) == dataclasses.replace(hk, **f32)
    assert 0 < hk.state_age_s < 10  # the state's tag is the epoch, sensor time 0
    with PacedClient(("127.0.0.1", 9)) as client, pytest.raises(PacedError, match="NOT_A_PACKET"):
        client.decode(b"x")


@pytest.mark.slow
def test_the_command_serves_paced_until_sigint():
    from typer.testing import CliRunner

    from avgsim.cli import app

    for value in ("5556", "127.0.0.1:port", "a:1,b:2,c:3", "127.0.0.1:1,127.0.0.1:0"):
        bad = CliRunner().invoke(app, ["serve", "--frames", "drawn", "--paced", value])
        assert bad.exit_code == 2 and f"--paced is {value!r}" in bad.output, bad.output
    assert parse_addresses("127.0.0.1:5556,127.0.0.1:5557") == (
        ("127.0.0.1", 5556), ("127.0.0.1", 5557))  # fmt: skip
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()

    def talk(proc):  # a command answered once the server is up
        with PacedClient(("127.0.0.1", port)) as client:
            deadline, ack = time.monotonic() + 60, None
            while ack is None and time.monotonic() < deadline and proc.poll() is None:
                client.command(msg.StandbyCommand())
                tm = client.receive(0.5)
                ack = tm if tm is not None and tm.kind == "response" else None
            assert ack is not None and isinstance(ack.message, msg.AckResponse)

    code, err = serve_until_signal(
        ["--frames", "drawn", "--paced", f"127.0.0.1:{port}"], talk, signal.SIGINT
    )
    assert code == 0, err
    assert f"on udp://127.0.0.1:{port} (paced: telemetry to the last sender" in err
    assert "stopped after 0 exposures, " in err
