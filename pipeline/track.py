"""Track mode apart from the mode machine (pipeline/sensor.py): what it remembers per target,
which spot is which reflector from one 10 Hz cycle to the next, the pose solve of a tracked
target, and where a tracked target says the other one must be (the hand-over)
(docs/flight-sensor.md, "Track").

Seed 002 says Track images ROIs around where the spots were and averages every other cycle
before solving; how a spot is associated with its reflector, and what a transient does to
it, is ours to design. The rules here:

- **Nearest in the ROI.** Each reflector takes the spot nearest its last position inside
  its last bounding rectangle plus the ROI margin; a spot is taken once.
- **Merged spots are dropped.** A glint that lands on a reflector's spot merges with it
  (one spot, a shifted centroid). A glint only adds light, so the least-grown reflector
  says how the target's spots grew since they were last trusted (range, exposure); every
  reflector whose spot grew in total intensity or pixel count far more than that
  (``MERGE_SUM``, ``MERGE_SIZE``; the pixel count only for spots of ``JUMP_MIN_PIXELS``
  or more, whose count does not swing with sub-pixel phase) is treated as missing for the
  cycle: its centroid is not used, nor taken as its new baseline. The pair's other
  exposure gives it, carried by its siblings' motion (``pair_average``). Two glints on two
  reflectors of four in one frame are two merges (judged against each reflector's
  siblings, the merged pair could not be told apart from the clean one, and their shifted
  centroids made a confident pose 8-16 deg off).
- **Jumps are dropped.** A spot of 9 pixels or more lying 0.3 px or more from where its
  siblings' motion since the last cycle (a similarity: shift, scale and roll, least
  squares) puts it (a glint arriving or leaving, a cosmic-ray hit) is treated as missing
  for the cycle; real spots move together. Only between consecutive cycles in which the
  reflector and two or more siblings were seen.
- **Three of four.** A four-reflector target with one reflector missing (occluded, merged)
  is still solved from the other three, without a check reflector; the root is the one
  that puts the missing reflector nearest where the last pose had it, and it must put it
  inside its ROI. The response says so: ``n_spots`` 3, tolerance angle NaN. Such a cycle
  is tracked but does not count toward Pattern Confidence (seed 002's five consecutive
  cycles start again when the fourth spot is back): three spots fix a pose, they do not
  verify it, and far from the target a three-spot pose is degrees off (the SRT at 22 m:
  0.7-2.5 deg).
"""

import math
from dataclasses import dataclass, field

import numpy as np

from avgsim.pipeline.attitude import euler_pyr_from_matrix, rotation_angle
from avgsim.pipeline.azel import azel_to_xy
from avgsim.pipeline.pose import PoseStatus, inverse_perspective, predict_azel

__all__ = [
    "APPARENT_POINT_PASSES",
    "JUMP_PX",
    "MERGE_SIZE",
    "MERGE_SUM",
    "ROOT_STEP_RAD",
    "TargetSolution",
    "TargetTrack",
    "associate",
    "carried_pose",
    "drop_merged",
    "pair_average",
    "predicted_boxes",
    "solve_target",
]

#: Solves from the apparent points of the last pose (``solve_target``): the range moves by
#: at most 3e-6 of itself after the first, 3e-9 after the second, 1e-12 after a third
#: (400 poses of both targets at 1.5-200 m, docs/distortion.md).
APPARENT_POINT_PASSES = 2

#: A spot whose total intensity grew by this factor more than its siblings' (median) since
#: its reflector was last trusted is a merge.
MERGE_SUM = 1.5
#: ... or whose pixel count grew by this factor more (plus MERGE_SIZE_SLACK pixels).
MERGE_SIZE = 1.3
MERGE_SIZE_SLACK = 3.0
#: ... or whose centroid jumped this far (pixels) against its siblings' median motion in one
#: 10 Hz cycle, for spots of at least JUMP_MIN_PIXELS pixels.
JUMP_PX = 0.3
JUMP_MIN_PIXELS = 9

#: A three-reflector target's pose continues its track when its attitude lies within this
#: of the last pose's (``solve_target``). Its other root lies 120-180 deg away (3,000 poses
#: of each DART target at 2-60 m, tilts to 25 deg, any roll: at least 119.8 deg); a pair's
#: real change is a few tenths of a degree.
ROOT_STEP_RAD = math.radians(30.0)


