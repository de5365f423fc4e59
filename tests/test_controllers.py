"""Controllers on the PUMA-560: gains vs scipy along the run, tracking, constraints, rho gradient."""

import numpy as np
import pytest
import scipy.linalg

import numerics

from riapc.model import plant as pl
from riapc.control import robust
from riapc.model import robots, trajectory
from riapc.control.controllers import Controller, ControllerInputError, ControllerState, make_controller
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.control.weights import lq_ml_weights
from riapc.sim.simulate import simulate


@pytest.fixture(scope="module")
def model():
    return robots.puma560()


@pytest.fixture(scope="module")
def ref():
    return trajectory.default_reference()


def _plant(model, ref, t0, disturbances=()):
    k = ref.index(t0)
    p = pl.Plant(model, pl.PlantSettings(tau_max=np.array(robots.PUMA560_TAU_MAX), disturbances=disturbances),
                 ref.q[k], ref.qd[k])
    p.t = t0
    return p


def _jump(size=0.2, t=4.8):
    return (pl.Disturbance(t, "position_jump", np.array([0, size, size, 0, 0, 0.0])),)


@pytest.mark.parametrize("name", ["lq", "lq_robust", "iapc", "riapc"])
def test_tracks_nominal_reference(model, ref, name):
    # 1.5 s through the start of the first segment (the arm accelerates from t = 2 s).
    c = make_controller(name, model, ref)
    tr = simulate(c, _plant(model, ref, 1.5), ref, 1.5, 3.0)
    err = np.abs(tr.error).max()
    # The plant is the controller's own model, so what is left is the sampling: tau_N held over a step
    # while the reference's acceleration moves with its jerk j kicks the state by w = (h^3/6 j, h^2/2 j)
    # per step, which the closed loop Phi = A - B K sums to at most sum_k |Phi^k| w (first order; x2 for
    # the neglected O(h^2) linearisation and coupling terms).  Measured: 5.8e-6 rad against 1.05e-5.
    h, k0, k1 = ref.h, ref.index(1.5), ref.index(3.0)
    jerk = np.abs(np.diff(ref.qdd[k0 : k1 + 1], axis=0)).max(axis=0) / h
    w = np.concatenate([h**3 / 6 * jerk, h**2 / 2 * jerk])
    A, B = c.model_matrices
    Phi = A - B @ c.gains[0]
    bound, P = np.zeros_like(w), np.eye(w.size)
    while np.abs(P).max() > 1e-16:  # a geometric sum (Phi stable): stop where its terms vanish
        bound += np.abs(P) @ w
        P = Phi @ P
    assert err <= 2 * bound[: model.nv].max()
    assert not tr.saturated.any()
    assert tr.feasible.all()


@pytest.mark.parametrize("jump", [0.1, 0.2])
def test_gains_exact_along_the_run(model, ref, jump):
    """The warm Newton steps stay scipy's DARE gains, within what both residuals allow."""
    s = ControllerSettings()
    c = Controller("riapc", model, ref, s)
    w = lq_ml_weights(s)
    p = _plant(model, ref, 4.6, _jump(jump))
    checked = 0
    for k in range(400):  # 4.6 .. 5.0 s, through a jump at 4.8 s
        t = 4.6 + k * ref.h
        q, qd = p.measure()
        tau, _ = c.step(t, q, qd)
        p.step(tau, ref.h)
        if k % 4:
            continue
        A, B = c.model_matrices
        K_lq, K_ml = c.gains
        for Q, R, K, X in [(w.V, w.W, K_lq, c.state.P[0]), (w.V_ml, w.W_ml, K_ml, c.state.P[1])]:
            P = scipy.linalg.solve_discrete_are(A, B, Q, R)
            K_ref = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            # Newton's residual <= gain_tolerance, QZ's its own: the DARE's perturbation bound (tests/numerics.py)
            assert np.linalg.norm(K - K_ref) <= numerics.gain_difference_bound(A, B, Q, R, X, P), (k, Q[0, 0])
            checked += 1
    assert checked == 200
    assert c.state.exact_solves == 1  # only the first step solved a DARE: the Newton steps did the rest
    assert c.state.flagged_updates == 0


def test_iapc_avoids_saturation_where_lq_saturates(model, ref):
    runs = {}
    for name in ("lq", "iapc"):
        c = make_controller(name, model, ref)
        runs[name] = simulate(c, _plant(model, ref, 4.7, _jump(0.2)), ref, 4.7, 5.3)
    assert runs["lq"].saturated.sum() > 10
    assert runs["iapc"].saturated.sum() == 0
    assert runs["iapc"].feasible.all()
    tm = np.array(robots.PUMA560_TAU_MAX)
    assert np.all(np.abs(runs["iapc"].tau) <= tm)
    # alpha rises after the jump and returns to 0.
    a = runs["iapc"].alpha
    assert a.max() > 0.3 and a[-50:].max() == 0.0


