"""Relative trajectories: where the target is, and how it is turned, seen from the sensor.

A :class:`Trajectory` is a table of times with the target origin in the sensor frame
(``t_sensor``, metres) and the attitude ``R_sensor_target`` at each; between samples the
position is interpolated linearly and the attitude by spherical linear interpolation
(scipy's Slerp). ``approach`` makes the demo's closing approach; ``load_trajectory`` reads a
user's CSV (docs/approach.md gives the columns).
"""

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from avgsim.files import write_text
from avgsim.pipeline.attitude import EULER_PYR
from avgsim.validation import read_input_file

__all__ = [
    "Trajectory",
    "TrajectoryError",
    "aim_points",
    "approach",
    "load_trajectory",
    "tracked_aim",
]

COLUMNS = ("time_s", "x_m", "y_m", "z_m", "pitch_deg", "yaw_deg", "roll_deg")


class TrajectoryError(ValueError):
    """A trajectory (or its file) that cannot be used; the message says where and why."""


@dataclass(frozen=True)
class Trajectory:
    """Target poses in the sensor frame over time.

    Calling it, ``trajectory(time)``, gives ``(R_sensor_target, t_sensor)`` at ``time``:
    the pose callable of the frame sources.

    Parameters
    ----------
    time : (n,) float array_like
        Sample times, strictly increasing, s; n >= 2.
    t_sensor : (n, 3) float array_like
        Target origin in the sensor frame, m; in front of the sensor (x > 0).
    R_sensor_target : (n, 3, 3) float array_like
        Attitude at each sample, target frame to sensor frame (docs/conventions.md).

    Raises
    ------
    TrajectoryError
        For shapes that do not match, non-finite values, times that do not increase or a
        target behind the sensor.
    """

    time: np.ndarray
    t_sensor: np.ndarray
    R_sensor_target: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.time, float)
        p = np.asarray(self.t_sensor, float)
        R = np.asarray(self.R_sensor_target, float)
        where = "Trajectory()"
        if t.ndim != 1 or t.size < 2:
            raise TrajectoryError(f"{where}: time has shape {t.shape}; expected (n,), n >= 2")
        if p.shape != (t.size, 3) or R.shape != (t.size, 3, 3):
            raise TrajectoryError(
                f"{where}: t_sensor {p.shape} and R_sensor_target {R.shape} do not match "
                f"time ({t.size},); expected ({t.size}, 3) and ({t.size}, 3, 3)"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            raise TrajectoryError(f"{where}: non-finite values")
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0)) + 1
            raise TrajectoryError(f"{where}: time must increase; sample {k} is at {t[k]} s")
        if np.any(p[:, 0] <= 0):
            k = int(np.argmax(p[:, 0] <= 0))
            raise TrajectoryError(
                f"{where}: sample {k} puts the target behind the sensor (x = {p[k, 0]} m)"
            )
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "t_sensor", p)
        object.__setattr__(self, "R_sensor_target", R)
        object.__setattr__(self, "_slerp", Slerp(t, Rotation.from_matrix(R)))

    @property
    def start(self):
        """float: time of the first sample, s."""
        return float(self.time[0])

    @property
    def end(self):
        """float: time of the last sample, s."""
        return float(self.time[-1])

    def range(self, time):
        """Distance from the sensor to the target origin, ``|t_sensor|``.

        Parameters
        ----------
        time : float or (m,) float array_like
            When, s (inside ``[start, end]``, as for every method).

        Returns
        -------
        float or (m,) float ndarray
            Metres.
        """
        return np.linalg.norm(self.position(time), axis=-1)

    def position(self, time):
        """Target origin in the sensor frame, ``t_sensor`` (m), interpolated linearly.

        Parameters
        ----------
        time : float or (m,) float array_like

        Returns
        -------
        (3,) or (m, 3) float ndarray

        Raises
        ------
        TrajectoryError
            For a time outside the trajectory.
        """
        time = self._check_time(time)
        return np.stack([np.interp(time, self.time, self.t_sensor[:, k]) for k in range(3)], -1)

    def attitude(self, time):
        """The target's attitude, by spherical linear interpolation.

        Parameters
        ----------
        time : float or (m,) float array_like
            Seconds.

        Returns
        -------
        (3, 3) or (m, 3, 3) float ndarray
            ``R_sensor_target``.
        """
        return self._slerp(self._check_time(time)).as_matrix()

    def __call__(self, time):
        """``(R_sensor_target, t_sensor)`` at ``time``: the pose callable of the frame
        sources (avgsim.pipeline.synthetic.SpotFrameSource, RenderedFrameSource)."""
        return self.attitude(time), self.position(time)

    def euler_pyr(self, time):
        """The target's attitude as Euler angles (docs/conventions.md).

        Parameters
        ----------
        time : float or (m,) float array_like
            Seconds, as for ``attitude``.

        Returns
        -------
        (3,) or (m, 3) float ndarray
            ``(pitch, yaw, roll)``, rad.
        """
        return self._slerp(self._check_time(time)).as_euler(EULER_PYR)

    def _check_time(self, time):
        time = np.asarray(time, float)
        if np.any(time < self.time[0] - 1e-9) or np.any(time > self.time[-1] + 1e-9):
            raise TrajectoryError(
                f"Trajectory: time {time} s is outside the trajectory "
                f"[{self.time[0]}, {self.time[-1]}] s"
            )
        return np.clip(time, self.time[0], self.time[-1])

    # -- files -----------------------------------------------------------------------

    def to_csv(self, path=None):
        """The trajectory as CSV text, as ``load_trajectory`` reads it.

        Parameters
        ----------
        path : path-like, optional
            A file to write the text to, besides returning it (atomically).

        Returns
        -------
        str
            A header of ``COLUMNS`` and one row per sample: time (s), ``t_sensor`` (m) and
            the Euler pitch, yaw, roll (degrees).
        """
        pyr = np.degrees(Rotation.from_matrix(self.R_sensor_target).as_euler(EULER_PYR))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(COLUMNS)
        for row in np.column_stack([self.time, self.t_sensor, pyr]):
            w.writerow([repr(float(v)) for v in row])
        text = buf.getvalue()
        if path is not None:
            write_text(path, text)
        return text


