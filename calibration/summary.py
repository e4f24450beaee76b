"""The run summary: error statistics per range band, as a table and as markdown."""

import numpy as np

__all__ = ["RANGE_BANDS", "band_statistics", "summary_markdown"]

#: Range bands of the summary, metres (lower edge inclusive).
RANGE_BANDS = ((1.0, 5.0), (5.0, 10.0), (10.0, 30.0), (30.0, 60.0), (60.0, 100.0), (100.0, 300.0))


def band_statistics(rows, bands=RANGE_BANDS):
    """Per range band (by true range): cycles, cycles with a pose, confident poses, wrong
    poses, and the RMS and largest range error (m, and % of range) and attitude error (deg)
    of the poses."""
    rng = np.array([r["range_true_m"] for r in rows], float)
    err = np.array([r["range_error_m"] for r in rows], float)
    att = np.array([r["attitude_error_deg"] for r in rows], float)
    conf = np.array([r["confidence"] for r in rows], float)
    wrong = np.array([r["wrong_pose"] for r in rows], float)
    out = []
    for lo, hi in bands:
        m = (rng >= lo) & (rng < hi)
        if not m.any():
            continue
        p = m & np.isfinite(err)
        rel = 100 * np.abs(err[p]) / rng[p]
        out.append(
            {
                "band_m": f"{lo:g}-{hi:g}",
                "cycles": int(m.sum()),
                "poses": int(p.sum()),
                "confident": int((conf[m] > 0).sum()),
                "wrong": int(wrong[m].sum()),
                "range_rms_m": float(np.sqrt(np.mean(err[p] ** 2))) if p.any() else np.nan,
                "range_max_pct": float(rel.max()) if p.any() else np.nan,
                "attitude_rms_deg": float(np.sqrt(np.mean(att[p] ** 2))) if p.any() else np.nan,
                "attitude_max_deg": float(att[p].max()) if p.any() else np.nan,
                **_against_bound(rows, m & (conf > 0) & np.isfinite(err)),
            }
        )
    return out


def _against_bound(rows, m):
    """The confident poses of a band against their per-cycle Cramer-Rao bound: RMS error
    over RMS bound (range, attitude), the mean range error in units of the bound, and the
    range figures again without the flight solution's own error at the pair's motion
    (``range_ideal_error_m``); each over the poses whose bound (and ideal error) is known,
    ``bounded`` of them."""
    keys = ("range_crlb_m", "attitude_crlb_deg", "range_ideal_error_m")
    if not m.any() or not all(k in rows[0] for k in keys):
        return {}

    def col(name):
        return np.array([r[name] for r in rows], float)

    err, bound, ideal = col("range_error_m"), col("range_crlb_m"), col("range_ideal_error_m")
    att, att_bound = col("attitude_error_deg"), col("attitude_crlb_deg")
    known = m & np.isfinite(bound) & (bound > 0)
    if not known.any():
        return {}
    still = known & np.isfinite(ideal)
    att_known = m & np.isfinite(att_bound) & (att_bound > 0)
    rms = lambda v: float(np.sqrt(np.mean(v**2))) if v.size else np.nan  # noqa: E731
    return {
        "bounded": int(known.sum()),
        "range_over_bound": rms(err[known]) / rms(bound[known]),
        "range_mean_sigma": float(np.mean(err[known] / bound[known])),
        "range_still_over_bound": rms((err - ideal)[still]) / rms(bound[still]),
        "range_still_mean_sigma": float(np.mean(((err - ideal) / bound)[still]))
        if still.any()
        else np.nan,
        "attitude_over_bound": rms(att[att_known]) / rms(att_bound[att_known]),
    }


def summary_markdown(rows, *, title, timing=None, interrupted=False, notes=()):
    """A markdown summary of a run: what it was, per-band statistics, timing."""
    stats = band_statistics(rows)
    modes = [r["mode"] for r in rows]
    lines = [f"# {title}", ""]
    if interrupted:
        lines += ["**Interrupted**: the table holds the cycles run before the interruption.", ""]
    lines += [
        f"{len(rows)} cycles; modes: "
        + ", ".join(f"{m} {modes.count(m)}" for m in dict.fromkeys(modes)),
        "",
    ]
    lines += list(notes) + ([""] if notes else [])
    head = (
        "| range band (m) | cycles | poses | confident | wrong | range RMS (m) | "
        "range max (%) | attitude RMS (deg) | attitude max (deg) |"
    )
    lines += [head, "|" + "---|" * 9]
    for s in stats:
        lines.append(
            f"| {s['band_m']} | {s['cycles']} | {s['poses']} | {s['confident']} | {s['wrong']} "
            f"| {s['range_rms_m']:.4f} | {s['range_max_pct']:.3f} | {s['attitude_rms_deg']:.3f} "
            f"| {s['attitude_max_deg']:.3f} |"
        )
    bounded = [s for s in stats if "range_over_bound" in s]
    if bounded:
        lines += [
            "",
            "Confident poses against the per-cycle Cramer-Rao bound (`range_crlb_m`, "
            "`attitude_crlb_deg`; RMS error over RMS bound, mean error in bounds), the range "
            "also without the solution's own error at the pair's motion "
            "(`range_ideal_error_m`):",
            "",
            "| range band (m) | poses | range / bound | range mean (sigma) | without motion: "
            "range / bound | mean (sigma) | attitude / bound |",
            "|" + "---|" * 7,
        ]
        for s in bounded:
            lines.append(
                f"| {s['band_m']} | {s['bounded']} | {s['range_over_bound']:.2f} "
                f"| {s['range_mean_sigma']:+.2f} "
                f"| {s['range_still_over_bound']:.2f} | {s['range_still_mean_sigma']:+.2f} "
                f"| {s['attitude_over_bound']:.2f} |"
            )
    if timing:
        n = max(int(timing.get("cycles", len(rows))), 1)
        if "render_s" in timing:
            split = (
                f"render {1e3 * timing['render_s'] / n:.0f} ms, "
                f"compose {1e3 * timing['compose_s'] / n:.1f} ms"
            )
        else:
            split = f"render and compose {1e3 * timing['render_compose_s'] / n:.0f} ms"
        bound = (
            f", the per-cycle bound {1e3 * timing['bound_s'] / n:.1f} ms"
            if "bound_s" in timing
            else ""
        )
        lines += [
            "",
            f"Per cycle: {split}, pipeline {1e3 * timing['pipeline_s'] / n:.1f} ms{bound}.",
        ]
    return "\n".join(lines) + "\n"
