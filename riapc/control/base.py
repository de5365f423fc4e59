"""What every controller of riapc shares: input checks, the reference window, the gains, the state.

:class:`ControllerBase` is the base of :class:`riapc.control.perturbation.Controller` (LQ,
LQ+robust, IAPC, RIAPC) and :class:`riapc.control.qp_mpc.QPMPCController`.  A subclass writes only
its ``step``; every controller has the interface of :class:`ControllerLike`.
"""

from __future__ import annotations

import math
import time
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from riapc.control import schedule
from riapc.control.blas import one_blas_thread
from riapc.control.gains import GainReport, GainUpdater
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.control.state import ControllerState, StepInfo
from riapc.errors import ControllerInputError

__all__ = ["ReferenceLike", "ControllerLike", "ControllerBase"]

ExternalSample = tuple[np.ndarray, np.ndarray, np.ndarray]


class ReferenceLike(Protocol):
    """What a controller needs of a reference (see :class:`riapc.model.trajectory.Reference`)."""

    h: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray

    def index(self, t: float) -> int: ...


class ControllerLike(Protocol):
    """The interface of every controller (what the closed loop and the FMU adapter call)."""

    name: str
    settings: ControllerSettings
    state: ControllerState

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, ref: ExternalSample | None = None) -> tuple[np.ndarray, StepInfo]: ...

    def reset(self) -> None: ...

    def get_state(self) -> ControllerState: ...

    def set_state(self, state: ControllerState) -> None: ...