def load_trajectory(source):
    """A Trajectory from a CSV file (or its text).

    The CSV has a header with the columns ``time_s, x_m, y_m, z_m, pitch_deg, yaw_deg,
    roll_deg`` (any order; extra columns are ignored), then one row per sample: the target
    origin in the sensor frame and the attitude as Euler pitch-yaw-roll
    (docs/conventions.md).

    Parameters
    ----------
    source : str or Path
        A path, or the CSV text itself (a string with a newline).

    Returns
    -------
    Trajectory

    Raises
    ------
    TrajectoryError
        For a file that cannot be read or a table that is not such a trajectory, saying
        where.
    """
    if isinstance(source, Path) or "\n" not in str(source):
        where = f"load_trajectory({str(source)!r})"
        try:
            text = read_input_file(source).decode("utf-8")
        except OSError as e:
            raise TrajectoryError(f"{where}: cannot read the file: {e.strerror}") from None
        except UnicodeDecodeError:
            raise TrajectoryError(f"{where}: not a text file; expected CSV") from None
        except ValueError as e:  # a NUL in the path
            raise TrajectoryError(f"{where}: cannot read the file: {e}") from None
    else:
        where, text = "load_trajectory()", str(source)
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as e:
        raise TrajectoryError(f"{where}: not CSV ({e})") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise TrajectoryError(f"{where}: empty; expected a header {', '.join(COLUMNS)}")
    header = [c.strip() for c in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise TrajectoryError(
            f"{where}: columns {missing} are missing; the header has {header}, expected "
            f"{', '.join(COLUMNS)}"
        )
    idx = [header.index(c) for c in COLUMNS]
    values = []
    for n, r in enumerate(rows[1:], start=2):
        try:
            values.append([float(r[i]) for i in idx])
        except (ValueError, IndexError):
            raise TrajectoryError(f"{where}: line {n} is {r!r}; expected numbers") from None
    if len(values) < 2:
        raise TrajectoryError(f"{where}: {len(values)} samples; expected at least 2")
    v = np.array(values)
    R = Rotation.from_euler(EULER_PYR, np.radians(v[:, 4:7])).as_matrix()
    try:
        return Trajectory(v[:, 0], v[:, 1:4], R)
    except TrajectoryError as e:
        raise TrajectoryError(f"{where}: {str(e).partition(': ')[2]}") from None


def approach(
    start_range=120.0,
    end_range=3.0,
    duration=20.0,
    *,
    los=(0.01, -0.008),
    tilt_amplitude=0.14,
    roll_amplitude=0.17,
    max_rate=0.0175,
    attitude=(0.0, 0.0, 0.0),
    step=0.05,
    seed=0,
    aim=None,
):
    """A closing approach along a line of sight.

    The range falls exponentially from ``start_range`` to ``end_range`` over ``duration``
    (closing speed proportional to range, as approach guidance commands it), the line of
    sight is fixed, and the target's attitude wanders about ``attitude``: on each axis a
    sum of two sinusoids of random phase whose frequencies keep each axis's rate at or
    below ``max_rate``.

    The line of sight passes through the aim point ``a`` of the target frame, at the range
    ``r`` along it: ``t_sensor = r u - R_sensor_target a`` (``u`` the line of sight's unit
    vector). Without ``aim`` it is the target frame's origin; ``tracked_aim`` gives the
    point a host keeps on the line of sight, the target it tracks.

    Parameters
    ----------
    start_range, end_range : float
        Range at the start and at the end, m; > 0.
    duration : float
        Length of the approach, s.
    los : (float, float)
        Line of sight ``(azimuth, elevation)``, rad, sensor frame.
    tilt_amplitude : float
        Amplitude of the pitch and yaw wander, rad (default 8 deg).
    roll_amplitude : float
        Amplitude of the roll wander, rad (default 10 deg).
    max_rate : float
        The most each axis turns, rad/s (default 1 deg/s).
    attitude : (float, float, float)
        Mean ``(pitch, yaw, roll)``, rad (docs/conventions.md).
    step : float
        Sample interval, s.
    seed : int
        Seed of the sinusoids' phases and frequencies.
    aim : (3,) array_like or callable, optional
        The aim point in the target frame, m, or a function of the range (an (n,) array, m)
        that gives one per range, (n, 3) (``tracked_aim``). Default: the origin.

    Returns
    -------
    Trajectory
        Samples from 0 to ``duration`` s, evenly spaced and at most ``step`` apart.

    Raises
    ------
    TrajectoryError
        For a range, duration or step that is not > 0, or an aim point that is not finite
        or not of shape (3,) (or (n, 3) from a callable).
    """
    for name, v in (("start_range", start_range), ("end_range", end_range)):
        if not (np.isfinite(v) and v > 0):
            raise TrajectoryError(f"approach(): {name} is {v}; expected > 0 m")
    if not (np.isfinite(duration) and duration > 0 and step > 0):
        raise TrajectoryError(f"approach(): duration {duration} s, step {step} s; expected > 0")
    rng = np.random.default_rng(seed)
    n = max(int(np.ceil(duration / step)), 1) + 1
    t = np.linspace(0.0, duration, n)
    r = start_range * (end_range / start_range) ** (t / duration)
    az, el = los
    # the unit vector of (az, el): az = atan2(v_y, v_x), el = asin(-v_z) (seed 002, eq 23)
    u = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    angles = np.empty((n, 3))
    for k, amp in enumerate((tilt_amplitude, tilt_amplitude, roll_amplitude)):
        # two components of amp/2 each: the rate amp/2 (w1 + w2) stays <= max_rate
        w = max_rate / max(amp, 1e-12) * rng.uniform(0.3, 1.0, 2)
        phase = rng.uniform(0, 2 * np.pi, 2)
        angles[:, k] = attitude[k] + 0.5 * amp * (
            np.sin(w[0] * t + phase[0]) + np.sin(w[1] * t + phase[1])
        )
    R = Rotation.from_euler(EULER_PYR, angles).as_matrix()
    a = aim_points("approach", aim, r)
    return Trajectory(t, r[:, None] * u - np.einsum("nij,nj->ni", R, a), R)


def aim_points(func, aim, range_m):
    """The aim point at each range, checked.

    Parameters
    ----------
    func : str
        The caller's name, for the error.
    aim : None, (3,) array_like or callable
        None (the target frame's origin), a point of the target frame (m), or a function
        of the (n,) ranges giving (n, 3) points (``tracked_aim``).
    range_m : (n,) ndarray
        The ranges, metres.

    Returns
    -------
    (n, 3) ndarray
        The aim points, target frame, metres.

    Raises
    ------
    TrajectoryError
        For an aim point that is not finite or not of shape (3,) or (n, 3).
    """
    n = len(range_m)
    if aim is None:
        return np.zeros((n, 3))
    a = np.asarray(aim(range_m) if callable(aim) else aim, float)
    if a.shape not in ((3,), (n, 3)) or not np.all(np.isfinite(a)):
        raise TrajectoryError(
            f"{func}(): the aim point has shape {a.shape} or is not finite; expected a "
            f"finite (3,) point of the target frame (or (n, 3), one per range), metres"
        )
    return np.broadcast_to(a, (n, 3))


def tracked_aim(iload, *, srt_below_m=None, lrt_beyond_m=None):
    """Where a host points the sensor: at the target the sensor tracks at each range.

    A host keeps the target it flies to on the boresight: the SRT's reflectors at close
    range, the LRT's far off. The aim point is the centroid of the SRT's reflectors up to
    ``srt_below_m`` and of the LRT's from ``lrt_beyond_m``, moved between them linearly in
    the logarithm of range, so that the line of sight sweeps smoothly across the target
    (a step would move every spot by the targets' separation in one cycle, 170 px for
    DART's at 10 m).

    Parameters
    ----------
    iload : Iload
        The sensor's ILOAD: its Target Matrices (``srt``, ``lrt``) and
        ``srt_preferred_below_m``.
    srt_below_m : float, optional
        Range, m, up to which the SRT is aimed at; default the ILOAD's
        ``srt_preferred_below_m`` (the range below which the sensor prefers the SRT's).
    lrt_beyond_m : float, optional
        Range, m, from which the LRT is aimed at; default twice ``srt_below_m``.

    Returns
    -------
    callable
        ``aim(range_m)``: (n,) ranges, m, to (n, 3) aim points in the target frame, m;
        ``approach(..., aim=)`` and ``calibration.tasks.tilted_pose(..., aim=)`` take it.

    Raises
    ------
    TrajectoryError
        For ranges that are not 0 < ``srt_below_m`` < ``lrt_beyond_m``.

    Examples
    --------
    >>> from avgsim.sim import load_sensor
    >>> aim = tracked_aim(load_sensor("dart").iload)
    >>> aim([1.5, 300.0]).round(3).tolist()
    [[0.341, 0.0, -0.548], [-0.047, 0.0, 0.0]]
    """
    lo = float(iload.srt_preferred_below_m if srt_below_m is None else srt_below_m)
    hi = 2.0 * lo if lrt_beyond_m is None else float(lrt_beyond_m)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo < hi):
        raise TrajectoryError(
            f"tracked_aim(): srt_below_m {lo} m and lrt_beyond_m {hi} m; expected "
            f"0 < srt_below_m < lrt_beyond_m"
        )
    srt = iload.srt.p_target.mean(axis=0)
    lrt = iload.lrt.p_target.mean(axis=0)

    def aim(range_m):
        r = np.asarray(range_m, float)
        w = np.clip(np.log(np.maximum(r, 1e-9) / lo) / np.log(hi / lo), 0.0, 1.0)
        return srt + w[..., None] * (lrt - srt)

    return aim
