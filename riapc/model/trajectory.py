"""The paper's pick-and-place reference (section 6, Fig. 2).

The sampled :class:`~riapc.model.reference.Reference` (desired joint trajectory at a fixed period
``h`` and its offline nominal torques, step 1 of the paper's algorithm) lives in
:mod:`riapc.model.reference` and is re-exported here.

:func:`pick_and_place` joins task-space points by straight Cartesian segments of the ``"ee"`` frame
with a quintic time scaling (zero velocity and acceleration at every point), a fixed tool
orientation, and dwells at the points.  Joint positions come from damped-least-squares inverse
kinematics on Pinocchio (``pin.log6`` error in the LOCAL frame, warm-started from the previous
sample, iterated to a 1e-9 residual); joint velocities and accelerations are the analytic
differential IK ``qd = J^+ xdot``, ``qdd = J^+ (xddot - Jdot qd)``, so they are consistent with
``q`` (checked by finite differences in the tests).

Run ``python -m riapc.model.trajectory`` to print the default reference's timings and margins.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from riapc.errors import IKError, TrajectoryError
from riapc.model import refcache
from riapc.model.ik import FrameIK, inv
from riapc.model.reference import Reference, check_h as _check_h, check_waypoints as _check_waypoints, nominal_torques

__all__ = [
    "DEFAULT_DWELL", "DEFAULT_SEGMENT_TIME", "DISTURBANCE_TIMES", "PUMA560_POSES_DEG", "PUMA560_Q_SEED_DEG",
    "IKError", "Reference", "TrajectoryError", "computed_defaults", "default_reference", "prime_defaults",
    "pick_and_place", "puma560_waypoints", "nominal_torques", "quintic", "summary"
]


# --------------------------------------------------------------------------------------------------
# PUMA-560 defaults (chosen once; see docs/reference.md)
# --------------------------------------------------------------------------------------------------

#: Joint configurations [deg] whose ``"ee"`` positions (FK) are the default task-space points
#: P1..P4.  Upper arm within ~25 deg of vertical and forearm raised, so the gravity torque on joints
#: 2 and 3 stays far below tau_M; ``q5`` far from the wrist singularity ``q5 = 0``.  Only the
#: positions are used (the wrist angles of P2..P4 follow from the fixed orientation of P1).  The
#: wrist centre (= {6}'s origin, as d6 = 0) stays >= 0.12 m from the shoulder singularity and the
#: elbow is bent by >= 30 deg (q3 = -90 deg is the stretched arm).
PUMA560_POSES_DEG = np.array(
    [
        [-25.0, 80.0, -45.0, 0.0, 50.0, 0.0],
        [-25.0, 100.0, -60.0, 0.0, 50.0, 0.0],
        [25.0, 100.0, -60.0, 0.0, 50.0, 0.0],
        [25.0, 80.0, -45.0, 0.0, 50.0, 0.0],
    ]
)
#: IK seed for the first point [deg] (= the first pose).
PUMA560_Q_SEED_DEG = PUMA560_POSES_DEG[0].copy()
#: Duration of each Cartesian segment [s].
DEFAULT_SEGMENT_TIME = 4.0
#: Dwells [s]: before the first segment, between segments, after the last one
#: (path P1 -> P2 -> P3 -> P4 -> P1, total 2 + 4*4 + 3*1.5 + 1 = 23.5 s).
DEFAULT_DWELL = (2.0, 1.5, 1.5, 1.5, 1.0)
#: The paper's disturbance instants [s] (additive position disturbances, section 6.1).
DISTURBANCE_TIMES = (4.8, 16.0)


def puma560_waypoints(model: pin.Model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The default PUMA-560 task-space points, tool orientation and IK seed.

    Returns
    -------
    waypoints : (4, 3) ndarray [m]
        ``"ee"`` positions of :data:`PUMA560_POSES_DEG` (world frame).
    rotation : (3, 3) ndarray
        ``"ee"`` orientation of the first pose (held fixed along the path).
    q_seed : (6,) ndarray [rad]
    """
    data = model.createData()
    fid = model.getFrameId("ee")
    pts = []
    rot = None
    for row in np.deg2rad(PUMA560_POSES_DEG):
        pin.framesForwardKinematics(model, data, row)
        pts.append(data.oMf[fid].translation.copy())
        if rot is None:
            rot = data.oMf[fid].rotation.copy()
    return np.array(pts), rot, np.deg2rad(PUMA560_Q_SEED_DEG)


# --------------------------------------------------------------------------------------------------
# Pick-and-place
# --------------------------------------------------------------------------------------------------


