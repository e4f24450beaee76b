"""Trajectories: the demo's approach, interpolation, and trajectory files; a property test
of the CSV format: whatever the text, it either gives a valid trajectory or raises
TrajectoryError, never anything else."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from avgsim.calibration.tasks import tilted_pose
from avgsim.pipeline import euler_pyr_from_matrix
from avgsim.pipeline.azel import azel_from_v_sensor
from avgsim.sim import (
    Trajectory,
    TrajectoryError,
    approach,
    load_sensor,
    load_trajectory,
    tracked_aim,
)
from avgsim.sim.config import ApproachConfig
from avgsim.sim.trajectory import COLUMNS
from avgsim.sim.truth import frame_size, reflector_images
from helpers import FORMAT_SETTINGS, TOL


def test_approach_closes_along_its_line_of_sight_within_its_envelope():
    tr = approach(120.0, 3.0, 20.0, los=(0.02, -0.01), seed=4)
    assert tr.range(0.0) == pytest.approx(120.0) and tr.range(20.0) == pytest.approx(3.0)
    # closing speed proportional to range: log-range is linear in time
    t = np.linspace(0, 20, 41)
    np.testing.assert_allclose(
        np.diff(np.log(tr.range(t))), np.log(3 / 120) / 40, rtol=TOL["roundoff_amplified"]
    )
    az, el = azel_from_v_sensor(tr.position(t))
    np.testing.assert_allclose(az, 0.02, atol=TOL["roundoff_long"])
    np.testing.assert_allclose(el, -0.01, atol=TOL["roundoff_long"])
    pyr = np.array([euler_pyr_from_matrix(R) for R in tr.attitude(t)])
    assert np.all(np.abs(pyr[:, :2]) <= 0.14 + 1e-9)
    assert np.all(np.abs(pyr[:, 2]) <= 0.17 + 1e-9)
    # angular rate from successive attitudes, against the per-axis bound (sqrt(3) x 1 deg/s)
    tt = np.arange(0, 20, 0.01)
    Rs = Rotation.from_matrix(tr.attitude(tt))
    rate = (Rs[1:] * Rs[:-1].inv()).magnitude() / 0.01
    assert rate.max() <= np.sqrt(3) * 0.0175 * 1.01
    assert rate.max() > 0.2 * 0.0175  # it does move


def test_same_seed_same_trajectory():
    a, b, c = approach(seed=1), approach(seed=1), approach(seed=2)
    np.testing.assert_array_equal(a.R_sensor_target, b.R_sensor_target)
    assert not np.allclose(a.R_sensor_target, c.R_sensor_target)


def test_interpolation_between_samples():
    R0 = np.eye(3)
    R1 = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    tr = Trajectory([0.0, 2.0], [[10.0, 0, 0], [20.0, 2.0, 0]], np.stack([R0, R1]))
    R, t = tr(0.5)
    np.testing.assert_allclose(t, [12.5, 0.5, 0.0])
    np.testing.assert_allclose(R, Rotation.from_euler("z", 7.5, degrees=True).as_matrix())
    with pytest.raises(TrajectoryError, match="outside the trajectory"):
        tr(2.5)


def test_csv_round_trip(tmp_path):
    tr = approach(50.0, 5.0, 4.0, step=0.5, seed=3)
    path = tmp_path / "traj.csv"
    tr.to_csv(path)
    back = load_trajectory(path)
    np.testing.assert_allclose(back.time, tr.time)
    np.testing.assert_allclose(back.t_sensor, tr.t_sensor)
    np.testing.assert_allclose(back.R_sensor_target, tr.R_sensor_target, atol=TOL["roundoff_long"])
    # columns in any order, extra columns ignored
    text = (
        "note,roll_deg,pitch_deg,yaw_deg,time_s,z_m,y_m,x_m\n"
        + "a,0,0,0,0,0,0,10\nb,0,0,0,1,0,0,9\n"
    )
    assert load_trajectory(text).range(1.0) == pytest.approx(9.0)


@pytest.mark.parametrize(
    "text, message",
    [
        ("time_s,x_m,y_m\n0,1,2\n", "columns \\['z_m', 'pitch_deg'"),
        ("time_s,x_m,y_m,z_m,pitch_deg,yaw_deg,roll_deg\n0,10,0,0,0,0,0\n", "1 samples"),
        (
            "time_s,x_m,y_m,z_m,pitch_deg,yaw_deg,roll_deg\n0,10,0,0,0,0,0\n1,ten,0,0,0,0,0\n",
            "line 3",
        ),
        (
            "time_s,x_m,y_m,z_m,pitch_deg,yaw_deg,roll_deg\n0,10,0,0,0,0,0\n0,9,0,0,0,0,0\n",
            "time must increase",
        ),
        (
            "time_s,x_m,y_m,z_m,pitch_deg,yaw_deg,roll_deg\n0,10,0,0,0,0,0\n1,-1,0,0,0,0,0\n",
            "behind the sensor",
        ),
    ],
)
def test_bad_trajectory_files(text, message):
    with pytest.raises(TrajectoryError, match=message):
        load_trajectory(text)


def test_missing_file_and_bad_arguments():
    with pytest.raises(TrajectoryError, match="cannot read"):
        load_trajectory("/nonexistent/trajectory.csv")
    with pytest.raises(TrajectoryError, match="start_range"):
        approach(start_range=-5.0)


# -- aiming: the point of the target a host keeps on the line of sight ----------------------


def test_an_aimed_approach_keeps_its_aim_point_on_the_line_of_sight_at_the_range():
    a = np.array([0.3, -0.2, 0.5])
    los = (0.03, -0.02)
    plain = approach(80.0, 2.0, 10.0, los=los, seed=2)
    aimed = approach(80.0, 2.0, 10.0, los=los, seed=2, aim=a)
    # the attitude is the same; the aim point R a + t lies along u at the plain range
    np.testing.assert_array_equal(aimed.R_sensor_target, plain.R_sensor_target)
    p = np.einsum("nij,j->ni", aimed.R_sensor_target, a) + aimed.t_sensor
    np.testing.assert_allclose(p, plain.t_sensor, atol=TOL["roundoff_long"])


def test_tracked_aim_moves_from_the_srt_to_the_lrt_in_log_range():
    il = load_sensor("dart").iload
    srt, lrt = il.srt.p_target.mean(axis=0), il.lrt.p_target.mean(axis=0)
    lo = il.srt_preferred_below_m
    aim = tracked_aim(il)
    np.testing.assert_allclose(aim([0.5, lo]), [srt, srt], atol=1e-15)
    np.testing.assert_allclose(aim([2 * lo, 1000.0]), [lrt, lrt], atol=1e-15)
    np.testing.assert_allclose(aim(np.sqrt(2) * lo), 0.5 * (srt + lrt), atol=1e-12)
    w = np.linspace(lo, 2 * lo, 50)
    s = (aim(w) - srt) @ (lrt - srt) / np.sum((lrt - srt) ** 2)
    assert np.all(np.diff(s) > 0)  # monotonic, no step
    custom = tracked_aim(il, srt_below_m=3.0, lrt_beyond_m=30.0)
    np.testing.assert_allclose(custom([3.0, 30.0]), [srt, lrt], atol=1e-15)
    for bad in ({"srt_below_m": 0.0}, {"srt_below_m": 5.0, "lrt_beyond_m": 5.0}):
        with pytest.raises(TrajectoryError, match="tracked_aim"):
            tracked_aim(il, **bad)


@pytest.mark.parametrize("range_m", [1.6, 2.0])
def test_the_dart_srt_stays_in_view_at_close_range_only_when_it_is_aimed_at(range_m):
    """DART's SRT sits 0.64 m from the target frame's origin: aimed at the origin, it leaves
    the field at close range (below ~2.3 m at this attitude); aimed at (tracked_aim), it
    images on the boresight."""
    desc = load_sensor("dart")
    cols, rows = frame_size(desc)
    for aim, in_view in ((None, False), (tracked_aim(desc.iload), True)):
        R, t = tilted_pose(range_m, 5.0, 30.0, 10.0, aim=aim)
        x, y, _ = reflector_images(desc, "srt", R, t)
        inside = (x >= 0) & (x < cols) & (y >= 0) & (y < rows)
        assert bool(np.all(inside)) is in_view
        if in_view:
            bore = desc.camera.project(np.array([[range_m, 0.0, 0.0]]))[0]
            assert np.hypot(x.mean() - bore[0], y.mean() - bore[1]) < 0.05 * cols


def test_tilted_pose_puts_its_aim_point_on_the_boresight():
    a = np.array([0.1, -0.9, 0.07])
    R, t = tilted_pose(40.0, 12.0, 70.0, -30.0, aim=a)
    np.testing.assert_allclose(R @ a + t, [40.0, 0.0, 0.0], atol=TOL["roundoff_long"])
    R0, t0 = tilted_pose(40.0, 12.0, 70.0, -30.0)
    np.testing.assert_array_equal(R, R0)
    np.testing.assert_array_equal(t0, [40.0, 0.0, 0.0])


@pytest.mark.parametrize("aim", [[0.0, 1.0], [np.nan, 0.0, 0.0], lambda r: np.zeros((2, 3))])
def test_a_bad_aim_point_is_refused(aim):
    with pytest.raises(TrajectoryError, match="approach\\(\\): the aim point"):
        approach(50.0, 5.0, 4.0, aim=aim, step=1.0)


def test_the_configuration_flies_the_aim_it_names():
    il = load_sensor("dart").iload
    cfg = ApproachConfig(start_range=40.0, end_range=2.0, duration=4.0, aim="tracked")
    tr = cfg.flown_trajectory(il)
    srt = il.srt.p_target.mean(axis=0)
    p = tr.R_sensor_target[-1] @ srt + tr.t_sensor[-1]
    assert np.linalg.norm(p) == pytest.approx(2.0)
    plain = cfg.replace(aim="origin").flown_trajectory(il)
    assert plain.range(plain.end) == pytest.approx(2.0)
    assert any("aim" in p for p in cfg.replace(aim="lrt").problems())


# -- property: any trajectory CSV loads valid or raises TrajectoryError ------------------------

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-400, 400).map(repr),
    st.integers(-5, 500).map(str),
    st.text(max_size=6),
    st.just(""),
)


@FORMAT_SETTINGS
@given(
    header=st.permutations(list(COLUMNS) + ["extra"]).map(
        lambda h: h[: len(h) - 1] if len(h) else h
    ),
    drop=st.sets(st.sampled_from(COLUMNS), max_size=1),
    rows=st.lists(st.lists(cells, min_size=6, max_size=9), max_size=6),
    good=st.integers(0, 6),
)
def test_any_trajectory_csv_loads_valid_or_raises_trajectory_error(header, drop, rows, good):
    header = [h for h in header if h not in drop]
    lines = [",".join(header)]
    # some rows a valid trajectory would have (time increasing, target in front)
    for k in range(good):
        cell = {"time_s": str(0.5 * k), "x_m": str(30.0 - k)}
        lines.append(",".join(cell.get(h, "1.5") for h in header))
    lines += [",".join(r) for r in rows]
    text = "\n".join(lines) + "\n"
    try:
        tr = load_trajectory(text)
    except TrajectoryError as e:
        assert str(e).startswith("load_trajectory()")
        return
    assert np.all(np.diff(tr.time) > 0) and np.all(tr.t_sensor[:, 0] > 0)
    assert np.all(np.isfinite(tr.R_sensor_target))
    R = tr.R_sensor_target
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=TOL["roundoff_amplified"])
    # the approach command then checks it against the configuration's bounds
    problems = ApproachConfig().trajectory_problems(tr)
    r = np.linalg.norm(tr.t_sensor, axis=-1)
    assert (problems == []) == (r.min() >= 1.5 and r.max() <= 300.0 and tr.end - tr.start <= 3600)
