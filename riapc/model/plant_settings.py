"""The plant's settings and state: :class:`Disturbance`, :class:`PlantSettings` (frozen, validated once)
and :class:`PlantState` (the complete mutable state); :mod:`riapc.model.plant` integrates them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from riapc.errors import PlantError
from riapc.model import robots

__all__ = ["MAX_STEP", "MAX_SUBSTEPS", "DISTURBANCE_KINDS", "Disturbance", "PlantSettings", "PlantState"]

#: Recognised :attr:`Disturbance.kind` values.
#: Most RK4 sub-steps per communication step: 4 ABA calls each (~40 µs here), so one step stays
#: under a second; beyond it a host's bad parameter would block a doStep for minutes.
MAX_SUBSTEPS = 10_000
#: Longest communication step [s]: a manipulator plant stepped open-loop for longer than this is a
#: host's mistake, not a simulation.
MAX_STEP = 10.0
DISTURBANCE_KINDS = ("position_jump", "sensor_offset", "torque_pulse", "velocity_kick")
_ONE_SHOT = ("position_jump", "velocity_kick")


def _finite_vector(value: object, name: str, n: int | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) <= 1 else None
    except (TypeError, ValueError) as exc:
        raise PlantError(f"{name}: expected a vector of numbers, got {value!r}") from exc
    if arr is None:
        raise PlantError(f"{name}: expected a 1-D vector, got shape {np.shape(value)}")
    if n is not None and arr.shape != (n,):
        raise PlantError(f"{name}: expected shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PlantError(f"{name}: every value must be finite, got {arr.tolist()}")
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class Disturbance:
    """One scheduled disturbance of the plant (see the module docstring for its timing)."""

    time: float
    """Onset [s] (finite)."""
    kind: str
    """One of :data:`DISTURBANCE_KINDS`."""
    size: np.ndarray
    """(n,) magnitude: [rad] (position_jump, sensor_offset), [rad/s] (velocity_kick), [N m]
    (torque_pulse)."""
    duration: float = 0.0
    """Length of the window of sensor_offset and torque_pulse [s] (>= 0; ignored by one-shots)."""

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise PlantError(f"kind: unknown disturbance kind {self.kind!r}; choose one of {DISTURBANCE_KINDS}")
        try:
            time = float(self.time)
            duration = float(self.duration)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"time/duration: expected numbers, got {self.time!r}, {self.duration!r}") from exc
        if not math.isfinite(time):
            raise PlantError(f"time: must be finite, got {self.time}")
        if not math.isfinite(duration) or duration < 0.0:
            raise PlantError(f"duration: must be finite and >= 0 s, got {self.duration}")
        size = _finite_vector(self.size, "size")
        size.setflags(write=False)
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "duration", duration)
        object.__setattr__(self, "size", size)


@dataclasses.dataclass(frozen=True, eq=False)
class PlantSettings:
    """How the true plant behaves (limits, friction, integration, disturbances)."""

    tau_max: np.ndarray
    """(n,) actuator torque limit per joint [N m] (> 0); the input is clipped to +-tau_max."""
    friction: bool | robots.Friction = False
    """``True``: :data:`riapc.model.robots.PUMA560_FRICTION` (6-joint PUMA-560 only); a
    :class:`riapc.model.robots.Friction`: that friction; ``False``: frictionless."""
    substeps: int = 1
    """RK4 sub-steps per communication step [-] (>= 1).  Default 1: at h = 1 ms the fastest
    open-loop time constant of the PUMA-560 with reflected motor inertia is ~0.2 s, so one RK4 step
    has a local error ~(h/T)^5 ~ 1e-12 relative, far below sensor resolution, and the cost stays
    ~4 ABA calls per millisecond.  Raise it for stiff friction or much longer steps."""
    disturbances: tuple[Disturbance, ...] = ()
    """Scheduled disturbances."""
    coulomb_band: float = 1e-2
    """Half-width of the linear zone of the Coulomb term [rad/s] (>= 0): for ``|v| < coulomb_band``
    the Coulomb torque is ``Tc v / coulomb_band`` instead of ``Tc sign(v)``.  A pure sign makes
    RK4 chatter around v = 0 (a joint held by exactly its gravity torque drifts); with 1e-2 rad/s
    the zone's slope ``Tc / coulomb_band`` divided by each PUMA joint's inertia stays inside RK4's
    stability interval at h = 1 ms.  0 gives :func:`riapc.model.robots.friction_torque` exactly."""

    def __post_init__(self) -> None:
        tau_max = _finite_vector(self.tau_max, "tau_max")
        if np.any(tau_max <= 0.0):
            raise PlantError(f"tau_max: every limit must be > 0 N m, got {tau_max.tolist()}")
        tau_max.setflags(write=False)
        object.__setattr__(self, "tau_max", tau_max)
        if not isinstance(self.friction, (bool, np.bool_, robots.Friction)):
            raise PlantError(f"friction: expected a bool or a riapc.model.robots.Friction, got {type(self.friction).__name__}")
        if (isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, np.integer))
                or not 1 <= self.substeps <= MAX_SUBSTEPS):
            raise PlantError(f"substeps: expected an integer in [1, {MAX_SUBSTEPS}], got {self.substeps!r}")
        object.__setattr__(self, "substeps", int(self.substeps))
        dist = tuple(self.disturbances)
        for i, d in enumerate(dist):
            if not isinstance(d, Disturbance):
                raise PlantError(f"disturbances[{i}]: expected a Disturbance, got {type(d).__name__}")
        object.__setattr__(self, "disturbances", dist)
        band = float(self.coulomb_band)
        if not math.isfinite(band) or band < 0.0:
            raise PlantError(f"coulomb_band: must be finite and >= 0 rad/s, got {self.coulomb_band}")
        object.__setattr__(self, "coulomb_band", band)


@dataclasses.dataclass(eq=False)
class PlantState:
    """The complete mutable state of a :class:`Plant`: restoring it reproduces a run to the bit."""

    t: float
    """Plant time [s]."""
    q: np.ndarray
    """(n,) true joint positions [rad]."""
    v: np.ndarray
    """(n,) true joint velocities [rad/s]."""
    fired: np.ndarray
    """(len(disturbances),) bool: which one-shot disturbances have fired (False for windowed)."""
    tau_applied: np.ndarray
    """(n,) torque applied during the last step (clipped input + torque pulses) [N m]."""
    saturated: bool = False
    """Whether any joint's input was clipped in the last step."""

    def copy(self) -> PlantState:
        """A deep copy."""
        return PlantState(
            float(self.t), self.q.copy(), self.v.copy(), self.fired.copy(), self.tau_applied.copy(), bool(self.saturated)
        )

    def to_dict(self) -> dict:
        """JSON-friendly dict (floats round-trip exactly through ``repr``)."""
        return {
            "t": float(self.t),
            "q": self.q.tolist(),
            "v": self.v.tolist(),
            "fired": [bool(b) for b in self.fired],
            "tau_applied": self.tau_applied.tolist(),
            "saturated": bool(self.saturated),
        }

    @classmethod
    def from_dict(cls, d: dict) -> PlantState:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(
                float(d["t"]),
                np.array(d["q"], dtype=float),
                np.array(d["v"], dtype=float),
                np.array(d["fired"], dtype=bool),
                np.array(d["tau_applied"], dtype=float),
                bool(d["saturated"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise PlantError(f"state: not a PlantState dict ({exc})") from exc
