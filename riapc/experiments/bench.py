"""`riapc bench`: the per-step cost of every controller, a first-class product property.

Method: one closed-loop run of RIAPC through a 0.2 rad position jump (joints 2 and 3, at 4.8 s)
records the measured states; then every (controller, core, horizon) configuration is stepped on
*those same states*, all in one process and interleaved (step k of every configuration before
step k+1 of any), BLAS pinned to one thread, so that machine noise falls on all of them alike.
lq/lq_robust/iapc/riapc run on both cores (``core``: "native", the compiled ``riapc._native``,
and "numpy", the reference); qp_mpc on numpy; riapc with LMT interpolation (numpy) at n_c = 10.  Each step is timed with ``perf_counter``; the
gain error against ``scipy.linalg.solve_discrete_are`` is evaluated on a subsample of steps,
outside the timed region.  Speed goals live here, never in timed tests.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

from riapc.control import catalogue
from riapc.control.factory import make_controller
from riapc.control.linearize import Linearizer
from riapc.control.settings import ControllerSettings
from riapc.control.weights import lq_ml_weights
from riapc.errors import FmuBuildError
from riapc.experiments import sweep as sweep_mod
from riapc.fmi import cosim as cosim_mod
from riapc.fmi import native_build
from riapc.model import plant as pl
from riapc.model import robots, trajectory
from riapc.report.atomic import write_atomic
from riapc.report.experiment_plots import bench_figure
from riapc.sim.simulate import simulate

__all__ = ["run_bench", "write_bench", "format_bench", "HORIZONS"]

HORIZONS = (5, 10, 20, 50, 200)
#: Cores a controller is measured on: every one of its catalogue entry's (qp_mpc has only numpy).
CORES = catalogue.CORES


def _machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }


def _record_states(t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    model = robots.puma560()
    ref = trajectory.default_reference()
    k = ref.index(t0)
    jump = pl.Disturbance(4.8, "position_jump", np.array([0, 0.2, 0.2, 0, 0, 0.0]))
    p = pl.Plant(model, pl.PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=(jump,)), ref.q[k], ref.qd[k])
    p.t = t0
    tr = simulate(make_controller("riapc", model, ref), p, ref, t0, t1)
    return tr.t, tr.q, tr.qd


def _gain_error(ctrl: Any, settings: ControllerSettings) -> float:
    A, B = ctrl.model_matrices
    w = lq_ml_weights(settings)
    K_lq, K_ml = ctrl.gains
    worst = 0.0
    pairs = [(w.V, w.W, K_lq)]
    if K_ml is not None:
        pairs.append((w.V_ml, w.W_ml, K_ml))
    for Q, R, K in pairs:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K_ref = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        worst = max(worst, float(np.linalg.norm(K - K_ref) / np.linalg.norm(K_ref)))
    return worst


def _scipy_dare_us(calls: int = 40) -> dict[str, float]:
    """Median cost of one ``scipy.linalg.solve_discrete_are`` call on the controller's problems [us]
    (the reason for the warm Newton step: two of them per 1 ms step)."""
    model = robots.puma560()
    ref = trajectory.default_reference()
    s = ControllerSettings()
    lin = Linearizer(model, s.sample_time)
    A, B = np.zeros((12, 12)), np.zeros((12, 6))
    w = lq_ml_weights(s)
    out = {}
    for name, (Q, R) in {"lq": (w.V, w.W), "ml": (w.V_ml, w.W_ml)}.items():
        times = []
        for i in range(calls):
            k = (i * 523) % len(ref.q)
            lin.discrete(ref.q[k], ref.qd[k], ref.tau[k], A, B)
            tic = time.perf_counter()
            scipy.linalg.solve_discrete_are(A, B, Q, R)
            times.append(time.perf_counter() - tic)
        out[f"{name}_median_us"] = float(np.median(times) * 1e6)
    return out


def run_bench(
    quick: bool = False,
    horizons: tuple[int, ...] = HORIZONS,
    controllers: tuple[str, ...] | None = None,
    progress: Callable[[str], None] | None = None,
    cosim: bool = True,
    sweep: bool = True,
) -> dict[str, Any]:
    """Measure the per-step cost; returns the ``bench.json`` document.

    Parameters
    ----------
    quick : bool
        300 steps (4.75-5.05 s) instead of 1500 (4.7-6.2 s); cosim rows over 2 s instead of 20 s.
    horizons : tuple of int
        Control horizons n_c to measure.
    controllers : tuple of str, optional
        Catalogue names (:func:`riapc.control.catalogue.names`, the default: every controller).
    progress : callable, optional
        Called with a short status line.
    cosim : bool
        Add the "cosim" rows (wall seconds per simulated second, library and FMU).
    sweep : bool
        Add the "sweep" rows (Monte Carlo throughput in tasks per minute, 1 and 2 Dask workers).
    """
    say = progress or (lambda s: None)
    controllers = catalogue.names() if controllers is None else tuple(controllers)
    t0, t1 = (4.75, 5.05) if quick else (4.7, 6.2)
    say(f"recording the closed-loop states {t0}-{t1} s")
    ts, qs, qds = _record_states(t0, t1)
    model = robots.puma560()
    ref = trajectory.default_reference()
    steps = len(ts)
    # qp_mpc at long horizons costs 0.1-1 s a step: cap its steps so the benchmark stays bounded.
    qp_cap = {5: steps, 10: steps, 20: steps, 50: min(steps, 100), 200: min(steps, 10)}
    configs = []

    def add(name: str, nc: int, core: str, interpolation: str = "lm") -> None:
        changes = {"interpolation": interpolation} if interpolation != "lm" else {}
        settings = ControllerSettings(horizon=nc, core=core, **changes)
        cap = qp_cap.get(nc, 10) if name == "qp_mpc" else steps
        configs.append({"name": name, "horizon": nc, "core": core, "interpolation": interpolation, "settings": settings,
                        "ctrl": make_controller(name, model, ref, settings), "times": [], "gain_err": 0.0, "steps": cap})

    for nc in horizons:
        for name in controllers:
            for core in catalogue.get(name).cores:
                add(name, nc, core)
    if "riapc" in controllers and 10 in horizons and _has_setting("interpolation"):
        add("riapc", 10, "numpy", "lmt")
    check_every = max(1, steps // 30)
    say(f"stepping {len(configs)} configurations x {steps} steps, interleaved")
    perf = time.perf_counter
    with threadpool_limits(limits=1):
        for k in range(steps):
            tk, qk, qdk = float(ts[k]), qs[k], qds[k]
            for c in configs:
                if k >= c["steps"]:
                    continue
                ctrl = c["ctrl"]
                tic = perf()
                ctrl.step(tk, qk, qdk)
                c["times"].append(perf() - tic)
                if k % check_every == 0 or k == 1:
                    c["gain_err"] = max(c["gain_err"], _gain_error(ctrl, c["settings"]))
            if k % 100 == 0:
                say(f"  step {k}/{steps}")
    results = []
    for c in configs:
        us = np.asarray(c["times"][1:]) * 1e6  # step 0 solves the DAREs from scratch (start-up)
        results.append({
            "controller": c["name"], "core": c["core"], "interpolation": c["interpolation"], "horizon": c["horizon"],
            "steps": int(us.size), "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "first_step_us": float(c["times"][0] * 1e6), "gain_rel_err_max": c["gain_err"],
        })
    doc: dict[str, Any] = {"sample_time_s": 0.001, "machine": _machine(), "quick": quick,
                           "states": {"t_start_s": t0, "t_stop_s": t1, "steps": steps,
                                      "disturbance": "position_jump 0.2 rad on joints 2, 3 at 4.8 s"},
                           "results": results}
    doc["goals"] = _goals(results)
    doc["scipy_dare_us"] = _scipy_dare_us()
    if sweep:
        say("sweep throughput (Dask, 1 and 2 workers)")
        doc["sweep"] = sweep_mod.bench_sweep(workers=(1, 2), tasks=8 if quick else 24)
    if cosim:
        say("co-simulation overhead (library vs FMUs)")
        try:
            native = native_build.build_all(Path(tempfile.mkdtemp(prefix="riapc_bench_native_")))
        except FmuBuildError as exc:  # an install without the native FMU binaries: say so in the document
            native, doc["cosim_native_error"] = None, str(exc)
        doc["cosim"] = cosim_mod.overhead_benchmark(seconds=2.0 if quick else 20.0, native_fmus=native)
        if native is not None:
            shutil.rmtree(native[0].parent.parent, ignore_errors=True)
    return doc


def _has_setting(name: str) -> bool:
    return name in {f.name for f in dataclasses.fields(ControllerSettings)}


def _goals(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The issues' speed goals (12: native core; 14: LMT), evaluated on this run's medians."""
    by = {(r["controller"], r["core"], r["interpolation"], r["horizon"]): r for r in results}
    out: dict[str, Any] = {}
    nat, num = by.get(("riapc", "native", "lm", 10)), by.get(("riapc", "numpy", "lm", 10))
    if nat:
        out["native_riapc_n10_median_us"] = nat["median_us"]
        out["native_riapc_n10_p99_us"] = nat["p99_us"]
        out["native_riapc_n10_median_ok(<=50us)"] = nat["median_us"] <= 50.0
        out["native_riapc_n10_p99_ok(<=100us)"] = nat["p99_us"] <= 100.0
        if num:
            out["numpy_over_native_riapc_n10"] = num["median_us"] / nat["median_us"]
            out["native_4x_cheaper_than_numpy_ok"] = num["median_us"] >= 4.0 * nat["median_us"]
        q = by.get(("qp_mpc", "numpy", "lm", 10))
        if q:
            out["qp_mpc_over_native_riapc_n10"] = q["median_us"] / nat["median_us"]
            out["native_30x_cheaper_than_qp_mpc_ok"] = q["median_us"] >= 30.0 * nat["median_us"]
    lmt = by.get(("riapc", "numpy", "lmt", 10))
    if lmt and num:
        out["lmt_over_lm_riapc_n10_numpy"] = lmt["median_us"] / num["median_us"]
        out["lmt_at_most_1.5x_lm_ok"] = lmt["median_us"] <= 1.5 * num["median_us"]
    for core in CORES:
        rs = sorted((r["horizon"], r["median_us"]) for (name, c, i, _), r in by.items()
                    if name == "riapc" and c == core and i == "lm")
        if len(rs) >= 2:
            (h0, c0), (h1, c1) = rs[0], rs[-1]
            out[f"{core}_riapc_cost_growth_vs_linear"] = (c1 / c0) / (h1 / h0) if h1 > h0 else None
            out[f"{core}_riapc_growth_at_most_linear_ok"] = (c1 / c0) <= (h1 / h0)
    return out


