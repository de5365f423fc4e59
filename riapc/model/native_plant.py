"""The true robot of :mod:`riapc.model.plant`, stepped by compiled code: :class:`NativePlant`.

The native plant FMU's C++ plant (``native/fmu/src/plant.cpp``: RK4 around Pinocchio's ABA, the
saturation, friction and disturbances of :class:`~riapc.model.plant.Plant`, operation for operation)
is compiled into ``riapc._native`` from the same source as ``riapc._native.Plant``.  This module gives
it the interface of :class:`~riapc.model.plant.Plant` (which stays the readable reference): the same
constructor and checks, the same errors and messages, the same numbers to the bit
(``tests/test_native_plant.py``).  The pythonfmu plant slave (``fmu_src/puma560_plant_slave.py``)
steps it; one step costs a few microseconds of Python instead of ~140 µs.

Differences from :class:`~riapc.model.plant.Plant`: :attr:`NativePlant.state` is a copy (assign a
:class:`~riapc.model.plant.PlantState` to it, or use :meth:`NativePlant.set_state`), and
:meth:`NativePlant.publish` writes every output of the plant FMU in one call.
"""

from __future__ import annotations

import atexit
import weakref
from typing import Iterable

import numpy as np
import pinocchio as pin

from riapc.control import native
from riapc.errors import PlantError, PlantStepError
from riapc.model.plant import (MAX_STEP, MAX_SUBSTEPS, Plant, PlantSettings, PlantState, check_state, check_step_inputs,
                               check_time, copy_tau)

__all__ = ["NativePlant", "available"]


def available() -> bool:
    """True when ``riapc._native`` is built (and matches the running Pinocchio): :class:`NativePlant` works."""
    return native.available()


