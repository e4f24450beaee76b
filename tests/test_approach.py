"""The approach runner on drawn spots (fast): determinism, interruption, the table's truth."""

import csv

import numpy as np
import pytest

from avgsim.calibration.approach import COLUMNS, run_approach
from avgsim.pipeline import messages as msg
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.sim import approach
from helpers import (
    TOL,
    assert_within_crlb,
    drawn_spot_centroid_error,
    pose_bound,
    posed,
    spot_iload,
)

IL = spot_iload()  # drawn spots: the OCT that suits them


def fly(seed, out=None, **kw):
    tr = approach(60.0, 20.0, 3.0, seed=seed)
    src = posed(SpotFrameSource(IL, seed=seed), tr)
    return tr, run_approach(tr, src, Sensor(IL), out=out, **kw)


@pytest.mark.slow
def test_same_seed_same_table(tmp_path):
    _, a = fly(3, tmp_path / "a")
    fly(3, tmp_path / "b")
    assert (tmp_path / "a" / "cycles.csv").read_text() == (
        tmp_path / "b" / "cycles.csv"
    ).read_text()
    est = a.column("range_est_m")
    assert np.isfinite(est).sum() > 5  # it tracked


def pair_range(tr, rows, i):
    """The range a Track pose of row i estimates: the sensor averages the Az/El of the pair's
    two exposures (rows i - 1 and i), and an angle between reflectors goes as 1 / range, so
    the pair measures the harmonic mean of the two ranges (to second order in the angles):
    short of the mid-epoch range by (half the change)^2 / range, up to 0.9 CRLB here."""
    r1, r2 = tr.range(rows[i - 1]["time_s"]), tr.range(rows[i]["time_s"])
    return 2.0 / (1.0 / r1 + 1.0 / r2)


@pytest.mark.slow
def test_estimates_follow_the_truth_and_none_is_confidently_wrong():
    """Every Track pose against the Cramer-Rao bound of its cycle (helpers.TOL: 5 sigma per
    cycle, a chi-square over the run). The bound's centroid error is the drawn spots' own,
    by the delta method (helpers.drawn_spot_centroid_error: noise ~0.017 px, threshold bias
    0.010-0.018 px RMS at the 11-13 DN of 20-60 m); the flight solution attains the bound
    (test_crlb_row_is_the_spread_of_the_flight_solution_under_centroid_noise)."""
    tr, r = fly(5)
    rows = r.rows
    range_z, attitude_z = [], []
    for i, row in enumerate(rows):
        if not np.isfinite(row["range_est_m"]):
            continue
        # the threshold comes from the sensor's range estimate, the previous pair's
        # solution: at most 10% beyond the truth while closing at under 35%/s
        threshold = max(IL.settings(row["range_true_m"] * f).threshold_dn for f in (1.0, 1.1))
        noise_px, bias_px = drawn_spot_centroid_error(threshold)
        # per pair: the noise of two exposures averages, the bias (same spot) does not
        sigma_px = np.hypot(noise_px / np.sqrt(2.0), bias_px)
        R, t = tr(row["epoch_s"])
        sigma_range, sigma_rotation = pose_bound(
            getattr(IL, row["target"]), R, t, sigma_px / IL.imager.fl
        )
        range_z.append((row["range_est_m"] - pair_range(tr, rows, i)) / sigma_range)
        attitude_z.append(np.radians(row["attitude_error_deg"]) / sigma_rotation)
    # Acquisition's one 5 Hz cycle (0.2 s), then Track's 10 Hz cycles to the end at 3 s,
    # solved in pairs: (3.0 - 0.2) / 0.1 / 2 = 14 poses
    assert len(range_z) == 14
    assert_within_crlb(range_z, attitude_z)
    assert r.column("wrong_pose").sum() == 0
    assert r.column("time_s")[-1] <= tr.end


@pytest.mark.slow
def test_parquet_and_plots_hold_the_table(tmp_path):
    import pyarrow.parquet as pq

    _, r = fly(4, tmp_path)
    t = pq.read_table(tmp_path / "cycles.parquet")
    assert t.column_names == list(COLUMNS) and t.num_rows == len(r.rows)
    np.testing.assert_array_equal(t.column("range_est_m").to_numpy(), r.column("range_est_m"))
    assert t.column("mode").to_pylist() == list(r.column("mode"))
    for name in ("range.png", "errors.png", "modes.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_ctrl_c_leaves_a_valid_partial_table(tmp_path):
    def interrupt(cycle, t, mode):
        if cycle == 7:
            raise KeyboardInterrupt

    _, r = fly(2, tmp_path, progress=interrupt)
    assert r.interrupted and len(r.rows) == 7
    with open(tmp_path / "cycles.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 7 and tuple(table[0]) == COLUMNS
    assert not list(tmp_path.glob("*.part"))


def test_the_sensor_must_start_in_standby():
    tr = approach(60.0, 20.0, 3.0)
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=50.0))
    with pytest.raises(ValueError, match="standby"):
        run_approach(tr, posed(SpotFrameSource(IL), tr), s)


