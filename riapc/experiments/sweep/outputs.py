"""The outputs of a sweep, recomputed from its database: ``results.csv``, ``sweep_summary.json`` and the
figures (:func:`riapc.report.experiment_plots.sweep_figures`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from riapc.experiments.sweep.spec import SweepSpec
from riapc.experiments.sweep.store import read_provenance, read_results
from riapc.report.atomic import write_atomic
from riapc.report.experiment_plots import sweep_figures
from riapc.report.tables import json_safe, rows_csv

__all__ = ["current_rows", "summarize", "write_outputs"]


def _counts(samples: int | Mapping[str, int], controllers: Sequence[str]) -> dict[str, int]:
    return {c: int(samples[c]) if isinstance(samples, Mapping) else int(samples) for c in controllers}


def current_rows(rows: Sequence[Mapping[str, Any]], samples: int | Mapping[str, int],
                 controllers: Sequence[str]) -> list[Mapping[str, Any]]:
    """The rows of this sweep file's tasks: samples ``0 .. samples - 1`` of ``controllers`` (``samples``
    an int, or label -> int for a union of grids); a database may hold more, from a larger or
    another-controller run into the same folder."""
    n = _counts(samples, controllers)
    return [r for r in rows if r["controller"] in n and r["sample"] < n[r["controller"]]]


def summarize(rows: Sequence[Mapping[str, Any]], samples: int | Mapping[str, int],
              controllers: Sequence[str]) -> dict[str, Any]:
    """``sweep_summary.json`` of the tasks ``samples x controllers`` from the result rows (``samples``
    an int, or label -> int for a union of grids: ``samples`` is then the largest).

    Only the rows of those tasks count (:func:`current_rows`); ``tasks_done`` of ``tasks_total``
    have a row, ``complete`` is true when all have; ``database_rows`` counts every row of the
    database.  Per controller, over its runs with metrics (status "ok" or "diverged"; "error" rows
    have none): ``max_error_p50_rad`` / ``max_error_p95_rad``: median / 95th percentile of a run's
    maximum error (the largest ``|q_ref - q|`` over joints and steps) [rad]; ``saturation_rate``:
    fraction of runs with at least one saturated step; ``bound_violation_rate``: fraction of runs
    with at least one step where some joint's ``|e|`` exceeds ``dq_max``; ``divergence_rate``:
    fraction diverged; ``runs``: how many runs; ``errors``: failed tasks.  Rates and percentiles
    are None without runs.
    """
    everything = len(rows)
    rows = current_rows(rows, samples, controllers)
    per: dict[str, Any] = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        runs = [r for r in mine if r["status"] in ("ok", "diverged") and r.get("max_error_rad") is not None]
        e = np.array([r["max_error_rad"] for r in runs], float)
        rate = (lambda f: float(np.mean([f(r) for r in runs])) if runs else None)  # noqa: E731
        per[c] = {
            "max_error_p50_rad": float(np.percentile(e, 50)) if e.size else None,
            "max_error_p95_rad": float(np.percentile(e, 95)) if e.size else None,
            "saturation_rate": rate(lambda r: (r["saturated_steps"] or 0) > 0),
            "bound_violation_rate": rate(lambda r: (r["position_bound_violations"] or 0) > 0),
            "divergence_rate": rate(lambda r: r["status"] == "diverged"),
            "runs": len(runs),
            "errors": sum(r["status"] == "error" for r in mine),
        }
    n = _counts(samples, controllers)
    total = sum(n.values())
    return {"engine": "dask", "samples": max(n.values(), default=0) if isinstance(samples, Mapping) else int(samples), "tasks_total": total, "tasks_done": len(rows),
            "tasks_failed": sum(r["status"] == "error" for r in rows), "complete": len(rows) == total,
            "database_rows": everything, "per_controller": per}


def write_outputs(db_path: Path, spec: SweepSpec, cols: Sequence[str], controllers: Sequence[str], out: Path,
                  figures: bool) -> dict[str, Any]:
    """Write ``results.csv``, ``sweep_summary.json`` (and the figures) of this sweep file's tasks, from the
    database; returns the summary (with ``provenance``: the documents the rows' ``provenance`` ids
    refer to, :func:`riapc.experiments.sweep.store.read_provenance`)."""
    every = read_results(db_path)
    samples = {c: spec.samples_of(c) for c in controllers}
    summary = summarize(every, samples, controllers)
    summary["provenance"] = read_provenance(db_path)
    rows = current_rows(every, samples, controllers)
    write_atomic(out / "results.csv", rows_csv(rows, cols))
    if figures:
        summary["figures"] = [str(p) for p in sweep_figures(rows, controllers, out)]
    write_atomic(out / "sweep_summary.json", json.dumps(json_safe(summary), indent=2) + "\n")
    return summary
