"""``riapc sweep``: run (or resume) a sweep on Dask and write its outputs.

Every (sample, controller) is one task on ``dask.distributed`` (an in-process ``LocalCluster`` by
default, or an existing cluster by address), run by :func:`riapc.experiments.sweep.worker.run_task`
through the experiment engine.  The client writes each result into ``DIR/results.sqlite`` as it
arrives (one commit per row); a second run of the same sweep skips the rows already there.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
import time
import uuid
from pathlib import Path
from typing import Any, Callable

from distributed import as_completed

from riapc.experiments.fmus import ensure_fmus, fmu_kind, fmu_parameters
from riapc.experiments.provenance import run_provenance
from riapc.experiments.sweep.cluster import cancel, finish, make_client
from riapc.experiments.sweep.outputs import write_outputs
from riapc.experiments.sweep.sampling import sample_parameters
from riapc.experiments.sweep.spec import PER_LINK_DEFAULT, Distribution, SweepError, SweepSpec, base_scenario, load_sweep
from riapc.experiments.sweep.store import DB_NAME, columns, identity, insert, make_row, open_db, read_status
from riapc.experiments.sweep.worker import run_task
from riapc.experiments.variants import Variant
from riapc.report.atomic import unusable_dir
from riapc.report.progress import progress_bar

__all__ = ["run_sweep", "main", "OUTPUT_EVERY_S"]

#: While a sweep runs, ``results.csv`` and ``sweep_summary.json`` are rewritten at most this often [s]
#: (and once before the first task), so that a killed sweep leaves a summary of what it had done.
OUTPUT_EVERY_S = 10.0


def run_sweep(
    sweep: SweepSpec | str | Path,
    out: str | Path = "results/sweep",
    workers: int = 2,
    scheduler: str | None = None,
    engine: str = "library",
    client: Any = None,
    processes: bool = True,
    stop_after: int | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    progress: bool | None = None,
    retry_errors: bool = False,
    figures: bool = True,
    fmus: tuple[str | Path, str | Path] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a sweep and write its outputs into ``out``.

    Parameters
    ----------
    sweep : SweepSpec, or path of a sweep file
    out : str or Path
        Output folder: ``results.sqlite``, ``results.csv``, ``sweep_summary.json``, ``max_error.png``,
        ``error_vs_payload.png``.
    workers : int
        Worker processes of the in-process LocalCluster (one thread each).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); ``workers`` is then ignored.
    engine : {"library", "fmu"}
        Closed loop in the library, or through RIAPCController.fmu + PUMA560Plant.fmu
        (:func:`riapc.experiments.fmus.ensure_fmus` ``(out)``, or ``fmus``; their paths must be readable by
        every worker).
    client : distributed.Client, optional
        Use this client (not closed here).
    processes : bool
        LocalCluster with worker processes (default) or threads (GIL-bound: no speed-up).
    stop_after : int, optional
        Stop (cancel the rest) once this many new rows are written: an interrupted sweep on purpose.
    on_result : callable, optional
        ``on_result(row)`` after each row is committed; an exception from it (e.g.
        ``KeyboardInterrupt``) interrupts the sweep like Ctrl-C.
    progress : bool, optional
        Progress on stderr (default True; :func:`riapc.report.progress.progress_bar`: a tqdm bar
        on a terminal, else plain lines at the start, about every 10 % and at the end).
    retry_errors : bool
        Run again the rows whose status is "error" (default: every row present is finished).
    figures : bool
        Write the PNG figures.
    fmus : (controller_fmu, plant_fmu), optional

    Returns
    -------
    dict
        The summary (:func:`summarize`) plus ``interrupted`` (bool) and ``new_rows`` (int).

    Raises
    ------
    SweepError
        Bad sweep, engine, output folder or an unreachable scheduler: before anything runs or is
        written.
    KeyboardInterrupt
        After cancelling the futures, closing an own client and writing the outputs of what was done.
    """
    spec = sweep if isinstance(sweep, SweepSpec) else load_sweep(sweep)
    if engine not in ("library", "fmu"):
        raise SweepError(f"--engine: expected 'library' or 'fmu', got {engine!r}")
    if client is None and not scheduler and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SweepError(f"--workers: expected an integer >= 1, got {workers!r}")
    why = unusable_dir(out)
    if why is not None:
        raise SweepError(f"--out: {why}")
    out = Path(out)
    sub = {s: spec.for_scenario(s) for s in spec.scenario_labels}  # per base scenario: its text, distributions
    bases = {s: base_scenario(sp) for s, sp in sub.items()}
    labels = list(spec.labels)  # the variants: each controller (and scenario) crossed with the grid(s)
    variant = {lab: spec.variant(lab) for lab in labels}
    settings = {lab: v.settings(bases[v.scenario].controller_settings) for lab, v in variant.items()}
    first = next(iter(bases.values()))
    n, m = first.controller_model.nv, len(first.disturbances)
    if engine == "fmu":
        for key in ("mass_scale", "inertia_scale", "length_scale"):
            for sp in sub.values():
                d = sp.distributions.get(key)
                if d is not None and (d.per_link or key == "inertia_scale"):
                    raise SweepError(f"[distributions] {key}: --engine fmu has one mass_scale (mass and inertia) and one "
                                     "length_scale for every link; use per_link = false, no inertia_scale, or --engine library")
        for lab, v in variant.items():
            fmu_parameters(dataclasses.replace(bases[v.scenario], controller_settings=settings[lab]), v.controller)
    cols = columns(n, m)
    names = [c for c, _ in cols]
    ident = identity(spec, engine)
    db_path = out / DB_NAME
    done = read_status(db_path, cols, ident)  # creates nothing
    todo = [(i, c) for i, c in spec.tasks if (i, c) not in done or (retry_errors and done[(i, c)] == "error")]
    params = {(i, c): _sample(sub[variant[c].scenario], i, bases[variant[c].scenario], variant[c]) for i, c in todo}
    shash = {s: hashlib.sha256(f"{sp.scenario_text}|{sp.t_start}|{sp.t_stop}".encode()).hexdigest()[:16]
             for s, sp in sub.items()}
    own = cluster = None
    if todo and client is None:  # an unreachable scheduler fails here, before anything is written
        client, cluster = make_client(workers, scheduler, processes)
        own = client
    interrupted, new_rows = False, 0
    futures: dict[Any, tuple[int, str]] = {}
    db = bar = None
    try:
        task_fmus, kind = None, None
        if engine == "fmu":
            c_fmu, p_fmu = fmus if fmus is not None else ensure_fmus(out)
            task_fmus = (str(Path(c_fmu).resolve()), str(Path(p_fmu).resolve()))
            kind = fmu_kind(c_fmu)
        how = {c: run_provenance(variant[c].controller, settings[c], engine, kind) for c in labels}
        out.mkdir(parents=True, exist_ok=True)
        db = open_db(db_path, cols, ident)
        write_outputs(db_path, spec, names, labels, out, False)  # from now on the summary says what is done
        if todo:
            for i, c in todo:
                s = variant[c].scenario
                task = {"sample": i, "controller": variant[c].controller, "overrides": list(variant[c].overrides),
                        "engine": engine, "scenario_text": sub[s].scenario_text,
                        "scenario_label": sub[s].scenario_label, "scenario_hash": shash[s], "t_start": spec.t_start,
                        "t_stop": spec.t_stop, "params": params[(i, c)], "fmus": task_fmus}
                fut = client.submit(run_task, task, key=f"riapc-sweep-{i}-{c}-{uuid.uuid4().hex[:8]}", pure=False,
                                    retries=0)
                futures[fut] = (i, c)
            bar = progress_bar(len(todo), f"sweep {spec.name}", "task", sys.stderr, progress is None or bool(progress),
                               dynamic_ncols=True, mininterval=0.5)
            written = time.monotonic()
            for fut in as_completed(list(futures)):
                i, c = futures.pop(fut)
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - a killed worker, a cancelled task: recorded, go on
                    res = {"status": "error", "error": f"{type(exc).__name__}: {exc}".splitlines()[0], "metrics": None,
                           "wall_s": None, "worker": None}
                row = make_row(i, c, params[(i, c)], res, how[c])
                insert(db, row, res.get("provenance"))
                new_rows += 1
                bar.update(1)
                if time.monotonic() - written >= OUTPUT_EVERY_S:
                    write_outputs(db_path, spec, names, labels, out, False)
                    written = time.monotonic()
                if on_result is not None:
                    on_result(row)
                if stop_after is not None and new_rows >= stop_after:
                    interrupted = True
                    break
    except KeyboardInterrupt:
        cancel(client, futures)
        finish(db, own, cluster, bar)
        if db is not None:
            write_outputs(db_path, spec, names, labels, out, figures)
        raise
    except BaseException:
        cancel(client, futures)
        finish(db, own, cluster, bar)
        raise
    cancel(client, futures)
    finish(db, own, cluster, bar)
    summary = write_outputs(db_path, spec, names, labels, out, figures)
    summary.update(interrupted=interrupted, new_rows=new_rows, out=str(out))
    return summary


