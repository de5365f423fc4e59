"""Size of nmpc_acados' sensitivity code (docs/nmpc_acados.md, "Costs"): CasADi instructions of the ABA,
of the forward variational equations as acados' template builds them (``jtimes`` with symbolic seed
matrices, its ``expl_vde_forw``), and of the plain Jacobian they could be built from.

    python docs/repro/nmpc_vde_size.py [ARM]        (default puma560)
"""

from __future__ import annotations

import sys
from pathlib import Path

import casadi as ca

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from riapc.control.casadi_dynamics import forward_dynamics  # noqa: E402
from riapc.model import robots  # noqa: E402

model = robots.load(sys.argv[1] if len(sys.argv) > 1 else "puma560")
x, u, f = forward_dynamics(model)
nx, nu = x.shape[0], u.shape[0]
Sx, Sp = ca.SX.sym("Sx", nx, nx), ca.SX.sym("Sp", nx, nu)
vde = ca.Function("vde", [x, Sx, Sp, u], [f, ca.jtimes(f, x, Sx), ca.jacobian(f, u) + ca.jtimes(f, x, Sp)])
jac = ca.Function("jf", [x, u], [f, ca.jacobian(f, ca.vertcat(x, u))])
print(f"ABA (f): {ca.Function('f', [x, u], [f]).n_instructions()} instructions")
print(f"forward VDE as acados' template builds it: {vde.n_instructions()}")
print(f"f and its Jacobian: {jac.n_instructions()} (+ {2 * nx * nx * (nx + nu)} for J [Sx Sp])")
