"""The flight sensor on synthetic frames: modes, transitions, hand-over, faults, ILOAD upload.

Frames come from SpotFrameSource: the targets projected at a known pose and drawn as
pixel-integrated Gaussian spots plus noise (not the renderer), so every reported pose can be
checked against the truth. A property test sends the sensor, in every mode, arbitrary JSON,
mutated commands and mangled packets: it answers each (an ErrorResponse that changes nothing,
or an AckResponse), judged by the message rules of tests/helpers.py.
"""

import json
import zlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import matrix_from_euler_pyr
from avgsim.pipeline.sensor import MODES, Sensor, SensorError, merge_rois
from avgsim.pipeline.synthetic import SpotFrameSource
from helpers import (
    COMMAND_CLASSES,
    PROPERTY,
    TOL,
    drawn_spot_centroid_error,
    is_message,
    json_objects,
    json_values,
    mangled_packets,
    matrix_from_eq21,
    pose_bound,
    posed,
    rotation_angle,
    sensor_state,
    spot_iload,
)

IL = spot_iload()  # drawn spots: the OCT that suits them
R0 = matrix_from_euler_pyr(0.08, -0.05, 0.3)


def fixed(r, y=0.3, z=-0.2, R=R0):
    """A constant pose (target origin at (r, y, z) in the sensor frame)."""
    return lambda t: (R, np.array([r, y, z]))


def run(sensor, source, seconds):
    """Step the sensor for a span of simulated time; returns (time, mode, response) rows."""
    out = []
    end = sensor.time + seconds
    while sensor.time < end - 1e-9 and sensor.request() is not None:
        req = sensor.request()
        fg, bg = source(req)
        for r in sensor.step(fg, bg):
            out.append((req.time, sensor.mode, r))
    return out


def tracks(rows):
    return [(t, r) for t, _, r in rows if isinstance(r, msg.TrackResponse)]


def test_acquisition_at_50_m_then_track_with_true_pose():
    pose = fixed(50.0)
    s = Sensor(IL)
    assert s.command(msg.AcquisitionCommand(range_estimate=45.0)).mode == "acquisition"
    rows = run(s, posed(SpotFrameSource(IL, seed=1), pose), 2.0)
    acq = [r for _, _, r in rows if isinstance(r, msg.AcquisitionResponse)]
    assert len(acq) == 1 and acq[0].lrt_found and not acq[0].srt_found
    assert acq[0].srt_status == "not searched"  # above 30 m only the LRT is searched
    assert s.mode == "track"
    tr = tracks(rows)
    assert len(tr) == 9  # 5 Hz output over the 1.8 s of Track
    # Each pose within 5 sigma (helpers.TOL) of the Cramer-Rao bound for the drawn spots'
    # centroid error (delta method: noise averaged over the pair, threshold bias not)
    noise_px, bias_px = drawn_spot_centroid_error(IL.settings(50.0).threshold_dn)
    sigma = np.hypot(noise_px / np.sqrt(2.0), bias_px) / IL.imager.fl
    R_true, t_true = pose(0)
    sigma_range, sigma_rotation = pose_bound(IL.lrt, R_true, t_true, sigma)
    for _, r in tr:
        lrt = r.targets[1]
        assert lrt[0] == 1
        assert abs(lrt[2] - np.linalg.norm(t_true)) <= TOL["crlb_k"] * sigma_range
        # by the rotation angle, from the quaternion by scipy (its sign cannot matter)
        angle = rotation_angle(matrix_from_eq21(lrt[5:9]), R_true)
        assert angle <= TOL["crlb_k"] * sigma_rotation, (angle, sigma_rotation)
    # Pattern Confidence after 5 consecutive good 10 Hz cycles, not before.
    conf = [r.targets[1, 1] for _, r in tr]
    assert conf[0] == 0 and conf[-1] == 1
    # Track images at 10 Hz inside ROIs, Acquisition at 5 Hz on the full frame.
    times = [t for t, _, _ in rows]
    assert np.isclose(np.diff(times[1:]).min(), 0.2)  # responses at 5 Hz


