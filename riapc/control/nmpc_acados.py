r"""The peer a real-time controls engineer would pick: nonlinear MPC with acados (SQP-RTI, HPIPM).

State :math:`x = [q; v]` (2n), input the total torque :math:`u = \tau` (n), the nominal model's
forward dynamics :math:`\dot x = (v, \mathrm{ABA}(q, v, \tau))` in CasADi
(:mod:`riapc.control.casadi_dynamics`), one explicit RK4 step per shooting interval of
:math:`h` = ``sample_time``, N = ``horizon`` intervals (IAPC's n_c).  At the step of reference
sample k, with the reference :math:`(q_r, v_r, \tau_N)(k+j)` (the built-in reference's samples,
:math:`\tau_N` = RNEA(q_d, qd_d, qdd_d) as for IAPC; past its end the last sample):

.. math::

    \min \sum_{j=0}^{N-1} \tfrac12\|x_j - x_r(k+j)\|_V^2 + \tfrac12\|u_j - \tau_N(k+j)\|_W^2
    + \tfrac12\|x_N - x_r(k+N)\|_{P}^2 + \sum_{j=1}^{N} \mathbf 1^T(\zeta_1 s_j + \tfrac{\zeta_2}{2} s_j^2)

    \text{s.t.}\ x_0 = x(t_k),\ x_{j+1} = \mathrm{RK4}_h(x_j, u_j),\ |u_j| \le \tau_M,\
    |q_j - q_r(k+j)| \le \tilde x_{\max} + s_j,\ s_j \ge 0,

with V, W the LQ weights of IAPC (:func:`riapc.control.weights.lq_ml_weights`) and P the LQ
Riccati solution at the reference's first sample (one exact DARE at construction, set as the
terminal weight at run time; the unconstrained tail then costs what the LQ law would).  The torque
bound is hard, the position-deviation bound soft (L1 + L2 slacks s, weights :data:`SLACK_L1`,
:data:`SLACK_L2`): a step whose slack is > :data:`SLACK_TOL` plans a bound violation; its largest
s / x~max is ``StepInfo.violation`` (0: none).

One SQP-RTI iteration per step (``PARTIAL_CONDENSING_HPIPM``), warm-started from the previous
step's solution shifted by d = k - k_prev nodes, the reference samples passed since it (the last
node repeated; d = 0, the same sample again, is no shift); a step with d < 0 or d >= N, the first
step, and the step after a failed one start from the reference.  A solver status != 0 is
``StepInfo.feasible = False`` (riapc's "infeasible steps"); the torque applied is then the
solver's u_0 clipped to tau_M when it is finite, else the previous plan's next input (else
tau_N(k)) clipped, the solver's iterate (multipliers, slacks, QP memory) is reset to zeros
(``AcadosOcpSolver.reset``: a failed iterate's multipliers would seed the next QP) and the next
step starts from the reference again.  The warm start is not part of :class:`ControllerState`:
``set_state`` and ``reset`` clear it (``reset`` also resets the solver's iterate).
"""

from __future__ import annotations

import ctypes
import time
from typing import Any

import numpy as np
import pinocchio as pin

from riapc.control.base import ControllerBase, ReferenceLike
from riapc.control.settings import ControllerSettings
from riapc.control.state import ControllerState, StepInfo
from riapc.errors import ControllerInputError, SettingsError

__all__ = ["NmpcAcadosController", "SolverIO", "SLACK_L1", "SLACK_L2", "SLACK_TOL"]

#: L1 weight of a position-deviation slack [1/rad]: exact penalty above the constraint's multiplier
#: (the state weights are O(10) per rad^2 on O(0.1) rad deviations, multipliers O(1)).
SLACK_L1 = 1.0e3
#: L2 weight of a position-deviation slack [1/rad^2].
SLACK_L2 = 1.0e3
#: A slack counts (``StepInfo.violation`` > 0) above this [rad]: HPIPM is an interior-point method, its
#: slacks at the solution are positive at the scale of its complementarity tolerance (1e-8), not 0.
SLACK_TOL = 1.0e-8


