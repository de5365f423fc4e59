"""Tests of riapc.model.trajectory (the paper's pick-and-place reference) and riapc.report.plots.plot_reference."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from riapc.model import robots
from riapc.model.trajectory import (
    DISTURBANCE_TIMES,
    IKError,
    Reference,
    TrajectoryError,
    default_reference,
    pick_and_place,
    puma560_waypoints,
    quintic,
)

TORQUE_MARGIN = 0.85  # |tau_N| <= 85 % of tau_M on every joint (docs/reference.md)
JOINT_MARGIN = np.deg2rad(10.0)  # distance kept to every joint limit


@pytest.fixture(scope="module")
def puma() -> pin.Model:
    return robots.puma560()


@pytest.fixture(scope="module")
def ref() -> Reference:
    return default_reference()


def test_default_is_cached(ref: Reference) -> None:
    assert default_reference() is ref
    assert default_reference("PUMA560") is ref


def test_shapes_and_readonly(ref: Reference) -> None:
    N, n = ref.q.shape
    assert n == ref.n_joints == 6
    assert ref.t.shape == (N,)
    for a in (ref.qd, ref.qdd, ref.tau):
        assert a.shape == (N, n)
    assert ref.waypoints.shape == (4, 3)
    np.testing.assert_allclose(np.diff(ref.t), ref.h)
    for a in (ref.t, ref.q, ref.qd, ref.qdd, ref.tau, ref.waypoints):
        with pytest.raises(ValueError):
            a[0] = 1.0
    with pytest.raises(AttributeError):
        ref.h = 0.1  # type: ignore[misc]


def test_duration_and_index(ref: Reference) -> None:
    assert ref.h == 0.001
    assert 20.0 <= ref.duration <= 24.0
    assert ref.index(-5.0) == 0
    assert ref.index(1e6) == ref.n_samples - 1
    assert ref.index(4.8) == 4800
    assert ref.index(4.8004) == 4800
    assert ref.index(4.8006) == 4801
    assert ref.t[ref.index(16.0)] == pytest.approx(16.0)


def test_ik_residual_every_sample(ref: Reference, puma: pin.Model) -> None:
    """FK of q_d reproduces the straight Cartesian path with the fixed orientation (<= 1e-6)."""
    w, R, _ = puma560_waypoints(puma)
    np.testing.assert_allclose(ref.waypoints, w)
    data = puma.createData()
    fid = puma.getFrameId("ee")
    pts = np.vstack([w, w[:1]])
    # rebuild the nominal path from the documented timings: dwell 2, then 4 s segments with 1.5 s dwells
    starts = 2.0 + 5.5 * np.arange(4)
    worst_p = worst_r = 0.0
    for k in range(ref.n_samples):
        t = ref.t[k]
        i = int(np.clip(np.searchsorted(starts, t, side="right") - 1, 0, 3))
        s = np.clip((t - starts[i]) / 4.0, 0.0, 1.0)
        sig = quintic(s)[0]
        p = pts[i] + sig * (pts[i + 1] - pts[i]) if t >= starts[0] else pts[0]
        pin.framesForwardKinematics(puma, data, ref.q[k])
        M = data.oMf[fid]
        worst_p = max(worst_p, float(np.linalg.norm(M.translation - p)))
        worst_r = max(worst_r, float(np.linalg.norm(pin.log3(R.T @ M.rotation))))
    # the IK stops at a 1e-9 residual (trajectory.py); the path rebuilt here from the documented timings agrees
    # with the generator's own to rounding of s in [0, 1]: 1e-6 leaves the IK's 1e-9 and the path's mm scale apart
    assert worst_p <= 1e-6
    assert worst_r <= 1e-6


def test_derivatives_consistent_with_q(ref: Reference) -> None:
    h = ref.h
    qd_fd = (ref.q[2:] - ref.q[:-2]) / (2 * h)
    qdd_fd = (ref.qd[2:] - ref.qd[:-2]) / (2 * h)
    scale_v = np.abs(ref.qd).max()
    scale_a = np.abs(ref.qdd).max()
    assert scale_v > 0.1 and scale_a > 0.1
    # the methods' own accuracy, the derivatives they neglect estimated from the samples: central difference
    # h^2/6 max|d3| (and the IK's residual), trapezoid rule T h^2/12 max|d2 of qdd|, plus the rounding of the differences (x2 for the estimates)
    jerk = np.abs(np.diff(ref.qdd, axis=0)).max() / h  # third derivative of q
    snap = np.abs(np.diff(ref.qdd, 2, axis=0)).max() / h**2  # fourth derivative of q
    eps = np.finfo(float).eps
    ik = 1e-9  # each q sample is the IK's to a 1e-9 residual (trajectory.py): differenced, up to ik / h
    assert np.abs(qd_fd - ref.qd[1:-1]).max() <= 2 * (h**2 / 6 * jerk + ik / h + eps * np.abs(ref.q).max() / h)
    assert np.abs(qdd_fd - ref.qdd[1:-1]).max() <= 2 * (h**2 / 6 * snap + eps * scale_v / h)
    # and the acceleration integrates back to the velocity (catches a wrong Jdot qd term)
    qd_int = ref.qd[0] + np.cumsum((ref.qdd[1:] + ref.qdd[:-1]) * h / 2, axis=0)
    assert np.abs(qd_int - ref.qd[1:]).max() <= 2 * (ref.duration * h**2 / 12 * snap + ref.n_samples * eps * scale_v)


def test_joint_limits_with_margin(ref: Reference, puma: pin.Model) -> None:
    assert np.all(ref.q >= puma.lowerPositionLimit + JOINT_MARGIN)
    assert np.all(ref.q <= puma.upperPositionLimit - JOINT_MARGIN)
    # away from the wrist singularity q5 = 0
    assert np.abs(ref.q[:, 4]).min() >= np.deg2rad(20.0)


def test_nominal_torque_inside_limits(ref: Reference, puma: pin.Model) -> None:
    tau_max = robots.PUMA560_TAU_MAX
    assert np.all(np.abs(ref.tau) < TORQUE_MARGIN * tau_max)
    assert np.abs(ref.tau[:, 1]).max() < 25.0  # headroom on joint 2 for disturbance rejection
    # tau is RNEA with the armature (not without)
    data = puma.createData()
    k = int(np.argmax(np.abs(ref.qdd[:, 1])))
    np.testing.assert_allclose(ref.tau[k], pin.rnea(puma, data, ref.q[k], ref.qd[k], ref.qdd[k]), atol=1e-12)
    bare = robots.puma560(motor_inertia=False)
    assert np.abs(pin.rnea(bare, bare.createData(), ref.q[k], ref.qd[k], ref.qdd[k]) - ref.tau[k]).max() > 1e-3


def test_rest_at_waypoints_and_motion_at_disturbances(ref: Reference, puma: pin.Model) -> None:
    data = puma.createData()
    fid = puma.getFrameId("ee")
    speed = np.linalg.norm(ref.qd, axis=1)
    for wp in ref.waypoints:
        ks = []
        for k in range(0, ref.n_samples, 10):
            pin.framesForwardKinematics(puma, data, ref.q[k])
            if np.linalg.norm(data.oMf[fid].translation - wp) < 1e-9:
                ks.append(k)
        assert ks, f"the path never reaches {wp}"
        assert np.all(speed[ks] < 1e-12)
        assert np.all(np.abs(ref.qdd[ks]) < 1e-12)
    assert speed[0] == 0.0 and speed[-1] == 0.0
    np.testing.assert_allclose(ref.q[-1], ref.q[0], atol=1e-8)  # closed path P1 -> ... -> P1
    for td in DISTURBANCE_TIMES:
        k = ref.index(td)
        # moving, at >= 30 % of the peak speed of its own segment (within +-2 s)
        window = speed[max(k - 2000, 0) : k + 2000]
        assert speed[k] > 0.05 and speed[k] > 0.3 * window.max(), f"the arm is (nearly) at rest at t = {td}"


def test_from_joint_samples_reproduces_tau(ref: Reference, puma: pin.Model) -> None:
    sl = slice(4000, 4500)
    r2 = Reference.from_joint_samples(puma, ref.h, ref.q[sl], ref.qd[sl], ref.qdd[sl], waypoints=ref.waypoints)
    np.testing.assert_allclose(r2.tau, ref.tau[sl], atol=1e-12)
    assert r2.n_samples == 500 and r2.duration == pytest.approx(0.499)
    assert not r2.q.flags.writeable
    with pytest.raises(TrajectoryError, match="h"):
        Reference.from_joint_samples(puma, 0.0, ref.q[sl], ref.qd[sl], ref.qdd[sl])
    with pytest.raises(TrajectoryError, match="qd"):
        Reference.from_joint_samples(puma, ref.h, ref.q[sl], ref.qd[sl][:, :5], ref.qdd[sl])


@pytest.mark.parametrize("h", [0.0, -0.001, float("nan")])
def test_bad_h(puma: pin.Model, h: float) -> None:
    with pytest.raises(TrajectoryError, match="h"):
        pick_and_place(puma, h=h)


@pytest.mark.parametrize("w", [np.zeros((4, 2)), np.zeros(3), np.zeros((0, 3)), [[0, 0, np.nan]] * 2])
def test_bad_waypoints(puma: pin.Model, w) -> None:
    with pytest.raises(TrajectoryError, match="waypoints"):
        pick_and_place(puma, waypoints=w)


def test_bad_timings(puma: pin.Model) -> None:
    with pytest.raises(TrajectoryError, match="segment_time"):
        pick_and_place(puma, segment_time=0.0)
    with pytest.raises(TrajectoryError, match="dwell"):
        pick_and_place(puma, dwell=(1.0, 2.0))


def test_unreachable_waypoint(puma: pin.Model) -> None:
    w, _, _ = puma560_waypoints(puma)
    far = w.copy()
    far[2] = [2.0, 0.0, 1.0]  # 2 m away: beyond the ~0.9 m reach
    with pytest.raises(IKError, match="waypoints"):
        pick_and_place(puma, waypoints=far, segment_time=0.5, dwell=0.0, h=0.01)
    assert issubclass(IKError, ValueError)


def test_defaults_need_puma(puma: pin.Model) -> None:
    ur5 = robots.load("ur5")
    with pytest.raises(TrajectoryError, match="waypoints"):
        pick_and_place(ur5)


def test_other_robot_ur5() -> None:
    model = robots.load("ur5")
    data = model.createData()
    fid = model.getFrameId("ee")
    qs = np.array([[0.0, -1.2, 1.5, -1.9, -1.57, 0.0], [0.4, -1.0, 1.3, -1.9, -1.57, 0.0], [0.4, -1.3, 1.8, -2.0, -1.57, 0.0]])
    w = []
    for q in qs:
        pin.framesForwardKinematics(model, data, q)
        w.append(data.oMf[fid].translation.copy())
    r = pick_and_place(model, waypoints=np.array(w), segment_time=1.0, dwell=0.2, h=0.002, q_seed=qs[0], closed=False)
    assert r.n_joints == model.nv
    assert r.duration == pytest.approx(2 * 1.0 + 3 * 0.2)
    pin.framesForwardKinematics(model, data, r.q[-1])
    np.testing.assert_allclose(data.oMf[fid].translation, w[-1], atol=1e-8)
    np.testing.assert_allclose((r.q[2:] - r.q[:-2]) / (2 * r.h), r.qd[1:-1], atol=1e-4)


def test_quintic() -> None:
    s, ds, dds = quintic(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(s, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(ds[[0, 2]], 0.0)
    np.testing.assert_allclose(dds[[0, 2]], 0.0)
    x = np.linspace(0.1, 0.9, 9)
    e = 1e-6
    np.testing.assert_allclose((quintic(x + e)[0] - quintic(x - e)[0]) / (2 * e), quintic(x)[1], atol=1e-6)
    np.testing.assert_allclose((quintic(x + e)[1] - quintic(x - e)[1]) / (2 * e), quintic(x)[2], atol=1e-6)


def test_plot_reference(ref: Reference, puma: pin.Model, tmp_path) -> None:
    from riapc.report.plots import plot_reference

    out = plot_reference(ref, puma, tmp_path / "sub" / "reference.png")
    data = out.read_bytes()
    assert len(data) > 10_000
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