def test_track_requests_rois_at_10_hz():
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=50.0))
    src = posed(SpotFrameSource(IL, seed=2), fixed(50.0))
    req = s.request()
    assert req.rois is None
    s.step(*src(req))
    t0 = s.time
    req = s.request()
    assert s.mode == "track" and req.rois is not None and 1 <= len(req.rois) <= 4
    s.step(*src(req))
    assert np.isclose(s.time - t0, 0.1)
    px = src.reflector_pixels(req.time)["lrt"]
    for x, y in px:
        assert any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in req.rois)


def test_loss_of_target_returns_to_acquisition_within_one_cycle():
    pose = fixed(50.0)
    gone = {"t": np.inf}
    everything = {(role, k) for role in ("srt", "lrt") for k in range(4)}

    def hidden(t):
        return everything if t >= gone["t"] else set()

    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=50.0))
    src = posed(SpotFrameSource(IL, hidden=hidden, seed=3), pose)
    run(s, src, 1.5)
    assert s.mode == "track"
    gone["t"] = s.time
    rows = run(s, src, 0.4)
    modes = [m for _, m, _ in rows]
    assert "acquisition" in modes
    lost = [r for _, _, r in rows if isinstance(r, msg.TrackResponse)][-1]
    assert lost.targets[1, 0] == 0 and lost.targets[0, 0] == 0
    # Re-acquisition starts from the last range tracked with Pattern Confidence.
    assert abs(s.range_estimate - 50.0) < 1.0


@pytest.mark.parametrize("factor", [0.7, 1.3])
def test_range_estimate_30_percent_off_does_not_acquire(factor):
    """The gate is seed 002's: target vectors more than 25% from the estimate are rejected.
    Here the true range (50 m) is 30% below or above the estimate."""
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=50.0 / factor))
    rows = run(s, posed(SpotFrameSource(IL, seed=4), fixed(50.0)), 1.0)
    acq = [r for _, _, r in rows if isinstance(r, msg.AcquisitionResponse)]
    assert len(acq) == 5 and not any(a.lrt_found or a.srt_found for a in acq)
    assert s.mode == "acquisition"


def glints(n, *, hot=0):
    """Sun glints (fg-only blobs) and hot pixels (single bright fg-only pixels)."""

    def extras(t, rng):
        x = rng.uniform(0, 1023, n + hot)
        y = rng.uniform(0, 1023, n + hot)
        total = np.concatenate([rng.uniform(500, 5000, n), np.full(hot, 200.0)])
        return x, y, total, np.ones(n + hot, bool)

    return extras


def test_glints_and_hot_pixels_alone_never_make_a_target():
    hide_all = lambda t: {(r, k) for r in ("srt", "lrt") for k in range(4)}  # noqa: E731
    for seed in range(5):
        s = Sensor(IL)
        s.command(msg.AcquisitionCommand(range_estimate=40.0 + 10 * seed))
        src = posed(
            SpotFrameSource(IL, extras=glints(18, hot=6), hidden=hide_all, seed=seed), fixed(50.0)
        )
        rows = run(s, src, 1.0)
        assert all(not (r.lrt_found or r.srt_found) for _, _, r in rows)


def test_target_is_found_among_glints_and_hot_pixels():
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=55.0))
    src = posed(SpotFrameSource(IL, extras=glints(10, hot=4), seed=7), fixed(50.0))
    rows = run(s, src, 1.4)
    tr = tracks(rows)
    assert tr and all(abs(r.targets[1, 2] - np.linalg.norm([50, 0.3, -0.2])) < 0.25 for _, r in tr)