class SolverIO:
    """The solver's C setters and getters bound once (``AcadosOcpSolver.set``/``get`` re-declare their
    ctypes signatures and check dimensions at every call: ~10x the cost of the call itself).

    Every value is a C-contiguous float64 array of the field's size (the caller's buffers; not
    checked here: :class:`~riapc.control.nmpc_acados.NmpcAcadosController` sizes them once).
    """

    _FIELDS = ("x", "u", "yref", "lbx", "ubx", "sl", "su")

    def __init__(self, solver: Any) -> None:
        lib = solver.shared_lib
        sig = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_void_p]
        self._out_set, self._out_get = lib.ocp_nlp_out_set, lib.ocp_nlp_out_get
        self._cost_set, self._cons_set = lib.ocp_nlp_cost_model_set, lib.ocp_nlp_constraints_model_set
        for f in (self._out_set, self._out_get, self._cost_set, self._cons_set):
            f.argtypes = sig
        self._solve = getattr(lib, f"{solver.model_name}_acados_solve")
        self._solve.argtypes, self._solve.restype = [ctypes.c_void_p], ctypes.c_int
        self._capsule = solver.capsule
        self._c, self._d, self._in, self._out = solver.nlp_config, solver.nlp_dims, solver.nlp_in, solver.nlp_out
        self._f = {name: name.encode() for name in self._FIELDS}
        dims = lib.ocp_nlp_dims_get_from_attr
        dims.argtypes, dims.restype = sig[:5], ctypes.c_int
        #: (N+1,) number of soft lower/upper bounds per node (0 where the node has none).
        self.n_soft = np.array([dims(self._c, self._d, self._out, j, b"sl") for j in range(solver.N + 1)])

    def set_out(self, stage: int, field: str, value: np.ndarray) -> None:
        """The initial guess ``x`` or ``u`` of node ``stage``."""
        self._out_set(self._c, self._d, self._out, stage, self._f[field], value.ctypes.data)

    def get_out(self, stage: int, field: str, into: np.ndarray) -> np.ndarray:
        """The solution's ``x``, ``u``, ``sl`` or ``su`` of node ``stage``, written into ``into``."""
        self._out_get(self._c, self._d, self._out, stage, self._f[field], into.ctypes.data)
        return into

    def set_yref(self, stage: int, value: np.ndarray) -> None:
        """The cost's reference of node ``stage``."""
        self._cost_set(self._c, self._d, self._in, stage, self._f["yref"], value.ctypes.data)

    def set_bound(self, stage: int, field: str, value: np.ndarray) -> None:
        """``lbx`` or ``ubx`` of node ``stage``."""
        self._cons_set(self._c, self._d, self._in, stage, self._f[field], value.ctypes.data)

    def solve(self) -> int:
        """One call of the generated solver (one SQP-RTI iteration); its status."""
        return int(self._solve(self._capsule))


