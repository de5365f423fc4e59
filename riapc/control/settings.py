"""Controller settings: one frozen dataclass, validated once on construction.

Defaults are the paper's section 6.1 values for the PUMA-560 (six joints).  For another arm use
:meth:`ControllerSettings.generic` or give every per-joint field; :meth:`ControllerSettings.check_joints`
verifies the sizes against a model.  Diagonal weights are stored in the stacked state order
``[q; v]``; the paper prints V and Q_ad interleaved, converted by
:func:`riapc.control.conventions.interleaved_to_stacked`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from riapc.control.conventions import interleaved_to_stacked
from riapc.errors import SettingsError

__all__ = ["SettingsError", "ControllerSettings", "PAPER_H"]

PAPER_H = 0.001
_V_PAPER = tuple(interleaved_to_stacked(0.04 * np.array([120, 30, 120, 30, 120, 30, 80, 20, 80, 20, 80, 20.0])))
_W_PAPER = tuple(0.0005 * np.array([5, 5, 5, 1, 1, 1.0]))
_QAD_PAPER = tuple(PAPER_H * 100 * np.array([1, 3.75, 2.5, 2.5, 2.5, 2.5, 2.5, 6, 5, 6, 6, 6.0]))


def _vec(value: Any, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"{name}: expected a list of numbers, got {value!r}") from exc
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise SettingsError(f"{name}: expected finite numbers, got {value!r}")
    return tuple(float(x) for x in arr)


@dataclasses.dataclass(frozen=True)
class ControllerSettings:
    """Settings of LQ, LQ+robust, IAPC, RIAPC and the QP-MPC baseline (paper sections 3-6).

    Examples
    --------
    >>> from riapc.control.settings import ControllerSettings
    >>> s = ControllerSettings()  # the paper's section 6.1 values (PUMA-560)
    >>> s.n_joints, s.horizon, s.sample_time
    (6, 10, 0.001)
    >>> s.replace(horizon=20).horizon
    20
    >>> ControllerSettings.generic(9, tau_max=50.0).n_joints
    9
    """

    sample_time: float = PAPER_H
    """h: control period [s]; the linear model (7) is discretised with it."""
    state_weight: tuple[float, ...] = _V_PAPER
    """diag(V), stacked [q; v] (2n,): LQ state weight of cost (1) [1/rad^2 | s^2/rad^2]."""
    input_weight: tuple[float, ...] = _W_PAPER
    """diag(W) (n,): LQ input weight of cost (1) [1/(N m)^2]."""
    ml_state_factor: float = 0.1
    """V' = ml_state_factor * V for the mean-level (ML) gain [-]."""
    ml_input_factor: float = 1.0e4
    """W' = ml_input_factor * W for the mean-level (ML) gain [-]."""
    tau_max: tuple[float, ...] = (75.0, 36.0, 11.0, 8.0, 8.0, 8.0)
    """tau_M (n,): actuator torque bound, |tau| <= tau_M [N m]."""
    dq_max: tuple[float, ...] = (0.4, 0.4, 0.4, 0.1, 0.1, 0.1)
    """x~max (n,): bound on the position deviation |q - q_N| in the LP (11) [rad]."""
    horizon: int = 10
    """n_c: control horizon of the LP (11), predictions j = 0..n_c [samples]."""
    epsilon: float = 1.0
    """epsilon: boundary-layer width of the robust term (12) [units of z]."""
    robust_weight: tuple[float, ...] = (0.0,) * 6 + (1.0,) * 6
    """diag(Q) (2n,), stacked: sliding surface z = D^T Q xi of (12) (the paper prints 11 entries;
    read as six zeros then six ones) [-]."""
    robust_surface: str = "paper"
    """"paper": z = D^T Q xi with Q = diag(robust_weight); "riccati": Spong's z = D^T P_LQ xi."""
    gamma: float = 1.0
    """gamma: learning rate of the rho adaptation (13) [(N m)^2 / cost unit]."""
    adapt_state_weight: tuple[float, ...] = _QAD_PAPER
    """diag(Q_ad) (2n,), stacked: state weight of the adaptation cost J_k [-]."""
    adapt_input_weight: tuple[float, ...] = (PAPER_H * 25.0,) * 6
    """diag(R_ad) (n,): input weight of the adaptation cost J_k [1/(N m)^2]."""
    rho_start: float = 0.0
    """rho_0: initial uncertainty bound (not given by the paper; 0 = no robust action until the
    adaptation asks for it) [N m]."""
    rho_sensitivity: str = "per_second"
    """dxi_k/drho_{k-1}: "per_second" = -B_c s (the printed (15) with its 1/h, B = h B_c);
    "discrete" = -B s (the exact one-step sensitivity of the discrete model)."""
    rho_cost_torque: str = "feedback"
    """Which torque the adaptation cost J_k of (14) penalises with R_ad: "feedback" = the whole
    feedback torque tau~ = tau~_s + tau~_r (the paper's notation in section 5); "robust" = only the
    robust term tau~_r (a reading under which rho settles near the (15)-sensitivity scale)."""
    robust_in_constraints: bool = True
    """RIAPC: include the robust torque (held over the horizon) in the LP's predicted torque, so
    the applied torque stays within tau_M.  The paper is silent; False is its literal reading
    (IAPC's LP alone, the robust term added after it, which can push the torque past tau_M)."""
    relinearize_every: int = 1
    """Re-linearise and recompute the gains every this many steps (the paper's cost saving) [steps]."""
    discretization: str = "euler"
    """"euler" or "zoh": discretisation of the linearised model."""
    lookahead: bool = True
    """Use the nominal torque tau_N(k+j) at future samples in the LP where the reference is known
    ahead; False (or an external reference) uses tau_N(k) for every j."""
    gain_tolerance: float = 1.0e-9
    """Relative Frobenius DARE residual a gain update must reach: after one warm Newton-Kleinman
    step above it, further Newton steps follow (up to ``newton_max_iterations``) [-]."""
    newton_max_iterations: int = 6
    """Cap on the warm Newton-Kleinman steps of one gain update (the bounded step); a residual still
    above ``gain_tolerance`` after them is reported (``StepInfo.gain_flagged``), and the next update
    goes on from the last iterate.  6 covers a 0.4 rad sensor jump, twice the paper's (measured:
    docs/derivations.md section 6) [steps]."""
    qp_solver: str = "osqp"
    """QP solver of the qp_mpc baseline: "osqp" or "daqp"."""
    # ---- core (native.py owner: the compiled core, docs/native.md) ----
    core: str = "native"
    """Which implementation steps lq, lq_robust, iapc and riapc: "native" = the compiled C++ core
    ``riapc._native`` (:class:`riapc.control.native.NativeController`, docs/native.md), "numpy" = the
    readable numpy reference (:class:`riapc.control.perturbation.Controller`) it is tested against.
    Same numbers (closed loops within 1e-9 rad) and the same ``ControllerState``.  qp_mpc always runs
    on numpy and its QP solver, whatever this says."""
    # ---- end core ----
    # ---- interpolation (issue 14: docs/interpolation.md) ----
    interpolation: str = "lm"
    """Which solutions IAPC and RIAPC interpolate (paper section 3.3, ``docs/interpolation.md``):
    "lm" = LQ + ML, the LP (11) (the paper's choice); "lt" = LQ + the tail (the previous step's
    plan shifted by one sample, re-anchored on the measurement); "lmt" = LQ + ML + tail, two weights
    by the exact LP min lambda_ML + lambda_T; "lmt_qp" = the same rows, weights minimising the cost
    (1) (slower: docs/interpolation.md section 6).  Numpy core only (needs ``core = "numpy"``);
    lq, lq_robust and qp_mpc have no interpolation and ignore it."""
    # ---- end interpolation ----

    def __post_init__(self) -> None:
        for name in ("state_weight", "input_weight", "tau_max", "dq_max", "robust_weight",
                     "adapt_state_weight", "adapt_input_weight"):
            object.__setattr__(self, name, _vec(getattr(self, name), name))
        for name in ("sample_time", "ml_state_factor", "ml_input_factor", "epsilon", "gain_tolerance"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
                raise SettingsError(f"{name}: must be a finite number > 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("gamma", "rho_start"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise SettingsError(f"{name}: must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("horizon", "relinearize_every", "newton_max_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise SettingsError(f"{name}: must be an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.newton_max_iterations > 100:
            raise SettingsError(f"newton_max_iterations: {self.newton_max_iterations} is beyond any use (max 100)")
        if self.horizon > 10000:
            raise SettingsError(f"horizon: {self.horizon} samples is beyond any use (max 10000)")
        choices = {"robust_surface": ("paper", "riccati"), "rho_sensitivity": ("per_second", "discrete"),
                   "rho_cost_torque": ("feedback", "robust"),
                   "discretization": ("euler", "zoh"), "qp_solver": ("osqp", "daqp"),
                   "core": ("native", "numpy"), "interpolation": ("lm", "lt", "lmt", "lmt_qp")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise SettingsError(f"{name}: expected one of {allowed}, got {getattr(self, name)!r}")
        if self.interpolation != "lm" and self.core != "numpy":  # the compiled core implements LM only
            raise SettingsError(f"interpolation: {self.interpolation!r} runs on the numpy core only; set core = \"numpy\"")
        for name in ("lookahead", "robust_in_constraints"):
            if not isinstance(getattr(self, name), bool):
                raise SettingsError(f"{name}: must be true or false, got {getattr(self, name)!r}")
        per_joint = {k: len(getattr(self, k)) for k in ("tau_max", "dq_max", "input_weight", "adapt_input_weight")}
        if len(set(per_joint.values())) > 1:
            raise SettingsError("tau_max/dq_max/input_weight/adapt_input_weight: every per-joint field needs one "
                                f"value per joint, got {per_joint}")
        n = len(self.tau_max)
        self._check_sizes(n)
        if max(self.state_weight) <= 0:
            raise SettingsError("state_weight: V = 0 gives no LQ problem; at least one weight must be > 0")
        for name in ("state_weight", "robust_weight", "adapt_state_weight"):
            if min(getattr(self, name)) < 0:
                raise SettingsError(f"{name}: weights must be >= 0")
        for name in ("input_weight", "tau_max", "dq_max", "adapt_input_weight"):
            if min(getattr(self, name)) <= 0:
                raise SettingsError(f"{name}: every entry must be > 0")

    def _check_sizes(self, n: int) -> None:
        for name in ("input_weight", "tau_max", "dq_max", "adapt_input_weight"):
            if len(getattr(self, name)) != n:
                raise SettingsError(f"{name}: expected {n} values (one per joint), got {len(getattr(self, name))}")
        for name in ("state_weight", "robust_weight", "adapt_state_weight"):
            if len(getattr(self, name)) != 2 * n:
                raise SettingsError(f"{name}: expected {2 * n} values (stacked [q; v]), got {len(getattr(self, name))}")

    @property
    def n_joints(self) -> int:
        """Number of joints these settings are sized for."""
        return len(self.tau_max)

    def check_joints(self, n_joints: int) -> None:
        """Raise :class:`SettingsError` unless every per-joint field has ``n_joints`` entries."""
        if n_joints != self.n_joints:
            raise SettingsError(
                f"tau_max: settings are sized for {self.n_joints} joints but the model has {n_joints}; "
                "use ControllerSettings.generic(n_joints, ...) or give every per-joint field"
            )

    def replace(self, **changes: Any) -> "ControllerSettings":
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise SettingsError(f"{sorted(unknown)[0]}: unknown controller setting")
        return dataclasses.replace(self, **changes)

    @classmethod
    def generic(cls, n_joints: int, tau_max: Any, **changes: Any) -> "ControllerSettings":
        """Paper-like settings for an ``n_joints`` arm: the PUMA-560's joint-1 weights on every joint."""
        if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 1:
            raise SettingsError(f"n_joints: must be an integer >= 1, got {n_joints!r}")
        n = n_joints
        base = dict(
            state_weight=(0.04 * 120.0,) * n + (0.04 * 30.0,) * n,
            input_weight=(0.0005 * 5.0,) * n,
            tau_max=tuple(np.broadcast_to(np.asarray(tau_max, float), (n,))),
            dq_max=(0.4,) * n,
            robust_weight=(0.0,) * n + (1.0,) * n,
            adapt_state_weight=(PAPER_H * 100 * 2.5,) * (2 * n),
            adapt_input_weight=(PAPER_H * 25.0,) * n,
        )
        base.update(changes)
        return cls(**base)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view (lists for vectors), e.g. for JSON or TOML."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}
