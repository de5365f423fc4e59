"""nmpc_acados' symbolic dynamics against Pinocchio's ABA (docs/nmpc_acados.md, "Formulation"): the
largest |a_casadi - a_pin| / (|a| + 1) over the 60 seeded states of
tests/test_nmpc_acados.py::test_symbolic_dynamics_equal_pinocchio_aba, per arm.

    python docs/repro/nmpc_aba_error.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from riapc.control.casadi_dynamics import forward_dynamics  # noqa: E402
from riapc.model import robots  # noqa: E402

print(f"casadi {ca.__version__}")
for arm in ("puma560", "ur5", "panda"):  # the test's arms, seed and sampling
    model = robots.load(arm)
    data = model.createData()
    x, u, xdot = forward_dynamics(model)
    f = ca.Function("f", [x, u], [xdot])
    rng = np.random.default_rng(23)
    n = model.nv
    lo = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -np.pi)
    hi = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, np.pi)
    worst = 0.0
    for _ in range(60):
        q, v, tau = rng.uniform(lo, hi), rng.uniform(-2.0, 2.0, n), rng.uniform(-30.0, 30.0, n)
        a = pin.aba(model, data, q, v, tau)
        out = np.asarray(f(np.concatenate([q, v]), tau)).ravel()
        worst = max(worst, float(np.max(np.abs(out[n:] - a) / (np.abs(a) + 1.0))))
    print(f"{arm}: max |a_casadi - a_pin| / (|a| + 1) = {worst:.3g}")