def write_bench(doc: dict[str, Any], out_dir: Path) -> tuple[Path, Path]:
    """Write ``bench.json`` (atomically) and ``bench.png`` (cost against horizon)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = write_atomic(out_dir / "bench.json", json.dumps(doc, indent=2))
    png = bench_figure(doc["results"], catalogue.names(), out_dir / "bench.png")
    return path, png


def format_bench(doc: dict[str, Any]) -> str:
    """A terminal table of the results."""
    lines = [f"{'controller':<10} {'core':<6} {'interp':<6} {'n_c':>4} {'steps':>6} {'median us':>10} {'p99 us':>9} "
             f"{'max us':>9} {'gain err':>9}"]
    for r in doc["results"]:
        lines.append(f"{r['controller']:<10} {r['core']:<6} {r['interpolation']:<6} {r['horizon']:>4} {r['steps']:>6} "
                     f"{r['median_us']:>10.1f} {r['p99_us']:>9.1f} {r['max_us']:>9.1f} {r['gain_rel_err_max']:>9.1e}")
    for k, v in doc.get("goals", {}).items():
        lines.append(f"  {k}: {v}")
    for key in ("scipy_dare_us", "cosim", "sweep"):
        if key in doc:
            lines.append(f"  {key}: {json.dumps(doc[key], default=str)}")
    return "\n".join(lines)
