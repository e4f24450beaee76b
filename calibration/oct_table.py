"""Optical Calibration Table generation from rendered frames (``avgsim oct``).

Three sweeps over the scene of an ``ApproachConfig`` (docs/oct.md):

1. **Signal** (``tasks.oct_signal``, table ranges at nominal tilt and at the envelope's
   edge): electrons per joule of laser energy in each target's brightest reflector pixel,
   the non-retro laser background at both bands, the sunlit scene. From it, per range
   (``choose_settings``):

   - foreground energy E = P t that puts the brightest spot of the targets searched at
     that range at ``peak_fraction`` (80%) of full scale at nominal tilt; split into power
     and exposure along P / t = ``max_power_w`` / ``knee_exposure_s`` until the power
     reaches ``max_power_w`` (by default at ``split_m``, 100 m, where the DART-style fit
     splits: both grow about linearly below it), then by exposure alone, capped at
     ``max_exposure_s`` (beyond it the spot falls short, reported); where the LRT is
     searched, raised if need be so that the brightest SRT reflector at the envelope's
     edge reaches ``companion_factor`` (3) x the threshold: the LRT is recognised only
     with an SRT spot beside it;
   - background power that nulls the non-retro laser background in the difference: the
     background's electrons at 850 nm over those at 808 nm (sums outside the reflector
     boxes), times the foreground power;
   - Pixel Intensity Threshold: ``threshold_k`` (5) standard deviations of the difference
     of two exposures over the brightest background pixel (read noise, dark current, shot
     noise of sun and laser background in both frames, quantisation; fixed patterns cancel
     in the difference), at least ``min_threshold_dn``.
2. **Sizes** (``tasks.acquire`` with open size gates, table ranges x nominal and envelope
   tilts): the spot sizes the sensor sees; the gates are ``size_margin_low`` x the
   smallest and ``size_margin_high`` x the largest spot of each target at that range.
3. **Validation** (``tasks.acquire`` with the fitted table): Acquisition at ranges between
   the table's (geometric mid-points) and random attitudes inside the envelope (tilt up to
   ``max_tilt_deg``, uniform over the cone; roll within ``max_roll_deg``); success when a
   target is found and every found pose is within 5% and 5 deg.

The table is written twice: as tabulated (linear interpolation, Orbital Express) and as
the DART-style fit, each column two second-order polynomials in range split at 100 m
(``fit_piecewise``), each column bounded by the hardware or kept from tightening its gate
and lowering the threshold, used where it stays within 30% of the table (else tabulated).
"""

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import LinearConstraint, minimize

from avgsim.calibration.sweep import Sweep, run_sweep
from avgsim.calibration.tasks import acquire
from avgsim.files import save_figure, write_text
from avgsim.pipeline.oct import OCT_COLUMNS, OpticalCalibrationTable
from avgsim.scenes.cornercube import LASER_MAX_GATE_S, LASER_MAX_POWER_W, LASER_MIN_POWER_W
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, iload_sensor

__all__ = [
    "OCT_RANGES",
    "OctCriteria",
    "OctResult",
    "choose_settings",
    "difference_threshold_dn",
    "exposure_cap_s",
    "fit_piecewise",
    "generate_oct",
    "sensor_criteria",
]

#: Default table ranges, metres.
#: From 1.5 m (the SRT's envelope with the designed lenses, docs/oct.md) to 300 m; beyond
#: 100 m the exposure grows as R^4 at full power, so the table is denser there for linear
#: interpolation to stay close.
OCT_RANGES = (1.5, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0, 80.0, 100.0,
              125.0, 150.0, 175.0, 200.0, 250.0, 300.0)  # fmt: skip

SIGNAL_OUTPUTS = (
    "srt_peak_e_per_j",
    "srt_dim_e_per_j",
    "lrt_peak_e_per_j",
    "lrt_dim_e_per_j",
    "leak_808_e_per_j",
    "bg_sum_850_e_per_j",
    "bg_sum_808_e_per_j",
    "bg_max_850_e_per_j",
    "sun_p99_850_e_per_s",
    "sun_p99_808_e_per_s",
    "sun_max_850_e_per_s",
    "sun_max_808_e_per_s",
    "spot_sun_max_850_e_per_s",
    "spot_sun_max_808_e_per_s",
    "sun_glare",
)
ACQUIRE_OUTPUTS = (
    "success",
    "srt_found",
    "lrt_found",
    "srt_correct",
    "lrt_correct",
    "n_spots",
    "srt_seen",
    "lrt_seen",
    "srt_size_min",
    "srt_size_max",
    "lrt_size_min",
    "lrt_size_max",
    "srt_peak_min_dn",
    "lrt_peak_min_dn",
    "range_error_rel",
    "attitude_error_deg",
    "bearing_error_deg",
    "attitude_crlb_deg",
    "bearing_crlb_deg",
    "attitude_observable",
    "n_false_spots",
    "sun_glare",
)
VALIDATION_OUTPUTS = (*ACQUIRE_OUTPUTS, "tilt_deg", "tilt_azimuth_deg", "roll_deg")


