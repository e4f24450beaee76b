"""Independent reference implementations the tests compare the pipeline against."""

import base64
import dataclasses
import json
import math
import re
import struct
import zlib

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.special import erf
from scipy.stats import chi2, norm

from avgsim.pipeline import SEGMENT_DTYPE
from avgsim.pipeline import messages as msg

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
    # The RMS of a 3-component pose error over M = 1,500 noise draws against its Cramer-Rao
    # bound: the RMS has a relative standard deviation of about sqrt(1 / (6 M)) = 1.1%, and
    # 0.06 (absolute, on the ratio) is over 5 of them (test_refine).
    "crlb_rms_rel": 0.06,
    # A traced corner cube's one-pass retro fraction against Eckhardt's closed form,
    # absolute (test_cornercube, 100,000 rays per incidence through 1.3 R): Mitsuba's
    # ~1e-4 m spawn offsets bias a 1 cm cube by about +0.005, and the Monte Carlo error of
    # the fraction, 1.69 x sqrt(p (1 - p) / n), is at most 0.0027 (5 sigma 0.014).
    "cube_area_fraction": 0.02,
    # An accuracy check, tighter than a wrong pose (avgsim.sim.truth.pose_wrong: 5% range or
    # 5 deg, the one definition of "wrong"): a Track pose against the truth (rendered or
    # drawn frames, in process or served), the bound (relative range, degrees).
    "track_range_rel": 0.01,
    "track_attitude_deg": 1.0,
    # -- diffraction (test_diffraction, test_link_budget) --
    "airy_of_peak": 0.01,  # an FFT / no-lens far field vs the Airy pattern, of the peak
    "fft_peak_rel": 0.01,  # the FFT far field's on-axis peak vs 4 pi A^2 / lambda^2
    "parseval_rel": 1e-10,  # discrete Parseval: exact up to rounding
    "fft_pupil_area_rel": 0.02,  # a cube's sampled pupil area vs effective_area_fraction
    # -- the link budget (test_link_budget) --
    "fresnel_abs": 1e-12,  # two forms of Fresnel's equations
    "cube_face_direction_abs": 1e-12,  # face cosines vs the cube_to_world placement
    "log_slope_abs": 1e-3,  # range exponents of the limits
    "cross_section_rel": 0.01,  # a no-lens far-field peak vs sigma / (4 pi)
    "thin_lens_mc_rel": 0.03,  # the thin-lens ray trace (Monte Carlo) vs the link budget
    "thin_lens_paraxial_rel": 0.01,  # the thin-lens ray trace vs its exact paraxial form
    "thin_lens_tilted_rel": 0.025,  # the 3-D thin-lens trace at tilt vs the anisotropic form
    # -- rendered returns and lenses (test_return, test_target_optics) --
    # A rendered spot total (adaptive sampling to 1% render noise) against the closed form
    # or the link budget: the models' own approximations (the lobe for the lens, the
    # front-face Fresnel at tilt) are measured within 1.7%; 5% leaves them and 3 sigma of
    # render noise.
    "rendered_return_rel": 0.05,
    # The designed lens ray traced as built (200,000 rays) against the paraxial thin-lens
    # formulas (cone edge, returned power) and the sampled lobe ring by ring (~30,000 rays
    # a ring: 0.6% noise): the paraxial approximation's own error at 30 mrad, within 3%.
    "lens_paraxial_rel": 0.03,
    # -- lens calibration (test_lens, test_lens_board), pixels --
    # The targets: a fitted lens vs the true one, median over the imager; a fitted
    # ILOAD's Az/El residual against the true lens, at worst over the imager.
    "lens_fit_median_px": 0.1,
    "lens_iload_max_px": 0.1,
    # A rendered disc's centroid, mean of 8 frames through the imager model: the
    # frame-to-frame sigma is ~0.005 px per axis (shot and read noise, render noise at
    # 256 rays per pixel), 0.002 px for the mean; the imager's fixed 1% PRNU adds a bias
    # of ~0.003 px. 0.01 px is over 3 combined sigma.
    "disc_centroid_px": 0.01,
    # A radiance image's centroid (no imager) at 1024 rays per pixel: render noise ~0.001.
    "radiance_centroid_px": 0.004,
    # disc_image_centroid (512-gon) against the closed form and the area quadrature.
    "disc_geometry_px": 1e-4,
    # The aligned ILOAD's centre against the true lens's (the boresight folded into eq 3).
    "lens_aligned_centre_px": 0.05,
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


