"""Pose inverse kinematics of one frame (damped least squares on the log6 error), for the reference
trajectories of :mod:`riapc.model.trajectory`.

The reference solves ~16,000 of these small problems one after the other, so the per-call cost of
numpy's wrappers counts: :func:`solve` and :func:`inv` call the LAPACK kernels of ``np.linalg.solve``
and ``np.linalg.inv`` (numpy's ``_umath_linalg`` gufuncs) themselves, with the same signature and
the same floating-point error state, so they give the same bits and raise the same ``LinAlgError``
on a singular matrix, without the wrappers' type checks (``float64`` arrays only).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

__all__ = ["FrameIK", "solve", "inv"]

_EYE6 = np.eye(6)
_EYE6.setflags(write=False)
_LINALG = getattr(np.linalg, "_umath_linalg", None)  # numpy's own kernels (private: the wrappers are the fallback)


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm(v)`` of a 1-D float64 array, the same arithmetic (``sqrt(v.dot(v))``) without its checks."""
    return math.sqrt(v.dot(v))


def _singular(err: str, flag: int) -> None:
    raise np.linalg.LinAlgError("Singular matrix")  # numpy's own message


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` for a float64 ``(m, m)`` matrix and ``(m,)`` vector: the same gufunc and error state."""
    if _LINALG is None:  # pragma: no cover - a numpy without the private module
        return np.linalg.solve(a, b)
    with np.errstate(call=_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _LINALG.solve1(a, b, signature="dd->d")


def inv(a: np.ndarray) -> np.ndarray:
    """``np.linalg.inv(a)`` for a float64 ``(m, m)`` matrix: the same gufunc and error state."""
    if _LINALG is None:  # pragma: no cover - a numpy without the private module
        return np.linalg.inv(a)
    with np.errstate(call=_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _LINALG.inv(a, signature="d->d")


class FrameIK:
    """Damped-least-squares pose IK of one frame (log6 error in the frame's LOCAL coordinates)."""

    def __init__(self, model: pin.Model, frame: str, tol: float = 1e-10, damping: float = 1e-8):
        self.model = model
        self.data = model.createData()
        self.fid = model.getFrameId(frame)
        self.tol = tol
        self.damping = damping

    def error(self, q: np.ndarray, target: pin.SE3) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.log6(self.data.oMf[self.fid].actInv(target)).vector

    def solve(self, q0: np.ndarray, target: pin.SE3, max_iter: int) -> tuple[np.ndarray, float]:
        """Newton/DLS iterations from ``q0``; returns ``(q, |error|)``."""
        model, data, fid = self.model, self.data, self.fid
        fk, log6, jacobian, jlog6, integrate, local = (pin.framesForwardKinematics, pin.log6, pin.computeFrameJacobian,
                                                       pin.Jlog6, pin.integrate, pin.LOCAL)
        frames = data.oMf
        q = q0.copy()
        fk(model, data, q)
        err = log6(frames[fid].actInv(target)).vector
        nerr = _norm(err)
        lam = self.damping
        for _ in range(max_iter):
            if nerr < self.tol:
                break
            J = jacobian(model, data, q, fid, local)
            # d/dq log6(M^-1 T) = -Jlog6(T^-1 M) J_local  (Pinocchio's IK example)
            Jt = -jlog6(target.actInv(frames[fid])) @ J
            A = Jt @ Jt.T + lam * _EYE6
            dq = -Jt.T @ solve(A, err)
            # limit the step (far-away seeds), then accept if the error decreases
            step = max(map(abs, dq.tolist()))  # = float(np.abs(dq).max()) for finite dq (a NaN is rejected below either way)
            if step > 0.5:
                dq *= 0.5 / step
            q_new = integrate(model, q, dq)
            fk(model, data, q_new)
            err_new = log6(frames[fid].actInv(target)).vector
            n_new = _norm(err_new)
            if n_new < nerr:
                q, err, nerr = q_new, err_new, n_new
                lam = max(lam * 0.1, self.damping)
            else:
                lam = min(lam * 100.0, 1e2)
                fk(model, data, q)  # restore data for q
        return q, nerr
