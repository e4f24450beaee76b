"""The host: the GN&C computer's side of the command link, and the one loop that flies a
sensor against a frame source and a truth.

Seed 002's sensor keeps the range it was given until the host sends another, so what a
simulated sensor does over an approach depends on its host as much as on itself. This
module is that host, once, for every caller:

- :class:`HostModel`: when and with what range the host re-sends an Acquisition command
  (its defaults are the ones every run, study and interface uses);
- :class:`Host`: one session's running state: the consecutive cycles in Acquisition, the
  previous exposure (a Track response averages a pair of 10 Hz cycles, so its estimate
  refers to the middle of the pair, its *epoch*), the commands sent;
- :func:`fly`: a local :class:`~avgsim.pipeline.sensor.Sensor` flown against a frame source
  and a truth, cycle by cycle on the truth's clock (``calibration.run_approach``, the fault
  campaign's approaches);
- :func:`select_target`: which row of a Track response the host navigates with.

A host on the far side of a client (``interfaces.basilisk.SensorAdapter``, the docking
example) steps the sensor itself and keeps its state in a :class:`Host` the same way.
"""

import dataclasses
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from avgsim.pipeline import messages as msg
from avgsim.pipeline.iload import SRT_PREFERRED_BELOW_M
from avgsim.pipeline.sensor import ImagingRequest, Mode
from avgsim.sim.config import HOST_RANGE_ERROR, REACQUIRE_AFTER_CYCLES

__all__ = [
    "HOST_RANGE_ERROR",
    "REACQUIRE_AFTER_CYCLES",
    "Cycle",
    "Host",
    "HostModel",
    "fly",
    "select_target",
]


@dataclass(frozen=True)
class HostModel:
    """The GN&C host's side of the command link during an approach.

    Seed 002's sensor, once in Acquisition, keeps the range it was given (or, after a loss
    in Track, the last confident range) until the host sends another. A host that sees
    ``reacquire_after_cycles`` consecutive Acquisition cycles without a target re-sends an
    Acquisition command with its own navigation range: the true range times
    ``1 + range_error * N(0, 1)`` (clipped at 3 sigma), drawn from ``seed``.

    Parameters
    ----------
    reacquire_after_cycles : int
        Consecutive Acquisition cycles before the host commands again; 0: never (the
        sensor alone).
    range_error : float
        Relative error (1 sigma) of the host's navigation range, in [0, 1/12): 3 sigma stays
        inside seed 002's 25% range gate. 0: the host knows the true range.
    seed : int
        Seed of the host's range errors.
    """

    reacquire_after_cycles: int = REACQUIRE_AFTER_CYCLES
    range_error: float = HOST_RANGE_ERROR
    seed: int = 0

    def __post_init__(self):
        if int(self.reacquire_after_cycles) != self.reacquire_after_cycles or (
            self.reacquire_after_cycles < 0
        ):
            raise ValueError(
                f"HostModel(): reacquire_after_cycles is {self.reacquire_after_cycles!r}; "
                f"expected an integer >= 0"
            )
        if not (math.isfinite(self.range_error) and 0 <= self.range_error < 0.25 / 3):
            raise ValueError(
                f"HostModel(): range_error is {self.range_error!r}; expected 0 <= it < 1/12 "
                f"(3 sigma inside seed 002's 25% range gate)"
            )

    def rng(self):
        """A new generator of the host's range errors.

        Returns
        -------
        numpy.random.Generator
            Seeded by ``seed``.
        """
        return np.random.default_rng(self.seed)

    def estimate(self, true_range, rng):
        """The host's navigation range for an Acquisition command.

        Parameters
        ----------
        true_range : float
            The true range, m.
        rng : numpy.random.Generator
            Where the error is drawn from (``rng()``).

        Returns
        -------
        float
            The range the host commands, m.
        """
        z = float(np.clip(rng.standard_normal(), -3.0, 3.0))
        return float(true_range) * (1.0 + self.range_error * z)


class Host:
    """One session's host: the re-acquisition counter and the pair epoch.

    Parameters
    ----------
    model : HostModel, optional
        Default ``HostModel()``.

    Attributes
    ----------
    acquiring : int
        Consecutive cycles the sensor has ended in Acquisition.
    commands : int
        Acquisition commands the host has re-sent.
    """

    def __init__(self, model=None):
        self.model = HostModel() if model is None else model
        self._rng = self.model.rng()
        self.acquiring = 0
        self.commands = 0
        self._last_exposure = None

    def epoch(self, exposure_s, paired):
        """The time a cycle's estimate refers to, and the exposure noted for the next.

        Parameters
        ----------
        exposure_s : float
            The cycle's exposure time, s (the truth's clock).
        paired : bool
            Whether the cycle's responses include a Track response, which averages this
            exposure and the one before.

        Returns
        -------
        float
            The middle of the pair's exposures for a paired cycle after another, else
            ``exposure_s``, s.
        """
        before, self._last_exposure = self._last_exposure, float(exposure_s)
        if paired and before is not None:
            return 0.5 * (before + exposure_s)
        return float(exposure_s)

    def observe(self, mode):
        """Count the cycle: the mode the sensor is in after it.

        Parameters
        ----------
        mode : str
            The sensor's mode after the cycle (``Mode``).
        """
        self.acquiring = self.acquiring + 1 if mode == Mode.ACQUISITION else 0

    def reacquisition(self, true_range):
        """The Acquisition command the host sends now, if it is due.

        Parameters
        ----------
        true_range : float
            The true range the host's navigation range is drawn about, m.

        Returns
        -------
        AcquisitionCommand or None
            None unless ``model.reacquire_after_cycles`` cycles in Acquisition have passed
            since the last command; the counter starts again after one.
        """
        n = self.model.reacquire_after_cycles
        if not n or self.acquiring < n:
            return None
        self.acquiring = 0
        self.commands += 1
        estimate = self.model.estimate(true_range, self._rng)
        return msg.AcquisitionCommand(range_estimate=estimate)


