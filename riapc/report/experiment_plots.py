"""Figures of ``riapc sweep``, ``riapc verify`` and ``riapc bench`` (drawn from plain rows and arrays,
so that this layer needs nothing of :mod:`riapc.experiments`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from riapc.report.plots import pyplot, save_png

__all__ = ["sweep_figures", "verify_figures", "bench_figure"]


def sweep_figures(rows: Sequence[Mapping[str, Any]], controllers: Sequence[str], out: str | Path) -> list[Path]:
    """``max_error.png`` (box plot of each run's maximum error per controller) and
    ``error_vs_payload.png`` (maximum error against payload mass) into ``out``.

    Parameters
    ----------
    rows : sequence of mapping
        Sweep result rows with ``controller``, ``max_error_rad`` [rad] (None: no metrics) and
        ``payload_mass_kg`` [kg].
    controllers : sequence of str
        In the order of the boxes and legend.
    out : str or Path

    Returns
    -------
    list of Path
    """
    plt = pyplot()
    out = Path(out)
    runs = [r for r in rows if r.get("max_error_rad") is not None]
    paths = []
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    data = [[r["max_error_rad"] for r in runs if r["controller"] == c] for c in controllers]
    keep = [(c, d) for c, d in zip(controllers, data) if d]
    if keep:
        ax.boxplot([d for _, d in keep], tick_labels=[c for c, _ in keep], showfliers=True)
    ax.set_ylabel("max |q_ref - q| over joints [rad]")
    ax.set_title("maximum tracking error per run")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    paths.append(save_png(fig, out / "max_error.png", dpi=110))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for c in controllers:
        mine = [r for r in runs if r["controller"] == c]
        if mine:
            ax.scatter([r["payload_mass_kg"] for r in mine], [r["max_error_rad"] for r in mine], s=14, label=c, alpha=0.8)
    ax.set_xlabel("payload mass [kg]")
    ax.set_ylabel("max |q_ref - q| over joints [rad]")
    ax.set_title("maximum error against payload")
    ax.grid(True, alpha=0.3)
    if runs:
        ax.legend()
    fig.tight_layout()
    paths.append(save_png(fig, out / "error_vs_payload.png", dpi=110))
    return paths


def verify_figures(
    t: np.ndarray, radius: Mapping[str, np.ndarray], gain_margin_db: np.ndarray, phase_margin_deg: np.ndarray,
    radius_png: str | Path, margins_png: str | Path,
) -> tuple[Path, Path]:
    """The two figures of ``riapc verify``.

    Parameters
    ----------
    t : (P,) ndarray
        Check-point times [s].
    radius : mapping
        ``{"lq", "ml", "interpolated", "uncertain_lq", "uncertain_interpolated"}`` -> (P,) spectral
        radii [-].
    gain_margin_db, phase_margin_deg : (P, n) ndarray
        Per input [dB], [deg].
    radius_png, margins_png : str or Path
        Output files.
    """
    plt = pyplot()
    labels = {"lq": "LQ", "ml": "ML", "interpolated": "interpolated (worst a)",
              "uncertain_lq": "uncertain plant, LQ", "uncertain_interpolated": "uncertain plant, interpolated",
              "lmt": "LMT with the tail (worst weights)", "uncertain_lmt": "uncertain plant, LMT"}
    styles = {"lq": "-", "ml": "-", "interpolated": "--", "uncertain_lq": ":", "uncertain_interpolated": "-.",
              "lmt": "--", "uncertain_lmt": "-."}
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key, r in radius.items():
        ax.plot(t, r, styles[key], label=labels[key])
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("spectral radius of A - BK [-]")
    ax.set_title(f"Closed-loop spectral radius along the reference ({int(np.size(t))} points)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    p1 = save_png(fig, radius_png, dpi=120)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for i in range(gain_margin_db.shape[1]):
        a1.plot(t, np.abs(gain_margin_db[:, i]), label=f"input {i + 1}")
        a2.plot(t, phase_margin_deg[:, i], label=f"input {i + 1}")
    a1.set_ylabel("|gain margin| [dB]")
    a2.set_ylabel("phase margin [deg]")
    a2.set_xlabel("t [s]")
    a1.set_title("LQ loop broken at each torque input (others closed)")
    a1.legend(fontsize=7, ncol=3)
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    p2 = save_png(fig, margins_png, dpi=120)
    return p1, p2


def bench_figure(results: Sequence[Mapping[str, Any]], controller_order: Sequence[str], path: str | Path,
                 base_horizon: int = 10, colors: Mapping[str, str | None] | None = None) -> Path:
    """``bench.png``: median per-step cost against the horizon n_c (left, the arm with the most
    horizons) and against the number of joints at ``base_horizon`` (right), log scales, one line per
    configuration label (controller, core, variant).

    Parameters
    ----------
    results : sequence of mapping
        ``riapc bench`` rows: ``label``, ``controller``, ``core``, ``arm``, ``n_joints``, ``horizon``,
        ``median_us`` [us] (rows without ``label``/``arm``, of older documents, count as one arm).
    controller_order : sequence of str
        Legend order (every controller of ``results`` must be in it).
    path : str or Path
    base_horizon : int
        The horizon of the joints axis [samples].
    colors : mapping of str to str, optional
        Line colour per controller (the catalogue's).
    """
    plt = pyplot()
    rows = [{"label": f"{r['controller']} {r.get('core', 'numpy')}", "arm": "arm", "n_joints": 6, **r} for r in results]
    order = list(controller_order)
    labels = sorted({r["label"] for r in rows}, key=lambda lab: (order.index(lab.split()[0]), lab))
    per_arm: dict[str, set[int]] = {}
    for r in rows:
        per_arm.setdefault(r["arm"], set()).add(r["horizon"])
    main_arm = max(per_arm, key=lambda a: len(per_arm[a]))
    markers = {"native": "s", "numpy": "o", "osqp": "o", "daqp": "^"}
    fig, (ax_h, ax_n) = plt.subplots(1, 2, figsize=(11, 5.2), sharey=True)
    cmap = plt.get_cmap("tab10")
    for i, lab in enumerate(labels):
        words = lab.split()
        color = (colors or {}).get(words[0]) or cmap(i % 10)
        style = dict(color=color, ls="--" if "numpy" in words else "-", marker=markers.get(words[1] if len(words) > 1 else "", "o"),
                     mfc="none" if any(w in words for w in ("reference", "daqp", "lmt")) else color, ms=5, lw=1.3)
        if "reference" in words:
            style["ls"] = ":" if "numpy" in words else "-."
        if "lmt" in words:
            style["marker"] = "x"
        hs = sorted((r["horizon"], r["median_us"]) for r in rows if r["label"] == lab and r["arm"] == main_arm)
        if len(hs) > 1:
            ax_h.plot([h for h, _ in hs], [c for _, c in hs], label=lab, **style)
        elif hs:
            ax_h.plot([hs[0][0]], [hs[0][1]], label=f"{lab} (n_c={hs[0][0]} only)", **{**style, "ls": "none"})
        js = sorted((r["n_joints"], r["median_us"], r["arm"]) for r in rows if r["label"] == lab
                    and r["horizon"] == base_horizon)
        if js:
            ax_n.plot([j for j, _, _ in js], [c for _, c, _ in js], **style)
    arms = sorted({(r["n_joints"], r["arm"]) for r in rows if r["horizon"] == base_horizon})
    for ax in (ax_h, ax_n):
        ax.axhline(1000.0, color="k", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.25)
    ax_h.set_xscale("log")
    ax_h.set_xticks(sorted(per_arm[main_arm]))
    ax_h.set_xticklabels([str(h) for h in sorted(per_arm[main_arm])])
    ax_h.minorticks_off()
    ax_h.set_xlabel(f"control horizon n_c [samples] ({main_arm})")
    ax_h.set_ylabel("median cost per step [us] (dashed black: the 1 ms period)")
    ax_h.set_title("cost against n_c")
    ax_n.set_xscale("log")
    ax_n.set_xticks([j for j, _ in arms])
    ax_n.set_xticklabels([f"{j}\n{a}" for j, a in arms])
    ax_n.minorticks_off()
    ax_n.set_xlabel(f"number of joints (n_c = {base_horizon})")
    ax_n.set_title("cost against joints")
    fig.legend(*ax_h.get_legend_handles_labels(), loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.suptitle("per-step controller cost (riapc bench)")
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    return save_png(fig, path, dpi=110)
