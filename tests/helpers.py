"""Independent reference implementations the tests compare the pipeline against."""

import numpy as np
from scipy import ndimage

from avgsim.pipeline import SEGMENT_DTYPE

# Tolerances, in one place.
TOL = {
    "azel_roundtrip_rad": 1e-9,
    "xy_roundtrip_px": 1e-6,
    "centroid_bias_px": 0.01,
}


def difference(fg, bg):
    return np.maximum(fg.astype(np.int64) - bg.astype(np.int64), 0)


def roi_mask(shape, rois):
    mask = np.zeros(shape, bool)
    if rois is None:
        mask[:] = True
    else:
        for x0, y0, x1, y1 in rois:
            mask[y0 : y1 + 1, x0 : x1 + 1] = True
    return mask


def reference_segments(fg, bg, threshold, rois=None):
    """Runs of lit pixels per row from np.diff of the padded mask (a second algorithm)."""
    d = difference(fg, bg)
    lit = (d > threshold) & roi_mask(fg.shape, rois)
    padded = np.pad(lit, ((0, 0), (1, 1))).astype(np.int8)
    edges = np.diff(padded, axis=1)
    rows_s, cols_s = np.nonzero(edges == 1)
    _, cols_e = np.nonzero(edges == -1)
    out = np.empty(rows_s.size, SEGMENT_DTYPE)
    out["y"] = rows_s
    out["x_start"] = cols_s
    out["x_end"] = cols_e - 1
    csum = np.cumsum(np.pad(d * lit, ((0, 0), (1, 0))), axis=1)
    cxsum = np.cumsum(np.pad(d * lit * np.arange(fg.shape[1]), ((0, 0), (1, 0))), axis=1)
    out["sum_i"] = csum[rows_s, cols_e] - csum[rows_s, cols_s]
    out["sum_xi"] = cxsum[rows_s, cols_e] - cxsum[rows_s, cols_s]
    return out


def reference_spots(fg, bg, threshold, rois=None):
    """Spots from scipy.ndimage.label (8-connectivity) and sums over each label's pixels.

    Returns a dict keyed by (y_min, x_min, y_max, x_max, n) -> (sum_i, sum_xi, sum_yi).
    """
    d = difference(fg, bg)
    lit = (d > threshold) & roi_mask(fg.shape, rois)
    labels, n = ndimage.label(lit, structure=np.ones((3, 3)))
    if n == 0:
        return {}
    idx = np.arange(1, n + 1)
    yy, xx = np.indices(fg.shape)
    w = d * lit
    sum_i = ndimage.sum_labels(w, labels, idx)
    sum_xi = ndimage.sum_labels(w * xx, labels, idx)
    sum_yi = ndimage.sum_labels(w * yy, labels, idx)
    count = ndimage.sum_labels(lit, labels, idx)
    out = {}
    for k, sl in enumerate(ndimage.find_objects(labels)):
        key = (sl[0].start, sl[1].start, sl[0].stop - 1, sl[1].stop - 1, int(count[k]))
        assert key not in out
        out[key] = (int(sum_i[k]), int(sum_xi[k]), int(sum_yi[k]))
    return out


def spots_as_dict(spots):
    return {
        (int(s["y_min"]), int(s["x_min"]), int(s["y_max"]), int(s["x_max"]), int(s["n_pixels"])): (
            int(s["sum_i"]),
            int(s["sum_xi"]),
            int(s["sum_yi"]),
        )
        for s in spots
    }


# The OpenCV camera frame (x right, y down, z forward) from the sensor frame (x forward,
# y right, z down): p_cv = M_CV_SENSOR @ p_sensor.
M_CV_SENSOR = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def opencv_p3p(u, p_target, flags=None):
    """All P3P roots from cv2.solveP3P for unit sensor-frame directions u (3, 3).

    Returns a list of (R_sensor_target, t_sensor).
    """
    import cv2

    flags = cv2.SOLVEPNP_AP3P if flags is None else flags
    v = u @ M_CV_SENSOR.T
    image = (v[:, :2] / v[:, 2:]).reshape(3, 1, 2)
    _, rvecs, tvecs = cv2.solveP3P(
        np.ascontiguousarray(p_target, np.float64).reshape(3, 1, 3), image, np.eye(3), None, flags
    )
    out = []
    for r, t in zip(rvecs, tvecs, strict=True):
        R_cv = cv2.Rodrigues(r)[0]
        out.append((M_CV_SENSOR.T @ R_cv, M_CV_SENSOR.T @ t.ravel()))
    return out


def azel_of(R, t, p):
    """Exact azimuth/elevation (..., n, 2) of reflectors p (n, 3) at poses R, t."""
    from avgsim.pipeline import predict_azel

    az, el = predict_azel(R[..., None, :, :], t[..., None, :], p)
    return np.stack([az, el], axis=-1)


def spot_iload():
    """The logic tests' ILOAD (avgsim.pipeline.iload.spot_iload): the OE-like sensor with an
    OCT that suits SpotFrameSource's drawn spots (fixed totals and widths at every range)."""
    from avgsim.pipeline.iload import spot_iload as shipped

    return shipped()
