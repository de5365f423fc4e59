"""Does a warm Newton step of the gain update ever fail on the section-6 runs (PUMA-560)?  And the
Panda case of issue 22's bench.  A measurement, not a test (whole runs: minutes on the numpy core).

    python tests/gain_failures.py numpy|native [nominal] [uncertain]
    python tests/gain_failures.py panda numpy|native [JUMP_RAD] [7|9]

The second form runs riapc on the bench's Panda setup (``bench_setup._generic``: generic settings, a
0.3 rad sine of period 2 s on the arm joints, 1.5 s) with a position jump of JUMP_RAD (default 0.05)
on joints 2-3 at 0.05 s, and prints the updates flagged, those with 0 Newton steps, the exact solves
and the largest position error over the last 0.1 s.

Per run it prints the Newton steps that raised (numpy core: ``RiccatiError``/``LinAlgError`` out of
``riccati.newton_step``, counted by a wrapper), ``flagged_updates`` and ``exact_solves`` (both cores: a
failed step either restarts from the exact DARE, ``exact_solves`` > 1, or keeps the start gains and flags
the update, ``flagged_updates`` > 0; 0 and 1 mean no step failed).  docs/derivations.md section 6 quotes it.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from riapc.control import riccati
from riapc.control.factory import make_controller
from riapc.errors import SettingsError
from riapc.experiments import scenario
from riapc.model import plant as pl
from riapc.sim.simulate import simulate

_failures = [0]
_newton_step = riccati.newton_step


def _counted(*args, **kwargs):
    try:
        return _newton_step(*args, **kwargs)
    except (riccati.RiccatiError, np.linalg.LinAlgError):
        _failures[0] += 1
        raise


def main(core: str, names: list[str]) -> None:
    riccati.newton_step = _counted
    for name in names or ["nominal", "uncertain"]:
        sc = scenario.load(name)
        for ctrl in ("lq", "lq_robust", "iapc", "riapc", "qp_mpc"):
            ref = sc.reference
            k = ref.index(sc.t_start)
            try:
                c = make_controller(ctrl, sc.controller_model, ref, sc.controller_settings.replace(core=core))
            except SettingsError as exc:
                print(name, ctrl, core, "skipped:", exc, flush=True)
                continue
            p = pl.Plant(sc.plant_model, sc.plant_settings, ref.q[k], ref.qd[k])
            p.t = sc.t_start
            t0, _failures[0] = time.perf_counter(), 0
            tr = simulate(c, p, ref, sc.t_start, sc.t_stop)
            st = getattr(c, "state", None)
            print(name, ctrl, core, "steps", len(tr.t), "failed Newton steps (numpy core)", _failures[0],
                  "flagged_updates", getattr(st, "flagged_updates", None), "exact_solves",
                  getattr(st, "exact_solves", None), f"{time.perf_counter() - t0:.0f} s", flush=True)


def panda(core: str, jump: float = 0.05, joints: int = 7) -> None:
    from riapc.control.settings import ControllerSettings
    from riapc.experiments.bench_setup import _panda
    from riapc.model import trajectory

    model = _panda(joints == 7)
    n, h, span = model.nv, 0.001, 1.5
    t = np.arange(int(round((span + 0.15) / h))) * h
    mid = 0.5 * (model.lowerPositionLimit + model.upperPositionLimit)
    arm = np.array(["finger" not in model.names[j + 1] for j in range(n)], float)
    w = 2 * np.pi / 2.0
    s, c = np.sin(w * t)[:, None], np.cos(w * t)[:, None]
    ref = trajectory.Reference.from_joint_samples(model, h, mid + 0.3 * arm * s, 0.3 * arm * w * c,
                                                  -0.3 * arm * w**2 * s)
    tau_max = np.asarray(model.effortLimit, float)
    dq = np.zeros(n)
    dq[1:3] = jump
    dist = pl.Disturbance(0.05, "position_jump", dq)
    p = pl.Plant(model, pl.PlantSettings(tau_max=tuple(tau_max), disturbances=(dist,)), ref.q[0], ref.qd[0])
    ctrl = make_controller("riapc", model, ref, ControllerSettings.generic(n, tau_max=tau_max).replace(core=core))
    flagged = zero = 0
    err = []
    for k in range(int(round(span / h))):
        q, qd = p.measure()
        tau, info = ctrl.step(p.t, q, qd)
        flagged += info.gain_flagged
        zero += info.gain_flagged and info.gain_iterations == 0
        err.append(float(np.abs(q - ref.q[k]).max()))
        p.step(tau, h)
    print(f"panda{joints} {core} jump {jump} rad: {len(err)} steps, flagged {flagged}, flagged with 0 Newton steps "
          f"{zero}, exact solves {ctrl.get_state().exact_solves}, largest |q - q_ref| over the last 0.1 s "
          f"{max(err[-100:]) * 1e3:.1f} mrad", flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "panda":
        panda(sys.argv[2], *(float(a) for a in sys.argv[3:4]), *(int(a) for a in sys.argv[4:5]))
    else:
        main(sys.argv[1], sys.argv[2:])