def test_band_statistics_by_hand():
    from avgsim.calibration.summary import band_statistics, summary_markdown

    def row(r, err, att, conf=1, wrong=0):
        return {
            "range_true_m": r,
            "range_error_m": err,
            "attitude_error_deg": att,
            "confidence": conf,
            "wrong_pose": wrong,
            "mode": "track",
        }

    rows = [row(20.0, 0.03, 0.1), row(25.0, -0.04, 0.2, wrong=1), row(50.0, np.nan, np.nan, 0)]
    a, b = band_statistics(rows)
    assert a["band_m"] == "10-30" and (a["cycles"], a["poses"], a["wrong"]) == (2, 2, 1)
    assert a["range_rms_m"] == pytest.approx(np.sqrt((0.03**2 + 0.04**2) / 2))
    assert a["range_max_pct"] == pytest.approx(100 * 0.04 / 25.0)
    assert a["attitude_max_deg"] == pytest.approx(0.2)
    assert b["band_m"] == "30-60" and b["poses"] == 0 and np.isnan(b["range_rms_m"])
    md = summary_markdown(rows, title="t", interrupted=True)
    assert "Interrupted" in md and "| 10-30 | 2 | 2 | 2 | 1 |" in md


def test_crlb_row_is_the_spread_of_the_flight_solution_under_centroid_noise():
    """Monte Carlo: SRT at 8 m, its flight triple solved by inverse_perspective from the
    true directions plus Gaussian pixel noise (sigma per axis and exposure, two exposures
    averaged). Exactly determined, the solution is efficient at this noise: its RMS errors
    must match crlb_row's bound (2,000 draws: the RMS is known to ~2%; 10% tolerance)."""
    from avgsim.calibration.approach import crlb_row
    from avgsim.pipeline.attitude import matrix_from_euler_pyr
    from avgsim.pipeline.azel import azel_to_xy, xy_to_azel
    from avgsim.pipeline.pose import PoseStatus, inverse_perspective, predict_azel

    R = matrix_from_euler_pyr(*np.radians([6.0, -4.0, 3.0]))
    t = np.array([8.0, 0.3, -0.2])
    sigma_px = 0.05
    bound = crlb_row(IL, "srt", R, t, sigma_px, bearing=True)
    tri = [0, 1, 3]
    p = IL.srt.p_target[tri]
    x, y = azel_to_xy(*predict_azel(R, t, p), IL.imager)
    rng = np.random.default_rng(11)
    n = 2000
    noise = rng.normal(0.0, sigma_px / np.sqrt(2.0), (n, 2, 3))  # pair-averaged
    az, el = xy_to_azel(x + noise[:, 0], y + noise[:, 1], IL.imager)
    sol = inverse_perspective(np.stack([az, el], -1), p, range_estimate=8.0)
    ok = sol.status == PoseStatus.OK
    assert ok.mean() > 0.99
    range_err = np.linalg.norm(sol.t_sensor[ok], axis=-1) - np.linalg.norm(t)
    cos = (np.einsum("nij,ij->n", sol.R_sensor_target[ok], R) - 1) / 2
    att_err = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert np.sqrt(np.mean(range_err**2)) == pytest.approx(
        bound["range_crlb_m"], rel=TOL["crlb_rms_mc_rel"]
    )
    assert np.sqrt(np.mean(att_err**2)) == pytest.approx(
        bound["attitude_crlb_deg"], rel=TOL["crlb_rms_mc_rel"]
    )
    # the direction to the target origin: the translation's error across the line of sight
    u = sol.t_sensor[ok] / np.linalg.norm(sol.t_sensor[ok], axis=-1, keepdims=True)
    bearing_err = np.degrees(np.arccos(np.clip(u @ (t / np.linalg.norm(t)), -1, 1)))
    assert np.sqrt(np.mean(bearing_err**2)) == pytest.approx(
        bound["bearing_crlb_deg"], rel=TOL["crlb_rms_mc_rel"]
    )
    # the LRT's bound is the smallest of its three triples, and scales with the noise
    lrt = crlb_row(IL, "lrt", R, 3 * t, sigma_px)
    assert crlb_row(IL, "lrt", R, 3 * t, 2 * sigma_px)["range_crlb_m"] == pytest.approx(
        2 * lrt["range_crlb_m"]
    )


def test_spot_crop_holds_every_lit_pixel_of_the_target():
    from avgsim.calibration.approach import spot_crop
    from avgsim.pipeline.azel import azel_to_xy
    from avgsim.pipeline.pose import predict_azel
    from avgsim.pipeline.synthetic import gaussian_spots

    tr = approach(40.0, 40.0, 1.0, seed=2)
    R, t = tr(0.0)
    x, y = azel_to_xy(*predict_azel(R, t, IL.lrt.p_target), IL.imager)
    img = gaussian_spots((IL.rows, IL.cols), x, y, sigma=1.2, total=2000.0)
    fg = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    bg = np.zeros_like(fg)
    crop = spot_crop(fg, bg, IL, "lrt", R, t)
    assert crop.shape[0] == crop.shape[1]
    assert int(crop.sum()) == int(fg.sum())  # nothing lit is left outside
    far = R, np.array([40.0, 40.0, 0.0])  # 45 deg off the boresight: out of the frame
    assert spot_crop(fg, bg, IL, "lrt", *far) is None
