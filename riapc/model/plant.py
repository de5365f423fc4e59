"""The "true" robot: rigid-body dynamics integrated with classical RK4 under zero-order-hold torque.

The plant is pure numerics (Pinocchio + NumPy); the FMU adapter ``fmu_src/puma560_plant_slave.py`` only
reads inputs, calls :meth:`Plant.step` and writes outputs.  Its settings, disturbances and state
are in :mod:`riapc.model.plant_settings` (re-exported here).

Conventions
-----------
* State ``x = [q; v]`` (``nq == nv``, revolute/prismatic joints only), SI units.
* The actuator torque is held constant over a communication step (zero-order hold) and clipped
  to ``[-tau_max, tau_max]`` *before* anything else; friction is subtracted inside the derivative:
  ``M(q) a + h(q, v) = tau_applied - tau_f(v)``.
* Time handling of disturbances (``tol = 1e-9 h`` absorbs the round-off of accumulated time):

  - one-shot events (``"position_jump"``, ``"velocity_kick"``) fire at the first step whose
    interval ``[t, t + h)`` contains (or has passed) their ``time``; the jump is applied to the
    state at the *start* of that step, before integration;
  - ``"torque_pulse"`` is sampled at the start of each step: it is added during the whole step when
    ``time <= t < time + duration``;
  - ``"sensor_offset"`` is evaluated by :meth:`Plant.measure` at the current plant time ``t``:
    ``time <= t < time + duration``.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
import pinocchio as pin

from riapc.errors import PlantError, PlantStepError
from riapc.model import robots
from riapc.model.plant_settings import (_ONE_SHOT, DISTURBANCE_KINDS, MAX_STEP, MAX_SUBSTEPS, Disturbance,
                                        PlantSettings, PlantState, _finite_vector)

__all__ = [
    "MAX_STEP",
    "MAX_SUBSTEPS",
    "PlantStepError",
    "DISTURBANCE_KINDS",
    "Disturbance",
    "Plant",
    "PlantError",
    "PlantSettings",
    "PlantState",
]


class Plant:
    """Forward dynamics of ``model`` (``pin.aba``) integrated with RK4 under zero-order-hold torque.

    Parameters
    ----------
    model : pinocchio.Model
        The true robot (e.g. :func:`riapc.model.robots.perturbed`), ``nq == nv == n``, with an ``"ee"``
        frame for :attr:`ee_pos` (optional).
    settings : PlantSettings
        ``tau_max`` must have ``n`` entries; so must every disturbance's ``size``.
    q0 : (n,) array_like
        Initial joint positions [rad].
    v0 : (n,) array_like
        Initial joint velocities [rad/s].

    Raises
    ------
    PlantError
        Wrong shapes, non-finite values, friction=True on a robot that is not a 6-joint arm.

    Examples
    --------
    The PUMA-560 held by its gravity torque stays where it is:

    >>> import numpy as np, pinocchio as pin
    >>> from riapc.model import robots
    >>> from riapc.model.plant import Plant, PlantSettings
    >>> model = robots.puma560()
    >>> q0 = np.array([0.0, 0.8, -0.8, 0.0, 0.5, 0.0])
    >>> plant = Plant(model, PlantSettings(tau_max=robots.PUMA560_TAU_MAX), q0, np.zeros(6))
    >>> g = pin.computeGeneralizedGravity(model, model.createData(), q0)
    >>> for _ in range(100):
    ...     plant.step(g, 0.001)
    >>> bool(np.abs(plant.q - q0).max() < 1e-9), round(plant.t, 6)
    (True, 0.1)
    """

    def __init__(self, model: pin.Model, settings: PlantSettings, q0: np.ndarray, v0: np.ndarray) -> None:
        if not isinstance(model, pin.Model):
            raise PlantError(f"model: expected a pinocchio.Model, got {type(model).__name__}")
        if not isinstance(settings, PlantSettings):
            raise PlantError(f"settings: expected a PlantSettings, got {type(settings).__name__}")
        if model.nq != model.nv:
            raise PlantError(f"model: only nq == nv is supported, got nq={model.nq}, nv={model.nv}")
        n = model.nv
        self.model = model
        self.data = model.createData()
        self.settings = settings
        self.n = n
        if settings.tau_max.shape != (n,):
            raise PlantError(f"settings.tau_max: expected shape ({n},), got {settings.tau_max.shape}")
        for i, d in enumerate(settings.disturbances):
            if d.size.shape != (n,):
                raise PlantError(f"settings.disturbances[{i}].size: expected shape ({n},), got {d.size.shape}")
        if settings.friction is True or (isinstance(settings.friction, np.bool_) and bool(settings.friction)):
            if n != 6:
                raise PlantError(f"settings.friction: PUMA560_FRICTION needs 6 joints, the model has {n}")
            self._friction: robots.Friction | None = robots.PUMA560_FRICTION
        elif isinstance(settings.friction, robots.Friction):
            for fld in ("viscous", "coulomb_pos", "coulomb_neg"):
                if np.shape(getattr(settings.friction, fld)) != (n,):
                    raise PlantError(f"settings.friction.{fld}: expected shape ({n},)")
            self._friction = settings.friction
        else:
            self._friction = None
        if self._friction is not None:
            self._fv = np.asarray(self._friction.viscous, float)
            self._fcp = np.asarray(self._friction.coulomb_pos, float)
            self._fcn = np.asarray(self._friction.coulomb_neg, float)
            self._fcn_neg = -self._fcn
            self._band = settings.coulomb_band
            self._r = np.zeros(n)
        self._q0 = _finite_vector(q0, "q0", n)
        self._v0 = _finite_vector(v0, "v0", n)
        self._tau_max = settings.tau_max
        self._neg_tau_max = -settings.tau_max
        self._events = settings.disturbances
        self._ee = model.getFrameId("ee") if model.existFrame("ee") else None
        # Work arrays (no per-step allocation beyond what pin.aba returns).
        self._tau = np.zeros(n)
        self._tq = np.zeros(n)
        self._qs = np.zeros(n)
        self._vs = np.zeros(n)
        self._dq = np.zeros(n)
        self._dv = np.zeros(n)
        self.state = self._initial_state()
        self._keep = self._initial_state()

    # ------------------------------------------------------------------ state
    def _initial_state(self) -> PlantState:
        return PlantState(
            0.0, self._q0.copy(), self._v0.copy(), np.zeros(len(self._events), bool), np.zeros(self.n), False
        )

    def reset(self) -> None:
        """Back to ``t = 0``, ``q0``, ``v0``, no disturbance fired."""
        self.state = self._initial_state()

    def get_state(self) -> PlantState:
        """A copy of the complete state."""
        return self.state.copy()

    def set_state(self, state: PlantState) -> None:
        """Restore a state from :meth:`get_state` (copied in; shapes checked)."""
        check_state(state, self.n, len(self._events))
        self.state = state.copy()

    @property
    def t(self) -> float:
        """Plant time [s]."""
        return self.state.t

    @t.setter
    def t(self, value: float) -> None:
        self.state.t = check_time(value)

    # ---------------------------------------------------------------- outputs
    @property
    def q(self) -> np.ndarray:
        """(n,) true joint positions [rad] (copy)."""
        return self.state.q.copy()

    @property
    def v(self) -> np.ndarray:
        """(n,) true joint velocities [rad/s] (copy)."""
        return self.state.v.copy()

    @property
    def tau_applied(self) -> np.ndarray:
        """(n,) torque applied during the last step: clipped input + torque pulses [N m] (copy)."""
        return self.state.tau_applied.copy()

    @property
    def friction(self) -> robots.Friction | None:
        """The friction table the dynamics subtract (``None``: frictionless)."""
        return self._friction

    @property
    def saturated(self) -> bool:
        """Whether the last step's input was clipped on any joint."""
        return bool(self.state.saturated)

    @property
    def ee_pos(self) -> np.ndarray:
        """(3,) position of frame ``"ee"`` in the world at the true ``q`` [m]."""
        if self._ee is None:
            raise PlantError("ee_pos: the model has no 'ee' frame")
        pin.framesForwardKinematics(self.model, self.data, self.state.q)
        oMee = self.data.oMf[self._ee]
        return oMee.translation.copy()

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """What the sensors read now.

        Returns
        -------
        q : (n,) ndarray [rad]
            True positions plus every active ``"sensor_offset"``.
        qd : (n,) ndarray [rad/s]
            True velocities.
        """
        s = self.state
        q = s.q.copy()
        for d in self._events:
            if d.kind == "sensor_offset" and d.time - 1e-12 <= s.t < d.time + d.duration - 1e-12:
                q += d.size
        return q, s.v.copy()

    # --------------------------------------------------------------- dynamics
    def _accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        if self._friction is None:
            return pin.aba(self.model, self.data, q, v, tau)
        tq, r = self._tq, self._r
        if self._band > 0.0:
            # Coulomb: Tc+ min(v/band, 1) for v > 0, Tc- min(-v/band, 1) for v < 0.
            np.multiply(v, 1.0 / self._band, out=r)
            np.clip(r, -1.0, 1.0, out=r)
            np.multiply(np.where(r > 0.0, self._fcp, self._fcn_neg), r, out=tq)
        else:
            np.copyto(tq, np.where(v > 0.0, self._fcp, np.where(v < 0.0, self._fcn, 0.0)))
        tq += self._fv * v
        np.subtract(tau, tq, out=tq)
        return pin.aba(self.model, self.data, q, v, tq)

    def step(self, tau: np.ndarray, h: float) -> None:
        """Integrate ``[t, t + h]`` under the zero-order-hold torque ``tau``.

        Parameters
        ----------
        tau : (n,) array_like
            Commanded actuator torque [N m]; clipped to ``+-tau_max``.
        h : float
            Communication step [s] (> 0), split into ``settings.substeps`` RK4 steps.

        Raises
        ------
        PlantError
            ``tau`` of the wrong shape or not finite, ``h`` not finite or <= 0 or over
            :data:`MAX_STEP` s.
        PlantStepError
            The integration gave a non-finite state (the step size or the torque is far past what
            the integrator can follow); the state is left exactly as it was before the call.
        """
        n = self.n
        u = self._tau
        copy_tau(u, tau)
        h = float(h)
        check_step_inputs(u, h)
        s = self.state
        t0 = s.t
        # All-or-nothing: what the step changes, kept until the result is known to be finite.
        keep = self._keep
        np.copyto(keep.q, s.q)
        np.copyto(keep.v, s.v)
        np.copyto(keep.fired, s.fired)
        np.copyto(keep.tau_applied, s.tau_applied)
        keep.saturated = s.saturated
        tol = 1e-9 * h
        # Saturation first.
        saturated = bool((u > self._tau_max).any() or (u < self._neg_tau_max).any())
        np.clip(u, self._neg_tau_max, self._tau_max, out=u)
        # Disturbances active in this step.
        for i, d in enumerate(self._events):
            if d.kind in _ONE_SHOT:
                if not s.fired[i] and d.time < t0 + h - tol:
                    if d.kind == "position_jump":
                        s.q += d.size
                    else:
                        s.v += d.size
                    s.fired[i] = True
            elif d.kind == "torque_pulse" and d.time - tol <= t0 < d.time + d.duration - tol:
                u += d.size
        s.tau_applied[:] = u
        s.saturated = saturated

        m = self.settings.substeps
        hs = h / m
        q, v = s.q, s.v
        qs, vs, dq, dv = self._qs, self._vs, self._dq, self._dv
        for _ in range(m):
            # k1
            a = self._accel(q, v, u)
            np.copyto(dq, v)
            np.copyto(dv, a)
            # k2
            np.multiply(v, 0.5 * hs, out=qs)
            qs += q
            np.multiply(a, 0.5 * hs, out=vs)
            vs += v
            a = self._accel(qs, vs, u)
            dq += 2.0 * vs
            dv += 2.0 * a
            # k3
            np.multiply(vs, 0.5 * hs, out=qs)
            qs += q
            np.multiply(a, 0.5 * hs, out=vs)
            vs += v
            a = self._accel(qs, vs, u)
            dq += 2.0 * vs
            dv += 2.0 * a
            # k4
            np.multiply(vs, hs, out=qs)
            qs += q
            np.multiply(a, hs, out=vs)
            vs += v
            a = self._accel(qs, vs, u)
            dq += vs
            dv += a
            q += (hs / 6.0) * dq
            v += (hs / 6.0) * dv
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            np.copyto(s.q, keep.q)
            np.copyto(s.v, keep.v)
            np.copyto(s.fired, keep.fired)
            np.copyto(s.tau_applied, keep.tau_applied)
            s.saturated = keep.saturated
            raise PlantStepError(
                f"step [{t0:g}, {t0 + h:g}] s: the integration gave a non-finite state (h = {h:g} s over "
                f"{m} RK4 sub-steps is too long for this torque and state); the state was kept"
            )
        s.t = t0 + h

    def run(self, taus: Iterable[np.ndarray], h: float) -> np.ndarray:
        """Convenience: step through ``taus``, return the (N+1, 2n) trajectory ``[q, v]``."""
        out = [np.concatenate([self.state.q, self.state.v])]
        for tau in taus:
            self.step(tau, h)
            out.append(np.concatenate([self.state.q, self.state.v]))
        return np.array(out)


