"""line_segments against an independent run-length reference (np.diff of the lit mask)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from avgsim.pipeline import SEGMENT_DTYPE, line_segments
from helpers import reference_segments


def assert_segments_equal(got, want):
    assert got.dtype == SEGMENT_DTYPE
    assert got.dtype.names == ("y", "x_start", "x_end", "sum_i", "sum_xi")
    np.testing.assert_array_equal(got, want)


@st.composite
def frame_pairs(draw, max_side=40):
    rows = draw(st.integers(1, max_side))
    cols = draw(st.integers(1, max_side))
    density = draw(st.sampled_from([0.0, 0.02, 0.1, 0.5, 1.0]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    bg = rng.integers(0, 40, (rows, cols)).astype(np.uint8)
    lit = rng.random((rows, cols)) < density
    fg = np.where(lit, rng.integers(0, 256, (rows, cols)), bg).astype(np.uint8)
    threshold = draw(st.integers(0, 255))
    return fg, bg, threshold


@st.composite
def rectangles(draw, shape, max_n=5):
    rows, cols = shape
    out = []
    for _ in range(draw(st.integers(0, max_n))):
        x0 = draw(st.integers(0, cols - 1))
        y0 = draw(st.integers(0, rows - 1))
        x1 = draw(st.integers(x0, cols - 1))
        y1 = draw(st.integers(y0, rows - 1))
        out.append((x0, y0, x1, y1))
    return out


@given(frame_pairs())
def test_full_frame_matches_reference(pair):
    fg, bg, t = pair
    assert_segments_equal(line_segments(fg, bg, t), reference_segments(fg, bg, t))


@given(st.data())
def test_rois_match_reference(data):
    fg, bg, t = data.draw(frame_pairs())
    rois = data.draw(rectangles(fg.shape))
    assert_segments_equal(
        line_segments(fg, bg, t, rois=rois), reference_segments(fg, bg, t, rois=rois)
    )


@given(hnp.arrays(np.uint8, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_any_foreground_against_black_background(fg):
    bg = np.zeros_like(fg)
    assert_segments_equal(line_segments(fg, bg, 0), reference_segments(fg, bg, 0))


def test_lit_means_strictly_above_threshold():
    fg = np.array([[10, 11, 12, 200]], np.uint8)
    bg = np.array([[0, 0, 0, 250]], np.uint8)  # last pixel: negative difference, floored at 0
    seg = line_segments(fg, bg, 10)
    assert seg.tolist() == [(0, 1, 2, 23, 11 + 24)]
    assert line_segments(fg, bg, 255).size == 0
    assert line_segments(fg, bg, 0).tolist() == [(0, 0, 2, 33, 11 + 24)]


def test_fully_lit_1024_row_does_not_overflow():
    fg = np.full((3, 1024), 255, np.uint8)
    bg = np.zeros_like(fg)
    seg = line_segments(fg, bg, 0)
    assert seg.size == 3
    assert np.all(seg["sum_i"] == 255 * 1024)
    assert np.all(seg["sum_xi"] == 255 * (1023 * 1024 // 2))  # 255 * sum(0..1023)


def test_edges_corners_and_single_pixels():
    fg = np.zeros((6, 7), np.uint8)
    bg = np.zeros_like(fg)
    for y, x in [(0, 0), (0, 6), (5, 0), (5, 6), (2, 3)]:
        fg[y, x] = 50
    fg[3, :] = 9  # a full row
    seg = line_segments(fg, bg, 8)
    assert seg[["y", "x_start", "x_end"]].tolist() == [
        (0, 0, 0),
        (0, 6, 6),
        (2, 3, 3),
        (3, 0, 6),
        (5, 0, 0),
        (5, 6, 6),
    ]


def test_worst_case_segment_count_grows_the_buffer():
    # A checkerboard has a segment per lit pixel: far more than the initial buffer holds.
    fg = (np.indices((300, 300)).sum(0) % 2 * 100).astype(np.uint8)
    bg = np.zeros_like(fg)
    seg = line_segments(fg, bg, 50)
    assert seg.size == 300 * 150
    assert_segments_equal(seg, reference_segments(fg, bg, 50))


def test_empty_frame_gives_empty_result():
    fg = np.zeros((1024, 1024), np.uint8)
    seg = line_segments(fg, fg, 0)
    assert seg.shape == (0,) and seg.dtype == SEGMENT_DTYPE
    assert line_segments(fg, fg, 0, rois=[]).size == 0


def test_overlapping_and_touching_rois_process_each_pixel_once():
    fg = np.zeros((5, 20), np.uint8)
    fg[2, 2:18] = 7
    bg = np.zeros_like(fg)
    rois = [(0, 0, 9, 4), (5, 1, 12, 3), (13, 2, 19, 2)]  # overlap, then touch at 12|13
    assert line_segments(fg, bg, 0, rois=rois).tolist() == [
        (2, 2, 17, 16 * 7, 7 * sum(range(2, 18)))
    ]
    # A gap between rectangles cuts the run: pixels outside every ROI are not processed.
    cut = line_segments(fg, bg, 0, rois=[(0, 0, 5, 4), (10, 0, 19, 4)])
    assert cut[["x_start", "x_end"]].tolist() == [(2, 5), (10, 17)]


def test_views_and_non_contiguous_frames(rng):
    fg = rng.integers(0, 256, (64, 80)).astype(np.uint8)
    bg = rng.integers(0, 256, (64, 80)).astype(np.uint8)
    view_f, view_b = fg[::2, 1::3], bg[::2, 1::3]
    assert_segments_equal(line_segments(view_f, view_b, 30), reference_segments(view_f, view_b, 30))


def test_inputs_are_not_modified(rng):
    fg = rng.integers(0, 256, (16, 16)).astype(np.uint8)
    bg = rng.integers(0, 256, (16, 16)).astype(np.uint8)
    rois = np.array([[0, 0, 7, 7]])
    copies = fg.copy(), bg.copy(), rois.copy()
    line_segments(fg, bg, 3, rois=rois)
    for a, b in zip((fg, bg, rois), copies, strict=True):
        np.testing.assert_array_equal(a, b)


FRAME = np.zeros((4, 4), np.uint8)  # a valid frame, for the cases that spoil something else


def bad(error, match, *, fg=FRAME, bg=FRAME, threshold=5, rois=None):
    """A line_segments call that differs from a valid one where named, and its error."""
    return fg, bg, threshold, rois, error, match


@pytest.mark.parametrize(
    ("fg", "bg", "threshold", "rois", "error", "match"),
    [
        bad(TypeError, "fg has dtype float64", fg=np.zeros((4, 4))),
        bad(TypeError, "fg is list", fg=[[1, 2]], bg=np.zeros((1, 2), np.uint8)),
        bad(
            ValueError, r"fg has shape \(4, 4\) but bg has \(4, 5\)", bg=np.zeros((4, 5), np.uint8)
        ),
        bad(
            ValueError,
            "expected a 2-D frame",
            fg=np.zeros((2, 4, 4), np.uint8),
            bg=np.zeros((2, 4, 4), np.uint8),
        ),
        bad(ValueError, "non-empty", fg=np.zeros((0, 4), np.uint8), bg=np.zeros((0, 4), np.uint8)),
        bad(ValueError, r"threshold is 256; expected an integer in \[0, 255\]", threshold=256),
        bad(ValueError, "threshold", threshold=-1),
        bad(TypeError, "threshold is float", threshold=5.5),
        bad(TypeError, "threshold", threshold=True),
        bad(
            ValueError,
            r"rois\[0\] = \(0, 0, 4, 3\) lies outside the 4x4 frame",
            rois=[(0, 0, 4, 3)],
        ),
        bad(ValueError, "min > max", rois=[(2, 0, 1, 3)]),
        bad(ValueError, r"shape \(1, 3\)", rois=[(0, 0, 1)]),
        bad(TypeError, "integer pixel indices", rois=[(0.0, 0, 1, 1)]),
    ],
)
def test_bad_input_names_function_and_expectation(fg, bg, threshold, rois, error, match):
    with pytest.raises(error, match=match) as info:
        line_segments(fg, bg, threshold, rois=rois)
    assert str(info.value).startswith("line_segments(): ")
