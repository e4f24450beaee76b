"""group_spots against scipy.ndimage.label and OpenCV's connected components."""

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.pipeline import SEGMENT_DTYPE, SPOT_DTYPE, group_spots, line_segments
from helpers import reference_spots, spots_as_dict


def _sparse_frame(rng, shape, n_blobs, max_size):
    """Random blobs (rectangles and single pixels) that may touch, overlap or hit edges."""
    rows, cols = shape
    bg = rng.integers(0, 20, shape).astype(np.uint8)
    fg = bg.copy()
    for _ in range(n_blobs):
        h, w = rng.integers(1, max_size + 1, 2)
        y0 = rng.integers(-h + 1, rows)
        x0 = rng.integers(-w + 1, cols)
        ys = slice(max(y0, 0), min(y0 + h, rows))
        xs = slice(max(x0, 0), min(x0 + w, cols))
        fg[ys, xs] = np.clip(bg[ys, xs] + rng.integers(20, 200), 0, 255)
    return fg, bg


@st.composite
def sparse_frames(draw):
    rows = draw(st.integers(1, 48))
    cols = draw(st.integers(1, 48))
    n = draw(st.integers(0, 30))
    size = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    return _sparse_frame(np.random.default_rng(seed), (rows, cols), n, size)


@given(sparse_frames(), st.integers(0, 30))
def test_spots_match_ndimage_label(pair, threshold):
    fg, bg = pair
    spots = group_spots(line_segments(fg, bg, threshold))
    assert spots.dtype == SPOT_DTYPE
    assert spots_as_dict(spots) == reference_spots(fg, bg, threshold)
    assert len(spots_as_dict(spots)) == spots.size


@given(sparse_frames(), st.integers(0, 30))
def test_spots_match_opencv_connected_components(pair, threshold):
    fg, bg = pair
    spots = group_spots(line_segments(fg, bg, threshold))
    binary = (cv2.subtract(fg, bg) > threshold).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    assert spots.size == n - 1
    # OpenCV: left, top, width, height, area per component (label 0 is the background).
    ocv = sorted(
        (int(left), int(top), int(left + w - 1), int(top + h - 1), int(area))
        for left, top, w, h, area in stats[1:]
    )
    ours = sorted(
        (int(s["x_min"]), int(s["y_min"]), int(s["x_max"]), int(s["y_max"]), int(s["n_pixels"]))
        for s in spots
    )
    assert ours == ocv


@given(st.data())
def test_spots_inside_rois_match_masked_labelling(data):
    fg, bg = data.draw(sparse_frames())
    rows, cols = fg.shape
    rois = []
    for _ in range(data.draw(st.integers(0, 4))):
        x0 = data.draw(st.integers(0, cols - 1))
        y0 = data.draw(st.integers(0, rows - 1))
        rois.append(
            (x0, y0, data.draw(st.integers(x0, cols - 1)), data.draw(st.integers(y0, rows - 1)))
        )
    spots = group_spots(line_segments(fg, bg, 5, rois=rois))
    assert spots_as_dict(spots) == reference_spots(fg, bg, 5, rois=rois)


def test_diagonal_contact_joins_and_gaps_separate():
    fg = np.zeros((6, 6), np.uint8)
    fg[0, 0] = fg[1, 1] = fg[2, 2] = 10  # a diagonal chain: one spot
    fg[4, 0] = fg[4, 2] = 10  # a one-pixel gap in a row: two spots
    fg[0, 5] = fg[2, 5] = 10  # a one-row gap: two spots
    spots = group_spots(line_segments(fg, np.zeros_like(fg), 0))
    assert sorted(spots["n_pixels"].tolist()) == [1, 1, 1, 1, 3]


def test_u_shape_merges_late():
    # Two arms that meet only in the bottom row: union-find must merge labels met earlier.
    fg = np.zeros((5, 7), np.uint8)
    fg[0:4, 0] = 10
    fg[0:4, 6] = 10
    fg[4, 0:7] = 10
    fg[1, 3] = 99  # an island inside
    spots = group_spots(line_segments(fg, np.zeros_like(fg), 0))
    assert spots["n_pixels"].tolist() == [15, 1]
    assert spots[0][["x_min", "y_min", "x_max", "y_max"]].tolist() == (0, 0, 6, 4)


def test_order_is_decreasing_size_with_documented_ties():
    fg = np.zeros((10, 10), np.uint8)
    fg[0, 0:2] = 5  # N=2, sum 10
    fg[5, 5:7] = 9  # N=2, sum 18: ahead of the first
    fg[8, 0:3] = 1  # N=3: first
    fg[2, 8:10] = 5  # N=2, sum 10, but below-right of the first: after it
    spots = group_spots(line_segments(fg, np.zeros_like(fg), 0))
    assert spots[["n_pixels", "sum_i", "y_min", "x_min"]].tolist() == [
        (3, 3, 8, 0),
        (2, 18, 5, 5),
        (2, 10, 0, 0),
        (2, 10, 2, 8),
    ]


def test_segment_order_does_not_matter(rng):
    fg, bg = _sparse_frame(rng, (64, 64), 40, 5)
    seg = line_segments(fg, bg, 3)
    shuffled = seg[rng.permutation(seg.size)]
    np.testing.assert_array_equal(group_spots(shuffled), group_spots(seg))


def test_empty_segments_give_empty_spots():
    spots = group_spots(np.zeros(0, SEGMENT_DTYPE))
    assert spots.shape == (0,) and spots.dtype == SPOT_DTYPE


def test_rejects_overlapping_and_malformed_segments():
    seg = np.array([(0, 0, 3, 4, 6), (0, 2, 5, 4, 14)], SEGMENT_DTYPE)
    with pytest.raises(ValueError, match=r"group_spots\(\): segments overlap within a row"):
        group_spots(seg)
    with pytest.raises(ValueError, match="x_start > x_end"):
        group_spots(np.array([(0, 4, 3, 1, 1)], SEGMENT_DTYPE))
    with pytest.raises(TypeError, match=r"group_spots\(\): segments is ndarray"):
        group_spots(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="expected a 1-D array with fields"):
        group_spots(np.zeros(3, [("y", "i8"), ("x_start", "i8")]))
