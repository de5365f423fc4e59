"""`riapc bench`: the per-step cost of every controller, a first-class product property.

Method.  On each arm of :mod:`riapc.experiments.bench_setup` (PUMA-560, 6 joints; Panda with its
fingers locked, 7; Panda, 9) one closed-loop RIAPC run through a 0.2 rad position jump records the
measured states; then every configuration (controller x core x linearisation x QP solver x
horizon x arm, :func:`~riapc.experiments.bench_setup.configurations`) is stepped on *its arm's
recorded states*, all in one process and interleaved: step k of every configuration before step
k+1 of any, the order rotated by one configuration each step, so that machine noise and cache
eviction fall on all of them alike.  BLAS is pinned to one thread (threadpoolctl) and Python's
cyclic garbage collector is off while timing, as in a real-time loop.  Each step is timed around
``controller.step`` with ``perf_counter`` (the Python call included); the first step of each
configuration solves its DAREs from scratch and is reported apart (``first_step_us``), not in
the statistics.  qp_mpc on a large QP (more than 60 decision variables) is stepped on a window
of the states around the jump (``steps`` says how many).  The gain error against
``scipy.linalg.solve_discrete_are`` is evaluated on a subsample of steps, outside the timed region
(``None`` for a controller without an LQ gain: nmpc_acados).  The peers of
:data:`~riapc.experiments.bench_setup.PEERS` run only on their arms and horizons; without their
optional extra they are listed under ``skipped`` with the ``pip install`` that brings them.

Ratios (``ratios``) are taken between medians of this same run.  Speed goals live here, never in
timed tests.
"""

from __future__ import annotations

import gc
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
from riapc.experiments import bench_report as report
from riapc.experiments import bench_setup as setup
from riapc.experiments.bench_report import format_bench
from riapc.experiments import sweep as sweep_mod
from riapc.fmi import cosim as cosim_mod
from riapc.fmi import native_build
from riapc.model import trajectory
from riapc.report.atomic import write_atomic
from riapc.store import cache
from riapc.report.experiment_plots import bench_figure
from riapc.report.progress import progress_bar

__all__ = ["run_bench", "write_bench", "format_bench", "HORIZONS", "QUICK_HORIZONS", "SCHEMA"]

HORIZONS = setup.HORIZONS
QUICK_HORIZONS = setup.QUICK_HORIZONS
#: ``bench.json``'s format (2: arms, linearisation and QP-solver axes, ratios; issue 22).
SCHEMA = "riapc-bench/2"
#: qp_mpc with more decision variables than this is stepped on a window of the states.
QP_FULL_VARIABLES = 60


def _machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "loadavg_start": list(os.getloadavg()),
    }


def _has_gains(name: str, ctrl: Any) -> bool:
    """The controller keeps an LQ gain (its catalogue entry's ``lq_gain``; not the nonlinear MPC)
    and exposes it."""
    if not catalogue.get(name).lq_gain:
        return False
    try:
        return ctrl.model_matrices is not None and ctrl.gains[0] is not None
    except (AttributeError, TypeError, IndexError):
        return False


def _gain_error(ctrl: Any, settings: ControllerSettings) -> float:
    """Largest relative Frobenius error of the controller's gains against scipy's DARE solution."""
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
        # np.maximum keeps a NaN (max(0.0, nan) == 0.0 would hide it, and a later finite one too)
        worst = float(np.maximum(worst, np.linalg.norm(K - K_ref) / np.linalg.norm(K_ref)))
    return worst


def _scipy_dare_us(arm: setup.Arm, calls: int = 40) -> dict[str, float]:
    """Median cost of one ``scipy.linalg.solve_discrete_are`` call on the controller's problems [us]
    (the reason for the warm Newton step: two of them per 1 ms step)."""
    s, ref, n = arm.settings, arm.reference, arm.n
    lin = Linearizer(arm.model, s.sample_time)
    A, B = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n))
    w = lq_ml_weights(s)
    out = {}
    for name, (Q, R) in {"lq": (w.V, w.W), "ml": (w.V_ml, w.W_ml)}.items():
        times = []
        for i in range(calls):
            k = (i * 523) % len(ref.q)
            lin.discrete(ref.q[k], ref.qd[k], ref.tau[k], A, B)
            with threadpool_limits(limits=1):
                tic = time.perf_counter()
                scipy.linalg.solve_discrete_are(A, B, Q, R)
                times.append(time.perf_counter() - tic)
        out[f"{name}_median_us"] = float(np.median(times) * 1e6)
    return out


def _window(cfg: setup.Config, arm: setup.Arm, quick: bool) -> tuple[int, int]:
    """Steps [start, stop) of ``arm``'s states this configuration is stepped on."""
    steps = len(arm.t)
    cap = steps
    if cfg.controller == "qp_mpc":
        nu = arm.n * cfg.horizon
        if nu > 2 * QP_FULL_VARIABLES:
            cap = 10 if quick else 100
        elif nu > QP_FULL_VARIABLES:
            cap = 30 if quick else 300
    cap = min(cap, steps)
    start = min(max(arm.jump_index - 5, 0), steps - cap)
    return start, start + cap