def test_predicted_torques_within_bounds(model, ref):
    """After a jump, every predicted torque j = 0..n_c at the chosen alpha is inside tau_M."""
    s = ControllerSettings(horizon=10)
    c = Controller("iapc", model, ref, s)
    p = _plant(model, ref, 4.79, _jump(0.2))
    tm = np.array(s.tau_max)
    checked = 0
    for k in range(60):
        t = 4.79 + k * ref.h
        q, qd = p.measure()
        tau, info = c.step(t, q, qd)
        A, B = c.model_matrices
        K_lq, K_ml = c.gains
        kk = ref.index(t)
        x = np.concatenate([q - ref.q[kk], qd - ref.qd[kk]])
        x_lq, x_ml = x.copy(), x.copy()
        for j in range(s.horizon + 1):
            tau_n = ref.tau[min(kk + j, len(ref.tau) - 1)]
            pred = tau_n - (1 - info.alpha) * K_lq @ x_lq - info.alpha * K_ml @ x_ml
            # The controller's rows hold exactly at alpha; re-predicting here rounds each 2n-term
            # product chain differently: gamma(2n (n_c + 2)) of the terms' size, both sides.
            size = np.abs(tau_n) + (1 - info.alpha) * np.abs(K_lq) @ np.abs(x_lq) + info.alpha * np.abs(K_ml) @ np.abs(x_ml)
            assert np.all(np.abs(pred) <= tm + 2 * numerics.gamma(2 * x.size * (s.horizon + 2)) * size * (j + 1)), (k, j)
            x_lq = (A - B @ K_lq) @ x_lq
            x_ml = (A - B @ K_ml) @ x_ml
        checked += info.alpha > 0
        p.step(tau, ref.h)
    assert checked > 5


def _one_step(model, ref, sensitivity):
    s = ControllerSettings(rho_sensitivity=sensitivity, rho_start=3.0)
    c = Controller("riapc", model, ref, s)
    k = ref.index(5.0)
    rng = np.random.default_rng(3)
    q = ref.q[k] + 0.01 * rng.normal(size=6)
    qd = ref.qd[k] + 0.5 * rng.normal(size=6)  # ||z|| > epsilon: outside the boundary layer
    tau, info = c.step(5.0, q, qd)
    return c, s, q, qd, ref.q[k], ref.qd[k], tau, info


def test_rho_gradient_matches_finite_difference(model, ref):
    c, s, q, qd, qn, vn, tau, info = _one_step(model, ref, "discrete")
    A, B = c.model_matrices
    x_prev = np.concatenate([q - qn, qd - vn])
    sens = c.state.dtau_drho_prev
    qad, rad = np.array(s.adapt_state_weight), np.array(s.adapt_input_weight)

    def J(rho):
        tau_fb = info.tau_feedback + rho * sens
        x_k = A @ x_prev + B @ tau_fb  # deviation model (7)
        return robust.adaptation_cost(-x_k, tau_fb, qad, rad)

    rho0 = info.rho
    xi_k = -(A @ x_prev + B @ (info.tau_feedback + rho0 * sens))
    grad = robust.rho_gradient(xi_k, c.state.dxi_drho_prev, info.tau_feedback + rho0 * sens, sens, qad, rad)
    d = 1e-4
    fd = (J(rho0 + d) - J(rho0 - d)) / (2 * d)
    # J is quadratic in rho, so the central difference is exact but for rounding: eps |J| / d per evaluation
    assert grad == pytest.approx(fd, rel=0, abs=4 * numerics.EPS * abs(J(rho0)) / d + numerics.gamma(24) * abs(grad))


