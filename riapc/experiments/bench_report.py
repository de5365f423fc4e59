"""What a `riapc bench` document says: ratios of medians of the same run, growth with n_c, the
issues' goals, and the terminal table (:mod:`riapc.experiments.bench` measures)."""

from __future__ import annotations

import json
from typing import Any

from riapc.control import catalogue
from riapc.experiments import bench_setup as setup

__all__ = ["ratios", "growth", "goals", "format_bench"]


#: The optimisation peers RIAPC is compared with (their ratios to native RIAPC, both linearisations).
PEER_NAMES = ("qp_mpc",) + tuple(setup.PEERS)


def _interpolates(name: str) -> bool:
    entry = catalogue.CATALOGUE.get(name)
    return entry is None or entry.interpolates


def _find(rows: list[dict[str, Any]], **match: Any) -> dict[str, Any] | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def ratios(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Side-by-side ratios of medians of this run, per (arm, horizon)."""
    out = []
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["arm"], r["horizon"]), []).append(r)

    def add(what: str, num: dict[str, Any] | None, den: dict[str, Any] | None) -> None:
        if num is not None and den is not None and num is not den:
            out.append({"what": what, "arm": num["arm"], "horizon": num["horizon"], "numerator": num["key"],
                        "denominator": den["key"], "ratio": num["median_us"] / den["median_us"]})

    for (_, _), rows in groups.items():
        lm = [r for r in rows if r["interpolation"] == "lm" or not _interpolates(r["controller"])]
        for core in catalogue.CORES:
            state = _find(lm, controller="riapc", core=core, linearization="state")
            for r in lm:
                if r["controller"] == "riapc" and r["core"] == core and r["linearization"] != "state":
                    add(f"riapc {core}: {r['linearization']} / state", r, state)
        nat = _find(lm, controller="riapc", core="native", linearization="state")
        ref = _find(lm, controller="riapc", core="native", linearization="reference")
        for r in lm:
            if r["controller"] in PEER_NAMES:
                add(f"{r['label']} / riapc native state", r, nat)
                add(f"{r['label']} / riapc native reference", r, ref)
            if r["controller"] == "qp_mpc":
                if r.get("qp_solver_only") and nat is not None:  # the solver alone, as if the QP were built in C
                    out.append({"what": f"qp_mpc {r['qp_solver']} solver only / riapc native state", "arm": r["arm"],
                                "horizon": r["horizon"], "numerator": r["key"], "denominator": nat["key"],
                                "ratio": r["qp_solver_only"]["median_us"] / nat["median_us"]})
        add("qp_mpc daqp / qp_mpc osqp", _find(lm, controller="qp_mpc", qp_solver="daqp"),
            _find(lm, controller="qp_mpc", qp_solver="osqp"))
        for name in catalogue.names():
            for lin in {r["linearization"] for r in lm}:
                add(f"{name} {lin}: numpy / native", _find(lm, controller=name, core="numpy", linearization=lin),
                    _find(lm, controller=name, core="native", linearization=lin))
        lmt = _find(rows, controller="riapc", core="numpy", interpolation="lmt")
        add("riapc numpy: lmt / lm", lmt, _find(lm, controller="riapc", core="numpy", linearization="state"))
    return out


def growth(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Per line of the n_c axis (PUMA-560): median cost ratio over horizon ratio, from the shortest to
    the longest horizon (<= 1: at most linear growth)."""
    out = {}
    for label in sorted({r["label"] for r in results if r["arm"] == "puma560"}):
        rs = sorted((r["horizon"], r["median_us"]) for r in results if r["arm"] == "puma560" and r["label"] == label)
        if len(rs) >= 2 and rs[-1][0] > rs[0][0]:
            (h0, c0), (h1, c1) = rs[0], rs[-1]
            out[label] = {"from": h0, "to": h1, "cost_ratio": c1 / c0, "vs_linear": (c1 / c0) / (h1 / h0)}
    return out


def goals(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The issues' speed goals (12: native core; 14: LMT; 22: reference linearisation), on this run's
    medians (PUMA-560, n_c = 10)."""
    rows = [r for r in results if r["arm"] == "puma560" and r["horizon"] == setup.BASE_HORIZON]
    out: dict[str, Any] = {}
    nat = _find(rows, controller="riapc", core="native", linearization="state", interpolation="lm")
    num = _find(rows, controller="riapc", core="numpy", linearization="state", interpolation="lm")
    ref = _find(rows, controller="riapc", core="native", linearization="reference", interpolation="lm")
    if nat:
        out["native_riapc_n10_median_us"] = nat["median_us"]
        out["native_riapc_n10_p99_us"] = nat["p99_us"]
        out["native_riapc_n10_median_ok(<=50us)"] = nat["median_us"] <= 50.0
        out["native_riapc_n10_p99_ok(<=100us)"] = nat["p99_us"] <= 100.0
        if num:
            out["native_4x_cheaper_than_numpy_ok"] = num["median_us"] >= 4.0 * nat["median_us"]
        q = _find(rows, controller="qp_mpc", qp_solver="osqp")
        if q:
            out["native_30x_cheaper_than_qp_mpc_osqp_ok"] = q["median_us"] >= 30.0 * nat["median_us"]
    if ref:
        out["native_reference_n10_median_us"] = ref["median_us"]
        out["native_reference_n10_median_ok(<=5us)"] = ref["median_us"] <= 5.0
        if nat:
            out["native_reference_over_state_n10"] = ref["median_us"] / nat["median_us"]
            out["native_reference_over_state_ok(<=0.15)"] = ref["median_us"] <= 0.15 * nat["median_us"]
    lmt = _find(rows, controller="riapc", core="numpy", interpolation="lmt")
    if lmt and num:
        out["lmt_at_most_1.5x_lm_ok"] = lmt["median_us"] <= 1.5 * num["median_us"]
    return out


def format_bench(doc: dict[str, Any]) -> str:
    """A terminal table of the results, then the ratios, growth and goals."""
    lines = [f"{'arm':<8} {'n_c':>3} {'configuration':<28} {'steps':>5} {'median us':>10} {'p99 us':>9} "
             f"{'max us':>9} {'gain err':>8}"]
    for r in sorted(doc["results"], key=lambda r: (list(doc["axes"]["arms"]).index(r["arm"]), r["horizon"], r["key"])):
        gain = "-" if r["gain_rel_err_max"] is None else f"{r['gain_rel_err_max']:.1e}"
        lines.append(f"{r['arm']:<8} {r['horizon']:>3} {r['label']:<28} {r['steps']:>5} {r['median_us']:>10.1f} "
                     f"{r['p99_us']:>9.1f} {r['max_us']:>9.1f} {gain:>8}")
        if r.get("qp_solver_only"):
            sv = r["qp_solver_only"]
            lines.append(f"{'':13}{'of which the QP solver':<28} {'':>5} {sv['median_us']:>10.1f} {sv['p99_us']:>9.1f} "
                         f"{sv['max_us']:>9.1f}")
        if r.get("precomputation"):
            lines.append(f"{'':13}precomputation: {json.dumps(r['precomputation'], default=str)}")
    lines.append("ratios of medians (same run):")
    for x in doc.get("ratios", []):
        lines.append(f"  {x['arm']} n_c={x['horizon']}: {x['what']} = {x['ratio']:.3g}")
    for label, g in doc.get("growth", {}).items():
        lines.append(f"  growth {label}: n_c {g['from']} -> {g['to']}: x{g['cost_ratio']:.2f} ({g['vs_linear']:.2f} of linear)")
    for k, v in doc.get("goals", {}).items():
        lines.append(f"  {k}: {v}")
    for s in doc.get("skipped", []):
        lines.append(f"  skipped {s['config']}: {s['reason']}")
    for p in doc.get("reference_precomputation", []):
        for when in ("cold", "cached"):
            if when in p:
                x = p[when]
                how = ("read from the user cache" if x.get("cached") else
                       f"computed on {x.get('threads', 0):g} thread(s)")
                lines.append(f"  reference table, riapc {p['core']}, {p['reference']} ({p['samples']} rows), {when}: "
                             f"{how} in {x.get('seconds', float('nan')):.3f} s (controller built in "
                             f"{x['build_s']:.3f} s), {x.get('bytes', 0) / 1e6:.1f} MB")
    for key in ("scipy_dare_us", "cosim", "sweep"):
        if key in doc:
            lines.append(f"  {key}: {json.dumps(doc[key], default=str)}")
    m = doc["machine"]
    lines.append(f"  load average {m['loadavg_start']} -> {m['loadavg_end']}; {doc['wall_s']:.0f} s")
    return "\n".join(lines)
