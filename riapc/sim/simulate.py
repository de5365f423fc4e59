"""Closed loop in the library (no FMI): controller + plant, the same sample order as the FMU master.

Order of one period (the same in :mod:`riapc.fmi.cosim`): at :math:`t_k` the controller reads the
measured :math:`q(t_k), \\dot q(t_k)` and sets :math:`\\tau_k`; the plant then integrates
:math:`[t_k, t_k + h]` under :math:`\\tau_k` (zero-order hold, no extra delay).  A one-shot
disturbance scheduled inside :math:`[t_k, t_k + h)` is applied by the plant at the start of that
step, so the controller first sees it at :math:`t_{k+1}`.

When the loop diverges (the same rules as the FMU engine, :mod:`riapc.experiments.engines`) the
run stops with :class:`DivergenceError` whose trace holds every row computed:

- at :math:`t_k`, the controller fails numerically (:data:`NUMERICAL_FAILURES`, e.g. a DARE with
  no stabilising solution): row k has the state and NaN controller outputs;
- at :math:`t_k`, the commanded torque is not finite or beyond :data:`TAU_ABSURD_NM` (where the
  plant FMU refuses its input) or the plant's integration fails: row k has the state and the
  command, ``tau_applied`` NaN;
- after the step from :math:`t_k`, :math:`|q| >` ``q_abs_max`` or the velocity is not finite: rows
  up to k (the time reported is :math:`t_{k+1}`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import numpy as np

from riapc.errors import PlantStepError, RiapcError, RiccatiError, RunnerError

__all__ = ["Trace", "simulate", "DivergenceError", "TAU_ABSURD_NM", "NUMERICAL_FAILURES"]

#: Largest commanded |tau| still taken for a torque [N m]; beyond it (or not finite) the run has
#: diverged.  The plant FMU refuses such an input with the same bound (``TAU_ABSURD``).
TAU_ABSURD_NM = 1.0e6
#: Exceptions of ``controller.step`` that mean the closed loop left what the numerics can follow.
NUMERICAL_FAILURES: tuple[type[BaseException], ...] = (RiccatiError, np.linalg.LinAlgError, FloatingPointError)


class DivergenceError(RiapcError, RuntimeError):
    """The closed loop left the physically meaningful range; ``trace`` holds what was computed.

    Under :class:`riapc.errors.RiapcError` (the one root); still a ``RuntimeError`` for callers
    that catch that."""

    def __init__(self, message: str, trace: "Trace") -> None:
        super().__init__(message)
        self.trace = trace


@dataclasses.dataclass
class Trace:
    """Recorded closed-loop signals, one row per control period (row k is time t_k)."""

    t: np.ndarray
    """(N,) time [s]."""
    q: np.ndarray
    """(N, n) true joint positions at t_k [rad]."""
    qd: np.ndarray
    """(N, n) true joint velocities at t_k [rad/s]."""
    q_ref: np.ndarray
    """(N, n) reference positions at t_k [rad]."""
    qd_ref: np.ndarray
    """(N, n) reference velocities at t_k [rad/s]."""
    tau: np.ndarray
    """(N, n) commanded torque tau_k [N m]."""
    tau_applied: np.ndarray
    """(N, n) torque the actuators applied over [t_k, t_k + h] [N m]."""
    saturated: np.ndarray
    """(N,) bool: some joint's command was clipped."""
    alpha: np.ndarray
    """(N,) interpolation parameter."""
    rho: np.ndarray
    """(N,) uncertainty bound [N m]."""
    feasible: np.ndarray
    """(N,) bool: the LP (11) was feasible."""
    ee_pos: np.ndarray
    """(N, 3) end-effector position [m]."""
    compute_s: np.ndarray
    """(N,) controller wall time per step [s] (NaN where unknown, e.g. through an FMU)."""
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Scenario, controller, engine, wall time, ..."""

    @classmethod
    def allocate(cls, steps: int, n: int, t0: float, h: float) -> "Trace":
        """Zero-filled trace of ``steps`` rows."""
        z = lambda *s: np.zeros((steps,) + s)  # noqa: E731
        return cls(
            t=t0 + h * np.arange(steps), q=z(n), qd=z(n), q_ref=z(n), qd_ref=z(n), tau=z(n),
            tau_applied=z(n), saturated=np.zeros(steps, bool), alpha=z(), rho=z(),
            feasible=np.ones(steps, bool), ee_pos=z(3), compute_s=np.full(steps, np.nan),
        )

    def truncated(self, rows: int) -> "Trace":
        """The first ``rows`` rows (what was computed before a stop)."""
        kw = {f.name: getattr(self, f.name)[:rows] for f in dataclasses.fields(self) if f.name != "meta"}
        return Trace(**kw, meta=dict(self.meta, rows=rows))

    @property
    def error(self) -> np.ndarray:
        """(N, n) position tracking error q_ref - q [rad]."""
        return self.q_ref - self.q


def simulate(
    controller: Any,
    plant: Any,
    reference: Any,
    t_start: float,
    t_stop: float,
    progress: Callable[[int, int], None] | None = None,
    q_abs_max: float = 100.0,
) -> Trace:
    """Run ``controller`` against ``plant`` from ``t_start`` to ``t_stop`` (library engine).

    Parameters
    ----------
    controller
        Any object with ``step(t, q, qd) -> (tau, info)``.
    plant : riapc.model.plant.Plant
        Its time must equal ``t_start``.
    reference : riapc.model.trajectory.Reference
        For recording q_ref, qd_ref (and the sample time h).
    t_start, t_stop : float
        [s].
    progress : callable, optional
        ``progress(done, total)`` every 100 steps.
    q_abs_max : float
        Stop with :class:`DivergenceError` when ``|q|`` exceeds it [rad].

    Returns
    -------
    Trace

    Raises
    ------
    DivergenceError
        The closed loop diverged (module docstring); ``.trace`` holds the rows computed.

    Examples
    --------
    Nominal RIAPC through the first 0.1 s of the pick-and-place, the plant equal to the model:

    >>> import numpy as np
    >>> from riapc.control.factory import make_controller
    >>> from riapc.control.settings import ControllerSettings
    >>> from riapc.model import robots, trajectory
    >>> from riapc.model.plant import Plant, PlantSettings
    >>> from riapc.sim.simulate import simulate
    >>> model, ref = robots.puma560(), trajectory.default_reference()
    >>> ctrl = make_controller("riapc", model, ref, ControllerSettings())
    >>> plant = Plant(model, PlantSettings(tau_max=robots.PUMA560_TAU_MAX), ref.q[0], ref.qd[0])
    >>> tr = simulate(ctrl, plant, ref, 0.0, 0.1)
    >>> tr.t.shape, bool(np.abs(tr.error).max() < 1e-6), bool(tr.saturated.any())
    ((100,), True, False)
    """
    h = reference.h
    steps = int(round((t_stop - t_start) / h))
    if steps < 1:
        raise RunnerError(f"t_stop: must exceed t_start by at least one sample, got {t_start} .. {t_stop}")
    n = reference.q.shape[1]
    tr = Trace.allocate(steps, n, t_start, h)
    wall = time.perf_counter()

    def stop(k: int, why: str) -> DivergenceError:
        out = tr.truncated(k + 1)
        out.meta["wall_s"] = time.perf_counter() - wall
        return DivergenceError(f"closed loop diverged at t = {tr.t[k]:.3f} s: {why}", out)

    for k in range(steps):
        t = tr.t[k]
        q, qd = plant.measure()
        tr.q[k] = plant.state.q
        tr.qd[k] = plant.state.v
        i = reference.index(t)
        tr.q_ref[k] = reference.q[i]
        tr.qd_ref[k] = reference.qd[i]
        tr.ee_pos[k] = plant.ee_pos
        try:
            tau, info = controller.step(t, q, qd)
        except NUMERICAL_FAILURES as exc:
            for row in (tr.tau, tr.tau_applied, tr.alpha, tr.rho):
                row[k] = np.nan
            raise stop(k, f"the controller failed ({type(exc).__name__}: {exc})") from exc
        tr.tau[k] = tau
        tr.alpha[k] = info.alpha
        tr.rho[k] = info.rho
        tr.feasible[k] = info.feasible
        tr.compute_s[k] = info.compute_s
        big = np.abs(tr.tau[k])
        if not big.max() <= TAU_ABSURD_NM:  # also NaN
            j = int(np.flatnonzero(~(big <= TAU_ABSURD_NM))[0])  # the first, as the plant FMU names it
            tr.tau_applied[k] = np.nan
            raise stop(k, f"the controller's torque tau[{j + 1}] = {tr.tau[k, j]:.6g} N m is not a finite torque "
                          f"within +-{TAU_ABSURD_NM:g} N m")
        try:
            plant.step(tau, h)
        except PlantStepError as exc:
            tr.tau_applied[k] = np.nan
            raise stop(k, f"the plant's integration failed ({exc})") from exc
        tr.tau_applied[k] = plant.tau_applied
        tr.saturated[k] = plant.saturated
        if not np.all(np.abs(plant.state.q) < q_abs_max) or not np.all(np.isfinite(plant.state.v)):
            out = tr.truncated(k + 1)
            out.meta["wall_s"] = time.perf_counter() - wall
            raise DivergenceError(f"closed loop diverged at t = {t + h:.3f} s (|q| > {q_abs_max} rad)", out)
        if progress is not None and (k % 100 == 0 or k == steps - 1):
            progress(k + 1, steps)
    tr.meta["wall_s"] = time.perf_counter() - wall
    return tr
