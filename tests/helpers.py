"""Independent reference implementations the tests compare the pipeline against."""

import json
import math

import numpy as np
from scipy import ndimage
from scipy.special import erf
from scipy.stats import chi2, norm

from avgsim.pipeline import SEGMENT_DTYPE

# float32 unit roundoff (2^-24): the precision Mitsuba traces rays in.
U_FLOAT32 = 2.0**-24

# Tolerances, in one place.
TOL = {
    "azel_roundtrip_rad": 1e-9,
    "xy_roundtrip_px": 1e-6,
    "centroid_bias_px": 0.01,
    # A float32 ray trace perturbs a direction by a few roundoffs per interaction (the
    # intersection, the face normal from float32 vertices, reflect/refract, the frame
    # change): allow 64 u over the 3-5 interactions of a corner-cube pass. A unit vector
    # delta radians off the exact retro direction has cosine 1 - delta^2 / 2.
    "retro_cos_float32": (64 * U_FLOAT32) ** 2 / 2,
    # Unit directions normalised in float64: |d| - 1 is a few float64 roundoffs.
    "unit_norm_float64": 8 * np.finfo(np.float64).eps,
    # Pose errors against the Cramer-Rao bound: per cycle at most K sigma (a 5-sigma
    # event: probability 5.7e-7 for a range error, at most that for the attitude angle,
    # whose square is a weighted sum of three chi-square(1) variables of mean sigma^2);
    # over the cycles of a run, the sum of squared normalised errors below the 0.999
    # quantile of chi-square(n) (a one-dominant-axis attitude error has that tail, a
    # spread one a lighter one).
    "crlb_k": 5.0,
    "crlb_chi2_quantile": 0.999,
    # A traced corner cube's one-pass retro fraction against Eckhardt's closed form,
    # absolute (test_cornercube, 100,000 rays per incidence through 1.3 R): Mitsuba's
    # ~1e-4 m spawn offsets bias a 1 cm cube by about +0.005, and the Monte Carlo error of
    # the fraction, 1.69 x sqrt(p (1 - p) / n), is at most 0.0027 (5 sigma 0.014).
    "cube_area_fraction": 0.02,
    # An accuracy check, tighter than a wrong pose (avgsim.sim.truth.pose_wrong: 5% range or
    # 5 deg, the one definition of "wrong"): a rendered Track pose against the truth, the
    # issue's bound (relative range, degrees).
    "track_range_rel": 0.01,
    "track_attitude_deg": 1.0,
}


class posed:
    """A frame source bound to a truth, for tests that step the sensor by hand.

    ``posed(source, pose)(request)`` is ``source(request, pose(request.time))``, ``pose`` a
    trajectory or ``lambda time: (R, t)``; given a pose (``sim.host.fly`` passes one) it
    passes that. Everything else (``noise_draws``, ``rng``) is the source's, and
    ``reflector_pixels(time)`` is the source's at ``pose(time)``.
    """

    def __init__(self, source, pose):
        self.source, self.pose = source, pose

    def __call__(self, request, pose=None):
        return self.source(request, self.pose(request.time) if pose is None else pose)

    def reflector_pixels(self, time):
        return self.source.reflector_pixels(*self.pose(time))

    def __getattr__(self, name):
        return getattr(self.source, name)


def rotation_angle(R_a, R_b):
    """The angle of the rotation R_a^T R_b, radians in [0, pi]; (..., 3, 3) broadcasting.

    By scipy (the magnitude of the rotation vector, 2 atan2(|q_xyz|, |q_w|): accurate at
    every angle), not by avgsim.pipeline.attitude.rotation_angle, which tests compare to it.
    """
    from scipy.spatial.transform import Rotation

    M = np.einsum("...ji,...jk->...ik", np.asarray(R_a, float), np.asarray(R_b, float))
    shape = M.shape[:-2]
    return Rotation.from_matrix(M.reshape(-1, 3, 3)).magnitude().reshape(shape)


