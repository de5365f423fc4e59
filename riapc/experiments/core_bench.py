"""Per-step cost of the native core against the numpy core, in one process, on the same states.

    python -m riapc.experiments.core_bench [--steps N] [--horizons 5 10 20 50 200] [--controllers riapc ...] [--json FILE]
        [--linearizations state reference] [--cores native numpy] [--nominal]

(beside ``riapc bench``, riapc/experiments/bench.py, which measures every controller the same way).

Method (the same as ``riapc bench``): one closed-loop run of RIAPC through a 0.2 rad position jump
(joints 2 and 3 at 4.8 s, from 4.7 s) records the measured states; then every (controller,
horizon, core) triple is stepped on those states, interleaved (step k of every triple before
step k+1 of any) so that machine noise falls on all of them alike, BLAS pinned to one thread.
Each step is timed around ``controller.step`` (the Python call included), by the wall clock
(``perf_counter``, default) or by this thread's CPU time (``--clock cpu``: ``thread_time``, which
leaves out the time the thread was preempted, the tail's cause on a shared machine); ``--no-gc``
turns Python's cyclic garbage collector off while timing, as a real-time loop would.
``--linearizations state reference`` times both values of the setting side by side (the
"reference" tables are computed, or read from the user cache, before timing); ``--nominal``
records the states of the whole nominal scenario (0 to the reference's end, no disturbance)
instead of the jump, for the tail over a full run.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import time

import numpy as np
from threadpoolctl import threadpool_limits

from riapc.control import catalogue, native
from riapc.control.factory import make_controller
from riapc.control.settings import ControllerSettings
from riapc.model import plant as pl
from riapc.model import robots, trajectory
from riapc.sim.simulate import simulate


def record_states(t0: float = 4.7, steps: int = 1500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (N,), q (N, 6), qd (N, 6)) of a native RIAPC closed loop through the 0.2 rad jump."""
    model, ref = robots.puma560(), trajectory.default_reference()
    k = ref.index(t0)
    jump = pl.Disturbance(4.8, "position_jump", np.array([0, 0.2, 0.2, 0, 0, 0.0]))
    p = pl.Plant(model, pl.PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=(jump,)), ref.q[k], ref.qd[k])
    p.t = t0
    tr = simulate(make_controller("riapc", model, ref), p, ref, t0, t0 + steps * ref.h)
    return tr.t, np.ascontiguousarray(tr.q), np.ascontiguousarray(tr.qd)


def record_nominal() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, q, qd) of a native RIAPC closed loop over the whole nominal reference (no disturbance)."""
    model, ref = robots.puma560(), trajectory.default_reference()
    p = pl.Plant(model, pl.PlantSettings(tau_max=robots.PUMA560_TAU_MAX), ref.q[0], ref.qd[0])
    tr = simulate(make_controller("riapc", model, ref), p, ref, float(ref.t[0]), float(ref.t[-1]))
    return tr.t, np.ascontiguousarray(tr.q), np.ascontiguousarray(tr.qd)


def run(horizons=(5, 10, 20, 50, 200), controllers=("riapc",), steps: int = 1500, clock: str = "wall",
        gc_off: bool = False, linearizations=("state",), cores=None, nominal: bool = False) -> dict:
    """The measurement as a JSON-able dict: one row per (controller, horizon, core, linearization) [us]."""
    t, q, qd = record_nominal() if nominal else record_states(steps=steps)
    model, ref = robots.puma560(), trajectory.default_reference()
    rows = []
    for name in controllers:
        for nc in horizons:
            for core in catalogue.get(name).cores:
                if cores is not None and core not in cores:
                    continue
                for lin in linearizations:
                    s = ControllerSettings(horizon=nc, core=core, linearization=lin)
                    rows.append({"controller": name, "horizon": nc, "core": core, "linearization": lin,
                                 "ctrl": make_controller(name, model, ref, s), "times": []})
    qs, qds, ts = list(q), list(qd), [float(x) for x in t]
    now = time.perf_counter if clock == "wall" else time.thread_time
    if gc_off:  # what a real-time loop does: no cyclic collection inside the timed steps
        gc.collect()
        gc.disable()
    with threadpool_limits(limits=1):
        for k in range(len(ts)):
            for row in rows:
                c = row["ctrl"]
                tic = now()
                c.step(ts[k], qs[k], qds[k])
                row["times"].append(now() - tic)
    if gc_off:
        gc.enable()
    out = []
    for row in rows:
        us = np.array(row.pop("times")) * 1e6
        row.pop("ctrl")
        out.append({**row, "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
                    "max_us": float(us.max()), "first_us": float(us[0]), "steps": int(us.size)})
    for row in out:
        same = [r for r in out if r["controller"] == row["controller"] and r["horizon"] == row["horizon"]]
        other = next((r for r in same if r["core"] == "numpy" and r["linearization"] == row["linearization"]), None)
        if row["core"] == "native" and other is not None:
            row["speedup_vs_numpy"] = other["median_us"] / row["median_us"]
        state = next((r for r in same if r["core"] == row["core"] and r["linearization"] == "state"), None)
        if row["linearization"] == "reference" and state is not None:
            row["ratio_vs_state"] = row["median_us"] / state["median_us"]
    return {"clock": clock, "gc_off": gc_off, "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                        "loadavg": os.getloadavg(), "build": native.build_info()}, "rows": out}


def main() -> None:
    """``python -m riapc.experiments.core_bench``: print (and with ``--json`` write) :func:`run`."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10, 20, 50, 200])
    ap.add_argument("--controllers", nargs="+", default=["riapc"])
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall")
    ap.add_argument("--no-gc", action="store_true", help="Python's cyclic GC off while timing (as in a real-time loop)")
    ap.add_argument("--json", default=None, help="also write the result here")
    ap.add_argument("--linearizations", nargs="+", default=["state"], choices=("state", "reference"))
    ap.add_argument("--cores", nargs="+", default=None, choices=("native", "numpy"))
    ap.add_argument("--nominal", action="store_true", help="the states of the whole nominal scenario")
    a = ap.parse_args()
    res = run(tuple(a.horizons), tuple(a.controllers), a.steps, a.clock, a.no_gc, tuple(a.linearizations),
              a.cores, a.nominal)
    for r in res["rows"]:
        extra = f"  x{r['speedup_vs_numpy']:.1f} vs numpy" if "speedup_vs_numpy" in r else ""
        extra += f"  {r['ratio_vs_state']:.3f} x state" if "ratio_vs_state" in r else ""
        print(f"{r['controller']:9s} n_c={r['horizon']:4d} {r['core']:6s} {r['linearization']:9s} median {r['median_us']:8.1f} us  "
              f"p99 {r['p99_us']:8.1f}  max {r['max_us']:9.1f}{extra}")
    print("clock", a.clock, "gc off" if a.no_gc else "gc on", "load average", res["machine"]["loadavg"], "build", res["machine"]["build"]["arch"])
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
