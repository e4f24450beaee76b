"""Plots of an approach run (PNG, matplotlib's Agg backend: no display needed)."""

import numpy as np

__all__ = ["approach_plots"]

_MODES = ("standby", "acquisition", "track", "spot", "segment", "diagnostic")


def approach_plots(rows, out):
    """Write ``range.png`` (estimated and true range vs time), ``errors.png`` (range error
    in % and attitude error in degrees vs true range) and ``modes.png`` (the mode timeline)
    into the folder ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}
    paths = []
    if not rows:
        return paths
    t, rt, re = col["time_s"], col["range_true_m"], col["range_est_m"]

    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    ax.plot(col["epoch_s"], rt, "-", color="0.5", label="truth")
    ax.plot(col["epoch_s"], re, ".", color="C0", label="estimate")
    ax.set(xlabel="time (s)", ylabel="range (m)", yscale="log", title="Range")
    ax.legend()
    paths.append(_save(fig, out, "range.png"))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, layout="constrained")
    ok = np.isfinite(re)
    a1.plot(rt[ok], 100 * col["range_error_m"][ok] / rt[ok], ".", color="C0")
    a1.axhline(0, color="0.5", lw=0.8)
    a1.set(ylabel="range error (%)", xscale="log", title="Errors vs range")
    a2.plot(rt[ok], col["attitude_error_deg"][ok], ".", color="C1")
    a2.set(xlabel="true range (m)", ylabel="attitude error (deg)", xscale="log")
    a2.invert_xaxis()
    paths.append(_save(fig, out, "errors.png"))

    fig, ax = plt.subplots(figsize=(7, 2.5), layout="constrained")
    level = np.array([_MODES.index(m) if m in _MODES else -1 for m in col["mode"]])
    ax.step(t, level, where="post", color="C2")
    used = sorted(set(level))
    ax.set_yticks(used, [_MODES[k] for k in used])
    ax.set(xlabel="time (s)", title="Mode")
    paths.append(_save(fig, out, "modes.png"))
    return paths


def _save(fig, out, name):
    import matplotlib.pyplot as plt

    path = out / name
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
