"""Text outputs of the experiments: the per-run CSV trace, the ``summary.md`` table, sweep CSV rows,
and the JSON-safe form of a summary document (non-finite floats as ``null``).

Nothing here runs anything: every function formats what it is given.
"""

from __future__ import annotations

import csv
import io
import math
from typing import Any, Mapping, Sequence

import numpy as np

from riapc.sim.simulate import Trace

__all__ = ["TABLE_JOINTS", "trace_columns", "trace_table", "format_summary", "json_safe", "rows_csv"]

#: Joints (1-based) shown in the markdown table (the paper's links 2 and 3; those that exist).
TABLE_JOINTS = (2, 3)


def trace_columns(n: int) -> list[str]:
    """CSV header of :func:`trace_table` for ``n`` joints."""
    cols = ["time"]
    for base in ("q", "qd", "q_ref", "qd_ref", "tau", "tau_applied"):
        cols += [f"{base}{i + 1}" for i in range(n)]
    return cols + ["alpha", "rho", "feasible", "saturated"]


def trace_table(trace: Trace) -> str:
    """The trace as CSV text: ``time, q1..qn, qd1.., q_ref1.., qd_ref1.., tau1.., tau_applied1..,
    alpha, rho, feasible, saturated`` (SI units: s, rad, rad/s, N m; booleans as 0/1), one row per
    control period."""
    n = trace.q.shape[1]
    data = np.column_stack([
        trace.t, trace.q, trace.qd, trace.q_ref, trace.qd_ref, trace.tau, trace.tau_applied,
        trace.alpha, trace.rho, trace.feasible.astype(float), trace.saturated.astype(float),
    ])  # fmt: skip
    buf = io.StringIO()
    fmt = ["%.6f"] + ["%.10g"] * (data.shape[1] - 3) + ["%d", "%d"]
    np.savetxt(buf, data, delimiter=",", header=",".join(trace_columns(n)), comments="", fmt=fmt)
    return buf.getvalue()


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float (in nested dicts, lists, tuples) replaced by None."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def _fmt(x: Any, spec: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def format_summary(doc: Mapping[str, Any]) -> str:
    """The runs of a summary document as a markdown table (joints :data:`TABLE_JOINTS`).

    Columns: scenario, controller (the variant's label), max |e| [rad], growth [rad], rms [rad] of each shown joint,
    saturated steps, bound violations, infeasible steps, rho_max, wall time [s].
    """
    runs = list(doc.get("runs", []))
    n = min((len(r["max_abs_error_rad"]) for r in runs), default=0)
    joints = [j for j in TABLE_JOINTS if j <= n] or list(range(1, n + 1))
    head = ["scenario", "controller"]
    for label in ("max \\|e\\|", "growth", "rms"):
        head += [f"{label} j{j} [rad]" for j in joints]
    head += ["saturated steps", "bound violations", "infeasible steps", "rho_max", "wall [s]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in runs:
        name = r.get("variant", r["controller"]) + (" (diverged)" if r.get("diverged") else "")
        row = [r["scenario"], name]
        for key in ("max_abs_error_rad", "max_error_growth_rad", "rms_error_rad"):
            row += [_fmt(r[key][j - 1], ".4f") for j in joints]
        row += [str(r["saturated_steps"]), str(r["position_bound_violations"]), str(r["infeasible_steps"]),
                _fmt(r["rho_max"], ".3g"), _fmt(r["wall_s"], ".1f")]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def rows_csv(rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> str:
    """Result rows as CSV text with header ``cols``: None as an empty cell, floats by ``repr``
    (round-trip exact)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float) else r[c]) for c in cols])
    return buf.getvalue()
