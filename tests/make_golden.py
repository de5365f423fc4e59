"""Regenerate the golden closed-loop traces (run only when a change of behaviour is intended):

    python tests/make_golden.py

Each file holds q, tau, alpha, rho of the library closed loop on the nominal scenario, 4.75-5.05 s
(through the 4.8 s sensor offset), for one controller.
"""

from pathlib import Path

import numpy as np

from riapc.model import plant as pl
from riapc.experiments import scenario
from riapc.control.controllers import make_controller
from riapc.sim.simulate import simulate

HERE = Path(__file__).resolve().parent / "golden"
SPAN = (4.75, 5.05)
CONTROLLERS = ("lq_robust", "iapc", "riapc")


def trace(name: str, wrap=lambda c: c):
    """The golden run of ``name``; ``wrap(controller)`` is what the loop steps (tests wrap it)."""
    sc = scenario.load("nominal").with_span(*SPAN)
    ref = sc.reference
    k = ref.index(sc.t_start)
    p = pl.Plant(sc.plant_model, sc.plant_settings, ref.q[k], ref.qd[k])
    p.t = sc.t_start
    return simulate(wrap(make_controller(name, sc.controller_model, ref, sc.controller_settings)), p, ref, *SPAN)


if __name__ == "__main__":
    HERE.mkdir(exist_ok=True)
    for name in CONTROLLERS:
        tr = trace(name)
        np.savez_compressed(HERE / f"nominal_{name}.npz", t=tr.t, q=tr.q, tau=tr.tau, alpha=tr.alpha, rho=tr.rho)
        print(f"wrote {HERE / f'nominal_{name}.npz'}")
