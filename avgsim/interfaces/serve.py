"""The simulated sensor as a service (``avgsim serve``): lockstep over ZeroMQ REQ/REP.

One server owns one simulated sensor: the flight software (``pipeline.Sensor`` with the
description's ILOAD), the frames it images (rendered by Mitsuba through the description's
camera and imager, or drawn spots for logic tests) and the scene. A client steps it: each
request carries the truth for the next exposure and any AVGS command packets; the reply
carries every response produced, as the sensor's own CRC-checked packets
(``pipeline.messages``). Nothing runs between requests, so a session is deterministic: the
same requests to a server started with the same settings give the same replies, bit for
bit (docs/interface.md).

A request is a multipart message: a JSON header, then zero or more command packets. A
reply is a JSON header, then the response packets. The transport-free part,
:class:`SensorService`, is what the tests and an in-process caller use; :func:`serve` puts
it behind a REP socket.
"""

import contextlib
import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from avgsim.pipeline import messages as msg
from avgsim.pipeline.iload import spot_iload
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.provenance import versions
from avgsim.render import use_variant
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor
from avgsim.sim.trajectory import TrajectoryError, load_trajectory
from avgsim.validation import describe

__all__ = [
    "OPS",
    "PROTOCOL",
    "Imaged",
    "Pose",
    "SensorService",
    "ServeError",
    "StepResult",
    "serve",
]

_log = logging.getLogger("avgsim.serve")

#: The protocol's name and version, in every reply to ``info``.
PROTOCOL = "avgsim-serve/1"
#: The requests a header's ``op`` may name.
OPS = ("step", "info")
#: The largest request accepted, bytes (a command packet is at most an ILOAD chunk).
MAX_REQUEST_BYTES = 1 << 20
#: The largest message part the socket takes in, bytes: a request over MAX_REQUEST_BYTES
#: and up to this is read and answered as a bad request; a peer that sends a part over
#: this is disconnected by ZeroMQ (the bound on the memory one request can hold).
MAX_RECEIVED_BYTES = 64 << 20


class ServeError(ValueError):
    """A request the service cannot carry out (its reply says why)."""


@dataclass(frozen=True)
class Pose:
    """The truth of the next exposure, validated: ``R_sensor_target`` a proper rotation
    (3, 3), ``t_sensor`` (3,) metres in front of the sensor (+X).

    Parameters
    ----------
    R_sensor_target : (3, 3) ndarray
    t_sensor : (3,) ndarray
        Metres, sensor frame.
    """

    R_sensor_target: np.ndarray
    t_sensor: np.ndarray

    @classmethod
    def of(cls, value):
        """A Pose from ``(R_sensor_target, t_sensor)`` (nested lists or arrays), checked
        once; a Pose is returned as it is.

        Parameters
        ----------
        value : Pose or (R_sensor_target, t_sensor)

        Returns
        -------
        Pose

        Raises
        ------
        ServeError
            Not a finite rotation and a finite vector in front of the sensor.
        """
        if isinstance(value, cls):
            return value
        try:
            R_in, t_in = value
            for v in (R_in, t_in):  # a bool or a string is not a number here, as in every reader
                flat = np.ravel(np.asarray(v, object))
                if any(isinstance(x, bool | np.bool_ | str | bytes) for x in flat):
                    raise TypeError
            R = np.asarray(R_in, float)
            t = np.asarray(t_in, float)
        except (TypeError, ValueError, OverflowError):
            raise ServeError(
                "serve: pose is not {R_sensor_target: 3x3, t_sensor: [x, y, z]} (metres)"
            ) from None
        if (
            R.shape != (3, 3)
            or t.shape != (3,)
            or not (np.isfinite(R).all() and np.isfinite(t).all())
        ):
            raise ServeError(
                f"serve: pose has R_sensor_target {R.shape} and t_sensor {t.shape}; expected a "
                f"finite 3x3 rotation and 3-vector"
            )
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ServeError("serve: pose's R_sensor_target is not a rotation (R R^T != I)")
        if not t[0] > 0:
            raise ServeError(
                f"serve: pose's t_sensor {t.tolist()} is not in front of the sensor (+X)"
            )
        return cls(R, t)


@dataclass(frozen=True)
class Imaged:
    """The exposure a step made: its time (s, sensor clock) and the settings it was made
    at.

    Parameters
    ----------
    time_s : float
    fg_power_w, bg_power_w : float
        Laser powers, W.
    exposure_s : float
    threshold_dn : int
    """

    time_s: float
    fg_power_w: float
    bg_power_w: float
    exposure_s: float
    threshold_dn: int


