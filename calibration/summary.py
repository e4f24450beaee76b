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
            }
        )
    return out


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
    if timing:
        n = max(int(timing.get("cycles", len(rows))), 1)
        if "render_s" in timing:
            split = (
                f"render {1e3 * timing['render_s'] / n:.0f} ms, "
                f"compose {1e3 * timing['compose_s'] / n:.1f} ms"
            )
        else:
            split = f"render and compose {1e3 * timing['render_compose_s'] / n:.0f} ms"
        lines += ["", f"Per cycle: {split}, pipeline {1e3 * timing['pipeline_s'] / n:.1f} ms."]
    return "\n".join(lines) + "\n"
