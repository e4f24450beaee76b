"""Rendered target -> imager -> flight pipeline -> pose, against the pose it was rendered at."""

import numpy as np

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
        layers, cam, fg_power=1.0, bg_power=1.0, fg_exposure=exposure, seed=5
    )
    assert 150 < fg.max() < 255 and bg.max() < 10  # the filter keeps 808 nm out

    spots = group_spots(line_segments(fg, bg, 12))
    assert spots.size == 4
    nearest = [
        int(np.argmin(np.hypot(spots["x_centroid"] - x, spots["y_centroid"] - y)))
        for x, y in q_true
    ]
    err = np.hypot(
        spots["x_centroid"][nearest] - q_true[:, 0], spots["y_centroid"][nearest] - q_true[:, 1]
    )
    assert err.max() < 0.3  # pixels: render and imager noise, defocus, cube distortion
    az, el = xy_to_azel(spots["x_centroid"], spots["y_centroid"], ImagerCalibration(fl=3643.0))
    ae = np.stack([az, el], -1)[nearest]
    sol = inverse_perspective(
        ae[[3, 0, 1]],
        target.p_target[[3, 0, 1]],
        method="closed_form",
        check=(ae[2], target.p_target[2]),
    )
    assert abs(sol.range - np.linalg.norm(t_s)) < 0.005 * np.linalg.norm(t_s)
    angle = np.arccos(np.clip((np.trace(sol.R_sensor_target @ R_st.T) - 1) / 2, -1, 1))
    assert np.degrees(angle) < 0.5


def test_closed_loop_approach_through_the_hand_over_on_the_demo_scene(tmp_path):
    """The main job, short: 40 -> 6 m in 3 s (30 cycles) on the demo's scene (metal-backed
    cubes, MLI spacecraft face, sun at 45 deg phase), from Standby with a range estimate
    10% long. Bounds from the full demo's measurements (range <= 0.2%, attitude <= 0.37
    deg): range 0.5% and attitude 0.5 deg beyond 5 m; no confident wrong pose; the LRT
    tracked at long range and the SRT after the hand-over."""
    from avgsim.calibration import approach, run_approach
    from avgsim.calibration.config import ApproachConfig
    from avgsim.pipeline.iload import default_iload
    from avgsim.pipeline.sensor import Sensor

    il = default_iload()
    tr = approach(40.0, 6.0, 3.0, seed=4)
    cfg = ApproachConfig(seed=4)
    result = run_approach(
        tr, cfg.frame_source(il, tr), Sensor(il), range_estimate=44.0, out=tmp_path
    )
    rows = result.rows
    assert rows[0]["mode"] == "acquisition" and rows[0]["found"] == 1
    assert all(r["mode"] == "track" for r in rows[1:])
    posed = [r for r in rows if np.isfinite(r["range_est_m"])]
    assert len(posed) >= 14  # a pose every second 10 Hz cycle
    assert sum(r["wrong_pose"] for r in rows) == 0
    for r in posed:
        assert abs(r["range_error_m"]) <= 0.005 * r["range_true_m"], r
        assert r["attitude_error_deg"] <= 0.5, r
    lrt = [r["range_true_m"] for r in posed if r["target"] == "lrt"]
    srt = [r["range_true_m"] for r in posed if r["target"] == "srt"]
    # the LRT carries the long range; the SRT takes over before the LRT leaves the field
    # of view (its reflectors sit 0.45-1.3 m off the target origin) and tracks to the end
    assert max(lrt) > 30.0 and min(srt) < 7.0 and max(srt) < min(lrt) + 3.0
    assert posed[-1]["target"] == "srt"
    assert sum(r["confidence"] for r in posed) >= 8
    for name in ("cycles.csv", "cycles.parquet", "errors.png", "spots.png", "timing.json"):
        assert (tmp_path / name).is_file(), name