@pytest.mark.slow
def test_reflector_on_the_fov_edge_clears_confidence():
    """A pose that puts LRT spot k on column 0 is tracked but never gets Pattern Confidence;
    the same pose a few pixels further in does."""
    base = np.array([50.0, 0.3, -0.2])
    px = posed(SpotFrameSource(IL, seed=0), fixed(*base)).reflector_pixels(0.0)["lrt"]
    k = int(np.argmin(px[:, 0]))

    def confidence(x_target):
        # imager x is sensor -Z over the range (docs/conventions.md): move the target in z
        t = base.copy()
        for _ in range(4):
            x = posed(SpotFrameSource(IL), fixed(*t)).reflector_pixels(0.0)["lrt"][k, 0]
            t[2] += (x - x_target) * t[0] / IL.imager.fl
        src = posed(SpotFrameSource(IL, seed=14), fixed(*t))
        assert abs(src.reflector_pixels(0.0)["lrt"][k, 0] - x_target) < 0.05
        s = Sensor(IL)
        s.command(msg.AcquisitionCommand(range_estimate=50.0))
        rows = tracks(run(s, src, 2.0))
        assert rows and all(r.targets[1, 0] == 1 for _, r in rows)
        return [r.targets[1, 1] for _, r in rows]

    assert not any(confidence(0.4))  # the spot spills onto column 0: never confident
    assert confidence(6.0)[-1] == 1


@pytest.mark.slow
def test_srt_lrt_hand_over_closing_from_40_to_5_m():
    def pose(t):
        return R0 @ matrix_from_euler_pyr(0.0, 0.0, 0.0), np.array([40.0 - 2.0 * t, 0.45, -0.05])

    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=38.0))
    rows = run(s, posed(SpotFrameSource(IL, seed=9), pose), 17.4)
    tr = tracks(rows)
    srt_first = next(t for t, r in tr if r.targets[0, 0] == 1)
    lrt_last = max(t for t, r in tr if r.targets[1, 0] == 1)
    assert 40 - 2 * srt_first < IL.lrt_only_above_m  # SRT picked up once below 30 m
    assert 40 - 2 * lrt_last < 10  # LRT kept until it leaves the field of view
    assert tr[-1][1].targets[0, 0] == 1 and s.mode == "track"  # SRT tracked down to ~5 m
    for t, r in tr:
        for row in r.targets[r.targets[:, 0] == 1]:
            true = np.linalg.norm(pose(t)[1])
            assert abs(row[2] - true) < 0.02 * true + 0.5  # the pair average lags ~0.2 s


def test_every_command_in_every_mode():
    good = {
        msg.StandbyCommand: msg.StandbyCommand(),
        msg.SpotCommand: msg.SpotCommand(fg_power=1.0, bg_power=1.0, exposure=1e-3, threshold=10),
        msg.AcquisitionCommand: msg.AcquisitionCommand(range_estimate=50.0),
        msg.SegmentCommand: msg.SegmentCommand(
            fg_power=1.0, bg_power=1.0, exposure=1e-3, threshold=10
        ),
        msg.DiagnosticCommand: msg.DiagnosticCommand(),
        msg.ResetCommand: msg.ResetCommand(scope=0),
        msg.MaintenanceCommand: msg.MaintenanceCommand(),
        msg.UploadChunkCommand: msg.UploadChunkCommand(offset=0, data=b"x"),
        msg.UploadEndCommand: msg.UploadEndCommand(length=0, crc32=0),
    }
    allowed = {
        "standby": {
            "Standby",
            "Spot",
            "Acquisition",
            "Segment",
            "Diagnostic",
            "Reset",
            "Maintenance",
        },
        "maintenance": {"Standby", "Reset", "UploadChunk", "UploadEnd"},
    }
    operational = {"Standby", "Spot", "Acquisition", "Segment", "Diagnostic", "Reset"}
    src = posed(SpotFrameSource(IL, seed=10), fixed(50.0))

    def sensor_in(mode):
        s = Sensor(IL)
        if mode == "maintenance":
            s.command(msg.MaintenanceCommand())
        elif mode == "track":
            s.command(msg.AcquisitionCommand(range_estimate=50.0))
            s.step(*src(s.request()))
        elif mode != "standby":
            s.command(
                good[
                    {
                        "spot": msg.SpotCommand,
                        "acquisition": msg.AcquisitionCommand,
                        "segment": msg.SegmentCommand,
                        "diagnostic": msg.DiagnosticCommand,
                    }[mode]
                ]
            )
        assert s.mode == mode
        return s

    for mode in MODES:
        for cls, command in good.items():
            s = sensor_in(mode)
            name = cls.__name__.removesuffix("Command")
            ok = name in allowed.get(mode, operational)
            before = (s.mode, s.time, s.range_estimate)
            r = s.command(command)
            if name == "UploadEnd" and ok:
                assert isinstance(r, msg.ErrorResponse)  # an empty upload is not an ILOAD
                continue
            assert isinstance(r, msg.AckResponse if ok else msg.ErrorResponse), (mode, name, r)
            if not ok:
                assert "not allowed in" in r.reason and (s.mode, s.time, s.range_estimate) == before


