"""The flight sensor over whole sequences: recovery after a loss, transients in Track,
re-pickup of a target while the other is tracked (docs/flight-sensor.md).

Frames are SpotFrameSource's (drawn spots at a known pose), so every pose the sensor
reports is checked against the truth the test itself set.
"""

import numpy as np
import pytest

from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import matrix_from_euler_pyr, matrix_from_quaternion
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.sim.truth import pose_wrong
from helpers import posed, rotation_angle, spot_iload

IL = spot_iload()
R0 = matrix_from_euler_pyr(0.06, -0.04, 0.5)
EVERY = {(role, k) for role in ("srt", "lrt") for k in range(4)}
LRT = {("lrt", k) for k in range(4)}


def closing(r0, v, y=0.3, z=-0.2, R=R0):
    """A straight approach at v m/s from r0 m (target origin at (r, y, z), sensor frame)."""
    return lambda t: (R, np.array([r0 - v * t, y, z]))


def hiding(r0, v, seed):
    """A sensor commanded to Acquisition at r0 m, closing from there at v m/s on drawn spots
    that hide the reflectors in ``hide["set"]`` (none to begin with): (pose, hide, source,
    sensor)."""
    pose = closing(r0, v)
    hide = {"set": set()}
    src = posed(
        SpotFrameSource(IL, hidden=lambda t: hide["set"], seed=seed, roi_noise_only=True), pose
    )
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=r0))
    return pose, hide, src, s


def fly(sensor, source, seconds, record=None):
    """Step the sensor for a span of simulated time; returns (time, mode, response) rows."""
    out = [] if record is None else record
    end = sensor.time + seconds
    while sensor.time < end - 1e-9 and sensor.request() is not None:
        req = sensor.request()
        for r in sensor.step(*source(req)):
            out.append((req.time, sensor.mode, r))
    return out


def confident_rows(rows, pose):
    """(time, role, range error (relative), attitude error (deg)) of every confident row."""
    out = []
    for t, _, r in rows:
        if not isinstance(r, msg.TrackResponse):
            continue
        R, tt = pose(t)
        for k, role in enumerate(("srt", "lrt")):
            row = r.targets[k]
            if row[0] == 1 and row[1] == 1:
                true = np.linalg.norm(tt)
                angle = np.degrees(rotation_angle(matrix_from_quaternion(row[5:9]), R))
                out.append((t, role, abs(row[2] - true) / true, float(angle)))
    return out


def wrong_rows(rows, pose):
    """The confident rows whose pose is wrong (avgsim.sim.truth.pose_wrong: the one
    definition the approach table, the studies and the campaign count with); there must be
    confident rows to judge, or the check would be vacuous."""
    confident = confident_rows(rows, pose)
    assert confident, "no confident row"
    return [c for c in confident if pose_wrong(c[2], c[3])]


@pytest.mark.slow
def test_acquisition_after_a_loss_starts_from_the_last_confident_range():
    """The LRT is lost at ~27 m while the SRT is tracked down to ~14 m, then both are lost:
    seed 002's Acquisition range is the last range tracked with Pattern Confidence (the
    SRT's ~14 m), not the LRT's older 27 m, and the sensor re-acquires when the targets
    come back."""
    pose, hide, src, s = hiding(30.0, 1.0, seed=11)
    rows = fly(s, src, 3.0)
    assert s.mode == "track" and "srt" in s.tracks  # both tracked below 30 m
    hide["set"] = LRT
    fly(s, src, 13.0, rows)  # to ~14 m on the SRT alone
    assert s.mode == "track" and set(s.tracks) == {"srt"}
    hide["set"] = EVERY
    t_loss = s.time
    fly(s, src, 0.6, rows)
    assert s.mode == "acquisition"
    true_at_loss = np.linalg.norm(pose(t_loss)[1])
    assert abs(s.range_estimate - true_at_loss) < 0.5  # not the LRT's 27 m
    hide["set"] = set()
    fly(s, src, 1.0, rows)
    assert s.mode == "track"
    wrong = wrong_rows(rows, pose)
    assert not wrong


def test_a_target_lost_while_the_other_is_tracked_is_picked_up_again():
    """At ~25 m one LRT reflector is hidden for six 10 Hz cycles while the SRT is tracked:
    the LRT must be tracked again once the reflector is back (within a second), and never
    reported confidently wrong."""
    pose, hide, src, s = hiding(26.0, 0.3, seed=12)
    rows = fly(s, src, 2.0)
    assert set(s.tracks) == {"srt", "lrt"}
    hide["set"] = {("lrt", 2)}
    fly(s, src, 0.6, rows)
    hide["set"] = set()
    back = s.time
    fly(s, src, 2.0, rows)
    lrt_times = [t for t, _, r in rows if isinstance(r, msg.TrackResponse) and r.targets[1, 0]]
    assert any(back <= t <= back + 1.0 for t in lrt_times)
    assert set(s.tracks) == {"srt", "lrt"}
    wrong = wrong_rows(rows, pose)
    assert not wrong


def glint_near(src, role, k, offset_px, times):
    """extras() drawing one foreground-only glint ``offset_px`` from reflector k of
    ``role``, at the times ``times(t)`` says."""

    def extras(t, rng):
        if not times(t):
            return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, bool)
        x, y = src.reflector_pixels(t)[role][k] + np.asarray(offset_px)
        return np.array([x]), np.array([y]), np.array([1500.0]), np.array([True])

    return extras