@dataclass(frozen=True)
class OctCriteria:
    """What the table is made to do (docs/oct.md)."""

    peak_fraction: float = 0.8  # brightest spot at nominal tilt, of full scale
    max_power_w: float = LASER_MAX_POWER_W  # the foreground (850 nm) laser's range
    min_power_w: float = LASER_MIN_POWER_W
    bg_max_power_w: float | None = None  # the background (808 nm) laser's; None: as fg
    bg_min_power_w: float | None = None
    knee_exposure_s: float | None = None  # where the power reaches max_power_w; None: at split_m
    max_exposure_s: float = LASER_MAX_GATE_S  # the lasers' gate
    # the exposure cap: no pixel a reflector's spot can fall on above cap_fraction of the
    # full well, at the worst of the sun geometries (phase, deg: 0 is normal incidence on
    # the plate) the signal sweep renders besides the scene's own; the threshold is made
    # for the noise there
    cap_fraction: float = 0.8
    sun_phases_deg: tuple = (0.0, 45.0)
    threshold_k: float = 5.0  # sigma of the difference-image noise
    min_threshold_dn: int = 4
    companion_factor: float = 3.0  # the SRT spot the LRT needs, x the threshold (docs/oct.md)
    size_margin_low: float = 0.5
    size_margin_high: float = 2.0
    split_m: float = 100.0
    fit_tolerance: float = 0.3  # a column's fit is used if within this of the table
    size_tilts_deg: tuple = (0.0, 15.0)  # tilts of the size sweep
    size_tilt_azimuths_deg: tuple = (0.0, 90.0, 225.0)
    max_tilt_deg: float = 15.0  # validation envelope
    max_roll_deg: float = 180.0  # and within the Target Matrices' roll envelopes
    required_success: float = 0.99
    # the signal sweep's spot totals rendered to this relative noise (tests: coarser)
    signal_rel_error: float = 0.02


def choose_settings(signal, ranges, iload, imager, criteria):
    """Power, exposure, background power and threshold per range from the signal sweep
    (a dict of arrays over ``ranges``). Returns the columns, the achieved peak fraction of
    the brightest spot, and the companion margin: the brightest SRT reflector's peak at the
    envelope's edge over ``companion_factor`` x the threshold (>= 1: the LRT can be
    recognised there; NaN where the LRT is not searched)."""
    c = criteria
    gain = imager.gain
    if c.knee_exposure_s is None:
        # the power reaches max_power_w at split_m: P and t grow together up to the split
        # (each ~ R while the energy goes as R^2), the exposure alone beyond it
        e80 = np.array([_energy_80(signal, i, r, iload, imager, c) for i, r in enumerate(ranges)])
        e_split = float(np.exp(np.interp(np.log(c.split_m), np.log(ranges), np.log(e80))))
        c = dataclasses.replace(c, knee_exposure_s=e_split / c.max_power_w)
    cols = {k: np.zeros(len(ranges)) for k in ("fg_power_w", "bg_power_w", "exposure_s")}
    cols["threshold_dn"] = np.zeros(len(ranges))
    achieved = np.zeros(len(ranges))
    margin = np.full(len(ranges), np.nan)
    caps = exposure_caps(signal, len(ranges), imager, c)
    for i, r in enumerate(ranges):
        searched = iload.targets_to_search(r)
        energy = _energy_80(signal, i, r, iload, imager, c)
        peak = (c.peak_fraction * 255.0 - imager.offset) / gain / energy  # e-/J, brightest
        companion = signal["srt_edge_e_per_j"][i] if "lrt" in searched else np.nan
        for _ in range(50):  # the threshold depends on the exposure, the exposure on it
            power, exposure = _split(energy, c, caps[i])
            bg_power, near, frame = _background(signal, i, power, exposure, imager, c)
            if not (np.isfinite(companion) and companion > 0):
                break
            # the LRT is recognised only with an SRT spot beside it: lift the energy until
            # the brightest SRT reflector reaches companion_factor x the threshold where the
            # spots lie (it grows with the exposure: iterate until neither moves, or the
            # exposure is at its cap)
            need = c.companion_factor * near / gain / companion
            at_cap = power >= c.max_power_w and exposure >= caps[i] * (1 - 1e-12)
            if need <= energy * (1 + 1e-9) or at_cap:
                break
            energy = need
        # The threshold: as high as the frame's brightest background needs (no noise pixel
        # anywhere passes it), where the spots afford it (the dimmest reflector searched at
        # the envelope's edge, and the companion, at companion_factor x it); never below
        # the noise where the spots lie (docs/oct.md)
        afford = [
            signal[f"{role}_dim_edge_e_per_j"][i]
            for role in searched
            if f"{role}_dim_edge_e_per_j" in signal
        ]
        afford = [a for a in afford + [companion] if np.isfinite(a) and a > 0]
        afford_dn = (
            math.floor(min(afford) * power * exposure * gain / c.companion_factor)
            if afford
            else frame
        )
        threshold = max(near, min(frame, afford_dn))
        achieved[i] = (peak * power * exposure * gain + imager.offset) / 255.0
        if np.isfinite(companion):
            margin[i] = companion * power * exposure * gain / (c.companion_factor * threshold)
        cols["fg_power_w"][i], cols["exposure_s"][i] = power, exposure
        cols["bg_power_w"][i], cols["threshold_dn"][i] = bg_power, threshold
    return cols, achieved, margin


