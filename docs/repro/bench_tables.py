"""The tables of docs/bench.md from a `riapc bench` document.

    python docs/repro/bench_tables.py docs/bench.json > /tmp/bench_tables.md

Peers at n_c = 10 on the PUMA-560, median against n_c (PUMA-560), median (p99) against the number
of joints at n_c = 10, and the ratios of the optimisation peers to native RIAPC (both
linearisations), all from the one run of the document.
"""

from __future__ import annotations

import json
import sys


def _f(x: float) -> str:
    return f"{x:.1f}" if x < 1000 else f"{x:.0f}"


def tables(doc: dict) -> str:
    rows = doc["results"]
    base = doc["axes"]["base_horizon"]
    out = [f"### peers, PUMA-560, n_c = {base}", "",
           "| configuration | steps | median µs | p99 µs | worst µs | of which the solver (median) | gain err |",
           "|---|---|---|---|---|---|---|"]
    for r in sorted((r for r in rows if r["arm"] == "puma560" and r["horizon"] == base), key=lambda r: r["median_us"]):
        sv = r.get("qp_solver_only")
        g = r.get("gain_rel_err_max")
        out.append(f"| {r['label']} | {r['steps']} | {_f(r['median_us'])} | {_f(r['p99_us'])} | {_f(r['max_us'])} | "
                   f"{_f(sv['median_us']) if sv else ''} | {'-' if g is None or g != g else f'{g:.1e}'} |")
    hs = doc["axes"]["horizons"]
    out += ["", "### median µs against n_c, PUMA-560", "", "| configuration | " + " | ".join(f"n_c={h}" for h in hs) + " |",
            "|---|" + "---|" * len(hs)]
    for lab in sorted({r["label"] for r in rows if r["arm"] == "puma560"}):
        by = {r["horizon"]: r for r in rows if r["arm"] == "puma560" and r["label"] == lab}
        if len(by) > 1:
            out.append(f"| {lab} | " + " | ".join(_f(by[h]["median_us"]) if h in by else "" for h in hs) + " |")
    arms = doc["axes"]["arms"]
    out += ["", f"### median µs (p99) against the number of joints, n_c = {base}", "",
            "| configuration | " + " | ".join(f"{a} ({n})" for a, n in arms.items()) + " |", "|---|" + "---|" * len(arms)]
    for lab in sorted({r["label"] for r in rows if r["horizon"] == base}):
        by = {r["arm"]: r for r in rows if r["horizon"] == base and r["label"] == lab}
        out.append(f"| {lab} | " + " | ".join(f"{_f(by[a]['median_us'])} ({_f(by[a]['p99_us'])})" if a in by else "-"
                                             for a in arms) + " |")
    peers = [x for x in doc["ratios"] if x["arm"] == "puma560" and "/ riapc native" in x["what"]]
    out += ["", "### optimisation peers / native RIAPC (ratio of medians, PUMA-560)", "",
            "| ratio | " + " | ".join(f"n_c={h}" for h in hs) + " |", "|---|" + "---|" * len(hs)]
    for what in dict.fromkeys(x["what"] for x in peers):
        by = {x["horizon"]: x["ratio"] for x in peers if x["what"] == what}
        out.append(f"| {what} | " + " | ".join(f"{by[h]:.3g}" if h in by else "" for h in hs) + " |")
    if doc.get("skipped"):
        out += ["", "skipped: " + "; ".join(f"{s['config']}: {s['reason']}" for s in doc["skipped"])]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(tables(json.load(open(sys.argv[1]))))
