"""The Basilisk adapter (docs/basilisk.md): its frame math, payload fields and the sensor on a
simulation's clock, each against an answer worked out independently. The module in a
Basilisk simulation and the docking example closing to contact need Basilisk (``bsk``) and
run in tests_basilisk/ (``make test-basilisk``)."""

import importlib.util
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avgsim.interfaces import basilisk as bsk
from avgsim.pipeline import messages as msg
from helpers import TOL

#: sensor (and target) axes of a Hill-aligned body: +X along +y, +Y along +z, +Z along +x
R_SH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
#: the target's inertial position in the V-bar scenes: a low Earth orbit, ~7e6 m out
R_TARGET_N = np.array([7.0e6, 1.0e5, -2.0e5])
#: relative positions are differences of inertial ones, each rounded at the orbit's scale
ORBIT_ATOL = TOL["roundoff"] * np.linalg.norm(R_TARGET_N)


def _mrp(axis, angle):
    """Basilisk's MRPs of a body turned by ``angle`` about ``axis`` from N: e tan(angle/4)."""
    e = np.asarray(axis, float) / np.linalg.norm(axis)
    return e * np.tan(angle / 4)


def _v_bar_scene(HN, *, chaser_y=-20.0, roll=0.0):
    """Both bodies Hill-aligned, the chaser's centre ``chaser_y`` m along-track of the
    target's, the target rolled by ``roll`` about its Hill y axis; HN the Hill frame's DCM.
    The sensor at chaser body (0, 0.3, 0.1), the target frame at target body (0, -1, 0)."""
    r_t = R_TARGET_N
    r_c = r_t + HN.T @ np.array([0.0, chaser_y, 0.0])
    # an active turn of the target body about its y axis: [B_t H] = R_y(roll)^T
    C_th = Rotation.from_rotvec([0.0, roll, 0.0]).as_matrix().T
    chaser = (r_c, bsk.mrp_from_dcm(HN))
    target = (r_t, bsk.mrp_from_dcm(C_th @ HN))
    return chaser, target, bsk.Mount(R_SH, [0.0, 0.3, 0.1]), bsk.Mount(R_SH, [0.0, -1.0, 0.0])


# -- frame math ------------------------------------------------------------------------------


def test_dcm_from_mrp_is_the_passive_rotation_of_its_axis_and_angle(rng):
    """sigma = e tan(theta/4) (a body turned by theta about e) gives [BN], the transpose of
    the active rotation matrix of the rotation vector theta e (scipy, from_rotvec)."""
    for _ in range(50):
        e = rng.normal(size=3)
        e /= np.linalg.norm(e)
        theta = rng.uniform(-np.pi, np.pi)
        expected = Rotation.from_rotvec(theta * e).as_matrix().T
        np.testing.assert_allclose(
            bsk.dcm_from_mrp(_mrp(e, theta)), expected, atol=TOL["roundoff_long"]
        )


def test_dcm_from_mrp_of_a_quarter_turn_by_hand():
    """B turned +90 deg about N's z: b1 = n2, b2 = -n1, so [BN] has rows (0 1 0), (-1 0 0),
    (0 0 1) and maps n1 to (0, -1, 0) in B components."""
    C = bsk.dcm_from_mrp([0.0, 0.0, np.tan(np.pi / 8)])
    np.testing.assert_allclose(C, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=TOL["roundoff"])
    np.testing.assert_allclose(C @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=TOL["roundoff"])


def test_mrp_from_dcm_inverts_and_takes_the_short_rotation(rng):
    """The inverse of dcm_from_mrp with |sigma| <= 1: 300 deg about e is -60 deg about e,
    sigma = -e tan(15 deg) (the shadow set of e tan(75 deg))."""
    e = np.array([1.0, 2.0, -2.0]) / 3.0
    C = Rotation.from_rotvec(np.radians(300) * e).as_matrix().T
    np.testing.assert_allclose(
        bsk.mrp_from_dcm(C), -e * np.tan(np.radians(15)), atol=TOL["roundoff_long"]
    )
    for _ in range(50):
        s = rng.uniform(-1, 1, 3)
        s *= rng.uniform(0, 1) / np.linalg.norm(s)
        np.testing.assert_allclose(
            bsk.mrp_from_dcm(bsk.dcm_from_mrp(s)), s, atol=TOL["roundoff_long"]
        )


