"""Pattern recognition: which spot is which reflector (seed 002 leaves the method to us).

Design (docs/flight-sensor.md):

1. **Size gate.** Only spots whose pixel count lies inside the OCT's gates for the target.
2. **Geometric consistency.** For every pair of reflectors, the angle between their spots
   must lie between the smallest and largest angle the pair can subtend at a range inside
   the range gate (+/-25% of the estimate) and a tilt inside the target's envelope. All
   reflector-to-spot assignments that satisfy every pair are enumerated at once (a boolean
   tensor over candidate spots), so 20 candidates cost microseconds.
3. **Pose and check.** Each surviving assignment is solved by the flight inverse
   perspective. Four-reflector targets are checked by the Spot Tolerance Angle of the unused
   reflector (SRT: solve 1-2-4, check 3; LRT: 4-1-2, 4-1-3 and 4-2-3, keeping the smallest
   angle); three-reflector targets by the post-toward-the-camera rule.
4. **Physical checks.** Range inside the gate, tilt inside the envelope, tolerance angle
   below ``match_tolerance``, and for the LRT a spot where the SRT must appear.
5. **When in doubt, no target.** If two assignments with different poses both pass, none is
   reported: a wrong identification is worse than none. With a companion (the LRT's SRT),
   only the assignments that find a spot at the most companion reflectors' places compete:
   a triangle built partly from the SRT's own spots explains fewer of them.
"""

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from avgsim.pipeline.attitude import euler_pyr_from_matrix
from avgsim.pipeline.azel import v_sensor_from_azel
from avgsim.pipeline.pose import PoseStatus, inverse_perspective, predict_azel

__all__ = ["Recognition", "companions_seen", "pair_separation_bounds", "recognise"]


@dataclass(frozen=True)
class Recognition:
    """Outcome of recognising one target among the spots of a cycle.

    Parameters
    ----------
    found : bool
        Whether the target was identified.
    reason : str
        Why not found ("" when found): "no candidates", "no consistent pattern",
        "ambiguous", ...
    spot_index : (n,) int ndarray
        Spot index of each of the target's n reflectors (-1 when not found).
    R_sensor_target : (3, 3) ndarray or None
        Target-to-sensor rotation (docs/conventions.md); None when not found.
    t_sensor : (3,) ndarray or None
        Sensor-frame vector to the target origin, metres; None when not found.
    tolerance_angle : float
        Spot Tolerance Angle of the check reflector, radians (NaN for three-reflector
        targets).
    triple : tuple of int
        Reflectors the pose was solved with.
    """

    found: bool
    reason: str
    spot_index: np.ndarray
    R_sensor_target: np.ndarray | None = None
    t_sensor: np.ndarray | None = None
    tolerance_angle: float = float("nan")
    triple: tuple = ()

    @property
    def range(self):
        """Range to the target origin, ``|t_sensor|``, metres (float); NaN when not found."""
        return float(np.linalg.norm(self.t_sensor)) if self.found else float("nan")


def _not_found(n, reason):
    return Recognition(False, reason, np.full(n, -1))


def pair_separation_bounds(p_target, range_lo, range_hi, max_tilt, *, slack=0.1):
    """Smallest and largest angle (radians) each reflector pair can subtend.

    The pair's separation vector v, seen from a sensor within ``max_tilt`` of the target's
    +X axis (the line of sight at zero attitude), projects to between
    ``|v| min sin(angle(v, l))`` and ``|v|`` perpendicular to the line of sight l; divided
    by the range limits and widened by ``slack`` for perspective.

    Parameters
    ----------
    p_target : (n, 3) array_like
        Reflector positions in the target frame, metres.
    range_lo, range_hi : float
        Smallest and largest range to the target, metres.
    max_tilt : float
        Tilt envelope, radians.
    slack : float
        Relative widening of both bounds (``lo`` times ``1 - slack``, ``hi`` times
        ``1 + slack``).

    Returns
    -------
    lo, hi : (n, n) ndarray
        Bounds on the angle between the spots of reflectors i and j, radians, symmetric.
    """
    p = np.asarray(p_target, np.float64)
    v = p[:, None, :] - p[None, :, :]
    norm = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore"):
        alpha = np.arccos(np.clip(np.abs(v[..., 0]) / np.where(norm > 0, norm, 1), 0, 1))
    a_lo = np.maximum(alpha - max_tilt, 0.0)
    a_hi = np.minimum(alpha + max_tilt, np.pi / 2)
    proj_min = norm * np.minimum(np.sin(a_lo), np.sin(a_hi))
    lo = proj_min / range_hi * (1.0 - slack)
    hi = norm / range_lo * (1.0 + slack)
    return lo, hi


