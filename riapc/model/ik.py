"""Pose inverse kinematics of one frame (damped least squares on the log6 error), for the reference
trajectories of :mod:`riapc.model.trajectory`.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

__all__ = ["FrameIK"]

_EYE6 = np.eye(6)
_EYE6.setflags(write=False)


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm(v)`` of a 1-D float64 array, the same arithmetic (``sqrt(v.dot(v))``) without its checks."""
    return math.sqrt(v.dot(v))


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
        model, data = self.model, self.data
        q = q0.copy()
        err = self.error(q, target)
        nerr = _norm(err)
        lam = self.damping
        for _ in range(max_iter):
            if nerr < self.tol:
                break
            J = pin.computeFrameJacobian(model, data, q, self.fid, pin.LOCAL)
            # d/dq log6(M^-1 T) = -Jlog6(T^-1 M) J_local  (Pinocchio's IK example)
            Jt = -pin.Jlog6(target.actInv(data.oMf[self.fid])) @ J
            A = Jt @ Jt.T + lam * _EYE6
            dq = -Jt.T @ np.linalg.solve(A, err)
            # limit the step (far-away seeds), then accept if the error decreases
            step = float(np.abs(dq).max())
            if step > 0.5:
                dq *= 0.5 / step
            q_new = pin.integrate(model, q, dq)
            err_new = self.error(q_new, target)
            n_new = _norm(err_new)
            if n_new < nerr:
                q, err, nerr = q_new, err_new, n_new
                lam = max(lam * 0.1, self.damping)
            else:
                lam = min(lam * 100.0, 1e2)
                self.error(q, target)  # restore data for q
        return q, nerr