def test_truth_pose_on_v_bar_by_hand(rng):
    """A chaser 20 m behind the target, both Hill-aligned, the scene at a random inertial
    attitude: the sensor at Hill (0, -19.7, 0.1) from the target's centre, the target frame
    at (0, -1, 0), so the target is (0, 18.7, -0.1) Hill from the sensor: (18.7, -0.1, 0) in
    the sensor frame, and its axes are the sensor's."""
    for _ in range(5):
        HN = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        chaser, target, sm, tm = _v_bar_scene(HN)
        R, t = bsk.truth_pose(chaser, target, sm, tm)
        np.testing.assert_allclose(t, [18.7, -0.1, 0.0], atol=ORBIT_ATOL)
        np.testing.assert_allclose(R, np.eye(3), atol=TOL["roundoff_long"])


def test_truth_pose_of_a_rolled_target_is_a_roll_about_the_boresight():
    """The target turned by phi about its Hill y axis (the docking axis, the sensor's +X):
    its Y axis is cos phi Y_S + sin phi Z_S, so R_sensor_target = R_x(phi); its frame's
    origin, on that axis, does not move."""
    phi = np.radians(25.0)
    chaser, target, sm, tm = _v_bar_scene(np.eye(3), roll=phi)
    R, t = bsk.truth_pose(chaser, target, sm, tm)
    np.testing.assert_allclose(
        R, Rotation.from_rotvec([phi, 0, 0]).as_matrix(), atol=TOL["roundoff_long"]
    )
    np.testing.assert_allclose(t, [18.7, -0.1, 0.0], atol=ORBIT_ATOL)


def test_mount_refuses_what_is_not_a_rotation():
    with pytest.raises(ValueError, match="not a rotation"):
        bsk.Mount(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="expected"):
        bsk.Mount(np.eye(3), [0.0, 1.0])


# -- payload fields -----------------------------------------------------------------------------


def _solution(t_sensor, R=None, **kw):
    t_sensor = np.asarray(t_sensor, float)
    R = np.eye(3) if R is None else R
    return bsk.Solution(
        valid=True, time_s=12.35, sensor_time_s=4.4, mode="track", role="srt", confident=True,
        range=float(np.linalg.norm(t_sensor)), R_sensor_target=R, t_sensor=t_sensor, **kw
    )  # fmt: skip


def test_opnav_fields_of_the_v_bar_scene_by_hand():
    """The chaser's centre is 19 m behind the target frame's origin (20 m less the 1 m
    mount), along Hill -y: (0, -19, 0) in its (Hill-aligned) body frame, (-19, 0, 0) in the
    sensor frame, HN^T (0, -19, 0) inertial; the covariance turns with the frames."""
    HN = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    chaser, target, sm, tm = _v_bar_scene(HN)
    R, t = bsk.truth_pose(chaser, target, sm, tm)
    f = bsk.opnav_fields(_solution(t, R), chaser[1], sm)
    np.testing.assert_allclose(f["r_BN_C"], [-19.0, 0.0, 0.0], atol=ORBIT_ATOL)
    np.testing.assert_allclose(f["r_BN_B"], [0.0, -19.0, 0.0], atol=ORBIT_ATOL)
    np.testing.assert_allclose(f["r_BN_N"], HN.T @ [0.0, -19.0, 0.0], atol=ORBIT_ATOL)
    assert (f["valid"], f["faultDetected"], f["timeTag"]) == (1, 0, 12.35)
    P_C = np.reshape(f["covar_C"], (3, 3))
    P_B = np.reshape(f["covar_B"], (3, 3))
    P_N = np.reshape(f["covar_N"], (3, 3))
    atol = TOL["roundoff_chain"] * np.abs(P_C).max()  # 3x3 products at the covariance's scale
    np.testing.assert_allclose(P_B, R_SH.T @ P_C @ R_SH, atol=atol)
    np.testing.assert_allclose(P_N, HN.T @ P_B @ HN, atol=atol)
    unconfident = bsk.opnav_fields(replace(_solution(t, R), confident=False), chaser[1], sm)
    assert unconfident["faultDetected"] == 1