@dataclass
class TargetTrack:
    """What Track mode remembers about one target between cycles (per reflector rows).

    Rows are the target's reflectors, in its Target Matrix order (n of them).

    Parameters
    ----------
    spots_xy : (n, 2) float ndarray
        Centroid of each reflector's spot when last seen, pixels, imager frame.
    boxes : (n, 4) int ndarray
        Their bounding rectangles ``(x_min, y_min, x_max, y_max)``, inclusive pixel indices.
    azel : (n, 2) float ndarray
        Az/El of each spot when last seen, rad, sensor frame (for the rate check).
    sums : (n,) float ndarray
        Total intensity of each spot when last trusted, DN.
    sizes : (n,) float ndarray
        Its pixel count then.
    range : float
        Last solved range, m.
    R : (3, 3) float ndarray
        Last pose's ``R_sensor_target``.
    t : (3,) float ndarray
        And its ``t_sensor``, m, sensor frame.
    pending : list of ((n, 2) float ndarray or None)
        Az/El (rad, NaN rows for missing reflectors) of the cycles of the current pair
        so far; None for a cycle with too few reflectors to solve.
    good_cycles : int
        Consecutive 10 Hz cycles with every reflector, no edge spot and no excess rate
        (Pattern Confidence).
    seen_last : (n,) bool ndarray or None
        Each reflector used in the last cycle; None before the first update.
    time : float
        Sensor time of the exposure ``azel`` is from, s (the rate check's dt is the time
        since then); NaN when not known.
    """

    spots_xy: np.ndarray  # (n, 2) centroid of each reflector's spot when last seen
    boxes: np.ndarray  # (n, 4) their bounding rectangles
    azel: np.ndarray  # (n, 2) Az/El when last seen, for the rate check
    sums: np.ndarray  # (n,) total intensity of each spot when last trusted, DN
    sizes: np.ndarray  # (n,) its pixel count then
    range: float  # last solved range, m
    R: np.ndarray  # last pose, R_sensor_target
    t: np.ndarray  # and t_sensor, m
    pending: list = field(default_factory=list)  # Az/El of the first cycle of a pair
    good_cycles: int = 0  # consecutive 10 Hz cycles with no edge spot and no excess rate
    seen_last: np.ndarray | None = None  # (n,) bool: each reflector used in the last cycle
    time: float = math.nan  # sensor time of the exposure azel is from, s

    @classmethod
    def from_spots(cls, spots, azel, R, t, time=math.nan):
        """A new track from the identified spots.

        Parameters
        ----------
        spots : (n,) ndarray of SPOT_DTYPE
            One spot per reflector, in the target's order.
        azel : (n, 2) float ndarray
            Their Az/El, rad, sensor frame.
        R : (3, 3) float ndarray
            ``R_sensor_target`` of the identification's pose.
        t : (3,) float ndarray
            Its ``t_sensor``, m, sensor frame.
        time : float
            Sensor time of the exposure the spots are from, s.

        Returns
        -------
        TargetTrack
            With no pending cycles and no good cycles yet.
        """
        return cls(
            spots_xy=np.column_stack([spots["x_centroid"], spots["y_centroid"]]),
            boxes=np.column_stack([spots["x_min"], spots["y_min"], spots["x_max"], spots["y_max"]]),
            azel=np.array(azel, np.float64),
            sums=np.asarray(spots["sum_i"], np.float64).copy(),
            sizes=np.asarray(spots["n_pixels"], np.float64).copy(),
            range=float(np.linalg.norm(t)),
            R=np.array(R, np.float64),
            t=np.array(t, np.float64),
            time=float(time),
        )

    def update(self, spots, assigned, azel, time=math.nan):
        """Take this cycle's spots of the reflectors with ``assigned >= 0``.

        The others keep their last position, and their photometric baselines follow the
        siblings' median growth, so a reflector that returns after a gap is compared with
        what it would be now, not with what it was.

        Parameters
        ----------
        spots : (m,) ndarray of SPOT_DTYPE
            This cycle's spots.
        assigned : (n,) int ndarray
            Index into ``spots`` of each reflector's spot, -1 where it has none
            (``associate``, ``drop_merged``).
        azel : (n, 2) float ndarray
            Az/El of each reflector's spot this cycle, rad, sensor frame (rows by
            reflector; rows with ``assigned < 0`` are not read).
        time : float
            Sensor time of this cycle's exposure, s.
        """
        k = np.flatnonzero(assigned >= 0)
        s = spots[assigned[k]]
        missing = np.flatnonzero(assigned < 0)
        if missing.size and k.size:
            with np.errstate(divide="ignore", invalid="ignore"):
                g_sum = np.median(np.asarray(s["sum_i"], float) / self.sums[k])
                g_size = np.median(np.asarray(s["n_pixels"], float) / self.sizes[k])
            if np.isfinite(g_sum) and np.isfinite(g_size):
                self.sums[missing] *= g_sum
                self.sizes[missing] *= g_size
        self.spots_xy[k] = np.column_stack([s["x_centroid"], s["y_centroid"]])
        self.boxes[k] = np.column_stack([s["x_min"], s["y_min"], s["x_max"], s["y_max"]])
        self.azel[k] = azel[k]
        self.sums[k] = s["sum_i"]
        self.sizes[k] = s["n_pixels"]
        self.seen_last = assigned >= 0
        self.time = float(time)

    def move_missing(self, k, x, y, azel):
        """Look for missing reflector ``k`` where the pose says it is.

        Its rectangle keeps its last size, centred on ``(x, y)``; ``azel`` becomes its
        Az/El for the rate check.

        Parameters
        ----------
        k : int
            The reflector's row.
        x, y : float
            Where the pose images it, pixels, imager frame.
        azel : (float, float)
            Its predicted (azimuth, elevation), rad, sensor frame.
        """
        half = 0.5 * (self.boxes[k, 2:] - self.boxes[k, :2])
        self.spots_xy[k] = (x, y)
        lo = np.floor(np.array([x, y]) - half).astype(int)
        hi = np.ceil(np.array([x, y]) + half).astype(int)
        self.boxes[k] = np.concatenate([lo, hi])
        self.azel[k] = azel