def quintic(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic time scaling ``sigma = 10 s^3 - 15 s^4 + 6 s^5`` and its first two derivatives in ``s``.

    Parameters
    ----------
    s : ndarray
        Normalised time in [0, 1] (clipped).

    Returns
    -------
    sigma, dsigma, ddsigma : ndarray
        Same shape as ``s``; ``sigma(0)=0``, ``sigma(1)=1``, first and second derivatives zero at both ends.
    """
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return (
        s**3 * (10.0 - 15.0 * s + 6.0 * s**2),
        30.0 * s**2 * (1.0 - s) ** 2,
        60.0 * s * (1.0 - s) * (1.0 - 2.0 * s),
    )


def _per_item(value: float | Sequence[float], count: int, name: str, strict_positive: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(count, float(arr))
    if arr.shape != (count,):
        raise TrajectoryError(f"{name}: expected a number or {count} numbers [s], got shape {arr.shape}")
    bad = ~np.isfinite(arr) | ((arr <= 0.0) if strict_positive else (arr < 0.0))
    if np.any(bad):
        cond = "> 0" if strict_positive else ">= 0"
        raise TrajectoryError(f"{name}: every value must be finite and {cond} s, got {arr.tolist()}")
    return arr


def pick_and_place(
    model: pin.Model,
    waypoints: np.ndarray | None = None,
    segment_time: float | Sequence[float] = DEFAULT_SEGMENT_TIME,
    dwell: float | Sequence[float] = DEFAULT_DWELL,
    h: float = 0.001,
    q_seed: np.ndarray | None = None,
    rotation: np.ndarray | None = None,
    closed: bool = True,
    frame: str = "ee",
) -> Reference:
    """A pick-and-place reference joining task-space points by straight Cartesian segments.

    The ``frame`` origin moves on straight lines P1 -> P2 -> ... -> PP (-> P1 if ``closed``) with the
    quintic scaling of :func:`quintic`, holding the fixed orientation ``rotation``; it rests at each
    point for the given dwell.  Joint positions by DLS IK warm-started from the previous sample
    (residual <= 1e-9 m and rad), ``qd = J^-1 xdot``, ``qdd = J^-1 (xddot - Jdot qd)`` (LOCAL_WORLD_ALIGNED
    frame Jacobian; pseudo-inverse if ``n != 6``), ``tau = RNEA(q, qd, qdd)`` with armature.
    A reference computed before from the same arm and inputs is read from the user cache, bit for
    bit (:mod:`riapc.model.refcache`, docs/cache.md; ``RIAPC_NO_CACHE=1`` turns it off).

    Parameters
    ----------
    model : pinocchio.Model
        Any arm with ``nq == nv`` and a frame named ``frame``.
    waypoints : (P, 3) array_like [m], optional
        Task-space points in the world frame.  Default (only for the PUMA-560, ``model.name ==
        "puma560"``): :func:`puma560_waypoints`.
    segment_time : float or (S,) array_like [s]
        Duration of each segment, S = P (closed) or P - 1.
    dwell : float or (S + 1,) array_like [s]
        Rest before the first segment, between segments and after the last one.
    h : float
        Sampling period [s] (> 0).
    q_seed : (n,) array_like [rad], optional
        IK seed for the first point; default the PUMA-560 first pose, or the model's neutral
        configuration.
    rotation : (3, 3) array_like, optional
        Fixed world orientation of ``frame``; default its orientation at ``q_seed``.
    closed : bool
        Return to the first point at the end.
    frame : str
        Name of the tool frame.

    Returns
    -------
    Reference

    Raises
    ------
    TrajectoryError
        An invalid argument (the message names it), or a path sample outside the joint limits.
    IKError
        A waypoint or a path sample that the IK cannot reach (error > 1e-9 after the iterations).
    """
    h = _check_h(h)
    if model.nq != model.nv:
        raise TrajectoryError("model: only nq == nv models are supported")
    if not model.existFrame(frame):
        raise TrajectoryError(f"frame: model has no frame {frame!r}")
    n = model.nv
    is_puma = model.name == "puma560" and n == 6
    if waypoints is None:
        if not is_puma:
            raise TrajectoryError(f"waypoints: required for model {model.name!r} (defaults exist only for the PUMA-560)")
        w, r_def, qs_def = puma560_waypoints(model)
        if q_seed is None:
            q_seed = qs_def
        if rotation is None:
            rotation = r_def
    else:
        w = _check_waypoints(waypoints)
    if q_seed is None:
        q_seed = np.deg2rad(PUMA560_Q_SEED_DEG) if is_puma else pin.neutral(model)
    q_seed = np.asarray(q_seed, dtype=float)
    if q_seed.shape != (n,) or not np.all(np.isfinite(q_seed)):
        raise TrajectoryError(f"q_seed: expected {n} finite joint angles [rad], got shape {q_seed.shape}")

    ik = FrameIK(model, frame)
    data = ik.data
    if rotation is None:
        pin.framesForwardKinematics(model, data, q_seed)
        rotation = data.oMf[ik.fid].rotation.copy()
    R = np.asarray(rotation, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-8) or np.linalg.det(R) < 0:
        raise TrajectoryError("rotation: expected a (3, 3) rotation matrix")

    pts = np.vstack([w, w[:1]]) if closed and w.shape[0] > 1 else w
    S = pts.shape[0] - 1
    if S < 1:
        raise TrajectoryError(f"waypoints: need at least 2 points, got {w.shape[0]}")
    T = _per_item(segment_time, S, "segment_time", strict_positive=True)
    D = _per_item(dwell, S + 1, "dwell", strict_positive=False)
    key = refcache.key(model, "pick_and_place", w, R, q_seed, T, D, h, bool(closed), frame)
    cached = refcache.load(key, model, h)
    if cached is not None:  # computed before from the same inputs (docs/cache.md)
        return cached

    # Phase boundaries: dwell0, seg0, dwell1, seg1, ..., segS-1, dwellS
    starts = D[0] + np.concatenate([[0.0], np.cumsum(T[:-1] + D[1:-1])])  # segment start times
    total = float(D.sum() + T.sum())
    N = int(np.floor(total / h + 1e-9)) + 1
    t = h * np.arange(N)

    # Cartesian path (position, velocity, acceleration) of the frame origin
    p = np.empty((N, 3))
    v = np.zeros((N, 3))
    a = np.zeros((N, 3))
    seg = np.full(N, -1, dtype=int)  # -1: dwell
    p[:] = pts[0]
    for i in range(S):
        t0, t1 = starts[i], starts[i] + T[i]
        after = t >= t1
        p[after] = pts[i + 1]
        inside = (t > t0) & (t < t1)
        s = (t[inside] - t0) / T[i]
        sig, dsig, ddsig = quintic(s)
        dp = pts[i + 1] - pts[i]
        p[inside] = pts[i] + sig[:, None] * dp
        v[inside] = (dsig / T[i])[:, None] * dp
        a[inside] = (ddsig / T[i] ** 2)[:, None] * dp
        seg[inside] = i

    # IK at the first point from the seed
    q_prev, e = ik.solve(q_seed, pin.SE3(R, pts[0]), max_iter=500)
    if e > 1e-9:
        raise IKError(f"waypoints: point 0 {pts[0].tolist()} is unreachable with the given rotation (IK error {e:.2e})")

    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    q = np.empty((N, n))
    qd = np.zeros((N, n))
    qdd = np.zeros((N, n))
    zero = np.zeros(n)
    fid = ik.fid
    twist = np.hstack([v, np.zeros((N, 3))])  # task velocity and acceleration: linear, angular 0
    dtwist = np.hstack([a, np.zeros((N, 3))])
    waypoint_q = q_prev
    se3, jacobian, fk_acc, frames, acceleration = (pin.SE3, pin.computeFrameJacobian, pin.forwardKinematics,
                                                   pin.updateFramePlacements, pin.getFrameClassicalAcceleration)
    aligned = pin.LOCAL_WORLD_ALIGNED
    invert = inv if n == 6 else np.linalg.pinv
    for k in range(N):
        if seg[k] < 0:
            # dwell at the current point: reuse the converged configuration
            if k > 0 and seg[k - 1] >= 0:
                i = seg[k - 1]
                waypoint_q, e = ik.solve(q_prev, pin.SE3(R, pts[i + 1]), max_iter=100)
                if e > 1e-9:
                    raise IKError(f"waypoints: point {(i + 1) % w.shape[0]} {pts[i + 1].tolist()} is unreachable (IK error {e:.2e})")
            q[k] = waypoint_q
            q_prev = waypoint_q
            continue
        qk, e = ik.solve(q_prev, se3(R, p[k]), max_iter=100)
        if e > 1e-9:
            raise IKError(
                f"waypoints: the segment from point {seg[k]} to point {(seg[k] + 1) % w.shape[0]} is unreachable "
                f"at t = {t[k]:.3f} s (IK error {e:.2e}); check the points, the rotation and the seed"
            )
        # differential IK (task velocity: linear p_dot, angular 0, in LOCAL_WORLD_ALIGNED)
        Jinv = invert(jacobian(model, data, qk, fid, aligned))  # np.linalg.inv's bits (riapc.model.ik.inv)
        qdk = Jinv @ twist[k]
        fk_acc(model, data, qk, qdk, zero)
        frames(model, data)
        bias = acceleration(model, data, fid, aligned).vector
        q[k] = qk
        qd[k] = qdk
        qdd[k] = Jinv @ (dtwist[k] - bias)
        q_prev = qk

    margin = 1e-9
    below = q < lo - margin
    above = q > hi + margin
    if np.any(below) or np.any(above):
        k, j = np.argwhere(below | above)[0]
        raise TrajectoryError(
            f"waypoints: the path leaves joint {j}'s limits [{lo[j]:.3f}, {hi[j]:.3f}] rad at t = {t[k]:.3f} s (q = {q[k, j]:.3f})"
        )
    tau = nominal_torques(model, q, qd, qdd)
    ref = Reference(h=h, t=t, q=q, qd=qd, qdd=qdd, tau=tau, waypoints=w)
    refcache.store(key, ref)
    return ref


def default_reference(model_name: str = "puma560", h: float = 0.001) -> Reference:
    """The default pick-and-place of :func:`pick_and_place` for a named robot, cached per process
    (and on disk, as every :func:`pick_and_place`).

    The result is immutable (read-only arrays) and shared by all callers with the same arguments.

    Parameters
    ----------
    model_name : str
        Only ``"puma560"`` (any case) has default waypoints.
    h : float
        Sampling period [s] (> 0).

    Raises
    ------
    TrajectoryError
        Another robot name, or ``h`` not > 0.
    """
    name = str(model_name).lower()
    if name != "puma560":
        raise TrajectoryError(f"model_name: default waypoints exist only for 'puma560', got {model_name!r}")
    return _default_reference(name, _check_h(h))


#: (model name, h) -> the built-in reference (computed once per process, or primed).
_DEFAULTS: dict[tuple[str, float], Reference] = {}


def _default_reference(model_name: str, h: float) -> Reference:
    key = (model_name, h)
    if key not in _DEFAULTS:
        from riapc.model import robots

        _DEFAULTS[key] = pick_and_place(robots.puma560(), h=h)
    return _DEFAULTS[key]


def computed_defaults() -> dict[tuple[str, float], Reference]:
    """The built-in references this process has computed, by ``(model name, h)`` (for :func:`prime_defaults`)."""
    return dict(_DEFAULTS)


def prime_defaults(defaults: dict[tuple[str, float], Reference]) -> None:
    """Take built-in references computed by another process (the parent of a worker pool), so this
    one does not solve the same inverse kinematics again (~2-4 s each)."""
    for key, ref in defaults.items():
        if not isinstance(ref, Reference):
            raise TrajectoryError(f"prime_defaults: {key!r} is not a Reference")
        _DEFAULTS.setdefault((str(key[0]), float(key[1])), ref)


def summary(reference: Reference, model: pin.Model, tau_max: np.ndarray | None = None) -> str:
    """A human-readable report: timings, speed at the disturbance instants, joint and torque margins."""
    tau_max = np.asarray(model.effortLimit if tau_max is None else tau_max, dtype=float)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    qmin, qmax = reference.q.min(axis=0), reference.q.max(axis=0)
    tmax = np.abs(reference.tau).max(axis=0)
    lines = [
        f"samples N = {reference.n_samples}, h = {reference.h} s, duration = {reference.duration:.3f} s",
        "waypoints [m]:",
        *[f"  P{i + 1} = {np.round(p, 4).tolist()}" for i, p in enumerate(reference.waypoints)],
        "joint range used [deg]: " + ", ".join(f"[{a:.1f}, {b:.1f}]" for a, b in zip(np.rad2deg(qmin), np.rad2deg(qmax))),
        "distance to joint limits [deg]: "
        + ", ".join(f"{m:.1f}" for m in np.rad2deg(np.minimum(qmin - lo, hi - qmax))),
        "max |tau_N| [N m]: " + ", ".join(f"{x:.2f}" for x in tmax),
        "max |tau_N| / tau_M [%]: " + ", ".join(f"{100 * x:.1f}" for x in tmax / tau_max),
        "max |qd| [rad/s]: " + ", ".join(f"{x:.3f}" for x in np.abs(reference.qd).max(axis=0)),
        "max |qdd| [rad/s^2]: " + ", ".join(f"{x:.3f}" for x in np.abs(reference.qdd).max(axis=0)),
    ]
    for td in DISTURBANCE_TIMES:
        k = reference.index(td)
        lines.append(f"|qd(t={td})| = {np.linalg.norm(reference.qd[k]):.4f} rad/s")
    if reference.n_joints == 6 and model.name == "puma560":
        lines.append(f"min |q5| (wrist singularity at 0) [deg]: {np.rad2deg(np.abs(reference.q[:, 4]).min()):.1f}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - a report for docs/reference.md
    import time

    from riapc.model import robots

    _m = robots.puma560()
    _t0 = time.perf_counter()
    _ref = pick_and_place(_m)
    print(f"built in {time.perf_counter() - _t0:.2f} s")
    print(summary(_ref, _m))
