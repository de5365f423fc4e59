"""Collect the study's sweep into one table, the summary and the figure (issue 14 item 3, issue 19 item 4).

    python docs/study/interpolation/aggregate.py results/interpolation docs/study/interpolation

Reads ``<results>/results.csv`` (``riapc sweep sweeps/interpolation.toml``: one row per sample and
variant label ``<controller>+scenario=<base>[+interpolation=<mode>][+ml_input_factor=<f>]``) and
writes into the output folder ``runs.csv`` (every run: base, setting, sample, controller, the
sampled disturbance and payload, the metrics), ``summary.json`` (the map per base and controller,
the paired comparison of the settings on the samples where LM's LP was infeasible and where it was
not, the ML-factor table), ``tables.md`` (the tables of ``docs/interpolation.md`` section 8, with
the per-step table of ``why.json`` when ``why.py`` has written it into the same folder) and
``map.png``.
"""

from __future__ import annotations

import csv
import json
import sys
import tomllib
from pathlib import Path

import numpy as np

from riapc.experiments import sweep

ROOT = Path(__file__).resolve().parents[3]
SWEEP = ROOT / "sweeps" / "interpolation.toml"
COLS = ("payload_mass_kg", "disturbance1_scale", "disturbance1_time_s", "max_error_rad", "rms_error_rad",
        "saturated_steps", "position_bound_violations", "infeasible_steps", "rho_max")
UNITS = {"sensor_offset": "rad", "torque_pulse": "N m"}
ML = {100.0: "_ml1e2", 1e6: "_ml1e6"}


def study() -> tuple[sweep.SweepSpec, dict[str, dict]]:
    """The sweep file and, per base, its disturbance kind and size (joint 2 and 3 at scale 1) and whether
    it samples a payload."""
    spec = sweep.load_sweep(SWEEP)
    bases = {}
    for s in spec.scenarios:
        dist = tomllib.loads(s.text)["disturbance"][0]
        bases[s.label] = {"kind": dist["kind"], "size": dist["size"], "payload": "payload_mass" in s.distributions}
    return spec, bases


def setting(variant) -> str:
    """The study's name of a variant's settings: the interpolation mode, ``_ml1e2``/``_ml1e6`` for the ML factor."""
    o = dict(variant.overrides)
    return o.get("interpolation", "lm") + ML.get(o.get("ml_input_factor"), "")


def load(results: Path, spec: sweep.SweepSpec, bases: dict[str, dict]) -> list[dict]:
    rows = []
    for r in csv.DictReader(open(results / "results.csv")):
        v = spec.variant(r["controller"])
        base = bases[v.scenario]
        row = {"base": v.scenario, "setting": setting(v), "sample": int(r["sample"]), "controller": v.controller,
               "status": r["status"]}
        for c in COLS:
            row[c] = float(r[c]) if r.get(c) not in (None, "") else None
        row["size_j2"] = row["disturbance1_scale"] * base["size"][1]  # signed size on joint 2 (joint 3 in proportion)
        row["kind"] = base["kind"]
        rows.append(row)
    return rows


def _sel(rows, **kw):
    return [r for r in rows if all(r[k] == v for k, v in kw.items())]


def threshold(runs: list[dict]) -> dict:
    """Per sign of the size: the largest |size| with a feasible run, the smallest with an infeasible one."""
    out = {}
    for sign, name in ((1, "positive"), (-1, "negative")):
        rs = [r for r in runs if np.sign(r["size_j2"]) == sign]
        ok = [abs(r["size_j2"]) for r in rs if r["infeasible_steps"] == 0]
        bad = [abs(r["size_j2"]) for r in rs if r["infeasible_steps"] > 0]
        out[name] = {"runs": len(rs), "infeasible_runs": len(bad), "largest_feasible": max(ok, default=None),
                     "smallest_infeasible": min(bad, default=None)}
    return out


def stats(runs: list[dict]) -> dict:
    if not runs:
        return {"runs": 0}
    me = np.array([r["max_error_rad"] for r in runs])
    return {"runs": len(runs), "infeasible_steps": int(sum(r["infeasible_steps"] for r in runs)),
            "saturated_steps": int(sum(r["saturated_steps"] for r in runs)),
            "max_error_median_rad": float(np.median(me)), "max_error_max_rad": float(me.max()),
            "rms_error_mean_rad": float(np.mean([r["rms_error_rad"] for r in runs])),
            "diverged": sum(r["status"] == "diverged" for r in runs)}