def test_discrete_sensitivity_is_the_plants_one_step_sensitivity(model, ref):
    """-B s predicts how the true (nonlinear) plant's next error moves with rho (to O(h^2))."""
    c, s, q, qd, qn, vn, tau, info = _one_step(model, ref, "discrete")
    sens = c.state.dtau_drho_prev
    outs = []
    for dr in (-1e-3, 1e-3):
        p = pl.Plant(model, pl.PlantSettings(tau_max=np.full(6, 1e6)), q, qd)
        p.step(tau + dr * sens, ref.h)
        outs.append(-np.concatenate([p.state.q, p.state.v]))
    fd = (outs[1] - outs[0]) / 2e-3
    # Velocity rows: h M^-1 s to 1e-3 in norm (measured 1.2e-5: the state moves within the step).
    # Position rows: Euler's B has zeros there; the true plant moves by h^2/2 M^-1 s, i.e. within
    # h * max|fd| (the O(h^2) term Euler drops).
    pred = c.state.dxi_drho_prev
    assert np.linalg.norm(fd[6:] - pred[6:]) < 1e-3 * np.linalg.norm(fd[6:])
    assert np.abs(fd[:6] - c.state.dxi_drho_prev[:6]).max() < ref.h * np.abs(fd).max()


def test_default_rho_update_formula(model, ref):
    """The shipped default (per_second): rho_k = max(0, rho - gamma (xi_k' Q_ad (-B s / h) + tau~' R_ad s))."""
    s = ControllerSettings(rho_start=3.0)
    c = Controller("riapc", model, ref, s)
    k = ref.index(5.0)
    rng = np.random.default_rng(5)
    q, qd = ref.q[k] + 0.01 * rng.normal(size=6), ref.qd[k] + 0.5 * rng.normal(size=6)
    _, info1 = c.step(5.0, q, qd)
    A, B = c.model_matrices
    z = qd - ref.qd[k]
    sens = -z / max(np.linalg.norm(z), s.epsilon)  # z = D^T Q xi = -(qd - qd_N)
    tau_fb = info1.tau_feedback + info1.tau_robust
    k2 = ref.index(5.001)
    q2, qd2 = q + 1e-3 * qd, qd + 1e-3  # any next measurement
    xi2 = -np.concatenate([q2 - ref.q[k2], qd2 - ref.qd[k2]])
    grad = xi2 @ (np.array(s.adapt_state_weight) * (-(B @ sens) / s.sample_time)) + tau_fb @ (np.array(s.adapt_input_weight) * sens)
    _, info2 = c.step(5.001, q2, qd2)
    terms = np.abs(xi2) @ (np.array(s.adapt_state_weight) * np.abs(B @ sens) / s.sample_time) + np.abs(tau_fb) @ (
        np.array(s.adapt_input_weight) * np.abs(sens))
    # the same formula evaluated in another order: gamma(3n) of the summed magnitudes (xi, B s, tau)
    assert info2.rho == pytest.approx(max(0.0, 3.0 - s.gamma * grad), rel=numerics.EPS, abs=s.gamma * numerics.gamma(18) * terms)
    assert info2.rho != pytest.approx(3.0, rel=1e-3)  # the update did something


def test_per_second_reading_is_discrete_over_h(model, ref):
    c1 = _one_step(model, ref, "discrete")[0]
    c2 = _one_step(model, ref, "per_second")[0]
    # the same -B s, divided by h once on each side: one correctly rounded division each
    np.testing.assert_allclose(c2.state.dxi_drho_prev, c1.state.dxi_drho_prev / 0.001, rtol=numerics.EPS, atol=0)


def test_state_round_trip_is_bit_exact(model, ref):
    c = make_controller("riapc", model, ref)
    p = _plant(model, ref, 4.7, _jump(0.15))
    for k in range(150):
        q, qd = p.measure()
        tau, _ = c.step(4.7 + k * ref.h, q, qd)
        p.step(tau, ref.h)
    saved_c, saved_p = c.get_state(), p.get_state()

    def run():
        taus = []
        for k in range(150, 300):
            q, qd = p.measure()
            tau, info = c.step(4.7 + k * ref.h, q, qd)
            p.step(tau, ref.h)
            taus.append(np.concatenate([tau, [info.rho, info.alpha]]))
        return np.array(taus)

    first = run()
    c.set_state(saved_c)
    p.set_state(saved_p)
    second = run()
    assert np.array_equal(first, second)


def test_relinearize_every_and_zoh(model, ref):
    base = simulate(make_controller("iapc", model, ref), _plant(model, ref, 4.7, _jump(0.1)), ref, 4.7, 5.2)
    for settings in (ControllerSettings(relinearize_every=10), ControllerSettings(discretization="zoh")):
        tr = simulate(make_controller("iapc", model, ref, settings), _plant(model, ref, 4.7, _jump(0.1)), ref, 4.7, 5.2)
        diff = np.abs(tr.q - base.q).max()
        # A different, close answer: Euler and ZOH differ by O(h^2 |A|^2) per step (h = 1 ms), relinearising
        # every 10 steps by the model's change over 10 ms; over 0.5 s after a 0.1 rad jump both stay below
        # 1 % of the jump (measured: 8.4e-5 and 2.5e-5 rad); > 0: the setting is used.
        assert 0 < diff < 1e-3


