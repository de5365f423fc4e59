r"""The conventional baseline: a linear MPC solved as a QP each step (what users would pick instead).

Same linearisation, weights, horizon N = ``horizon`` and constraints as IAPC.  Decision
:math:`U = [\tilde\tau_0; \dots; \tilde\tau_{N-1}]`, condensed predictions
:math:`\tilde X = T\tilde x_0 + S U`:

.. math::

    \min_U \sum_{j=1}^{N} \tilde x_j^T V \tilde x_j + \sum_{j=0}^{N-1}\tilde\tau_j^T W \tilde\tau_j
    + \tilde x_N^T (P - V) \tilde x_N
    \quad\text{s.t.}\quad |\tau_N(k+j) + \tilde\tau_j| \le \tau_M,\;
    |\tilde q_j| \le \tilde x_{\max}\ (j = 1..N),

with the LQ Riccati solution P as terminal weight (the unconstrained optimum is then the LQ law).
When the position constraints make the QP infeasible (e.g. right after a jump beyond them), the
position rows are dropped for that step (torque bounds only, always feasible) and
``feasible=False``.  Solvers: OSQP (sparse ADMM; the dense pattern is kept so ``update`` works) and
DAQP (dense active set).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from riapc.control.base import ControllerBase, ReferenceLike
from riapc.control.settings import ControllerSettings
from riapc.control.state import ControllerState, StepInfo
from riapc.control.weights import lq_ml_weights
from riapc.errors import ControllerInputError

__all__ = ["QPMPCController"]


class QPMPCController(ControllerBase):
    """Linear MPC baseline (see the module docstring); same interface as every controller.

    Its state is the LQ part of :class:`~riapc.control.state.ControllerState` (linearisation and
    warm LQ gain; g = 1).  The QP warm start is not part of the physics: a restored state re-solves
    from it deterministically for DAQP; OSQP's own warm start is rebuilt.

    Attributes
    ----------
    last_solver_s : float
        Time the QP solver itself took in the last step (both solves when the position rows were
        dropped) [s]; the rest of a step is building the condensed QP in numpy (``riapc bench``
        reports both).
    """

    name = "qp_mpc"
    _needs_P = True  # the terminal cost P_LQ (a "reference" table keeps it)

    @classmethod
    def build(cls, name: str, model: pin.Model, reference: ReferenceLike | None,
              settings: ControllerSettings) -> "QPMPCController":
        """The catalogue's constructor (:meth:`ControllerBase.build`): this class is ``qp_mpc`` only."""
        return cls(model, reference, settings)

    def __init__(self, model: pin.Model, reference: ReferenceLike | None, settings: ControllerSettings) -> None:
        self._osqp = None
        self._osqp_soft = None
        super().__init__(model, reference, settings, 1)  # linearisation + warm LQ gain
        n = self.n
        N = settings.horizon
        self.N = N
        w = lq_ml_weights(settings)
        self._V = w.V
        self._W = np.kron(np.eye(N), w.W)
        self._tau_max = np.asarray(settings.tau_max)
        self._dq_max = np.asarray(settings.dq_max)
        self._solver = settings.qp_solver
        self.last_solver_s = 0.0

    def reset(self) -> None:
        """Back to the initial state."""
        super().reset()
        self._osqp = self._osqp_soft = None

    def set_state(self, state: ControllerState) -> None:
        """Restore a state from :meth:`get_state`."""
        super().set_state(state)
        self._osqp = self._osqp_soft = None

    def _prediction(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, N = self.n, self.N
        nx = 2 * n
        T = np.empty((N * nx, nx))
        S = np.zeros((N * nx, N * n))
        Ap = np.eye(nx)
        AB = [B]
        for j in range(N):
            Ap = A @ Ap
            T[j * nx:(j + 1) * nx] = Ap
            if j:
                AB.append(A @ AB[-1])
        for j in range(N):  # row block j is x_{j+1}
            for i in range(j + 1):
                S[j * nx:(j + 1) * nx, i * n:(i + 1) * n] = AB[j - i]
        return T, S

    def _solve(self, H, f, Aineq, lo, hi, soft: bool):
        if self._solver == "daqp":
            import daqp

            nu = H.shape[0]
            blo = np.concatenate([lo[:nu], lo[nu:]])
            bhi = np.concatenate([hi[:nu], hi[nu:]])
            x, _, flag, _ = daqp.solve(H, f, Aineq[nu:], bhi, blo)
            return np.asarray(x), flag == 1
        import osqp

        Pu = self._dense_upper(H)
        Ac = self._dense(Aineq)
        attr = "_osqp_soft" if soft else "_osqp"
        solver = getattr(self, attr)
        if solver is None:
            solver = osqp.OSQP()
            solver.setup(P=Pu, q=f, A=Ac, l=lo, u=hi, verbose=False, warm_starting=True, polishing=False,
                         eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)
            setattr(self, attr, solver)
        else:
            solver.update(q=f, l=lo, u=hi, Px=Pu.data, Ax=Ac.data)
        res = solver.solve(raise_error=False)
        ok = res.info.status_val in (1, 2)  # solved, solved inaccurate
        return np.asarray(res.x), ok

    @staticmethod
    def _dense_upper(H: np.ndarray) -> sp.csc_matrix:
        n = H.shape[0]
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))
        rows, cols = rows[order], cols[order]
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n))])
        return sp.csc_matrix((H[rows, cols], rows, indptr), shape=H.shape)

    @staticmethod
    def _dense(M: np.ndarray) -> sp.csc_matrix:
        m, n = M.shape
        rows = np.tile(np.arange(m), n)
        indptr = np.arange(0, m * n + 1, m)
        return sp.csc_matrix((M.T.ravel(), rows, indptr), shape=M.shape)

    def _step(self, t0: float, t: float, q: np.ndarray, qd: np.ndarray, ref: Any) -> tuple[np.ndarray, StepInfo]:
        """One MPC step (see :meth:`ControllerBase.step` for the interface)."""
        n, N = self.n, self.N
        q = self._check(q, "q", (n,))
        qd = self._check(qd, "qd", (n,))
        if ref is not None:
            raise ControllerInputError("ref: the qp_mpc baseline supports only the built-in reference")
        q_n, v_n, tau_n, tau_f = self._window(t, None, N)
        if tau_f.ndim == 1:  # no look-ahead: tau_N(k) for every j
            tau_f = np.broadcast_to(tau_n, (N, n))
        x0 = np.concatenate([q - q_n, qd - v_n])
        st = self.state
        gains = self._update_gains(q, qd, tau_n)
        st.steps += 1
        A, B, P = st.A, st.B, st.P[0]
        T, S = self._prediction(A, B)
        nx = 2 * n
        Qbar = np.kron(np.eye(N), self._V)
        Qbar[-nx:, -nx:] = P
        SQ = S.T @ Qbar
        H = 2.0 * (SQ @ S + self._W)
        H = 0.5 * (H + H.T)
        f = 2.0 * SQ @ (T @ x0)
        pos = np.concatenate([np.arange(j * nx, j * nx + n) for j in range(N)])
        Spos = S[pos]
        qfree = (T @ x0)[pos]
        dq = np.tile(self._dq_max, N)
        tm = np.tile(self._tau_max, N)
        tf = tau_f.ravel()
        A_in = np.vstack([np.eye(N * n), Spos])
        lo = np.concatenate([-tm - tf, -dq - qfree])
        hi = np.concatenate([tm - tf, dq - qfree])
        tic = time.perf_counter()
        U, ok = self._solve(H, f, A_in, lo, hi, soft=False)
        feasible = ok
        if not ok:
            U, ok2 = self._solve(H, f, A_in[: N * n], lo[: N * n], hi[: N * n], soft=True)
            if not ok2:
                U = -(st.K[0] @ x0)
                U = np.concatenate([np.clip(U, -self._tau_max - tau_n, self._tau_max - tau_n), np.zeros(n * (N - 1))])
        self.last_solver_s = time.perf_counter() - tic
        u0 = np.clip(U[:n], -self._tau_max - tau_n, self._tau_max - tau_n)  # solver tolerance only
        tau = tau_n + u0
        info = StepInfo(alpha=float("nan"), rho=0.0, feasible=bool(feasible), tau_feedback=u0, tau_robust=np.zeros(n),
                        tau_nominal=np.array(tau_n, copy=True), violation=float("nan"), exact_gains=gains.exact,
                        gain_iterations=gains.iterations, gain_residual=gains.residual,
                        gain_flagged=gains.flagged, compute_s=time.perf_counter() - t0)
        return tau, info