def _energy_80(signal, i, r, iload, imager, c):
    """The laser energy that puts the brightest searched spot at peak_fraction (J)."""
    peaks = [signal[f"{role}_peak_e_per_j"][i] for role in iload.targets_to_search(r)]
    peaks = [p for p in peaks if np.isfinite(p) and p > 0]
    if not peaks:
        raise ValueError(
            f"choose_settings(): at {r:g} m no searched target has a reflector in view"
        )
    return (c.peak_fraction * 255.0 - imager.offset) / imager.gain / max(peaks)


def exposure_caps(signal, n, imager, criteria):
    """The longest exposure per range: the lasers' gate (``max_exposure_s``), and, where
    the signal sweep measured the sun on the pixels a spot can fall on
    (``spot_sun_max_<band>_e_per_s``, the worst sun geometry rendered), the exposure that
    keeps them below ``cap_fraction`` of the full well (``exposure_cap_s``)."""
    cap = np.full(n, float(criteria.max_exposure_s))
    if "spot_sun_max_850_e_per_s" in signal:
        rate = sum(np.asarray(signal[f"spot_sun_max_{b}_e_per_s"], float) for b in ("850", "808"))
        cap = np.minimum(cap, exposure_cap_s(imager, rate, fraction=criteria.cap_fraction))
    return cap


def _split(energy, c, cap):
    """Power and exposure of a laser energy: along P / t = max_power / knee_exposure, then
    exposure alone at max_power, capped at ``cap``."""
    power = min(c.max_power_w, math.sqrt(energy * c.max_power_w / c.knee_exposure_s))
    power = max(power, c.min_power_w)
    return power, min(energy / power, cap)


def _background(signal, i, power, exposure, imager, c):
    """Background power nulling the non-retro laser background, and two thresholds: k
    sigma of the difference at the brightest pixel a spot can fall on (the sun there, where
    the sweep measured it) and at the brightest background pixel anywhere."""
    b850, b808 = signal["bg_sum_850_e_per_j"][i], signal["bg_sum_808_e_per_j"][i]
    ratio = b850 / b808 if b808 > 0 and np.isfinite(b808) else 1.0
    bg_low = c.min_power_w if c.bg_min_power_w is None else c.bg_min_power_w
    bg_high = c.max_power_w if c.bg_max_power_w is None else c.bg_max_power_w
    bg_power = float(np.clip(power * ratio, bg_low, bg_high))
    # both exposures see the sun through both of the filter's bands (ImagerModel.frame_pair):
    # on the pixels a spot can fall on where the sweep measured them (the worst sun), else
    # at the brightest background pixel anywhere
    laser = signal["bg_max_850_e_per_j"][i] * exposure * np.array([power, bg_power])
    out = []
    for where in ("spot_sun_max", "sun_max"):
        key = where if f"{where}_850_e_per_s" in signal else "sun_max"
        sun = sum(signal[f"{key}_{b}_e_per_s"][i] for b in ("850", "808")) * exposure
        threshold = difference_threshold_dn(
            imager, sun + laser, exposure, k=c.threshold_k, min_dn=c.min_threshold_dn
        )
        out.append(int(threshold))
    return bg_power, out[0], max(out)


def difference_threshold_dn(imager, background_e, exposure_s, *, k=5.0, min_dn=4):
    """The Pixel Intensity Threshold over a background: ``k`` standard deviations of the
    difference of the pair's two exposures at a pixel that holds ``background_e``
    electrons in each (sun and non-retro laser light; a full well's shot noise at most).

    Read noise and dark current of both frames, the background's shot noise in both, and
    the quantisation of both; PRNU, DSNU and hot pixels are the same in both frames and
    cancel in the difference (docs/oct.md).

    Parameters
    ----------
    imager : ImagerModel
        Its read noise, dark current, full well and gain.
    background_e : array_like
        Mean background electrons at the pixel, ``(foreground frame, background frame)``
        or one value for both; broadcasts (leading axes: ranges, cases).
    exposure_s : array_like
        The exposure of each frame, s; broadcasts with ``background_e``'s leading axes.
    k : float
        Standard deviations of the difference.
    min_dn : int
        The lowest threshold, DN.

    Returns
    -------
    ndarray or float
        The threshold, whole DN (rounded up), at least ``min_dn``.
    """
    b = np.asarray(background_e, float)
    b = np.stack([b, b], -1) if b.ndim == 0 or b.shape[-1] != 2 else b
    t = np.asarray(exposure_s, float)
    var_e = (
        2 * imager.read_noise**2
        + 2 * imager.dark_current * t
        + np.minimum(b, imager.full_well).sum(-1)
    )
    sigma_dn = np.sqrt(imager.gain**2 * var_e + 2.0 / 12.0)
    out = np.maximum(min_dn, np.ceil(k * sigma_dn - 1e-9))
    return float(out) if out.ndim == 0 else out