def associate(track, spots, margin_px):
    """The spot of each reflector of a track, by nearest position inside its ROI.

    A spot qualifies for a reflector inside the reflector's last rectangle grown by
    ``margin_px``; pairs are taken nearest first (to the reflector's last position) over
    all reflectors, each spot and reflector once. Nearest-first over the whole target, not
    reflector by reflector: a hidden reflector must not take its neighbour's spot when the
    neighbour's is nearer its own reflector.

    Parameters
    ----------
    track : TargetTrack
        The target's last positions and rectangles (n reflectors).
    spots : (m,) ndarray of SPOT_DTYPE
        This cycle's spots.
    margin_px : float
        The ROI margin, pixels.

    Returns
    -------
    (n,) int ndarray
        Index into ``spots`` of each reflector's spot, -1 where none.
    """
    n = len(track.spots_xy)
    assigned = np.full(n, -1)
    if spots.size == 0:
        return assigned
    x = np.asarray(spots["x_centroid"], float)[None, :]
    y = np.asarray(spots["y_centroid"], float)[None, :]
    b = track.boxes.astype(float)
    inside = (x >= b[:, :1] - margin_px) & (x <= b[:, 2:3] + margin_px)
    inside &= (y >= b[:, 1:2] - margin_px) & (y <= b[:, 3:4] + margin_px)
    d = np.hypot(x - track.spots_xy[:, :1], y - track.spots_xy[:, 1:2])
    d = np.where(inside, d, np.inf)
    taken = np.zeros(spots.size, bool)
    for flat in np.argsort(d, axis=None, kind="stable"):
        k, j = divmod(int(flat), spots.size)
        if not np.isfinite(d[k, j]):
            break
        if assigned[k] < 0 and not taken[j]:
            assigned[k], taken[j] = j, True
    return assigned


