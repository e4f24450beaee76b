"""Rendered target -> imager -> flight pipeline -> pose, against the pose it was rendered at.

Pose errors are held to the Cramer-Rao bound of the measured centroid noise of rendered spots
(CENTROID_SIGMA_PX, 0.025 px per axis and exposure: docs/approach.md, "The Cramer-Rao
columns"), about the pose the spots show: a solid cube's apparent reflection point lies
apparent_depth() behind its front face (paraxial refraction: L / n; test_cornercube checks
the same point's sideways shift, L cos(theta) tan(theta_r)), so the spots are those of the
target shifted that far along its axis.
"""

import math

import numpy as np
import pytest

from avgsim.calibration.approach import CENTROID_SIGMA_PX
from avgsim.optics import filter_transmittance
from avgsim.optics.camera import CameraModel
from avgsim.optics.imager import ImagerModel
from avgsim.pipeline import (
    ImagerCalibration,
    group_spots,
    inverse_perspective,
    line_segments,
    load_target,
    matrix_from_euler_pyr,
    xy_to_azel,
)
from avgsim.render import render_image
from avgsim.render.build import scene_from_specs
from avgsim.scenes import CornerCube, disc_emitter, laser_radiance, target_meshes
from avgsim.scenes.cornercube import BEZEL
from helpers import TOL, assert_within_crlb, pose_bound, rotation_angle

# Fused silica at 850 nm (Malitson 1965 Sellmeier; also test_tilt).
N_FUSED_SILICA_850 = 1.4525


def apparent_depth(target):
    """How far behind its front-face centre a solid cube of ``target``'s clear aperture
    seems to reflect, metres: the cube's depth sqrt(2) R (1 + bezel) over n (near normal
    incidence; at the tilts here, up to ~11 deg, the exact L cos(theta) tan(theta_r) /
    sin(theta) is within 1% of it, 0.2 mm)."""
    return math.sqrt(2.0) * 0.5 * target.reflector_diameter * (1 + BEZEL) / N_FUSED_SILICA_850