def exposure_cap_s(imager, sun_e_per_s, *, laser_e_per_j=0.0, power_w=0.0, fraction=0.8):
    """The longest exposure that keeps a pixel below ``fraction`` of the full well, s.

    Parameters
    ----------
    imager : ImagerModel
        Its full well.
    sun_e_per_s : array_like
        The pixel's sunlight, electrons per second of exposure (both of the filter's bands:
        each exposure sees both, ImagerModel.frame_pair).
    laser_e_per_j : array_like
        The pixel's non-retro laser light, electrons per joule of the laser lighting it.
    power_w : array_like
        That laser's power, W.
    fraction : float
        Of the full well.

    Returns
    -------
    ndarray or float
        ``fraction * full_well / (sun + power * laser)``; inf where the pixel is dark.
    """
    rate = np.asarray(sun_e_per_s, float) + np.asarray(power_w, float) * np.asarray(
        laser_e_per_j, float
    )
    with np.errstate(divide="ignore"):
        out = np.where(rate > 0, fraction * imager.full_well / np.maximum(rate, 1e-300), np.inf)
    return float(out) if out.ndim == 0 else out


def size_columns(sizes, ranges, criteria):
    """Spot-size gates per range from the size sweep (dict of arrays (n_ranges, ...)):
    ``size_margin_low`` x the smallest and ``size_margin_high`` x the largest spot seen of
    each target; ranges where a target is not seen take the nearest range's gates."""
    out = {}
    log_r = np.log(ranges)
    for role in ("srt", "lrt"):
        a = sizes[f"{role}_size_min"].reshape(len(ranges), -1)
        b = sizes[f"{role}_size_max"].reshape(len(ranges), -1)
        lo = np.min(np.where(np.isfinite(a), a, np.inf), axis=1)  # NaN: not seen there
        hi = np.max(np.where(np.isfinite(b), b, -np.inf), axis=1)
        ok = np.isfinite(lo) & np.isfinite(hi)
        if not ok.any():
            raise ValueError(f"size_columns(): the {role.upper()} was never seen")
        lo = np.interp(log_r, log_r[ok], lo[ok])
        hi = np.interp(log_r, log_r[ok], hi[ok])
        out[f"{role}_spot_min"] = np.maximum(1.0, np.floor(criteria.size_margin_low * lo))
        out[f"{role}_spot_max"] = np.ceil(criteria.size_margin_high * hi)
    return out


def fit_piecewise(range_m, values, split_m=100.0, *, lower=None, upper=None):
    """DART-style fit: second-order polynomials (highest power first) below and above
    ``split_m``, least squares in relative error, optionally bounded; returns (2, 3)
    coefficients.

    ``lower`` / ``upper``: ``"column"`` (the fit stays at or above / below the tabulated
    column, interpolated in log range: a gate it must not tighten, a threshold it must not
    lower), a number (a hardware limit: the laser's power, its gate) or one value per range
    (the exposure cap the sun sets, interpolated in log range), enforced on a dense grid
    over each piece. A piece with fewer than three
    ranges borrows the other piece's ranges nearest the split.
    """

    r = np.asarray(range_m, float)
    v = np.asarray(values, float)
    coeffs = np.zeros((2, 3))
    for k, piece in enumerate((r < split_m, r >= split_m)):
        idx = np.flatnonzero(piece)
        if idx.size < 3:  # borrow the other piece's ranges nearest the split
            others = [i for i in np.argsort(np.abs(r - split_m)) if not piece[i]]
            idx = np.sort(np.concatenate([idx, others[: 3 - idx.size]])).astype(int)
        scale = float(np.max(np.abs(r[idx])))  # fit in x = r / scale: coefficients of one size
        x, w = r[idx] / scale, 1.0 / np.maximum(np.abs(v[idx]), 1e-30)
        A = np.stack([x**2, x, np.ones_like(x)], -1) * w[:, None]
        q0, *_ = np.linalg.lstsq(A, v[idx] * w, rcond=None)
        cons = []
        if piece.any() and (lower is not None or upper is not None):
            lo_r = r[piece].min() if k == 0 else split_m
            hi_r = split_m if k == 0 else r[piece].max()
            dense = np.geomspace(max(lo_r, r.min()), min(hi_r, r.max()), 1024)
            ref = np.interp(np.log(dense), np.log(r), v)
            B = np.stack([(dense / scale) ** 2, dense / scale, np.ones_like(dense)], -1)
            lb = _bound(lower, dense, r, v, -np.inf)
            ub = _bound(upper, dense, r, v, np.inf)
            norm = np.maximum(np.abs(ref), 1e-30)  # constraints in relative units
            cons = [LinearConstraint(B / norm[:, None], lb / norm, ub / norm)]
        if cons:
            b = v[idx] * w
            res = minimize(
                lambda q, A=A, b=b: np.sum((A @ q - b) ** 2),
                q0,
                jac=lambda q, A=A, b=b: 2 * A.T @ (A @ q - b),
                constraints=cons,
                method="SLSQP",
                options={"maxiter": 1000, "ftol": 1e-14},
            )
            q0 = res.x
            # SLSQP can stop a hair outside the bounds, and a sharp parabola can dip
            # between grid points: shift the constant term so the bound holds on a grid
            # eight times finer
            fine = np.geomspace(dense[0], dense[-1], 8192)
            Bf = np.stack([(fine / scale) ** 2, fine / scale, np.ones_like(fine)], -1)
            if lower is not None:
                lb_f = _bound(lower, fine, r, v, -np.inf)
                q0 = q0 + np.array([0.0, 0.0, max(np.max(lb_f - Bf @ q0), 0.0)])
            if upper is not None:
                ub_f = _bound(upper, fine, r, v, np.inf)
                q0 = q0 - np.array([0.0, 0.0, max(np.max(Bf @ q0 - ub_f), 0.0)])
        coeffs[k] = q0 / np.array([scale**2, scale, 1.0])
    return coeffs


