"""Targets carry their flight rules (solve triples, roll envelope) as data, through every
ILOAD form, and the DART targets (three reflectors each, symmetric under a 180 deg roll)
acquire and track with them (docs/flight-sensor.md)."""

import numpy as np
import pytest

from avgsim.pipeline import load_target
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import euler_pyr_from_matrix, matrix_from_quaternion
from avgsim.pipeline.iload import Iload, IloadError
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource, random_poses
from avgsim.pipeline.targets import Target
from avgsim.sim.truth import pose_wrong
from helpers import posed, rotation_angle, spot_iload

DART = spot_iload().replace(
    name="dart-like", srt=load_target("dart_srt"), lrt=load_target("dart_lrt")
)


def test_default_triples_follow_seed_002():
    oe_lrt, oe_srt, dart = load_target("oe_lrt"), load_target("oe_srt"), load_target("dart_lrt")
    assert oe_lrt.triples == ((3, 0, 1), (3, 0, 2), (3, 1, 2))  # 412, 413, 423
    assert [oe_lrt.check_of(t) for t in oe_lrt.triples] == [2, 1, 0]
    assert oe_srt.triples == ((0, 1, 3),) and oe_srt.check_of((0, 1, 3)) == 2  # 124, check 3
    assert dart.triples == ((0, 1, 2),) and dart.check_of((0, 1, 2)) is None
    assert dart.max_roll_deg == 90.0 and dart.max_roll_rad == pytest.approx(np.pi / 2)
    assert oe_lrt.max_roll_deg == 180.0 and oe_lrt.max_roll_rad is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"triples": [[0, 1, 1]]}, "distinct reflector indices"),
        ({"triples": [[0, 1, 7]]}, r"in 0\.\.3"),
        ({"triples": [[0, 1]]}, "triples of three"),
        ({"triples": [["a", 1, 2]]}, "triples of three"),
        ({"max_roll_deg": 0.0}, "max_roll_deg"),
        ({"max_roll_deg": 200.0}, "max_roll_deg is 200"),
    ],
)
def test_bad_rules_are_refused_by_name(kwargs, match):
    p = load_target("oe_srt").p_target
    with pytest.raises(ValueError, match=match):
        Target("bad", p, **kwargs)


def test_rules_survive_every_iload_form():
    il = DART.replace(
        lrt=Target("odd", load_target("oe_lrt").p_target, triples=[[2, 0, 1]], max_roll_deg=45)
    )
    for back in (Iload.from_toml(il.to_toml()), Iload.from_bytes(il.to_bytes())):
        assert back == il
        assert back.lrt.triples == ((2, 0, 1),) and back.lrt.max_roll_deg == 45.0
        assert back.srt.max_roll_deg == 90.0
    bad = il.to_dict()
    bad["targets"]["lrt"]["triples"] = [[0, 0, 0]]
    with pytest.raises(IloadError, match=r"targets\.lrt"):
        Iload.from_dict(bad)


def test_the_shipped_iload_flies_the_seed_triples():
    from avgsim.pipeline.iload import default_iload

    il = default_iload()
    assert il.srt.triples == ((0, 1, 3),)
    assert il.lrt.triples == ((3, 0, 1), (3, 0, 2), (3, 1, 2))


@pytest.mark.slow
def test_dart_acquires_within_two_cycles_and_tracks_by_continuity():
    """60 random poses of the DART targets, 10-150 m, tilt to 20 deg, roll inside the
    envelope (|roll| <= 80 deg): acquired within two Acquisition cycles, then tracked for
    1.2 s (six Track reports) with no confident pose wrong (avgsim.sim.truth.pose_wrong).
    Excluded, and counted: poses where an SRT reflector images within 6 px of an LRT
    reflector (the two spots merge, and the LRT's SRT companion cannot be seen: DART's SRT
    sits 31 cm behind and 19 cm below the LRT's top reflector)."""
    R, t = random_poses(
        60,
        range_m=(10.0, 150.0),
        max_tilt=np.radians(20),
        fov_half=np.radians(5),
        max_roll=np.radians(80),
        seed=31,
    )
    slow, wrong, confident, merged = [], 0, 0, 0
    for k in range(len(R)):
        src = posed(
            SpotFrameSource(DART, sigma_px=0.8, seed=k, roi_noise_only=True),
            lambda time, k=k: (R[k], t[k]),
        )
        px = src.reflector_pixels(0.0)
        if np.min(np.linalg.norm(px["srt"][:, None] - px["lrt"][None], axis=-1)) < 6.0:
            merged += 1
            continue
        s = Sensor(DART)
        s.command(msg.AcquisitionCommand(range_estimate=float(np.linalg.norm(t[k])) * 1.1))
        n_acq = 0
        while s.mode == "acquisition" and n_acq < 5:
            s.step(*src(s.request()))
            n_acq += 1
        if s.mode != "track" or n_acq > 2:
            slow.append((k, n_acq, s.mode))
            continue
        end = s.time + 1.2
        while s.time < end:
            for r in s.step(*src(s.request())):
                if not isinstance(r, msg.TrackResponse):
                    continue
                for row in r.targets[(r.targets[:, 0] == 1) & (r.targets[:, 1] == 1)]:
                    confident += 1
                    rng_true = np.linalg.norm(t[k])
                    angle = np.degrees(rotation_angle(matrix_from_quaternion(row[5:9]), R[k]))
                    wrong += pose_wrong(abs(row[2] - rng_true) / rng_true, angle)
        assert s.mode == "track"
    assert not slow, slow
    assert merged <= 12, merged  # measured: 6 of 60
    assert wrong == 0 and confident > 100


