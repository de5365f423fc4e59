"""Tables and figure of the linearisation study (issue 22 item 3; README.md here).

    python docs/study/linearization/aggregate.py results/linearization docs/study/linearization

Reads ``<results>/results.csv`` (``riapc sweep docs/study/linearization/sweep.toml``: one row per
sample and variant ``<controller>+scenario=<base>+core=auto+linearization=<choice>``) and
``scenarios.json`` of the output folder (``scenarios.py``), and writes there ``runs.csv`` (every
sweep run), ``summary.json``, ``tables.md`` and ``linearization.png``.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from riapc.experiments import sweep  # noqa: E402

HERE = Path(__file__).resolve().parent
SWEEP = HERE / "sweep.toml"
COLS = ("payload_mass_kg", "disturbance1_scale", "disturbance1_time_s", "max_error_rad", "rms_error_rad",
        "saturated_steps", "position_bound_violations", "infeasible_steps", "rho_max")
WORSE = 1.10  # a paired run counts as worse (better) when its max error is 10 % above (below) the other's


def load(results: Path) -> list[dict]:
    spec = sweep.load_sweep(SWEEP)
    rows = []
    for r in csv.DictReader(open(results / "results.csv")):
        v = spec.variant(r["controller"])
        o = dict(v.overrides)
        row = {"base": v.scenario, "controller": v.controller, "linearization": o.get("linearization", "state"),
               "sample": int(r["sample"]), "status": r["status"]}
        for c in COLS:
            row[c] = float(r[c]) if r.get(c) not in (None, "") else None
        rows.append(row)
    return rows


def _stats(rs: list[dict]) -> dict:
    ok = [r for r in rs if r["status"] == "ok" and r["max_error_rad"] is not None]
    e = np.array([r["max_error_rad"] for r in ok]) if ok else np.array([np.nan])
    return {"runs": len(rs), "not_ok": len(rs) - len(ok), "max_error_median": float(np.median(e)),
            "max_error_p95": float(np.percentile(e, 95)), "max_error_max": float(e.max()),
            "rms_error_mean": float(np.mean([r["rms_error_rad"] for r in ok])) if ok else None,
            "saturated_runs": sum(r["saturated_steps"] > 0 for r in ok),
            "saturated_steps": int(sum(r["saturated_steps"] for r in ok)),
            "infeasible_runs": sum(r["infeasible_steps"] > 0 for r in ok),
            "infeasible_steps": int(sum(r["infeasible_steps"] for r in ok)),
            "violation_runs": sum(r["position_bound_violations"] > 0 for r in ok),
            "violation_steps": int(sum(r["position_bound_violations"] for r in ok))}


#: Bins of state's max error for the paired comparison [rad]: near the reference, a large excursion, far off.
BINS = ((0.0, 0.2), (0.2, 1.0), (1.0, np.inf))


def _paired(rows: list[dict], other: str, lo: float = 0.0, hi: float = np.inf) -> dict:
    """Sample by sample, ``other`` against ``state``: the ratio of the max errors (pairs whose
    state max error is in [lo, hi) rad)."""
    by = {(r["base"], r["controller"], r["sample"], r["linearization"]): r for r in rows}
    ratios, worse, better = [], 0, 0
    for (b, c, s, lin), r in by.items():
        if lin != "state" or (b, c, s, other) not in by:
            continue
        o = by[(b, c, s, other)]
        if r["max_error_rad"] is None or o["max_error_rad"] is None or not lo <= r["max_error_rad"] < hi:
            continue
        q = o["max_error_rad"] / r["max_error_rad"]
        ratios.append(q)
        worse += q > WORSE
        better += q < 1 / WORSE
    q = np.array(ratios) if ratios else np.array([np.nan])
    return {"pairs": len(ratios), "ratio_median": float(np.median(q)), "ratio_p5": float(np.percentile(q, 5)),
            "ratio_p95": float(np.percentile(q, 95)), "ratio_max": float(q.max()), "worse_by_10pct": int(worse),
            "better_by_10pct": int(better)}


def against_lm_map(rows: list[dict]) -> dict | None:
    """This sweep's "state" runs (core auto: native) against the interpolation study's LM map (numpy core,
    docs/study/interpolation/runs.csv): the same samples, so the same runs up to the cores' round-off."""
    path = HERE.parent / "interpolation" / "runs.csv"
    if not path.is_file():
        return None
    old = {(r["base"], r["controller"], int(r["sample"])): r for r in csv.DictReader(open(path)) if r["setting"] == "lm"}
    new = {(r["base"], r["controller"], r["sample"]): r for r in rows if r["linearization"] == "state"}
    both = sorted(set(old) & set(new))
    diff = [abs(float(old[k]["max_error_rad"]) - new[k]["max_error_rad"]) for k in both]
    return {"pairs": len(both), "max_abs_diff_max_error_rad": max(diff, default=None),
            "runs_with_other_saturated_steps": sum(float(old[k]["saturated_steps"]) != new[k]["saturated_steps"] for k in both),
            "runs_with_other_infeasible_steps": sum(float(old[k]["infeasible_steps"]) != new[k]["infeasible_steps"] for k in both)}


