"""Tables and figure of the peers study (issue 23 item 2; README.md here).

    python docs/study/peers/aggregate.py results/peers docs/study/peers

Reads ``<results>/results.csv`` (``riapc sweep docs/study/peers/sweep.toml``: one row per sample and
controller) and ``scenarios.json`` of the output folder (``scenarios.py``), and writes there
``runs.csv`` (every sweep run), ``summary.json``, ``tables.md`` and ``peers.png``.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

COLS = ("payload_mass_kg", "disturbance1_scale", "max_error_rad", "rms_error_rad", "saturated_steps",
        "position_bound_violations", "infeasible_steps", "rho_max", "wall_s", "sim_s")
#: The controller every other one is paired with, sample by sample.
PAIR_WITH = "riapc"
WORSE = 1.10  # a paired run counts as worse (better) when its max error is 10 % above (below) riapc's


def load(results: Path) -> list[dict]:
    rows = []
    for r in csv.DictReader(open(results / "results.csv")):
        row = {"controller": r["controller"], "sample": int(r["sample"]), "status": r["status"], "error": r["error"] or None}
        for c in COLS:
            row[c] = float(r[c]) if r.get(c) not in (None, "") else None
        rows.append(row)
    return rows


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def _stats(rs: list[dict]) -> dict:
    ok = [r for r in rs if r["status"] == "ok" and r["max_error_rad"] is not None]
    e = np.array([r["max_error_rad"] for r in ok])
    wall = np.array([r["wall_s"] / r["sim_s"] for r in ok if r["wall_s"] and r["sim_s"]])
    return {"runs": len(rs), "not_ok": len(rs) - len(ok), "errors": sorted({r["error"] for r in rs if r["error"]}),
            "max_error_median": _pct(e, 50), "max_error_p95": _pct(e, 95), "max_error_max": float(e.max()) if e.size else None,
            "rms_error_mean": float(np.mean([r["rms_error_rad"] for r in ok])) if ok else None,
            "saturated_runs": sum(r["saturated_steps"] > 0 for r in ok),
            "saturated_steps": int(sum(r["saturated_steps"] for r in ok)),
            "infeasible_runs": sum(r["infeasible_steps"] > 0 for r in ok),
            "infeasible_steps": int(sum(r["infeasible_steps"] for r in ok)),
            "violation_runs": sum(r["position_bound_violations"] > 0 for r in ok),
            "violation_steps": int(sum(r["position_bound_violations"] for r in ok)),
            "wall_per_sim_s_median": _pct(wall, 50)}


def _paired(rows: list[dict], other: str) -> dict:
    """Sample by sample: ``other``'s max error over :data:`PAIR_WITH`'s (the same plant and disturbance)."""
    by = {(r["controller"], r["sample"]): r for r in rows if r["status"] == "ok" and r["max_error_rad"]}
    q = np.array([by[(other, s)]["max_error_rad"] / r["max_error_rad"] for (c, s), r in by.items()
                  if c == PAIR_WITH and (other, s) in by])
    return {"pairs": int(q.size), "ratio_median": _pct(q, 50), "ratio_p5": _pct(q, 5), "ratio_p95": _pct(q, 95),
            "ratio_max": float(q.max()) if q.size else None, "worse_by_10pct": int((q > WORSE).sum()),
            "better_by_10pct": int((q < 1 / WORSE).sum())}


def _order(label: str) -> tuple[int, str]:
    """Sweep labels (``qp_mpc+qp_solver=daqp``) in the order of scenarios.CONTROLLERS."""
    from scenarios import CONTROLLERS

    name = label.split("+")[0]
    return (CONTROLLERS.index(name) if name in CONTROLLERS else len(CONTROLLERS), label)


def summarize(rows: list[dict], scen: dict) -> dict:
    ctrls = sorted(dict.fromkeys(r["controller"] for r in rows), key=_order)
    out = {"scenarios_commands": scen.get("commands"), "sweep": {c: _stats([r for r in rows if r["controller"] == c]) for c in ctrls},
           "paired": {f"{c} / {PAIR_WITH}": _paired(rows, c) for c in ctrls if c != PAIR_WITH}, "scenarios": []}
    for r in scen.get("runs", []):
        t_inf = np.asarray(r.get("infeasible_times_s", []))
        windows = {f"{d:g}-{d + 0.5:g} s": int(((t_inf >= d) & (t_inf < d + 0.5)).sum()) for d in (4.8, 16.0)}
        out["scenarios"].append({"infeasible_in_disturbance_windows": windows, **{k: r.get(k) for k in (
            "scenario", "controller", "overrides", "diverged", "error", "max_abs_error_rad", "rms_error_rad", "saturated_steps",
            "infeasible_steps", "position_bound_violations", "rho_max", "sim_s", "wall_s", "step_us_median",
            "step_us_p99", "step_us_max")}})
    return out


def tables(s: dict) -> str:
    lines = ["## Section 6 scenarios (both disturbances; library engine)", "",
             "| scenario | controller | max e2 | max e3 | RMS e2 | RMS e3 | sat | infeas (in 4.8-5.3 s + 16.0-16.5 s) | viol "
             "| step µs median / p99 / worst |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in s["scenarios"]:
        e, q = r["max_abs_error_rad"], r["rms_error_rad"]
        how = ", ".join(f"{k}={v}" for k, v in (r.get("overrides") or {}).items())
        lines.append(f"| {r['scenario']} | {r['controller']}{f' ({how})' if how else ''}"
                     f"{' (diverged)' if r['diverged'] else ''} "
                     f"| {e[1]:.4f} | {e[2]:.4f} | {q[1]:.4f} | {q[2]:.4f} | {r['saturated_steps']} | {r['infeasible_steps']} "
                     f"({' + '.join(str(v) for v in r['infeasible_in_disturbance_windows'].values())}) "
                     f"| {r['position_bound_violations']} | {r['step_us_median']:.1f} / {r['step_us_p99']:.0f} / "
                     f"{r['step_us_max']:.0f} |")
    lines += ["", "## Payload sweep (40 samples, 4.5-6.0 s): totals per controller", "",
              "| controller | runs | not ok | max err median | p95 | max | RMS mean | sat runs (steps) | infeas runs (steps) "
              "| viol runs (steps) | wall s per sim s (median) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for k, v in s["sweep"].items():
        lines.append(f"| {k} | {v['runs']} | {v['not_ok']} | {v['max_error_median']:.4f} | {v['max_error_p95']:.4f} | "
                     f"{v['max_error_max']:.4f} | {v['rms_error_mean']:.4f} | {v['saturated_runs']} ({v['saturated_steps']}) | "
                     f"{v['infeasible_runs']} ({v['infeasible_steps']}) | {v['violation_runs']} ({v['violation_steps']}) | "
                     f"{v['wall_per_sim_s_median']:.2f} |")
    lines += ["", f"## Payload sweep, paired samples: max error / {PAIR_WITH}'s", "",
              "| pair | pairs | median | p5 | p95 | max | worse by > 10 % | better by > 10 % |", "|---|---|---|---|---|---|---|---|"]
    for k, v in s["paired"].items():
        lines.append(f"| {k} | {v['pairs']} | {v['ratio_median']:.3f} | {v['ratio_p5']:.3f} | {v['ratio_p95']:.3f} | "
                     f"{v['ratio_max']:.3f} | {v['worse_by_10pct']} | {v['better_by_10pct']} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], scen: dict, path: Path) -> None:
    from riapc.control import catalogue
    from riapc.report.plots import pyplot, save_png

    def style(c: str) -> dict:
        e = catalogue.CATALOGUE.get(c.split("+")[0])
        return {"color": e.color if e else None, "ls": e.linestyle if e else "-"}

    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(19, 4.4))
    for ax, name in zip(axes[:2], ("nominal", "uncertain")):
        for r in scen.get("runs", []):
            if r["scenario"] == name:
                ax.plot(r["trace"]["t"], np.abs(r["trace"]["e2"]), lw=0.9, label=r["controller"], **style(r["controller"]))
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|q_ref - q| joint 2 [rad]")
        ax.set_title(f"section 6 {name}")
        ax.legend(fontsize=7)
    ax = axes[2]
    for c in dict.fromkeys(r["controller"] for r in rows):
        rs = sorted((r["payload_mass_kg"], r["max_error_rad"]) for r in rows if r["controller"] == c and r["max_error_rad"])
        st = style(c)
        ax.plot([p for p, _ in rs], [e for _, e in rs], ".", ms=5, color=st["color"], label=c)
    ax.set_xlabel("payload (+ the scenario's) [kg]")
    ax.set_ylabel("max error over joints, 4.5-6.0 s [rad]")
    ax.set_title("payload sweep (sweeps/payload.toml)")
    ax.legend(fontsize=7)
    ax = axes[3]
    runs = [r for r in scen.get("runs", []) if r["scenario"] == "nominal"]
    x = np.arange(len(runs))
    for i, r in enumerate(runs):
        st = style(r["controller"])
        ax.bar(i - 0.2, r["step_us_median"], 0.4, color=st["color"])
        ax.bar(i + 0.2, r["step_us_p99"], 0.4, color=st["color"], alpha=0.45)
    ax.axhline(1000.0, color="k", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels([r["controller"] for r in runs], rotation=20, fontsize=8)
    ax.set_ylabel("controller step [µs]: median (solid), p99 (light)")
    ax.set_title("per-step cost, nominal (library loop; dashed: 1 ms)")
    fig.tight_layout()
    save_png(fig, path, dpi=110)


def main(results: str, out: str) -> None:
    results_p, out_p = Path(results), Path(out)
    rows = load(results_p)
    scen = json.loads((out_p / "scenarios.json").read_text())
    with open(out_p / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    s = summarize(rows, scen)
    (out_p / "summary.json").write_text(json.dumps(s, indent=1))
    (out_p / "tables.md").write_text(tables(s))
    figure(rows, scen, out_p / "peers.png")
    print(tables(s))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