def test_invalid_and_malformed_commands_change_nothing():
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=50.0))
    for bad in [
        msg.AcquisitionCommand(range_estimate=-5.0),
        msg.SpotCommand(fg_power=0.0, bg_power=1.0, exposure=1e-3, threshold=10),
        msg.SpotCommand(fg_power=1.0, bg_power=1.0, exposure=1e-3, threshold=256),
        msg.ResetCommand(scope=7),
        b"\xa5\x5a garbage",
        "{not json",
        msg.TrackResponse(time=0.0),  # a response is not a command
    ]:
        r = s.command(bad)
        assert isinstance(r, msg.ErrorResponse) and r.reason
        assert s.mode == "acquisition" and s.range_estimate == 50.0
    # The binary and JSON forms of a good command work.
    assert isinstance(s.command(msg.encode(msg.StandbyCommand())), msg.AckResponse)
    assert isinstance(s.command(msg.to_json(msg.DiagnosticCommand())), msg.AckResponse)


def test_spot_segment_and_diagnostic_modes_report():
    src = posed(SpotFrameSource(IL, extras=glints(30), seed=11), fixed(50.0))
    s = Sensor(IL)
    s.command(msg.SpotCommand(fg_power=1.0, bg_power=1.0, exposure=1e-3, threshold=10))
    (r,) = s.step(*src(s.request()))
    assert isinstance(r, msg.SpotResponse) and len(r.spots) == IL.max_spots
    assert np.all(np.diff(r.spots[:, 0]) <= 0)  # ordered by decreasing size
    s.command(msg.SegmentCommand(fg_power=1.0, bg_power=1.0, exposure=1e-3, threshold=10))
    (r,) = s.step(*src(s.request()))
    assert isinstance(r, msg.SegmentResponse) and r.segments.shape[1] == 5 and len(r.segments)
    s.command(msg.DiagnosticCommand())
    (r,) = s.step(*src(s.request()))
    assert isinstance(r, msg.DiagnosticResponse) and r.iload == IL.name
    assert r.iload_crc32 == zlib.crc32(IL.to_bytes())


def test_step_out_of_turn_and_bad_frames():
    s = Sensor(IL)
    with pytest.raises(SensorError, match="standby mode, which takes no images"):
        s.step(np.zeros((1024, 1024), np.uint8), np.zeros((1024, 1024), np.uint8))
    s.command(msg.AcquisitionCommand(range_estimate=50.0))
    with pytest.raises(ValueError, match=r"the ILOAD's imager is \(1024, 1024\)"):
        s.step(np.zeros((512, 512), np.uint8), np.zeros((512, 512), np.uint8))
    with pytest.raises(TypeError, match="dtype float64"):
        s.step(np.zeros((1024, 1024)), np.zeros((1024, 1024), np.uint8))
    assert s.mode == "acquisition" and s.time == 0.0


def upload(sensor, image, chunk=100):
    responses = [sensor.command(msg.MaintenanceCommand())]
    for off in range(0, len(image), chunk):
        responses.append(
            sensor.command(msg.UploadChunkCommand(offset=off, data=image[off : off + chunk]))
        )
    responses.append(
        sensor.command(msg.UploadEndCommand(length=len(image), crc32=zlib.crc32(image)))
    )
    return responses


