"""Plots of an approach run (PNG, matplotlib's Agg backend: no display needed)."""

import numpy as np

from avgsim.files import save_figure

__all__ = ["approach_plots"]

_MODES = ("standby", "acquisition", "track", "spot", "segment", "diagnostic")


def approach_plots(rows, out, *, crops=(), bound_label=None):
    """Write ``range.png`` (estimated and true range vs time), ``errors.png`` (range error
    in % and attitude error in degrees vs true range, with the Cramer-Rao bound of the
    table's ``*_crlb_*`` columns; ``bound_label`` says what noise it assumes),
    ``modes.png`` (the mode timeline) and, given ``crops``
    (``(cycle, range_m, role, image)``, as ``run_approach`` collects them), ``spots.png``
    (up to eight spot images along the run) into the folder ``out``; returns their paths."""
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
    order = np.argsort(rt)
    sigma_label = "" if bound_label is None else f", {bound_label}"
    a1.plot(rt[ok], 100 * col["range_error_m"][ok] / rt[ok], ".", color="C0", label="error")
    if "range_crlb_m" in col:
        bound = 100 * col["range_crlb_m"][order] / rt[order]
        a1.plot(
            rt[order],
            bound,
            "-",
            color="k",
            lw=0.8,
            label=f"Cramer-Rao bound (1 sigma){sigma_label}",
        )
        a1.plot(rt[order], -bound, "-", color="k", lw=0.8)
        a2.plot(
            rt[order],
            col["attitude_crlb_deg"][order],
            "-",
            color="k",
            lw=0.8,
            label="Cramer-Rao bound (RMS)",
        )
    if "range_ideal_error_m" in col and np.isfinite(col["range_ideal_error_m"]).any():
        ideal = np.isfinite(col["range_ideal_error_m"][order])
        a1.plot(
            rt[order][ideal],
            100 * col["range_ideal_error_m"][order][ideal] / rt[order][ideal],
            "--",
            color="C3",
            lw=0.8,
            label="the solution on ideal spots (the pair's motion)",
        )
    a1.axhline(0, color="0.5", lw=0.8)
    a1.set(ylabel="range error (%)", xscale="log", title="Errors vs range")
    a1.legend(fontsize="small")
    a2.plot(rt[ok], col["attitude_error_deg"][ok], ".", color="C1", label="error")
    a2.set(xlabel="true range (m)", ylabel="attitude error (deg)", xscale="log", yscale="log")
    a2.legend(fontsize="small")
    a2.invert_xaxis()
    paths.append(_save(fig, out, "errors.png"))

    fig, ax = plt.subplots(figsize=(7, 2.5), layout="constrained")
    level = np.array([_MODES.index(m) if m in _MODES else -1 for m in col["mode"]])
    ax.step(t, level, where="post", color="C2")
    used = sorted(set(level))
    ax.set_yticks(used, [_MODES[k] for k in used])
    ax.set(xlabel="time (s)", title="Mode")
    paths.append(_save(fig, out, "modes.png"))

    if crops:
        pick = [crops[k] for k in np.unique(np.linspace(0, len(crops) - 1, 8).round().astype(int))]
        fig, axes = plt.subplots(1, len(pick), figsize=(1.6 * len(pick), 2.0), layout="constrained")
        for ax, (cycle, rng, role, img) in zip(np.atleast_1d(axes), pick, strict=True):
            ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
            ax.set_title(f"{rng:.1f} m {role.upper()}\ncycle {cycle}", fontsize="small")
            ax.set_xticks([])
            ax.set_yticks([])
        fig.suptitle("Spots (fg - bg, DN 0-255)", fontsize="small")
        paths.append(_save(fig, out, "spots.png"))
    return paths


def _save(fig, out, name):
    import matplotlib.pyplot as plt

    path = out / name
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
