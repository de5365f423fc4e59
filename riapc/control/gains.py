r"""Steps 3-5 of every controller: linearise at the measured state, update the LQ (and ML) gains.

:class:`GainUpdater` owns the linearisation workspace and the weights; the gains, the DARE
solutions (the next step's warm start) and the held (A, B) live in the caller's
:class:`~riapc.control.state.ControllerState`, so that a saved state restores them to the bit.

One update (``GainUpdater.update``; the bounded step, ``docs/derivations.md`` section 6):

1. :math:`(A, B)` = the discrete linearisation (7) at (q, v, tau_N) (``Linearizer.discrete``);
2. the start :math:`P_i^{(0)}`: on the first update after a reset (no warm start) scipy's DARE per
   problem (the only QZ solve of a run); on every later update the held :math:`P_i` of the
   previous update;
3. up to ``newton_max_iterations`` batched Newton-Kleinman steps
   (:func:`riapc.control.riccati.newton_step`), each warm-started from the last, on the problems
   whose relative DARE residual is not yet :math:`\le` ``gain_tolerance`` (a warm update always
   takes at least one);
4. a problem whose warm Newton step fails (the held gain no longer stabilises the new
   :math:`(A, B)`: :math:`A - BK` is not Schur stable, so the Lyapunov series diverges) restarts,
   once per update, from scipy's DARE (a QZ solve, as after a reset; the report says ``exact``),
   and the Newton steps go on from there; without it a held gain that stopped stabilising would be
   the next update's start again, and every later update would fail the same way (issue 22's
   Panda jump).  A problem whose step fails after that, or whose exact solve fails, keeps its start
   :math:`P_i^{(0)}, K_i^{(0)}` and the update is *flagged*, as it is when the cap is reached with
   a residual above the tolerance; never an exception, never silently inexact;
5. :math:`\Phi_i = A - B K_i`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from riapc.control import riccati
from riapc.control.linearize import Linearizer
from riapc.control.settings import ControllerSettings
from riapc.control.state import ControllerState
from riapc.control.weights import lq_ml_weights

__all__ = ["GainUpdater", "GainReport"]


class GainReport(NamedTuple):
    """What one gain update did."""

    exact: bool
    """scipy's DARE (QZ) was solved: the first update after a reset, and a warm update whose
    Newton step met a closed loop that is not Schur stable (the restart)."""
    iterations: int
    """Warm Newton-Kleinman steps taken (0 <= iterations <= newton_max_iterations)."""
    residual: float
    """Largest relative Frobenius DARE residual of the gains now in use [-]."""
    flagged: bool
    """The residual is above gain_tolerance (cap reached), or a Newton step (or the exact restart)
    failed and the start gains were kept."""


class GainUpdater:
    """Linearisation and gain update for ``g`` problems (1: LQ; 2: LQ and ML).

    Parameters
    ----------
    model : pinocchio.Model
        The controller's (nominal) model; not modified.
    settings : ControllerSettings
    g : {1, 2}
        Number of gains: 1 = [LQ], 2 = [LQ, ML].

    Attributes
    ----------
    Q : (g, 2n, 2n) ndarray
    R : (g, n, n) ndarray
        The weights (:func:`riapc.control.weights.lq_ml_weights`).
    """

    def __init__(self, model: pin.Model, settings: ControllerSettings, g: int) -> None:
        n = model.nv
        w = lq_ml_weights(settings)
        self.g = g
        self.Q = w.Q[:g].copy()
        self.R = w.R[:g].copy()
        self.tolerance = settings.gain_tolerance
        self.max_iterations = settings.newton_max_iterations
        self.linearizer = Linearizer(model, settings.sample_time, settings.discretization)
        self._A = np.empty((g, 2 * n, 2 * n))
        self._B = np.empty((g, 2 * n, n))

    def update(self, st: ControllerState, q: np.ndarray, v: np.ndarray, tau_n: np.ndarray, Phi: np.ndarray) -> GainReport:
        """Linearise at (q [rad], v [rad/s], tau_n [N m]); update ``st`` and ``Phi`` (see the module docstring).

        Parameters
        ----------
        st : ControllerState
            Read: ``P``, ``K`` (warm start), ``exact_solves``, ``doublings``; written in place:
            ``A (2n, 2n)``, ``B (2n, n)``, ``P (g, 2n, 2n)``, ``K (g, n, 2n)``, ``exact_solves``,
            ``doublings``, ``gain_residual``, ``gain_flagged``, ``flagged_updates``.
        q : (n,) ndarray [rad]
        v : (n,) ndarray [rad/s]
        tau_n : (n,) ndarray [N m]
        Phi : (g, 2n, 2n) ndarray
            Written: the closed loops A - B K_i.

        Returns
        -------
        GainReport
        """
        self.linearizer.discrete(q, v, tau_n, st.A, st.B)
        A, B, Q, R = self._A, self._B, self.Q, self.R
        A[:] = st.A
        B[:] = st.B
        exact = st.exact_solves == 0  # no warm start yet: the one QZ solve
        if exact:
            P = np.stack([riccati.solve_dare(st.A, st.B, Q[i], R[i]) for i in range(self.g)])
            K = riccati.lq_gain(A, B, P, R)
            res = riccati.dare_residual(A, B, Q, R, P)
            st.exact_solves += 1
            todo = np.flatnonzero(~(res <= self.tolerance))  # NaN counts as not converged
        else:
            P, K, res = st.P, st.K, np.full(self.g, np.inf)  # the start; st.P, st.K are written only at the end
            todo = np.arange(self.g)  # a warm update takes at least one Newton step
        P0, K0 = P, K  # the start, never written in place below
        failed = False
        restarted = exact  # the exact restart below: at most once per update, never after the exact start
        restart = False  # it was made
        iterations = 0
        while iterations < self.max_iterations and todo.size:
            sel = slice(None) if todo.size == self.g else todo
            try:
                P_i, K_i, r_i, doublings = riccati.newton_step(A[sel], B[sel], Q[sel], R[sel], P[sel],
                                                               max(st.doublings - 1, 0))
            except (riccati.RiccatiError, np.linalg.LinAlgError):
                # A - B K_i is not Schur stable (or singular): the warm start no longer stabilises
                # (A, B).  Once per update, these problems restart from the exact DARE (a QZ solve,
                # as after a reset); if that fails too, or a later step fails, they keep their start gains.
                P, K, res = P.copy(), K.copy(), res.copy()
                idx = np.arange(self.g)[sel]
                if not restarted:
                    restarted = True
                    try:
                        P[idx] = [riccati.solve_dare(A[i], B[i], Q[i], R[i]) for i in idx]
                        K[idx] = riccati.lq_gain(A[idx], B[idx], P[idx], R[idx])
                    except (riccati.RiccatiError, np.linalg.LinAlgError):
                        pass
                    else:
                        st.exact_solves += 1
                        restart = True
                        res[idx] = riccati.dare_residual(A[idx], B[idx], Q[idx], R[idx], P[idx])
                        P0, K0 = P, K  # the start of these problems is now their exact solution
                        todo = np.flatnonzero(~(res <= self.tolerance))
                        continue
                P[sel], K[sel] = P0[sel], K0[sel]
                res[sel] = riccati.dare_residual(A[sel], B[sel], Q[sel], R[sel], P0[sel])
                failed = True
                break
            st.doublings = doublings
            iterations += 1
            if todo.size == self.g:
                P, K, res = P_i, K_i, r_i  # fresh arrays: no copy on the common path
            else:
                P, K, res = P.copy(), K.copy(), res.copy()
                P[sel], K[sel], res[sel] = P_i, K_i, r_i
            todo = np.flatnonzero(~(res <= self.tolerance))
        flagged = bool(failed or todo.size)
        st.P[:] = P
        st.K[:] = K
        st.gain_residual = float(res.max())
        st.gain_flagged = flagged
        st.flagged_updates += flagged
        np.subtract(A, B @ K, out=Phi)
        return GainReport(exact or restart, iterations, st.gain_residual, flagged)
