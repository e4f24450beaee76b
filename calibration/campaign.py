"""The sequence fault campaign: the flight sensor over many seeded approaches on drawn spots,
each with one class of fault, and what it did (docs/flight-sensor.md, "Fault campaign").

Each approach (``campaign_task``, one task of the sweep engine, so it runs on local
workers or Dask and resumes) draws from its seed: the target set (OE-like or DART, both
on ``spot_iload``), a closing trajectory inside 1.5-300 m (log-uniform start, 10 s, the
attitude wandering up to 8 deg at up to 1 deg/s; tilt and roll offsets inside, or at the
edge of, the envelope), and one fault class of ``FAULTS``:

- ``none``;
- ``glints``: 1-4 foreground-only spots of 300-3000 DN 3-15 px from random reflectors
  (inside the ROIs), in each frame with probability 0.5;
- ``hot_pixels``: 1-8 hot pixels 2-12 px from reflectors, saturated, in both exposures
  (dark current does not know which laser is on), and cosmic-ray hits: single saturated
  pixels in one foreground exposure (one frame in five) 2-12 px from a reflector;
- ``occlusion``: one reflector hidden for 2-15 cycles;
- ``dropout``: every reflector hidden for 1-20 cycles;
- ``flare``: a saturated foreground flare (sigma 4 px) 10-60 px from the target for 1-5
  cycles;
- ``fov_edge``: the line of sight 7.2-7.9 deg off-axis (reflectors at the field's edge);
- ``range_error``: the first Acquisition command's range 15-25% off, the truth inside the
  gate as the sensor applies it (|R - R_est| <= 0.25 R_est);
- ``sun``: the sun's disc in the field, saturated in both exposures, 40-200 px away.

The host model (``HostModel``) re-sends Acquisition after 10 cycles without a target. A
confident pose is wrong when its range is more than 5% or its attitude more than 5 deg
from the truth (the approach table's ``wrong_pose``).
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import beta

from avgsim.calibration.sweep import Sweep, run_sweep
from avgsim.files import write_text
from avgsim.pipeline import messages as msg
from avgsim.pipeline.attitude import rotation_angle
from avgsim.pipeline.iload import spot_iload
from avgsim.pipeline.sensor import PERIOD, Mode, Sensor
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.sim.host import HostModel, fly
from avgsim.sim.trajectory import approach
from avgsim.sim.truth import pose_wrong

__all__ = [
    "FAULTS",
    "OUTPUTS",
    "TARGET_SETS",
    "ApproachDraw",
    "campaign_sweep",
    "campaign_table",
    "campaign_task",
    "draw_approach",
    "fault_source",
    "run_campaign",
    "score",
    "wrong_rate_bound",
]

FAULTS = (
    "none",
    "glints",
    "hot_pixels",
    "occlusion",
    "dropout",
    "flare",
    "fov_edge",
    "range_error",
    "sun",
)
TARGET_SETS = ("oe", "dart")
DURATION_S = 10.0

OUTPUTS = (
    "target_set",
    "fault",
    "start_range_m",
    "end_range_m",
    "frames",
    "found_rows",
    "confident_rows",
    "confident_wrong",
    "first_confident_s",
    "reacquire_s",
    "acquisition_s",
    "track_s",
    "host_commands",
    "max_range_error_rel",
    "max_attitude_error_deg",
)


@dataclass(frozen=True)
class ApproachDraw:
    """What one approach of the campaign draws from its seed (``draw_approach``).

    Parameters
    ----------
    target_set : int
        Index into TARGET_SETS.
    fault : str
        One of FAULTS.
    start_range_m, end_range_m : float
    trajectory : Trajectory
    range_estimate : float
        The first Acquisition command's range, m.
    noise_dn : float
        Frame noise, DN RMS.
    source_seed : int
        The frame source's seed (its noise and the glints' draws).
    hidden_set : set of (str, int)
        The reflectors an occlusion or a dropout hides, during ``hidden_span`` (s).
    hidden_span : (float, float)
    n_glints, n_hot : int
        Glints per frame at most, hot pixels.
    flare_span : (float, float)
        When the flare shines, s.
    flare_off, sun_off : (2,) ndarray
        The flare's and the sun's disc offsets from the reflectors' centre, pixels.
    hot_offsets : (n_hot, 2) ndarray
        The hot pixels' offsets from reflectors, pixels.
    """

    target_set: int
    fault: str
    start_range_m: float
    end_range_m: float
    trajectory: object
    range_estimate: float
    noise_dn: float
    source_seed: int
    hidden_set: frozenset
    hidden_span: tuple
    n_glints: int
    n_hot: int
    flare_span: tuple
    flare_off: np.ndarray
    sun_off: np.ndarray
    hot_offsets: np.ndarray

    def hidden(self, t):
        """The reflectors hidden at time ``t`` (s): a set of (role, index)."""
        return self.hidden_set if self.hidden_span[0] <= t < self.hidden_span[1] else set()


def draw_approach(case, *, seed, duration_s=DURATION_S):
    """One approach of the campaign drawn from ``seed``: the target set, the fault class
    (``FAULTS[case]`` in turn; a random one for ``case < 0``), the trajectory and what the
    fault does (the module docstring).

    Parameters
    ----------
    case : int
    seed : int
    duration_s : float

    Returns
    -------
    ApproachDraw
    """
    rng = np.random.default_rng(seed)
    kind = int(rng.integers(len(TARGET_SETS)))
    fault = FAULTS[int(case) % len(FAULTS)] if case >= 0 else FAULTS[rng.integers(len(FAULTS))]
    il = spot_iload(TARGET_SETS[kind])
    r0 = float(np.exp(rng.uniform(np.log(1.5 / 0.6), np.log(300.0))))
    r1 = max(1.5, r0 * rng.uniform(0.6, 0.95))
    edge = rng.random() < 0.3  # attitude at the envelope's edge
    tilt = np.radians(rng.uniform(12.0, 16.0) if edge else rng.uniform(0.0, 10.0))
    tilt_dir = rng.uniform(0, 2 * np.pi)
    roll_max = 70.0 if TARGET_SETS[kind] == "dart" else 170.0
    roll = np.radians(rng.uniform(-roll_max, roll_max))
    if fault == "fov_edge":
        off = np.radians(rng.uniform(7.2, 7.9))
        a = rng.uniform(0, 2 * np.pi)
        los = (off * np.cos(a), off * np.sin(a))
    else:
        los = tuple(np.radians(rng.uniform(-5.0, 5.0, 2)))
    tr = approach(
        r0,
        r1,
        duration_s,
        los=los,
        attitude=(tilt * np.cos(tilt_dir), tilt * np.sin(tilt_dir), roll),
        seed=int(rng.integers(2**31)),
    )
    roles = {"srt": il.srt.n_reflectors, "lrt": il.lrt.n_reflectors}
    start, span = tr.start, duration_s
    hidden_span, hidden_set = (math.inf, -math.inf), set()
    if fault == "occlusion":
        role = str(rng.choice(["srt", "lrt"]))
        hidden_set = {(role, int(rng.integers(roles[role])))}
        t0 = start + rng.uniform(1.0, 0.6 * span)
        hidden_span = (t0, t0 + 0.1 * rng.integers(2, 16))
    elif fault == "dropout":
        hidden_set = {(role, k) for role, n in roles.items() for k in range(n)}
        t0 = start + rng.uniform(2.0, 0.6 * span)
        hidden_span = (t0, t0 + 0.1 * rng.integers(1, 21))
    n_glints = int(rng.integers(1, 5))
    n_hot = int(rng.integers(1, 9))
    flare_t0 = start + rng.uniform(1.0, 0.8 * span)
    flare_span = (flare_t0, flare_t0 + 0.1 * rng.integers(1, 6))
    flare_off = rng.uniform(10, 60) * np.array([np.cos(a := rng.uniform(0, 7)), np.sin(a)])
    sun_off = rng.uniform(40, 200) * np.array([np.cos(b := rng.uniform(0, 7)), np.sin(b)])
    hot_offsets = rng.uniform(2, 12, (n_hot, 2)) * rng.choice([-1, 1], (n_hot, 2))
    noise_dn = float(rng.uniform(1.0, 3.0))
    source_seed = int(rng.integers(2**31))
    # the range estimate: the truth within the gate as the sensor applies it,
    # |R - R_est| <= 0.25 R_est (15-25% off for range_error, up to 10% otherwise)
    g = rng.choice([-1, 1]) * (
        rng.uniform(0.15, 0.25) if fault == "range_error" else rng.uniform(0, 0.1)
    )
    return ApproachDraw(
        target_set=kind,
        fault=fault,
        start_range_m=r0,
        end_range_m=r1,
        trajectory=tr,
        range_estimate=float(tr.range(start)) / (1.0 + g),
        noise_dn=noise_dn,
        source_seed=source_seed,
        hidden_set=frozenset(hidden_set),
        hidden_span=hidden_span,
        n_glints=n_glints,
        n_hot=n_hot,
        flare_span=flare_span,
        flare_off=flare_off,
        sun_off=sun_off,
        hot_offsets=hot_offsets,
    )


def fault_source(draw, iload):
    """The drawn-spot frame source of an approach with its fault: the reflectors of
    ``iload`` at the truth, the fault's extra spots (glints, hot pixels and cosmic-ray hits,
    the flare, the sun's disc) and hidden reflectors, the drawn frame noise.

    Parameters
    ----------
    draw : ApproachDraw
    iload : Iload
        The spot ILOAD of the draw's target set.

    Returns
    -------
    SpotFrameSource
    """
    fault, tr = draw.fault, draw.trajectory
    sigma = {"hot_pixels": 0.25, "flare": 4.0, "sun": 25.0}.get(fault, 1.2)
    px0 = np.vstack(list(SpotFrameSource(iload).reflector_pixels(*tr(tr.start)).values()))
    hot_pixels = px0[np.arange(draw.n_hot) % len(px0)] + draw.hot_offsets  # fixed on the imager

    def extras(t, r):
        px = np.vstack(list(src.reflector_pixels(*tr(t)).values()))
        x, y, total, fg = [], [], [], []
        if fault == "glints":
            for _ in range(draw.n_glints):
                if r.random() < 0.5:
                    c = px[r.integers(len(px))] + r.uniform(3, 15) * r.choice([-1, 1], 2)
                    x.append(c[0]), y.append(c[1]), total.append(r.uniform(300, 3000))
                    fg.append(True)
        elif fault == "hot_pixels":
            for k in range(draw.n_hot):  # fixed pixels beside reflectors
                c = np.round(hot_pixels[k])
                x.append(c[0]), y.append(c[1]), total.append(400.0), fg.append(False)
            if r.random() < 0.2:  # a cosmic-ray hit, in the foreground only
                c = np.round(px[r.integers(len(px))] + r.uniform(2, 12) * r.choice([-1, 1], 2))
                x.append(c[0]), y.append(c[1]), total.append(400.0), fg.append(True)
        elif fault == "flare" and draw.flare_span[0] <= t < draw.flare_span[1]:
            c = px.mean(axis=0) + draw.flare_off
            x.append(c[0]), y.append(c[1]), total.append(3e5), fg.append(True)
        elif fault == "sun":
            c = px.mean(axis=0) + draw.sun_off
            x.append(c[0]), y.append(c[1]), total.append(5e8), fg.append(False)
        return np.array(x), np.array(y), np.array(total), np.array(fg, bool), sigma

    src = SpotFrameSource(
        iload,
        extras=extras if fault in ("glints", "hot_pixels", "flare", "sun") else None,
        hidden=draw.hidden,
        noise_dn=draw.noise_dn,
        seed=draw.source_seed,
        roi_noise_only=True,
    )
    return src


def score(draw, cycles):
    """The outcomes (OUTPUTS) of an approach flown cycle by cycle.

    Parameters
    ----------
    draw : ApproachDraw
    cycles : iterable of Cycle
        ``sim.host.fly``'s cycles of the approach.

    Returns
    -------
    dict
        OUTPUTS as floats (``target_set`` and ``fault`` as indices into TARGET_SETS and
        FAULTS); a confident pose is wrong by ``sim.truth.pose_wrong``.
    """
    tr, start = draw.trajectory, draw.trajectory.start
    out = dict.fromkeys(OUTPUTS, 0.0)
    out.update(
        target_set=draw.target_set,
        fault=FAULTS.index(draw.fault),
        start_range_m=draw.start_range_m,
        end_range_m=draw.end_range_m,
        first_confident_s=math.nan,
        reacquire_s=math.nan,
        max_range_error_rel=0.0,
        max_attitude_error_deg=0.0,
    )
    hidden_end = draw.hidden_span[1]
    for c in cycles:
        out["frames"] += 1
        out["acquisition_s"] += PERIOD[c.mode] if c.mode == Mode.ACQUISITION else 0.0
        out["track_s"] += PERIOD[c.mode] if c.mode == Mode.TRACK else 0.0
        out["host_commands"] += c.command is not None
        if c.track is None:
            continue
        R, t = tr(c.epoch_s)
        true = float(np.linalg.norm(t))
        any_found = False
        for role in ("srt", "lrt"):
            v = c.track.target(role)
            if not v.found:
                continue
            any_found = True
            out["found_rows"] += 1
            if not v.confidence:
                continue
            out["confident_rows"] += 1
            rel = abs(v.range - true) / true
            att = math.degrees(float(rotation_angle(v.R_sensor_target, R)))
            out["max_range_error_rel"] = max(out["max_range_error_rel"], rel)
            out["max_attitude_error_deg"] = max(out["max_attitude_error_deg"], att)
            out["confident_wrong"] += pose_wrong(rel, att)
            if math.isnan(out["first_confident_s"]):
                out["first_confident_s"] = c.time_s - start
        dropout_over = draw.fault == "dropout" and c.time_s >= hidden_end
        if any_found and dropout_over and math.isnan(out["reacquire_s"]):
            out["reacquire_s"] = c.time_s - hidden_end
    if draw.fault == "dropout" and math.isnan(out["reacquire_s"]) and hidden_end < tr.end:
        out["reacquire_s"] = math.inf  # never found again (NaN: the run ended in the dropout)
    return {k: float(v) for k, v in out.items()}


def campaign_task(case, *, seed, duration_s=DURATION_S):
    """One seeded approach with one fault class, flown on drawn spots with the campaign's
    host (``HostModel``'s defaults, seeded by ``seed``).

    Parameters
    ----------
    case : int
        The approach's index: ``FAULTS[case % len(FAULTS)]`` is its fault class.
    seed : int
    duration_s : float

    Returns
    -------
    dict
        The scalar outcomes of OUTPUTS (``score``).
    """
    draw = draw_approach(case, seed=seed, duration_s=duration_s)
    il = spot_iload(TARGET_SETS[draw.target_set])
    sensor = Sensor(il)
    sensor.command(msg.AcquisitionCommand(range_estimate=draw.range_estimate))
    cycles = fly(sensor, fault_source(draw, il), draw.trajectory, host=HostModel(seed=seed))
    return score(draw, cycles)


def campaign_sweep(n_approaches, *, seed=0, duration_s=DURATION_S):
    """The campaign as a Sweep: ``n_approaches`` cases, the fault classes in turn, each
    approach ``duration_s`` simulated seconds long."""

    return Sweep(
        name="fault campaign",
        task="avgsim.calibration.campaign:campaign_task",
        coords={"case": list(range(int(n_approaches)))},
        outputs=OUTPUTS,
        settings={"duration_s": float(duration_s)},
        seed=int(seed),
    )


def wrong_rate_bound(wrong, frames, confidence=0.95):
    """The one-sided upper confidence bound of the rate of confident wrong poses per frame.

    Clopper-Pearson: the rate ``p`` at which ``wrong`` or fewer wrong poses in ``frames``
    frames have probability ``1 - confidence``; for none, ``1 - (1 - confidence) ** (1 /
    frames)``, about ``3 / frames`` at 95% (what "zero" proves).

    Parameters
    ----------
    wrong, frames : int
    confidence : float

    Returns
    -------
    float
        Per frame; NaN without frames.
    """
    wrong, frames = int(wrong), int(frames)
    if frames <= 0:
        return math.nan
    if wrong >= frames:
        return 1.0
    return float(beta.ppf(confidence, wrong + 1, frames - wrong))


def campaign_table(ds):
    """Per fault class and target set: the markdown table of docs/flight-sensor.md."""
    fault = ds["fault"].values.astype(int)
    kind = ds["target_set"].values.astype(int)
    lines = [
        "| fault | targets | approaches | frames | confident wrong (95% upper bound per frame) "
        "| confident / found rows "
        "| first confidence (s, median / p99) | re-acquire after a dropout (s, median / p99) "
        "| time in Acquisition / Track |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def pct(a, q):
        a = a[np.isfinite(a)]
        return f"{np.percentile(a, q):.1f}" if a.size else "-"

    for f, name in enumerate(FAULTS):
        for k, tset in enumerate(TARGET_SETS):
            m = (fault == f) & (kind == k)
            if not m.any():
                continue
            sel = ds.isel(case=np.flatnonzero(m))
            frames = float(sel["frames"].sum())
            first = sel["first_confident_s"].values
            re = sel["reacquire_s"].values
            reacq = "-"
            if name == "dropout":
                reacq = f"{pct(re, 50)} / {pct(re, 99)}"
                if np.isinf(re).any():
                    reacq += f" ({int(np.isinf(re).sum())} never)"
            conf = float(sel["confident_rows"].sum()) / max(float(sel["found_rows"].sum()), 1)
            total = float(sel["acquisition_s"].sum() + sel["track_s"].sum())
            wrong = int(sel["confident_wrong"].sum())
            bound = wrong_rate_bound(wrong, frames)
            lines.append(
                f"| {name} | {tset} | {int(m.sum())} | {frames:.0f} | "
                f"{wrong} (< {bound:.1e}) | {conf:.2f} | "
                f"{pct(first, 50)} / {pct(first, 99)} ({int(np.sum(np.isnan(first)))} never) | "
                f"{reacq} | "
                f"{float(sel['acquisition_s'].sum()) / total:.2f} / "
                f"{float(sel['track_s'].sum()) / total:.2f} |"
            )
    return "\n".join(lines) + "\n"


def run_campaign(
    out,
    n_approaches=1000,
    *,
    seed=0,
    duration_s=DURATION_S,
    workers=None,
    scheduler=None,
    progress=None,
):
    """Run (or resume) the campaign into the folder ``out``: ``campaign.nc`` (one row per
    approach, OUTPUTS, with the fault and target-set names as coordinates) and
    ``summary.md`` (``campaign_table``). Returns the Dataset."""

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = run_sweep(
        campaign_sweep(n_approaches, seed=seed, duration_s=duration_s),
        out / "campaign.nc",
        workers=workers,
        scheduler=scheduler,
        tasks_per_worker=50,
        checkpoint_every=50,
        progress=progress,
    )
    ds = ds.assign_coords(
        fault_name=("case", [FAULTS[int(f)] for f in ds["fault"].values]),
        target_set_name=("case", [TARGET_SETS[int(k)] for k in ds["target_set"].values]),
    )
    frames = int(ds["frames"].sum())
    wrong = int(ds["confident_wrong"].sum())
    text = (
        f"# avgsim campaign\n\n{n_approaches} seeded approaches on drawn spots (seed {seed}), "
        f"{frames} frames; confident wrong poses: {wrong} (95% upper bound "
        f"{wrong_rate_bound(wrong, frames):.1e} per frame).\n\n" + campaign_table(ds)
    )
    write_text(out / "summary.md", text)
    return ds
