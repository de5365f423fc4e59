"""The worker side of a sweep: one (sample, controller) task, run through the experiment engine.

A worker thread keeps its base scenario and its engine (:mod:`riapc.experiments.engines`: the
library engine keeps its controllers and resets them between samples; the FMU engine keeps one
pair of FMU instances, ``fmi2Reset`` between samples).
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from typing import Any, Mapping

from distributed import get_worker

from riapc.experiments.engines import Engine, FmuEngine, LibraryEngine, run_one
from riapc.experiments.provenance import provenance
from riapc.experiments.sweep.sampling import apply_sample
from riapc.experiments.sweep.spec import scenario_from_text

__all__ = ["run_task", "worker_cache"]

_LOCAL = threading.local()


def worker_cache() -> dict[Any, Any]:
    """Per worker thread: ``{("scenario", hash): Scenario, ("library",): LibraryEngine,
    ("fmu", c_fmu, p_fmu): FmuEngine}`` (one thread = one worker with threads_per_worker=1)."""
    c = getattr(_LOCAL, "cache", None)
    if c is None:
        c = _LOCAL.cache = {}
    return c


def _worker_name() -> str:
    try:
        return str(get_worker().address)
    except ValueError:  # not on a Dask worker
        return f"pid{os.getpid()}"


def _engine(task: Mapping[str, Any], cache: dict[Any, Any]) -> Engine:
    if task["engine"] == "fmu":
        c_fmu, p_fmu = task["fmus"]
        key: tuple[Any, ...] = ("fmu", str(c_fmu), str(p_fmu))
        if key not in cache:
            cache[key] = FmuEngine((c_fmu, p_fmu))
    else:
        key = ("library",)
        if key not in cache:
            cache[key] = LibraryEngine(reuse_controllers=True)
    return cache[key]


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """One (sample, controller) run; executed on a Dask worker (also callable directly).

    Parameters
    ----------
    task : mapping
        ``sample`` int, ``controller`` str, ``overrides`` (optional: ``[(setting, value), ...]`` of
        the variant), ``engine`` ("library" | "fmu"), ``scenario_text``,
        ``scenario_label``, ``scenario_hash``, ``t_start``, ``t_stop`` [s] (or None), ``params``
        (:func:`riapc.experiments.sweep.sample_parameters`), ``fmus`` ((controller_fmu, plant_fmu)
        paths, fmu engine).

    Returns
    -------
    dict
        ``status`` ("ok" | "diverged" | "error"), ``error`` (str or None), ``metrics`` (the dict
        of :func:`riapc.sim.metrics.run_metrics`, or None), ``wall_s`` [s], ``worker``,
        ``provenance`` (this worker's :func:`riapc.experiments.provenance.provenance`).  Never raises
        for a failing run: the failure is the result.
    """
    wall = time.perf_counter()
    status, error, metrics = "ok", None, None
    try:
        cache = worker_cache()
        skey = ("scenario", task["scenario_hash"])
        base = cache.get(skey)
        if base is None:
            base = cache[skey] = scenario_from_text(task["scenario_text"], task["scenario_label"],
                                                    task["t_start"], task["t_stop"])
        sc = apply_sample(base, task["params"])
        if task.get("overrides"):  # the variant's settings (a sweep grid point); its plant values are in params
            sc = dataclasses.replace(sc, controller_settings=sc.controller_settings.replace(**dict(task["overrides"])))
        res = run_one(_engine(task, cache), sc, task["controller"])
        status, metrics = res.status, res.metrics
        if res.error is not None:
            error = res.error.splitlines()[0]
    except Exception as exc:  # noqa: BLE001 - a failing task is recorded, the sweep goes on
        status, error = "error", f"{type(exc).__name__}: {exc}".splitlines()[0]
    return {"status": status, "error": error, "metrics": metrics, "wall_s": time.perf_counter() - wall,
            "worker": _worker_name(), "provenance": provenance()}