def _bound(bound, x, r, v, none):
    """A fit's bound at ranges ``x``: None (``none``), "column" (the column ``v`` over the
    table's ranges ``r``, interpolated in log range), a number, or one value per table
    range (interpolated the same way)."""
    if bound is None:
        return np.full(x.size, none)
    if isinstance(bound, str):
        if bound != "column":
            raise ValueError(f"fit_piecewise(): a bound is {bound!r}; expected 'column'")
        return np.interp(np.log(x), np.log(r), v)
    b = np.asarray(bound, float)
    if b.ndim == 0:
        return np.full(x.size, float(b))
    if b.shape != r.shape:
        raise ValueError(
            f"fit_piecewise(): a bound has {b.size} values; expected one per range ({r.size})"
        )
    return np.interp(np.log(x), np.log(r), b)


def fit_deviation(range_m, values, coeffs, split_m=100.0):
    """Largest relative distance between a piecewise fit and the column at the table's
    ranges."""
    r = np.asarray(range_m, float)
    v = np.asarray(values, float)
    fit = np.where(r < split_m, np.polyval(coeffs[0], r), np.polyval(coeffs[1], r))
    return float(np.max(np.abs(fit - v) / np.maximum(np.abs(v), 1e-30)))


@dataclass
class OctResult:
    """A generated table: the tabulated and fitted OCTs, the ILOADs carrying them, the
    achieved peak fraction and companion margin per range, the range envelope, and the
    validation's success rate inside it."""

    table: OpticalCalibrationTable
    fitted: OpticalCalibrationTable
    iload: object
    iload_fitted: object
    achieved_peak: np.ndarray
    companion_margin: np.ndarray
    envelope_m: float  # the largest range the validation covers
    validation: object  # xarray Dataset
    success_rate: float
    out: Path | None = None


def _open_table(ranges, signal_cols):
    """The signal-only table for the size sweep: gates wide open."""
    cols = dict(signal_cols)
    for role in ("srt", "lrt"):
        cols[f"{role}_spot_min"] = np.ones(len(ranges))
        cols[f"{role}_spot_max"] = np.full(len(ranges), 1e6)
    return OpticalCalibrationTable(np.asarray(ranges, float), cols)


def sensor_criteria(sensor, criteria, iload=None):
    """``criteria`` for a sensor description: the power limits of its lasers (the
    foreground (850 nm) laser's for the foreground power, the background (808 nm) laser's
    for the background power; None where they are the foreground's), the exposure at most
    the shorter of their gates (``max_gate_s``, in place of the criteria's: 50 ms for a CW
    laser, 10 ms for the default's pulsed ones), and a validation roll
    inside the roll envelope of the Target Matrices flown (``iload``, default the
    description's: DART's targets look alike rolled by 180 deg, so 90 deg)."""
    fg, bg = sensor.lasers[850.0], sensor.lasers[808.0]
    il = iload or sensor.iload
    return dataclasses.replace(
        criteria,
        max_power_w=fg.max_power_w,
        min_power_w=fg.min_power_w,
        bg_max_power_w=None if bg.max_power_w == fg.max_power_w else bg.max_power_w,
        bg_min_power_w=None if bg.min_power_w == fg.min_power_w else bg.min_power_w,
        max_exposure_s=min(fg.max_gate_s, bg.max_gate_s),  # the lasers' gate, not the default's
        max_roll_deg=min(criteria.max_roll_deg, il.srt.max_roll_deg, il.lrt.max_roll_deg),
    )


def envelope_draw(seed, max_tilt_deg, max_roll_deg):
    """A random attitude inside the envelope: tilt uniform over the cone's solid angle,
    tilt azimuth uniform, roll uniform in +-max_roll_deg."""
    rng = np.random.default_rng(seed)
    cos_max = math.cos(math.radians(max_tilt_deg))
    tilt = math.degrees(math.acos(1.0 - rng.uniform() * (1.0 - cos_max)))
    return tilt, float(rng.uniform(0.0, 360.0)), float(rng.uniform(-max_roll_deg, max_roll_deg))


