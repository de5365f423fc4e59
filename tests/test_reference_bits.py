"""Issue 22 item 1: the pick-and-place reference computed with less Python around the same kernels
(:mod:`riapc.model.ik`: numpy's LAPACK gufuncs called directly, pinocchio's functions bound once) gives
the bits of the per-sample code before (9889a2a, kept below as it was), so no golden trace and no
section 6 number moves.  Equality here is exact: the same operations in the same order on the same inputs."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from riapc.model import ik, robots, trajectory
from riapc.model.reference import nominal_torques
from riapc.store import cache


class _OldFrameIK:
    """riapc.model.ik.FrameIK of 9889a2a."""

    def __init__(self, model: pin.Model, frame: str, tol: float = 1e-10, damping: float = 1e-8):
        self.model, self.data, self.fid, self.tol, self.damping = model, model.createData(), model.getFrameId(frame), tol, damping

    def error(self, q: np.ndarray, target: pin.SE3) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.log6(self.data.oMf[self.fid].actInv(target)).vector

    def solve(self, q0: np.ndarray, target: pin.SE3, max_iter: int) -> tuple[np.ndarray, float]:
        model, data = self.model, self.data
        q = q0.copy()
        err = self.error(q, target)
        nerr = math.sqrt(err.dot(err))
        lam = self.damping
        for _ in range(max_iter):
            if nerr < self.tol:
                break
            J = pin.computeFrameJacobian(model, data, q, self.fid, pin.LOCAL)
            Jt = -pin.Jlog6(target.actInv(data.oMf[self.fid])) @ J
            A = Jt @ Jt.T + lam * np.eye(6)
            dq = -Jt.T @ np.linalg.solve(A, err)
            step = float(np.abs(dq).max())
            if step > 0.5:
                dq *= 0.5 / step
            q_new = pin.integrate(model, q, dq)
            err_new = self.error(q_new, target)
            n_new = math.sqrt(err_new.dot(err_new))
            if n_new < nerr:
                q, err, nerr = q_new, err_new, n_new
                lam = max(lam * 0.1, self.damping)
            else:
                lam = min(lam * 100.0, 1e2)
                self.error(q, target)
        return q, nerr


def _old_joint_path(model: pin.Model, pts: np.ndarray, R: np.ndarray, q_seed: np.ndarray, T: np.ndarray, D: np.ndarray,
                    h: float) -> tuple[np.ndarray, ...]:
    """The per-sample loop of riapc.model.trajectory.pick_and_place of 9889a2a (its checks left out)."""
    n, S = model.nv, pts.shape[0] - 1
    starts = D[0] + np.concatenate([[0.0], np.cumsum(T[:-1] + D[1:-1])])
    N = int(np.floor(float(D.sum() + T.sum()) / h + 1e-9)) + 1
    t = h * np.arange(N)
    p, v, a, seg = np.empty((N, 3)), np.zeros((N, 3)), np.zeros((N, 3)), np.full(N, -1, dtype=int)
    p[:] = pts[0]
    for i in range(S):
        t0, t1 = starts[i], starts[i] + T[i]
        p[t >= t1] = pts[i + 1]
        inside = (t > t0) & (t < t1)
        sig, dsig, ddsig = trajectory.quintic((t[inside] - t0) / T[i])
        dp = pts[i + 1] - pts[i]
        p[inside], v[inside], a[inside], seg[inside] = pts[i] + sig[:, None] * dp, (dsig / T[i])[:, None] * dp, \
            (ddsig / T[i] ** 2)[:, None] * dp, i
    solver = _OldFrameIK(model, "ee")
    data, fid = solver.data, solver.fid
    q_prev, _ = solver.solve(q_seed, pin.SE3(R, pts[0]), max_iter=500)
    q, qd, qdd, zero = np.empty((N, n)), np.zeros((N, n)), np.zeros((N, n)), np.zeros(n)
    twist, dtwist = np.hstack([v, np.zeros((N, 3))]), np.hstack([a, np.zeros((N, 3))])
    waypoint_q = q_prev
    for k in range(N):
        if seg[k] < 0:
            if k > 0 and seg[k - 1] >= 0:
                waypoint_q, _ = solver.solve(q_prev, pin.SE3(R, pts[seg[k - 1] + 1]), max_iter=100)
            q[k] = q_prev = waypoint_q
            continue
        qk, _ = solver.solve(q_prev, pin.SE3(R, p[k]), max_iter=100)
        J = pin.computeFrameJacobian(model, data, qk, fid, pin.LOCAL_WORLD_ALIGNED)
        Jinv = np.linalg.inv(J) if n == 6 else np.linalg.pinv(J)
        qdk = Jinv @ twist[k]
        pin.forwardKinematics(model, data, qk, qdk, zero)
        pin.updateFramePlacements(model, data)
        bias = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).vector
        q[k], qd[k], qdd[k] = qk, qdk, Jinv @ (dtwist[k] - bias)
        q_prev = qk
    return t, q, qd, qdd, nominal_torques(model, q, qd, qdd)


def _same_bits(x: np.ndarray, y: np.ndarray) -> bool:
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


@pytest.mark.parametrize("closed", [True, False])
def test_reference_equals_the_per_sample_code_bit_for_bit(closed: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(cache.ENV_OFF, "1")  # computed here, not read back
    model = robots.puma560()
    w, R, q_seed = trajectory.puma560_waypoints(model)
    T, D, h = np.array([0.4, 0.3, 0.5, 0.35])[:4 if closed else 3], np.array([0.05, 0.1, 0.0, 0.1, 0.05])[:5 if closed else 4], 1e-3
    ref = trajectory.pick_and_place(model, waypoints=w, segment_time=T, dwell=D, h=h, q_seed=q_seed, rotation=R,
                                    closed=closed)
    pts = np.vstack([w, w[:1]]) if closed else w
    old = _old_joint_path(model, pts, R, q_seed, T, D, h)
    assert ref.n_samples == old[0].size > 1000
    for name, arr in zip(("t", "q", "qd", "qdd", "tau"), old):
        assert _same_bits(getattr(ref, name), arr), name


def test_ik_kernels_equal_numpy_and_raise_as_numpy() -> None:
    rng = np.random.default_rng(22)
    for _ in range(50):
        a, b = rng.standard_normal((6, 6)), rng.standard_normal(6)
        assert _same_bits(ik.solve(a, b), np.linalg.solve(a, b)) and _same_bits(ik.inv(a), np.linalg.inv(a))
        f = np.asfortranarray(a)  # pinocchio's Jacobians are column-major
        assert _same_bits(ik.inv(f), np.linalg.inv(f)) and _same_bits(ik.solve(f, b), np.linalg.solve(f, b))
    singular = np.ones((6, 6))
    for fn in (lambda: ik.solve(singular, np.ones(6)), lambda: ik.inv(singular)):
        with pytest.raises(np.linalg.LinAlgError, match="Singular matrix"):
            fn()
