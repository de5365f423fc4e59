"""``riapc verify`` along a reference: every check of :mod:`riapc.experiments.verify.checks` at
every ``stride``-th sample, with the running controller's gains (method: the package docstring).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from riapc.control import riccati
from riapc.control.perturbation import Controller
from riapc.control.linearize import Linearizer
from riapc.control.settings import ControllerSettings
from riapc.control.weights import lq_ml_weights
from riapc.errors import VerifyError
from riapc.experiments.verify.checks import (
    GAIN_TOLERANCE, N_FREQ, dlqr_gains, interpolated_radii, lmt_radii, lmt_weights, loop_margins, rel_err,
    stationarity_err,
)
from riapc.model.trajectory import nominal_torques
from riapc.report.progress import progress_bar

__all__ = ["DEFAULT_STRIDE", "GainSource", "VerifyResult", "verify"]

#: The stride the CLI should use by default: every 100 samples (0.1 s at h = 1 ms): 236 points of
#: the 23.5 s PUMA-560 reference in ~45 s on an unloaded machine (~0.18 s per point; see docs/verify.md).
DEFAULT_STRIDE = 100


class GainSource(Protocol):
    """What :func:`verify` needs of a controller: ``step`` along the reference and ``gains``."""

    def step(self, t: float, q: np.ndarray, qd: np.ndarray) -> Any: ...

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray | None]: ...


@dataclasses.dataclass(frozen=True)
class VerifyResult:
    """Summary and per-point arrays of :func:`verify` (P check points, G alphas, n joints)."""

    summary: dict[str, Any]
    """The verify.json content (see :func:`write`)."""
    t: np.ndarray
    """(P,) check-point times [s]."""
    index: np.ndarray
    """(P,) check-point sample indices [-]."""
    alphas: np.ndarray
    """(G,) interpolation grid in [0, 1]."""
    gain_rel_err: dict[str, np.ndarray]
    """(P,) relative Frobenius gain differences to control.dlqr, keys "lq_exact", "lq_controller",
    "ml_exact", "ml_controller"; and the controller gains' :func:`stationarity_err`, keys
    "lq_stationarity", "ml_stationarity" [-]."""
    radius: dict[str, np.ndarray]
    """(P,) spectral radii [-], keys "lq", "ml", "interpolated" (worst a), "uncertain_lq",
    "uncertain_interpolated" (worst a), "lmt", "uncertain_lmt" (worst weights of the LT/LMT law with
    the tail, :func:`~riapc.experiments.verify.checks.lmt_radii`)."""
    radius_alpha: np.ndarray
    """(P, G) nominal interpolated radii per a [-]."""
    uncertain_radius_alpha: np.ndarray
    """(P, G) uncertain-plant interpolated radii per a [-]."""
    gain_margin_db: np.ndarray
    """(P, n) signed gain margin of the LQ loop broken at each input [dB]."""
    phase_margin_deg: np.ndarray
    """(P, n) phase margin of the LQ loop broken at each input [deg]."""
    seconds: float
    """Wall time of the whole check [s]."""

    @property
    def points(self) -> int:
        """Number of check points P."""
        return int(self.t.size)

    def failures(self, gain_tolerance: float = GAIN_TOLERANCE) -> list[str]:
        """Human-readable reasons the check fails (empty: everything passed)."""
        s = self.summary
        out = []
        for key, err in s["gain_rel_err_max"].items():
            if not err <= gain_tolerance:
                out.append(f"gain {key}: relative difference to control.dlqr {err:.3g} > {gain_tolerance:g}")
        for key, r in s["spectral_radius_max"].items():
            if not r < 1.0:
                out.append(f"spectral radius {key}: {r:.6f} >= 1 (unstable)")
        for key in ("gain_margin_min_db", "phase_margin_min_deg"):
            if not s[key] > 0.0:
                out.append(f"{key}: {s[key]:.3g} <= 0")
        if not s.get("lmt_radius_mismatch", 0.0) <= LMT_MISMATCH_TOLERANCE:
            out.append(f"lmt: python-control's closed loop and tail.closed_loop differ by {s['lmt_radius_mismatch']:.3g}")
        return out

    @property
    def passed(self) -> bool:
        """True when :meth:`failures` is empty."""
        return not self.failures()


#: Largest difference between the LMT loop's radius by python-control and by riapc's own matrix [-].
LMT_MISMATCH_TOLERANCE = 1.0e-8


def _model_nv(model: Any, name: str) -> int:
    if not isinstance(model, pin.Model):
        raise TypeError(f"{name}: expected a pinocchio.Model, got {type(model).__name__}")
    return int(model.nv)


def verify(
    controller_model: pin.Model,
    reference: Any,
    settings: ControllerSettings,
    plant_model: pin.Model | None = None,
    stride: int = 10,
    alpha_grid: int = 11,
    *,
    lmt_grid: int = 6,
    t_end: float | None = None,
    controller: GainSource | None = None,
    n_freq: int = N_FREQ,
    progress: Callable[[int, int], None] | bool | None = None,
) -> VerifyResult:
    """Check the gains and the linearised closed-loop stability along ``reference``.

    Parameters
    ----------
    controller_model : pinocchio.Model
        The controller's (nominal) model, n joints.
    reference : riapc.model.trajectory.Reference
        ``h`` [s] (must equal ``settings.sample_time``), ``t (N,)`` [s], ``q, qd, qdd, tau (N, n)``.
    settings : ControllerSettings
        Weights, ML factors, sample time, discretisation, ``relinearize_every``.
    plant_model : pinocchio.Model, optional
        The uncertain plant (e.g. :func:`riapc.model.robots.perturbed`); ``None`` uses the controller's
        model (then the "uncertain" radii equal the nominal ones).
    stride : int
        Check every ``stride``-th sample, starting at sample 0 [samples].
    alpha_grid : int
        Number G >= 2 of evenly spaced a in [0, 1] for the interpolated loop.
    lmt_grid : int
        Points per side G >= 2 of the LT/LMT weight triangle (G (G + 1) / 2 weights, vertices included).
    t_end : float, optional
        Last time to check [s] (default: the whole reference); the controller is stepped only
        that far.
    controller : object with ``step(t, q, qd)`` and ``gains``, optional
        The controller whose gains are verified; default a fresh
        ``Controller("iapc", controller_model, reference, settings)``.  It is stepped from the first
        sample with :math:`q = q_d`, :math:`\\dot q = \\dot q_d` at every sample.
    n_freq : int
        Frequency points of the margin computation.
    progress : callable(done, total) or bool, optional
        Called after each check point; ``None`` shows progress on stderr (a tqdm bar on a
        terminal, else a few plain lines: :func:`riapc.report.progress.progress_bar`), ``False``
        shows nothing.

    Returns
    -------
    VerifyResult

    Raises
    ------
    VerifyError
        Bad ``stride``, ``alpha_grid``, ``t_end``, or a reference/plant that does not fit.
    TypeError
        ``settings`` or a model of the wrong type.
    """
    t_start = time.perf_counter()
    n = _model_nv(controller_model, "controller_model")
    if not isinstance(settings, ControllerSettings):
        raise TypeError(f"settings: expected ControllerSettings, got {type(settings).__name__}")
    settings.check_joints(n)
    plant_model = controller_model if plant_model is None else plant_model
    if _model_nv(plant_model, "plant_model") != n:
        raise VerifyError(f"plant_model: has {plant_model.nv} joints, the controller's model {n}")
    for name in ("h", "t", "q", "qd", "qdd", "tau"):
        if not hasattr(reference, name):
            raise TypeError(f"reference: expected a riapc.model.trajectory.Reference (no attribute {name!r})")
    if reference.q.ndim != 2 or reference.q.shape[1] != n:
        raise VerifyError(f"reference: has shape {reference.q.shape}, expected (N, {n})")
    h = float(reference.h)
    if abs(h - settings.sample_time) > 1e-12:
        raise VerifyError(f"reference: h = {h} s differs from settings.sample_time = {settings.sample_time} s")
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise VerifyError(f"stride: must be an integer >= 1, got {stride!r}")
    if isinstance(alpha_grid, bool) or not isinstance(alpha_grid, (int, np.integer)) or alpha_grid < 2:
        raise VerifyError(f"alpha_grid: must be an integer >= 2, got {alpha_grid!r}")
    if isinstance(lmt_grid, bool) or not isinstance(lmt_grid, (int, np.integer)) or lmt_grid < 2:
        raise VerifyError(f"lmt_grid: must be an integer >= 2, got {lmt_grid!r}")
    N = int(reference.t.size)
    k_last = N - 1
    if t_end is not None:
        if not isinstance(t_end, (int, float)) or isinstance(t_end, bool) or not math.isfinite(t_end):
            raise VerifyError(f"t_end: must be a finite time [s], got {t_end!r}")
        if t_end < reference.t[0]:
            raise VerifyError(f"t_end: {t_end} s is before the reference's start {reference.t[0]} s")
        k_last = min(k_last, int(math.floor((t_end - reference.t[0]) / h + 1e-9)))
    checks = np.arange(0, k_last + 1, int(stride))
    P = checks.size
    alphas = np.linspace(0.0, 1.0, int(alpha_grid))
    r = settings.relinearize_every

    ctrl = controller if controller is not None else Controller("iapc", controller_model, reference, settings)
    lin = Linearizer(controller_model, h, settings.discretization)
    lin_p = Linearizer(plant_model, h, settings.discretization)
    V, W, V_ml, W_ml = (w := lq_ml_weights(settings)).V, w.W, w.V_ml, w.W_ml
    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, n))
    Ap = np.zeros_like(A)
    Bp = np.zeros_like(B)

    err = {key: np.empty(P) for key in ("lq_exact", "lq_controller", "ml_exact", "ml_controller",
                                         "lq_stationarity", "ml_stationarity")}
    rad = {key: np.empty(P) for key in ("lq", "ml", "interpolated", "uncertain_lq", "uncertain_interpolated",
                                         "lmt", "uncertain_lmt")}
    weights = lmt_weights(lmt_grid)
    lmt_mismatch = 0.0
    rad_a = np.empty((P, alphas.size))
    urad_a = np.empty((P, alphas.size))
    gm = np.empty((P, n))
    pm = np.empty((P, n))

    bar = progress_bar(P, "verify", "pt", sys.stderr) if progress is None else None  # tqdm, or plain lines

    k_done = -1
    for p, k in enumerate(checks):
        while k_done < k:  # the running controller, on the reference, every sample
            k_done += 1
            ctrl.step(float(reference.t[k_done]), reference.q[k_done], reference.qd[k_done])
        K_lq_c, K_ml_c = ctrl.gains
        if K_ml_c is None:
            raise VerifyError("controller: has no ML gain (use an interpolating controller such as 'iapc')")
        kl = (k // r) * r
        q, qd = reference.q[kl], reference.qd[kl]
        lin.discrete(q, qd, reference.tau[kl], A, B)
        K_lq_x = riccati.lq_gain(A, B, riccati.solve_dare(A, B, V, W), W)
        K_ml_x = riccati.lq_gain(A, B, riccati.solve_dare(A, B, V_ml, W_ml), W_ml)
        K_lq_d, K_ml_d = dlqr_gains(A, B, settings)
        err["lq_exact"][p] = rel_err(K_lq_x, K_lq_d)
        err["lq_controller"][p] = rel_err(K_lq_c, K_lq_d)
        err["ml_exact"][p] = rel_err(K_ml_x, K_ml_d)
        err["ml_controller"][p] = rel_err(K_ml_c, K_ml_d)
        err["lq_stationarity"][p] = stationarity_err(A, B, K_lq_c, V, W)
        err["ml_stationarity"][p] = stationarity_err(A, B, K_ml_c, V_ml, W_ml)

        rad_a[p] = interpolated_radii(A, B, K_lq_c, K_ml_c, h, alphas)
        rad["lq"][p] = rad_a[p, 0]
        rad["ml"][p] = rad_a[p, -1]
        rad["interpolated"][p] = rad_a[p].max()

        tau_p = nominal_torques(plant_model, q[None], qd[None], reference.qdd[kl][None])[0]
        lin_p.discrete(q, qd, tau_p, Ap, Bp)
        urad_a[p] = interpolated_radii(Ap, Bp, K_lq_c, K_ml_c, h, alphas)
        rad["uncertain_lq"][p] = urad_a[p, 0]
        rad["uncertain_interpolated"][p] = urad_a[p].max()
        for key, (Aq, Bq) in (("lmt", (A, B)), ("uncertain_lmt", (Ap, Bp))):
            radii, mis = lmt_radii(A, B, K_lq_c, K_ml_c, h, weights, Aq, Bq)
            rad[key][p] = radii.max()
            lmt_mismatch = max(lmt_mismatch, mis)

        gm[p], pm[p] = loop_margins(A, B, K_lq_c, h, n_freq)
        if bar is not None:
            bar.update(1)
        elif callable(progress):
            progress(p + 1, P)
    if bar is not None:
        bar.close()

    def worst(x: np.ndarray) -> float:
        return float(np.max(x)) if x.size else float("nan")

    summary = {
        "points": int(P),
        "gain_rel_err_max": {
            "lq": max(worst(err["lq_exact"]), worst(err["lq_controller"])),
            "ml": max(worst(err["ml_exact"]), worst(err["ml_controller"])),
        },
        "spectral_radius_max": {key: worst(v) for key, v in rad.items()},
        "gain_margin_min_db": float(np.min(np.abs(gm))) if gm.size else float("nan"),
        "phase_margin_min_deg": float(np.min(pm)) if pm.size else float("nan"),
        "lmt_radius_mismatch": lmt_mismatch,
    }
    return VerifyResult(
        summary=summary, t=np.asarray(reference.t)[checks].copy(), index=checks, alphas=alphas,
        gain_rel_err=err, radius=rad, radius_alpha=rad_a, uncertain_radius_alpha=urad_a,
        gain_margin_db=gm, phase_margin_deg=pm, seconds=time.perf_counter() - t_start,
    )
