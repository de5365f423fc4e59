"""Markdown tables of the reproduction study from the JSON files next to this script.

    python docs/study/make_tables.py > /tmp/tables.md
"""
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent


def rows(name):
    return json.loads((HERE / name).read_text())


def fmt(r, cols):
    e, g, ra = r["max_abs_error_rad"], r["max_error_growth_rad"], r["rms_after_5s"]
    vals = {
        "max j2": f"{e[1]:.3f}", "max j3": f"{e[2]:.3f}", "growth j2": f"{g[1]:.3f}", "growth j3": f"{g[2]:.3f}",
        "rms>5s j2": f"{ra[1]:.3f}", "rms>5s j3": f"{ra[2]:.3f}", "sat": str(r["saturated_steps"]),
        "viol": str(r["position_bound_violations"]), "infeas": str(r["infeasible_steps"]),
        "rho_max": f"{r['rho_max']:.2f}", "alpha_max": f"{r['alpha_max']:.2f}",
    }
    return [vals[c] for c in cols]


COLS = ["max j2", "max j3", "growth j2", "growth j3", "rms>5s j2", "rms>5s j3", "sat", "infeas", "rho_max", "alpha_max"]


def table(data, keys):
    head = keys + COLS
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in data:
        kv = {"scenario": r["scenario"], "disturbance": r["disturbance"], "controller": r["controller"],
              "reading": ", ".join(f"{k}={v}" for k, v in r["overrides"].items()) or "default",
              "horizon": str(r["overrides"].get("horizon", 10))}
        out.append("| " + " | ".join([kv[k] for k in keys] + fmt(r, COLS)) + " |")
    return "\n".join(out)


if __name__ == "__main__":
    print("### Disturbance models (disturbance_models.json)\n")
    print(table(rows("disturbance_models.json"), ["scenario", "disturbance", "controller"]))
    print("\n### Robust-term readings (robust_readings.json)\n")
    print(table(rows("robust_readings.json"), ["scenario", "disturbance", "controller", "reading"]))
    print("\n### Horizon (horizon.json, iapc)\n")
    print(table(rows("horizon.json"), ["scenario", "disturbance", "horizon"]))