def test_iload_upload_is_staged_and_activated_by_reset():
    new = IL.replace(name="second load", range_gate=0.2)
    s = Sensor(IL)
    responses = upload(s, new.to_bytes())
    assert all(isinstance(r, msg.AckResponse) for r in responses)
    assert s.staged == new and s.iload == IL  # staged, not active
    assert isinstance(s.command(msg.ResetCommand(scope=0)), msg.AckResponse)
    assert s.iload == new and s.staged is None and s.mode == "standby"


def test_corrupt_upload_is_rejected_and_the_active_iload_survives():
    image = bytearray(IL.replace(name="bad").to_bytes())
    image[60] ^= 0x55  # corrupted in transit, CRC of the image no longer matches its own
    s = Sensor(IL)
    r = upload(s, bytes(image))[-1]
    assert isinstance(r, msg.ErrorResponse) and "CRC-32 mismatch" in r.reason
    # Truncated, with a matching end-command CRC of what was sent:
    r = upload(s, IL.to_bytes()[:-30])[-1]
    assert isinstance(r, msg.ErrorResponse) and "rejected" in r.reason
    # Chunks out of order:
    s.command(msg.MaintenanceCommand()) if s.mode != "maintenance" else None
    r = s.command(msg.UploadChunkCommand(offset=500, data=b"abc"))
    assert isinstance(r, msg.ErrorResponse) and "expected 0" in r.reason
    s.command(msg.ResetCommand(scope=1))
    assert s.iload == IL and s.staged is None


@pytest.mark.slow
def test_same_seed_same_responses():
    def responses(seed):
        s = Sensor(IL)
        s.command(msg.AcquisitionCommand(range_estimate=50.0))
        rows = run(s, posed(SpotFrameSource(IL, extras=glints(5), seed=seed), fixed(50.0)), 1.2)
        return [msg.encode(r) for _, _, r in rows]

    assert responses(12) == responses(12)
    assert responses(12) != responses(13)


def check_merged(rects, limit, out):
    """merge_rois' contract: at most ``limit`` rectangles, no pixel in two of them (counted
    pixel by pixel), every input inside exactly one, each the bounding box of the inputs it
    holds (a merge adds nothing beyond its union's box)."""
    assert 1 <= len(out) <= limit, (rects, limit, out)
    count = np.zeros((80, 80), int)
    for x0, y0, x1, y1 in out:
        assert x0 <= x1 and y0 <= y1, out
        count[y0 : y1 + 1, x0 : x1 + 1] += 1
    assert count.max() == 1, (rects, limit, out)
    holder = []
    for r in rects:
        inside = [
            k
            for k, o in enumerate(out)
            if o[0] <= r[0] and o[1] <= r[1] and o[2] >= r[2] and o[3] >= r[3]
        ]
        assert len(inside) == 1, (r, out)
        holder.append(inside[0])
    holder = np.array(holder)
    for k, o in enumerate(out):
        held = np.array(rects)[holder == k]
        assert held.size, (o, rects)
        assert (*held[:, :2].min(axis=0), *held[:, 2:].max(axis=0)) == tuple(o), (o, held)