def generate_oct(
    out=None,
    *,
    config=None,
    sensor=None,
    iload=None,
    ranges=OCT_RANGES,
    criteria=OctCriteria(),
    validation_poses=160,
    seed=1,
    workers=None,
    scheduler=None,
    progress=None,
):
    """Generate an OCT for the scene of ``config`` (an ApproachConfig; default: the demo's)
    and the sensor description ``sensor`` (default: the shipped one, or the sensor ``iload``
    implies): its camera, imager, lasers (their power limits replace ``criteria``'s) and
    targets render the signal, and the
    table goes into ``iload`` (default: the description's ILOAD, whose targets and imager
    calibration it serves). With ``out``, the sweeps are kept as NetCDF (resumable) and the
    tables, plots, summary and ``sensor.toml`` written there. ``progress(stage, done,
    total)``."""

    cfg = config or ApproachConfig()
    sensor = sensor or (default_sensor() if iload is None else iload_sensor(iload))
    base = iload or sensor.iload
    ranges = np.asarray(sorted(ranges), float)
    imager = sensor.imager
    criteria = sensor_criteria(sensor, criteria, base)
    scene = cfg.scene_settings()
    desc = sensor.to_dict()
    out = None if out is None else Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

    def run(stage, sweep):
        path = None if out is None else out / f"{stage}.nc"
        cb = None if progress is None else (lambda d, n: progress(stage, d, n))
        return run_sweep(sweep, path, workers=workers, scheduler=scheduler, progress=cb)

    # the scene's own sun and the geometries the exposure cap and threshold are made for
    phases = [float(cfg.sun_phase_deg)]
    if cfg.sun:
        phases += [float(p) for p in criteria.sun_phases_deg if float(p) not in phases]
    sig = run(
        "signal",
        Sweep(
            name="oct-signal",
            task="avgsim.calibration.tasks:oct_signal",
            coords={
                "range_m": ranges.tolist(),
                "tilt_deg": [0.0, float(criteria.max_tilt_deg)],
                "tilt_azimuth_deg": [45.0],
                "sun_phase_deg": phases,
            },
            outputs=SIGNAL_OUTPUTS,
            settings={
                "iload_toml": base.to_toml(),
                "scene": scene,
                "sensor": desc,
                "spot_rel_error": float(criteria.signal_rel_error),
            },
            seed=seed,
        ),
    )
    nominal = sig.isel(tilt_deg=0, tilt_azimuth_deg=0, sun_phase_deg=0)
    signal = {k: nominal[k].values for k in SIGNAL_OUTPUTS}
    # the companion SRT spot at the envelope's edge (the dimmer of the two tilts)
    signal["srt_edge_e_per_j"] = (
        sig["srt_peak_e_per_j"].isel(sun_phase_deg=0).min(("tilt_deg", "tilt_azimuth_deg")).values
    )
    # the brightest background pixel anywhere, at the worst tilt and sun
    for b in ("850", "808"):
        k = f"sun_max_{b}_e_per_s"
        signal[k] = sig[k].max(("tilt_deg", "tilt_azimuth_deg", "sun_phase_deg")).values
    # the dimmest reflector of each target at the envelope's edge
    for role in ("srt", "lrt"):
        signal[f"{role}_dim_edge_e_per_j"] = (
            sig[f"{role}_dim_e_per_j"]
            .isel(sun_phase_deg=0)
            .min(("tilt_deg", "tilt_azimuth_deg"))
            .values
        )
    # the sun on the pixels a spot can fall on: the worst of the tilts and sun geometries,
    # but for those where the sensor sits in the cubes' return of the sun (tasks.sun_glare)
    for b in ("850", "808"):
        k = f"spot_sun_max_{b}_e_per_s"
        clear = sig[k].where(sig["sun_glare"] == 0, 0.0)
        signal[k] = clear.max(("tilt_deg", "tilt_azimuth_deg", "sun_phase_deg")).values
    cols, achieved, margin = choose_settings(signal, ranges, base, imager, criteria)
    caps = exposure_caps(signal, len(ranges), imager, criteria)
    # The acquisition envelope in range: up to the last table range before the first one
    # where the SRT companion cannot reach its margin at full power and exposure.
    short = np.flatnonzero(margin < 1.0 - 1e-6)
    envelope_m = float(ranges[short[0] - 1]) if short.size and short[0] > 0 else float(ranges[-1])
    open_il = base.replace(name="oct sizes (open gates)", oct=_open_table(ranges, cols))
    siz = run(
        "sizes",
        Sweep(
            name="oct-sizes",
            task="avgsim.calibration.tasks:acquire",
            coords={
                "range_m": ranges.tolist(),
                "tilt_deg": list(criteria.size_tilts_deg),
                "tilt_azimuth_deg": list(criteria.size_tilt_azimuths_deg),
            },
            outputs=ACQUIRE_OUTPUTS,
            settings={"iload_toml": open_il.to_toml(), "scene": scene, "sensor": desc},
            seed=seed + 1,
        ),
    )
    sizes = {
        k: siz[k].values for k in ("srt_size_min", "srt_size_max", "lrt_size_min", "lrt_size_max")
    }
    cols |= size_columns(sizes, ranges, criteria)
    table = OpticalCalibrationTable(ranges, {k: cols[k] for k in OCT_COLUMNS})
    # Each column's DART-style fit, bounded by the hardware (power, exposure) and kept from
    # lowering the threshold or tightening a gate; the fitted ILOAD uses a fit only when it
    # stays within fit_tolerance of the table at every range (the spot-size gates, ~1/R^2,
    # never do: no quadratic in R follows them over 1-100 m), else the column stays
    # tabulated (docs/oct.md). Every fit is plotted.
    bounds = {
        "fg_power_w": {"upper": criteria.max_power_w},
        "bg_power_w": {
            "upper": criteria.max_power_w
            if criteria.bg_max_power_w is None
            else criteria.bg_max_power_w
        },
        "exposure_s": {"upper": caps},
        "threshold_dn": {"lower": "column"},
    }
    fits, polys, deviation = {}, {}, {}
    for k in OCT_COLUMNS:
        b = bounds.get(k, {"lower": "column"} if k.endswith("_max") else {"upper": "column"})
        fits[k] = fit_piecewise(ranges, cols[k], criteria.split_m, **b)
        deviation[k] = fit_deviation(ranges, cols[k], fits[k], criteria.split_m)
        if deviation[k] <= criteria.fit_tolerance:
            polys[k] = fits[k]
    if polys:
        fitted = OpticalCalibrationTable(
            ranges,
            {k: cols[k] for k in OCT_COLUMNS},
            "piecewise_polynomial",
            polys,
            criteria.split_m,
        )
    else:  # no column's fit stays within the tolerance: the "fitted" table is the table
        fitted = table
    il_table = base.replace(name=f"{base.name}, OCT from renders (tabulated)", oct=table)
    il_fitted = base.replace(name=f"{base.name}, OCT from renders (DART-style fit)", oct=fitted)
    mids = np.sqrt(ranges[1:] * ranges[:-1])
    mids = mids[mids <= envelope_m]
    per = max(1, math.ceil(validation_poses / len(mids)))
    val = run(
        "validation",
        Sweep(
            name="oct-validation",
            task="avgsim.calibration.oct_table:validation_task",
            coords={"range_m": mids.tolist(), "case": list(range(per)), "sun_phase_deg": phases},
            outputs=VALIDATION_OUTPUTS,
            settings={
                "iload_toml": il_fitted.to_toml(),
                "scene": scene,
                "sensor": desc,
                "max_tilt_deg": criteria.max_tilt_deg,
                "max_roll_deg": criteria.max_roll_deg,
            },
            seed=seed + 2,
        ),
    )
    rate = float(val["success"].where(val["sun_glare"] == 0).mean())
    result = OctResult(
        table, fitted, il_table, il_fitted, achieved, margin, envelope_m, val, rate, out
    )
    if out is not None:
        _write(result, ranges, cols, criteria, cfg, seed, fits, deviation, sensor)
    return result


