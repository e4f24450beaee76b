"""A seeded subset of the sequence fault campaign (the full one: `avgsim campaign`,
docs/flight-sensor.md): every fault class on both target sets, 5 s approaches (the full
campaign's are 10 s), ~900 drawn frames, every confident pose checked against the
trajectory's truth."""

import math

import numpy as np
import pytest

from avgsim.calibration.campaign import (
    FAULTS,
    OUTPUTS,
    TARGET_SETS,
    campaign_table,
    campaign_task,
    run_campaign,
)
from avgsim.sim.truth import pose_wrong

SUBSET_S = 5.0


@pytest.fixture(scope="module")
def subset(tmp_path_factory):
    """Two approaches per fault class, for the tests below (their xdist group keeps them on
    one worker, which runs the campaign once)."""
    out = tmp_path_factory.mktemp("campaign")
    return out, run_campaign(out, 2 * len(FAULTS), seed=7, duration_s=SUBSET_S, workers=0)


SUBSET = pytest.mark.xdist_group("campaign_subset")


@pytest.mark.slow
@SUBSET
def test_no_confident_pose_is_wrong_under_any_fault(subset):
    _, ds = subset
    assert set(ds["fault_name"].values) == set(FAULTS)  # every class ran
    assert int(ds["frames"].sum()) > 700
    assert int(ds["confident_wrong"].sum()) == 0
    # not vacuous: most approaches reach Pattern Confidence; and, from the largest errors
    # of any confident pose (not from the campaign's count), none is a wrong pose
    confident = np.isfinite(ds["first_confident_s"].values)
    assert confident.sum() >= 0.6 * ds.sizes["case"]
    largest = float(ds["max_range_error_rel"].max()), float(ds["max_attitude_error_deg"].max())
    assert not pose_wrong(*largest), largest


@pytest.mark.slow
@SUBSET
def test_the_summary_names_every_fault_and_the_run_resumes(subset):
    out, ds = subset
    text = (out / "summary.md").read_text()
    for name in FAULTS:
        assert f"| {name} |" in text
    # resumed: nothing to do
    again = run_campaign(out, 2 * len(FAULTS), seed=7, duration_s=SUBSET_S, workers=0)
    for k in OUTPUTS:
        np.testing.assert_array_equal(again[k].values, ds[k].values)


@pytest.mark.slow
def test_same_seed_same_approach_and_faults_change_it():
    a = campaign_task(4, seed=123, duration_s=SUBSET_S)  # a dropout
    assert a == campaign_task(4, seed=123, duration_s=SUBSET_S)
    assert FAULTS[int(a["fault"])] == "dropout"
    b = campaign_task(0, seed=123, duration_s=SUBSET_S)  # same draws, no fault
    assert b["fault"] == 0 and b["target_set"] == a["target_set"]
    assert b["start_range_m"] == a["start_range_m"]
    # a dropout can only cost confidence, and it is recovered from (or the run ended in it)
    assert a["confident_rows"] <= b["confident_rows"]
    assert math.isnan(a["reacquire_s"]) or 0 <= a["reacquire_s"] < math.inf


def test_table_counts_by_hand():
    import xarray as xr

    n = 4
    data = {k: ("case", np.zeros(n)) for k in OUTPUTS}
    ds = xr.Dataset(data, coords={"case": np.arange(n)})
    ds["fault"][:] = [4, 4, 0, 0]
    ds["target_set"][:] = [0, 0, 0, 1]
    ds["frames"][:] = [100, 50, 10, 10]
    ds["acquisition_s"][:] = [8.0, 2.0, 2.0, 0.0]
    ds["track_s"][:] = [6.0, 4.0, 0.0, 1.0]
    ds["found_rows"][:] = [30, 20, 0, 5]
    ds["confident_rows"][:] = [15, 5, 0, 5]
    ds["first_confident_s"][:] = [0.6, 0.8, np.nan, 0.6]
    ds["reacquire_s"][:] = [0.2, np.inf, np.nan, np.nan]
    lines = campaign_table(ds).splitlines()
    dropout = next(line for line in lines if line.startswith("| dropout | oe |"))
    # 150 frames, none wrong: below 1 - 0.05^(1/150) per frame at 95%; 20 of 50 found rows
    # confident; Acquisition 10 s of 20, Track 10 s of 20
    bound = 1 - 0.05 ** (1 / 150)
    assert f"| 2 | 150 | 0 (< {bound:.1e}) | 0.40 |" in dropout and "(1 never)" in dropout
    assert "| 0.7 / 0.8 (0 never) |" in dropout
    assert dropout.endswith("| 0.50 / 0.50 |")
    assert any(line.startswith(f"| none | {TARGET_SETS[1]} | 1 |") for line in lines)
