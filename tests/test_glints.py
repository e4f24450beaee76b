"""Glints merged with reflector spots must not make a confident wrong pose (docs/flight-sensor.md,
"Track"): an LRT tracked alone beyond 30 m has no SRT to cross-check it, so its own spots
must catch a glint that lands on them.

The mechanism the fault campaign found: two glints merge with two of the four LRT spots in one
frame. Each merged spot grows (its total by 1.7-3x); the old rule dropped a grown spot only
when it was the one outlier among siblings that agreed ("more: no judgement"), took the
merged spots as the new photometric baselines, and averaged the pair with the shifted
centroids into a confident pose 8-16 deg off. The frames here are drawn by the test (the
reflectors where the truth puts them, the glints beside two of them in one exposure)."""

import math

import numpy as np
import pytest

from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import matrix_from_euler_pyr, rotation_angle
from avgsim.pipeline.iload import spot_iload
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource, gaussian_spots
from avgsim.pipeline.track import TargetTrack, drop_merged
from avgsim.sim.truth import pose_wrong
from helpers import TOL, posed

IL = spot_iload("oe")
R0 = matrix_from_euler_pyr(0.05, -0.04, 0.4)
T0 = np.array([110.0, 0.8, -0.6])  # the LRT alone (above 30 m only the LRT is searched)


def spots_of(xy, totals, sigma=1.2, shape=(64, 64)):
    """The SPOT_DTYPE spots of Gaussian blobs at ``xy`` (drawn and found by the pipeline)."""
    from avgsim.pipeline import group_spots, line_segments

    signal = gaussian_spots(shape, xy[:, 0], xy[:, 1], sigma=sigma, total=totals)
    fg = np.clip(np.rint(signal) + 3, 0, 255).astype(np.uint8)
    bg = np.full(shape, 3, np.uint8)
    return group_spots(line_segments(fg, bg, 6))


def test_two_merged_spots_of_four_are_both_dropped():
    """Four reflectors, two of them merged with a glint in this cycle: both are dropped,
    whichever order the spots come in (the old rule kept both: 'more than one outlier, no
    judgement')."""
    xy = np.array([[12.0, 12.0], [40.0, 14.0], [16.0, 44.0], [44.0, 46.0]])
    base = spots_of(xy, np.full(4, 1500.0))
    order = np.argsort(base["x_centroid"] + 100 * np.round(base["y_centroid"] / 20))
    track = TargetTrack.from_spots(base[order], np.zeros((4, 2)), np.eye(3), np.ones(3))
    glint = xy[[1, 3]] + [2.5, 0.0]  # beside reflectors 1 and 3: one spot each with them
    merged = spots_of(np.vstack([xy, glint]), np.array([1500.0] * 4 + [1200.0, 2500.0]))
    assert merged.size == 4  # the glints merged, no spot of their own
    from avgsim.pipeline.track import associate

    for perm in (np.arange(4), np.array([3, 1, 0, 2])):
        spots = merged[perm]
        assigned = associate(track, spots, IL.roi_margin_px)
        assert (assigned >= 0).all()
        out = drop_merged(track, spots, assigned)
        grown = spots["sum_i"][assigned] > 1.4 * 1500
        assert grown.sum() == 2
        np.testing.assert_array_equal(out < 0, grown)  # exactly the merged ones dropped


def test_one_merged_spot_is_still_dropped_alone():
    xy = np.array([[12.0, 12.0], [40.0, 14.0], [16.0, 44.0], [44.0, 46.0]])
    base = spots_of(xy, np.full(4, 1500.0))
    track = TargetTrack.from_spots(base, np.zeros((4, 2)), np.eye(3), np.ones(3))
    ref = np.column_stack([base["x_centroid"], base["y_centroid"]])
    merged = spots_of(np.vstack([ref, ref[2] + [2.5, 0.0]]), np.array([1500.0] * 4 + [2000.0]))
    from avgsim.pipeline.track import associate

    assigned = associate(track, merged, IL.roi_margin_px)
    out = drop_merged(track, merged, assigned)
    assert (out < 0).sum() == 1 and out[2] < 0


