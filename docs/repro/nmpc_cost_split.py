"""Where an nmpc_acados step goes (docs/nmpc_acados.md, "Costs"): the whole step, the generated solve,
and inside it acados' own timers (RK4 sensitivities, QP), on the nominal PUMA-560 closed loop.

    python docs/repro/nmpc_cost_split.py [T_START T_STOP [HORIZON]]     (default 4.5 5.5 10)

Runs the library closed loop of the scenario ``nominal`` (plant = the controller's model, the
sensor offset at 4.8 s inside the default span) and prints the median / p99 / worst of each [us]:
wall times (what ``StepInfo.compute_s`` and ``riapc bench`` report; on a loaded machine they include
the time the process waited for a core) and the step's CPU time (``time.thread_time``: the work
itself), for nmpc_acados and, on the same loop, native RIAPC (the ratio of the CPU medians).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from riapc.control.controllers import make_controller  # noqa: E402
from riapc.control.settings import ControllerSettings  # noqa: E402
from riapc.model import plant as pl  # noqa: E402
from riapc.model import robots, trajectory  # noqa: E402
from riapc.sim.simulate import simulate  # noqa: E402


class _Recorder:
    """The controller, recording acados' timers after every step."""

    def __init__(self, c):
        self._c, self.rows = c, []

    def __getattr__(self, name):
        return getattr(self._c, name)

    def step(self, t, q, qd, ref=None):
        cpu = time.thread_time()
        tau, info = self._c.step(t, q, qd, ref)
        cpu = time.thread_time() - cpu
        s = getattr(self._c, "_solver", None)
        self.rows.append([info.compute_s, cpu] + ([self._c.last_solver_s, float(s.get_stats("time_sim")[0]),
                                                   float(s.get_stats("time_qp")[0])] if s is not None else []))
        return tau, info


def _run(name: str, t0: float, t1: float, horizon: int) -> tuple[np.ndarray, int]:
    model, ref = robots.puma560(), trajectory.default_reference()
    tic = time.perf_counter()
    c = _Recorder(make_controller(name, model, ref, ControllerSettings(horizon=horizon)))
    build = getattr(c._c, "build_info", {})
    print(f"{name}: built in {time.perf_counter() - tic:.1f} s wall"
          + (f" (solver {'generated and compiled' if build['generated'] else 'loaded from the cache'})" if build else ""))
    offset = (pl.Disturbance(4.8, "sensor_offset", np.array([0, 0.2, 0.2, 0, 0, 0.0]), 0.5),)
    k = ref.index(t0)
    p = pl.Plant(model, pl.PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=offset), ref.q[k], ref.qd[k])
    p.t = t0
    tr = simulate(c, p, ref, t0, t1)
    return np.array(c.rows[1:]) * 1e6, int((~tr.feasible).sum())  # the first step (cold start) apart


def main() -> None:
    t0, t1 = (float(sys.argv[1]), float(sys.argv[2])) if len(sys.argv) > 2 else (4.5, 5.5)
    horizon = int(sys.argv[3]) if len(sys.argv) > 3 else 10
    us, infeasible = _run("nmpc_acados", t0, t1, horizon)
    ri, _ = _run("riapc", t0, t1, horizon)
    print(f"n_c = {horizon}, {len(us)} steps {t0}-{t1} s; nmpc_acados infeasible steps: {infeasible}")
    whats = ("nmpc_acados step, wall", "nmpc_acados step, CPU", "  solve (generated C), wall",
             "    RK4 + sensitivities (acados)", "    QP, HPIPM (acados)")
    for i, what in enumerate(whats):
        v = us[:, i]
        print(f"{what:32s} median {np.median(v):8.0f}  p99 {np.percentile(v, 99):8.0f}  worst {v.max():8.0f} us")
    for i, what in enumerate(("riapc (native) step, wall", "riapc (native) step, CPU")):
        v = ri[:, i]
        print(f"{what:32s} median {np.median(v):8.1f}  p99 {np.percentile(v, 99):8.1f}  worst {v.max():8.1f} us")
    print(f"CPU median ratio nmpc_acados / riapc native: {np.median(us[:, 1]) / np.median(ri[:, 1]):.0f}")


if __name__ == "__main__":
    main()
