"""Where an nmpc_acados step goes (docs/nmpc_acados.md, "Costs"): the whole step, the generated solve,
and inside it acados' own timers (RK4 sensitivities, QP), on the nominal PUMA-560 closed loop.

    python docs/repro/nmpc_cost_split.py [T_START T_STOP [HORIZON]]     (default 4.5 5.5 10)

Runs the library closed loop of the scenario ``nominal`` (plant = the controller's model, the
sensor offset at 4.8 s inside the default span) and prints the median / p99 / worst of each [us].
"""

from __future__ import annotations

import sys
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
        tau, info = self._c.step(t, q, qd, ref)
        s = self._c._solver
        self.rows.append([info.compute_s, self._c.last_solver_s, float(s.get_stats("time_sim")[0]),
                          float(s.get_stats("time_qp")[0])])
        return tau, info


def main() -> None:
    t0, t1 = (float(sys.argv[1]), float(sys.argv[2])) if len(sys.argv) > 2 else (4.5, 5.5)
    horizon = int(sys.argv[3]) if len(sys.argv) > 3 else 10
    model, ref = robots.puma560(), trajectory.default_reference()
    c = _Recorder(make_controller("nmpc_acados", model, ref, ControllerSettings(horizon=horizon)))
    offset = (pl.Disturbance(4.8, "sensor_offset", np.array([0, 0.2, 0.2, 0, 0, 0.0]), 0.5),)
    k = ref.index(t0)
    p = pl.Plant(model, pl.PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=offset), ref.q[k], ref.qd[k])
    p.t = t0
    tr = simulate(c, p, ref, t0, t1)
    us = np.array(c.rows[1:]) * 1e6  # the first step (cold start) apart
    print(f"nmpc_acados n_c = {horizon}, {len(us)} steps {t0}-{t1} s, infeasible {int((~tr.feasible).sum())}, "
          f"first step {c.rows[0][0] * 1e6:.0f} us")
    for i, what in enumerate(("step", "solve (generated C)", "  of which RK4 + sensitivities", "  of which QP (HPIPM)")):
        v = us[:, i]
        print(f"{what:32s} median {np.median(v):8.0f}  p99 {np.percentile(v, 99):8.0f}  worst {v.max():8.0f} us")


if __name__ == "__main__":
    main()