class ControllerBase:
    """Shared part of every controller (see the module docstring).

    A subclass implements ``_step(t0, t, q, qd, ref) -> (tau, info)``; :meth:`step` runs it with BLAS
    pinned to one thread (:func:`riapc.control.blas.one_blas_thread`); ``t0`` is the entry time.

    Parameters
    ----------
    model : pinocchio.Model
        The controller's model (nominal; the plant may differ).
    reference : ReferenceLike or None
        The built-in reference (q_d, qd_d, qdd_d, tau_N sampled at h).  ``None`` means every step
        gets an external reference sample.
    settings : ControllerSettings
    g : {1, 2}
        Number of gains the controller keeps: 1 = [LQ], 2 = [LQ, ML].
    """

    name: str = ""
    #: The controller reads P_LQ (qp_mpc's terminal cost): a "reference" table keeps it.
    _needs_P: bool = False
    #: The numpy step reads the "reference" table computed here (the native core computes its own).
    _tabulates: bool = True

    @classmethod
    def build(cls, name: str, model: pin.Model, reference: ReferenceLike | None,
              settings: ControllerSettings) -> "ControllerBase":
        """The controller ``name`` of the catalogue (:mod:`riapc.control.catalogue`) on this class;
        a class that implements one controller only overrides it to drop ``name``."""
        return cls(name, model, reference, settings)  # type: ignore[call-arg]

    def __init__(self, model: pin.Model, reference: ReferenceLike | None, settings: ControllerSettings, g: int) -> None:
        if not isinstance(settings, ControllerSettings):
            raise TypeError(f"settings: expected ControllerSettings, got {type(settings).__name__}")
        n = model.nv
        settings.check_joints(n)
        if reference is not None:
            if reference.q.shape[1] != n:
                raise SettingsError(f"reference: has {reference.q.shape[1]} joints, model has {n}")
            if abs(reference.h - settings.sample_time) > 1e-12:
                raise SettingsError(
                    f"sample_time: {settings.sample_time} s differs from the reference's h = {reference.h} s"
                )
        self.model = model
        self.data = model.createData()
        self.reference = reference
        self.settings = settings
        self.n = n
        self._g = g
        self._gains = GainUpdater(model, settings, g)
        # linearization = "reference": the table along the reference, computed (or read from the
        # cache) once; the step reads row k (riapc.control.schedule).
        self._schedule = None
        self._precomputation: dict[str, Any] | None = None
        if settings.linearization == "reference" and self._tabulates:
            keep_P = self._needs_P or settings.robust_surface == "riccati"
            tic = time.perf_counter()
            self._schedule, cached = schedule.table(model, reference, settings, g, keep_P, with_hit=True)
            N = len(self._schedule.residual)
            self._precomputation = {"seconds": time.perf_counter() - tic, "threads": 1, "cached": cached, "steps": N,
                                    "bytes": self._schedule.nbytes, "bytes_per_step": self._schedule.nbytes / N}
        self._k = 0
        self.state = ControllerState()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state before the first step (rho = rho_start)."""
        n, g = self.n, self._g
        self.state = ControllerState(
            rho=self.settings.rho_start,
            tau_fb_prev=np.zeros(n),
            dxi_drho_prev=np.zeros(2 * n),
            dtau_drho_prev=np.zeros(n),
            P=np.zeros((g, 2 * n, 2 * n)),
            K=np.zeros((g, n, 2 * n)),
            A=np.zeros((2 * n, 2 * n)),
            B=np.zeros((2 * n, n)),
        )
        self._Phi = np.zeros((g, 2 * n, 2 * n))

    def get_state(self) -> ControllerState:
        """A deep copy of the complete mutable state."""
        return self.state.copy()

    def set_state(self, state: ControllerState) -> None:
        """Restore a state from :meth:`get_state` (deep-copied in)."""
        if not isinstance(state, ControllerState):
            raise TypeError(f"state: expected ControllerState, got {type(state).__name__}")
        if state.K is None or state.K.shape != self.state.K.shape:
            raise ControllerInputError("state: it belongs to a controller of another kind or size")
        self.state = state.copy()
        st = self.state
        self._Phi[:] = st.A - st.B @ st.K

    # ------------------------------------------------------------------ step
    def step(
        self, t: float, q: np.ndarray, qd: np.ndarray, ref: ExternalSample | None = None
    ) -> tuple[np.ndarray, StepInfo]:
        """One control step at time ``t``.

        Parameters
        ----------
        t : float
            Time [s] (selects the built-in reference sample ``reference.index(t)``).
        q : (n,) ndarray [rad]
            Measured positions.
        qd : (n,) ndarray [rad/s]
            Measured velocities.
        ref : tuple of three (n,) ndarrays, optional
            External reference sample ``(q_ref [rad], qd_ref [rad/s], qdd_ref [rad/s^2])``; its
            nominal torque is computed by RNEA on the controller's model and used for every j.

        Returns
        -------
        tau : (n,) ndarray [N m]
            The commanded torque (not saturated: the actuator does that).
        info : StepInfo
            ``compute_s`` is the wall time of the step from entry to the torque (the BLAS pin included).
        """
        t0 = time.perf_counter()
        with one_blas_thread():
            return self._step(t0, t, q, qd, ref)

    def _step(
        self, t0: float, t: float, q: np.ndarray, qd: np.ndarray, ref: ExternalSample | None
    ) -> tuple[np.ndarray, StepInfo]:
        """The controller's step; ``t0`` = ``time.perf_counter()`` at entry (for ``compute_s``)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ gains
    def update_model(self, q: np.ndarray, v: np.ndarray, tau_n: np.ndarray) -> GainReport:
        """Linearise at (q [rad], v [rad/s], tau_n [N m]) and update the gains (steps 3-5).

        See :meth:`riapc.control.gains.GainUpdater.update` (the bounded step).
        """
        return self._gains.update(self.state, q, v, tau_n, self._Phi)

    def _update_gains(self, q: np.ndarray, v: np.ndarray, tau_n: np.ndarray) -> GainReport:
        """:meth:`update_model` every ``relinearize_every`` steps; otherwise the held gains' report
        (0 iterations, their residual and flag).  With ``linearization = "reference"``: row k of the
        table (k = the reference sample of this step, :meth:`_window`) every step."""
        st = self.state
        if self._schedule is not None:
            return self._read_row(self._k)
        if st.steps % self.settings.relinearize_every == 0:
            return self.update_model(q, v, tau_n)
        return GainReport(False, 0, st.gain_residual, st.gain_flagged)

    def _read_row(self, k: int) -> GainReport:
        """Row k of the "reference" table into the state (A, B, K; P_LQ when kept) and Phi = A - B K
        (the update's own expression)."""
        sc, st = self._schedule, self.state
        st.A[:] = sc.A[k]
        st.B[:] = sc.B[k]
        st.K[:] = sc.K[k]
        if sc.P is not None:
            st.P[0] = sc.P[k]
        np.subtract(st.A, st.B @ st.K, out=self._Phi)
        res, flagged = float(sc.residual[k]), bool(sc.flagged[k])
        st.gain_residual, st.gain_flagged = res, flagged
        st.flagged_updates += flagged
        return GainReport(False, 0, res, flagged)

    def precomputation(self) -> dict[str, Any] | None:
        """The "reference" table's cost: wall ``seconds`` (computed, or read from the cache: ``cached``),
        ``threads``, ``steps`` (rows), ``bytes`` and ``bytes_per_step``; None with "state"."""
        return None if self._precomputation is None else dict(self._precomputation)

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(K_LQ, K_ML or None) of the last linearisation, each (n, 2n)."""
        K = self.state.K
        return K[0].copy(), (K[1].copy() if self._g > 1 else None)

    @property
    def model_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of the last linearisation."""
        return self.state.A.copy(), self.state.B.copy()

    # ------------------------------------------------------------------ inputs
    def _check(self, value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
        """``value`` as a float array of ``shape`` with finite entries, else :class:`ControllerInputError`."""
        arr = np.asarray(value, dtype=float)
        if arr.shape != shape:
            raise ControllerInputError(f"{name}: expected shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ControllerInputError(f"{name}: non-finite value {arr.tolist()}")
        return arr

    def _sample(self, t: Any) -> int:
        """The reference sample of time ``t``; outside the reference is an error, never a clip."""
        ref = self.reference
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise ControllerInputError(f"t: expected a time in seconds, got {t!r}") from None
        t0 = float(ref.t[0]) if hasattr(ref, "t") else 0.0
        t1 = t0 + (len(ref.q) - 1) * ref.h
        if not (math.isfinite(t) and t0 - 0.5 * ref.h <= t <= t1 + 0.5 * ref.h):
            raise ControllerInputError(f"t: {t!r} s is outside the reference [{t0:g}, {t1:g}] s")
        return ref.index(t)

    def _window(
        self, t: float, ref: ExternalSample | None, length: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The reference at time ``t``: ``(q_N [rad], v_N [rad/s], tau_N [N m], tau_future [N m])``.

        ``tau_future`` is ``(length, n)``: tau_N(k+j), j = 0..length-1, the last sample repeated past
        the reference's end, when the reference is built in and ``settings.lookahead``; otherwise
        the ``(n,)`` tau_N(k) (the same for every j).  An external sample ``ref = (q_ref [rad],
        qd_ref [rad/s], qdd_ref [rad/s^2])`` gets its nominal torque by RNEA on the controller's model.
        """
        n = self.n
        if ref is None:
            if self.reference is None:
                raise ControllerInputError("ref: this controller has no built-in reference; pass ref=(q, qd, qdd)")
            k = self._k = self._sample(t)
            q_n, v_n = self.reference.q[k], self.reference.qd[k]
            tau_n = self.reference.tau[k]
            if not self.settings.lookahead:
                return q_n, v_n, tau_n, tau_n
            tau_future = self.reference.tau[k : k + length]
            if tau_future.shape[0] < length:
                tau_future = np.concatenate([tau_future, np.repeat(tau_future[-1:], length - tau_future.shape[0], 0)])
            return q_n, v_n, tau_n, tau_future
        if self._schedule is not None:
            raise ControllerInputError("ref: linearization = 'reference' reads its gains along the built-in reference; "
                                       "an external reference sample needs linearization = 'state'")
        if len(ref) != 3:
            raise ControllerInputError("ref: expected (q_ref, qd_ref, qdd_ref)")
        q_n = self._check(ref[0], "q_ref", (n,))
        v_n = self._check(ref[1], "qd_ref", (n,))
        a_n = self._check(ref[2], "qdd_ref", (n,))
        tau_n = pin.rnea(self.model, self.data, q_n, v_n, a_n).copy()
        return q_n, v_n, tau_n, tau_n