# -- property tests: hypothesis settings, and the messages' documented rules restated --------

#: The property tests of the pipeline's inputs (messages, ILOAD, the sensor).
PROPERTY = settings(max_examples=150, deadline=None)
#: The property tests of the text formats (configuration, trajectory): some take tmp_path, one
#: folder for every example.
FORMAT_SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

# The property tests of the messages (test_messages) and of the sensor (test_sensor) judge each
# outcome by these rules, the messages docstring's, not by the decoders themselves.

_B64 = "[A-Za-z0-9+/]"
#: Standard padded base64 as b64encode writes it: the unused low bits before '=' are zero.
BASE64 = re.compile(rf"(?:{_B64}{{4}})*(?:{_B64}[AQgw]==|{_B64}{{2}}[AEIMQUYcgkosw048]=)?")
#: Integers from here up round to infinity as a float64 (the largest double is 2^1024 - 2^971).
FLOAT_OVERFLOW = 2**1024 - 2**970
INTEGER_WIDTHS = {"u8": (0, 2**8), "u16": (0, 2**16), "u32": (0, 2**32), "i64": (-(2**63), 2**63)}


def is_integer(v):
    return isinstance(v, int) and not isinstance(v, bool)


def fits(kind, v):
    """Whether JSON value ``v`` is a valid field of encoding ``kind`` (messages docstring)."""
    if kind in INTEGER_WIDTHS:
        low, end = INTEGER_WIDTHS[kind]
        return is_integer(v) and low <= v < end
    if kind == "f64":
        return isinstance(v, float) or (is_integer(v) and abs(v) < FLOAT_OVERFLOW)
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str) and not any(0xD800 <= ord(c) <= 0xDFFF for c in v)
    if kind == "bytes":
        return isinstance(v, str) and BASE64.fullmatch(v) is not None
    k = int(kind[4:-1])
    return isinstance(v, list) and all(
        isinstance(row, list) and len(row) == k and all(fits("f64", x) for x in row) for row in v
    )


def field_kinds(cls):
    return {f.name: f.metadata["kind"] for f in dataclasses.fields(cls)}


def is_message(obj):
    """Whether the JSON object ``obj`` is a message: a known type, exactly its fields, each
    fitting its encoding."""
    if not isinstance(obj, dict):
        return False
    name = obj.get("type")
    cls = {c.__name__: c for c in msg.TYPES.values()}.get(name) if isinstance(name, str) else None
    if cls is None:
        return False
    kinds = field_kinds(cls)
    return set(obj) == {"type", *kinds} and all(fits(k, obj[n]) for n, k in kinds.items())


def sensor_state(sensor):
    """What a refused command must leave as it was."""
    return (
        sensor.mode,
        sensor.iload,
        sensor.staged,
        sensor.range_estimate,
        sensor.request(),
        sensor.time,
    )


# Strategies: JSON values, messages' JSON objects, mangled packets; nested values and mangled
# bytes for any format (test_iload's TOML values and binary images too).


def nested(scalars, *, key_size, table_size, max_leaves):
    """``scalars`` and lists (up to 4 entries) and tables (up to ``table_size`` keys of up to
    ``key_size`` characters) of them, nested: parsed JSON or TOML."""
    return st.recursive(
        scalars,
        lambda inner: (
            st.lists(inner, max_size=4)
            | st.dictionaries(st.text(max_size=key_size), inner, max_size=table_size)
        ),
        max_leaves=max_leaves,
    )