def matrix_from_eq21(q):
    """R_sensor_target of a seed 002 eq 21 quaternion (q1, q2, q3, q4), q4 the scalar, by
    scipy: eq 21's vector part is that of the target-from-sensor rotation (a roll of +a
    about X has q1 = -sin(a / 2)), so the matrix is scipy's (scalar-last) transposed."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, float)).as_matrix().swapaxes(-1, -2)


def drawn_spot_centroid_error(threshold_dn, *, total_dn=1500.0, sigma_px=1.2, noise_dn=1.0):
    """RMS random error and RMS bias, pixels per axis, of the centroid the flight pipeline
    measures on a SpotFrameSource spot (defaults: its spot), by the delta method.

    Pixel i's mean is mu_i = total x the Gaussian's integral over the pixel; fg - bg of two
    frames with noise_dn Gaussian noise, each rounded to integers (a rounding variance 1/12,
    dithered by the noise), is d_i ~ N(mu_i, s^2), s^2 = 2 (noise^2 + 1/12); a pixel is lit
    when the integer d_i > threshold, i.e. d_i > tau = floor(threshold) + 1/2. Its weight
    w_i = d_i [d_i > tau] has the truncated-normal moments E w = mu Q + s phi and
    E w^2 = (mu^2 + s^2) Q + s (mu + tau) phi (z = (tau - mu) / s, Q = 1 - Phi(z)), so the
    first moment x = sum x_i w_i / sum w_i has, linearised, variance
    sum (x_i - xbar)^2 var w_i / (sum E w_i)^2 and bias xbar - x_true (the threshold cuts
    the spot unevenly at most sub-pixel positions). Both are RMS over an 8 x 8 grid of
    sub-pixel positions (a moving target samples them all)."""
    s = math.sqrt(2.0 * (noise_dn**2 + 1.0 / 12.0))
    tau = math.floor(threshold_dn) + 0.5
    k = np.arange(-10, 11, dtype=float)  # pixel centres about the spot's pixel
    phase = (np.arange(8) + 0.5) / 8 - 0.5

    def pixel_integral(c):  # (phases, pixels) integral of the 1-D Gaussian over each pixel
        a = (k[None, :] - c[:, None]) / (sigma_px * math.sqrt(2.0))
        h = 0.5 / (sigma_px * math.sqrt(2.0))
        return 0.5 * (erf(a + h) - erf(a - h))

    gx, gy = pixel_integral(phase), pixel_integral(phase)
    mu = total_dn * gy[:, None, :, None] * gx[None, :, None, :]  # (py, px, rows, cols)
    z = (tau - mu) / s
    Q, phi = norm.sf(z), norm.pdf(z)
    Ew = mu * Q + s * phi
    var = (mu**2 + s**2) * Q + s * (mu + tau) * phi - Ew**2
    S = Ew.sum(axis=(-2, -1))
    noise2, bias2 = [], []
    for axis, c in ((-1, phase[None, :]), (-2, phase[:, None])):
        x = k.reshape((-1, 1) if axis == -2 else (1, -1))
        xbar = (Ew * x).sum(axis=(-2, -1)) / S
        noise2.append(((x - xbar[..., None, None]) ** 2 * var).sum(axis=(-2, -1)) / S**2)
        bias2.append((xbar - c) ** 2)
    return math.sqrt(np.mean(noise2)), math.sqrt(np.mean(bias2))


def pose_bound(target, R_sensor_target, t_sensor, sigma_rad, *, triples=None):
    """The Cramer-Rao bound (pipeline.pose.pose_crlb: the inverse Fisher information of the
    directions) of ``target``'s pose at the truth with centroid noise ``sigma_rad`` per
    axis, for the worst of ``triples`` (default: the target's flight triples; whichever the
    sensor solves with, its bound is no larger). Returns (sigma_range m, sigma_rotation rad).
    """
    from avgsim.pipeline.pose import pose_crlb

    triples = target.triples if triples is None else triples
    p = np.asarray(target.p_target, float)[np.array(triples)]
    b = pose_crlb(R_sensor_target, t_sensor, p, sigma_rad)
    return float(np.max(b.sigma_range)), float(np.max(b.sigma_rotation))


def assert_within_crlb(range_z, attitude_z):
    """Per-cycle and over-the-run checks of normalised pose errors (TOL["crlb_k"], the
    chi-square quantile): range_z = range error / sigma_range, attitude_z = angle /
    sigma_rotation, one entry per posed cycle (independent cycles: each Track pose is
    solved from its own pair of exposures)."""
    range_z, attitude_z = np.asarray(range_z, float), np.asarray(attitude_z, float)
    k = TOL["crlb_k"]
    assert np.all(np.abs(range_z) <= k), range_z
    assert np.all(attitude_z <= k), attitude_z
    limit = chi2.ppf(TOL["crlb_chi2_quantile"], range_z.size)
    assert np.sum(range_z**2) <= limit, (np.sum(range_z**2), limit)
    assert np.sum(attitude_z**2) <= limit, (np.sum(attitude_z**2), limit)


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


def toml_literal(v):
    """TOML for parsed-TOML data (arrays and inline tables), written here, not by avgsim:
    the oracle the property tests feed the loaders with."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # 1.5, 1e-05, inf, -inf, nan are all TOML floats
    if isinstance(v, str):  # JSON's escapes are TOML's, but for DEL, which TOML escapes too
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(toml_literal(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_literal(k)} = {toml_literal(x)}" for k, x in v.items()) + "}"
    return v.isoformat()  # TOML dates and times


def toml_text(doc):
    """TOML text of a parsed document, every table inline (``[[panel]]`` as ``panel = [...]``)."""
    return "".join(f"{toml_literal(k)} = {toml_literal(v)}\n" for k, v in doc.items())