def test_dart_outside_the_roll_envelope_is_refused_not_misread():
    """Rolled by 150 deg the DART LRT looks like itself at -30 deg: the roll envelope makes
    the sensor refuse it rather than report the mirror pose."""
    from avgsim.pipeline.attitude import matrix_from_euler_pyr

    R = matrix_from_euler_pyr(0.05, -0.03, np.radians(150.0))
    t = np.array([60.0, 0.4, -0.3])
    src = posed(SpotFrameSource(DART, seed=2), lambda time: (R, t))
    s = Sensor(DART)
    s.command(msg.AcquisitionCommand(range_estimate=60.0))
    for _ in range(5):
        for r in s.step(*src(s.request())):
            if isinstance(r, msg.TrackResponse):
                for row in r.targets[r.targets[:, 0] == 1]:
                    roll = euler_pyr_from_matrix(matrix_from_quaternion(row[5:9]))[2]
                    assert abs(roll - np.radians(150)) < np.radians(2)  # never the mirror
    assert s.mode == "acquisition"


def test_dart_srt_closing_fast_stays_on_its_pairs():
    """The DART SRT (three reflectors, no check) closing 12 -> 3 m in 4 s (7.5% a pair, the
    demo's rate), aimed at: its Track reports solve their pairs of exposures and earn
    Pattern Confidence, the range carrying only the pair's own motion
    (``range_ideal_error_m``). The continuity gate once compared a virtual point 0.9 m off
    the target with where the last pose put it, which the closing alone moved beyond the
    ROI margin: every pair was refused and solved again from one exposure, never confident,
    its range that of the exposure, k dt / 2 = 1.9% short of the pair's epoch."""
    from avgsim.calibration.approach import run_approach
    from avgsim.sim import approach, tracked_aim

    tr = approach(12.0, 3.0, 4.0, seed=4, aim=tracked_aim(DART))
    src = posed(SpotFrameSource(DART, sigma_px=1.5, seed=4), tr)
    rows = run_approach(tr, src, Sensor(DART), centroid_sigma_px=0.02).rows
    srt = [r for r in rows if r["target"] == "srt" and r["range_true_m"] < 9.0]
    confident = [r for r in srt if r["confidence"]]
    assert len(srt) >= 12 and len(confident) >= len(srt) // 2, (len(srt), len(confident))
    for r in confident:
        rel = abs(r["range_error_m"] - r["range_ideal_error_m"]) / r["range_true_m"]
        assert rel < 0.005, (r["range_true_m"], rel)


def test_a_carried_pose_images_the_other_target_where_it_is_now():
    """``carried_pose`` against the truth, each DART target carried by its own spots and
    asked where the other is: a pose 0.2 s old at 8-80 m, at the demo's closing (7.5%), a
    0.3 deg slew and up to 5 cm of lateral motion, images the other target within 2.5 px
    of where the new pose does, where the old pose is off by more than the companion radius
    (3 px). What is left is motion the own spots cannot tell from a slew: a translation
    across the line of sight, seen as a parallax between targets 0.3 m apart in depth
    (measured over 300 such poses: at most 1.1 px carried by the LRT, 2.1 px by the SRT,
    whose three spots lie within 8 cm; 99% within 0.8 and 1.7 px)."""
    from avgsim.pipeline.attitude import matrix_from_euler_pyr
    from avgsim.pipeline.pose import predict_azel
    from avgsim.pipeline.track import carried_pose

    rng = np.random.default_rng(8)
    fl = DART.imager.fl
    for own, other in (("lrt", "srt"), ("srt", "lrt")):
        p_own, p_other = getattr(DART, own).p_target, getattr(DART, other).p_target
        for _ in range(20):
            r = rng.uniform(8.0, 80.0)
            R0 = matrix_from_euler_pyr(*rng.uniform(-0.2, 0.2, 3))
            t0 = np.array([r, *rng.uniform(-0.05, 0.05, 2) * r])
            slew = matrix_from_euler_pyr(*rng.normal(0.0, np.radians(0.3), 3))
            lateral = np.array([0.0, *rng.uniform(-0.05, 0.05, 2)])
            R1, t1 = slew @ R0, slew @ (t0 * (1.0 - 0.075) + lateral)
            az, el = predict_azel(R1, t1, p_own)
            u = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
            Rc, tc = carried_pose(R0, t0, p_own, u)
            now = np.stack(predict_azel(R1, t1, p_other), -1)
            carried = np.max(np.abs(np.stack(predict_azel(Rc, tc, p_other), -1) - now)) * fl
            old = np.max(np.abs(np.stack(predict_azel(R0, t0, p_other), -1) - now)) * fl
            assert carried < 2.5, (own, r, carried)
            assert old > 3.0  # beyond the companion radius: the case is not trivial


def test_dart_lrt_closing_fast_earns_confidence():
    """The DART LRT (verified by its SRT companion every cycle, ``Sensor._witness``)
    closing 60 -> 25 m in 3 s aimed at: its Track cycles count toward Pattern Confidence
    in both cycles of a pair, so it is confident, and no confident pose is wrong."""
    from avgsim.calibration.approach import run_approach
    from avgsim.sim import approach, tracked_aim

    tr = approach(60.0, 25.0, 3.0, seed=6, aim=tracked_aim(DART))
    src = posed(SpotFrameSource(DART, sigma_px=0.8, seed=6), tr)
    rows = run_approach(tr, src, Sensor(DART), centroid_sigma_px=0.02).rows
    lrt = [r for r in rows if r["target"] == "lrt"]
    confident = [r for r in lrt if r["confidence"]]
    assert len(lrt) >= 10 and len(confident) >= len(lrt) // 2, (len(lrt), len(confident))
    assert not any(r["wrong_pose"] for r in confident)