def summarise(rows: list[dict], bases: dict[str, dict], compare: int) -> dict:
    doc = {"map": {}, "compare": {}, "ml_factor": {}}
    for base in bases:
        for ctrl in ("iapc", "riapc"):
            lm = _sel(rows, base=base, setting="lm", controller=ctrl)
            if not lm:
                continue
            key = f"{base}/{ctrl}"
            doc["map"][key] = {"samples": len(lm), "infeasible_runs": sum(r["infeasible_steps"] > 0 for r in lm),
                               "saturated_runs": sum(r["saturated_steps"] > 0 for r in lm),
                               "threshold_size_j2": threshold(lm),
                               "unit": UNITS[bases[base]["kind"]]}
            lm_by = {r["sample"]: r for r in lm}
            there = {i for i, r in lm_by.items() if r["infeasible_steps"] > 0 and i < compare}
            elsewhere = {i for i, r in lm_by.items() if r["infeasible_steps"] == 0 and i < compare}
            cmp = {}
            for setting in ("lm", "lt", "lmt", "lmt_qp"):
                rs = _sel(rows, base=base, setting=setting, controller=ctrl)
                if not rs:
                    continue
                by = {r["sample"]: r for r in rs}
                cmp[setting] = {"lm_infeasible_samples": stats([by[i] for i in sorted(there) if i in by]),
                                "lm_feasible_samples": stats([by[i] for i in sorted(elsewhere) if i in by])}
                if setting != "lm":
                    d = [by[i]["max_error_rad"] - lm_by[i]["max_error_rad"] for i in sorted(there | elsewhere) if i in by]
                    cmp[setting]["max_error_minus_lm_rad"] = {"min": float(min(d)), "max": float(max(d))} if d else None
            cmp["samples_lm_infeasible"] = sorted(there)
            doc["compare"][key] = cmp
        ml = {}
        for setting in ("lm_ml1e2", "lm", "lm_ml1e6", "lmt_ml1e2", "lmt", "lmt_ml1e6"):
            rs = [r for r in _sel(rows, base=base, setting=setting, controller="iapc") if r["sample"] < compare]
            if rs and any(_sel(rows, base=base, setting="lm_ml1e6")):
                ml[setting] = stats(rs)
        if ml:
            doc["ml_factor"][base] = ml
    return doc


def _fmt(x, nd=3):
    return "–" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))


def tables(doc: dict) -> str:
    out = ["| base / controller | samples | LM infeasible runs | saturated runs | + size: largest feasible / smallest infeasible | − size: largest feasible / smallest infeasible |",
           "|---|---|---|---|---|---|"]
    for key, m in doc["map"].items():
        t = m["threshold_size_j2"]
        u = m["unit"]
        out.append(f"| {key} | {m['samples']} | {m['infeasible_runs']} | {m['saturated_runs']} | "
                   f"{_fmt(t['positive']['largest_feasible'], 2)} / {_fmt(t['positive']['smallest_infeasible'], 2)} {u} | "
                   f"{_fmt(t['negative']['largest_feasible'], 2)} / {_fmt(t['negative']['smallest_infeasible'], 2)} {u} |")
    out += ["", "| base / controller | mode | LM-infeasible samples | infeasible steps | saturated steps | max error median / max [rad] | mean RMS [rad] | max error − LM's, all 8 samples [rad] |",
            "|---|---|---|---|---|---|---|---|"]
    for key, cmp in doc["compare"].items():
        for mode in ("lm", "lt", "lmt", "lmt_qp"):
            if mode not in cmp:
                continue
            s = cmp[mode]["lm_infeasible_samples"]
            d = cmp[mode].get("max_error_minus_lm_rad")
            dd = "–" if not d else f"{d['min']:+.4f} .. {d['max']:+.4f}"
            if s["runs"] == 0:
                out.append(f"| {key} | {mode} | 0 | – | – | – | – | {dd} |")
                continue
            out.append(f"| {key} | {mode} | {s['runs']} | {s['infeasible_steps']} | {s['saturated_steps']} | "
                       f"{s['max_error_median_rad']:.3f} / {s['max_error_max_rad']:.3f} | {s['rms_error_mean_rad']:.4f} | {dd} |")
    out += ["", "| base (iapc, samples 0-7) | setting | infeasible steps | saturated steps | max error median / max [rad] | mean RMS [rad] |",
            "|---|---|---|---|---|---|"]
    for base, ml in doc["ml_factor"].items():
        for setting, s in ml.items():
            out.append(f"| {base} | {setting} | {s['infeasible_steps']} | {s['saturated_steps']} | "
                       f"{s['max_error_median_rad']:.3f} / {s['max_error_max_rad']:.3f} | {s['rms_error_mean_rad']:.4f} |")
    return "\n".join(out) + "\n"


