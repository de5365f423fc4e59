"""DARE and Newton step against scipy and python-control (independent implementations)."""

import control
import numpy as np
import pytest
import scipy.linalg

import numerics

from riapc.control import riccati
from riapc.control.linearize import Linearizer
from riapc.model.robots import puma560
from riapc.control.settings import ControllerSettings
from riapc.control.weights import lq_ml_weights


Q0 = np.array([0.1, 1.4, -1.7, 0.2, 0.4, 0.1])
V0 = np.array([0.1, -0.2, 0.3, 0.0, 0.1, 0.0])


def _linearise(q, v):
    import pinocchio as pin

    model = puma560()
    lin = Linearizer(model, 0.001)
    tau = pin.rnea(model, model.createData(), q, v, np.zeros(6))
    A, B = np.zeros((12, 12)), np.zeros((12, 6))
    lin.discrete(q, v, tau, A, B)
    return A, B


@pytest.fixture(scope="module")
def puma_AB():
    return _linearise(Q0, V0)


def _weights(ml=False):
    w = lq_ml_weights(ControllerSettings())
    return (w.V_ml, w.W_ml) if ml else (w.V, w.W)


@pytest.mark.parametrize("ml", [False, True])
def test_gain_matches_control_dlqr(puma_AB, ml):
    A, B = puma_AB
    Q, R = _weights(ml)
    P = riccati.solve_dare(A, B, Q, R)
    K = riccati.lq_gain(A, B, P, R)
    K_ref, P_ref, _ = control.dlqr(A, B, Q, R)
    # two QZ solvers, each judged by its own residual: the DARE's perturbation bound (tests/numerics.py)
    assert np.linalg.norm(K - K_ref) <= numerics.gain_difference_bound(A, B, Q, R, P, np.asarray(P_ref))


def test_lyapunov_doubling_vs_scipy():
    rng = np.random.default_rng(0)
    Phi = rng.normal(size=(8, 8))
    Phi *= 0.97 / max(abs(np.linalg.eigvals(Phi)))
    S = np.eye(8)
    P, iters = riccati.lyapunov_doubling(Phi, S)
    P_ref = scipy.linalg.solve_discrete_lyapunov(Phi.T, S)
    # L(X) = X - Phi^T X Phi is linear: ||P - P_ref|| <= ||L^-1|| (both residuals + their rounding, gamma(2n) of the terms)
    sep = np.linalg.svd(np.eye(64) - np.kron(Phi.T, Phi.T), compute_uv=False)[-1]
    res = [np.linalg.norm(X - Phi.T @ X @ Phi - S) + numerics.gamma(16) * (np.linalg.norm(Phi) ** 2 + 1) * np.linalg.norm(X)
           for X in (P, P_ref)]
    assert np.linalg.norm(P - P_ref) <= (res[0] + res[1]) / sep
    assert iters > 5


def test_lyapunov_unstable_raises():
    with pytest.raises(riccati.RiccatiError, match="Schur"):
        riccati.lyapunov_doubling(1.01 * np.eye(3), np.eye(3))


@pytest.mark.parametrize("ml", [False, True])
def test_newton_step_from_nearby_solution_is_exact(puma_AB, ml):
    A, B = puma_AB
    Q, R = _weights(ml)
    # Warm start: the exact solution of a slightly different model (one control step away).
    # (the state moves by about v h = 1e-3 rad and a h = 1e-2 rad/s in one 1 ms step)
    A2, B2 = _linearise(Q0 + 1e-3, V0 + 1e-2)
    P_prev = riccati.solve_dare(A2, B2, Q, R)
    P, K, res, _ = riccati.newton_step(A, B, Q, R, P_prev)
    P_ref = riccati.solve_dare(A, B, Q, R)
    K_ref = riccati.lq_gain(A, B, P_ref, R)
    err0 = np.linalg.norm(riccati.lq_gain(A, B, P_prev, R) - K_ref) / np.linalg.norm(K_ref)
    err1 = np.linalg.norm(K - K_ref) / np.linalg.norm(K_ref)
    # Newton converges quadratically (Hewer): P1 - P* = Phi0^T (P1 - P*) Phi0 + (K0 - K*)^T G* (K0 - K*) exactly, and
    # K1 - K* = G^-1 B^T (P1 - P*) Phi* to first order: the predicted error (x2 for second order) plus K_ref's own
    K0 = riccati.lq_gain(A, B, P_prev, R)
    G, dK0 = R + B.T @ P_ref @ B, K0 - K_ref
    E1 = scipy.linalg.solve_discrete_lyapunov((A - B @ K0).T, dK0.T @ G @ dK0)
    predicted = np.linalg.norm(np.linalg.solve(G, B.T @ E1 @ (A - B @ K_ref)))
    assert np.linalg.norm(K - K_ref) <= 2 * predicted + numerics.gain_difference_bound(A, B, Q, R, P_ref, P_ref)
    assert err1 < 1e-2 * err0  # and it gains: one step from one control step away is well inside the quadratic region
    # the step's residual is dare_residual's, computed in another order: within twice the rounding of its terms
    assert res == pytest.approx(riccati.dare_residual(A, B, Q, R, P), rel=0,
                                abs=2 * numerics.dare_terms(A, B, Q, R, P)["floor"] / np.linalg.norm(P))


def test_newton_step_batched_equals_single(puma_AB):
    A, B = puma_AB
    (Q1, R1), (Q2, R2) = _weights(False), _weights(True)
    P1, P2 = riccati.solve_dare(A, B, Q1, R1), riccati.solve_dare(A, B, Q2, R2)
    Pb, Kb, _, _ = riccati.newton_step(np.stack([A, A]), np.stack([B, B]), np.stack([Q1, Q2]), np.stack([R1, R2]), np.stack([P1, P2]))
    Ps, Ks, _, _ = riccati.newton_step(A, B, Q2, R2, P2)
    # the same step batched or not: two computed solutions of one DARE, each judged by its residual
    assert np.linalg.norm(Kb[1] - Ks) <= numerics.gain_difference_bound(A, B, Q2, R2, Pb[1], Ps)


def test_residual_flags_a_wrong_solution(puma_AB):
    A, B = puma_AB
    Q, R = _weights()
    P = riccati.solve_dare(A, B, Q, R)
    # a 1 % error of P leaves (first order) a residual L(0.01 P) = 0.01 (P - Acl^T P Acl): at least half of it is
    # seen, and QZ's own residual is below 1 % of that
    Acl = A - B @ riccati.lq_gain(A, B, P, R)
    one_percent = 0.01 * np.linalg.norm(P - Acl.T @ P @ Acl) / np.linalg.norm(P)
    assert riccati.dare_residual(A, B, Q, R, 1.01 * P) > 0.5 * one_percent
    assert riccati.dare_residual(A, B, Q, R, P) < 0.01 * one_percent