class NativePlant:
    """:class:`riapc.model.plant.Plant` in C++ (``riapc._native.Plant``): same parameters, checks and numbers.

    Parameters
    ----------
    model : pinocchio.Model
        The true robot, ``nq == nv == n``, revolute or prismatic joints (what
        :func:`riapc.control.native.model_text` writes), optionally with an ``"ee"`` frame.
    settings : PlantSettings
        As for :class:`~riapc.model.plant.Plant`.
    q0, v0 : (n,) array_like
        Initial joint positions [rad] and velocities [rad/s].

    Raises
    ------
    PlantError
        Whatever :class:`~riapc.model.plant.Plant` refuses, with its message.
    RobotError
        A joint type the compiled code does not implement.
    riapc.control.native.NativeCoreError
        ``riapc._native`` is not built.

    Examples
    --------
    >>> import numpy as np
    >>> from riapc.model import robots
    >>> from riapc.model.plant import Plant, PlantSettings
    >>> model, q0 = robots.puma560(), np.array([0.0, 0.8, -0.8, 0.0, 0.5, 0.0])
    >>> settings = PlantSettings(tau_max=robots.PUMA560_TAU_MAX, friction=True)
    >>> a, b = Plant(model, settings, q0, np.zeros(6)), NativePlant(model, settings, q0, np.zeros(6))
    >>> for k in range(10):
    ...     a.step(np.full(6, 5.0), 0.001); b.step(np.full(6, 5.0), 0.001)
    >>> bool(np.array_equal(a.q, b.q) and np.array_equal(a.v, b.v)), round(b.t, 6)
    (True, 0.01)
    """

    def __init__(self, model: pin.Model, settings: PlantSettings, q0: np.ndarray, v0: np.ndarray) -> None:
        ref = Plant(model, settings, q0, v0)  # every check and message of the reference plant
        core = native._require()
        fr = ref.friction
        tables = [[], [], []] if fr is None else [np.asarray(getattr(fr, f), float).tolist()
                                                  for f in ("viscous", "coulomb_pos", "coulomb_neg")]  # fmt: skip
        ev = settings.disturbances
        text = native.model_text(model)
        self._core = core.Plant(
            text, settings.tau_max.tolist(), *tables, settings.coulomb_band, settings.substeps,
            [d.time for d in ev], [d.kind for d in ev], [d.size.tolist() for d in ev], [d.duration for d in ev],
            ref.q.tolist(), ref.v.tolist(), MAX_SUBSTEPS, MAX_STEP,
        )  # fmt: skip
        self.model = model
        self.settings = settings
        self.n = ref.n
        self._u = np.zeros(self.n)
        self._events = len(ev)
        _LIVE.add(self)

    def release(self) -> None:
        """Destroy the C++ plant now (done for every live plant at interpreter exit); unusable after."""
        self._core = None

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to ``t = 0``, ``q0``, ``v0``, no disturbance fired."""
        self._core.reset()

    def get_state(self) -> PlantState:
        """A copy of the complete state."""
        c = self._core
        return PlantState(c.t, c.q, c.v, np.array(c.fired, bool).reshape(-1), c.tau_applied, c.saturated)

    def set_state(self, state: PlantState) -> None:
        """Restore a state from :meth:`get_state` (copied in; shapes checked)."""
        check_state(state, self.n, self._events)
        self._core.set_state(float(state.t), np.asarray(state.q, float).tolist(), np.asarray(state.v, float).tolist(),
                             [bool(b) for b in state.fired], np.asarray(state.tau_applied, float).tolist(),
                             bool(state.saturated))  # fmt: skip

    @property
    def state(self) -> PlantState:
        """A copy of the complete state (:meth:`get_state`); assigning one restores it (:meth:`set_state`)."""
        return self.get_state()

    @state.setter
    def state(self, value: PlantState) -> None:
        self.set_state(value)

    @property
    def t(self) -> float:
        """Plant time [s]."""
        return self._core.t

    @t.setter
    def t(self, value: float) -> None:
        self._core.t = check_time(value)

    # ---------------------------------------------------------------- outputs
    @property
    def q(self) -> np.ndarray:
        """(n,) true joint positions [rad] (copy)."""
        return self._core.q

    @property
    def v(self) -> np.ndarray:
        """(n,) true joint velocities [rad/s] (copy)."""
        return self._core.v

    @property
    def tau_applied(self) -> np.ndarray:
        """(n,) torque applied during the last step: clipped input + torque pulses [N m] (copy)."""
        return self._core.tau_applied

    @property
    def saturated(self) -> bool:
        """Whether the last step's input was clipped on any joint."""
        return self._core.saturated

    @property
    def ee_pos(self) -> np.ndarray:
        """(3,) position of frame ``"ee"`` in the world at the true ``q`` [m]."""
        p = self._core.ee_pos()
        if p is None:
            raise PlantError("ee_pos: the model has no 'ee' frame")
        return p

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """What the sensors read now: ``q`` (n,) [rad] plus every active ``"sensor_offset"``, ``qd`` (n,) [rad/s]."""
        return self._core.measure()

    def publish(self, q: np.ndarray, qd: np.ndarray, q_true: np.ndarray, qd_true: np.ndarray, tau_applied: np.ndarray,
                ee_pos: np.ndarray) -> bool:
        """Write the outputs into the given (n,) float64 arrays in one call (the plant FMU's outputs).

        ``q``, ``qd`` as :meth:`measure`; ``q_true``, ``qd_true``, ``tau_applied`` the state;
        ``ee_pos`` (3,) as :attr:`ee_pos`, or an empty array for none.  Returns :attr:`saturated`.
        """
        return self._core.publish(q, qd, q_true, qd_true, tau_applied, ee_pos)

    # --------------------------------------------------------------- dynamics
    def step(self, tau: np.ndarray, h: float) -> None:
        """Integrate ``[t, t + h]`` under the zero-order-hold torque ``tau`` (:meth:`Plant.step
        <riapc.model.plant.Plant.step>`: same errors; a refused step leaves the state as it was)."""
        u = self._u
        copy_tau(u, tau)
        h = float(h)
        msg = self._core.step(u, h)
        if msg:  # the core refused: the reference plant's message when it is one of its checks
            check_step_inputs(u, h)
            raise PlantStepError(msg)

    def run(self, taus: Iterable[np.ndarray], h: float) -> np.ndarray:
        """Convenience: step through ``taus``, return the (N+1, 2n) trajectory ``[q, v]``."""
        out = [np.concatenate([self.q, self.v])]
        for tau in taus:
            self.step(tau, h)
            out.append(np.concatenate([self.q, self.v]))
        return np.array(out)


#: Every live NativePlant, so that their C++ plants are released at interpreter exit (as
#: riapc.control.native does for its controllers).
_LIVE: "weakref.WeakSet[NativePlant]" = weakref.WeakSet()


@atexit.register
def _release_cores() -> None:
    """Destroy the C++ plant of every NativePlant still alive at interpreter exit.

    A plant held by a pythonfmu slave its host never freed, a module global or an uncollected cycle
    would otherwise still exist when nanobind checks for leaks after finalisation, and be reported
    ("leaked instance riapc._native.Plant").  ``atexit`` runs first in finalisation, with everything
    still alive; a plant used after this raises.
    """
    for plant in list(_LIVE):
        plant.release()
