"""Trajectories: the demo's approach, interpolation, and trajectory files."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avgsim.pipeline import euler_pyr_from_matrix
from avgsim.pipeline.azel import azel_from_v_sensor
from avgsim.sim import Trajectory, TrajectoryError, approach, load_trajectory


def test_approach_closes_along_its_line_of_sight_within_its_envelope():
    tr = approach(120.0, 3.0, 20.0, los=(0.02, -0.01), seed=4)
    assert tr.range(0.0) == pytest.approx(120.0) and tr.range(20.0) == pytest.approx(3.0)
    # closing speed proportional to range: log-range is linear in time
    t = np.linspace(0, 20, 41)
    np.testing.assert_allclose(np.diff(np.log(tr.range(t))), np.log(3 / 120) / 40, rtol=1e-9)
    az, el = azel_from_v_sensor(tr.position(t))
    np.testing.assert_allclose(az, 0.02, atol=1e-12)
    np.testing.assert_allclose(el, -0.01, atol=1e-12)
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
    np.testing.assert_allclose(back.R_sensor_target, tr.R_sensor_target, atol=1e-12)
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