def _precomputation(ctrl: Any) -> dict[str, Any] | None:
    """What a controller reports of its precomputation (``linearization = "reference"``), else None."""
    info = getattr(ctrl, "precomputation", None)
    if callable(info):
        info = info()
    if info is None:
        return None
    return {k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) else v)
            for k, v in dict(info).items()}


def _build(arms: dict[str, setup.Arm], horizons: tuple[int, ...], controllers: tuple[str, ...] | None, quick: bool,
           say: Callable[[str], None]) -> tuple[list[dict[str, Any]], list[dict[str, str]]]:
    cfgs, skipped = setup.configurations(arms, horizons, controllers)
    say(f"building {len(cfgs)} controllers")
    out = []
    for cfg, settings in cfgs:
        arm = arms[cfg.arm]
        tic = time.perf_counter()
        ctrl = make_controller(cfg.controller, arm.model, arm.reference, settings)
        build_s = time.perf_counter() - tic
        start, stop = _window(cfg, arm, quick)
        out.append({"cfg": cfg, "settings": settings, "ctrl": ctrl, "arm": arm, "start": start, "stop": stop,
                    "times": np.zeros(stop - start), "build_s": build_s, "gain_err": 0.0 if _has_gains(cfg.controller, ctrl) else None,
                    "solver": np.zeros(stop - start) if hasattr(ctrl, "last_solver_s") else None})
    return out, skipped


