"""`avgsim serve` and its client (loopback only): a lockstep session replays bit for bit,
the sensor it serves estimates the truth it is given, bad requests get named errors and
never stop the server, a client that vanishes does not hang it (docs/interface.md)."""

import json
import signal
import threading
import time

import numpy as np
import pytest
import zmq

from avgsim.interfaces.client import ClientError, SensorClient
from avgsim.interfaces.serve import PROTOCOL, SensorService, serve
from avgsim.pipeline import messages as msg
from avgsim.pipeline.iload import spot_iload
from avgsim.sim import approach
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor
from helpers import TOL, serve_until_signal

DRAWN = default_sensor().replace(iload=spot_iload())  # the OCT that suits drawn spots
TRAJECTORY = approach(60.0, 20.0, 3.0, seed=5)


class Server:
    """A server in a thread, bound to a free loopback port."""

    def __init__(self, service):
        self.service, self.stop, self._ep = service, threading.Event(), []
        self.thread = threading.Thread(
            target=serve,
            args=(service, "tcp://127.0.0.1:*"),
            kwargs={"stop": self.stop, "on_bound": self._ep.append},
            daemon=True,
        )

    def __enter__(self):
        self.thread.start()
        deadline = time.monotonic() + 10
        while not self._ep and time.monotonic() < deadline:
            time.sleep(0.01)
        self.endpoint = self._ep[0]
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=10)
        assert not self.thread.is_alive()


def session(endpoint, steps=14):
    """Acquisition with the start range, then one step per exposure at the truth of the
    sensor's next exposure time; returns the replies."""
    replies = []
    with SensorClient(endpoint, timeout_s=20) as client:
        replies.append(client.step(commands=[msg.AcquisitionCommand(range_estimate=60.0)]))
        t = replies[-1].time_s
        for _ in range(steps):
            replies.append(client.step(pose=TRAJECTORY(TRAJECTORY.start + t)))
            t = replies[-1].time_s
    return replies


def test_a_session_replays_bit_for_bit_and_tracks_the_truth():
    runs = []
    for _ in range(2):
        with Server(SensorService(DRAWN, ApproachConfig(seed=3), frames="drawn")) as server:
            runs.append(session(server.endpoint))
    a, b = runs
    assert [r.frames for r in a] == [r.frames for r in b]  # every response packet
    assert [(r.mode, r.time_s, r.imaged) for r in a] == [(r.mode, r.time_s, r.imaged) for r in b]
    tracks = [x for r in a for x in r.responses if isinstance(x, msg.TrackResponse)]
    assert len(tracks) >= 5
    # the Track estimates against the truth at each pair's mid epoch (docs/approach.md)
    for r in tracks:
        _, t = TRAJECTORY(TRAJECTORY.start + r.time - 0.05)
        est = r.lrt if r.lrt.found else r.srt
        rel = TOL["track_range_rel"]
        assert est.found and est.range == pytest.approx(np.linalg.norm(t), rel=rel)