def _sample(spec: SweepSpec, i: int, base: Any, variant: Variant) -> dict[str, Any]:
    """Sample ``i``'s parameters for ``variant`` (``spec``: its base scenario's,
    :meth:`SweepSpec.for_scenario`): its grid point's plant values fixed, the other keys drawn as for
    every variant (each key has its own random stream: common random numbers)."""
    if not variant.plant:
        return sample_parameters(spec, i, base)
    fixed = {k: Distribution("fixed", (("value", v),), PER_LINK_DEFAULT.get(k, False)) for k, v in variant.plant}
    return sample_parameters(dataclasses.replace(spec, distributions={**spec.distributions, **fixed}), i, base)


def main(args: argparse.Namespace) -> int:
    """``riapc sweep FILE [--workers N] [--scheduler ADDRESS] [--engine library|fmu] [--out DIR]``.

    Returns 0 when every task of the sweep has a row, 1 when some failed ("error" rows).
    """
    spec = load_sweep(args.file)
    summary = run_sweep(spec, Path(args.out), workers=int(getattr(args, "workers", 2)),
                        scheduler=getattr(args, "scheduler", None), engine=getattr(args, "engine", "library"),
                        retry_errors=bool(getattr(args, "retry_errors", False)))
    out = Path(args.out)
    print(f"sweep {spec.name}: {summary['tasks_done']}/{summary['tasks_total']} tasks, {summary['tasks_failed']} failed")
    for c, s in summary["per_controller"].items():
        fmt = lambda x, f=".4f": "-" if x is None else format(x, f)  # noqa: E731
        print(f"  {c:<10} max error p50 {fmt(s['max_error_p50_rad'])} rad  p95 {fmt(s['max_error_p95_rad'])} rad  "
              f"saturated {fmt(s['saturation_rate'], '.0%')}  bound violated {fmt(s['bound_violation_rate'], '.0%')}  "
              f"diverged {fmt(s['divergence_rate'], '.0%')}  ({s['runs']} runs)")
    print(f"wrote {out / DB_NAME}, {out / 'results.csv'}, {out / 'sweep_summary.json'} and the figures into {out}")
    return 1 if summary["tasks_failed"] else 0