def summarize(rows: list[dict], scen: dict) -> dict:
    lins = sorted({r["linearization"] for r in rows}, key=lambda x: (x != "state", x))
    out = {"sweep": {}, "sweep_total": {}, "paired": {}, "scenarios": [], "state_vs_lm_map": against_lm_map(rows)}
    for base in dict.fromkeys(r["base"] for r in rows):
        for c in dict.fromkeys(r["controller"] for r in rows):
            for lin in lins:
                rs = [r for r in rows if r["base"] == base and r["controller"] == c and r["linearization"] == lin]
                if rs:
                    out["sweep"][f"{base} {c} {lin}"] = _stats(rs)
    for c in dict.fromkeys(r["controller"] for r in rows):
        for lin in lins:
            out["sweep_total"][f"{c} {lin}"] = _stats([r for r in rows if r["controller"] == c and r["linearization"] == lin])
    for lin in lins[1:]:
        for c in dict.fromkeys(r["controller"] for r in rows):
            rs = [r for r in rows if r["controller"] == c]
            out["paired"][f"{c} {lin} / state"] = _paired(rs, lin)
            for lo, hi in BINS:
                out["paired"][f"{c} {lin} / state, state max error {lo:g}-{hi:g} rad"] = _paired(rs, lin, lo, hi)
    for r in scen.get("runs", []):
        t_inf = np.asarray(r.get("infeasible_times_s", []))
        windows = {f"{d:g}-{d + 0.5:g} s": int(((t_inf >= d) & (t_inf < d + 0.5)).sum()) for d in (4.8, 16.0)}
        out["scenarios"].append({"infeasible_in_disturbance_windows": windows, **{k: r[k] for k in (
                                 "scenario", "controller", "linearization", "diverged",
                                                    "max_abs_error_rad", "rms_error_rad", "saturated_steps",
                                                    "infeasible_steps", "position_bound_violations", "rho_max",
                                                    "step_us_median", "step_us_p99", "step_us_max")}})
    return out


