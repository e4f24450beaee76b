"""The corner-cube correction in the flight software (docs/distortion.md): ILOAD parameters
per target (apparent depth, glass index) in TOML and the binary image, and the Track
solution that moves each reflector to its apparent point. Observations are made with the
apparent-point model at a known pose (the renders' agreement with the model is
tests/test_tilt.py's); the corrected solution must return that pose, the uncorrected one
must not."""

import dataclasses
import struct
import zlib

import numpy as np
import pytest

from avgsim.pipeline.attitude import matrix_from_euler_pyr, rotation_angle
from avgsim.pipeline.iload import Iload, IloadError, default_iload, spot_iload
from avgsim.pipeline.pose import apparent_points, fan_offset, predict_azel
from avgsim.pipeline.track import solve_target
from avgsim.scenes import CornerCube
from helpers import TOL


def corrected(il, role, depth=None, n=None):
    """``il`` with ``role``'s correction (default: the renders' cube, k = 1; depth 0: off)."""
    depth = CUBE.depth if depth is None else depth
    n = (1.0 if depth == 0 else CUBE.n_glass) if n is None else n
    t = dataclasses.replace(getattr(il, role), apparent_depth_m=depth, refractive_index=n)
    return il.replace(**{role: t})


SHIPPED = default_iload()  # it flies the fitted corrections
CUBE = CornerCube(0.5 * SHIPPED.srt.reflector_diameter, kind="solid_metal")  # the renders'
IL = corrected(corrected(SHIPPED, "srt", 0.0), "lrt", 0.0).replace(centroid={})  # face centres


def test_the_correction_round_trips_and_version_2_images_still_load():
    il = corrected(corrected(IL, "srt"), "lrt", depth=0.02, n=1.5)
    assert Iload.from_toml(il.to_toml()) == il and Iload.from_bytes(il.to_bytes()) == il
    assert il != IL and "apparent_depth_m" not in IL.to_dict()["targets"]["srt"]
    # a version 2 image (before the correction existed): the same bytes less each target's
    # two doubles (and less version 4's count of centroid corrections), read with the
    # correction off
    body = bytearray(IL.to_bytes()[:-5])
    body[4:6] = struct.pack("<H", 2)
    v3 = struct.pack("<2d", 0.0, 1.0)
    assert body.count(v3) == 2
    v2 = bytes(body).replace(v3, b"")
    v2 += struct.pack("<I", zlib.crc32(v2) & 0xFFFFFFFF)
    assert Iload.from_bytes(v2) == IL
    for bad, message in (
        ({"apparent_depth_m": -0.01}, "apparent_depth_m is -0.01"),
        ({"apparent_depth_m": 0.02, "refractive_index": 0.5}, "refractive_index is 0.5"),
        ({"apparent_depth_m": True}, "apparent_depth_m"),
    ):
        d = IL.to_dict()
        d["targets"]["srt"] |= bad
        with pytest.raises(IloadError, match=message):
            Iload.from_dict(d)


def test_the_shipped_iload_flies_the_fitted_corrections():
    """k x the depth of the cubes as built (fitted k = 1.003 for the SRT, 0.994 for the
    LRT: within 1% of the model's own depth), fused silica's index."""
    for t in (SHIPPED.srt, SHIPPED.lrt):
        cube = CornerCube(0.5 * t.reflector_diameter, kind="solid_metal")
        assert t.apparent_depth_m == pytest.approx(cube.depth, rel=TOL["shipped_depth_rel"])
        assert t.refractive_index == pytest.approx(cube.n_glass, rel=TOL["roundoff_amplified"])


def test_apparent_points_lie_l_over_n_behind_the_face_at_normal_incidence():
    # on the boresight, the target facing the sensor: the vertex's image L / n deep
    # (Eckhardt's d(theta) -> L / n); off normal, d grows as cos(theta) tan(theta_r) / sin
    p = np.array([[0.0, 0.0, 0.0]])
    q = apparent_points(p, np.eye(3), np.array([10.0, 0.0, 0.0]), 0.02, 1.45)
    np.testing.assert_allclose(q, [[0.02 / 1.45, 0.0, 0.0]], rtol=TOL["roundoff_long"])
    theta = np.radians(25.0)
    R = matrix_from_euler_pyr(theta, 0.0, 0.0)
    t = np.array([10.0, 0.0, 0.0])
    sensor_in_target = -R.T @ t
    u = sensor_in_target / np.linalg.norm(sensor_in_target)
    th = np.arccos(-u[0])
    tr = np.arcsin(np.sin(th) / 1.45)
    d = 0.02 * np.cos(th) * np.tan(tr) / np.sin(th)
    np.testing.assert_allclose(
        apparent_points(p, R, t, 0.02, 1.45)[0, 0], d, rtol=TOL["roundoff_long"]
    )