def mangle(draw, data, ops=("flip", "cut", "insert"), start=0):
    """Change bytearray ``data`` in place one to three times: at an offset from ``start`` on, a
    bit flipped, up to 9 bytes cut or 1 to 9 inserted (each op drawn from ``ops``)."""
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(ops))
        at = draw(st.integers(start, len(data)))
        if op == "flip" and at < len(data):
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del data[at : at + draw(st.integers(1, 9))]
        else:
            data[at:at] = draw(st.binary(min_size=1, max_size=9))


def at_path(doc, path):
    """The value at ``path`` (keys and indices) of parsed TOML or JSON ``doc``."""
    for k in path:
        doc = doc[k]
    return doc


JSON_EDGES = [-1, 0, 1, 255, 256, 2**16 - 1, 2**16, 2**32 - 1, 2**32, 2**63 - 1, 2**63, -(2**63)]
JSON_EDGES += [-(2**63) - 1, FLOAT_OVERFLOW - 1, FLOAT_OVERFLOW, 10**400]
json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.sampled_from(JSON_EDGES),
    st.floats(),
    st.text(max_size=12),
    st.binary(max_size=9).map(lambda b: base64.b64encode(b).decode()),
    st.binary(min_size=1, max_size=9).map(lambda b: base64.b64encode(b).decode()[:-1] + "A"),
    st.sampled_from(["QR==", "QUJD====", "QU JD", "!!!!", "\u00c4\u00c4\u00c4\u00c4", "\ud800"]),
)
json_values = nested(json_scalars, key_size=6, table_size=4, max_leaves=10)
json_numbers = st.floats() | st.integers(-(2**60), 2**60)


def valid_values(kind):
    """Values of ``kind`` that fit it."""
    if kind in INTEGER_WIDTHS:
        low, end = INTEGER_WIDTHS[kind]
        return st.integers(low, end - 1)
    if kind == "f64":
        return json_numbers
    if kind == "bool":
        return st.booleans()
    if kind == "str":
        return st.text(max_size=20)
    if kind == "bytes":
        return st.binary(max_size=40).map(lambda b: base64.b64encode(b).decode())
    k = int(kind[4:-1])
    return st.lists(st.lists(json_numbers, min_size=k, max_size=k), max_size=3)


MESSAGE_CLASSES = sorted(msg.TYPES.values(), key=lambda c: c.TYPE)
COMMAND_CLASSES = [c for c in MESSAGE_CLASSES if c.__name__.endswith("Command")]


@st.composite
def json_objects(draw, classes=MESSAGE_CLASSES):
    """A message's JSON object, each field either valid or any JSON value; sometimes a field
    missing, one too many, or the type itself mangled."""
    cls = draw(st.sampled_from(classes))
    obj = {"type": cls.__name__}
    for name, kind in field_kinds(cls).items():
        obj[name] = draw(st.one_of(valid_values(kind), valid_values(kind), json_values))
    change = draw(st.sampled_from(["none", "none", "none", "drop", "add", "type"]))
    if change == "drop" and len(obj) > 1:
        del obj[draw(st.sampled_from(sorted(set(obj) - {"type"})))]
    elif change == "add":
        obj[draw(st.text(max_size=8))] = draw(json_values)
    elif change == "type":
        obj["type"] = draw(json_values)
    return obj


@st.composite
def mangled_packets(draw):
    cls = draw(st.sampled_from(MESSAGE_CLASSES))
    m = cls(**{name: draw(valid_values(kind)) for name, kind in field_kinds(cls).items()})
    m = msg.from_json(msg.to_json(m))  # bytes from base64, arrays as arrays
    payload = bytearray(msg.encode(m)[7:-4])
    mangle(draw, payload)
    body = struct.pack("<BI", cls.TYPE, len(payload)) + payload
    return b"\xa5\x5a" + body + struct.pack("<I", zlib.crc32(body))
