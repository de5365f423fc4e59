r"""Local linearisation of the manipulator (IAPC step 3, eq. 7), by Pinocchio's ABA derivatives.

.. math::

    \dot{\tilde x} = A_c \tilde x + B_c \tilde\tau, \qquad
    A_c = \begin{bmatrix} 0 & I \\ \partial\ddot q/\partial q & \partial\ddot q/\partial v \end{bmatrix},
    \qquad B_c = \begin{bmatrix} 0 \\ M^{-1} \end{bmatrix}

at the current state (q, v) and torque tau.  Discretisation with sample time h:

* ``"euler"`` (default): :math:`A = I + h A_c`, :math:`B = h B_c` (cheap, O(h^2) per step from ZOH);
* ``"zoh"``: the exact zero-order hold, :math:`\exp(h [[A_c, B_c], [0, 0]])`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from riapc.errors import SettingsError

__all__ = ["Linearizer", "DISCRETIZATIONS"]

DISCRETIZATIONS = ("euler", "zoh")


class Linearizer:
    """Workspace for repeated linearisation of one model (Pinocchio's model/data split).

    Parameters
    ----------
    model : pinocchio.Model
        The controller's (nominal) model; not modified.
    sample_time : float
        h [s].
    discretization : {"euler", "zoh"}

    Attributes
    ----------
    Ac : (2n, 2n) ndarray
    Bc : (2n, n) ndarray
        The continuous-time matrices of the last call (overwritten in place).
    """

    def __init__(self, model: pin.Model, sample_time: float, discretization: str = "euler") -> None:
        if discretization not in DISCRETIZATIONS:
            raise SettingsError(f"discretization: expected one of {DISCRETIZATIONS}, got {discretization!r}")
        self.model = model
        self.data = model.createData()
        self.h = float(sample_time)
        self.discretization = discretization
        n = model.nv
        self.n = n
        self.Ac = np.zeros((2 * n, 2 * n))
        self.Ac[:n, n:] = np.eye(n)
        self.Bc = np.zeros((2 * n, n))
        self._iu = np.triu_indices(n, 1)
        self._eye = np.eye(2 * n)
        self._big = np.zeros((3 * n, 3 * n))

    def continuous(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fill and return ``(Ac, Bc)`` at (q [rad], v [rad/s], tau [N m])."""
        n = self.n
        d = self.data
        pin.computeABADerivatives(self.model, d, q, v, tau)
        self.Ac[n:, :n] = d.ddq_dq
        self.Ac[n:, n:] = d.ddq_dv
        Minv = d.Minv
        Bl = self.Bc[n:]
        Bl[:] = Minv
        # Pinocchio fills only the upper triangle of Minv: mirror it.
        Bl[self._iu[1], self._iu[0]] = Minv[self._iu]
        return self.Ac, self.Bc

    def discrete(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, A: np.ndarray, B: np.ndarray
    ) -> None:
        """Write the discrete-time ``A (2n, 2n)`` and ``B (2n, n)`` in place."""
        Ac, Bc = self.continuous(q, v, tau)
        h = self.h
        if self.discretization == "euler":
            np.multiply(Ac, h, out=A)
            A += self._eye
            np.multiply(Bc, h, out=B)
        else:
            n2 = 2 * self.n
            big = self._big
            big[:n2, :n2] = Ac * h
            big[:n2, n2:] = Bc * h
            import scipy.linalg  # here, not at the top: ~0.3 s of imports that a process stepping the native core never needs

            E = scipy.linalg.expm(big)
            A[:] = E[:n2, :n2]
            B[:] = E[:n2, n2:]
