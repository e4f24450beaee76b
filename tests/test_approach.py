"""The approach runner on drawn spots (fast): determinism, interruption, the table's truth."""

import csv

import numpy as np
import pytest

from avgsim.calibration import approach
from avgsim.calibration.loop import COLUMNS, run_approach
from avgsim.pipeline import messages as msg
from avgsim.pipeline.iload import default_iload
from avgsim.pipeline.sensor import Sensor
from avgsim.pipeline.synthetic import SpotFrameSource

IL = default_iload()


def fly(seed, out=None, **kw):
    tr = approach(60.0, 20.0, 3.0, seed=seed)
    src = SpotFrameSource(IL, tr, seed=seed)
    return tr, run_approach(tr, src, Sensor(IL), out=out, **kw)


def test_same_seed_same_table(tmp_path):
    _, a = fly(3, tmp_path / "a")
    fly(3, tmp_path / "b")
    assert (tmp_path / "a" / "cycles.csv").read_text() == (
        tmp_path / "b" / "cycles.csv"
    ).read_text()
    est = a.column("range_est_m")
    assert np.isfinite(est).sum() > 5  # it tracked


def test_estimates_follow_the_truth_and_none_is_confidently_wrong():
    tr, r = fly(5)
    ok = np.isfinite(r.column("range_est_m"))
    err = np.abs(r.column("range_error_m")[ok]) / r.column("range_true_m")[ok]
    assert err.max() < 0.003  # measured 0.1% (seeds 5, 6)
    assert r.column("attitude_error_deg")[ok].max() < 0.5  # measured 0.1-0.22 deg
    assert r.column("wrong_pose").sum() == 0
    assert r.column("time_s")[-1] <= tr.end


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
        run_approach(tr, SpotFrameSource(IL, tr), s)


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
