r"""Infinite-horizon discrete LQ gains: exact DARE, and the warm Newton-Kleinman (Hewer) step.

The paper's cost (1), :math:`J = \sum_{k\ge0} x_{k+1}^T V x_{k+1} + u_k^T W u_k`, differs from the
standard :math:`\sum_{k\ge0} x_k^T V x_k + u_k^T W u_k` only by the constant :math:`x_0^T V x_0`,
so both have the same optimal gain: the DARE with :math:`Q = V`, :math:`R = W`.

.. math::

    P = A^T P A - A^T P B (W + B^T P B)^{-1} B^T P A + V, \qquad
    K = (W + B^T P B)^{-1} B^T P A, \qquad u = -K x.

Why a hand-written Newton step: scipy's ``solve_discrete_are`` costs about 0.9 ms (LQ) and 1.3 ms (ML)
for n = 12 (measured: ``riapc bench``, key ``scipy_dare_us``), and the controller needs two DAREs every 1 ms.  The DARE solution moves slowly along a
trajectory, so one Newton-Kleinman step (Hewer 1971) from the previous solution is accurate to
second order in the change; its Lyapunov equation is solved by the doubling (Smith) iteration, which
batches both problems (LQ and ML) into stacked ``(2, n, n)`` matrix products.  When one step is not
accurate enough (its residual above ``gain_tolerance``), further Newton steps follow, each from the
last, up to a fixed cap (:mod:`riapc.control.gains`): after the first step of a run no QZ solve.
"""

from __future__ import annotations

import numpy as np

from riapc.errors import RiccatiError

__all__ = ["RiccatiError", "solve_dare", "lq_gain", "lyapunov_doubling", "newton_step", "dare_residual"]


def solve_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Stabilising DARE solution by scipy (the reference solver).

    Parameters
    ----------
    A : (nx, nx) ndarray
    B : (nx, nu) ndarray
    Q : (nx, nx) ndarray, symmetric positive semi-definite
    R : (nu, nu) ndarray, symmetric positive definite

    Returns
    -------
    P : (nx, nx) ndarray
    """
    import scipy.linalg  # here, not at the top: ~0.3 s of imports that a process stepping the native core never needs

    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"DARE has no stabilising solution: {exc}") from exc
    return 0.5 * (P + P.T)


def lq_gain(A: np.ndarray, B: np.ndarray, P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """:math:`K = (R + B^T P B)^{-1} B^T P A`, batched over leading dimensions.

    Shapes: ``A (..., nx, nx)``, ``B (..., nx, nu)``, ``P (..., nx, nx)``, ``R (..., nu, nu)``;
    returns ``K (..., nu, nx)``.
    """
    BtP = B.mT @ P
    return np.linalg.solve(R + BtP @ B, BtP @ A)


def lyapunov_doubling(
    Phi: np.ndarray, S: np.ndarray, tol: float = 1e-15, min_iter: int = 0, max_iter: int = 60
) -> tuple[np.ndarray, int]:
    r"""Solve :math:`P = \Phi^T P \Phi + S` by doubling, batched over leading dimensions.

    :math:`P = \sum_{j\ge0} (\Phi^T)^j S \Phi^j`, accumulated as
    :math:`P \leftarrow P + \Phi_i^T P \Phi_i`, :math:`\Phi_{i+1} = \Phi_i^2`: after ``i`` steps
    the sum holds :math:`2^i` terms.  Stops when :math:`\|\Phi_i\|_\infty^2 < tol`, checked only from
    iteration ``min_iter`` on (the count the previous call needed: checks cost as much as products).

    Returns
    -------
    P : (..., nx, nx) ndarray
    iterations : int
        Doublings done (pass it back as ``min_iter`` next time).

    Raises
    ------
    RiccatiError
        ``Phi`` is not Schur stable (the series does not converge in ``max_iter`` doublings).
    """
    P = S.copy()
    F = Phi.copy()
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging series is reported below
        for i in range(1, max_iter + 1):
            P += F.mT @ P @ F
            F = F @ F
            if i >= min_iter:
                size = np.abs(F).sum(axis=-1).max()
                if size * size < tol:
                    return P, i
                if not np.isfinite(size) or size > 1e150:
                    break
    raise RiccatiError("closed loop Phi = A - B K is not Schur stable: the Lyapunov series diverges")


def dare_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Relative Frobenius residual of the DARE at ``P``, batched (one value per problem; inf at P = 0)."""
    K = lq_gain(A, B, P, R)
    At = np.swapaxes(A, -1, -2)
    BtPA = np.swapaxes(B, -1, -2) @ P @ A
    res = At @ P @ A - np.swapaxes(BtPA, -1, -2) @ K + Q - P
    with np.errstate(divide="ignore"):
        return np.linalg.norm(res, axis=(-2, -1)) / np.linalg.norm(P, axis=(-2, -1))


def newton_step(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray, min_iter: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    r"""One Newton-Kleinman (Hewer) step for the DARE, warm-started at ``P``; batched.

    .. math::

        K_0 = (R + B^T P B)^{-1} B^T P A, \quad \Phi = A - B K_0, \quad
        P^+ = \Phi^T P^+ \Phi + Q + K_0^T R K_0, \quad K^+ = (R + B^T P^+ B)^{-1} B^T P^+ A.

    Returns
    -------
    P_new : (..., nx, nx) ndarray
    K_new : (..., nu, nx) ndarray
    residual : (...,) ndarray
        Relative Frobenius DARE residual at ``P_new`` (as :func:`dare_residual`, sharing its products).
    iterations : int
        Doublings of the Lyapunov solve.
    """
    K0 = lq_gain(A, B, P, R)
    Phi = A - B @ K0
    S = Q + K0.mT @ R @ K0
    P_new, iters = lyapunov_doubling(Phi, S, min_iter=min_iter)
    P_new = 0.5 * (P_new + P_new.mT)
    BtP = B.mT @ P_new
    BtPA = BtP @ A
    K_new = np.linalg.solve(R + BtP @ B, BtPA)
    res = A.mT @ (P_new @ A) - BtPA.mT @ K_new + Q - P_new
    rel = np.sqrt((res * res).sum(axis=(-2, -1)) / (P_new * P_new).sum(axis=(-2, -1)))
    return P_new, K_new, rel, iters