@dataclass(frozen=True)
class StepResult:
    """What one step of the service produced.

    Parameters
    ----------
    responses : tuple of Message
        In order: the commands' responses, then the cycle's.
    mode : str
        The sensor's mode after the step.
    time_s : float
        The sensor's clock after the step, s.
    imaged : Imaged or None
        The exposure made; None for a step that only commanded.
    timing : dict
        ``render_compose_ms`` and ``flight_software_ms`` of the step.
    """

    responses: tuple
    mode: str
    time_s: float
    imaged: Imaged | None
    timing: dict


class SensorService:
    """One simulated sensor stepped by requests (the protocol without a transport).

    :meth:`step` is the service (a caller in this process, the paced server);
    :meth:`handle` decodes a request's frames into a step and encodes its reply.

    Parameters
    ----------
    sensor : SensorDescription, optional
        Default: the shipped default description.
    config : ApproachConfig, optional
        The scene (cube, plate, face, sun), rendering quality and seed, and the trajectory a
        request's ``time`` refers to; default the demo's.
    frames : str
        ``"rendered"`` (Mitsuba, the description's camera and imager) or ``"drawn"``
        (Gaussian spots at the reflectors' projections: the flight logic without radiometry;
        the sensor then flies the drawn-spot OCT, ``spot_iload``'s, with its own targets).
    source : callable, optional
        A frame source ``source(request, pose) -> (fg, bg)`` to image with instead of the
        one ``frames`` names (a test's, a recorded one); ``frames`` still chooses the ILOAD.
    """

    def __init__(self, sensor=None, config=None, *, frames="rendered", source=None):
        if frames not in ("rendered", "drawn"):
            raise ServeError(f"SensorService(): frames is {frames!r}; expected rendered or drawn")
        self.description = sensor or default_sensor()
        if frames == "drawn":
            self.description = self.description.replace(iload=_drawn_iload(self.description.iload))
        self.config = (config or ApproachConfig()).validated("SensorService()")
        self.frames = frames
        self.sensor = Sensor(self.description.iload)
        self._trajectory = None
        if self.config.trajectory is not None:  # a file: read and checked now, not at a request
            try:
                self._trajectory = load_trajectory(self.config.trajectory)
            except TrajectoryError as e:
                raise ServeError(f"SensorService(): {e}") from None
        self.variant = None
        if source is not None:
            self.source = source
        elif frames == "rendered":
            self.variant = use_variant()
            # frames read out inside Track's ROIs only: the sensor reads nothing else there
            self.source = self.config.frame_source(
                self.description.iload, sensor=self.description, roi_noise_only=True
            )
        else:
            # noise only inside Track's ROIs: the sensor reads nothing else there
            self.source = SpotFrameSource(
                self.description.iload, seed=self.config.seed, roi_noise_only=True
            )
        self.requests = 0
        self.failures = 0  # steps that failed inside (not bad requests)

    # -- the service ------------------------------------------------------------------------

    def step(self, pose=None, commands=()):
        """Hand the sensor ``commands``, then, with the truth of the next exposure, let it
        image once if it wants to.

        Parameters
        ----------
        pose : Pose or (R_sensor_target, t_sensor), optional
            The truth of the next exposure (validated here, once: ``Pose.of``); None: the
            step only commands.
        commands : sequence of Message or bytes
            AVGS commands (or their packets) handled in order before the exposure.

        Returns
        -------
        StepResult

        Raises
        ------
        ServeError
            A pose that is not one; nothing is done.
        Exception
            What the frame source or the flight software raised: the step failed inside
            (counted in ``failures`` and logged on the ``avgsim.serve`` logger); the
            commands before it were handled, its exposure not made.
        """
        pose = None if pose is None else Pose.of(pose)
        try:
            t0 = time.perf_counter()
            responses = [self.sensor.command(c) for c in commands]
            timing = {"render_compose_ms": 0.0, "flight_software_ms": 0.0}
            # a step without a truth only commands: the sensor images on the next with one
            request = None if pose is None else self.sensor.request()
            imaged = None
            if request is not None:
                t1 = time.perf_counter()
                fg, bg = self.source(request, (pose.R_sensor_target, pose.t_sensor))
                t2 = time.perf_counter()
                responses += self.sensor.step(fg, bg)
                t3 = time.perf_counter()
                timing = {
                    "render_compose_ms": 1e3 * (t2 - t1),
                    "flight_software_ms": 1e3 * (t3 - t2 + t1 - t0),
                }
                imaged = Imaged(
                    request.time,
                    request.fg_power_w,
                    request.bg_power_w,
                    request.exposure_s,
                    request.threshold_dn,
                )
        except Exception:
            self.failures += 1
            _log.exception("serve: request %d failed", self.requests)
            raise
        return StepResult(tuple(responses), str(self.sensor.mode), self.sensor.time, imaged, timing)

    def info(self):
        """What this server is: protocol, sensor, ILOAD, frames, scene and versions.

        Returns
        -------
        dict
            JSON-ready.
        """
        return {
            "ok": True,
            "protocol": PROTOCOL,
            "sensor": self.description.name,
            "iload": self.description.iload.name,
            "frames": self.frames,
            "variant": self.variant,
            "seed": self.config.seed,
            "mode": str(self.sensor.mode),
            "time_s": self.sensor.time,
            "versions": versions(),
        }

    def pose_at(self, t):
        """The truth ``time`` seconds into the configuration's trajectory.

        Parameters
        ----------
        t : float
            Seconds from the trajectory's start.

        Returns
        -------
        Pose
            The trajectory's pose then (checked as every pose is: ``Pose.of``).

        Raises
        ------
        ServeError
            Not a finite time inside the trajectory.
        """
        seconds = None
        if isinstance(t, int | float) and not isinstance(t, bool):
            with contextlib.suppress(OverflowError):  # an integer beyond any float
                seconds = float(t)
        if seconds is None or not math.isfinite(seconds):
            raise ServeError(f"serve: time is {describe(t)}; expected seconds into the trajectory")
        t = seconds
        tr = self._trajectory_of()
        if not tr.start <= tr.start + t <= tr.end:
            raise ServeError(
                f"serve: time {t} s is outside the trajectory's 0-{tr.end - tr.start:g} s"
            )
        return Pose.of(tr(tr.start + t))

    # -- the protocol -----------------------------------------------------------------------

    def handle(self, frames):
        """Carry out one request (a list of byte frames); return the reply's frames.

        Never raises: a request that cannot be carried out gets ``{"ok": false, "error":
        ...}`` and changes nothing; one that fails inside its step (:meth:`step`) gets the
        same with the exception named, and the service goes on.

        Parameters
        ----------
        frames : list of bytes
            A JSON header (``op``: ``step`` or ``info``; ``pose`` or ``time``), then the
            command packets.

        Returns
        -------
        list of bytes
            The JSON reply header, then the response packets.
        """
        self.requests += 1
        try:
            header, packets = self._parse(frames)
            pose = None if header["op"] == "info" else self._pose_of(header)
        except ServeError as e:
            return [_json({"ok": False, "error": str(e)})]
        except (ValueError, TypeError, OverflowError, RecursionError) as e:
            # what a malformed request can still raise while it is read: the client's
            return [_json({"ok": False, "error": f"serve: a malformed request: {e}"})]
        if header["op"] == "info":
            try:
                return [_json(self.info())]
            except Exception as e:  # the server's own fault: counted, said, served on
                self.failures += 1
                _log.exception("serve: request %d failed", self.requests)
                return [_json({"ok": False, "error": f"serve: info failed: {e}"})]
        try:
            result = self.step(pose, packets)
        except ServeError as e:
            return [_json({"ok": False, "error": str(e)})]
        except Exception as e:  # a failure of the frames or the sensor: said, and served on
            error = f"serve: the step failed: {type(e).__name__}: {e}"
            return [_json({"ok": False, "error": error})]
        reply = {
            "ok": True,
            "mode": result.mode,
            "time_s": result.time_s,
            "imaged": None if result.imaged is None else dataclasses.asdict(result.imaged),
            "responses": len(result.responses),
            "timing": result.timing,
        }
        return [_json(reply), *(msg.encode(r) for r in result.responses)]

    def _parse(self, frames):
        if not isinstance(frames, list | tuple) or not frames:
            raise ServeError("serve: a request is a JSON header and command packets; got none")
        if sum(len(f) for f in frames) > MAX_REQUEST_BYTES:
            raise ServeError(f"serve: the request is over {MAX_REQUEST_BYTES} bytes")
        try:
            header = json.loads(bytes(frames[0]).decode("utf-8"))
        except RecursionError:
            raise ServeError(
                "serve: the request's header is not JSON (nested too deeply)"
            ) from None
        except ValueError as e:  # JSONDecodeError, UnicodeDecodeError, too many digits
            raise ServeError(f"serve: the request's header is not JSON ({e})") from None
        if not isinstance(header, dict):
            raise ServeError(
                f"serve: the request's header is {type(header).__name__}; expected an object"
            )
        op = header.get("op", "step")
        if op not in OPS:
            raise ServeError(f"serve: op is {op!r}; expected one of {', '.join(OPS)}")
        unknown = sorted(set(header) - {"op", "pose", "time"})
        if unknown:
            raise ServeError(f"serve: unknown header keys {unknown}; expected op, pose, time")
        return {**header, "op": op}, [bytes(f) for f in frames[1:]]

    def _pose_of(self, header):
        """The truth a request's header gives: ``pose`` (R_sensor_target, t_sensor) or
        ``time`` into the configuration's trajectory; None if it gives neither."""
        if "pose" in header and "time" in header:
            raise ServeError("serve: the request gives both pose and time; expected one")
        if "time" in header:
            return self.pose_at(header["time"])
        if "pose" not in header:
            return None
        pose = header["pose"]
        try:
            return Pose.of((pose["R_sensor_target"], pose["t_sensor"]))
        except (TypeError, KeyError):
            raise ServeError(
                "serve: pose is not {R_sensor_target: 3x3, t_sensor: [x, y, z]} (metres)"
            ) from None

    def _trajectory_of(self):
        if self._trajectory is None:
            self._trajectory = self.config.flown_trajectory(self.description.iload)
        return self._trajectory


