"""The simulated sensor inside a Basilisk simulation (docs/basilisk.md).

``AvgsimSensorModule`` is a Python ``sysModel.SysModel``: each time its task runs at or past
the sensor's next exposure it reads the chaser's and the target's ``SCStatesMsg``, computes
the truth of that exposure (``R_sensor_target``, ``t_sensor``) from the two spacecraft
states and where the sensor and the target's reflector frame are mounted, steps the sensor
(a ``SensorClient`` on ``avgsim serve``, or a ``LocalClient`` in this process) and writes
the Track solution as two Basilisk messages: ``opNavOutMsg`` (``OpNavMsgPayload``, the
relative position) and ``attOutMsg`` (``NavAttMsgPayload``, the relative attitude).

Basilisk (``pip install bsk``) is imported only when ``AvgsimSensorModule`` is first used:
the rest of this module (the frame math, :class:`SensorAdapter`, which does all the work
without Basilisk, and the payload fields) runs and is tested without it.

Frames and names (docs/conventions.md; Basilisk's own names in brackets): ``R_a_b`` maps
b-frame components into the a frame (Basilisk's DCM ``[AB]``); ``sigma_BN`` is the MRP set
of ``[BN]``, body relative to inertial. The sensor frame S (+X the boresight) is fixed on
the chaser's body B, the target frame T (the reflectors' frame, the one the sensor
measures) on the target's body. A :class:`Mount` says how: ``R_frame_body`` and the
frame's origin ``r_body`` in body components.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from avgsim.interfaces.client import in_process_client
from avgsim.pipeline import messages as msg
from avgsim.pipeline.azel import v_sensor_from_azel
from avgsim.pipeline.sensor import PERIOD, Mode
from avgsim.sim.host import REACQUIRE_AFTER_CYCLES, Host, HostModel, select_target

__all__ = [
    "TRACK_CYCLE_S",
    "Mount",
    "SensorAdapter",
    "Solution",
    "chaser_relative_position",
    "dcm_from_mrp",
    "in_process_client",
    "mrp_from_dcm",
    "navatt_fields",
    "nominal_covariance",
    "opnav_fields",
    "select_target",
    "truth_pose",
]

#: The sensor's imaging period in Track, s: a Track solution every second cycle (5 Hz),
#: its estimate at the middle of its pair's exposures, half a cycle before its time tag.
TRACK_CYCLE_S = PERIOD[Mode.TRACK]


# -- frame math (no Basilisk) ------------------------------------------------------------------


def _tilde(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def dcm_from_mrp(sigma):
    """The direction cosine matrix ``[BN]`` of an MRP set ``sigma_BN`` (Schaub and Junkins,
    eq 3.153): ``[BN] = I + (8 [s]^2 - 4 (1 - |s|^2) [s]) / (1 + |s|^2)^2``, ``[s]`` the
    cross-product matrix. ``[BN]`` maps N-frame components into the B frame.

    >>> np.round(dcm_from_mrp([0.0, 0.0, np.tan(np.pi / 8)]), 12).tolist()  # +90 deg about z
    [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    s = np.asarray(sigma, float)
    if s.shape != (3,):
        raise ValueError(f"dcm_from_mrp(): sigma has shape {s.shape}; expected (3,)")
    s2 = float(s @ s)
    S = _tilde(s)
    return np.eye(3) + (8.0 * S @ S - 4.0 * (1.0 - s2) * S) / (1.0 + s2) ** 2


def mrp_from_dcm(C):
    """The MRP set (``|sigma| <= 1``, the short rotation) of a direction cosine matrix
    ``[BN]``: the inverse of :func:`dcm_from_mrp`. Basilisk's MRPs of ``[BN]`` are scipy's
    of the active rotation ``[BN]^T`` (both ``e tan(theta / 4)``)."""

    C = np.asarray(C, float)
    if C.shape != (3, 3):
        raise ValueError(f"mrp_from_dcm(): C has shape {C.shape}; expected (3, 3)")
    sigma = Rotation.from_matrix(C.T).as_mrp()
    n2 = float(sigma @ sigma)
    return -sigma / n2 if n2 > 1.0 else sigma


@dataclass(frozen=True)
class Mount:
    """A frame fixed on a spacecraft body: ``R_frame_body`` maps body-frame components into
    the frame (``[FB]``), ``r_body`` is the frame's origin relative to the body frame's
    origin in body components (m)."""

    R_frame_body: np.ndarray = field(default_factory=lambda: np.eye(3))
    r_body: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        R = np.asarray(self.R_frame_body, float)
        r = np.asarray(self.r_body, float)
        if R.shape != (3, 3) or r.shape != (3,):
            raise ValueError(
                f"Mount(): R_frame_body {R.shape} and r_body {r.shape}; expected (3, 3) and (3,)"
            )
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ValueError("Mount(): R_frame_body is not a rotation (R R^T != I)")
        object.__setattr__(self, "R_frame_body", R)
        object.__setattr__(self, "r_body", r)


def truth_pose(chaser, target, sensor_mount, target_mount):
    """The truth the sensor images: ``(R_sensor_target, t_sensor)`` (docs/conventions.md).

    Parameters
    ----------
    chaser, target : (r_BN_N, sigma_BN)
        Each body's origin in the inertial frame (m) and its attitude (MRPs of ``[BN]``), as
        an ``SCStatesMsgPayload`` carries them.
    sensor_mount : Mount
        The sensor frame on the chaser's body.
    target_mount : Mount
        The target frame (the reflectors') on the target's body.

    Returns
    -------
    R_sensor_target : (3, 3) ndarray
        Maps target-frame components into the sensor frame.
    t_sensor : (3,) ndarray
        From the sensor's origin to the target frame's origin, sensor frame, m.
    """
    r_c, C_cn = np.asarray(chaser[0], float), dcm_from_mrp(chaser[1])
    r_t, C_tn = np.asarray(target[0], float), dcm_from_mrp(target[1])
    R_sensor_N = sensor_mount.R_frame_body @ C_cn
    R_target_N = target_mount.R_frame_body @ C_tn
    p_sensor_N = r_c + C_cn.T @ sensor_mount.r_body
    p_target_N = r_t + C_tn.T @ target_mount.r_body
    return R_sensor_N @ R_target_N.T, R_sensor_N @ (p_target_N - p_sensor_N)


def chaser_relative_position(t_sensor, sensor_mount):
    """The chaser body's origin relative to the target frame's origin, in sensor-frame and
    in body-frame components ``(r_C, r_B)``, from a measured ``t_sensor`` (no attitude
    needed: the sensor's mounting is fixed on the chaser)."""
    t = np.asarray(t_sensor, float)
    R_sb = sensor_mount.R_frame_body
    r_C = R_sb @ (-sensor_mount.r_body) - t
    return r_C, R_sb.T @ r_C


# -- what the sensor reports -------------------------------------------------------------------


@dataclass(frozen=True)
class Solution:
    """One report of the sensor, on the simulation's clock.

    ``valid`` False: the sensor reported no target (Track lost it, or it is acquiring); the
    pose fields are then NaN. ``time_s`` is the simulation time the estimate refers to (the
    middle of its pair's exposures for a Track solution; the step's time otherwise),
    ``sensor_time_s`` the response's own time tag (the sensor's clock). ``role`` is the
    target row used ("srt" or "lrt"), ``confident`` its Pattern Confidence flag.
    ``t_sensor = range * v_sensor(azimuth, elevation)``; ``R_sensor_target`` from the
    row's quaternion."""

    valid: bool
    time_s: float
    sensor_time_s: float
    mode: str
    role: str | None = None
    confident: bool = False
    range: float = float("nan")
    azimuth: float = float("nan")
    elevation: float = float("nan")
    R_sensor_target: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    t_sensor: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    n_spots: int = 0


def nominal_covariance(solution, *, range_sigma_per_m2=None, range_floor_m=1e-4, angle_rad=1e-5):
    """A nominal 3x3 covariance of ``t_sensor`` (sensor frame, m^2): ``sigma_r^2`` along the
    line of sight, ``(range * angle_rad)^2`` across it, ``sigma_r = range_floor_m + k
    range^2`` with ``k`` per target (``range_sigma_per_m2``, default SRT 3.2e-5 /m, LRT 6e-6
    /m). The numbers are the scatter of drawn-frame Track solutions of the default sensor
    (docs/basilisk.md), an assumption for filters that want a covariance, not a
    calibrated error model."""
    k = {"srt": 3.2e-5, "lrt": 6e-6} if range_sigma_per_m2 is None else range_sigma_per_m2
    t = np.asarray(solution.t_sensor, float)
    r = float(np.linalg.norm(t))
    u = t / r
    s_r = range_floor_m + k.get(solution.role, max(k.values())) * r * r
    s_a = r * angle_rad
    return s_r**2 * np.outer(u, u) + s_a**2 * (np.eye(3) - np.outer(u, u))


def opnav_fields(solution, sigma_BN_chaser, sensor_mount, covariance=nominal_covariance):
    """The ``OpNavMsgPayload`` fields of a solution (docs/basilisk.md, "Messages"): the
    chaser body's origin relative to the target frame's origin ("N" of the payload: what is
    navigated against) in the sensor (``_C``), chaser body (``_B``) and inertial (``_N``)
    frames, their covariances, ``timeTag``, ``valid``, and ``faultDetected`` for a
    solution without its Pattern Confidence flag. ``sigma_BN_chaser`` (the chaser's own
    attitude) rotates body to inertial components."""
    f = {"timeTag": float(solution.time_s), "valid": int(solution.valid), "planetID": 0}
    f["faultDetected"] = int(solution.valid and not solution.confident)
    if not solution.valid:
        zero3, zero9 = [0.0] * 3, [0.0] * 9
        return {**f, **{f"r_BN_{k}": zero3 for k in "CBN"}, **{f"covar_{k}": zero9 for k in "CBN"}}
    r_C, r_B = chaser_relative_position(solution.t_sensor, sensor_mount)
    R_nb = dcm_from_mrp(sigma_BN_chaser).T
    R_bs = sensor_mount.R_frame_body.T
    P_C = np.asarray(covariance(solution), float)
    P_B = R_bs @ P_C @ R_bs.T
    P_N = R_nb @ P_B @ R_nb.T
    return {
        **f,
        "r_BN_C": r_C.tolist(),
        "r_BN_B": r_B.tolist(),
        "r_BN_N": (R_nb @ r_B).tolist(),
        "covar_C": P_C.ravel().tolist(),
        "covar_B": P_B.ravel().tolist(),
        "covar_N": P_N.ravel().tolist(),
    }


def navatt_fields(solution, sensor_mount):
    """The ``NavAttMsgPayload`` fields of a solution: ``sigma_BN`` is the chaser body's
    attitude relative to the target frame (MRPs of ``[BT] = R_body_sensor @
    R_sensor_target``), ``timeTag``; the angular rate is not measured (zeros). An invalid
    solution writes zeros with its time."""
    f = {"timeTag": float(solution.time_s), "omega_BN_B": [0.0] * 3, "vehSunPntBdy": [0.0] * 3}
    if not solution.valid:
        return {**f, "sigma_BN": [0.0] * 3}
    R_bt = sensor_mount.R_frame_body.T @ np.asarray(solution.R_sensor_target, float)
    return {**f, "sigma_BN": mrp_from_dcm(R_bt).tolist()}


# -- the sensor on a simulation's clock (no Basilisk) --------------------------------------------


class SensorAdapter:
    """The sensor stepped on a simulation's clock, without Basilisk: what
    ``AvgsimSensorModule`` calls each time its task runs.

    Parameters
    ----------
    client : SensorClient or LocalClient
        Anything with ``step(pose=, commands=)`` returning a ``StepReply``.
    sensor_mount, target_mount : Mount
        The sensor frame on the chaser, the target frame on the target.
    range_estimate : float, optional
        The range (m) of the first Acquisition command; default the truth range of the
        first step (a host that knows where the target is).
    reacquire_cycles : int
        After this many consecutive steps in Acquisition the adapter sends the sensor an
        Acquisition command with the truth range again (the host of ``sim.host``, which
        knows the truth here: ``HostModel(reacquire_cycles, range_error=0)``;
        docs/flight-sensor.md); 0 never.

    :meth:`update` steps the sensor when the simulation time has reached its next exposure
    (every 0.2 s in Acquisition, 0.1 s in Track): a task that runs faster steps it on the
    calls at or after each exposure, a slower one once per call (the sensor's clock then
    lags the simulation's; avoid it). The sensor's clock is mapped onto the simulation's
    at each exposure, so time tags are in simulation seconds.
    """

    def __init__(
        self,
        client,
        sensor_mount,
        target_mount,
        *,
        range_estimate=None,
        reacquire_cycles=REACQUIRE_AFTER_CYCLES,
    ):
        self.client, self.sensor_mount, self.target_mount = client, sensor_mount, target_mount
        self.range_estimate = range_estimate
        self.host_model = HostModel(int(reacquire_cycles), range_error=0.0)
        self.reset()

    def reset(self):
        """Forget the session's state (the next update sends the Acquisition command)."""
        self.commands = []  # packets or Messages to send with the next step
        self.steps = 0  # sensor steps made
        self.mode = None
        self.solution = None  # the latest Solution
        self.errors = []  # ErrorResponses the sensor sent
        self.truth = None  # (R_sensor_target, t_sensor) of the latest step
        self._next_s = None  # simulation time of the next exposure
        self.host = Host(self.host_model)  # re-acquisition counter, pair epoch
        self._started = False

    def due(self, time_s):
        """Whether a call at ``time_s`` steps the sensor."""
        return self._next_s is None or time_s >= self._next_s - 1e-6

    def update(self, time_s, chaser, target):
        """Step the sensor if it is due at ``time_s`` with the truth of these states
        (``(r_BN_N, sigma_BN)`` each); return the new :class:`Solution` (valid or not) of
        a step that produced a report, else None."""

        if not self.due(time_s):
            return None
        R, t = truth_pose(chaser, target, self.sensor_mount, self.target_mount)
        self.truth = (R, t)
        commands, self.commands = self.commands, []
        true_range = float(np.linalg.norm(t))
        if not self._started:
            first = true_range if self.range_estimate is None else float(self.range_estimate)
            commands.insert(0, msg.AcquisitionCommand(range_estimate=first))
            self._started = True
        elif (command := self.host.reacquisition(true_range)) is not None:
            commands.append(command)
        # a target behind the sensor cannot be imaged: the step only commands
        reply = self.client.step(pose=(R, t) if t[0] > 0 else None, commands=commands)
        self.steps += 1
        self.mode = reply.mode
        self.host.observe(reply.mode)
        pair_epoch = None
        if reply.imaged is None:
            self._next_s = None  # the next call
        else:
            exposed = float(reply.imaged["time_s"])
            period = float(reply.time_s) - exposed
            # the next exposure on the grid of the one that was due (a task whose period
            # does not divide the sensor's then steps it on the first call at or after
            # each), or one period on if the calls have fallen behind the grid
            due = time_s if self._next_s is None else self._next_s
            self._next_s = due + period if due + period > time_s + 1e-6 else time_s + period
            # a Track report averages its pair: this step's exposure and the one before
            pair_epoch = self.host.epoch(time_s, paired=True)
        solution = None
        for r in reply.responses:
            if isinstance(r, msg.ErrorResponse):
                self.errors.append(r)
            elif isinstance(r, msg.TrackResponse) and pair_epoch is not None:
                solution = _track_solution(r, pair_epoch, reply.mode)
            elif isinstance(r, msg.AcquisitionResponse):
                solution = Solution(False, time_s, float(r.time), reply.mode)
        if solution is None and reply.mode not in ("track", "acquisition"):
            solution = Solution(False, time_s, float(reply.time_s), reply.mode)
        if solution is not None:
            self.solution = solution
        return solution


def _track_solution(track, epoch, mode):
    """The Solution of a TrackResponse, at ``epoch`` (simulation time: the middle of the
    two steps whose exposures it averages)."""

    chosen = select_target(track)
    if chosen is None:
        return Solution(False, epoch, float(track.time), mode)
    role, est = chosen
    v = np.asarray(v_sensor_from_azel(est.azimuth, est.elevation), float)
    return Solution(
        valid=True,
        time_s=epoch,
        sensor_time_s=float(track.time),
        mode=mode,
        role=role,
        confident=est.confidence,
        range=est.range,
        azimuth=est.azimuth,
        elevation=est.elevation,
        R_sensor_target=est.R_sensor_target,
        t_sensor=est.range * v / np.linalg.norm(v),
        n_spots=est.n_spots,
    )


# -- the Basilisk module (Basilisk imported on first use) ----------------------------------------


def _module_class():
    from Basilisk.architecture import messaging, sysModel

    class AvgsimSensorModule(sysModel.SysModel):
        """The avgsim sensor as a Basilisk module (docs/basilisk.md).

        Inputs: ``chaserStateInMsg``, ``targetStateInMsg`` (``SCStatesMsg``). Outputs:
        ``opNavOutMsg`` (``OpNavMsg``: the chaser relative to the target frame, sensor /
        body / inertial components, covariances, validity, time tag) and ``attOutMsg``
        (``NavAttMsg``: the chaser body's attitude relative to the target frame). Both are
        written at each report: a Track solution (5 Hz), or an invalid one while the sensor
        has no target. ``adapter`` (:class:`SensorAdapter`) holds the session: ``solution``,
        ``mode``, ``truth``, ``commands`` (sent with the next step).

        Parameters: ``client`` (default :func:`in_process_client` with drawn frames), the
        :class:`Mount` of the sensor on the chaser and of the target frame on the target,
        and :class:`SensorAdapter`'s keywords.
        """

        def __init__(self, client=None, sensor_mount=None, target_mount=None, **adapter_kw):
            super().__init__()
            self.ModelTag = "avgsimSensor"
            self.chaserStateInMsg = messaging.SCStatesMsgReader()
            self.targetStateInMsg = messaging.SCStatesMsgReader()
            self.opNavOutMsg = messaging.OpNavMsg()
            self.attOutMsg = messaging.NavAttMsg()
            self.covariance = nominal_covariance
            self.adapter = SensorAdapter(
                client if client is not None else in_process_client("drawn"),
                sensor_mount or Mount(),
                target_mount or Mount(),
                **adapter_kw,
            )

        @property
        def solution(self):
            return self.adapter.solution

        def Reset(self, CurrentSimNanos):
            unlinked = [
                name
                for name in ("chaserStateInMsg", "targetStateInMsg")
                if not getattr(self, name).isLinked()
            ]
            if unlinked:
                raise RuntimeError(f"AvgsimSensorModule: {', '.join(unlinked)} not linked")
            self.adapter.reset()
            self.opNavOutMsg.write(messaging.OpNavMsgPayload(), CurrentSimNanos, self.moduleID)
            self.attOutMsg.write(messaging.NavAttMsgPayload(), CurrentSimNanos, self.moduleID)

        def UpdateState(self, CurrentSimNanos):
            c, t = self.chaserStateInMsg(), self.targetStateInMsg()
            chaser = (np.array(c.r_BN_N), np.array(c.sigma_BN))
            target = (np.array(t.r_BN_N), np.array(t.sigma_BN))
            solution = self.adapter.update(CurrentSimNanos * 1e-9, chaser, target)
            if solution is None:
                return
            mount = self.adapter.sensor_mount
            op = messaging.OpNavMsgPayload()
            for k, v in opnav_fields(solution, chaser[1], mount, self.covariance).items():
                setattr(op, k, v)
            att = messaging.NavAttMsgPayload()
            for k, v in navatt_fields(solution, mount).items():
                setattr(att, k, v)
            self.opNavOutMsg.write(op, CurrentSimNanos, self.moduleID)
            self.attOutMsg.write(att, CurrentSimNanos, self.moduleID)

    return AvgsimSensorModule


_CLASSES = {}


def __getattr__(name):
    # ``AvgsimSensorModule`` subclasses Basilisk's SysModel, so it is made on first use
    if name == "AvgsimSensorModule":
        if name not in _CLASSES:
            try:
                _CLASSES[name] = _module_class()
            except ImportError as e:
                raise ImportError(
                    f"avgsim.interfaces.basilisk.AvgsimSensorModule needs Basilisk ({e}); "
                    "install it with 'pip install bsk'"
                ) from e
        return _CLASSES[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