@pytest.mark.slow
def test_glints_inside_the_rois_do_not_drop_track():
    """Glints of a reflector's brightness 4-12 px from LRT and SRT reflectors (inside their
    ROIs), for one cycle or for seconds: Track is kept at every cycle and no pose
    reported is wrong."""
    for seed, (role, k, off, span) in enumerate(
        [
            ("lrt", 0, (6.0, 3.0), (1.0, 1.1)),  # one 10 Hz cycle
            ("lrt", 3, (-4.0, 8.0), (1.0, 4.0)),  # three seconds
            ("srt", 1, (0.0, -12.0), (1.0, 4.0)),
        ]
    ):
        pose = closing(22.0, 0.2)
        src = posed(SpotFrameSource(IL, seed=20 + seed, roi_noise_only=True), pose)
        src.extras = glint_near(src, role, k, off, lambda t, a=span: a[0] <= t < a[1])
        s = Sensor(IL)
        s.command(msg.AcquisitionCommand(range_estimate=22.0))
        rows = fly(s, src, 5.0)
        reports = [r for t, _, r in rows if isinstance(r, msg.TrackResponse) and t > 0.8]
        assert reports and all(r.targets[0, 0] == 1 and r.targets[1, 0] == 1 for r in reports)
        wrong = wrong_rows(rows, pose)
        assert not wrong, (role, k, wrong)


@pytest.mark.slow
def test_one_reflector_missing_keeps_track_from_three():
    """Each reflector of each target in turn hidden for 0.6 s (six 10 Hz cycles) at 20-60 m:
    the target stays tracked from the other three, the response says so (3 spots, no
    tolerance angle, no Pattern Confidence while the check is lost), and confidence
    returns once the reflector is back."""
    cases = [("lrt", k, 45.0) for k in range(4)] + [("srt", k, 14.0) for k in range(4)]
    for seed, (role, k, r0) in enumerate(cases):
        pose, hide, src, s = hiding(r0, 0.5, seed=40 + seed)
        rows = fly(s, src, 2.0)
        assert role in s.tracks
        hide["set"] = {(role, k)}
        t_hidden = s.time
        fly(s, src, 0.6, rows)
        hide["set"] = set()
        t_back = s.time
        fly(s, src, 2.0, rows)
        during = [
            r.target(role)
            for t, _, r in rows
            if isinstance(r, msg.TrackResponse) and t_hidden + 0.25 <= t <= t_back
        ]
        assert during and all(v.found for v in during), (role, k)
        # the wire row says the same as the accessor: 3 spots, no tolerance angle
        assert all(v.check_lost(4) and np.isnan(v.tolerance_angle) for v in during)
        assert not any(v.confidence for v in during)
        last = [r.target(role) for t, _, r in rows if isinstance(r, msg.TrackResponse)][-1]
        assert last.found and last.confidence and last.n_spots == 4, (role, k)
        assert not last.check_lost(4) and last.tolerance_angle >= 0
        wrong = wrong_rows(rows, pose)
        assert not wrong, (role, k, wrong)


@pytest.mark.slow
def test_the_host_re_sends_acquisition_when_the_sensor_cannot_recover():
    """Both targets hidden for 4 s while closing at 3.3 m/s: the sensor's last confident
    range (~53 m) is then >25% above the truth (~40 m) and seed 002's sensor alone stays in
    Acquisition for good. The host model re-sends its navigation range after 10 cycles in
    Acquisition, and the sensor tracks again within the next few cycles."""
    from avgsim.calibration import run_approach
    from avgsim.sim import HostModel, approach

    tr = approach(60.0, 20.0, 12.0, seed=3)

    def hidden(t):
        return EVERY if tr.start + 2.0 <= t < tr.start + 6.0 else set()

    def fly_with(host):
        src = posed(SpotFrameSource(IL, hidden=hidden, seed=7, roi_noise_only=True), tr)
        return run_approach(tr, src, Sensor(IL), host=host)

    back = tr.start + 6.0
    alone = fly_with(HostModel(0))
    after = alone.column("time_s") > back
    assert not np.isfinite(alone.column("range_est_m")[after]).any()  # never again
    assert np.isnan(alone.column("host_range_command_m")).all()

    helped = fly_with(HostModel(10, range_error=0.05, seed=1))
    t = helped.column("time_s")
    commands = t[np.isfinite(helped.column("host_range_command_m"))]
    assert commands.size >= 1
    tracked = t[(t > back) & np.isfinite(helped.column("range_est_m"))]
    assert tracked.size and tracked[0] < back + 10 * 0.2 + 1.0
    assert helped.column("wrong_pose").sum() == 0
    # the host commands every 10 Acquisition cycles, not more often
    assert np.all(np.diff(commands) >= 10 * 0.2 - 1e-9)


def test_a_tracked_box_beyond_the_frame_asks_for_no_roi():
    """A tracked reflector whose box lies beyond the frame (leaving the field as the range
    closes: the LRT's reflectors below ~9 m on the docking example's approach) images
    nothing: Track asks for no ROI there. Before, the box clipped to the frame became an
    ROI with y_min > y_max, which line_segments refused, and the flight software stopped."""
    from types import SimpleNamespace

    s = Sensor(IL)
    inside = np.array([[500, 500, 506, 506]])
    s._tracks = {  # white box: two tracks, one of them partly beyond the bottom and left
        "srt": SimpleNamespace(boxes=inside),
        "lrt": SimpleNamespace(boxes=np.array([[380, 1044, 390, 1050], [-40, 10, -30, 16]])),
    }
    s._pickup = dict
    rois = s._track_rois()
    m = IL.roi_margin_px
    assert rois == [(500 - m, 500 - m, 506 + m, 506 + m)]
