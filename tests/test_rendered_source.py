"""The rendered frame source in the flight sensor's loop: acquisition and track on rendered
frames, against the trajectory's truth."""

import csv

import numpy as np
import pytest

from avgsim.calibration.approach import COLUMNS, run_approach
from avgsim.pipeline.azel import azel_to_xy
from avgsim.pipeline.frames import read_frame
from avgsim.pipeline.iload import default_iload
from avgsim.pipeline.pose import predict_azel
from avgsim.pipeline.sensor import Sensor
from avgsim.render import read_layers
from avgsim.scenes import CornerCube
from avgsim.sim import approach
from avgsim.sim.description import iload_geometry
from avgsim.sim.source import RenderedFrameSource
from avgsim.sim.truth import spot_boxes
from helpers import TOL

IL = default_iload()
CUBE = CornerCube(0.01, kind="solid_metal", spread_alpha=0.06)


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    out = tmp_path_factory.mktemp("approach")
    tr = approach(30.0, 27.0, 1.3, seed=1)
    src = RenderedFrameSource(iload_geometry(IL, CUBE), IL, seed=1, keep_layers=True)
    # the host's range estimate 7% off
    result = run_approach(tr, src, Sensor(IL), range_estimate=32.0, out=out, save_every=5)
    return tr, result, out


LOOP = pytest.mark.xdist_group("rendered_source_loop")


@pytest.mark.slow
@LOOP
def test_rendered_frames_are_acquired_and_tracked(loop):
    tr, result, _ = loop
    modes = result.column("mode")
    assert modes[0] == "acquisition" and result.rows[0]["found"] == 1  # first full frame
    track = [r for r in result.rows if r["target"] == "lrt"]
    assert len(track) >= 4 and track[-1]["confidence"] == 1  # Pattern Confidence
    for r in track:
        # an accuracy check, tighter than a wrong pose (which the table's wrong_pose
        # column counts by avgsim.sim.truth.pose_wrong): the bound
        assert abs(r["range_error_m"]) < TOL["track_range_rel"] * r["range_true_m"]
        assert r["attitude_error_deg"] < TOL["track_attitude_deg"]
        assert r["wrong_pose"] == 0
    # the truth in the table is the trajectory's
    t = result.column("epoch_s")
    np.testing.assert_allclose(result.column("range_true_m"), tr.range(t))


@pytest.mark.slow
@LOOP
def test_the_run_writes_its_table_frames_and_layers(loop):
    _, result, out = loop
    with open(out / "cycles.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(result.rows) and tuple(table[0]) == COLUMNS
    assert float(table[-1]["range_est_m"]) == pytest.approx(result.rows[-1]["range_est_m"])
    fg = read_frame(out / "frames" / "cycle00000_fg.png")
    assert fg.shape == (IL.rows, IL.cols) and fg.dtype == np.uint8
    layers, meta = read_layers(out / "frames" / "cycle00005.exr")
    assert {"laser.850", "laser.808"} <= set(layers) and meta["spp"] == 4


def test_spot_boxes_hold_every_reflector_and_respect_rois():
    tr = approach(30.0, 27.0, 1.5, seed=1)
    src = RenderedFrameSource(iload_geometry(IL, CUBE), IL)
    R, t = tr(0.3)
    boxes = spot_boxes(src.truth, R, t)
    for role in ("srt", "lrt"):
        x, y = azel_to_xy(*predict_azel(R, t, getattr(IL, role).p_target), IL.imager)
        for xi, yi in zip(x, y, strict=True):
            assert any(b[0] < xi < b[2] and b[1] < yi < b[3] for b in boxes)
    roi = (boxes[0][0] + 2, boxes[0][1], boxes[0][2] + 40, boxes[0][3] + 40)
    clipped = spot_boxes(src.truth, R, t, rois=[roi])
    assert clipped and all(roi[0] <= b[0] and b[2] <= roi[2] for b in clipped)
    assert all(roi[1] <= b[1] and b[3] <= roi[3] for b in clipped)