def _drawn_iload(iload):
    """The ILOAD a sensor flies on drawn spots: ``spot_iload``'s (an OCT whose size gates
    and thresholds suit spots of one total and width at every range), for the shipped
    target set of ``iload``'s targets (OE-like or DART), else with ``iload``'s own Target
    Matrices. A sensor's own OCT expects its rendered spots and may refuse drawn ones (the
    DART-like sensor never left Acquisition on them)."""

    for target_set in ("oe", "dart"):
        drawn = spot_iload(target_set)
        if (iload.srt.name, iload.lrt.name) == (drawn.srt.name, drawn.lrt.name):
            return drawn
    drawn = spot_iload()
    return drawn.replace(
        name=f"{drawn.name}, the targets of {iload.name!r}", srt=iload.srt, lrt=iload.lrt
    )


def _json(obj):
    return json.dumps(obj, sort_keys=True, allow_nan=True).encode("utf-8")


def _receive(sock):
    """One request's frames, read part by part; None for a request over
    MAX_REQUEST_BYTES in all, whose parts are drained and dropped as they come, so that a
    request holds at most that much memory and one part's MAX_RECEIVED_BYTES."""
    import zmq

    frames, total = [], 0
    while True:
        part = sock.recv(copy=True)
        total += len(part)
        if total <= MAX_REQUEST_BYTES:
            frames.append(part)
        else:
            frames = None
        if not sock.getsockopt(zmq.RCVMORE):
            return frames if total <= MAX_REQUEST_BYTES else None