def _step_all(runs: list[dict[str, Any]], checks: int, show: bool) -> None:
    """The interleaved, timed loop (see the module docstring)."""
    total = max(r["stop"] for r in runs)
    perf = time.perf_counter
    bar = progress_bar(total, "riapc bench: interleaved steps", "step", enabled=show, mininterval=0.5)
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        with threadpool_limits(limits=1):
            for k in range(total):
                m = len(runs)
                for i in range(m):
                    r = runs[(i + k) % m]
                    if not r["start"] <= k < r["stop"]:
                        continue
                    arm, ctrl = r["arm"], r["ctrl"]
                    tk, qk, qdk = float(arm.t[k]), arm.q[k], arm.qd[k]
                    tic = perf()
                    ctrl.step(tk, qk, qdk)
                    j = k - r["start"]
                    r["times"][j] = perf() - tic
                    if r["solver"] is not None:
                        r["solver"][j] = ctrl.last_solver_s
                    n = r["stop"] - r["start"]
                    if r["gain_err"] is not None and (j == 1 or j % max(1, n // checks) == 0):
                        r["gain_err"] = float(np.maximum(r["gain_err"], _gain_error(ctrl, r["settings"])))  # NaN kept
                bar.update(1)
    finally:
        if was_enabled:
            gc.enable()
        bar.close()


def _row(r: dict[str, Any]) -> dict[str, Any]:
    cfg, s = r["cfg"], r["settings"]
    us = r["times"][1:] * 1e6  # step 0 solves the DAREs from scratch (start-up)
    solver = None
    if r["solver"] is not None:  # qp_mpc: the QP solver's own share of each step
        sv = r["solver"][1:] * 1e6
        solver = {"median_us": float(np.median(sv)), "p99_us": float(np.percentile(sv, 99)), "max_us": float(sv.max())}
    return {
        "key": cfg.key, "label": cfg.label, "arm": cfg.arm, "n_joints": r["arm"].n, "controller": cfg.controller,
        "core": cfg.core, "linearization": getattr(s, "linearization", "state"),
        "qp_solver": s.qp_solver if cfg.controller == "qp_mpc" else None, "interpolation": s.interpolation,
        "horizon": cfg.horizon, "steps": int(us.size), "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max()), "first_step_us": float(r["times"][0] * 1e6),
        "build_s": r["build_s"], "gain_rel_err_max": r["gain_err"], "precomputation": _precomputation(r["ctrl"]),
        "qp_solver_only": solver,
    }


def _reference_precomputation(arm: setup.Arm, quick: bool, say: Callable[[str], None]) -> list[dict[str, Any]]:
    """What ``linearization = "reference"`` costs before the run: riapc's table on each core, on the
    bench's cropped PUMA-560 reference and (not with ``quick``) on the whole nominal pick-and-place
    reference; computed with the user cache off (``cold``), then read back from it (``cached``: a
    second build after the first stored it)."""
    if "reference" not in setup.choices("linearization"):
        return []
    full = trajectory.default_reference()
    out = []
    for core in catalogue.get("riapc").cores:
        for label, ref in (("bench window", arm.reference), ("nominal 0-23.5 s", full)):
            if quick and ref is full:
                continue  # numpy: about 1.6 ms per row, ~40 s for the nominal reference
            say(f"reference precomputation: {core}, {label} ({ref.n_samples} samples)")
            s = arm.settings.replace(core=core, linearization="reference")
            row: dict[str, Any] = {"core": core, "reference": label, "samples": ref.n_samples}
            old = os.environ.get(cache.ENV_OFF)
            os.environ[cache.ENV_OFF] = "1"
            try:
                row["cold"] = _built_precomputation(arm, ref, s)
            finally:
                if old is None:
                    del os.environ[cache.ENV_OFF]
                else:
                    os.environ[cache.ENV_OFF] = old
            if cache.enabled():
                _built_precomputation(arm, ref, s)  # a miss stores it; the next build reads it
                row["cached"] = _built_precomputation(arm, ref, s)
            out.append(row)
    return out


def _built_precomputation(arm: setup.Arm, ref: Any, s: ControllerSettings) -> dict[str, Any]:
    tic = time.perf_counter()
    ctrl = make_controller("riapc", arm.model, ref, s)
    build_s = time.perf_counter() - tic
    info = {"build_s": build_s, **(_precomputation(ctrl) or {})}
    release = getattr(ctrl, "release", None)
    if release is not None:
        release()
    return info


def run_bench(
    quick: bool = False,
    horizons: tuple[int, ...] | None = None,
    controllers: tuple[str, ...] | None = None,
    progress: Callable[[str], None] | None = None,
    cosim: bool = True,
    sweep: bool = True,
    arms: tuple[str, ...] = tuple(setup.ARMS),
) -> dict[str, Any]:
    """Measure the per-step cost; returns the ``bench.json`` document (format :data:`SCHEMA`).

    Parameters
    ----------
    quick : bool
        100 recorded steps per arm around the jump instead of 1500, horizons
        :data:`QUICK_HORIZONS`; cosim rows over 2 s instead of 20 s.  Every configuration still runs.
    horizons : tuple of int, optional
        Control horizons n_c of the cost-against-n_c axis (default :data:`HORIZONS`, or
        :data:`QUICK_HORIZONS` with ``quick``); n_c = 10 (the peers, the joints axis) always runs.
    controllers : tuple of str, optional
        Catalogue names (:func:`riapc.control.catalogue.names`, the default: every controller).
    progress : callable, optional
        Called with a short status line; also turns the progress display of the timed loop on.
    cosim : bool
        Add the "cosim" rows (wall seconds per simulated second, library and FMU).
    sweep : bool
        Add the "sweep" rows (Monte Carlo throughput in tasks per minute, 1 and 2 Dask workers).
    arms : tuple of str
        Keys of :data:`riapc.experiments.bench_setup.ARMS`.
    """
    say = progress or (lambda s: None)
    horizons = tuple(horizons) if horizons else (QUICK_HORIZONS if quick else HORIZONS)
    wall0 = time.perf_counter()
    machine = _machine()
    say(f"recording the closed-loop states of {', '.join(arms)}")
    arm_map = setup.arm_states(tuple(arms), quick)
    runs, skipped = _build(arm_map, horizons, controllers, quick, say)
    say(f"stepping {len(runs)} configurations, interleaved")
    _step_all(runs, 10 if quick else 30, progress is not None)
    results = [_row(r) for r in runs]
    for r in runs:
        release = getattr(r["ctrl"], "release", None)
        if release is not None:
            release()
    doc: dict[str, Any] = {
        "schema": SCHEMA, "sample_time_s": 0.001, "machine": machine, "quick": quick,
        "axes": {"horizons": sorted(set(horizons) | {setup.BASE_HORIZON}), "base_horizon": setup.BASE_HORIZON,
                 "arms": {a: arm_map[a].n for a in arms}, "linearizations": list(setup.choices("linearization"))
                 or ["state"], "qp_solvers": list(setup.choices("qp_solver"))},
        "states": {a: {"t_start_s": float(m.t[0]), "t_stop_s": float(m.t[-1] + m.reference.h), "steps": len(m.t),
                       "disturbance": f"position_jump {m.jump_size:g} rad on joints 2, 3 at {m.jump_time} s"}
                   for a, m in arm_map.items()},
        "results": results, "skipped": skipped,
        "method": {"clock": "perf_counter", "gc": "off while timing", "blas_threads": 1, "order": "interleaved, rotated"},
    }
    doc["ratios"] = report.ratios(results)
    doc["growth"] = report.growth(results)
    doc["goals"] = report.goals(results)
    if "puma560" in arm_map:
        doc["scipy_dare_us"] = _scipy_dare_us(arm_map["puma560"])
        doc["reference_precomputation"] = _reference_precomputation(arm_map["puma560"], quick, say)
    doc["machine"]["loadavg_end"] = list(os.getloadavg())
    doc["stepping_wall_s"] = time.perf_counter() - wall0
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
    doc["wall_s"] = time.perf_counter() - wall0
    return doc


def write_bench(doc: dict[str, Any], out_dir: Path) -> tuple[Path, Path]:
    """Write ``bench.json`` (atomically) and ``bench.png`` (cost against n_c and against joints)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = write_atomic(out_dir / "bench.json", json.dumps(doc, indent=2))
    png = bench_figure(doc["results"], catalogue.names(), out_dir / "bench.png", base_horizon=setup.BASE_HORIZON,
                       colors={n: catalogue.get(n).color for n in catalogue.names()})
    return path, png