class NmpcAcadosController(ControllerBase):
    """Nonlinear MPC by acados (see the module docstring); the interface of every controller.

    Attributes
    ----------
    build_info : dict
        ``key``, ``folder``, ``generated`` (this build generated and compiled the solver; False:
        loaded from the cache), ``versions`` (:func:`riapc.control.acados_build.solver`).
    last_status : int
        The acados status of the last step (0 = success).
    last_solver_s : float
        Wall time of the last ``solve()`` alone [s].
    """

    name = "nmpc_acados"
    _tabulates = False  # no "reference" table: the OCP has the nonlinear model itself

    @classmethod
    def build(cls, name: str, model: pin.Model, reference: ReferenceLike | None,
              settings: ControllerSettings) -> "NmpcAcadosController":
        """The catalogue's constructor (:meth:`ControllerBase.build`): this class is ``nmpc_acados`` only."""
        return cls(model, reference, settings)

    def __init__(self, model: pin.Model, reference: ReferenceLike | None, settings: ControllerSettings) -> None:
        from riapc.control import acados_build

        if reference is None:  # the OCP tracks the built-in reference's samples: without one no step can run
            raise SettingsError("controller nmpc_acados: needs a reference (its OCP tracks the reference's "
                                "samples k..k+N); got None")
        acados_build.require()  # a missing extra is one line, before any work
        self._solver = None
        super().__init__(model, reference, settings, 1)
        n, N = self.n, settings.horizon
        self.N = N
        self._tau_max = np.asarray(settings.tau_max)
        self._dq_max = np.asarray(settings.dq_max)
        q0, v0, tau0 = reference.q[0], reference.qd[0], reference.tau[0]
        self.update_model(q0, v0, tau0)  # the first update: an exact DARE
        self._P = self.state.P[0].copy()
        self._gain_residual = float(self.state.gain_residual)
        spec = acados_build.OcpSpec(model, N, settings.sample_time, settings.state_weight, settings.input_weight,
                                    settings.tau_max, SLACK_L1, SLACK_L2)
        self._solver, self.build_info = acados_build.solver(spec)
        self._solver.cost_set(N, "W", self._P, api="new")
        self._io = SolverIO(self._solver)
        self._Y = np.empty((N + 1, 3 * n))  # yref per node [q_r; v_r; tau_N]
        self._Xg, self._Ug = np.empty((N + 1, 2 * n)), np.empty((N, n))  # the initial guess
        # the soft rows are q's n rows at every node that has them (1..N)
        self._soft_nodes = [int(j) for j in np.flatnonzero(self._io.n_soft)]
        if any(self._io.n_soft[j] != n for j in self._soft_nodes):
            raise RuntimeError(f"nmpc_acados: soft bounds per node {self._io.n_soft.tolist()}, expected {n} or 0")
        self._S = np.zeros((N + 1, 2, n))
        self._Ye = np.empty(2 * n)
        self.last_status = 0
        self.last_solver_s = 0.0
        self.reset()

    @property
    def gains(self) -> None:  # type: ignore[override]
        """None: the NMPC's step has no LQ gain (P_LQ is only its terminal weight; ``riapc bench``
        reports no gain error for it)."""
        return None

    @property
    def model_matrices(self) -> None:  # type: ignore[override]
        """None: the step has no linear model (A, B); the OCP has the nonlinear one."""
        return None

    def reset(self) -> None:
        """Back to the initial state (no warm start; the solver's iterate reset to zeros)."""
        super().reset()
        self._X = self._U = None
        self._k_prev = -1
        if self._solver is not None:
            self._solver.reset()

    def set_state(self, state: ControllerState) -> None:
        """Restore a state from :meth:`get_state` (the warm start is cleared)."""
        super().set_state(state)
        self._X = self._U = None
        self._k_prev = -1

    def _horizon_reference(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_r (N+1, n) [rad], v_r (N+1, n) [rad/s], tau_N (N+1, n) [N m]) at samples k..k+N."""
        ref = self.reference
        idx = np.minimum(k + np.arange(self.N + 1), len(ref.q) - 1)
        return ref.q[idx], ref.qd[idx], ref.tau[idx]

    def _step(self, t0: float, t: float, q: np.ndarray, qd: np.ndarray, ref: Any) -> tuple[np.ndarray, StepInfo]:
        """One NMPC step (see :meth:`ControllerBase.step` for the interface)."""
        n, N = self.n, self.N
        q = self._check(q, "q", (n,))
        qd = self._check(qd, "qd", (n,))
        if ref is not None:
            raise ControllerInputError("ref: nmpc_acados supports only the built-in reference")
        _, _, tau_n, _ = self._window(t, None, N)  # checks t, sets self._k
        qr, vr, tr = self._horizon_reference(self._k)
        io, Y, X, U = self._io, self._Y, self._Xg, self._Ug
        x0 = np.concatenate([q, qd])
        io.set_bound(0, "lbx", x0)
        io.set_bound(0, "ubx", x0)
        Y[:, :n], Y[:, n:2 * n], Y[:, 2 * n:] = qr, vr, tr
        lo, hi = np.ascontiguousarray(qr - self._dq_max), np.ascontiguousarray(qr + self._dq_max)
        for j in range(N + 1):
            if j < N:
                io.set_yref(j, Y[j])
            else:
                self._Ye[:] = Y[N, :2 * n]
                io.set_yref(N, self._Ye)
            if j:
                io.set_bound(j, "lbx", lo[j])
                io.set_bound(j, "ubx", hi[j])
        d = self._k - self._k_prev  # reference samples since the plan in self._X, self._U
        if self._X is None or not 0 <= d < N:  # from the reference
            X[:, :n], X[:, n:] = qr, vr
            U[:] = tr[:N]
        else:  # the previous solution shifted by d nodes, the last repeated
            X[:N + 1 - d], X[N + 1 - d:] = self._X[d:], self._X[-1]
            U[:N - d], U[N - d:] = self._U[d:], self._U[-1]
        X[0] = x0
        for j in range(N):
            io.set_out(j, "x", X[j])
            io.set_out(j, "u", U[j])
        io.set_out(N, "x", X[N])
        tic = time.perf_counter()
        status = io.solve()
        self.last_solver_s = time.perf_counter() - tic
        self.last_status = status
        Xs, Us = np.empty((N + 1, 2 * n)), np.empty((N, n))
        for j in range(N):
            io.get_out(j, "x", Xs[j])
            io.get_out(j, "u", Us[j])
        io.get_out(N, "x", Xs[N])
        S = self._S  # (N+1, 2, n) the slacks [s_lower; s_upper] of the nodes that have them
        for j in self._soft_nodes:
            io.get_out(j, "sl", S[j, 0])
            io.get_out(j, "su", S[j, 1])
        big = S[self._soft_nodes]
        slack = float(np.max(np.where(big > SLACK_TOL, big, 0.0) / self._dq_max)) if big.size else 0.0
        feasible = status == 0
        u0 = Us[0]
        if np.all(np.isfinite(u0)):
            tau = np.clip(u0, -self._tau_max, self._tau_max)
        elif self._U is not None and np.all(np.isfinite(self._U[1 % N])):
            tau = np.clip(self._U[1 % N], -self._tau_max, self._tau_max)
        else:
            tau = np.clip(tau_n, -self._tau_max, self._tau_max)
        if feasible and np.all(np.isfinite(Xs)) and np.all(np.isfinite(Us)):
            self._X, self._U = Xs, Us
            self._k_prev = self._k
        else:
            self._X = self._U = None
            self._k_prev = -1
            if not feasible:
                self._solver.reset()
        self.state.steps += 1
        info = StepInfo(alpha=float("nan"), rho=0.0, feasible=feasible, tau_feedback=tau - tau_n,
                        tau_robust=np.zeros(n), tau_nominal=np.array(tau_n, copy=True),
                        violation=slack if np.isfinite(slack) else float("nan"), exact_gains=False,
                        gain_iterations=0, gain_residual=self._gain_residual, gain_flagged=False,
                        compute_s=time.perf_counter() - t0)
        return tau, info