def drop_merged(track, spots, assigned):
    """Drop the reflectors whose spots are merges, else the one that jumped (see the module
    docstring).

    Needs three or more assigned reflectors to compare with.

    Parameters
    ----------
    track : TargetTrack
        The target's baselines (``sums``, ``sizes``) and last positions.
    spots : (m,) ndarray of SPOT_DTYPE
        This cycle's spots.
    assigned : (n,) int ndarray
        Each reflector's spot index, -1 where none (``associate``).

    Returns
    -------
    (n,) int ndarray
        ``assigned`` with those reflectors set to -1 (a copy; ``assigned`` itself when
        fewer than three are assigned).
    """
    k = np.flatnonzero(assigned >= 0)
    if k.size < 3:
        return assigned
    s = spots[assigned[k]]
    with np.errstate(divide="ignore", invalid="ignore"):
        grow_sum = np.asarray(s["sum_i"], float) / track.sums[k]
        grow_size = np.asarray(s["n_pixels"], float) / track.sizes[k]
    xy = np.column_stack([s["x_centroid"], s["y_centroid"]])
    seen = np.ones(len(assigned), bool) if track.seen_last is None else track.seen_last
    # a glint only adds light: the least-grown reflector is the target's own growth
    # the pixel count of a spot of a few pixels swings with its sub-pixel phase (4 to 8
    # lit pixels from one cycle to the next at 80 m): it says nothing of a merge below
    # JUMP_MIN_PIXELS, where the total (a glint only adds light) still does
    sized = track.sizes[k] >= JUMP_MIN_PIXELS
    grown = (grow_sum > MERGE_SUM * np.min(grow_sum)) | (
        sized
        & (
            np.asarray(s["n_pixels"], float)
            > MERGE_SIZE * np.min(grow_size[sized], initial=np.inf) * track.sizes[k]
            + MERGE_SIZE_SLACK
        )
    )
    jump = np.full(k.size, np.nan)
    for i in range(k.size):
        others = np.delete(np.arange(k.size), i)
        # the distance from where the siblings' motion since the last cycle (a
        # similarity: shift, scale, roll) puts it: a glint coming or going. Only between
        # consecutive cycles in which it and two siblings were seen, and for spots big
        # enough that pixel phase does not move their centroids that much.
        sib = others[seen[k[others]]]
        if seen[k[i]] and sib.size >= 2 and s["n_pixels"][i] >= JUMP_MIN_PIXELS:
            jump[i] = _similarity_residual(
                track.spots_xy[k[sib]], xy[sib], track.spots_xy[k[i]], xy[i]
            )
    out = assigned.copy()
    if grown.any():  # every merge
        out[k[grown]] = -1
    elif np.isfinite(jump).any() and np.nanmax(jump) > JUMP_PX:
        # the largest jump: a corrupted spot also pulls its siblings' fits a little
        out[k[int(np.nanargmax(jump))]] = -1
    return out


def _similarity_residual(a, b, a_k, b_k):
    """Distance (pixels) between point k's new position ``b_k`` and where the similarity
    (shift, scale, rotation) that best maps the points ``a`` onto ``b`` puts ``a_k``."""
    za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
    ca, cb = za - za.mean(), zb - zb.mean()
    den = np.sum(np.abs(ca) ** 2)
    m = np.sum(cb * np.conj(ca)) / den if den > 0 else 1.0
    pred = m * (complex(a_k[0], a_k[1]) - za.mean()) + zb.mean()
    return float(abs(pred - complex(b_k[0], b_k[1])))


def pair_average(pair):
    """Average of a pair of cycles' Az/El, reflector by reflector.

    Parameters
    ----------
    pair : sequence of two (n, 2) float array_like
        Each cycle's Az/El of the reflectors, rad, sensor frame; NaN rows for missing
        reflectors.

    Returns
    -------
    (n, 2) float ndarray
        The mean, rad; NaN where missing in both. A row missing in one cycle is first
        carried to it by the motion of the reflectors seen in both (a similarity: shift,
        scale and roll of their Az/El, least squares; two or more of them), so that the
        mean stays the pair's, not the one exposure's: closing at 37 m/s at 80 m the LRT's
        outer spots move 1-2 px a cycle. With fewer than two in both, the other cycle's.
    """
    a, b = np.asarray(pair[0], float), np.asarray(pair[1], float)
    both = ~(np.isnan(a).any(-1) | np.isnan(b).any(-1))
    if both.sum() >= 2 and not both.all():
        za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
        ca, cb = za[both] - za[both].mean(), zb[both] - zb[both].mean()
        den = np.sum(np.abs(ca) ** 2)
        if den > 0:
            m = np.sum(cb * np.conj(ca)) / den  # zb = m (za - mean a) + mean b
            with np.errstate(invalid="ignore"):
                zb_pred = m * (za - za[both].mean()) + zb[both].mean()
                za_pred = (zb - zb[both].mean()) / m + za[both].mean()
            a = np.where(np.isnan(a), np.column_stack([za_pred.real, za_pred.imag]), a)
            b = np.where(np.isnan(b), np.column_stack([zb_pred.real, zb_pred.imag]), b)
    out = 0.5 * (a + b)
    out = np.where(np.isnan(a), b, out)
    return np.where(np.isnan(b), a, out)


