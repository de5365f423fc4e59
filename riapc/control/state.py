"""What a control step reports (:class:`StepInfo`) and what a controller keeps (:class:`ControllerState`).

:class:`ControllerState` is the complete mutable state of every controller of the family (and so
what the controller FMU saves and restores); :meth:`ControllerState.to_jsonable` and
:meth:`ControllerState.from_jsonable` round-trip it to the bit.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from riapc.errors import ControllerInputError

__all__ = ["StepInfo", "ControllerState"]


class StepInfo(NamedTuple):
    """Diagnostics of one control step."""

    alpha: float
    """Interpolation parameter of (8) in [0, 1]; with LT/LMT (``interpolation``) the distance from
    LQ, 1 - lambda_LQ = lambda_ML + lambda_T."""
    rho: float
    """Uncertainty bound rho_k [N m]."""
    feasible: bool
    """False when the LP (11) had no feasible alpha (LT/LMT: no feasible weights) and the
    least-violation fallback was used."""
    tau_feedback: np.ndarray
    """(n,) stabilising feedback (1-alpha) tau_LQ + alpha tau_ML [N m] (LT/LMT:
    lambda_LQ tau_LQ + lambda_ML tau_ML + lambda_T tau_T)."""
    tau_robust: np.ndarray
    """(n,) robust term (12) [N m]."""
    tau_nominal: np.ndarray
    """(n,) nominal torque tau_N,k [N m]."""
    violation: float
    """Largest normalised constraint violation of the LP at alpha (<= 0 when feasible)."""
    exact_gains: bool
    """True when this step solved the DAREs exactly (numpy: scipy's QZ; native: the SDA): the first
    update after a reset, and an update whose warm Newton step met a closed loop that is not Schur
    stable (the restart, :mod:`riapc.control.gains`)."""
    gain_iterations: int
    """Warm Newton-Kleinman steps this step's gain update took (0: no update this step, or the
    first update's exact DARE was already within ``gain_tolerance``) [-]."""
    gain_residual: float
    """Relative Frobenius DARE residual of the gains in use, on the model they were computed for
    (the largest over LQ and ML) [-]."""
    gain_flagged: bool
    """True when the gains in use are not within ``gain_tolerance``: the Newton cap was reached, or
    a Newton step met a closed loop that is not Schur stable, the exact restart could not help and
    the previous gains were kept."""
    compute_s: float
    """Wall time of the step [s]."""
    lam_tail: float = 0.0
    """lambda_T, the weight of the tail (LT/LMT, ``docs/interpolation.md``; 0 for LM); the ML
    weight is ``alpha - lam_tail`` [-]."""


@dataclasses.dataclass
class ControllerState:
    """The complete mutable state of a controller (what an FMU state save must keep)."""

    steps: int = 0
    """Steps taken since reset."""
    rho: float = 0.0
    """rho_{k-1} [N m]."""
    alpha: float = 0.0
    """Last alpha."""
    have_previous: bool = False
    """Whether the sensitivities below belong to a previous step."""
    tau_fb_prev: np.ndarray | None = None
    """(n,) torque the adaptation cost penalises, of the previous step (the whole feedback torque,
    or the robust term only: ``rho_cost_torque``) [N m]."""
    dxi_drho_prev: np.ndarray | None = None
    """(2n,) sensitivity of the next error to rho [per N m]."""
    dtau_drho_prev: np.ndarray | None = None
    """(n,) s_{k-1} = dtau_r/drho [-]."""
    P: np.ndarray | None = None
    """(g, 2n, 2n) DARE solutions (warm starts): [LQ] or [LQ, ML]."""
    K: np.ndarray | None = None
    """(g, n, 2n) gains."""
    A: np.ndarray | None = None
    """(2n, 2n) held discrete A."""
    B: np.ndarray | None = None
    """(2n, n) held discrete B."""
    exact_solves: int = 0
    """How many exact DARE solves so far (1 after the first update: the loop never solves one again)."""
    doublings: int = 0
    """Doublings the last Lyapunov solve needed (where the next one starts checking)."""
    gain_residual: float = 0.0
    """Relative DARE residual of the gains in use (max over the g problems; 0 before the first
    update) [-]."""
    gain_flagged: bool = False
    """Whether the gains in use missed ``gain_tolerance`` (see :attr:`StepInfo.gain_flagged`)."""
    flagged_updates: int = 0
    """How many gain updates since reset were flagged."""
    tail: np.ndarray | None = None
    """(2, 2n) the applied plan's components predicted for the next sample, (Phi_LQ x_a, Phi_ML x_b)
    (``riapc.control.tail.advance``) [rad | rad/s]: the next step's tail before re-anchoring.  Only
    with ``interpolation`` "lt", "lmt" or "lmt_qp" (None otherwise: LM keeps no tail)."""
    have_tail: bool = False
    """Whether :attr:`tail` belongs to a previous step (False after a reset: the first tail is the
    ML solution)."""
    cost_doublings: int = 0
    """Doublings the last cost-matrix solve of the LMT QP needed (``riapc.control.tail.plan_cost``;
    where the next one starts checking; 0 unless ``interpolation = "lmt_qp"``)."""

    def copy(self) -> "ControllerState":
        """A deep copy."""
        return dataclasses.replace(
            self, **{f.name: (getattr(self, f.name).copy() if isinstance(getattr(self, f.name), np.ndarray) else getattr(self, f.name))
                     for f in dataclasses.fields(self)}
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain view for serialisation (arrays stay arrays)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ControllerState":
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: (np.array(v) if isinstance(v, np.ndarray) else v) for k, v in data.items()})

    def to_jsonable(self) -> dict[str, Any]:
        """A JSON-serialisable view (arrays keep dtype and shape; floats round-trip exactly by repr).

        This is what the controller FMU's serialised state holds (``fmi2SerializeFMUstate``).
        """
        return {k: _encode(v) for k, v in self.to_dict().items()}

    @classmethod
    def from_jsonable(cls, data: dict[str, Any]) -> "ControllerState":
        """Inverse of :meth:`to_jsonable`; restores the state to the bit."""
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ControllerInputError(f"state: unknown fields {sorted(unknown)}")
        return cls(**{k: _decode(v) for k, v in data.items()})


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": obj.ravel().tolist(), "dtype": str(obj.dtype), "shape": list(obj.shape)}
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return obj


def _decode(obj: Any) -> Any:
    if isinstance(obj, dict) and "__ndarray__" in obj:
        return np.array(obj["__ndarray__"], dtype=obj["dtype"]).reshape(obj["shape"])
    return obj