def test_small_spots_whose_pixel_count_swings_with_phase_are_not_merges():
    """Spots of a few pixels light 4 or 8 pixels as their sub-pixel phase changes (the
    demo's LRT at 75 m: 4 -> 8, 5 -> 8 from one cycle to the next, its total steady): not a
    merge. Their total still tells one: a glint adding 60% of a spot's light is dropped."""
    # on a pixel corner, two edges, a pixel centre: 4, 6, 6 and 9 pixels
    xy = np.array([[12.5, 12.5], [40.0, 14.5], [16.5, 44.0], [44.0, 46.0]])
    base = spots_of(xy, np.full(4, 200.0), sigma=0.6)
    order = [int(np.argmin(np.hypot(*(np.stack([base["x_centroid"], base["y_centroid"]], -1)
                                      - p).T))) for p in xy]  # fmt: skip
    track = TargetTrack.from_spots(base[order], np.zeros((4, 2)), np.eye(3), np.ones(3))
    np.testing.assert_array_equal(track.sizes, [4, 6, 6, 9])
    from avgsim.pipeline.track import associate

    # the target moves half a pixel: 9, 6, 6 and 4 pixels, the same totals
    moved = spots_of(xy + 0.5, np.full(4, 200.0), sigma=0.6)
    assert moved["n_pixels"][0] >= 2 * track.sizes[0]  # the swing the old rule dropped
    assigned = associate(track, moved, IL.roi_margin_px)
    np.testing.assert_array_equal(drop_merged(track, moved, assigned), assigned)
    brighter = spots_of(xy, np.array([200.0, 200.0, 320.0, 200.0]), sigma=0.6)
    assigned = associate(track, brighter, IL.roi_margin_px)
    out = drop_merged(track, brighter, assigned)
    assert (out < 0).sum() == 1 and out[2] < 0


def test_a_reflector_missing_from_one_exposure_is_carried_by_its_siblings_motion(rng):
    """``pair_average`` of a pair whose second exposure lost a reflector: the siblings'
    motion between the exposures (a similarity) carries the lost one, so the mean is the
    full pair's (exactly, for a motion that is a similarity), not half a cycle's motion
    off as the one exposure's value was."""
    from avgsim.pipeline.track import pair_average

    a = rng.normal(0.0, 0.01, (4, 2))
    m, c = 1.02 * np.exp(0.01j), 3e-4 - 2e-4j  # closing (scale), roll, a shift
    zb = m * (a[:, 0] + 1j * a[:, 1]) + c
    b = np.column_stack([zb.real, zb.imag])
    full = pair_average((a, b))
    for lost in range(4):
        for first in (True, False):
            x, y = a.copy(), b.copy()
            (x if first else y)[lost] = np.nan
            np.testing.assert_allclose(pair_average((x, y)), full, atol=1e-15)
    # two lost in one exposure: the two in both still carry them
    y = b.copy()
    y[[0, 2]] = np.nan
    np.testing.assert_allclose(pair_average((a, y)), full, atol=1e-15)
    # with one reflector in both there is no motion to fit: the other exposure's value
    y[[1]] = np.nan
    out = pair_average((a, y))
    np.testing.assert_array_equal(out[[0, 1, 2]], a[[0, 1, 2]])


