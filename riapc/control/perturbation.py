r"""LQ, LQ+robust, IAPC and RIAPC: the paper's steps 0-8 as one ``step(t, q, qd)``.

All four are the adaptive perturbation scheme (section 4.1, eq. 6),

.. math::

    \tau_k = \tau_{N,k} + \tilde\tau_{k,s} + \tilde\tau_{k,r},

with the stabilising feedback :math:`\tilde\tau_s = -((1-\alpha)K_{LQ} + \alpha K_{ML})\tilde x`
(eq. 8; alpha = 0 for "lq" and "lq_robust", the LP (11) for "iapc" and "riapc") and the robust
term :math:`\tilde\tau_r` (eq. 12; zero for "lq" and "iapc").

One step, the path a reader can follow:

1. reference sample k (built-in) or the given ``ref``; :math:`\tilde x = x - x_N`, :math:`\xi = -\tilde x`;
2. every ``relinearize_every`` steps: linearise at the measured state (ABA derivatives), discretise,
   update both gains by warm Newton-Kleinman steps until the DARE residual is within
   ``gain_tolerance``, at most ``newton_max_iterations`` of them (scipy's DARE only on the first step
   after a reset; :mod:`riapc.control.gains`), :math:`\Phi = A - BK`;
3. predictions :math:`\Phi^j\tilde x`, j = 0..n_c, for both gains (one batched product per j);
4. robust term: rho update (13)-(16) from the previous step's sensitivities, then (12) (it does
   not depend on alpha);
5. alpha from the LP (11) in closed form (with ``robust_in_constraints`` the LP bounds the torque
   including the robust term, so that RIAPC keeps IAPC's feasibility, as section 5 claims);
6. torque, and the sensitivities the next step's rho update needs.

With ``settings.interpolation`` "lt", "lmt" or "lmt_qp" (IAPC and RIAPC; section 3.3's other
interpolations, ``docs/interpolation.md`` section 7) steps 3 and 5 interpolate the tail too: the
previous step's plan shifted by one sample, re-anchored on the measured state, is predicted with
LQ and ML in one batched product per j, the same rows (11) get one more column, and the weights
come from LM's closed form (LT) or the exact two-variable LP / QP (:mod:`riapc.control.lp2`, LMT);
the applied plan one sample ahead is kept as the next step's tail.  "lm" (the default) never
touches the tail: its arithmetic is the paper's LM step, operation for operation.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from riapc.control import catalogue, interpolation, lp2, robust, tail
from riapc.control.base import ControllerBase, ExternalSample, ReferenceLike
from riapc.control.blas import one_blas_thread
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.control.state import ControllerState, StepInfo
from riapc.errors import ControllerInputError, RiapcError

__all__ = ["Controller", "time_interpolation"]

#: This class in the catalogue's ``implementations`` (the perturbation family, numpy core).
_IMPLEMENTATION = "riapc.control.perturbation:Controller"


class Controller(ControllerBase):
    """One controller of the perturbation family (see the module docstring).

    Parameters
    ----------
    name : str
        A catalogue name (:mod:`riapc.control.catalogue`) implemented by this class; its entry's
        ``interpolates`` and ``robust`` say what it computes.
    model : pinocchio.Model
        The controller's model (nominal; the plant may differ).
    reference : ReferenceLike or None
        The built-in reference (q_d, qd_d, qdd_d, tau_N sampled at h).  ``None`` means every step
        gets an external reference sample.
    settings : ControllerSettings
        ``settings.interpolation`` applies to "iapc" and "riapc"; "lq" and "lq_robust" have no
        interpolation and ignore it (a scenario's settings are shared by all its controllers).

    Attributes
    ----------
    mode : {"lm", "lt", "lmt", "lmt_qp"}
        The interpolation this controller runs ("lm" for "lq" and "lq_robust").
    """

    def __init__(
        self, name: str, model: pin.Model, reference: ReferenceLike | None, settings: ControllerSettings
    ) -> None:
        entry = catalogue.get(name)
        if entry.implementations.get("numpy") != _IMPLEMENTATION:
            raise SettingsError(f"controller: {name!r} is not of the perturbation family; it is one of "
                                f"{[n for n, e in catalogue.CATALOGUE.items() if e.implementations.get('numpy') == _IMPLEMENTATION]}")
        self.name = name
        self.interpolate = entry.interpolates
        self.use_robust = entry.robust
        with_tail = self.interpolate and isinstance(settings, ControllerSettings) and settings.interpolation != "lm"
        self.mode = settings.interpolation if with_tail else "lm"
        super().__init__(model, reference, settings, 2 if self.interpolate else 1)
        n, s = self.n, settings
        # The LP's bounds, tightened by a relative 1e-9 so that an active row's round-off cannot put
        # the commanded torque a few ulps past tau_M (which the plant would count as saturation).
        self._tau_max = np.asarray(s.tau_max) * (1.0 - 1e-9)
        self._dq_max = np.asarray(s.dq_max) * (1.0 - 1e-9)
        self._rw = np.asarray(s.robust_weight)
        self._qad = np.asarray(s.adapt_state_weight)
        self._rad = np.asarray(s.adapt_input_weight)
        self._nc = s.horizon
        # Preallocated workspaces.
        self._x = np.empty(2 * n)
        self._zero_n = np.zeros(n)
        self._X = np.empty((self._nc + 1, self._g, 2 * n, 1))
        m_rows = 2 * (self._nc + 1) * n + 2 * self._nc * n
        self._rows = (np.empty(m_rows), np.empty(m_rows))
        nc1 = self._nc + 1
        self._scales = np.concatenate([np.tile(self._tau_max, 2 * nc1), np.tile(self._dq_max, 2 * self._nc)])
        if self.mode != "lm":  # the tail's workspaces (tail.predict's layout: LQ/ML x [x~, z_T])
            self._XT = np.empty((nc1, 2, 2 * n, 2))
            self._UT = np.empty((nc1, 2, n, 2))
            self._rows_tail = (np.empty((2, m_rows)), np.empty(m_rows))
            self._z_tail = np.empty((2, 2 * n))
            self._V, self._W = np.asarray(s.state_weight), np.asarray(s.input_weight)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state before the first step (rho = rho_start; no tail yet)."""
        super().reset()
        if self.mode != "lm":
            self.state.tail = np.zeros((2, 2 * self.n))

    def set_state(self, state: ControllerState) -> None:
        """Restore a state from :meth:`get_state` (deep-copied in); LT/LMT need its (2, 2n) tail."""
        tail_shape = None if self.mode == "lm" else (2, 2 * self.n)
        have = None if getattr(state, "tail", None) is None else np.shape(state.tail)
        if isinstance(state, ControllerState) and have != tail_shape:
            raise ControllerInputError(f"state: it belongs to a controller of another kind or size (tail {have}, "
                                       f"interpolation {self.mode!r} needs {tail_shape})")
        super().set_state(state)

    def _step(
        self, t0: float, t: float, q: np.ndarray, qd: np.ndarray, ref: ExternalSample | None
    ) -> tuple[np.ndarray, StepInfo]:
        """One step of (6)-(16) (see :meth:`ControllerBase.step` for the interface)."""
        n, nc, s, st = self.n, self._nc, self.settings, self.state
        q = self._check(q, "q", (n,))
        qd = self._check(qd, "qd", (n,))
        q_n, v_n, tau_n, tau_future = self._window(t, ref, nc + 1)
        x = self._x
        x[:n] = q - q_n
        x[n:] = qd - v_n  # x~ = x - x_N ; xi = -x~

        gains = self._update_gains(q, qd, tau_n)
        K = st.K

        if self.mode == "lm":
            # Predictions Phi^j x~ for both gains, j = 0..n_c (LT/LMT: _tail_interpolation).
            X = self._X
            X[0, :, :, 0] = x
            Phi = self._Phi
            for j in range(nc):
                np.matmul(Phi, X[j], out=X[j + 1])
            U = K @ X  # (J, g, n, 1): K Phi^j x~
            u_now = U[0, :, :, 0]
        # Robust term first: it depends on xi and on the previous step only, not on alpha.
        if self.use_robust:
            xi = -x
            rho = st.rho
            if st.have_previous:
                grad = robust.rho_gradient(xi, st.dxi_drho_prev, st.tau_fb_prev, st.dtau_drho_prev, self._qad, self._rad)
                rho = robust.rho_update(rho, grad, s.gamma)
            weight = self._rw if s.robust_surface == "paper" else st.P[0]
            z = robust.surface(xi, weight, n)
            tau_r, sens = robust.robust_torque(rho, z, s.epsilon)
            Bs = st.B @ sens
            if s.rho_sensitivity == "per_second":
                Bs /= s.sample_time
            st.dxi_drho_prev[:] = -Bs
            st.dtau_drho_prev[:] = sens
            st.rho = rho
        else:
            tau_r = self._zero_n

        lam_tail = 0.0
        if self.interpolate:
            # The LP bounds the torque that is applied: with robust_in_constraints the (held)
            # robust torque is part of the predicted torque at every j.
            tau_pred = tau_future + tau_r if (self.use_robust and s.robust_in_constraints) else tau_future
            if self.mode == "lm":
                d, e, _ = interpolation.constraint_rows(
                    tau_pred, U[:, 0, :, 0], U[:, 1, :, 0], X[1:, 0, :n, 0], X[1:, 1, :n, 0],
                    self._tau_max, self._dq_max, out=self._rows,
                )
                res = interpolation.solve_alpha(d, e, self._scales)
                alpha, feasible, violation = res.alpha, res.feasible, res.violation
                tau_s = -((1.0 - alpha) * u_now[0] + alpha * u_now[1])
            else:
                tau_s, alpha, lam_tail, feasible, violation = self._tail_interpolation(x, tau_pred)
        else:
            alpha, feasible, violation = 0.0, True, float("nan")
            tau_s = -u_now[0]

        tau_fb = tau_s + tau_r
        st.tau_fb_prev[:] = tau_fb if s.rho_cost_torque == "feedback" else tau_r
        st.have_previous = True
        st.alpha = alpha
        st.steps += 1
        tau = tau_n + tau_fb
        info = StepInfo(alpha=alpha, rho=st.rho, feasible=feasible, tau_feedback=tau_s, tau_robust=tau_r,
                        tau_nominal=np.array(tau_n, copy=True), violation=violation, exact_gains=gains.exact,
                        gain_iterations=gains.iterations, gain_residual=gains.residual,
                        gain_flagged=gains.flagged, compute_s=time.perf_counter() - t0, lam_tail=lam_tail)
        return tau, info

    def _tail_interpolation(self, x: np.ndarray, tau_pred: np.ndarray) -> tuple[np.ndarray, float, float, bool, float]:
        r"""Steps 3 and 5 with the tail: LT or LMT (``docs/interpolation.md`` section 7).

        Parameters
        ----------
        x : (2n,) ndarray
            :math:`\tilde x_k` [rad | rad/s].
        tau_pred : (n_c+1, n) or (n,) ndarray [N m]
            The torque the rows add the feedback to: tau_N(k+j) (plus the held robust torque).

        Returns
        -------
        tau_s : (n,) ndarray [N m]
            :math:`-(\lambda_{LQ} K_{LQ}\tilde x + \lambda_{ML} K_{ML}\tilde x + \lambda_T u_T(k|k))`.
        alpha : float
            :math:`\lambda_{ML} + \lambda_T`, the distance from LQ.
        lam_tail : float
            :math:`\lambda_T`.
        feasible : bool
        violation : float
            Largest normalised violation of the rows at the weights.
        """
        n, nc, st = self.n, self._nc, self.state
        X, U, (D, e) = self._XT, self._UT, self._rows_tail
        # The tail: the previous plan's components one sample on, z^- = (Phi_LQ x_a, Phi_ML x_b),
        # re-anchored on x~ by giving the innovation e = x~ - (z^-_a + z^-_b) to the ML component
        # (section 3); without a previous plan (first step, reset) it is the ML solution (0, x~).
        z_tail = tail.reanchor(st.tail if st.have_tail else None, x, "ml", out=self._z_tail)
        # Predictions of the plans LQ (x~, 0), ML (0, x~) and T (z_T), j = 0..n_c, on this step's
        # model: u(k+j|k) = -K_LQ Phi_LQ^j x_a - K_ML Phi_ML^j x_b (one batched product per j).
        tail.predict(self._Phi, st.K, x, z_tail, nc, out=(X, U))
        u_lq, u_ml, u_t, q_lq, q_ml, q_t = tail.sequences(X, U, n)
        # The rows of (11) in the weights y = (lambda_ML, lambda_T): D[0] y1 + D[1] y2 <= e
        # (D[0], e: LM's rows exactly; D[1]: the same rows with the tail in ML's place).
        tail.lmt_rows(tau_pred, u_lq, u_ml, u_t, q_lq, q_ml, q_t, self._tau_max, self._dq_max, out=(D, e))
        if self.mode == "lt":  # u = (1 - beta) u_LQ + beta u_T: LM's closed form on the tail's column
            r = interpolation.solve_alpha(D[1], e, self._scales)
            lam, feasible, violation = (1.0 - r.alpha, 0.0, r.alpha), r.feasible, r.violation
        else:  # LMT: min lambda_ML + lambda_T (LP), or min J(lambda) of the cost (1) ("lmt_qp")
            M = self._cost_hessian(x, z_tail) if self.mode == "lmt_qp" else None
            w = lp2.solve_weights(D, e, self._scales, M=M)
            lam, feasible, violation = (w.lam_lq, w.lam_ml, w.lam_tail), w.feasible, w.violation
        tau_s = -(lam[0] * u_lq[0] + lam[1] * u_ml[0] + lam[2] * u_t[0])
        # The applied plan lambda_LQ LQ + lambda_ML ML + lambda_T T one sample ahead (X[1], no
        # product): the next step's tail.
        tail.advance(X[1], lam, out=st.tail)
        st.have_tail = True
        return tau_s, lam[1] + lam[2], lam[2], feasible, violation

    def _cost_hessian(self, x: np.ndarray, z_tail: np.ndarray) -> np.ndarray | None:
        """M of J = H00 + y^T M y, the cost (1) of the weights (``docs/interpolation.md`` 5.2 (b)).

        S (the plans' cost blocks) is recomputed every step from this step's closed loops; None
        (the LP objective for this step) when a closed loop is not Schur stable, so S does not exist.
        """
        st = self.state
        try:
            S, st.cost_doublings = tail.plan_cost(self._Phi, st.K, self._V, self._W,
                                                  min_iter=max(st.cost_doublings - 1, 0))
        except RiapcError:
            return None
        return tail.weights_hessian(tail.plan_gram(st.P[0], S, x, z_tail))[0]


def time_interpolation(
    model: pin.Model,
    reference: ReferenceLike,
    t: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    modes: tuple[str, ...] = ("lm", "lmt"),
    name: str = "riapc",
    settings: ControllerSettings | None = None,
) -> dict:
    """Per-step cost of the numpy step for each interpolation mode, in one run (for ``riapc bench``).

    One numpy :class:`Controller` per mode is stepped on the *same* recorded states, interleaved
    (step k of every mode before step k+1 of any), all under one BLAS thread, so that machine noise
    falls on every mode alike.  Each ``step`` is timed with ``perf_counter``; step 0 (the exact
    DAREs) is left out.  "Active" steps are those where LM's alpha > 0 (LQ infeasible: the solver
    does real work).

    Parameters
    ----------
    model : pinocchio.Model
    reference : ReferenceLike
        The built-in reference the states follow.
    t : (N,) ndarray [s]
    q, qd : (N, n) ndarray [rad], [rad/s]
        Recorded measured states (e.g. a closed loop through a disturbance).
    modes : tuple of str
        Values of ``ControllerSettings.interpolation``; "lm" is added when missing (the base).
    name : {"iapc", "riapc"}
    settings : ControllerSettings, optional
        Base settings (default: the paper's); ``core`` and ``interpolation`` are set here.

    Returns
    -------
    dict
        ``{"controller", "horizon", "steps", "active_steps", "modes": {mode: {"median_us",
        "median_active_us", "median_inactive_us", "p99_us", "max_us", "infeasible_steps"}},
        "ratio": {mode: median / LM's median}, "ratio_active": {mode: the same on active steps}}``.
    """
    base = (settings or ControllerSettings()).replace(core="numpy", interpolation="lm")
    modes = ("lm",) + tuple(m for m in modes if m != "lm")
    ctrls = {m: Controller(name, model, reference, base.replace(interpolation=m)) for m in modes}
    times = {m: np.empty(len(t)) for m in modes}
    infeasible = dict.fromkeys(modes, 0)
    active = np.zeros(len(t), dtype=bool)
    clock = time.perf_counter
    with one_blas_thread():
        for k in range(len(t)):
            tk, qk, qdk = float(t[k]), q[k], qd[k]
            for m, c in ctrls.items():
                tic = clock()
                _, info = c.step(tk, qk, qdk)
                times[m][k] = clock() - tic
                infeasible[m] += not info.feasible
                if m == "lm":
                    active[k] = info.alpha > 0.0
    sel = slice(1, None)  # step 0 solves the DAREs exactly (start-up)
    act, us = active[sel], {m: v[sel] * 1e6 for m, v in times.items()}

    def med(v: np.ndarray) -> float | None:
        return float(np.median(v)) if v.size else None

    out_modes = {m: {"median_us": med(v), "median_active_us": med(v[act]), "median_inactive_us": med(v[~act]),
                     "p99_us": float(np.percentile(v, 99)), "max_us": float(v.max()), "infeasible_steps": infeasible[m]}
                 for m, v in us.items()}
    lm = out_modes["lm"]
    return {
        "controller": name, "horizon": base.horizon, "steps": int(act.size), "active_steps": int(act.sum()),
        "modes": out_modes,
        "ratio": {m: v["median_us"] / lm["median_us"] for m, v in out_modes.items()},
        "ratio_active": {m: (v["median_active_us"] / lm["median_active_us"] if act.any() else None)
                         for m, v in out_modes.items()},
    }