def companions_seen(R_sensor_target, t_sensor, companion, u_spots, radius, own=()):
    """How many companion reflectors have a spot at the place a pose images them.

    Parameters
    ----------
    R_sensor_target : (3, 3) array_like
        The pose's rotation (docs/conventions.md).
    t_sensor : (3,) array_like
        The pose's translation, metres.
    companion : (k, 3) array_like
        The companion's reflectors in the target frame, metres.
    u_spots : (m, 3) array_like
        Unit sensor-frame directions of the cycle's spots.
    radius : float
        How far from a companion reflector's place its spot may lie, radians.
    own : sequence of int
        Spots that do not count (the target's own).

    Returns
    -------
    int
        Companion reflectors with a spot within ``radius`` of their place, 0 to k.
    """
    u = np.asarray(u_spots, np.float64).reshape(-1, 3)
    if u.shape[0] == 0:
        return 0
    pa, pe = predict_azel(R_sensor_target, t_sensor, np.asarray(companion, np.float64))
    ang = np.arccos(np.clip(u @ v_sensor_from_azel(pa, pe).T, -1, 1))
    ang[np.asarray(own, int)] = np.inf
    return int(np.sum(np.any(ang <= radius, axis=0)))


def _tilt(R_sensor_target, t_sensor):
    """Angle between the target's -X face normal and the direction back to the sensor."""
    face = -R_sensor_target[..., :, 0]
    back = -t_sensor / np.linalg.norm(t_sensor, axis=-1, keepdims=True)
    return np.arccos(np.clip(np.sum(face * back, axis=-1), -1.0, 1.0))


def _assignments(u, n_reflectors, lo, hi):
    """All injective reflector -> spot maps whose pairwise angles fit [lo, hi], (k, n)."""
    sep = 2.0 * np.arcsin(np.clip(0.5 * np.linalg.norm(u[:, None] - u[None], axis=-1), 0, 1))
    m = len(u)
    ok = {}
    for i, j in combinations(range(n_reflectors), 2):
        ok[i, j] = (sep >= lo[i, j]) & (sep <= hi[i, j]) & ~np.eye(m, dtype=bool)
    if n_reflectors == 3:
        T = ok[0, 1][:, :, None] & ok[0, 2][:, None, :] & ok[1, 2][None, :, :]
    else:
        T = (
            ok[0, 1][:, :, None, None]
            & ok[0, 2][:, None, :, None]
            & ok[0, 3][:, None, None, :]
            & ok[1, 2][None, :, :, None]
            & ok[1, 3][None, :, None, :]
            & ok[2, 3][None, None, :, :]
        )
    return np.argwhere(T)


