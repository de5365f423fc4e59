"""The peers study on the two section-6 scenarios (issue 23 item 2; README.md here).

    python docs/study/peers/scenarios.py docs/study/peers/scenarios.json [--t-stop T] [--controllers a,b] [--add]

Runs `riapc run`'s scenarios ``nominal`` and ``uncertain`` (scenarios/*.toml: 0-23.5 s, both
sensor offsets) on the library engine (nmpc_acados has no FMU; the library engine is the FMU
master's numbers to the bit for the others, docs/fmu.md), every controller of :data:`CONTROLLERS`
that the catalogue has, with the scenario's settings, two processes.  Writes one row per run (the
metrics of ``riapc run``'s summary: max and RMS error per joint, saturated, infeasible (failed
solve) and bound-violating steps and when the infeasible ones happened, rho, the per-step cost
median / p99 / worst) and, for the figure, the error of joints 2 and 3 every 25 ms (to 1e-6 rad).
``--t-stop`` shortens both scenarios (a quick check while developing; the README's numbers are
of the whole 23.5 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from riapc.control import catalogue  # noqa: E402
from riapc.experiments import engines, scenario  # noqa: E402
from riapc.sim import metrics  # noqa: E402
from riapc.sim.simulate import DivergenceError  # noqa: E402

SCENARIOS = ("nominal", "uncertain")
#: The compared controllers, the paper's three and the two optimisation peers (those the catalogue has).
CONTROLLERS = ("lq_robust", "iapc", "riapc", "qp_mpc", "nmpc_acados")
#: Settings changed per controller: QP-MPC solves its QP with DAQP (the same QP as with OSQP, 4.7x
#: cheaper a step in docs/bench.md; the study's runs take minutes instead of a quarter of an hour).
OVERRIDES = {"qp_mpc": {"qp_solver": "daqp"}}


def one(job: tuple[str, str, float | None]) -> dict:
    name, ctrl, t_stop = job
    sc = scenario.load(name)
    if t_stop is not None:
        sc = sc.with_span(sc.t_start, t_stop)
    s = sc.controller_settings.replace(**OVERRIDES.get(ctrl, {}))
    sc = dataclasses.replace(sc, controller_settings=s)
    engine = engines.make_engine("library")
    tic = time.perf_counter()
    diverged, error = False, None
    try:
        tr = engine.run(sc, ctrl)
    except DivergenceError as exc:
        tr, diverged, error = exc.trace, True, str(exc).splitlines()[0]
    wall = time.perf_counter() - tic
    m = metrics.run_metrics(tr, s.dq_max, sc.disturbances, wall_s=wall)
    every = 25
    return {"scenario": name, "controller": ctrl, "overrides": OVERRIDES.get(ctrl, {}), "diverged": diverged, "error": error, **m,
            "infeasible_times_s": np.round(tr.t[~tr.feasible], 6).tolist(),
            "trace": {"t": np.round(tr.t[::every], 6).tolist(), "e2": np.round(tr.error[::every, 1], 6).tolist(),
                      "e3": np.round(tr.error[::every, 2], 6).tolist()}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--t-stop", type=float, default=None, help="stop both scenarios here [s] (default: 23.5)")
    ap.add_argument("--controllers", default=None, help="comma-separated subset of CONTROLLERS")
    ap.add_argument("--add", action="store_true",
                    help="add these runs to OUT (replacing its runs of the same scenario and controller)")
    a = ap.parse_args(argv)
    wanted = a.controllers.split(",") if a.controllers else CONTROLLERS
    have = [c for c in wanted if c in catalogue.names()]
    missing = [c for c in wanted if c not in have]
    if missing:
        print(f"not in this catalogue, left out: {', '.join(missing)}")
    jobs = [(n, c, a.t_stop) for n in SCENARIOS for c in have]
    jobs.sort(key=lambda j: j[1] not in ("qp_mpc", "nmpc_acados"))  # the slow ones first: the pool ends together
    with mp.Pool(2) as pool:
        rows = pool.map(one, jobs)
    cmd = "python docs/study/peers/scenarios.py " + " ".join(sys.argv[1:] if argv is None else argv)
    for r in rows:
        r["command"] = cmd
    commands = [cmd]
    if a.add and Path(a.out).is_file():
        old = json.loads(Path(a.out).read_text())
        new = {(r["scenario"], r["controller"]) for r in rows}
        rows = [r for r in old["runs"] if (r["scenario"], r["controller"]) not in new] + rows
        commands = old.get("commands", [old.get("command")]) + commands
    order = list(CONTROLLERS)
    rows.sort(key=lambda r: (SCENARIOS.index(r["scenario"]), order.index(r["controller"])))
    Path(a.out).write_text(json.dumps({"commands": commands, "controllers": list(dict.fromkeys(r["controller"] for r in rows)),
                                       "runs": rows}, indent=1))
    for r in rows:
        e, rms = r["max_abs_error_rad"], r["rms_error_rad"]
        print(f"{r['scenario']:9s} {r['controller']:11s} max j2 {e[1]:.4f} j3 {e[2]:.4f} rms j2 {rms[1]:.4f} "
              f"j3 {rms[2]:.4f} sat {r['saturated_steps']:5d} infeas {r['infeasible_steps']:5d} "
              f"viol {r['position_bound_violations']:5d} step us {r['step_us_median']:.1f} / {r['step_us_p99']:.1f} "
              f"/ {r['step_us_max']:.0f} wall {r['wall_s']:.1f} s{' DIVERGED' if r['diverged'] else ''}")


if __name__ == "__main__":
    main()