# ----------------------------------------------------------- shared checks
# The checks and messages of Plant, used as they are by riapc.model.native_plant.NativePlant.


def check_state(state: PlantState, n: int, events: int) -> None:
    """Refuse (PlantError) what is not a :class:`PlantState` of ``n`` joints and ``events`` disturbances."""
    if not isinstance(state, PlantState):
        raise PlantError(f"state: expected a PlantState, got {type(state).__name__}")
    for name, shape in (("q", (n,)), ("v", (n,)), ("tau_applied", (n,)), ("fired", (events,))):
        if np.shape(getattr(state, name)) != shape:
            raise PlantError(f"state.{name}: expected shape {shape}, got {np.shape(getattr(state, name))}")


def check_time(value: float) -> float:
    """``value`` as a float; PlantError when it is not finite."""
    value = float(value)
    if not math.isfinite(value):
        raise PlantError(f"t: must be finite, got {value}")
    return value


def copy_tau(u: np.ndarray, tau: np.ndarray) -> None:
    """Copy ``tau`` into the (n,) buffer ``u``; PlantError when its shape does not fit."""
    try:
        u[:] = tau
    except (ValueError, TypeError) as exc:
        raise PlantError(f"tau: expected shape ({len(u)},), got {np.shape(tau)}") from exc


def check_step_inputs(u: np.ndarray, h: float) -> None:
    """PlantError unless every torque of ``u`` is finite and ``0 < h <= MAX_STEP``."""
    if not np.isfinite(u).all():
        raise PlantError(f"tau: every value must be finite, got {u.tolist()}")
    if not (math.isfinite(h) and 0.0 < h <= MAX_STEP):
        raise PlantError(f"h: step must be finite, > 0 and <= {MAX_STEP:g} s, got {h}")