def test_merge_rois_gives_at_most_four_disjoint_rectangles():
    """500 seeded random sets of 1-12 rectangles (inclusive corners) crowded on a 64 x 64
    canvas, so overlaps, touching edges and forced merges are common: Track's default limit
    of four, and a random limit of 1-5; then 200 sets that need no merging."""
    rng = np.random.default_rng(360)
    merged = 0
    for _ in range(500):
        n = int(rng.integers(1, 13))
        x0, y0 = rng.integers(0, 60, (2, n))
        x1, y1 = x0 + rng.integers(0, 12, n), y0 + rng.integers(0, 12, n)
        rects = [tuple(int(v) for v in r) for r in np.stack([x0, y0, x1, y1], -1)]
        out = merge_rois(rects)
        check_merged(rects, 4, out)
        merged += len(out) < n
        limit = int(rng.integers(1, 6))
        check_merged(rects, limit, merge_rois(rects, limit))
    assert merged > 250  # the cases exercise merging, not only already-disjoint inputs
    # and nothing is merged that need not be: up to four rectangles in separate cells of a
    # 4 x 4 grid of 16-pixel cells (1-14 pixels wide, so never touching) come back as given
    for _ in range(200):
        n = int(rng.integers(1, 5))
        cells = rng.choice(16, n, replace=False)
        x0, y0 = 16 * (cells % 4) + rng.integers(0, 2, n), 16 * (cells // 4) + rng.integers(0, 2, n)
        x1, y1 = x0 + rng.integers(0, 14, n), y0 + rng.integers(0, 14, n)
        rects = [tuple(int(v) for v in r) for r in np.stack([x0, y0, x1, y1], -1)]
        assert merge_rois(rects) == sorted(rects)


@pytest.mark.slow
def test_monte_carlo_faulted_frames_give_no_confident_wrong_pose():
    """1,000 randomised, faulted frames (125 sequences of 8): sun glints, hot pixels, hidden
    reflectors, decoy spots beside reflectors, 1-3 DN noise, range estimates within 20%.
    No Track row reported with Pattern Confidence may be a wrong pose
    (avgsim.sim.truth.pose_wrong); most sequences must reach a right one, so the test is
    not vacuous."""
    from avgsim.pipeline.attitude import matrix_from_quaternion
    from avgsim.pipeline.synthetic import random_poses
    from avgsim.sim.truth import pose_wrong

    rng = np.random.default_rng(2026)
    confident_right = confident_wrong = 0
    sequences_confident = 0
    for seq in range(125):
        R, t = random_poses(
            1,
            range_m=(10.0, 150.0),
            max_tilt=np.radians(30.0),
            fov_half=np.radians(4.0),
            seed=1000 + seq,
        )
        R, t = R[0], t[0]
        hidden_k = int(rng.integers(0, 4)) if rng.random() < 0.3 else None
        n_glints, n_hot = int(rng.integers(0, 16)), int(rng.integers(0, 9))
        decoy = rng.random() < 0.2

        def extras(time, r, n_glints=n_glints, n_hot=n_hot, decoy=decoy, src=None):
            x = list(r.uniform(0, 1023, n_glints + n_hot))
            y = list(r.uniform(0, 1023, n_glints + n_hot))
            total = list(r.uniform(300, 6000, n_glints)) + [255.0] * n_hot
            if decoy:
                x0, y0 = extras.px[r.integers(0, len(extras.px))]
                x.append(x0 + r.uniform(6, 20) * r.choice([-1, 1]))
                y.append(y0 + r.uniform(6, 20) * r.choice([-1, 1]))
                total.append(1500.0)
            return np.array(x), np.array(y), np.array(total), np.ones(len(x), bool)

        def hidden(time, k=hidden_k):
            return {("lrt", k)} if k is not None and time > 0.5 else set()

        src = posed(
            SpotFrameSource(
                IL,
                noise_dn=rng.uniform(1, 3),
                extras=extras,
                hidden=hidden,
                seed=seq,
                roi_noise_only=True,  # in Track the sensor reads its ROIs alone
            ),
            lambda time, R=R, t=t: (R, t),
        )
        px = src.reflector_pixels(0.0)
        extras.px = np.vstack([px["lrt"], px["srt"]])
        s = Sensor(IL)
        rng_true = np.linalg.norm(t)
        s.command(msg.AcquisitionCommand(range_estimate=rng_true * rng.uniform(0.8, 1.2)))
        reached = False
        for _ in range(8):
            req = s.request()
            for resp in s.step(*src(req)):
                if not isinstance(resp, msg.TrackResponse):
                    continue
                for row in resp.targets[(resp.targets[:, 0] == 1) & (resp.targets[:, 1] == 1)]:
                    angle = np.degrees(rotation_angle(matrix_from_quaternion(row[5:9]), R))
                    right = not pose_wrong(abs(row[2] - rng_true) / rng_true, angle)
                    confident_right += right
                    confident_wrong += not right
                    reached |= right
        sequences_confident += reached
    assert confident_wrong == 0
    assert sequences_confident >= 60, sequences_confident


def test_a_host_sets_the_sensors_clock_and_its_responses_follow():
    """Sensor.time can be set by a host that runs the sensor on its own clock (the paced
    server): the next Ack and the next ImagingRequest carry the time set, and a time that
    is not finite is refused and leaves the clock as it was."""
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.iload import default_iload
    from avgsim.pipeline.sensor import Sensor

    s = Sensor(default_iload())
    s.time = 12.3
    ack = s.command(msg.encode(msg.AcquisitionCommand(range_estimate=20.0)))
    assert ack.time == 12.3 and s.request().time == 12.3
    s.time = 12.5  # a request made before the clock moved is made again
    assert s.request().time == 12.5
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="finite"):
            s.time = bad
    assert s.time == 12.5


