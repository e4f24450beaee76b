"""Trajectories: the demo's approach, interpolation, and trajectory files; a property test
of the CSV format: whatever the text, it either gives a valid trajectory or raises
TrajectoryError, never anything else."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from avgsim.pipeline import euler_pyr_from_matrix
from avgsim.pipeline.azel import azel_from_v_sensor
from avgsim.sim import Trajectory, TrajectoryError, approach, load_trajectory
from avgsim.sim.config import ApproachConfig
from avgsim.sim.trajectory import COLUMNS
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