def test_glints_merged_with_two_lrt_spots_make_no_confident_wrong_pose():
    """The LRT tracked alone at 110 m, confident; then, in one foreground exposure of every
    few, glints land 2.5 px beside two of its reflectors (merging with them). No confident
    pose may be wrong (``sim.truth.pose_wrong``), and the sensor keeps tracking."""
    src0 = SpotFrameSource(IL)
    px = src0.reflector_pixels(R0, T0)["lrt"]
    glint_at = {0.7, 0.8, 1.5, 2.3, 2.4}  # exposures (s) with glints: some pairs hit twice
    pick = [(1, 3), (0, 2), (2, 3), (1, 2), (0, 3)]

    def extras(t, rng):
        k = round(t * 10)
        if not any(abs(t - g) < 1e-6 for g in glint_at):
            return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, bool)
        i, j = pick[k % len(pick)]
        c = px[[i, j]] + [[2.5, 0.0], [0.0, 2.5]]
        return c[:, 0], c[:, 1], np.array([1200.0, 2600.0]), np.ones(2, bool)

    src = posed(SpotFrameSource(IL, extras=extras, seed=3), lambda time: (R0, T0))
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=float(np.linalg.norm(T0))))
    confident = wrong = 0
    for _ in range(30):  # 3 s at 10 Hz once in Track
        for r in s.step(*src(s.request())):
            if isinstance(r, msg.TrackResponse) and r.lrt.found and r.lrt.confidence:
                confident += 1
                rel = abs(r.lrt.range - np.linalg.norm(T0)) / np.linalg.norm(T0)
                att = math.degrees(float(rotation_angle(r.lrt.R_sensor_target, R0)))
                wrong += pose_wrong(rel, att)
    assert wrong == 0
    # tracked throughout, confident again between the glints (five good cycles after each)
    assert confident >= 2
    assert s.mode == "track"


def test_the_campaign_states_what_zero_wrong_poses_prove():
    """The 95% upper bound per frame: none in n frames is 1 - 0.05^(1/n) (~3/n, the rule of
    three); k of n is the rate at which k or fewer have probability 5% (binomial CDF)."""
    from scipy.stats import binom

    from avgsim.calibration.campaign import wrong_rate_bound

    for n in (100, 9_000, 100_000):
        assert wrong_rate_bound(0, n) == pytest.approx(
            1 - 0.05 ** (1 / n), rel=TOL["roundoff_amplified"]
        )
        assert wrong_rate_bound(0, n) == pytest.approx(math.log(20) / n, rel=2 / n)  # ~3/n
    for k, n in ((1, 8_977), (3, 14_775), (10, 1_000)):
        p = wrong_rate_bound(k, n)
        assert binom.cdf(k, n, p) == pytest.approx(0.05, rel=TOL["clopper_pearson_rel"])
    assert math.isnan(wrong_rate_bound(0, 0))


DART = spot_iload("dart")


def _dart_lrt_rows(hidden, seconds, t_sensor, R=None):
    """Fly a still DART target at ``t_sensor`` (the LRT alone: above 30 m) with the
    reflectors ``hidden(time)`` hides: the LRT's Track rows as (time, found, confident)."""
    R = np.eye(3) if R is None else R
    src = posed(SpotFrameSource(DART, hidden=hidden, seed=5), lambda time: (R, t_sensor))
    s = Sensor(DART)
    s.command(msg.AcquisitionCommand(range_estimate=float(np.linalg.norm(t_sensor))))
    rows = []
    for _ in range(round(seconds * 10)):
        for r in s.step(*src(s.request())):
            if isinstance(r, msg.TrackResponse):
                rows.append((r.time, r.lrt.found, r.lrt.found and r.lrt.confidence))
    return rows


def _campaign_approach(case, campaign_seed, kind):
    """Approach ``case`` of ``avgsim campaign --approaches 1150 --seed campaign_seed``, flown
    and scored as the campaign does (``campaign_task``): (target rows found, confident wrong
    rows). ``kind`` is its (fault, target set), checked so that the draw still is the one
    that showed the mechanism."""
    from avgsim.calibration import campaign as c

    seed = c.campaign_sweep(1150, seed=campaign_seed).task_seed(case, {"case": case})
    draw = c.draw_approach(case, seed=seed)
    assert (draw.fault, c.TARGET_SETS[draw.target_set]) == kind
    out = c.campaign_task(case, seed=seed)
    return out["found_rows"], out["confident_wrong"]


