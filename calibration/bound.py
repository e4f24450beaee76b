"""The per-cycle Cramer-Rao bound of the approach table, and the flight solution's own error.

Each cycle's bound comes from each spot's own noise: the frame noise measured by reading the
spot's window out again (``spot_sigmas``), the render noise of a rendered source's spots,
paired as Track pairs its exposures (``pair_sigma``), through ``pipeline.pose.pose_crlb``
(``crlb_row``). ``ideal_pair_error`` is what the flight solution makes of ideal spots at the
pair's motion (docs/approach.md).
"""

import math

import numpy as np

from avgsim.pipeline import group_spots, line_segments
from avgsim.pipeline.attitude import rotation_angle
from avgsim.pipeline.centroid import FIT_MAX_SPAN_PX
from avgsim.pipeline.pose import pose_crlb, predict_azel
from avgsim.pipeline.spots import centroid_scatter, spot_span
from avgsim.pipeline.track import pair_average, solve_target
from avgsim.sim.truth import reflector_images

__all__ = [
    "CENTROID_SIGMA_PX",
    "NOISE_DRAWS",
    "crlb_row",
    "cycle_sigmas",
    "ideal_pair_error",
    "pair_sigma",
    "spot_sigmas",
]


#: Centroid noise per axis and exposure the Cramer-Rao columns assume for a frame source that
#: cannot draw its noise again (no ``noise_draws``), or when asked to: the scatter of
#: rendered spot centroids over render and noise seeds at a fixed pose (docs/approach.md).
CENTROID_SIGMA_PX = 0.025


#: Read-outs of each spot's window over which the per-cycle centroid noise is measured
#: (the spread of 48 draws is known to about 10%).
NOISE_DRAWS = 48


def crlb_row(
    iload, role, R_true, t_true, centroid_sigma_px=CENTROID_SIGMA_PX, *, exposures=2, bearing=False
):
    """The Cramer-Rao bound of a Track estimate of ``role``'s pose at the truth, as the
    table's ``range_crlb_m`` and ``attitude_crlb_deg`` (and, with ``bearing``,
    ``bearing_crlb_deg``: the bound on the direction to the target origin, the translation's
    error across the line of sight over the range).

    ``centroid_sigma_px`` is the centroid noise per axis and exposure: one value, or one per
    reflector (NaN: a reflector without a spot, which informs nothing). The estimate averages
    ``exposures`` exposures (a Track response: its pair), so the noise is divided by their
    square root. The bound is over the flight solution's reflector triples with every
    reflector seen, the smallest of them (whichever triple the sensor picks, its error cannot
    beat it); NaN when no triple is seen whole."""

    target = getattr(iload, role)
    p = np.asarray(target.p_target, float)
    given = np.asarray(centroid_sigma_px, float)
    if given.ndim > 1 or given.size not in (1, p.shape[0]) or np.any(given < 0):
        raise ValueError(
            f"crlb_row(): centroid_sigma_px is {given!r}; expected one noise >= 0 px or one per "
            f"reflector of the {role.upper()} ({p.shape[0]})"
        )
    # noiseless spots (0) are floored far below any noise a frame has: the bound stays defined
    sigma = np.maximum(np.broadcast_to(given, (p.shape[0],)), 1e-9)
    triples = np.array([t for t in target.triples if np.all(np.isfinite(sigma[list(t)]))])
    keys = ("range_crlb_m", "attitude_crlb_deg") + (("bearing_crlb_deg",) if bearing else ())
    if triples.size == 0:
        return dict.fromkeys(keys, math.nan)
    sigma_rad = sigma[triples] / iload.imager.fl / math.sqrt(exposures)
    b = pose_crlb(R_true, t_true, p[triples], sigma_rad, per_reflector=True)
    out = {
        "range_crlb_m": float(np.nanmin(b.sigma_range)),
        "attitude_crlb_deg": math.degrees(float(np.nanmin(b.sigma_rotation))),
    }
    if bearing:
        with np.errstate(invalid="ignore"):  # inf - inf where a triple is unbounded
            across = np.sqrt(np.maximum(b.sigma_translation**2 - b.sigma_range**2, 0.0))
        across = np.where(np.isfinite(b.sigma_translation), across, np.inf)  # unbounded
        out["bearing_crlb_deg"] = math.degrees(
            float(np.nanmin(across)) / float(np.linalg.norm(t_true))
        )
    return out


def pair_sigma(first, second):
    """Per reflector, the noise of the pair average of two cycles' centroids (Track's
    ``pair_average``): ``sqrt(s1^2 + s2^2) / 2`` where both cycles saw it, the one cycle's
    ``s`` where only one did (the average takes that one), NaN where neither did."""
    a, b = np.asarray(first, float), np.asarray(second, float)
    both = 0.5 * np.sqrt(a**2 + b**2)
    return np.where(np.isnan(a), b, np.where(np.isnan(b), a, both))