def why_table(why: dict) -> str:
    """The per-step classification of ``why.py`` (LMT runs on LM-infeasible samples), per base."""
    out = ["| base | runs (iapc + riapc) | LM-infeasible steps | with a row all three plans violate | of which no input can move (j = 1 position) | a torque row | LMT feasible there (rescued) | steps using the tail | cos(D_ML, D_T), median of run medians |",
           "|---|---|---|---|---|---|---|---|---|"]
    for base, runs in why.items():
        if not runs:
            continue
        tot = {k: sum(r[k] for r in runs) for k in ("lm_infeasible", "lm_infeasible_all_vertices", "lm_infeasible_structural",
                                                     "lm_infeasible_all_vertices_torque", "rescued", "steps_tail_used", "steps")}
        li = max(tot["lm_infeasible"], 1)
        cos = float(np.median([r["cos_median"] for r in runs if r["cos_median"] is not None]))
        out.append(f"| {base} | {len(runs)} | {tot['lm_infeasible']} | {100 * tot['lm_infeasible_all_vertices'] / li:.1f} % | "
                   f"{100 * tot['lm_infeasible_structural'] / li:.1f} % | {100 * tot['lm_infeasible_all_vertices_torque'] / li:.1f} % | "
                   f"{tot['rescued']} | {tot['steps_tail_used']} of {tot['steps']} | {cos:.6f} |")
    return "\n".join(out) + "\n"


def figure(rows: list[dict], bases: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(17, 8), layout="constrained")
    for ax, base in zip(axes.ravel(), bases):
        rs = _sel(rows, base=base, setting="lm", controller="iapc")
        unc = bases[base]["payload"]
        x = [r["size_j2"] for r in rs]
        y = [r["payload_mass_kg"] if unc else r["disturbance1_time_s"] for r in rs]
        c = [np.log10(1 + r["infeasible_steps"]) for r in rs]
        sc = ax.scatter(x, y, c=c, cmap="coolwarm", vmin=0, vmax=3.2, edgecolors="k")
        ax.axvline(0.0, color="0.7", lw=0.5)
        ax.set_title(base.replace("_", " "), fontsize=9)
        ax.set_xlabel(f"signed size, joint 2 [{UNITS[bases[base]['kind']]}]")
        ax.set_ylabel("payload [kg]" if unc else "onset [s]")
    fig.colorbar(sc, ax=axes, label="log10(1 + LM infeasible steps), iapc")
    fig.suptitle("Where LM's LP (11) becomes infeasible (IAPC, 4.7-6.0 s)")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(results: Path, out: Path) -> None:
    spec, bases = study()
    rows = load(results, spec, bases)
    compare = min(spec.samples_of(lab) for lab in spec.labels if "interpolation=" in lab)  # the paired blocks' samples
    out.mkdir(parents=True, exist_ok=True)
    keys = ["base", "setting", "sample", "controller", "status", "kind", "size_j2"] + list(COLS)
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in sorted(rows, key=lambda r: (r["base"], r["setting"], r["sample"], r["controller"])):
            w.writerow(r)
    doc = summarise(rows, bases, compare)
    doc["tasks"] = len(rows)
    (out / "summary.json").write_text(json.dumps(doc, indent=1))
    text = tables(doc)
    why = out / "why.json"
    if why.is_file():
        text += "\n" + why_table(json.loads(why.read_text()))
    (out / "tables.md").write_text(text)
    figure(rows, bases, out / "map.png")
    print(f"{len(rows)} runs -> {out}/runs.csv, summary.json, tables.md, map.png")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