# -- property: the sensor answers every input ---------------------------------------------------


def _command_in(mode):
    s = Sensor(IL)
    s.command(
        {
            "standby": msg.StandbyCommand(),
            "maintenance": msg.MaintenanceCommand(),
            "acquisition": msg.AcquisitionCommand(range_estimate=50.0),
            "spot": msg.SpotCommand(fg_power=1.0, bg_power=0.5, exposure=1e-3, threshold=12),
        }[mode]
    )
    assert s.mode == mode
    return s


@PROPERTY
@given(
    st.sampled_from(["standby", "maintenance", "acquisition", "spot"]),
    st.lists(
        json_objects(COMMAND_CLASSES) | json_values | mangled_packets(), min_size=1, max_size=6
    ),
)
def test_sensor_answers_every_input_and_changes_nothing_on_an_error(mode, inputs):
    s = _command_in(mode)
    for item in inputs:
        command = item if isinstance(item, bytes) else json.dumps(item)
        before = sensor_state(s)
        r = s.command(command)
        assert isinstance(r, msg.AckResponse | msg.ErrorResponse)
        if isinstance(r, msg.ErrorResponse):
            assert r.reason and sensor_state(s) == before
        else:
            assert r.mode == s.mode
        if not isinstance(item, bytes) and not is_message(item):
            assert isinstance(r, msg.ErrorResponse) and r.command == 0, (command, r)


def test_the_rate_check_takes_the_real_time_since_the_spots_it_compares():
    """A target whose bearing moves at 1.2 deg/s (under the 2 deg/s TBAV): the first Track
    cycle is 0.2 s after the Acquisition cycle that identified it, and its spots moved
    0.24 deg; over that real time the rate is 1.2 deg/s and the cycle counts toward
    Pattern Confidence (reached at 2 cycles here, so the first report has it), where a
    fixed 0.1 s would read 2.4 deg/s. At 0.5 deg/s both readings pass."""
    from avgsim.pipeline.attitude import matrix_from_euler_pyr
    from helpers import posed

    il = spot_iload().replace(confidence_cycles=2)
    R = matrix_from_euler_pyr(0.05, -0.04, 0.2)
    for deg_s in (0.5, 1.2):
        w = np.radians(deg_s)
        pose = lambda t, w=w: (R, 40.0 * np.array([np.cos(w * t), np.sin(w * t), 0.02]))  # noqa: E731
        s = Sensor(il)
        s.command(msg.AcquisitionCommand(range_estimate=40.0))
        source = posed(SpotFrameSource(il, seed=1), pose)
        reports = []
        for _ in range(12):
            reports += [r for r in s.step(*source(s.request())) if isinstance(r, msg.TrackResponse)]
        assert len(reports) >= 4 and all(r.lrt.confidence for r in reports), (deg_s, reports)
