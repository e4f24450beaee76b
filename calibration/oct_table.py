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
from avgsim.scenes.cornercube import LASER_MAX_POWER_W, LASER_MIN_POWER_W
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, iload_sensor

__all__ = [
    "OCT_RANGES",
    "OctCriteria",
    "OctResult",
    "choose_settings",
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
    max_exposure_s: float = 0.05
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
    for i, r in enumerate(ranges):
        searched = iload.targets_to_search(r)
        energy = _energy_80(signal, i, r, iload, imager, c)
        peak = (c.peak_fraction * 255.0 - imager.offset) / gain / energy  # e-/J, brightest
        companion = signal["srt_edge_e_per_j"][i] if "lrt" in searched else np.nan
        for _ in range(50):  # the threshold depends on the exposure, the exposure on it
            power, exposure = _split(energy, c)
            bg_power, threshold = _background(signal, i, power, exposure, imager, c)
            if not (np.isfinite(companion) and companion > 0):
                break
            # the LRT is recognised only with an SRT spot beside it: lift the energy until
            # the brightest SRT reflector reaches companion_factor x the threshold (the
            # threshold grows with the exposure, up to a full well's shot noise: iterate
            # until neither moves, or the exposure is at its cap)
            need = c.companion_factor * threshold / gain / companion
            at_cap = power >= c.max_power_w and exposure >= c.max_exposure_s
            if need <= energy * (1 + 1e-9) or at_cap:
                break
            energy = need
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


def _split(energy, c):
    """Power and exposure of a laser energy: along P / t = max_power / knee_exposure, then
    exposure alone at max_power, capped at max_exposure."""
    power = min(c.max_power_w, math.sqrt(energy * c.max_power_w / c.knee_exposure_s))
    power = max(power, c.min_power_w)
    return power, min(energy / power, c.max_exposure_s)


def _background(signal, i, power, exposure, imager, c):
    """Background power nulling the non-retro laser background, and the threshold: k sigma
    of the difference at the brightest background pixel."""
    gain, fw = imager.gain, imager.full_well
    b850, b808 = signal["bg_sum_850_e_per_j"][i], signal["bg_sum_808_e_per_j"][i]
    ratio = b850 / b808 if b808 > 0 and np.isfinite(b808) else 1.0
    bg_low = c.min_power_w if c.bg_min_power_w is None else c.bg_min_power_w
    bg_high = c.max_power_w if c.bg_max_power_w is None else c.bg_max_power_w
    bg_power = float(np.clip(power * ratio, bg_low, bg_high))
    # both exposures see the sun through both of the filter's bands (ImagerModel.frame_pair)
    sun = sum(signal[f"sun_max_{b}_e_per_s"][i] for b in ("850", "808")) * exposure
    laser = signal["bg_max_850_e_per_j"][i] * exposure * np.array([power, bg_power])
    signal_e = np.minimum(sun + laser, fw)  # noise at most that of a full well
    var_e = 2 * imager.read_noise**2 + 2 * imager.dark_current * exposure + signal_e.sum()
    sigma_dn = math.sqrt(gain**2 * var_e + 2.0 / 12.0)
    return bg_power, max(c.min_threshold_dn, math.ceil(c.threshold_k * sigma_dn))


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
    lower) or a number (a hardware limit: the laser's power, the exposure the cycle
    allows), enforced on a dense grid over each piece. A piece with fewer than three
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
            lb = (
                ref
                if lower == "column"
                else np.full(dense.size, -np.inf if lower is None else lower)
            )
            ub = (
                ref
                if upper == "column"
                else np.full(dense.size, np.inf if upper is None else upper)
            )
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
            ref_f = np.interp(np.log(fine), np.log(r), v)
            Bf = np.stack([(fine / scale) ** 2, fine / scale, np.ones_like(fine)], -1)
            if lower is not None:
                lb_f = ref_f if lower == "column" else np.full(fine.size, lower)
                q0 = q0 + np.array([0.0, 0.0, max(np.max(lb_f - Bf @ q0), 0.0)])
            if upper is not None:
                ub_f = ref_f if upper == "column" else np.full(fine.size, upper)
                q0 = q0 - np.array([0.0, 0.0, max(np.max(Bf @ q0 - ub_f), 0.0)])
        coeffs[k] = q0 / np.array([scale**2, scale, 1.0])
    return coeffs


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
    for the background power; None where they are the foreground's), and a validation roll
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

    sig = run(
        "signal",
        Sweep(
            name="oct-signal",
            task="avgsim.calibration.tasks:oct_signal",
            coords={
                "range_m": ranges.tolist(),
                "tilt_deg": [0.0, float(criteria.max_tilt_deg)],
                "tilt_azimuth_deg": [45.0],
            },
            outputs=SIGNAL_OUTPUTS,
            settings={"iload_toml": base.to_toml(), "scene": scene, "sensor": desc},
            seed=seed,
        ),
    )
    nominal = sig.isel(tilt_deg=0, tilt_azimuth_deg=0)
    signal = {k: nominal[k].values for k in SIGNAL_OUTPUTS}
    # the companion SRT spot at the envelope's edge (the dimmer of the two tilts)
    signal["srt_edge_e_per_j"] = (
        sig["srt_peak_e_per_j"].min(("tilt_deg", "tilt_azimuth_deg")).values
    )
    cols, achieved, margin = choose_settings(signal, ranges, base, imager, criteria)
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
        "exposure_s": {"upper": criteria.max_exposure_s},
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
            coords={"range_m": mids.tolist(), "case": list(range(per))},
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
    rate = float(val["success"].mean())
    result = OctResult(
        table, fitted, il_table, il_fitted, achieved, margin, envelope_m, val, rate, out
    )
    if out is not None:
        _write(result, ranges, cols, criteria, cfg, seed, fits, deviation, sensor)
    return result


