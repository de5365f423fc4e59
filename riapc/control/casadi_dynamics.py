r"""Symbolic forward dynamics of a Pinocchio model in CasADi SX: the articulated-body algorithm (ABA).

``pinocchio.casadi`` is not in the ``pin`` wheel, so :mod:`riapc.control.nmpc_acados` writes the
dynamics of its own (nominal) model from the model's numbers: ``model.jointPlacements`` (the
constant placement of joint i in its parent joint's frame), ``model.inertias`` (body i's mass,
centre of mass and rotational inertia in joint i's frame), the joint axes, ``model.armature`` and
``model.gravity``.  Spatial vectors in Pinocchio's order, linear part first: a motion
:math:`m = (v, \omega)`, a force :math:`f = (f, n)`.  Featherstone's three passes, in the frame of
each joint (Featherstone 2008, Table 7.1; Pinocchio's ``aba``, which adds the armature to
:math:`D_i`):

.. math::

    v_i = {}^iX_{\lambda(i)} v_{\lambda(i)} + S_i \dot q_i, \quad c_i = v_i \times S_i\dot q_i, \quad
    p^A_i = v_i \times^* I_i v_i,

    U_i = I^A_i S_i,\ D_i = S_i^T U_i + J_{m,i},\ u_i = \tau_i - S_i^T p^A_i, \quad
    I^A_{\lambda} \mathrel{+}= X^T (I^A_i - U_i D_i^{-1} U_i^T) X,\
    p^A_{\lambda} \mathrel{+}= X^T (p^A_i + I^a_i c_i + U_i D_i^{-1} u_i),

    a'_i = {}^iX_{\lambda(i)} a_{\lambda(i)} + c_i\ (a_0 = -g), \quad
    \ddot q_i = D_i^{-1}(u_i - U_i^T a'_i), \quad a_i = a'_i + S_i \ddot q_i .

Joints: revolute and prismatic about a fixed axis (Pinocchio's RX/RY/RZ, RevoluteUnaligned,
PX/PY/PZ, PrismaticUnaligned), one degree of freedom each; anything else is a
:class:`~riapc.errors.SettingsError` naming the joint.  Importing this module imports CasADi (the
``peers`` extra): only :mod:`riapc.control.nmpc_acados` does, when it is built.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin

from riapc.errors import SettingsError

__all__ = ["joint_axes", "aba", "forward_dynamics"]

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def joint_axes(model: pin.Model) -> list[tuple[str, np.ndarray]]:
    """Each joint's kind and unit axis in its own frame: ``("R" | "P", (3,) ndarray)``, joints 1..njoints-1.

    Raises
    ------
    SettingsError
        A joint that is not a one-degree-of-freedom revolute or prismatic joint about a fixed axis.
    """
    out = []
    for i in range(1, model.njoints):
        j = model.joints[i]
        name = j.shortname()
        kind = None
        if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
            kind, axis = name[10], np.array(j.extract().axis, dtype=float)
        elif len(name) == 12 and name[:10] == "JointModel" and name[10] in "RP" and name[11] in _AXES:
            kind, axis = name[10], np.array(_AXES[name[11]])
        if kind is None or j.nq != 1 or j.nv != 1:
            raise SettingsError(f"model: joint {model.names[i]!r} is a {name}; nmpc_acados's dynamics support "
                                "revolute and prismatic joints about a fixed axis only")
        out.append((kind, axis / np.linalg.norm(axis)))
    return out


def _skew(w: Any) -> Any:
    return ca.vertcat(ca.horzcat(0, -w[2], w[1]), ca.horzcat(w[2], 0, -w[0]), ca.horzcat(-w[1], w[0], 0))


def _rodrigues(axis: np.ndarray, angle: Any) -> Any:
    """exp(angle [axis]x), (3, 3) SX, for a unit axis."""
    K = ca.SX(_skew(ca.DM(axis)))
    return ca.SX.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * (K @ K)


def _motion_x(R: Any, p: Any) -> Any:
    """The (6, 6) motion transform parent -> child of the placement (R, p) of the child in the parent
    (Pinocchio's ``actInv``): v' = R^T (v - p x w), w' = R^T w."""
    Rt = R.T
    return ca.vertcat(ca.horzcat(Rt, -Rt @ _skew(p)), ca.horzcat(ca.SX.zeros(3, 3), Rt))


def _cross_motion(v: Any, m: Any) -> Any:
    """v x m for spatial motions (linear first)."""
    w = v[3:]
    return ca.vertcat(ca.cross(w, m[:3]) + ca.cross(v[:3], m[3:]), ca.cross(w, m[3:]))


def _cross_force(v: Any, f: Any) -> Any:
    """v x* f for a spatial motion v and force f (linear first)."""
    w = v[3:]
    return ca.vertcat(ca.cross(w, f[:3]), ca.cross(w, f[3:]) + ca.cross(v[:3], f[:3]))


def aba(model: pin.Model, q: Any, v: Any, tau: Any) -> Any:
    """Forward dynamics ``qdd = M(q)^-1 (tau - b(q, v))`` as a CasADi expression (Pinocchio's ``aba``).

    Parameters
    ----------
    model : pinocchio.Model
        Revolute/prismatic joints (:func:`joint_axes`), ``nq == nv == n``.
    q : (n,) SX [rad | m]
    v : (n,) SX [rad/s | m/s]
    tau : (n,) SX [N m | N]
        Joint torques (forces for a prismatic joint).

    Returns
    -------
    (n, 1) SX [rad/s^2 | m/s^2]
        The joint accelerations, with ``model.armature`` on the diagonal of M and gravity
        ``model.gravity``; no friction (as ``pin.aba``).
    """
    axes = joint_axes(model)
    n = len(axes)
    parents = [model.parents[i] for i in range(model.njoints)]
    S = [ca.DM(np.concatenate([a, np.zeros(3)]) if k == "P" else np.concatenate([np.zeros(3), a])) for k, a in axes]
    arm = np.asarray(model.armature, dtype=float)
    X, vel, c, IA, pA = [None] * (n + 1), [ca.SX.zeros(6)] * (n + 1), [None] * (n + 1), [None] * (n + 1), \
        [None] * (n + 1)
    for i in range(1, n + 1):
        kind, axis = axes[i - 1]
        M0 = model.jointPlacements[i]
        R0, p0 = ca.DM(M0.rotation), ca.DM(M0.translation)
        if kind == "R":
            R, p = R0 @ _rodrigues(axis, q[i - 1]), ca.SX(p0)
        else:
            R, p = ca.SX(R0), p0 + R0 @ ca.DM(axis) * q[i - 1]
        X[i] = _motion_x(R, p)
        vj = S[i - 1] * v[i - 1]
        vel[i] = X[i] @ vel[parents[i]] + vj
        c[i] = _cross_motion(vel[i], vj)
        IA[i] = ca.SX(ca.DM(model.inertias[i].matrix()))
        pA[i] = _cross_force(vel[i], IA[i] @ vel[i])
    U, D, u = [None] * (n + 1), [None] * (n + 1), [None] * (n + 1)
    for i in range(n, 0, -1):
        Si = S[i - 1]
        U[i] = IA[i] @ Si
        D[i] = Si.T @ U[i] + arm[i - 1]
        u[i] = tau[i - 1] - Si.T @ pA[i]
        lam = parents[i]
        if lam > 0:
            Ia = IA[i] - (U[i] @ U[i].T) / D[i]
            pa = pA[i] + Ia @ c[i] + U[i] * (u[i] / D[i])
            IA[lam] = IA[lam] + X[i].T @ Ia @ X[i]
            pA[lam] = pA[lam] + X[i].T @ pa
    g = model.gravity
    acc = [ca.SX(ca.DM(-np.concatenate([g.linear, g.angular])))] + [None] * n
    qdd = [None] * n
    for i in range(1, n + 1):
        a_ = X[i] @ acc[parents[i]] + c[i]
        qdd[i - 1] = (u[i] - U[i].T @ a_) / D[i]
        acc[i] = a_ + S[i - 1] * qdd[i - 1]
    return ca.vertcat(*qdd)


def forward_dynamics(model: pin.Model) -> tuple[Any, Any, Any]:
    """The explicit ODE of the state x = [q; v] with input u = tau: ``(x, u, xdot)`` as SX.

    Returns
    -------
    x : (2n, 1) SX
        Symbols [q [rad]; v [rad/s]].
    u : (n, 1) SX
        Symbols tau [N m].
    xdot : (2n, 1) SX
        [v; aba(q, v, tau)].
    """
    n = model.nv
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", n)
    return x, u, ca.vertcat(x[n:], aba(model, x[:n], x[n:], u))