def validation_task(range_m, case, sun_phase_deg=None, *, seed, max_tilt_deg, max_roll_deg, **kw):
    """``tasks.acquire`` at a random envelope attitude drawn from the task's seed (``case``
    only numbers the poses of a range: the grid axis that gives each its own seed), with the
    sun at ``sun_phase_deg`` (None: the scene's)."""
    del case

    tilt, azimuth, roll = envelope_draw(seed, max_tilt_deg, max_roll_deg)
    out = acquire(range_m, tilt, azimuth, roll, seed=seed, sun_phase_deg=sun_phase_deg, **kw)
    return out | {"tilt_deg": tilt, "tilt_azimuth_deg": azimuth, "roll_deg": roll}


def _write(result, ranges, cols, criteria, cfg, seed, fits, deviation, sensor):
    out = result.out
    sun = f"sun at {cfg.sun_phase_deg:g} deg" if cfg.sun else "no sun"
    header = (
        f"# OCT generated by avgsim oct from renders of the {cfg.cube} targets, face "
        f"{cfg.face}, {sun}; criteria {json.dumps(dataclasses.asdict(criteria))}; seed {seed}\n"
        f"# {sensor.provenance()}\n"
    )
    sensor.write(out, ["avgsim oct: the sensor description the table was generated for"])
    write_text(out / "iload_oct.toml", header + result.iload.to_toml())
    write_text(out / "iload_oct_fitted.toml", header + result.iload_fitted.to_toml())
    _plot(out / "oct.png", ranges, cols, fits, criteria.split_m, result.fitted.polynomials)
    val = result.validation
    lines = [
        "# avgsim oct",
        "",
        f"Ranges {ranges[0]:g}-{ranges[-1]:g} m ({len(ranges)}); scene: {cfg.cube} cubes, "
        f"face {cfg.face}, sun {'on' if cfg.sun else 'off'}; seed {seed}.",
        "",
        sensor.provenance() + " (sensor.toml).",
        "",
        "| range (m) | fg power (W) | bg power (W) | exposure (ms) | threshold (DN) | "
        "peak (% FS) | companion margin | SRT gate (px) | LRT gate (px) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(ranges):
        lines.append(
            f"| {r:g} | {cols['fg_power_w'][i]:.4g} | {cols['bg_power_w'][i]:.4g} | "
            f"{1e3 * cols['exposure_s'][i]:.4g} | {cols['threshold_dn'][i]:.0f} | "
            f"{100 * result.achieved_peak[i]:.0f} | {result.companion_margin[i]:.2f} | "
            f"{cols['srt_spot_min'][i]:.0f}-"
            f"{cols['srt_spot_max'][i]:.0f} | {cols['lrt_spot_min'][i]:.0f}-"
            f"{cols['lrt_spot_max'][i]:.0f} |"
        )
    lines += [
        "",
        "DART-style fit (two quadratics split at "
        f"{criteria.split_m:g} m), largest deviation from the table at its ranges: "
        + ", ".join(
            f"{k} {100 * deviation[k]:.1f}%"
            + ("" if k in result.fitted.polynomials else " (tabulated)")
            for k in OCT_COLUMNS
        )
        + f". Columns within {100 * criteria.fit_tolerance:g}% use the fit in "
        "iload_oct_fitted.toml; the others stay tabulated there.",
    ]
    flat = val.stack(pose=list(val["success"].dims))
    clear = flat.where(flat["sun_glare"] == 0, drop=True)
    n, ok = int(clear["success"].size), int(clear["success"].sum())
    glare = int(flat["success"].size) - n
    verdict = "meets" if result.success_rate >= criteria.required_success else "MISSES"
    lines += [
        "",
        f"Validation (DART-style fitted table): {ok}/{n} Acquisitions succeeded "
        f"({100 * result.success_rate:.1f}%; required {100 * criteria.required_success:g}%: "
        f"{verdict}) at ranges between the table's up to the envelope's {result.envelope_m:g} m, "
        f"tilt up to {criteria.max_tilt_deg:g} deg, roll within {criteria.max_roll_deg:g} deg.",
    ]
    if "sun_phase_deg" in val.dims:
        lines += [
            "",
            "| sun phase (deg) | Acquisitions | wrong poses | false spots (mean, max) | "
            "attitude unobservable |",
            "|---|---|---|---|---|",
        ]
        for phase in val["sun_phase_deg"].values:
            cell = clear.where(clear["sun_phase_deg"] == phase, drop=True)
            wrong = int(
                (
                    (cell["srt_found"] > cell["srt_correct"])
                    | (cell["lrt_found"] > cell["lrt_correct"])
                ).sum()
            )
            fs = cell["n_false_spots"].values
            blind = (
                int((cell["attitude_observable"] == 0).sum())
                if "attitude_observable" in cell
                else 0
            )
            lines.append(
                f"| {phase:g} | {int(cell['success'].sum())}/{int(cell['success'].size)} | "
                f"{wrong} | {fs.mean() if fs.size else math.nan:.2f}, "
                f"{int(fs.max()) if fs.size else 0} | {blind} |"
            )
        lines += [
            "",
            "A pose is right within 5% of range and 5 deg of attitude; where the cycle's "
            "Cramer-Rao bound on attitude is above 5 deg (attitude unobservable), within 5% of "
            "range, and the bearing and attitude within 3 sigma of their bounds "
            "(tasks.pose_correct).",
        ]
    if glare:
        lines += [
            "",
            f"{glare} poses left out: the sensor inside the reflectors' return of the sun "
            "(tasks.sun_glare; no exposure sees a spot there).",
        ]
    failed = clear.where(clear["success"] == 0, drop=True)
    if failed["success"].size:
        lines += ["", "Failed validation poses (range m, tilt deg, azimuth deg, roll deg):"]
        for k in range(failed["success"].size):
            cell = failed.isel(pose=k)
            phase = (
                f", sun phase {float(cell['sun_phase_deg']):g}" if "sun_phase_deg" in cell else ""
            )
            lines.append(
                f"- {float(cell['range_m']):.3g} m, tilt {float(cell['tilt_deg']):.1f}, azimuth "
                f"{float(cell['tilt_azimuth_deg']):.0f}, roll {float(cell['roll_deg']):.1f}{phase}"
                f": SRT found {int(cell['srt_found'])}, LRT found {int(cell['lrt_found'])}, "
                f"false spots {int(cell['n_false_spots'])}"
            )
    write_text(out / "summary.md", "\n".join(lines) + "\n")


def _plot(path, ranges, cols, fits, split_m, used):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = np.geomspace(ranges[0], ranges[-1], 400)
    fig, axes = plt.subplots(2, 4, figsize=(14, 6.5), layout="constrained")
    units = {"fg_power_w": "W", "bg_power_w": "W", "exposure_s": "s", "threshold_dn": "DN"}
    for ax, k in zip(axes.ravel(), OCT_COLUMNS, strict=True):
        lo, hi = fits[k]
        curve = np.where(r < split_m, np.polyval(lo, r), np.polyval(hi, r))
        gate = k not in used
        ax.plot(ranges, cols[k], "o", color="C0", ms=4, label="table")
        ax.plot(r, curve, "--" if gate else "-", color="C1", lw=1,
                label="fit (not used: tabulated)" if gate else "DART-style fit")  # fmt: skip
        ax.axvline(split_m, color="0.7", lw=0.6)
        ax.set(xscale="log", title=k, xlabel="range (m)", ylabel=units.get(k, "px"))
        if np.all(np.asarray(cols[k]) > 0):
            ax.set_yscale("log")
        ax.legend(fontsize="x-small")
    save_figure(fig, path, dpi=90)
    plt.close(fig)