@dataclass(frozen=True)
class TargetSolution:
    """The pose of a tracked target (``solve_target``).

    Parameters
    ----------
    R_sensor_target, t_sensor : (3, 3) and (3,) ndarray
        The pose (docs/conventions.md): attitude, target frame to sensor frame
        (docs/conventions.md); target origin, metres, sensor frame.
    quaternion : (4,) ndarray
        ``(q1, q2, q3, q4)`` of eq 21 (``pipeline.attitude``).
    tolerance_angle : float
        The check reflector's Spot Tolerance Angle, rad; NaN when solved without one.
    n_spots : int
        Reflectors used.
    missing : (int, float, float, (float, float)) or None
        For a target solved without one of its reflectors: that reflector's index, where
        the pose images it (x, y pixels) and its (azimuth, elevation), rad: where Track
        looks for it next (``TargetTrack.move_missing``).
    """

    R_sensor_target: np.ndarray
    t_sensor: np.ndarray
    quaternion: np.ndarray
    tolerance_angle: float
    n_spots: int
    missing: tuple | None = None

    @property
    def range(self):
        """``|t_sensor|``, m."""
        return float(np.linalg.norm(self.t_sensor))


def _pose(sol, tolerance=float("nan")):
    """``(R_sensor_target, t_sensor, quaternion, tolerance)`` of one pose solution."""
    return sol.R_sensor_target, sol.t_sensor, sol.quaternion, tolerance


def carried_pose(R_sensor_target, t_sensor, p_target, u_seen):
    """A pose carried to where its target's spots are now.

    The rotation that takes the directions ``R p + t`` of the reflectors onto their spots'
    ``u_seen`` (least squares: a sensor slew, the line of sight's own turn), and the range
    of their centre scaled by how their angular spread grew (the closing since the pose was
    solved); scaled about their centre, not the target frame's origin, which for DART lies
    at the LRT's base, 0.3-0.6 m from the SRT (scaled there, a 4% closing put the LRT 7 px
    from where it is, seen from the SRT at 12 m). What
    the pose says of another target (``pattern.companions_seen``) is then asked where that
    target is now: a Track pose is 0.15-0.25 s old when the cycle's spots test it, and at
    the demo's closing (3.8% a cycle) and slew that moved the DART SRT, seen beside the
    LRT at 30-60 m, by more than its 3 px companion radius, so that no second cycle of a
    pair counted toward Pattern Confidence.

    Parameters
    ----------
    R_sensor_target, t_sensor : (3, 3) and (3,) array_like
        The pose (docs/conventions.md).
    p_target : (k, 3) array_like
        The target's reflectors seen, target frame, metres (k >= 2).
    u_seen : (k, 3) array_like
        Unit sensor-frame directions of their spots, in the same order.

    Returns
    -------
    R_sensor_target, t_sensor : (3, 3) and (3,) ndarray
        The carried pose; the attitude of the target against the line of sight is kept.
    """
    from scipy.spatial.transform import Rotation  # on first use: not at start-up

    R = np.asarray(R_sensor_target, np.float64)
    t = np.asarray(t_sensor, np.float64)
    p = np.asarray(p_target, np.float64)
    v = p @ R.T + t
    u_pred = v / np.linalg.norm(v, axis=-1, keepdims=True)
    u = np.asarray(u_seen, np.float64)
    Q = Rotation.align_vectors(u, u_pred)[0].as_matrix()  # least squares: Q u_pred ~ u

    def spread(x):
        c = x.mean(axis=0)
        c = c / np.linalg.norm(c)
        return np.mean(np.linalg.norm(x - c, axis=-1))

    # the target's own reflectors' centre moved to the range their spread says, the other
    # target kept at its offset from them (its parallax at the new range)
    p_mean = p.mean(axis=0)
    R_now = Q @ R
    return R_now, spread(u_pred) / spread(u) * (Q @ (R @ p_mean + t)) - R_now @ p_mean


