"""Difference, threshold and line-segment packets: the imaging firmware of seed 002.

The AVGS imaging firmware differences the foreground (850 nm) and background (808 nm)
exposures pixel by pixel, marks a pixel lit when its difference intensity exceeds the Pixel
Intensity Threshold, and compresses each row's runs of lit pixels into line-segment packets
(seed 002, "Image Processing Cycle", Fig. 4). See docs/image-processing.md.
"""

import numpy as np

from avgsim.validation import check_frame, check_integer, check_rectangles

__all__ = ["SEGMENT_DTYPE", "line_segments"]

#: One line-segment packet: exactly the five fields of seed 002. Coordinates are pixel
#: indices (docs/conventions.md); sums are of difference intensities (DN). int64 throughout
#: holds a fully lit row of any width (255 * sum(x) for 1024 columns is 1.3e8).
SEGMENT_DTYPE = np.dtype(
    [
        ("y", np.int64),  # Y coordinate (row)
        ("x_start", np.int64),  # starting X coordinate
        ("x_end", np.int64),  # ending X coordinate (inclusive)
        ("sum_i", np.int64),  # summation of pixel intensities
        ("sum_xi", np.int64),  # summation of X coordinate times pixel intensity
    ]
)


def line_segments(fg, bg, threshold, *, rois=None):
    """Line-segment packets of the lit pixels of a foreground/background frame pair.

    A pixel is lit when its difference intensity ``max(fg - bg, 0)`` exceeds ``threshold``
    (strictly: seed 002 says "exceeds"). Each maximal run of lit pixels along a row gives one
    packet; packets are ordered by row, then starting column, as the firmware emits them.

    Parameters
    ----------
    fg, bg : (rows, cols) uint8 ndarray
        Foreground and background exposures of the same imager (1024x1024 on AVGS; any size).
    threshold : int
        Pixel Intensity Threshold, 0-255 DN.
    rois : sequence of (x_min, y_min, x_max, y_max), optional
        Regions of interest, inclusive pixel bounds inside the frame (Track mode's four
        rectangles). Only pixels inside their union are processed: a run that crosses a
        rectangle's edge is cut there. None processes the whole frame.

    Returns
    -------
    segments : (n,) ndarray of SEGMENT_DTYPE
        Empty when no pixel is lit.

    Examples
    --------
    >>> fg = np.zeros((4, 8), np.uint8); bg = np.zeros_like(fg)
    >>> fg[1, 2:5] = (10, 20, 10)
    >>> seg = line_segments(fg, bg, 5)
    >>> seg[["y", "x_start", "x_end", "sum_i", "sum_xi"]].tolist()
    [(1, 2, 4, 40, 120)]
    """
    fg = check_frame("line_segments", "fg", fg)
    bg = check_frame("line_segments", "bg", bg)
    if fg.shape != bg.shape:
        raise ValueError(
            f"line_segments(): fg has shape {fg.shape} but bg has {bg.shape}; both frames must "
            f"come from the same imager"
        )
    t = check_integer("line_segments", "threshold", threshold, low=0, high=255)
    rects = None if rois is None else check_rectangles("line_segments", "rois", rois, fg.shape)

    from avgsim.pipeline import _kernels  # numba, on first use

    rows, cols = fg.shape
    out = np.empty((rows * ((cols + 1) // 2), 5), np.int64)  # at most one run per two pixels
    if rects is None:
        n = _kernels.segments_full_frame(fg, bg, np.int16(t), out)
    else:
        n = _kernels.segments_in_rectangles(fg, bg, np.int16(t), rects, out)
    return out[:n].copy().view(SEGMENT_DTYPE).reshape(n)