@pytest.mark.slow
def test_rendered_oe_lrt_at_30_m_gives_its_pose():
    """The OE-like LRT of the pipeline's Target Matrix, built as metal-backed fused-silica
    cubes (front-face spread alpha 0.06, filter window), lit by a 1 W laser 3 cm beside the
    lens, rendered in ROIs at both bands, turned into an 8-bit pair by the imager (peak at
    80% of full well), then segments, spots, eqs 3-5 and the closed-form inverse
    perspective checked by the fourth reflector."""
    target = load_target("oe_lrt")
    cam = CameraModel.pinhole(3643.0, f_number=2.8, focus_distance=30.0)
    R_st = matrix_from_euler_pyr(0.03, -0.02, 0.4)  # target attitude in the sensor frame
    t_s = np.array([30.0, 0.6, -0.1])  # target origin in the sensor frame, metres
    R_ws, t_ws = R_st.T, -R_st.T @ t_s  # the world is the target frame
    q_true = cam.project(target.p_target @ R_st.T + t_s)
    rois = [
        (round(float(x)) - 5, round(float(y)) - 5, round(float(x)) + 5, round(float(y)) + 5)
        for x, y in q_true
    ]
    layers = {}
    for band in (850.0, 808.0):
        cube = CornerCube(
            0.01,
            kind="solid_metal",
            metal="Al",
            spread_alpha=0.06,
            band_nm=band,
            window_transmittance=float(filter_transmittance(band)),
        )
        laser = disc_emitter(
            "laser",
            t_ws + R_ws @ [0.0, 0.03, 0.0],
            R_ws @ [1.0, 0.0, 0.0],
            0.005,
            laser_radiance(1.0, 0.005, 0.14),
        )
        scene = scene_from_specs(
            target_meshes(target, cube, np.eye(3), np.zeros(3)) + [laser],
            integrator={"type": "path", "max_depth": 8},
        )
        layers[f"laser.{band:g}"] = render_image(
            scene, cam, R_world_sensor=R_ws, t_world_sensor=t_ws, spp=512, seed=3, rois=rois
        )
    imager = ImagerModel()
    peak_e = imager.signal_electrons(layers["laser.850"], 850.0, 1.0, cam).max()
    exposure = 0.8 * imager.full_well / peak_e
    fg, bg = imager.frame_pair(
        layers, cam, fg_power_w=1.0, bg_power_w=1.0, exposure_s=exposure, seed=5
    )
    assert 150 < fg.max() < 255 and bg.max() < 10  # the filter keeps 808 nm out

    spots = group_spots(line_segments(fg, bg, 12))
    assert spots.size == 4
    # the spots are the reflectors' apparent points: the target moved back along its axis
    # (target -X faces the sensor) by the apparent depth
    t_seen = t_s + R_st @ [apparent_depth(target), 0.0, 0.0]
    q_seen = cam.project(target.p_target @ R_st.T + t_seen)
    nearest = [
        int(np.argmin(np.hypot(spots["x_centroid"] - x, spots["y_centroid"] - y)))
        for x, y in q_seen
    ]
    err = np.hypot(
        spots["x_centroid"][nearest] - q_seen[:, 0], spots["y_centroid"][nearest] - q_seen[:, 1]
    )
    # a 2-D Gaussian error of sigma per axis exceeds 5 sigma with probability exp(-12.5)
    assert err.max() < TOL["crlb_k"] * CENTROID_SIGMA_PX, err
    az, el = xy_to_azel(spots["x_centroid"], spots["y_centroid"], ImagerCalibration(fl=3643.0))
    ae = np.stack([az, el], -1)[nearest]
    sol = inverse_perspective(
        ae[[3, 0, 1]],
        target.p_target[[3, 0, 1]],
        method="closed_form",
        check=(ae[2], target.p_target[2]),
    )
    # one exposure: the bound of the solved triple 4-1-2 at the measured noise
    sigma_range, sigma_rotation = pose_bound(
        target, R_st, t_seen, CENTROID_SIGMA_PX / 3643.0, triples=[[3, 0, 1]]
    )
    assert abs(sol.range - np.linalg.norm(t_seen)) <= TOL["crlb_k"] * sigma_range
    assert rotation_angle(sol.R_sensor_target, R_st) <= TOL["crlb_k"] * sigma_rotation