def _continuous(sol, track):
    """Whether a three-reflector solution continues ``track``: its attitude within
    ``ROOT_STEP_RAD`` of the last pose's.

    Not the virtual point's position, which this gate was before: that point lies ~0.9 m
    off the target, so the approach's own motion moved its image by more than the ROI
    margin (closing at 7.5% a pair, 20 px at 10 m and 66 px at 3 m from the range alone,
    15-30 px from range and bearing together on the DART SRT at 3-12 m), and every pair was
    refused and solved again from one exposure."""
    return bool(rotation_angle(sol.R_sensor_target, track.R) <= ROOT_STEP_RAD)


def solve_target(il, role, ae, range_estimate, track=None):
    """Pose of a tracked target from its identified spots.

    The target's triples with their check reflectors; three of four by continuity with
    ``track``; a three-reflector target by continuity (an off-axis point where the last
    pose put it). With the target's corner-cube correction (``Target.apparent_depth_m``),
    the pose is solved again from the apparent points of the last pose,
    ``APPARENT_POINT_PASSES`` times (pose -> incidence -> apparent points -> pose). The
    range gate and the roll envelope apply.

    Parameters
    ----------
    il : Iload
        The ILOAD: the target's Target Matrix, imager calibration and gates.
    role : str
        ``"srt"`` or ``"lrt"``.
    ae : (n, 2) ndarray
        Az/El of each reflector's spot, rad, averaged over a pair; a NaN row where a
        reflector is missing.
    range_estimate : float
        The range the gate applies about, m.
    track : TargetTrack, optional
        The target's last pose, for the solutions by continuity (read, not changed).

    Returns
    -------
    TargetSolution or None
        None when no pose passes.
    """
    target = getattr(il, role)
    p = target.p_target
    present = ~np.isnan(ae).any(axis=-1)
    if target.n_reflectors == 4 and present.all():
        # The target's triples in one batched call; the smallest tolerance angle wins.
        tri = np.array(target.triples)
        chk = np.array([target.check_of(t) for t in target.triples])
        sols = inverse_perspective(
            ae[tri], p[tri], range_estimate=range_estimate, check=(ae[chk], p[chk])
        )
        tol = np.where(sols.status == PoseStatus.OK, sols.tolerance_angle, np.inf)
        k = int(np.argmin(tol))
        if not tol[k] <= il.match_tolerance_rad:
            return None
        R_sensor_target, t_sensor, q, tol = (
            sols.R_sensor_target[k],
            sols.t_sensor[k],
            sols.quaternion[k],
            float(tol[k]),
        )

        def resolve(points):
            sol = inverse_perspective(
                ae[tri[k]],
                points[tri[k]],
                range_estimate=range_estimate,
                check=(ae[chk[k]], points[chk[k]]),
            )
            return sol, float(sol.tolerance_angle)

    elif target.n_reflectors == 4 and present.sum() == 3 and track is not None:
        # Three of four: the root that keeps the missing reflector nearest where the
        # last pose put it, and inside its ROI.
        (miss,) = np.flatnonzero(~present)
        tri = np.flatnonzero(present)
        last = np.array(predict_azel(track.R, track.t, p[miss]))
        sol = inverse_perspective(
            ae[tri], p[tri], range_estimate=range_estimate, check=(last, p[miss])
        )
        reach = il.roi_margin_px / il.imager.fl
        if sol.status != PoseStatus.OK or not sol.tolerance_angle <= reach:
            return None
        R_sensor_target, t_sensor, q, tol = _pose(sol)

        def resolve(points):
            sol = inverse_perspective(
                ae[tri], points[tri], range_estimate=range_estimate, check=(last, points[miss])
            )
            return sol, float("nan")

    elif target.n_reflectors == 3 and present.all():
        # Root choice by continuity: a point off the target's axis (so that roll moves it
        # too), where the last pose put it, picks the root nearest that pose (no facing rule)
        virtual = p.mean(axis=0) + np.array([-0.6, 0.5, 0.4])
        check = None
        if track is not None:
            check = (np.array(predict_azel(track.R, track.t, virtual)), virtual)
        sol = inverse_perspective(ae, p, range_estimate=range_estimate, check=check)
        if sol.status != PoseStatus.OK:
            return None
        if check is not None and not _continuous(sol, track):
            return None
        R_sensor_target, t_sensor, q, tol = _pose(sol)

        def resolve(points):
            # the root nearest the pose just found: the virtual point where it puts it
            seen = np.array(predict_azel(R_sensor_target, t_sensor, virtual))
            sol = inverse_perspective(
                ae, points, range_estimate=range_estimate, check=(seen, virtual)
            )
            return sol, float("nan")

    else:
        return None
    if target.apparent_depth_m > 0:
        for _ in range(APPARENT_POINT_PASSES):  # pose -> incidence -> apparent points -> pose
            sol, tol = resolve(target.apparent_points(R_sensor_target, t_sensor))
            if sol.status != PoseStatus.OK:
                return None
            R_sensor_target, t_sensor, q, tol = _pose(sol, tol)
    rng = float(np.linalg.norm(t_sensor))
    if abs(rng - range_estimate) > il.range_gate * range_estimate:
        return None  # seed 002: target vectors outside 25% of the estimate are rejected
    roll_limit = target.max_roll_rad
    if roll_limit is not None and abs(euler_pyr_from_matrix(R_sensor_target)[2]) > roll_limit:
        return None  # outside the target's roll envelope its pattern is not unique
    missing = None
    if track is not None and not present.all():
        # where to look for the missing reflector: where this pose says it is
        (miss,) = np.flatnonzero(~present)
        az, el = predict_azel(
            R_sensor_target, t_sensor, target.apparent_points(R_sensor_target, t_sensor)[miss]
        )
        x, y = azel_to_xy(az, el, il.imager)
        missing = (int(miss), float(x), float(y), (float(az), float(el)))
    return TargetSolution(R_sensor_target, t_sensor, q, tol, int(present.sum()), missing)