@dataclass(frozen=True)
class Cycle:
    """One imaging cycle of :func:`fly`.

    Parameters
    ----------
    index : int
        Cycles flown before this one.
    time_s : float
        The exposure's time on the truth's clock, s.
    epoch_s : float
        The time the cycle's estimate refers to (``Host.epoch``), s.
    mode : str
        The mode the sensor imaged in.
    request : ImagingRequest
        What the sensor asked for (its ``time`` on the truth's clock).
    pose : tuple of ndarray
        The truth at the exposure, ``(R_sensor_target (3, 3), t_sensor (3,) m)``.
    fg, bg : (rows, cols) uint8 ndarray
        The frame pair the source made.
    responses : list of Message
        What the sensor produced.
    command : AcquisitionCommand or None
        The command the host sent after the cycle.
    frames_s, flight_s : float
        Wall time of the frame source and of the flight software's step, s.
    """

    index: int
    time_s: float
    epoch_s: float
    mode: str
    request: ImagingRequest
    pose: tuple
    fg: np.ndarray
    bg: np.ndarray
    responses: list
    command: msg.AcquisitionCommand | None
    frames_s: float = 0.0
    flight_s: float = 0.0

    @property
    def track(self):
        """The cycle's Track response, or None (its first cycle of a pair has none)."""
        tracks = [r for r in self.responses if isinstance(r, msg.TrackResponse)]
        return tracks[-1] if tracks else None


def fly(sensor, source, truth, *, host=None, max_cycles=None) -> Iterator[Cycle]:
    """Fly ``sensor`` against ``source`` and ``truth``, one :class:`Cycle` at a time.

    Each cycle: the sensor's request, at ``truth.start`` plus the sensor's clock; the truth
    at that time; the frame pair ``source(request, pose)``; the sensor's step; the host's
    count and, when due, its Acquisition command with its navigation range about the
    cycle's true range. The caller commands the sensor into a mode first.

    Parameters
    ----------
    sensor : Sensor
        The flight software, in an imaging mode.
    source : callable
        ``source(request, pose) -> (fg, bg)``: a frame source (``RenderedFrameSource``,
        ``SpotFrameSource``, ...); the request's ``time`` is on the truth's clock.
    truth : Trajectory
        ``truth(time) -> (R_sensor_target, t_sensor)``, with ``start``, ``end`` (s) and
        ``range(time)`` (m).
    host : Host or HostModel, optional
        The host (default ``Host()``).
    max_cycles : int, optional
        Stop after this many cycles (default: at the truth's end).

    Yields
    ------
    Cycle
        After the host has acted on it.
    """
    host = host if isinstance(host, Host) else Host(host)
    start = truth.start
    index = 0
    while max_cycles is None or index < max_cycles:
        request = sensor.request()
        if request is None or start + request.time > truth.end:
            return
        t = start + request.time
        request = dataclasses.replace(request, time=t)
        mode = sensor.mode
        pose = truth(t)
        t0 = time.perf_counter()
        fg, bg = source(request, pose)
        t1 = time.perf_counter()
        responses = sensor.step(fg, bg)
        t2 = time.perf_counter()
        paired = any(isinstance(r, msg.TrackResponse) for r in responses)
        epoch = host.epoch(t, paired)
        host.observe(sensor.mode)
        command = host.reacquisition(truth.range(t))
        if command is not None:
            sensor.command(command)
        yield Cycle(
            index, t, epoch, mode, request, pose, fg, bg, responses, command, t1 - t0, t2 - t1
        )
        index += 1


def select_target(track, srt_below_m=SRT_PREFERRED_BELOW_M):
    """The row of a Track response a host navigates with.

    Parameters
    ----------
    track : TrackResponse
    srt_below_m : float
        Below this range (m) the SRT's solution is preferred when both are solved (the
        sensor's own preference, ``Iload.srt_preferred_below_m``).

    Returns
    -------
    (str, TargetVector) or None
        ``("srt", row)`` when the SRT is solved below ``srt_below_m`` or the LRT is not
        solved, else ``("lrt", row)`` when the LRT is solved; None when neither is.
    """
    srt, lrt = track.srt, track.lrt
    if srt.found and (srt.range < srt_below_m or not lrt.found):
        return "srt", srt
    if lrt.found:
        return "lrt", lrt
    return None