def test_bad_inputs(model, ref):
    c = make_controller("riapc", model, ref)
    k = ref.index(1.0)
    with pytest.raises(ControllerInputError, match="q"):
        c.step(1.0, np.full(6, np.nan), ref.qd[k])
    with pytest.raises(ControllerInputError, match="qd"):
        c.step(1.0, ref.q[k], np.zeros(5))
    with pytest.raises(SettingsError, match="controller"):
        make_controller("pid", model, ref)
    with pytest.raises(SettingsError, match="horizon"):
        ControllerSettings(horizon=0)
    with pytest.raises(SettingsError, match="tau_max"):
        ControllerSettings(tau_max=(1.0, -1.0, 1, 1, 1, 1))
    with pytest.raises(SettingsError, match="tau_max"):
        make_controller("lq", robots.load("panda"), None)  # PUMA defaults on a 9-joint arm
    # the controller is still usable
    tau, info = c.step(1.0, ref.q[k], ref.qd[k])
    assert np.all(np.isfinite(tau))


def test_external_reference_matches_builtin(model, ref):
    k = ref.index(3.0)
    c1, c2 = make_controller("iapc", model, ref), make_controller("iapc", model, None)
    q = ref.q[k] + 0.01
    t1, i1 = c1.step(3.0, q, ref.qd[k])
    t2, i2 = c2.step(3.0, q, ref.qd[k], ref=(ref.q[k], ref.qd[k], ref.qdd[k]))
    # Only the look-ahead torques differ (external reference: tau_N(k) for every j); they enter the LP
    # only, which is inactive here: the torques are the same arithmetic on the same numbers.
    assert i1.alpha == i2.alpha == 0.0
    assert np.array_equal(t1, t2)


def test_other_arm_runs(ref):
    ur5 = robots.load("ur5")
    n = ur5.nv
    q0 = np.array([0.0, -1.2, 1.2, -1.5, -1.5, 0.0])
    r = trajectory.Reference.from_joint_samples(ur5, 0.001, np.tile(q0, (200, 1)), np.zeros((200, n)), np.zeros((200, n)))
    s = ControllerSettings.generic(n, tau_max=150.0)
    c = make_controller("riapc", ur5, r, s)
    tau, info = c.step(0.0, q0 + 0.01, np.zeros(n))
    assert tau.shape == (n,) and np.all(np.isfinite(tau))


def test_state_json_round_trip_is_bit_exact(model, ref):
    import json

    c = make_controller("riapc", model, ref)
    k = ref.index(5.0)
    for i in range(3):
        c.step(5.0 + i * ref.h, ref.q[k + i] + 0.05, ref.qd[k + i] - 0.3)
    st = c.get_state()
    back = ControllerState.from_jsonable(json.loads(json.dumps(st.to_jsonable())))
    for f in ("P", "K", "A", "B", "tau_fb_prev", "dxi_drho_prev", "dtau_drho_prev"):
        assert np.array_equal(getattr(back, f), getattr(st, f)) and getattr(back, f).dtype == getattr(st, f).dtype
    assert (back.rho, back.steps, back.doublings, back.have_previous) == (st.rho, st.steps, st.doublings, st.have_previous)
    with pytest.raises(ControllerInputError, match="unknown fields"):
        ControllerState.from_jsonable({"bogus": 1})


def test_nine_joint_arm_closed_loop():
    """Nothing assumes 6 joints: RIAPC holds the 9-joint Panda (7 arm joints + 2 fingers) in a pose."""
    panda = robots.load("panda")
    n = panda.nv
    assert n == 9
    q0 = 0.5 * (panda.lowerPositionLimit + panda.upperPositionLimit)
    N = 400
    r = trajectory.Reference.from_joint_samples(panda, 0.001, np.tile(q0, (N, 1)), np.zeros((N, n)), np.zeros((N, n)))
    tau_max = np.maximum(np.abs(r.tau).max(axis=0) * 3.0, 5.0)
    s = ControllerSettings.generic(n, tau_max=tau_max)
    p = pl.Plant(panda, pl.PlantSettings(tau_max=tau_max), q0 + 0.01, np.zeros(n))
    tr = simulate(make_controller("riapc", panda, r, s), p, r, 0.0, 0.3)
    assert tr.q.shape == (300, n) and np.all(np.isfinite(tr.tau))
    assert np.abs(tr.error[-1]).max() < np.abs(tr.error[0]).max()  # the 0.01 rad offset shrinks
