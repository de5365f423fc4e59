"""The linearisation study on the two section-6 scenarios (issue 22 item 3; README.md here).

    python docs/study/linearization/scenarios.py docs/study/linearization/scenarios.json

Runs `riapc run`'s scenarios ``nominal`` and ``uncertain`` (scenarios/*.toml: 0-23.5 s, both
disturbances) on the library engine, every controller the scenario compares (lq_robust, iapc,
riapc) with every choice of the ``linearization`` setting the settings accept, two processes.
Writes one row per run (the metrics of ``riapc run``'s summary: max and RMS error per joint,
saturated, infeasible steps and when they happened, position-bound violations, rho and alpha,
per-step cost) and, for the
figure, the error of joints 2 and 3 every 25 ms (to 1e-6 rad).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from riapc.control import schema  # noqa: E402
from riapc.errors import SettingsError  # noqa: E402
from riapc.experiments import engines, scenario  # noqa: E402
from riapc.sim import metrics  # noqa: E402
from riapc.sim.simulate import DivergenceError  # noqa: E402

SCENARIOS = ("nominal", "uncertain")


def linearizations() -> tuple[str, ...]:
    """The choices of the ``linearization`` setting (``("state",)`` before it existed)."""
    try:
        return tuple(schema.of("linearization").choices)
    except SettingsError:
        return ("state",)


def one(job: tuple[str, str, str]) -> dict:
    name, ctrl, lin = job
    sc = scenario.load(name)
    s = sc.controller_settings.replace(linearization=lin) if lin != "state" else sc.controller_settings
    sc = dataclasses.replace(sc, controller_settings=s)
    engine = engines.make_engine("library")
    tic = time.perf_counter()
    diverged = False
    try:
        tr = engine.run(sc, ctrl)
    except DivergenceError as exc:
        tr, diverged = exc.trace, True
    wall = time.perf_counter() - tic
    m = metrics.run_metrics(tr, s.dq_max, sc.disturbances, wall_s=wall)
    every = 25
    return {"scenario": name, "controller": ctrl, "linearization": lin, "diverged": diverged, **m,
            "infeasible_times_s": np.round(tr.t[~tr.feasible], 6).tolist(),
            "trace": {"t": np.round(tr.t[::every], 6).tolist(), "e2": np.round(tr.error[::every, 1], 6).tolist(),
                      "e3": np.round(tr.error[::every, 2], 6).tolist()}}


def main(out: str) -> None:
    lins = linearizations()
    jobs = [(n, c, lin) for n in SCENARIOS for c in scenario.load(n).controllers for lin in lins]
    with mp.Pool(2) as pool:
        rows = pool.map(one, jobs)
    Path(out).write_text(json.dumps({"command": f"python docs/study/linearization/scenarios.py {out}",
                                     "linearizations": list(lins), "runs": rows}, indent=1))
    for r in rows:
        e, rms = r["max_abs_error_rad"], r["rms_error_rad"]
        print(f"{r['scenario']:9s} {r['controller']:9s} {r['linearization']:9s} max j2 {e[1]:.4f} j3 {e[2]:.4f} "
              f"rms j2 {rms[1]:.4f} j3 {rms[2]:.4f} sat {r['saturated_steps']:5d} infeas {r['infeasible_steps']:5d} "
              f"viol {r['position_bound_violations']:5d} rho {r['rho_max']:.2f} step {r['step_us_median']:.1f} us"
              f"{' DIVERGED' if r['diverged'] else ''}")


if __name__ == "__main__":
    main(sys.argv[1])