def test_navatt_fields_give_the_chaser_relative_to_the_target_frame():
    """Target and chaser Hill-aligned: [BT] maps the target's X (the docking axis, Hill +y)
    to the chaser body's +y and its Z (Hill +x) to +x, i.e. [BT] = R_SH^T."""
    f = bsk.navatt_fields(_solution([18.7, -0.1, 0.0]), bsk.Mount(R_SH))
    C_bt = bsk.dcm_from_mrp(f["sigma_BN"])
    np.testing.assert_allclose(C_bt @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=TOL["roundoff_long"])
    np.testing.assert_allclose(C_bt @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=TOL["roundoff_long"])
    assert f["timeTag"] == 12.35 and f["omega_BN_B"] == [0.0, 0.0, 0.0]


def test_an_invalid_solution_writes_zeros_with_its_time():
    s = bsk.Solution(False, 3.0, 2.9, "acquisition")
    f = bsk.opnav_fields(s, [0.0, 0.0, 0.0], bsk.Mount())
    assert (f["valid"], f["faultDetected"], f["timeTag"]) == (0, 0, 3.0)
    assert f["r_BN_N"] == [0.0] * 3 and f["covar_N"] == [0.0] * 9
    assert bsk.navatt_fields(s, bsk.Mount())["sigma_BN"] == [0.0] * 3


def test_nominal_covariance_is_range_along_the_line_of_sight_and_angle_across():
    """At 50 m on the LRT: sigma_r = 1e-4 + 6e-6 * 2500 = 0.0151 m along the line of
    sight, 50 m * 1e-5 rad = 0.5 mm across it."""
    u = np.array([3.0, 4.0, 0.0]) / 5.0
    s = bsk.Solution(True, 0.0, 0.0, "track", role="lrt", t_sensor=50.0 * u)
    P = bsk.nominal_covariance(s)
    assert u @ P @ u == pytest.approx(0.0151**2, rel=TOL["roundoff_long"])
    for w in (np.array([-4.0, 3.0, 0.0]) / 5.0, np.array([0.0, 0.0, 1.0])):
        assert w @ P @ w == pytest.approx(5e-4**2, rel=TOL["roundoff_long"])
        # zero, to rounding at the scale of the largest variance
        assert w @ P @ u == pytest.approx(0.0, abs=TOL["roundoff_chain"] * 0.0151**2)


def test_select_target_prefers_the_srt_below_10_m():
    def track(srt_range, lrt_range):
        rows = np.zeros((2, 11))
        for i, r in enumerate((srt_range, lrt_range)):
            if r is not None:
                rows[i, :3] = (1, 1, r)
                rows[i, 8] = 1.0  # q4
        return msg.TrackResponse(time=1.0, targets=rows)

    assert bsk.select_target(track(8.0, 8.1))[0] == "srt"
    assert bsk.select_target(track(12.0, 12.1))[0] == "lrt"
    assert bsk.select_target(track(12.0, None))[0] == "srt"
    assert bsk.select_target(track(None, 40.0))[0] == "lrt"
    assert bsk.select_target(track(None, None)) is None


# -- the sensor on a simulation's clock (no Basilisk) ---------------------------------------