def spot_sigmas(
    fg,
    bg,
    threshold,
    source,
    truth,
    role,
    R_sensor_target,
    t_sensor,
    *,
    rois=None,
    draws=None,
    fit_width=0.0,
):
    """Centroid noise of each of ``role``'s reflector spots in a frame pair, pixels per axis.

    The pair's spots (line segments above ``threshold`` inside ``rois``, grouped) are
    matched to where ``truth`` images the reflectors at the pose of the exposure
    (``reflector_images``): the spot whose rectangle, grown by 2 px, holds the image, the
    nearest if several. Each one's noise is the spread of its centroid over ``draws``
    (default NOISE_DRAWS) more read-outs of its rectangle and a 2 px border with the same
    mean electrons (``source.noise_draws``; ``pipeline.spots.centroid_scatter``), as the
    RMS of x and y. NaN for a reflector no spot holds, and for reflectors sharing one spot
    (merged: no centroid of their own). With ``fit_width`` > 0 (the ILOAD's calibrated
    fixed-width fit at the range, ``CentroidCorrection.fit_width``), a spot the flight
    software fits (at most ``FIT_MAX_SPAN_PX`` across) takes the fit's spread instead.

    Returns
    -------
    (n,) float64 ndarray
    """

    draws = NOISE_DRAWS if draws is None else int(draws)
    x, y, _ = reflector_images(truth, role, R_sensor_target, t_sensor)
    spots = group_spots(line_segments(fg, bg, threshold, rois=rois))
    match = np.full(x.shape, -1)
    for k, (xi, yi) in enumerate(zip(x, y, strict=True)):
        holds = (
            (spots["x_min"] - 2 <= xi)
            & (xi <= spots["x_max"] + 2)
            & (spots["y_min"] - 2 <= yi)
            & (yi <= spots["y_max"] + 2)
        )
        if holds.any():
            idx = np.flatnonzero(holds)
            d = np.hypot(spots["x_centroid"][idx] - xi, spots["y_centroid"][idx] - yi)
            match[k] = idx[np.argmin(d)]
    out = np.full(x.shape, np.nan)
    used, counts = np.unique(match[match >= 0], return_counts=True)
    rows, cols = fg.shape
    for m in used[counts == 1]:
        s = spots[m]
        box = (
            max(int(s["x_min"]) - 2, 0),
            max(int(s["y_min"]) - 2, 0),
            min(int(s["x_max"]) + 2, cols - 1),
            min(int(s["y_max"]) + 2, rows - 1),
        )
        width = fit_width if fit_width > 0 and spot_span(s) <= FIT_MAX_SPAN_PX else None
        sigma, _ = centroid_scatter(*source.noise_draws(box, draws), threshold, width)
        out[match == m] = np.sqrt(np.mean(sigma**2))
    return out


def cycle_sigmas(fg, bg, request, source, truth, R_sensor_target, t_sensor, iload=None):
    """The centroid noise of every reflector spot of a frame pair, per axis and exposure:
    ``{role: (frame, render)}``, each (n,) pixels. ``frame`` is ``spot_sigmas``'s (photon,
    dark and read noise, rounding, the threshold: the frame noise as the imager makes it;
    with the flown ``iload``, of the fixed-width fit where its correction calibrates one at
    the pose's range);
    ``render`` the render noise of a rendered source's spots (``centroid_render_sigma``;
    zeros for a source without one). NaN where a reflector has no spot of its own."""

    render = getattr(source, "centroid_render_sigma", None)
    out = {}
    range_m = float(np.linalg.norm(t_sensor))
    for role in ("srt", "lrt"):
        correction = None if iload is None else iload.centroid.get(role)
        frame = spot_sigmas(
            fg,
            bg,
            request.threshold_dn,
            source,
            truth,
            role,
            R_sensor_target,
            t_sensor,
            rois=request.rois,
            fit_width=0.0 if correction is None else correction.fit_width(range_m),
        )
        x, y, _ = reflector_images(truth, role, R_sensor_target, t_sensor)
        rendered = np.zeros(x.shape) if render is None else render(x, y)
        out[role] = (frame, np.where(np.isfinite(frame), rendered, np.nan))
    return out


def ideal_pair_error(iload, role, exposures, R_true, t_true):
    """The error of the flight solution on ideal spots, as the table's
    ``range_ideal_error_m`` and ``attitude_ideal_error_deg``.

    The spots are where the ILOAD's own model puts the reflectors (the apparent points,
    through eqs 22-25) at each of the pair's exposures ``[(R, t), (R, t)]``, without noise;
    their pair average is solved as Track solves it (``track.solve_target``) and compared
    with the truth at the pair's epoch. What is left is the solution's own error at this
    motion: the pair average of a closing target measures the harmonic mean of its two
    ranges (docs/approach.md), not the range at the epoch. NaN when it cannot be solved.
    """

    target = getattr(iload, role)
    ae = []
    for R, t in exposures:
        az, el = predict_azel(R, t, target.apparent_points(R, t))
        ae.append(np.stack([az, el], -1))
    rng = float(np.linalg.norm(t_true))
    sol = solve_target(iload, role, pair_average(ae), rng)
    if sol is None:
        return {"range_ideal_error_m": math.nan, "attitude_ideal_error_deg": math.nan}
    return {
        "range_ideal_error_m": sol.range - rng,
        "attitude_ideal_error_deg": math.degrees(
            float(rotation_angle(sol.R_sensor_target, R_true))
        ),
    }