@pytest.mark.slow
def test_closed_loop_approach_through_the_hand_over_on_the_demo_scene(tmp_path):
    """The main job, short: 40 -> 6 m in 3 s (30 cycles) on the demo's scene (metal-backed
    cubes, MLI spacecraft face, sun at 45 deg phase), from Standby with a range estimate
    10% long. Every Track pose against the Cramer-Rao bound of its cycle at the measured
    noise (helpers.TOL: 5 sigma per cycle, a chi-square over the run), about the pose the
    spots show (the pair's harmonic-mean range; the cubes' apparent depth, unless the ILOAD
    corrects it, as the shipped one does: docs/distortion.md); no confident
    wrong pose; Pattern Confidence as the seed 002 rules give it on this trajectory; the LRT
    tracked at long range and the SRT after the hand-over."""
    from avgsim.calibration import run_approach
    from avgsim.pipeline.iload import default_iload
    from avgsim.pipeline.sensor import Sensor
    from avgsim.sim import approach
    from avgsim.sim.config import ApproachConfig

    il = default_iload()
    tr = approach(40.0, 6.0, 3.0, seed=4)
    cfg = ApproachConfig(seed=4)
    result = run_approach(tr, cfg.frame_source(il), Sensor(il), range_estimate=44.0, out=tmp_path)
    rows = result.rows
    assert rows[0]["mode"] == "acquisition" and rows[0]["found"] == 1
    assert all(r["mode"] == "track" for r in rows[1:])
    posed = [i for i, r in enumerate(rows) if np.isfinite(r["range_est_m"])]
    # Acquisition's one 5 Hz cycle (0.2 s), then Track's 10 Hz cycles to the end at 3 s,
    # solved in pairs: (3.0 - 0.2) / 0.1 / 2 = 14 poses
    assert len(posed) == 14
    assert sum(r["wrong_pose"] for r in rows) == 0
    range_z, attitude_z = [], []
    for i in posed:
        r = rows[i]
        target = getattr(il, r["target"])
        R, t = tr(r["epoch_s"])
        # the pair's Az/El average measures the harmonic mean of its two exposures' ranges
        # (angles go as 1 / range); the cubes' lenses spread the return about the chief
        # ray, which they do not deviate, so the apparent point is the lens-less cube's
        r1, r2 = tr.range(rows[i - 1]["time_s"]), tr.range(r["time_s"])
        axis_along_los = R[:, 0] @ t / np.linalg.norm(t)
        seen = 2.0 / (1.0 / r1 + 1.0 / r2)
        if target.apparent_depth_m == 0:  # an ILOAD without the corner-cube correction
            seen += apparent_depth(target) * axis_along_los
        sigma = CENTROID_SIGMA_PX / np.sqrt(2.0) / il.imager.fl  # two exposures averaged
        sigma_range, sigma_rotation = pose_bound(target, R, t, sigma)
        range_z.append((r["range_est_m"] - seen) / sigma_range)
        attitude_z.append(np.radians(r["attitude_error_deg"]) / sigma_rotation)
    assert_within_crlb(range_z, attitude_z)
    lrt = [rows[i]["range_true_m"] for i in posed if rows[i]["target"] == "lrt"]
    srt = [rows[i]["range_true_m"] for i in posed if rows[i]["target"] == "srt"]
    # the LRT carries the long range; the SRT takes over before the LRT leaves the field
    # of view (its reflectors sit 0.45-1.3 m off the target origin) and tracks to the end
    assert max(lrt) > 30.0 and min(srt) < 7.0 and max(srt) < min(lrt) + 3.0
    assert rows[posed[-1]]["target"] == "srt"
    # Pattern Confidence (seed 002): il.confidence_cycles consecutive good 10 Hz cycles,
    # a good cycle being one whose reflectors moved at most TBAV (per axis) since the last.
    # From the truth: the LRT is confident once it has 5 such cycles and until its outer
    # reflectors pass TBAV (2 deg/s, near 21 m here); the SRT's, 0.1 m from the origin,
    # stay under 0.5 deg/s, and it is tracked from the hand-over (range < 30 m, cycle <= 6)
    # 10 cycles before it is first reported: every SRT pose is confident.
    n_good = il.confidence_cycles
    for i in posed:
        r = rows[i]
        if r["target"] == "srt":
            assert r["confidence"] == 1, r
            continue
        rates = [
            max_azel_rate(il.lrt, tr, rows[j - 1]["time_s"], rows[j]["time_s"])
            for j in range(max(i - n_good + 1, 1), i + 1)
        ]
        if i >= n_good and max(rates) <= 0.95 * il.tbav_rad_s:
            assert r["confidence"] == 1, (r, rates)
        if i < n_good or max(rates) >= 1.05 * il.tbav_rad_s:
            assert r["confidence"] == 0, (r, rates)
    for name in ("cycles.csv", "cycles.parquet", "errors.png", "spots.png", "timing.json"):
        assert (tmp_path / name).is_file(), name


def max_azel_rate(target, tr, t0, t1):
    """The largest per-axis Az/El change of ``target``'s reflectors between exposures at t0
    and t1 over the Track period (0.1 s: what the sensor divides by, so the first Track
    cycle, 0.2 s after Acquisition's, sees twice the rate), rad/s, from the truth (sensor
    frame: az = atan2(y, x), el = asin(-z / |v|))."""

    def azel(time):
        R, t = tr(time)
        v = target.p_target @ R.T + t
        el = np.arcsin(-v[:, 2] / np.linalg.norm(v, axis=1))
        return np.stack([np.arctan2(v[:, 1], v[:, 0]), el])

    return float(np.max(np.abs(azel(t1) - azel(t0))) / 0.1)
