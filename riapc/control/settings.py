"""Controller settings: one frozen dataclass, validated once on construction from its schema.

Each field is declared with :func:`riapc.control.fields.setting` (type, unit, range, choices,
docstring): the one source the FMU parameters, scenario and sweep files, ``riapc run --set`` /
``--list-settings``, the native core's settings text and ``docs/settings.md`` read.

Defaults are the paper's section 6.1 values for the PUMA-560 (six joints).  For another arm use
:meth:`ControllerSettings.generic` or give every per-joint field; :meth:`ControllerSettings.check_joints`
verifies the sizes against a model.  Diagonal weights are stored in the stacked state order
``[q; v]``; the paper prints V and Q_ad interleaved, converted by
:func:`riapc.control.conventions.interleaved_to_stacked`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from riapc.control import fields
from riapc.control.conventions import interleaved_to_stacked
from riapc.control.fields import setting
from riapc.errors import SettingsError

__all__ = ["SettingsError", "ControllerSettings", "PAPER_H"]

PAPER_H = 0.001
#: Plausible ranges of the settings (issue 18), checked by ControllerSettings and, through the schema,
#: at the controller FMU's fmi2ExitInitializationMode (both kinds; written as min/max into
#: modelDescription.xml).  Each is 10^2 or more beyond every value used in the repository
#: (scenarios/, sweeps/, docs/study, tests: ml_input_factor 1e2-1e8 in docs/study/interpolation/ml_gain.py,
#: ml_state_factor 0.1-0.5, gamma 0.5-3, epsilon 1-2, horizon 1-200, relinearize_every 1-10) and well
#: inside where the DARE and the LP stay meaningful: ml_*_factor = 1e300 passed before and made every
#: step fmi2Discard ("DARE has no stabilising solution"), gamma = 1e300 gave tau ~ 2e298.
ML_FACTOR_RANGE = (1.0e-6, 1.0e10)  # [-] V' = f V, W' = f W
GAMMA_MAX = 1.0e6  # [(N m)^2 / cost unit]
EPSILON_MAX = 1.0e6  # [units of z]
HORIZON_MAX = 10_000  # [samples]: the core's own limit (native/src/settings_io.cpp Settings::validate)
RELINEARIZE_MAX = 1_000_000  # [steps]
TORQUE_MAX = 1.0e6  # [N m]: tau_max and rho_start (= riapc.sim.simulate.TAU_ABSURD_NM, the loop's divergence rule)
DQ_MAX_MAX = 1000.0  # [rad]: ten times the controller FMU's input scale (riapc.fmi.interfaces.Q_SCALE)
_V_PAPER = tuple(interleaved_to_stacked(0.04 * np.array([120, 30, 120, 30, 120, 30, 80, 20, 80, 20, 80, 20.0])))
_W_PAPER = tuple(0.0005 * np.array([5, 5, 5, 1, 1, 1.0]))
_QAD_PAPER = tuple(PAPER_H * 100 * np.array([1, 3.75, 2.5, 2.5, 2.5, 2.5, 2.5, 6, 5, 6, 6, 6.0]))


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

    sample_time: float = setting(
        PAPER_H, "h: control period; the linear model (7) is discretised with it.", unit="s", low=0.0, low_open=True,
        fmu=True)
    state_weight: tuple[float, ...] = setting(
        _V_PAPER, "diag(V), stacked [q; v]: LQ state weight of cost (1) (1/rad^2 for q, s^2/rad^2 for v).",
        unit="1/rad^2 | s^2/rad^2", low=0.0, size="2n")
    input_weight: tuple[float, ...] = setting(
        _W_PAPER, "diag(W): LQ input weight of cost (1).", unit="1/(N.m)^2", low=0.0, low_open=True, size="n")
    ml_state_factor: float = setting(
        0.1, "V' = ml_state_factor * V for the mean-level (ML) gain.", low=ML_FACTOR_RANGE[0], high=ML_FACTOR_RANGE[1],
        fmu=True)
    ml_input_factor: float = setting(
        1.0e4, "W' = ml_input_factor * W for the mean-level (ML) gain.", low=ML_FACTOR_RANGE[0], high=ML_FACTOR_RANGE[1],
        fmu=True)
    tau_max: tuple[float, ...] = setting(
        (75.0, 36.0, 11.0, 8.0, 8.0, 8.0), "tau_M: actuator torque bound, |tau| <= tau_M.", unit="N.m", low=0.0,
        high=TORQUE_MAX, low_open=True, size="n", fmu=True)
    dq_max: tuple[float, ...] = setting(
        (0.4, 0.4, 0.4, 0.1, 0.1, 0.1), "x~max: bound on the position deviation |q - q_N| in the LP (11).", unit="rad",
        low=0.0, high=DQ_MAX_MAX, low_open=True, size="n", fmu=True)
    horizon: int = setting(
        10, "n_c: control horizon of the LP (11), predictions j = 0..n_c.", unit="samples", low=1, high=HORIZON_MAX,
        fmu=True)
    epsilon: float = setting(
        1.0, "epsilon: boundary-layer width of the robust term (12).", unit="units of z", low=0.0, high=EPSILON_MAX,
        low_open=True, fmu=True)
    robust_weight: tuple[float, ...] = setting(
        (0.0,) * 6 + (1.0,) * 6, "diag(Q), stacked: sliding surface z = D^T Q xi of (12). The paper prints 11 "
        "entries; read as six zeros then six ones.", low=0.0, size="2n")
    robust_surface: str = setting(
        "paper", "Sliding surface of (12): paper = D^T Q xi with Q = diag(robust_weight); riccati = Spong's "
        "D^T P_LQ xi.", choices=("paper", "riccati"), fmu=True)
    gamma: float = setting(
        1.0, "gamma: learning rate of the rho adaptation (13).", unit="(N.m)^2/cost", low=0.0, high=GAMMA_MAX, fmu=True)
    adapt_state_weight: tuple[float, ...] = setting(
        _QAD_PAPER, "diag(Q_ad), stacked: state weight of the adaptation cost J_k.", low=0.0, size="2n")
    adapt_input_weight: tuple[float, ...] = setting(
        (PAPER_H * 25.0,) * 6, "diag(R_ad): input weight of the adaptation cost J_k.", unit="1/(N.m)^2", low=0.0,
        low_open=True, size="n")
    rho_start: float = setting(
        0.0, "rho_0: initial uncertainty bound. Not given by the paper; 0 = no robust action until the adaptation "
        "asks for it.", unit="N.m", low=0.0, high=TORQUE_MAX, fmu=True)
    rho_sensitivity: str = setting(
        "per_second", "dxi_k/drho_{k-1} in the rho update: per_second = -B_c s (the printed (15) with its 1/h, "
        "B = h B_c); discrete = -B s (the exact one-step sensitivity of the discrete model).",
        choices=("per_second", "discrete"), fmu=True)
    rho_cost_torque: str = setting(
        "feedback", "Which torque the adaptation cost J_k of (14) penalises with R_ad: feedback = the whole feedback "
        "torque tau~_s + tau~_r (the paper's notation in section 5); robust = only the robust term tau~_r (a "
        "reading under which rho settles near the (15)-sensitivity scale).", choices=("feedback", "robust"))
    robust_in_constraints: bool = setting(
        True, "RIAPC: include the robust torque (held over the horizon) in the LP's predicted torque, so the "
        "applied torque stays within tau_M. The paper is silent; false is its literal reading (IAPC's LP alone, "
        "the robust term added after it, which can push the torque past tau_M).")
    relinearize_every: int = setting(
        1, "Re-linearise and recompute the gains every this many steps (the paper's cost saving).", unit="steps",
        low=1, high=RELINEARIZE_MAX, fmu=True)
    discretization: str = setting(
        "euler", "Discretisation of the linearised model: euler or zoh.", choices=("euler", "zoh"), fmu=True)
    lookahead: bool = setting(
        True, "Use the nominal torque tau_N(k+j) at future samples in the LP where the reference is known ahead; "
        "false (or an external reference) uses tau_N(k) for every j.", fmu=True)
    gain_tolerance: float = setting(
        1.0e-9, "Relative Frobenius DARE residual a gain update must reach: after one warm Newton-Kleinman step "
        "above it, further Newton steps follow (up to newton_max_iterations).", low=0.0, low_open=True)
    newton_max_iterations: int = setting(
        6, "Cap on the warm Newton-Kleinman steps of one gain update (the bounded step). A residual still above "
        "gain_tolerance after them is reported (StepInfo.gain_flagged), and the next update goes on from the last "
        "iterate; 6 covers a 0.4 rad sensor jump, twice the paper's (docs/derivations.md section 6).",
        unit="steps", low=1, high=100)
    qp_solver: str = setting(
        "osqp", "QP solver of the qp_mpc baseline: osqp or daqp.", choices=("osqp", "daqp"), native=False)
    core: str = setting(
        "auto", "Which implementation steps lq, lq_robust, iapc and riapc: auto = the native core wherever it "
        "implements these settings, the numpy core otherwise (riapc.control.factory.resolve_core; the result "
        "records the one used); native = the compiled C++ core riapc._native (docs/native.md); numpy = the "
        "readable numpy reference it is tested against. Same numbers (closed loops within 1e-9 rad) and the same "
        "ControllerState; qp_mpc runs on numpy only.", choices=("auto", "native", "numpy"), native=False)
    interpolation: str = setting(
        "lm", "Which solutions IAPC and RIAPC interpolate (paper section 3.3, docs/interpolation.md): lm = LQ + ML, "
        "the LP (11) (the paper's choice); lt = LQ + the tail (the previous step's plan shifted by one sample, "
        "re-anchored on the measurement); lmt = LQ + ML + tail, two weights by the exact LP min lambda_ML + "
        "lambda_T; lmt_qp = the same rows, weights minimising the cost (1) (slower). Not lm: the numpy core only; "
        "lq, lq_robust and qp_mpc have no interpolation and ignore it.", choices=("lm", "lt", "lmt", "lmt_qp"),
        native=("lm",), fmu=True)
    linearization: str = setting(
        "state", "Where the linear model (7) and the gains come from: state = linearised at the measured state every "
        "relinearize_every steps (the paper's section 4.2); reference = along the built-in reference before the run "
        "(section 4.1's 'desired trajectory'): A_k, B_k, K_LQ,k, K_ML,k tabulated per reference sample (cached on "
        "disk) and read at the step's sample k, so every step costs the same (riapc.control.schedule, "
        "docs/linearization.md). reference needs the built-in reference (not reference_source = 1) and ignores "
        "relinearize_every.", choices=("state", "reference"), fmu=True)

    def __post_init__(self) -> None:
        fields.check(self)  # every field against its schema (type, range, choices), normalised
        if self.core == "native":  # an explicit core must serve every setting (core = "auto" picks one that does)
            for name, allowed in self.native_limits().items():
                raise SettingsError(f"{name}: {getattr(self, name)!r} runs on the numpy core only (the native core "
                                    f"implements {list(allowed)}); set core = \"auto\" or \"numpy\"")
        by_size = {size: {s.name: len(getattr(self, s.name)) for s in fields.fields_of(type(self)) if s.size == size}
                   for size in ("n", "2n")}
        if len(set(by_size["n"].values())) > 1:
            raise SettingsError(f"{'/'.join(by_size['n'])}: every per-joint field needs one value per joint, "
                                f"got {by_size['n']}")
        n = len(self.tau_max)
        for name, k in by_size["2n"].items():
            if k != 2 * n:
                raise SettingsError(f"{name}: expected {2 * n} values (stacked [q; v]), got {k}")
        if max(self.state_weight) <= 0:
            raise SettingsError("state_weight: V = 0 gives no LQ problem; at least one weight must be > 0")

    def native_limits(self) -> dict[str, tuple[Any, ...]]:
        """The settings whose value the native core does not implement, with the values it does
        (empty: the native core can run these settings)."""
        return {s.name: s.native for s in fields.fields_of(type(self)) if not s.native_supports(getattr(self, s.name))}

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