def tables(s: dict) -> str:
    lines = ["## Section 6 scenarios (0-23.5 s, both disturbances; library engine)", "",
             "| scenario | controller | linearization | max e2 | max e3 | RMS e2 | RMS e3 | sat | infeas (in 4.8-5.3 s + 16.0-16.5 s) | viol | rho max | step µs (median / p99 / max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in s["scenarios"]:
        e, q = r["max_abs_error_rad"], r["rms_error_rad"]
        lines.append(f"| {r['scenario']} | {r['controller']} | {r['linearization']}{' (diverged)' if r['diverged'] else ''} "
                     f"| {e[1]:.4f} | {e[2]:.4f} | {q[1]:.4f} | {q[2]:.4f} | {r['saturated_steps']} | {r['infeasible_steps']} "
                     f"({' + '.join(str(v) for v in r['infeasible_in_disturbance_windows'].values())}) "
                     f"| {r['position_bound_violations']} | {r['rho_max']:.2f} | {r['step_us_median']:.1f} / "
                     f"{r['step_us_p99']:.1f} / {r['step_us_max']:.0f} |")
    lines += ["", "## Interpolation sweep (8 bases x 32 samples, 4.7-6.0 s): totals per controller", "",
              "| controller linearization | runs | not ok | max err median | p95 | max | RMS mean | sat runs (steps) | infeas runs (steps) | viol runs (steps) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for k, v in s["sweep_total"].items():
        lines.append(f"| {k} | {v['runs']} | {v['not_ok']} | {v['max_error_median']:.4f} | {v['max_error_p95']:.4f} | "
                     f"{v['max_error_max']:.4f} | {v['rms_error_mean']:.4f} | {v['saturated_runs']} ({v['saturated_steps']}) | "
                     f"{v['infeasible_runs']} ({v['infeasible_steps']}) | {v['violation_runs']} ({v['violation_steps']}) |")
    lines += ["", "## Paired samples: max error of the other linearisation / state's", "",
              "| pair | pairs | median | p5 | p95 | max | worse by > 10 % | better by > 10 % |", "|---|---|---|---|---|---|---|---|"]
    for k, v in s["paired"].items():
        lines.append(f"| {k} | {v['pairs']} | {v['ratio_median']:.3f} | {v['ratio_p5']:.3f} | {v['ratio_p95']:.3f} | "
                     f"{v['ratio_max']:.3f} | {v['worse_by_10pct']} | {v['better_by_10pct']} |")
    x = s.get("state_vs_lm_map")
    if x:
        lines += ["", f"Cross-check: the {x['pairs']} \"state\" runs (native core) against the same samples of the "
                  f"interpolation study's LM map (numpy core, docs/study/interpolation/runs.csv): max errors within "
                  f"{x['max_abs_diff_max_error_rad']:.1e} rad, {x['runs_with_other_saturated_steps']} runs with another "
                  f"count of saturated steps, {x['runs_with_other_infeasible_steps']} with another count of infeasible steps."]
    lines += ["", "## Interpolation sweep per base", "",
              "| base controller linearization | runs | not ok | max err median | p95 | max | sat runs | infeas runs (steps) | viol runs |",
              "|---|---|---|---|---|---|---|---|---|"]
    for k, v in s["sweep"].items():
        lines.append(f"| {k} | {v['runs']} | {v['not_ok']} | {v['max_error_median']:.4f} | {v['max_error_p95']:.4f} | "
                     f"{v['max_error_max']:.4f} | {v['saturated_runs']} | {v['infeasible_runs']} ({v['infeasible_steps']}) | "
                     f"{v['violation_runs']} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], scen: dict, path: Path) -> None:
    from riapc.report.plots import pyplot, save_png

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3))
    ax = axes[0]
    by = {(r["base"], r["controller"], r["sample"], r["linearization"]): r for r in rows}
    bases = list(dict.fromkeys(r["base"] for r in rows))
    others = sorted({r["linearization"] for r in rows} - {"state"})
    for i, base in enumerate(bases):
        xs, ys = [], []
        for (b, c, s, lin), r in by.items():
            o = by.get((b, c, s, others[0])) if others else None
            if b == base and lin == "state" and o and r["max_error_rad"] and o["max_error_rad"]:
                xs.append(r["max_error_rad"])
                ys.append(o["max_error_rad"])
        ax.loglog(xs, ys, ".", ms=4, label=base, color=plt.get_cmap("tab10")(i))
    lim = [min(r["max_error_rad"] for r in rows if r["max_error_rad"]), max(r["max_error_rad"] for r in rows if r["max_error_rad"])]
    ax.plot(lim, lim, "k-", lw=0.8)
    ax.set_xlabel("max error, linearization = state [rad]")
    ax.set_ylabel(f"max error, linearization = {others[0] if others else '-'} [rad]")
    ax.set_title("interpolation sweep, paired samples (iapc, riapc)")
    ax.legend(fontsize=6)
    for ax, name in zip(axes[1:], ("nominal", "uncertain")):
        for r in scen.get("runs", []):
            if r["scenario"] == name and r["controller"] == "riapc":
                ax.plot(r["trace"]["t"], np.abs(r["trace"]["e2"]), lw=0.9, label=f"riapc {r['linearization']}, |e2|")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|q_ref - q| joint 2 [rad]")
        ax.set_title(f"section 6 {name}")
        ax.legend(fontsize=7)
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
    figure(rows, scen, out_p / "linearization.png")
    print(tables(s))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