def test_bad_requests_get_named_errors_and_the_server_goes_on():
    with Server(SensorService(DRAWN, ApproachConfig(), frames="drawn")) as server:
        ctx = zmq.Context.instance()

        def raw(*frames):
            s = ctx.socket(zmq.REQ)
            s.setsockopt(zmq.RCVTIMEO, 5000)
            s.connect(server.endpoint)
            s.send_multipart(list(frames))
            reply = s.recv_multipart()
            s.close(linger=0)
            return json.loads(reply[0]), reply[1:]

        for frames, message in (
            ((b"{not json",), "header is not JSON"),
            ((b"[1, 2]",), "header is list; expected an object"),
            ((b'{"op": "fly"}',), "op is 'fly'; expected one of step, info"),
            ((b'{"op": "step", "speed": 3}',), "unknown header keys ['speed']"),
            ((b'{"pose": {"R_sensor_target": [[1, 0], [0, 1]], "t_sensor": [1, 0, 0]}}',),
             "pose has R_sensor_target (2, 2)"),
            ((b'{"pose": {"R_sensor_target": [[2, 0, 0], [0, 1, 0], [0, 0, 1]], '
              b'"t_sensor": [10, 0, 0]}}',), "not a rotation"),
            ((b'{"time": 99.0}',), "outside the trajectory"),
            ((b'{"time": 1.0, "pose": {}}',), "both pose and time"),
        ):  # fmt: skip
            head, rest = raw(*frames)
            assert head["ok"] is False and message in head["error"], (frames, head)
            assert rest == []
        # a malformed command packet is the sensor's own ErrorResponse, in an ok reply
        head, rest = raw(b'{"op": "step"}', b"\xa5\x5a\x01garbage")
        assert head["ok"] and isinstance(msg.decode(rest[0]), msg.ErrorResponse)
        # a client that sends and vanishes does not hang the server
        s = ctx.socket(zmq.REQ)
        s.connect(server.endpoint)
        s.send_multipart([b'{"op": "info"}'])
        s.close(linger=0)
        with SensorClient(server.endpoint, timeout_s=5) as client:
            info = client.info()
            assert info["protocol"] == PROTOCOL and info["mode"] == "standby"
            with pytest.raises(ClientError, match="refused the request: serve: op is"):
                client.request({"op": "fly"})
            assert client.info()["ok"]  # the client goes on after a refusal


def test_a_step_that_fails_inside_is_an_error_reply_and_the_server_goes_on(caplog):
    """A frame source that raises (a render that fails) gets an error reply naming the
    exception, logged and counted; the server is still there, and the next step images."""
    drawn, calls = SensorService(DRAWN, ApproachConfig(), frames="drawn").source, []

    def flaky(request, pose):
        calls.append(request.time)
        if len(calls) == 2:
            raise RuntimeError("the renderer ran out of memory")
        return drawn(request, pose)

    service = SensorService(DRAWN, ApproachConfig(), frames="drawn", source=flaky)
    pose = TRAJECTORY(TRAJECTORY.start)
    with Server(service) as server, SensorClient(server.endpoint, timeout_s=10) as client:
        client.step(commands=[msg.AcquisitionCommand(range_estimate=60.0)])
        first = client.step(pose=pose)
        with pytest.raises(ClientError, match="step failed: RuntimeError: the renderer ran out"):
            client.step(pose=pose)
        again = client.step(pose=pose)
        assert first.imaged and again.imaged
        assert again.imaged["time_s"] == pytest.approx(first.time_s)  # the failed one not made
    assert service.failures == 1 and len(calls) == 3
    assert "request 3 failed" in caplog.text


def test_a_service_refuses_a_configuration_with_problems():
    from avgsim.sim.config import ConfigError

    with pytest.raises(ConfigError, match="spot_batch_spp is 3; expected an even number"):
        SensorService(DRAWN, ApproachConfig(spot_batch_spp=3), frames="drawn")


def test_a_client_without_a_server_times_out_and_can_go_on():
    ctx = zmq.Context.instance()
    s = ctx.socket(zmq.REP)
    port = s.bind_to_random_port("tcp://127.0.0.1")
    with SensorClient(f"tcp://127.0.0.1:{port}", timeout_s=0.3) as client:
        with pytest.raises(ClientError, match=r"no reply from .* within 0.3 s"):
            client.info()
        with pytest.raises(ClientError, match="no reply"):
            client.info()  # the socket was reopened: it can send again
    s.close(linger=0)


def test_rendered_frames_are_served():
    """The rendered service (Mitsuba, the description's camera and imager) acquires the
    target from the range it is given."""
    cfg = ApproachConfig(sun=False, face="none", spp=1, seed=2)
    service = SensorService(default_sensor(), cfg, frames="rendered")
    tr = approach(30.0, 25.0, 1.0, seed=2)
    head = json.loads(service.handle([b'{"op": "step"}', msg.encode(
        msg.AcquisitionCommand(range_estimate=30.0))])[0])  # fmt: skip
    assert head["ok"] and head["mode"] == "acquisition" and head["imaged"] is None
    R, t = tr(tr.start)
    pose = {"R_sensor_target": R.tolist(), "t_sensor": t.tolist()}
    reply = service.handle([json.dumps({"pose": pose}).encode()])
    head, responses = json.loads(reply[0]), [msg.decode(f) for f in reply[1:]]
    assert head["ok"] and head["imaged"]["time_s"] == 0.0
    acq = [r for r in responses if isinstance(r, msg.AcquisitionResponse)]
    assert acq and acq[0].lrt_found and head["mode"] == "track"
    assert head["timing"]["render_compose_ms"] > 0