def test_the_adapter_steps_the_sensor_on_its_own_clock():
    """A task at 20 Hz on a still V-bar scene (the target 18.7 m away): the sensor images at
    every call in Acquisition's 0.2 s and Track's 0.1 s and not between; it reports Track
    solutions at 5 Hz, each tagged half a cycle before the step that produced it, within
    1 cm and 0.2 deg of the truth."""
    chaser, target, sm, tm = _v_bar_scene(Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix())
    adapter = bsk.SensorAdapter(bsk.in_process_client("drawn"), sm, tm)
    reports, stepped_at = [], []
    for k in range(61):  # 0 to 3 s
        t = 0.05 * k
        due = adapter.due(t)
        steps = adapter.steps
        s = adapter.update(t, chaser, target)
        assert adapter.steps == steps + due
        if due:
            stepped_at.append(round(t, 9))
        if s is not None and s.valid:
            reports.append((round(t, 9), s))
    # Acquisition at 0 (a 0.2 s cycle), then Track every 0.1 s
    assert stepped_at == [0.0, *[round(0.2 + 0.1 * i, 9) for i in range(29)]]
    assert adapter.mode == "track" and len(reports) >= 12
    times = [t for t, _ in reports]
    np.testing.assert_allclose(np.diff(times), 0.2, atol=TOL["clock_s"])
    R, t_truth = adapter.truth
    for t, s in reports:
        assert s.time_s == pytest.approx(t - 0.05, abs=TOL["clock_s"])
        assert np.linalg.norm(s.t_sensor - t_truth) < 0.01
        angle = Rotation.from_matrix(s.R_sensor_target @ R.T).magnitude()
        assert np.degrees(angle) < 0.2


@pytest.mark.parametrize("dt", [0.03, 0.04, 0.07])
def test_a_task_whose_period_does_not_divide_the_cycle_keeps_the_sensors_rate(dt):
    """A task at a period that does not divide 0.1 s: the sensor is stepped on the first
    call at or after each exposure of its own grid (0.1 s in Track), so over 4 s it images
    at 10 Hz on average (not once per rounded-up gap), and each Track solution is tagged
    at the middle of the two calls whose exposures it averages."""
    chaser, target, sm, tm = _v_bar_scene(np.eye(3))
    adapter = bsk.SensorAdapter(bsk.in_process_client("drawn"), sm, tm)
    stepped, reports = [], []
    for k in range(round(4.0 / dt) + 1):
        t = k * dt
        due = adapter.due(t)
        s = adapter.update(t, chaser, target)
        if due:
            stepped.append(t)
        if s is not None and s.valid:
            reports.append((t, s))
    track = [t for t in stepped if t >= 1.0]  # in Track by then
    rate = (len(track) - 1) / (track[-1] - track[0])
    assert rate == pytest.approx(10.0, rel=TOL["task_rate_rel"])
    assert np.diff(track).max() < 0.1 + dt + 1e-9  # never more than one task period late
    assert len(reports) >= 12
    for t, s in reports:
        before = max(x for x in stepped if x < t - 1e-9)
        assert s.time_s == pytest.approx(0.5 * (before + t), abs=TOL["clock_s"])


def test_the_adapter_does_not_image_a_target_behind_the_sensor():
    """The chaser ahead of the target (its sensor looking away): each call only commands
    (no exposure, the sensor's clock still), and nothing valid is reported."""
    chaser, target, sm, tm = _v_bar_scene(np.eye(3), chaser_y=+20.0)
    client = bsk.in_process_client("drawn")
    adapter = bsk.SensorAdapter(client, sm, tm)
    for k in range(5):
        s = adapter.update(0.1 * k, chaser, target)
        assert s is None or not s.valid
    assert adapter.steps == 5 and adapter.truth[1][0] < 0
    assert client.step().time_s == 0.0


def test_the_module_needs_basilisk_only_when_used():
    """avgsim.interfaces.basilisk imports without Basilisk; AvgsimSensorModule is a SysModel where
    Basilisk is installed and an ImportError naming 'pip install bsk' where it is not."""
    if importlib.util.find_spec("Basilisk") is None:
        with pytest.raises(ImportError, match="pip install bsk"):
            _ = bsk.AvgsimSensorModule
    else:
        from Basilisk.architecture import sysModel

        assert issubclass(bsk.AvgsimSensorModule, sysModel.SysModel)
    with pytest.raises(AttributeError):
        _ = bsk.NoSuchThing