def predicted_boxes(track, il, roles, half_px=3):
    """Where other targets must appear if a track's pose is right.

    The SRT and LRT Target Matrices share the target frame, so one tracked target's pose
    predicts the other's spots.

    Parameters
    ----------
    track : TargetTrack
        The tracked target (its pose ``R``, ``t``).
    il : Iload
        The ILOAD: the targets' Target Matrices and the imager calibration.
    roles : iterable of str
        The targets to predict, ``"srt"`` and/or ``"lrt"``.
    half_px : int
        Half-size of each box, pixels.

    Returns
    -------
    dict of str to (n, 4) int ndarray
        ``{role: boxes}``, a box ``(x_min, y_min, x_max, y_max)`` (inclusive pixel
        indices) around each reflector's predicted pixel, for the targets whose every
        reflector falls inside the frame.
    """
    out = {}
    for role in roles:
        x, y = getattr(il, role).project(track.R, track.t, il.imager)
        if not np.all((x >= 0) & (x <= il.cols - 1) & (y >= 0) & (y <= il.rows - 1)):
            continue
        out[role] = np.column_stack(
            [
                np.floor(x) - half_px,
                np.floor(y) - half_px,
                np.ceil(x) + half_px,
                np.ceil(y) + half_px,
            ]
        ).astype(int)
    return out


def spots_near(spots, boxes, margin_px):
    """Mask of the ``spots`` whose centroid lies inside one of the (n, 4) ``boxes``
    (x0, y0, x1, y1) grown by ``margin_px``."""
    x, y = spots["x_centroid"], spots["y_centroid"]
    b = np.asarray(boxes, float).reshape(-1, 4)
    m = margin_px
    inside = (
        (x[:, None] >= b[:, 0] - m)
        & (x[:, None] <= b[:, 2] + m)
        & (y[:, None] >= b[:, 1] - m)
        & (y[:, None] <= b[:, 3] + m)
    )
    return inside.any(axis=1)