def validation_task(range_m, case, *, seed, max_tilt_deg, max_roll_deg, **kw):
    """``tasks.acquire`` at a random envelope attitude drawn from the task's seed (``case``
    only numbers the poses of a range: the grid axis that gives each its own seed)."""
    del case

    tilt, azimuth, roll = envelope_draw(seed, max_tilt_deg, max_roll_deg)
    out = acquire(range_m, tilt, azimuth, roll, seed=seed, **kw)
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
    n = int(val["success"].size)
    ok = int(val["success"].sum())
    verdict = "meets" if result.success_rate >= criteria.required_success else "MISSES"
    lines += [
        "",
        f"Validation (DART-style fitted table): {ok}/{n} Acquisitions succeeded "
        f"({100 * result.success_rate:.1f}%; required {100 * criteria.required_success:g}%: "
        f"{verdict}) at ranges between the table's up to the envelope's {result.envelope_m:g} m, "
        f"tilt up to {criteria.max_tilt_deg:g} deg, roll within {criteria.max_roll_deg:g} deg.",
    ]
    if result.envelope_m < ranges[-1]:
        lines += [
            "",
            f"Beyond {result.envelope_m:g} m the brightest SRT reflector at "
            f"{criteria.max_tilt_deg:g} deg tilt stays below {criteria.companion_factor:g} x the "
            "threshold even at full power and exposure (companion margin < 1), and the LRT is "
            "recognised only with an SRT spot beside it: the table still covers those ranges "
            "(at smaller tilts), the validation does not.",
        ]
    failed = val.where(val["success"] == 0, drop=True)
    if failed.sizes and int(failed["success"].notnull().sum()):
        lines += ["", "Failed validation poses (range m, tilt deg, azimuth deg, roll deg):"]
        for r in failed["range_m"].values:
            for c in failed["case"].values:
                cell = val.sel(range_m=r, case=c)
                if int(cell["success"]) == 0:
                    lines.append(
                        f"- {r:.3g} m, tilt {float(cell['tilt_deg']):.1f}, azimuth "
                        f"{float(cell['tilt_azimuth_deg']):.0f}, roll {float(cell['roll_deg']):.1f}"
                        f": SRT found {int(cell['srt_found'])}, LRT found {int(cell['lrt_found'])}"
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