@pytest.mark.slow
def test_the_command_serves_until_sigterm(tmp_path):
    from typer.testing import CliRunner

    from avgsim.cli import app

    bad = CliRunner().invoke(app, ["serve", "--frames", "painted"])
    assert bad.exit_code == 2 and "frames is 'painted'" in bad.output
    ctx = zmq.Context.instance()
    probe = ctx.socket(zmq.REP)
    port = probe.bind_to_random_port("tcp://127.0.0.1")
    probe.close(linger=0)

    def talk(_proc):
        with SensorClient(f"tcp://127.0.0.1:{port}", timeout_s=60) as client:
            assert client.info()["frames"] == "drawn"

    code, err = serve_until_signal(
        ["--frames", "drawn", "--bind", f"tcp://127.0.0.1:{port}"], talk, signal.SIGTERM
    )
    assert code == 0 and "stopped after 1 requests" in err


def _docking():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "scripts" / "docking_example.py"
    spec = importlib.util.spec_from_file_location("docking_example", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_docking_example_dynamics_are_clohessy_wiltshire():
    """cw_step (the matrix exponential) against the closed-form CW solution of free motion
    (Vallado, eq. 6-66), over a quarter orbit in one step and in 100."""
    d = _docking()
    n = d.N_LEO
    r0, v0 = np.array([10.0, -50.0, 3.0]), np.array([0.01, 0.02, -0.005])
    t = 0.25 * 2 * np.pi / n
    s, c = np.sin(n * t), np.cos(n * t)
    x = (4 - 3 * c) * r0[0] + s / n * v0[0] + 2 / n * (1 - c) * v0[1]
    y = 6 * (s - n * t) * r0[0] + r0[1] - 2 / n * (1 - c) * v0[0] + (4 * s - 3 * n * t) / n * v0[1]
    z = c * r0[2] + s / n * v0[2]
    one, _ = d.cw_step(r0, v0, np.zeros(3), t)
    r, v = r0, v0
    for _ in range(100):
        r, v = d.cw_step(r, v, np.zeros(3), t / 100)
    np.testing.assert_allclose(
        one, [x, y, z], rtol=TOL["roundoff_amplified"], atol=TOL["roundoff_amplified"]
    )
    np.testing.assert_allclose(
        r, [x, y, z], rtol=TOL["roundoff_amplified"], atol=TOL["roundoff_amplified"]
    )


@pytest.mark.slow
def test_the_docking_example_closes_on_the_sensors_measurements(tmp_path):
    """A short approach (10 to 4 m, drawn spots, in process): it reaches the end range,
    closing on the axis at the braking law's speed, every second cycle has a Track solution,
    and the solutions' range error at their pairs' epochs is millimetres."""
    import csv

    d = _docking()
    code = d.main(["--start", "10", "--end", "4", "--out", str(tmp_path), "--max-time", "40"])
    assert code == 0
    with open(tmp_path / "docking.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    last = rows[-1]
    assert float(last["range_m"]) <= 4.2
    first = rows[0]
    lateral = [np.hypot(float(r["r_x_m"]), float(r["r_z_m"])) for r in (first, last)]
    assert lateral[1] < 0.25 * lateral[0]  # the PD law brings it to the axis (0.36 m at start)
    # and it brakes: the closing speed at 4 m is the law's, 0.05 + 0.04 * 4 m/s
    assert float(last["v_y_m_s"]) == pytest.approx(
        d.V_CONTACT + d.K_BRAKE * 4.0, rel=TOL["docking_brake_rel"]
    )
    est = np.array([float(r["range_est_m"]) for r in rows])
    epoch = np.array([float(r["range_epoch_m"]) for r in rows])
    ok = np.isfinite(est)
    assert ok.sum() >= 0.45 * len(rows)
    assert np.sqrt(np.mean((est - epoch)[ok] ** 2)) < 0.01
    assert (tmp_path / "docking.png").is_file()


def test_drawn_frames_fly_the_drawn_spot_oct_with_the_sensors_own_targets():
    """Drawn spots have one total and width at every range, which a sensor's own OCT (made
    for its rendered spots) refuses: a drawn service flies spot_iload's OCT with the
    description's Target Matrices. The DART-like sensor, whose shipped ILOAD never left
    Acquisition on drawn spots, then tracks a still target at 30 m to a centimetre."""
    from avgsim.interfaces.client import LocalClient
    from avgsim.sim.description import shipped_sensor

    dart = shipped_sensor("dart")
    service = SensorService(dart, ApproachConfig(), frames="drawn")
    il = service.sensor.iload
    assert il.oct == spot_iload().oct and il.srt.name == "dart_srt" and il.lrt.name == "dart_lrt"
    client = LocalClient(service)
    client.step(commands=[msg.AcquisitionCommand(range_estimate=30.0)])
    t = np.array([30.0, 0.3, -0.2])
    tracks = []
    for _ in range(12):
        tracks += [r for r in client.step(pose=(np.eye(3), t)).responses
                   if isinstance(r, msg.TrackResponse)]  # fmt: skip
    assert service.sensor.mode == "track" and tracks
    assert tracks[-1].lrt.range == pytest.approx(np.linalg.norm(t), abs=TOL["drawn_track_range_m"])


def test_every_malformed_request_is_the_clients_error_and_is_answered():
    """Nesting past any parser's depth, integers beyond a float, booleans for numbers and
    requests over the size limit (through the socket, up to MAX_RECEIVED_BYTES): each gets
    an ``ok: false`` reply naming it, and ``failures`` (the server's own faults) stays 0."""
    from avgsim.interfaces.serve import MAX_REQUEST_BYTES

    big = "1" + "0" * 400
    eye = "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"
    service = SensorService(DRAWN, ApproachConfig(), frames="drawn")
    for header, message in (
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
        (b'{"pose": ' + b"[" * 5000 + b"]" * 5000 + b"}", "nested too deeply"),
        (f'{{"time": {big}}}'.encode(), "time is int of"),
        (f'{{"time": {"9" * 5000}}}'.encode(), "not JSON"),  # past Python's digit limit
        (b'{"time": true}', "time is bool True"),
        (b'{"time": NaN}', "time is float nan"),
        (f'{{"pose": {{"R_sensor_target": {eye}, "t_sensor": [{big}, 0, 0]}}}}'.encode(),
         "pose is not"),
        (b'{"pose": {"R_sensor_target": [[true, 0, 0], [0, 1, 0], [0, 0, 1]], '
         b'"t_sensor": [10, 0, 0]}}', "pose is not"),
        (f'{{"pose": {{"R_sensor_target": {eye}, "t_sensor": ["10", 0, 0]}}}}'.encode(),
         "pose is not"),
        (b'{"pose": {"R_sensor_target": ' + b"[" * 40 + b"1" + b"]" * 40 + b', "t_sensor": 1}}',
         "pose has R_sensor_target (1, 1"),
    ):  # fmt: skip
        reply = json.loads(service.handle([header])[0])
        assert reply["ok"] is False and message in reply["error"], (header[:60], reply)
    assert service.failures == 0
    with Server(service) as server:
        s = zmq.Context.instance().socket(zmq.REQ)
        s.setsockopt(zmq.RCVTIMEO, 10_000)
        s.connect(server.endpoint)
        s.send_multipart([b'{"op": "info"}', b"\0" * (2 * MAX_REQUEST_BYTES)])
        reply = json.loads(s.recv_multipart()[0])
        s.close(linger=0)
        assert reply["ok"] is False and f"over {MAX_REQUEST_BYTES} bytes" in reply["error"]
    assert service.failures == 0