def _rays_that_get_out(depth, n, radius, range_m, tilt_rad, points=801):
    """The centroid of a cube's active area for a point sensor at ``range_m`` on its
    tilted line of sight, by counting rays: a grid of entry points over the aperture, each
    with its own incidence (the tilt plus its position over the range), its own vertex
    projection L tan(theta_r), and its exit point 2 v - y kept where it lies in the
    aperture. The offset along Eckhardt's (against the tilt), metres."""
    g = np.linspace(-radius, radius, points)
    x, y = np.meshgrid(g, g)
    ax, ay = tilt_rad + x / range_m, y / range_m  # the incidence, a 2-vector
    th = np.hypot(ax, ay)
    tr = np.arcsin(np.sin(th) / n)
    s = np.where(th > 0, depth * np.tan(tr) / np.maximum(th, 1e-300), depth / n)
    # the vertex projects against the ray's travel: v = -L tan(theta_r) along the incidence
    ex, ey = -2 * s * ax - x, -2 * s * ay - y  # the exit point, 2 v - y
    m = (x**2 + y**2 <= radius**2) & (ex**2 + ey**2 <= radius**2)
    return -float(x[m].mean())  # along v


@pytest.mark.parametrize("range_m", [1.5, 3.0, 10.0])
@pytest.mark.parametrize("tilt_deg", [0.3, 2.0, 15.0])
def test_the_fan_of_rays_moves_the_active_area_beyond_eckhardts(range_m, tilt_deg):
    """pose.fan_offset (closed form, two circular segments) against a count of the rays
    that get out of the SRT's cube (25.4 mm, its depth and glass); within 2 um, where the
    excess over Eckhardt's offset is 13-130 um; and its limits."""
    cube = CornerCube(0.0127, kind="solid_metal")
    L, n, R = cube.depth, cube.n_glass, cube.radius
    th = np.radians(tilt_deg)
    tr = np.arcsin(np.sin(th) / n)
    v0 = L * np.tan(tr)
    eps = 2 * L * np.cos(th) / (n * np.cos(tr) ** 3 * range_m)
    counted = _rays_that_get_out(L, n, R, range_m, th)
    assert float(fan_offset(v0, R, eps)) == pytest.approx(counted, abs=2e-6)
    assert counted - v0 > 1e-5  # the excess the test is about, well above the tolerance
    # limits: no fan (parallel rays) is Eckhardt's; a disc inside the aperture its centre
    assert float(fan_offset(v0, R, 0.0)) == pytest.approx(v0, rel=1e-9)
    small = 0.25 * R * eps
    assert float(fan_offset(small, R, eps)) == pytest.approx(2 * small / (1 + eps), rel=1e-9)
    # the flight model: the lateral offset seen is the fan's (d sin(theta) = s cos(theta))
    p = np.zeros((1, 3))
    R_st = matrix_from_euler_pyr(th, 0.0, 0.0)
    t = np.array([range_m, 0.0, 0.0])
    d = apparent_points(p, R_st, t, L, n, radius=R)[0, 0]
    u = -R_st.T @ t
    th_seen = np.arccos(-u[0] / np.linalg.norm(u))
    tr_seen = np.arcsin(np.sin(th_seen) / n)
    eps_seen = 2 * L * np.cos(th_seen) / (n * np.cos(tr_seen) ** 3 * range_m)
    lateral = float(fan_offset(L * np.tan(tr_seen), R, eps_seen))
    assert d * np.sin(th_seen) == pytest.approx(lateral * np.cos(th_seen), rel=1e-9)


def test_the_fan_term_vanishes_far_away():
    """Where the spots image: the fan falls as 1 / D, under 3 um at the target at 100 m
    (1e-4 px), 10-150 um at 3 m (the SRT's cubes, 2-3 deg of tilt)."""
    target = SHIPPED.srt
    R_st = matrix_from_euler_pyr(np.radians(3.0), np.radians(-2.0), 0.0)
    for range_m, lo, hi in ((100.0, 0.0, 3e-6), (3.0, 1e-5, 1.5e-4)):
        t = np.array([range_m, 0.02, -0.01])
        args = (target.p_target, R_st, t, target.apparent_depth_m, target.refractive_index)
        fan = predict_azel(R_st, t, apparent_points(*args, radius=0.5 * target.reflector_diameter))
        plain = predict_azel(R_st, t, apparent_points(*args))
        shift = range_m * np.hypot(fan[0] - plain[0], fan[1] - plain[1]).max()
        assert lo <= shift < hi


