"""A Python client of ``avgsim serve`` (docs/interface.md).

from avgsim.interfaces.client import SensorClient
from avgsim.pipeline import messages as msg

with SensorClient("tcp://127.0.0.1:5555") as sensor:
    sensor.step(commands=[msg.AcquisitionCommand(range_estimate=50.0)])
    reply = sensor.step(pose=(R_sensor_target, t_sensor))
    for response in reply.responses:
        ...
"""

import dataclasses
import json
from dataclasses import dataclass, field

import numpy as np

from avgsim.interfaces.serve import SensorService, ServeError
from avgsim.pipeline import messages as msg
from avgsim.sim.config import ApproachConfig

__all__ = ["ClientError", "LocalClient", "SensorClient", "StepReply", "in_process_client"]


class ClientError(RuntimeError):
    """The server refused a request, sent something that is not a reply, or did not answer."""


@dataclass
class StepReply:
    """What one step produced: the responses (decoded messages, in order: the commands'
    then the cycle's), the sensor's mode and clock after it, the exposure it imaged (None
    when it did not image), the server's timing (ms), and the raw reply frames."""

    responses: list
    mode: str
    time_s: float
    imaged: dict | None
    timing: dict = field(default_factory=dict)
    frames: list = field(default_factory=list, repr=False)


class SensorClient:
    """A REQ socket to one ``avgsim serve`` server.

    Parameters
    ----------
    address : str
        The server's endpoint, e.g. ``tcp://127.0.0.1:5555``.
    timeout_s : float
        How long a reply may take (a rendered step at the demo's quality takes ~0.5 s; the
        first one compiles kernels, a few seconds). On a timeout the socket is reopened, so
        the client can go on.
    """

    def __init__(self, address, *, timeout_s=60.0):
        import zmq

        self.address, self.timeout_s = address, float(timeout_s)
        self._ctx = zmq.Context.instance()
        self._sock = None
        self._open()

    def _open(self):
        import zmq

        if self._sock is not None:
            self._sock.close(linger=0)
        self._sock = self._ctx.socket(zmq.REQ)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVTIMEO, int(1e3 * self.timeout_s))
        self._sock.connect(self.address)

    def request(self, header, packets=()):
        """Send one request (a header dict and packets, bytes); return the reply's header
        and packets."""
        import zmq

        self._sock.send_multipart([json.dumps(header).encode("utf-8"), *packets])
        try:
            frames = self._sock.recv_multipart()
        except zmq.Again:
            self._open()  # a REQ socket that missed its reply cannot send again
            raise ClientError(
                f"SensorClient: no reply from {self.address} within {self.timeout_s:g} s"
            ) from None
        return _reply(frames, self.address)

    def info(self):
        """The server's ``info``: protocol, sensor, ILOAD, frames, seed, mode, versions."""
        return self.request({"op": "info"})[0]

    def step(self, *, pose=None, time=None, commands=()):
        """Send ``commands`` (Messages or packets) and, with the truth of the next exposure
        (``pose = (R_sensor_target, t_sensor)``, or ``time`` into the server's trajectory),
        let the sensor image once if it wants to."""
        header = {"op": "step"}
        if pose is not None:
            R, t = pose
            header["pose"] = {
                "R_sensor_target": np.asarray(R, float).tolist(),
                "t_sensor": np.asarray(t, float).tolist(),
            }
        if time is not None:
            header["time"] = float(time)
        packets = [c if isinstance(c, bytes | bytearray) else msg.encode(c) for c in commands]
        head, frames = self.request(header, packets)
        return StepReply(
            responses=[msg.decode(f) for f in frames],
            mode=head["mode"],
            time_s=head["time_s"],
            imaged=head["imaged"],
            timing=head.get("timing", {}),
            frames=[*frames],
        )

    def close(self):
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class LocalClient(SensorClient):
    """The same client on a ``SensorService`` in this process (no socket, no server): its
    steps call ``SensorService.step``, and the responses come back through their packets,
    as a server's would.

    Parameters
    ----------
    service : SensorService
    """

    def __init__(self, service):
        self.service, self.address, self._sock = service, "in-process", None

    def request(self, header, packets=()):
        """One request as a server would take it (``SensorService.handle``).

        Parameters
        ----------
        header : dict
        packets : sequence of bytes

        Returns
        -------
        (dict, list of bytes)
            The reply's header and packets.
        """
        frames = self.service.handle([json.dumps(header).encode("utf-8"), *packets])
        return _reply(frames, self.address)

    def step(self, *, pose=None, time=None, commands=()):
        """As ``SensorClient.step``, on the service directly.

        Parameters
        ----------
        pose : (R_sensor_target, t_sensor), optional
        time : float, optional
            Seconds into the service's trajectory (instead of ``pose``).
        commands : sequence of Message or bytes

        Returns
        -------
        StepReply
        """
        if pose is not None and time is not None:
            raise ClientError("SensorClient: the request gives both pose and time; expected one")
        try:
            truth = self.service.pose_at(float(time)) if time is not None else pose
            result = self.service.step(truth, commands)
        except ServeError as e:
            raise ClientError(f"SensorClient: the server refused the request: {e}") from None
        except Exception as e:
            raise ClientError(
                f"SensorClient: the server refused the request: serve: the step failed: "
                f"{type(e).__name__}: {e}"
            ) from None
        frames = [msg.encode(r) for r in result.responses]
        imaged = None if result.imaged is None else dataclasses.asdict(result.imaged)
        return StepReply(
            responses=[msg.decode(f) for f in frames],
            mode=result.mode,
            time_s=result.time_s,
            imaged=imaged,
            timing=result.timing,
            frames=frames,
        )


def _reply(frames, address):
    """The header and packets of a reply, or ClientError for a refusal or a non-reply."""
    try:
        head = json.loads(frames[0].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, IndexError):
        raise ClientError(f"SensorClient: {address} sent a reply without a JSON header") from None
    if not head.get("ok"):
        raise ClientError(f"SensorClient: the server refused the request: {head.get('error')}")
    return head, frames[1:]


def in_process_client(frames="drawn", seed=None, config=None):
    """A ``LocalClient`` on a ``SensorService`` in this process: the default sensor and
    ``config`` (default: the demo's scene, with ``seed`` if given); ``frames="drawn"``
    (Gaussian spots, flown with the OCT made for them) or ``"rendered"`` (Mitsuba)."""

    config = config or ApproachConfig()
    if seed is not None:
        config = config.replace(seed=seed)
    return LocalClient(SensorService(None, config, frames=frames))