@pytest.mark.parametrize("t_sensor", [[45.0, 0.5, -0.3], [70.0, -1.0, 0.8]])
def test_a_dart_lrt_is_confident_only_while_its_companion_is_where_its_pose_puts_it(t_sensor):
    """The DART LRT has no check reflector: the SRT's spots where the LRT's pose puts them
    (the companion) are its only verification. Hidden after 3 s, the LRT is still tracked
    but not confident; shown again, it is confident again."""
    t_sensor = np.array(t_sensor)

    def hidden(time):
        return {("srt", i) for i in range(3)} if 3.0 <= time < 5.0 else set()

    rows = _dart_lrt_rows(hidden, 7.0, t_sensor)
    t0 = rows[0][0]
    before = [c for t, f, c in rows if t - t0 < 3.0]
    during = [(f, c) for t, f, c in rows if 3.2 <= t - t0 < 5.0]
    after = [c for t, f, c in rows if t - t0 >= 6.0]
    assert any(before) and all(after)
    assert during and all(f for f, _ in during) and not any(c for _, c in during)


def test_a_glint_passing_for_the_companion_of_a_misidentified_dart_lrt_is_not_trusted():
    """The mechanism a campaign on seed 0 found (approach 1054: glints, DART, 57 -> 48 m,
    attitude 14 deg off the axis): the SRT's three spots merge with the LRT's top reflector,
    the pattern recognition takes the merged spot for that reflector, and a glint passes for
    the companion. The pose is 14 deg off; the old Track kept the pair's clean spots of its
    merged cycles and declared it confident (7 confident rows, all wrong). The frames are
    the campaign's own draw of that approach."""
    found, wrong = _campaign_approach(1054, 0, ("glints", "dart"))
    assert found >= 1  # the misidentified LRT is still tracked: the mechanism is exercised
    assert wrong == 0


@pytest.mark.parametrize("t_sensor", [[12.0, 0.2, -0.1], [20.0, 0.3, -0.2]])
def test_a_dart_srt_tracked_without_its_lrt_in_view_is_not_confident(t_sensor):
    """The DART SRT has no check reflector either. Between 8 and 30 m, where the range rules
    want the LRT searched and it is imaged inside the frame, the SRT's cycles count toward
    Pattern Confidence only with an LRT spot where the SRT's pose puts an LRT reflector (or
    the LRT tracked beside it, its pose agreeing). The LRT hidden from the start: the SRT is
    tracked, never confident; shown, the pair is confident."""
    t_sensor = np.array(t_sensor)
    lrt_hidden = {("lrt", i) for i in range(3)}
    for hidden, expect in ((lambda time: lrt_hidden, False), (lambda time: set(), True)):
        src = posed(
            SpotFrameSource(DART, hidden=hidden, seed=7), lambda time: (np.eye(3), t_sensor)
        )
        s = Sensor(DART)
        s.command(msg.AcquisitionCommand(range_estimate=float(np.linalg.norm(t_sensor))))
        found = confident = 0
        for _ in range(40):
            for r in s.step(*src(s.request())):
                if isinstance(r, msg.TrackResponse) and r.srt.found:
                    found += 1
                    confident += bool(r.srt.confidence)
        assert found >= 10
        assert (confident > 0) == expect, (hidden, found, confident)


def test_a_dart_srt_on_another_root_inside_the_range_gate_is_not_trusted():
    """The mechanism a campaign on seed 13 found (approach 979: range_error, DART, 26 ->
    19 m, the first range estimate about 20% short): the SRT's three spots fit a second
    root 36% short and 25-30 deg off, inside the 25% range gate, and without an LRT to
    cross-check it the sensor reported it confident (15 rows, all wrong). The frames are the
    campaign's own draw of that approach."""
    found, wrong = _campaign_approach(979, 13, ("range_error", "dart"))
    assert found >= 1  # the other root is still tracked: the mechanism is exercised
    assert wrong == 0
