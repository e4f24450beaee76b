"""The rendered frame source in the flight sensor's loop: acquisition and track on rendered
frames, against the trajectory's truth."""

import numpy as np
import pytest

from avgsim.calibration import approach
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import matrix_from_quaternion
from avgsim.pipeline.azel import azel_to_xy
from avgsim.pipeline.iload import default_iload
from avgsim.pipeline.pose import predict_azel
from avgsim.pipeline.sensor import Sensor
from avgsim.render.source import RenderedFrameSource, iload_geometry
from avgsim.scenes import CornerCube

IL = default_iload()
CUBE = CornerCube(0.01, kind="solid_metal", spread_alpha=0.06)


@pytest.fixture(scope="module")
def loop():
    tr = approach(30.0, 27.0, 1.5, seed=1)
    src = RenderedFrameSource(iload_geometry(IL, CUBE), IL, tr, seed=1)
    s = Sensor(IL)
    s.command(msg.AcquisitionCommand(range_estimate=32.0))  # 7% off, as a host would give
    rows = []
    while s.time < 1.2:
        req = s.request()
        for r in s.step(*src(req)):
            rows.append((req.time, s.mode, r))
    return tr, rows


def test_rendered_frames_are_acquired_and_tracked(loop):
    tr, rows = loop
    acq = [r for _, _, r in rows if isinstance(r, msg.AcquisitionResponse)]
    track = [(t, r) for t, _, r in rows if isinstance(r, msg.TrackResponse)]
    assert acq and acq[0].lrt_found  # the first full frame finds the LRT
    assert len(track) >= 4
    assert track[-1][1].targets[1, 1] == 1  # Pattern Confidence
    for t, r in track:
        lrt = r.targets[1]
        assert lrt[0] == 1
        R_true, t_true = tr(t)
        # range and attitude against the truth: 1% and 1 deg (issue bound), both far tighter
        assert abs(lrt[2] - np.linalg.norm(t_true)) < 0.01 * np.linalg.norm(t_true)
        R_est = matrix_from_quaternion(lrt[5:9])
        angle = np.arccos(np.clip((np.trace(R_est @ R_true.T) - 1) / 2, -1, 1))
        assert np.degrees(angle) < 1.0


def test_spot_boxes_hold_every_reflector_and_respect_rois():
    tr = approach(30.0, 27.0, 1.5, seed=1)
    src = RenderedFrameSource(iload_geometry(IL, CUBE), IL, tr)
    R, t = tr(0.3)
    boxes = src.spot_boxes(R, t)
    for role in ("srt", "lrt"):
        x, y = azel_to_xy(*predict_azel(R, t, getattr(IL, role).p_target), IL.imager)
        for xi, yi in zip(x, y, strict=True):
            assert any(b[0] < xi < b[2] and b[1] < yi < b[3] for b in boxes)
    roi = (boxes[0][0] + 2, boxes[0][1], boxes[0][2] + 40, boxes[0][3] + 40)
    clipped = src.spot_boxes(R, t, rois=[roi])
    assert clipped and all(roi[0] <= b[0] and b[2] <= roi[2] for b in clipped)
    assert all(roi[1] <= b[1] and b[3] <= roi[3] for b in clipped)