@pytest.mark.parametrize("role, lo, hi", [("srt", 1.5, 30.0), ("lrt", 10.0, 200.0)])
def test_two_passes_from_the_apparent_points_converge(role, lo, hi):
    """track.APPARENT_POINT_PASSES: a third solve from the apparent points of the last pose
    moves the range by under 1e-7 of itself (3e-9 measured) on spots where the shipped
    ILOAD's apparent points image, at random poses, while the first moves it by more."""
    from avgsim.pipeline.pose import inverse_perspective
    from avgsim.pipeline.track import APPARENT_POINT_PASSES

    target = getattr(SHIPPED, role)
    tri = list(target.triples[0])
    chk = target.check_of(tri)
    rng = np.random.default_rng(7)
    first, last = 0.0, 0.0
    for _ in range(50):
        D = rng.uniform(lo, hi)
        R = matrix_from_euler_pyr(*np.radians(rng.uniform(-15.0, 15.0, 3)))
        t = np.array([D, *rng.uniform(-0.05, 0.05, 2) * D])
        ae = np.stack(predict_azel(R, t, target.apparent_points(R, t)), -1)

        def solve(p, ae=ae, D=D):
            s = inverse_perspective(ae[tri], p[tri], range_estimate=D, check=(ae[chk], p[chk]))
            return s.R_sensor_target, s.t_sensor

        pose = solve(target.p_target)
        ranges = [np.linalg.norm(pose[1])]
        for _ in range(APPARENT_POINT_PASSES + 1):
            pose = solve(target.apparent_points(*pose))
            ranges.append(np.linalg.norm(pose[1]))
        first = max(first, abs(ranges[1] - ranges[0]) / D)
        last = max(last, abs(ranges[-1] - ranges[-2]) / D)
    assert last < 1e-7 < first


@pytest.mark.parametrize(
    "il, role",
    [
        (IL, "srt"),  # four reflectors: the batched triples and their check
        (spot_iload("dart"), "srt"),  # three reflectors
    ],
)
@pytest.mark.parametrize("pyr_deg", [(20.0, 0.0, 10.0), (-5.0, 25.0, -40.0)])
def test_the_track_solution_removes_the_apparent_point_bias(il, role, pyr_deg):
    """Spots where the apparent points image (solid cubes of the renders' depth, tilted
    20-25 deg, 3 m away): the corrected solution returns the pose within 1e-6 m and
    1 urad; the face-centre solution is biased by millimetres (the bias the study shows)."""
    il_c = corrected(il, role)
    target = getattr(il_c, role)
    R = matrix_from_euler_pyr(*np.radians(pyr_deg))
    t = np.array([3.0, 0.05, -0.03])
    q = target.apparent_points(R, t)
    ae = np.stack(predict_azel(R, t, q), -1)
    solved = solve_target(il_c, role, ae, 3.0)
    assert solved is not None
    R_c, t_c = solved.R_sensor_target, solved.t_sensor
    assert np.linalg.norm(t_c - t) < 1e-6 and float(rotation_angle(R_c, R)) < 1e-6
    plain = solve_target(il, role, ae, 3.0)
    assert plain is not None and np.linalg.norm(plain.t_sensor - t) > 1e-3


@pytest.mark.slow
def test_the_cornercube_study_writes_the_fitted_correction(tmp_path):
    """The study's ILOAD carries k x the cube depth and the glass index on its target."""
    from avgsim.calibration.cube_distortion import distortion_study
    from avgsim.sim.config import ApproachConfig

    res = distortion_study(
        tmp_path, ranges=(3.0,), tilts_deg=(20.0,), tilt_azimuths_deg=(90.0,),
        config=ApproachConfig(sun=False, face="none", spp=1), workers=0,
    )  # fmt: skip
    written = Iload.from_toml(tmp_path / "iload_cornercube.toml")
    assert written == res.iload
    srt = written.srt
    assert srt.apparent_depth_m == pytest.approx(res.scale * CUBE.depth, rel=TOL["roundoff_long"])
    assert srt.refractive_index == pytest.approx(CUBE.n_glass) and written.lrt == SHIPPED.lrt
    assert "apparent depth" in (tmp_path / "summary.md").read_text()


def test_a_corrected_iload_uploads_through_maintenance_and_a_corrupt_one_is_refused():
    """The correction travels in the uploaded image: staged, activated by reset; the same
    image corrupted inside a target's correction is refused and the active ILOAD stays."""
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.sensor import Sensor

    new = corrected(corrected(IL, "srt"), "lrt", depth=0.0273).replace(name="calibrated")

    def upload(sensor, image, chunk=256):
        out = [sensor.command(msg.MaintenanceCommand())]
        for off in range(0, len(image), chunk):
            data = image[off : off + chunk]
            out.append(sensor.command(msg.UploadChunkCommand(offset=off, data=data)))
        end = msg.UploadEndCommand(length=len(image), crc32=zlib.crc32(image))
        return out + [sensor.command(end)]

    s = Sensor(IL)
    assert all(isinstance(r, msg.AckResponse) for r in upload(s, new.to_bytes()))
    assert isinstance(s.command(msg.ResetCommand(scope=0)), msg.AckResponse)
    assert s.iload == new and s.iload.srt.apparent_depth_m == CUBE.depth
    image = bytearray(IL.replace(name="bad").to_bytes())
    at = bytes(image).index(struct.pack("<2d", 0.0, 1.0))  # the SRT's correction
    image[at + 3] ^= 0x40
    s = Sensor(IL)
    r = upload(s, bytes(image))[-1]
    assert isinstance(r, msg.ErrorResponse) and "CRC-32 mismatch" in r.reason
    s.command(msg.ResetCommand(scope=1))
    assert s.iload == IL and s.staged is None