def serve(service, bind="tcp://127.0.0.1:5555", *, stop=None, poll_ms=100, on_bound=None):
    """Serve ``service`` on a ZeroMQ REP socket bound to ``bind`` until ``stop`` (a
    ``threading.Event``) is set or the process is interrupted.

    Requests are carried out one at a time, in order. A client that disappears leaves its
    reply undelivered and the server waiting for the next request. ``on_bound(endpoint)`` is
    called once the socket is bound (with ``tcp://127.0.0.1:*`` the port is chosen then).
    """
    import zmq

    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.MAXMSGSIZE, MAX_RECEIVED_BYTES)
    try:
        sock.bind(bind)
        if on_bound is not None:
            on_bound(sock.getsockopt_string(zmq.LAST_ENDPOINT))
        poller = zmq.Poller()
        poller.register(sock, zmq.POLLIN)
        while stop is None or not stop.is_set():
            if not poller.poll(poll_ms):
                continue
            frames = _receive(sock)
            if frames is None:  # over the size limit: drained, not kept
                service.requests += 1
                error = f"serve: the request is over {MAX_REQUEST_BYTES} bytes"
                sock.send_multipart([_json({"ok": False, "error": error})])
                continue
            sock.send_multipart(service.handle(frames))
    finally:
        sock.close(linger=0)