def recognise(
    target,
    az_el,
    sizes,
    *,
    range_estimate,
    size_gate=(1, np.inf),
    max_tilt=0.6981317007977318,  # 40 deg
    range_gate=0.25,
    match_tolerance=2e-4,
    triples=None,
    max_roll=None,
    companion=None,
    companion_radius=None,
    candidates=None,
    companion_min=1,
):
    """Identify a target's reflectors among candidate spots and solve its pose.

    Parameters
    ----------
    target : Target
        Three or four reflectors.
    az_el : (m, 2) array_like
        Spot azimuth and elevation, radians, sensor frame (from the centroids through
        eqs 3-5).
    sizes : (m,) array_like
        Spot pixel counts.
    range_estimate : float
        Range estimate, metres.
    size_gate : (int, int)
        Accepted spot sizes for this target (the OCT's min/max), inclusive.
    max_tilt : float
        Tilt envelope, radians.
    range_gate : float
        Accepted relative range error (seed 002: 0.25).
    match_tolerance : float
        Largest accepted Spot Tolerance Angle, radians.
    triples : sequence of 3-tuples of int, optional
        Four-reflector targets: the reflector triples to solve with, each checked by the
        remaining reflector; the smallest tolerance angle wins. Default: the target's own
        (``Target.triples``: every triple with the pole, seed 002's LRT rule 412, 413, 423;
        the OE-like SRT's ``[(0, 1, 3)]``, solve 1, 2, 4, check 3).
    max_roll : float, optional
        Largest accepted |roll| (PYR), radians. Default: the target's roll envelope
        (``Target.max_roll_rad``; None when unrestricted). A three-reflector target
        symmetric about its post (DART) looks the same rolled by 180 degrees: only a roll
        envelope tells the two apart.
    companion : (k, 3) array_like, optional
        Target-frame positions of reflectors that must also appear near their predicted
        place (the SRT for the LRT: seed 002's extra SRT spot). At least one spot, of any
        size, must lie within ``companion_radius`` radians of one of them.
    companion_radius : float, optional
        Radians; default ``5 * match_tolerance``.
    companion_min : int
        How many companion reflectors must have a spot at their place (default one).
    candidates : (m,) bool array_like, optional
        Spots that may be the target's reflectors (default: all). The others still count
        as companions: Track's pickup of the LRT near where the tracked SRT predicts it
        passes only the spots there, while the SRT's own spots are its companion.

    Returns
    -------
    Recognition
        The reflectors' spot indices (into ``az_el``) and the pose, or why not found.
    """
    n = target.n_reflectors
    triples = target.triples if triples is None else triples
    max_roll = target.max_roll_rad if max_roll is None else max_roll
    az_el = np.asarray(az_el, np.float64).reshape(-1, 2)
    sizes = np.asarray(sizes).reshape(-1)
    allowed = (sizes >= size_gate[0]) & (sizes <= size_gate[1])
    if candidates is not None:
        candidates = np.asarray(candidates, bool).reshape(-1)
        if candidates.shape != sizes.shape:
            raise ValueError(
                f"recognise(): candidates has {candidates.size} entries for {sizes.size} spots"
            )
        allowed &= candidates
    cand = np.flatnonzero(allowed)
    if cand.size < n:
        return _not_found(n, "no candidates")
    u = v_sensor_from_azel(az_el[cand, 0], az_el[cand, 1])
    r_lo = range_estimate * (1.0 - range_gate)
    r_hi = range_estimate * (1.0 + range_gate)
    lo, hi = pair_separation_bounds(target.p_target, r_lo, r_hi, max_tilt)
    assign = _assignments(u, n, lo, hi)
    if len(assign) == 0:
        return _not_found(n, "no consistent pattern")

    p = target.p_target
    ae = az_el[cand][assign]  # (k, n, 2)
    if n == 4:
        best_tol = np.full(len(assign), np.inf)
        best_R = np.full((len(assign), 3, 3), np.nan)
        best_t = np.full((len(assign), 3), np.nan)
        best_triple = np.zeros(len(assign), int)
        for k, tri in enumerate(triples):
            chk = next(i for i in range(n) if i not in tri)
            sol = inverse_perspective(
                ae[:, list(tri)],
                p[list(tri)],
                range_estimate=np.full(len(assign), range_estimate),
                check=(ae[:, chk], p[chk]),
            )
            tol = np.where(sol.status == PoseStatus.OK, sol.tolerance_angle, np.inf)
            better = tol < best_tol
            best_tol = np.where(better, tol, best_tol)
            best_R[better], best_t[better] = sol.R_sensor_target[better], sol.t_sensor[better]
            best_triple[better] = k
        tol = best_tol
        R, t = best_R, best_t
    else:
        triples = [(0, 1, 2)]
        # No check reflector: Newton from the estimate and from both ends of the range
        # gate. Two different poses inside the gates mean another root of eq 16 fits the
        # spots as well (a small target near the sensor, a poor range estimate): refused.
        seeds = range_estimate * np.array([1.0, 1.0 - range_gate, 1.0 + range_gate])
        sol = inverse_perspective(
            ae[:, None], p, range_estimate=np.broadcast_to(seeds, (len(assign), 3))
        )
        Rs, ts = sol.R_sensor_target, sol.t_sensor  # (k, 3, ...)
        with np.errstate(invalid="ignore"):
            ok3 = sol.status == PoseStatus.OK
            ok3 &= np.abs(np.linalg.norm(ts, axis=-1) - range_estimate) <= (
                range_gate * range_estimate
            )
            ok3 &= _tilt(Rs, ts) <= max_tilt
            if max_roll is not None:
                safe = np.where(ok3[..., None, None], Rs, np.eye(3))
                ok3 &= np.abs(euler_pyr_from_matrix(safe)[2]) <= max_roll
        first = np.argmax(ok3, axis=1)
        i = np.arange(len(assign))
        R, t = Rs[i, first], ts[i, first]
        tol = np.where(ok3.any(axis=1), 0.0, np.inf)
        for j in range(3):  # a second, different root inside the gates: ambiguous
            other = ok3[:, j] & ok3.any(axis=1)
            dR = np.linalg.norm(Rs[:, j] - R, axis=(-2, -1))
            dr = np.abs(np.linalg.norm(ts[:, j], axis=-1) - np.linalg.norm(t, axis=-1))
            with np.errstate(invalid="ignore"):
                differ = (dR > np.radians(1.0)) | (dr > 0.01 * np.linalg.norm(t, axis=-1))
            tol = np.where(other & differ, np.inf, tol)
        best_triple = np.zeros(len(assign), int)

    rng = np.linalg.norm(t, axis=-1)
    with np.errstate(invalid="ignore"):
        good = np.isfinite(tol) & (tol <= match_tolerance)
        good &= np.abs(rng - range_estimate) <= range_gate * range_estimate
        good &= _tilt(R, t) <= max_tilt
        if max_roll is not None:
            good &= (
                np.abs(euler_pyr_from_matrix(np.where(good[:, None, None], R, np.eye(3)))[2])
                <= max_roll
            )
    explained = np.zeros(len(assign), int)  # companion reflectors with a spot at their place
    if companion is not None and good.any():
        all_u = v_sensor_from_azel(az_el[:, 0], az_el[:, 1])
        radius = companion_radius if companion_radius is not None else 5 * match_tolerance
        for k in np.flatnonzero(good):
            # the target's own spots do not count
            explained[k] = companions_seen(R[k], t[k], companion, all_u, radius, cand[assign[k]])
            good[k] = explained[k] >= max(int(companion_min), 1)
    if not good.any():
        return _not_found(n, "no pattern passes the checks")
    # The assignments that explain the most companion reflectors compete; the others (a
    # triangle borrowing the companion's own spots) give way.
    good &= explained == explained[good].max()
    order = np.flatnonzero(good)[np.argsort(tol[good], kind="stable")]
    best = order[0]
    # Ambiguity: another passing assignment with a different pose.
    for k in order[1:]:
        dR = np.linalg.norm(R[k] - R[best])  # ~ rotation angle between the two, radians
        bearing = np.arccos(np.clip(np.dot(t[k], t[best]) / (rng[k] * rng[best]), -1, 1))
        dr = abs(rng[k] - rng[best]) / rng[best]
        if dR > np.radians(1.0) or bearing > 10 * match_tolerance or dr > 0.01:
            return _not_found(n, "ambiguous")
    return Recognition(
        found=True,
        reason="",
        spot_index=cand[assign[best]],
        R_sensor_target=R[best],
        t_sensor=t[best],
        tolerance_angle=float(tol[best]) if n == 4 else float("nan"),
        triple=triples[best_triple[best]],
    )
