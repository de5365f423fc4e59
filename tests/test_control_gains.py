"""The bounded gain update: no QZ after the first step, a capped Newton loop, flagged (never silent)
inexact steps, an exact restart (kept gains when it fails) when a Newton step meets an unstable
closed loop, BLAS pinned to one thread.

``python tests/test_control_gains.py`` prints the measurements of docs/derivations.md section 6
(Newton residuals and iterations against the jump size, and what the iterations cost)."""

import json
import time

import numpy as np
import pytest
import scipy.linalg

import numerics

from riapc.control import riccati
from riapc.control.perturbation import Controller
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.control.state import ControllerState
from riapc.control.weights import lq_ml_weights
from riapc.model import robots, trajectory

JUMP_T = 4.8


def make_controller(name, model, ref, settings=None):
    """The numpy core (these tests read its gain loop), whatever the factory's default core is."""
    return Controller(name, model, ref, settings if settings is not None else ControllerSettings())


@pytest.fixture(scope="module")
def model():
    return robots.puma560()


@pytest.fixture(scope="module")
def ref():
    return trajectory.default_reference()


def _run_to_jump(c, ref, t0=4.79):
    """Steps on the reference from t0 to just before JUMP_T (a warm controller)."""
    k0 = ref.index(t0)
    k_jump = ref.index(JUMP_T)
    for k in range(k0, k_jump):
        c.step(ref.t[k], ref.q[k], ref.qd[k])
    return k_jump


def _jump_step(c, ref, X):
    """One step at JUMP_T with the measured positions of joints 2 and 3 off by X [rad]."""
    k = ref.index(JUMP_T)
    q = ref.q[k].copy()
    q[1:3] += X
    return c.step(ref.t[k], q, ref.qd[k])


def test_no_qz_after_the_first_step(model, ref, monkeypatch):
    calls = []
    real = scipy.linalg.solve_discrete_are

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", counting)
    c = make_controller("riapc", model, ref)
    c.step(ref.t[ref.index(4.79)], ref.q[ref.index(4.79)], ref.qd[ref.index(4.79)])
    assert len(calls) == 2  # the first step: LQ and ML
    _run_to_jump(c, ref, 4.791)
    _, info = _jump_step(c, ref, 0.2)
    k = ref.index(JUMP_T)
    for i in range(1, 30):  # the state stays off: the steps after the jump trip the old guard
        q = ref.q[k + i].copy()
        q[1:3] += 0.2
        c.step(ref.t[k + i], q, ref.qd[k + i])
    assert len(calls) == 2 and c.state.exact_solves == 1


def test_paper_jump_takes_four_newton_steps(model, ref):
    """The nominal scenario's 0.2 rad sensor jump: 4 warm Newton steps reach the tolerance."""
    c = make_controller("riapc", model, ref)
    _run_to_jump(c, ref)
    assert c.state.gain_residual <= c.settings.gain_tolerance
    _, info = _jump_step(c, ref, 0.2)
    assert info.gain_iterations == 4 and not info.gain_flagged and not info.exact_gains
    assert info.gain_residual <= c.settings.gain_tolerance
    # the gains are those of scipy's DARE on the same model
    A, B = c.model_matrices
    w = lq_ml_weights(c.settings)
    for K, Q, R, X in zip(c.gains, w.Q, w.R, c.state.P):
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K_ref = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        # each judged by its own residual: the DARE's perturbation bound (tests/numerics.py)
        assert np.linalg.norm(K - K_ref) <= numerics.gain_difference_bound(A, B, Q, R, X, P)


def test_ordinary_steps_take_one_newton_step(model, ref):
    c = make_controller("iapc", model, ref)
    k0 = ref.index(3.0)
    infos = [c.step(ref.t[k], ref.q[k] + 1e-3, ref.qd[k])[1] for k in range(k0, k0 + 50)]
    assert infos[0].exact_gains and infos[0].gain_iterations == 0  # the DARE was already exact
    assert all(i.gain_iterations == 1 and not i.gain_flagged for i in infos[1:])
    assert max(i.gain_residual for i in infos) <= c.settings.gain_tolerance


def test_cap_reached_is_flagged_and_the_next_update_goes_on(model, ref):
    """A 0.8 rad jump needs 10 Newton steps: with the cap at 6 the step is flagged, not an error."""
    c = make_controller("riapc", model, ref, ControllerSettings(newton_max_iterations=6))
    _run_to_jump(c, ref)
    tau, info = _jump_step(c, ref, 0.8)
    assert np.all(np.isfinite(tau))
    assert info.gain_iterations == 6 and info.gain_flagged
    assert info.gain_residual > c.settings.gain_tolerance
    assert c.state.flagged_updates == 1 and c.state.gain_flagged
    # The next update starts from the last iterate and finishes the job.
    k = ref.index(JUMP_T) + 1
    q = ref.q[k].copy()
    q[1:3] += 0.8
    _, info2 = c.step(ref.t[k], q, ref.qd[k])
    assert not info2.gain_flagged and info2.gain_residual <= c.settings.gain_tolerance
    assert c.state.flagged_updates == 1


def test_a_larger_cap_converges(model, ref):
    c = make_controller("riapc", model, ref, ControllerSettings(newton_max_iterations=12))
    _run_to_jump(c, ref)
    _, info = _jump_step(c, ref, 0.8)
    assert info.gain_iterations == 10 and not info.gain_flagged


def _exact_gains(c):
    """(2, n, 2n): the restart's gains on the controller's last (A, B), computed as the update does."""
    A, B = c.model_matrices
    w = lq_ml_weights(c.settings)
    P = np.stack([riccati.solve_dare(A, B, w.Q[i], w.R[i]) for i in range(2)])
    return riccati.lq_gain(np.stack([A, A]), np.stack([B, B]), P, w.R[:2])


def _assert_restart_gains(c, K):
    """K (2, n, 2n) equals the restart's gains of :func:`_exact_gains` up to the rounding of the gain
    formula K = S^-1 B^T P A, S = R + B^T P B: the update and this test evaluate it on differently laid
    out (stacked) arrays, which BLAS kernels may sum in another order (OPENBLAS_CORETYPE=Nehalem gave
    1.3e-18 relative where the default kernel gave 0). Bound per problem: cond(S) gamma(2(2n + n))
    |K|, gamma(k) = k eps / (1 - k eps); the previous gains are orders of magnitude farther."""
    A, B = c.model_matrices
    w = lq_ml_weights(c.settings)
    E = _exact_gains(c)
    for i in range(2):
        P = riccati.solve_dare(A, B, w.Q[i], w.R[i])
        S = w.R[i] + B.T @ P @ B
        k = 2 * (A.shape[0] + B.shape[1])
        gamma = k * np.finfo(float).eps / (1 - k * np.finfo(float).eps)
        bound = np.linalg.cond(S) * gamma * np.max(np.abs(E[i]))
        assert np.max(np.abs(K[i] - E[i])) <= bound, (i, np.max(np.abs(K[i] - E[i])), bound)


def test_unstable_closed_loop_restarts_from_the_exact_dare(model, ref, monkeypatch):
    """A warm start whose gain does not stabilise the new model (here P = 0: the open loop, whose
    gravity and integrator modes are not Schur stable): no exception, the update restarts from
    scipy's DARE (one QZ solve per problem), and the next update is warm again."""
    calls = []
    real = scipy.linalg.solve_discrete_are

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    c = make_controller("riapc", model, ref)
    _run_to_jump(c, ref)
    st = c.get_state()
    st.P[:] = 0.0
    c.set_state(st)
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", counting)
    tau, info = _jump_step(c, ref, 0.0)
    K = np.stack(c.gains)
    n_calls = len(calls)
    _assert_restart_gains(c, K)  # the restart's gains, up to the formula's rounding
    del calls[n_calls:]  # the check's own DAREs
    assert np.all(np.isfinite(tau))
    assert info.exact_gains and not info.gain_flagged and len(calls) == 2 and c.state.exact_solves == 2
    assert info.gain_residual <= c.settings.gain_tolerance
    k = ref.index(JUMP_T) + 1
    _, info = c.step(ref.t[k], ref.q[k], ref.qd[k])
    assert not info.exact_gains and info.gain_iterations >= 1 and not info.gain_flagged and len(calls) == 2


def test_unstable_closed_loop_keeps_the_previous_gains_when_the_restart_fails(model, ref, monkeypatch):
    """As above, but the exact DARE fails too: the previous gains are kept and the step is flagged."""
    c = make_controller("riapc", model, ref)
    _run_to_jump(c, ref)
    st = c.get_state()
    K_prev = st.K.copy()
    st.P[:] = 0.0
    c.set_state(st)

    def no_dare(*args):
        raise riccati.RiccatiError("DARE has no stabilising solution")

    monkeypatch.setattr(riccati, "solve_dare", no_dare)
    tau, info = _jump_step(c, ref, 0.0)
    assert np.all(np.isfinite(tau))
    assert info.gain_flagged and info.gain_iterations == 0 and not info.exact_gains
    assert np.array_equal(c.state.K, K_prev) and c.state.exact_solves == 1
    assert not info.gain_residual <= c.settings.gain_tolerance  # inf: P = 0 has no relative residual
    A, B = c.model_matrices
    assert np.allclose(c._Phi, A - B @ K_prev, rtol=0, atol=0)  # predictions use the kept gains


def test_failure_in_a_later_newton_step_restarts_once(model, ref, monkeypatch):
    """A later Newton step fails: the exact restart; a step failing after the restart keeps its start
    (the restart's exact gains), flagged."""
    c = make_controller("riapc", model, ref)
    _run_to_jump(c, ref)
    real = riccati.newton_step
    calls = []

    def second_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise riccati.RiccatiError("closed loop Phi = A - B K is not Schur stable")
        return real(*args, **kwargs)

    monkeypatch.setattr(riccati, "newton_step", second_fails)
    _, info = _jump_step(c, ref, 0.2)
    assert info.exact_gains and not info.gain_flagged and info.gain_iterations >= 1
    assert c.state.exact_solves == 2

    def all_fail(*args, **kwargs):
        raise riccati.RiccatiError("closed loop Phi = A - B K is not Schur stable")

    # the restart's DARE residual is then forced above the tolerance, so a Newton step follows it
    monkeypatch.setattr(riccati, "newton_step", all_fail)
    real_dare = riccati.solve_dare
    monkeypatch.setattr(riccati, "solve_dare", lambda A, B, Q, R: real_dare(A, B, Q, R) * (1 + 1e-6))
    k = ref.index(JUMP_T) + 1
    _, info = c.step(ref.t[k], ref.q[k], ref.qd[k])
    assert info.gain_flagged and info.gain_iterations == 0 and info.exact_gains
    _assert_restart_gains(c, np.stack(c.gains))  # kept: the restart's (the previous ones are ~1e-6 away)
    monkeypatch.setattr(riccati, "newton_step", real)
    monkeypatch.setattr(riccati, "solve_dare", real_dare)
    _, info = c.step(ref.t[k + 1], ref.q[k + 1], ref.qd[k + 1])
    assert not info.gain_flagged


def test_state_round_trip_keeps_the_gain_report(model, ref):
    c = make_controller("riapc", model, ref, ControllerSettings(newton_max_iterations=2))
    _run_to_jump(c, ref)
    _jump_step(c, ref, 0.2)
    st = c.get_state()
    assert st.gain_flagged and st.flagged_updates == 1
    back = ControllerState.from_jsonable(json.loads(json.dumps(st.to_jsonable())))
    assert (back.gain_residual, back.gain_flagged, back.flagged_updates) == (st.gain_residual, True, 1)
    c2 = make_controller("riapc", model, ref, ControllerSettings(newton_max_iterations=2))
    c2.set_state(back)
    k = ref.index(JUMP_T) + 1
    t1, i1 = c.step(ref.t[k], ref.q[k], ref.qd[k])
    t2, i2 = c2.step(ref.t[k], ref.q[k], ref.qd[k])
    assert np.array_equal(t1, t2) and i1.gain_residual == i2.gain_residual


def test_held_gains_report_their_residual(model, ref):
    c = make_controller("iapc", model, ref, ControllerSettings(relinearize_every=5))
    k0 = ref.index(3.0)
    infos = [c.step(ref.t[k], ref.q[k], ref.qd[k])[1] for k in range(k0, k0 + 10)]
    assert [i.gain_iterations for i in infos[5:]] == [1, 0, 0, 0, 0]
    assert all(i.gain_residual == infos[5].gain_residual for i in infos[6:])


def test_cap_setting_is_checked():
    for bad in (0, -1, 1.5, True, 101):
        with pytest.raises(SettingsError, match="newton_max_iterations"):
            ControllerSettings(newton_max_iterations=bad)


def test_blas_is_one_thread_inside_the_step_and_restored_after(model, ref, monkeypatch):
    from threadpoolctl import threadpool_info

    from riapc.control import blas, perturbation

    seen = []
    real = perturbation.Controller._step

    def spy(self, *args):
        seen.append([lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"])
        return real(self, *args)

    before = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    monkeypatch.setattr(perturbation.Controller, "_step", spy)
    c = make_controller("iapc", model, ref)
    k = ref.index(1.0)
    c.step(1.0, ref.q[k], ref.qd[k])
    assert seen and all(n == 1 for n in seen[0])
    assert [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"] == before
    with blas.one_blas_thread():  # re-entrant: the inner exit does not restore
        with blas.one_blas_thread():
            pass
        assert all(lib["num_threads"] == 1 for lib in threadpool_info() if lib["user_api"] == "blas")


# ---------------------------------------------------------------------- measurements (docs)
def newton_sequence(model, ref, X, cap=40):
    """Relative DARE residuals [LQ, ML] of successive warm Newton steps at a jump of X [rad]."""
    c = make_controller("riapc", model, ref)
    _run_to_jump(c, ref)
    st, gu = c.state, c._gains
    k = ref.index(JUMP_T)
    q = ref.q[k].copy()
    q[1:3] += X
    a, b = np.empty_like(st.A), np.empty_like(st.B)
    gu.linearizer.discrete(q, ref.qd[k], ref.tau[k], a, b)
    A, B = np.stack([a, a]), np.stack([b, b])
    P_star = np.stack([riccati.solve_dare(a, b, gu.Q[i], gu.R[i]) for i in range(2)])
    e0 = np.linalg.norm(st.P - P_star, axis=(1, 2)) / np.linalg.norm(P_star, axis=(1, 2))
    P, d, out = st.P.copy(), st.doublings, []
    for _ in range(cap):
        P, _, res, d = riccati.newton_step(A, B, gu.Q, gu.R, P, max(d - 1, 0))
        out.append(res)
        if res.max() <= c.settings.gain_tolerance:
            break
    return e0, np.array(out)


def test_residual_converges_quadratically_from_the_paper_jump(model, ref):
    """r_{k+1} <= c r_k^2 with c below 3e3 for both problems (docs/derivations.md section 6)."""
    e0, r = newton_sequence(model, ref, 0.2)
    assert len(r) == 4
    ratio = r[1:] / r[:-1] ** 2
    assert np.all(ratio[:, 0][:2] < 3e3) and np.all(ratio[:, 1] < 3e3)
    e0_half, r_half = newton_sequence(model, ref, 0.1)
    assert 3.5 < r[0, 1] / r_half[0, 1] < 5.0  # r_1 ~ X^2


def _measure() -> None:  # pragma: no cover - prints the tables of docs/derivations.md section 6
    from riapc.control.blas import one_blas_thread

    model, ref = robots.puma560(), trajectory.default_reference()
    print("X [rad] | e0 = |P_prev - P*|/|P*| LQ, ML | r_1 LQ, ML | Newton steps to 1e-9 | residuals of ML")
    with one_blas_thread():
        for X in (0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.0):
            e0, r = newton_sequence(model, ref, X)
            print(f"{X} | {e0[0]:.2g}, {e0[1]:.2g} | {r[0, 0]:.2g}, {r[0, 1]:.2g} | {len(r)} | "
                  + ", ".join(f"{x:.1e}" for x in r[:, 1]))
    print("\nstep cost [us] on the warm controller (median of 7 runs, the jump step):")
    for X, cap in ((0.0, 6), (0.2, 6), (0.4, 6), (0.8, 6)):
        times, its = [], None
        for _ in range(7):
            c = make_controller("riapc", model, ref, ControllerSettings(newton_max_iterations=cap))
            _run_to_jump(c, ref)
            _, info = _jump_step(c, ref, X)
            times.append(info.compute_s * 1e6)
            its = info.gain_iterations, info.gain_flagged
        print(f"X = {X} rad, cap {cap}: {its[0]} Newton steps (flagged {its[1]}): median {np.median(times):.0f}, "
              f"min {min(times):.0f} us")
    c = make_controller("riapc", model, ref)
    _run_to_jump(c, ref)
    st, gu = c.state, c._gains
    A, B = np.stack([st.A, st.A]), np.stack([st.B, st.B])
    ts = []
    with one_blas_thread():
        for _ in range(300):
            t0 = time.perf_counter()
            riccati.newton_step(A, B, gu.Q, gu.R, st.P, max(st.doublings - 1, 0))
            ts.append(time.perf_counter() - t0)
    print(f"one batched Newton step (LQ+ML, {st.doublings} doublings): median {np.median(ts) * 1e6:.0f} us")


class _Recorder:  # pragma: no cover - a controller proxy that keeps every StepInfo
    def __init__(self, controller):
        self.controller, self.infos = controller, []

    def step(self, t, q, qd, ref=None):
        tau, info = self.controller.step(t, q, qd, ref)
        self.infos.append(info)
        return tau, info


def _measure_run(scenario_name: str, name: str) -> None:  # pragma: no cover
    """The whole scenario's gain updates: Newton steps per update, flagged updates, step cost."""
    from riapc.experiments import scenario
    from riapc.model import plant as pl
    from riapc.sim.simulate import simulate

    sc = scenario.load(scenario_name)
    r = sc.reference
    k = r.index(sc.t_start)
    p = pl.Plant(sc.plant_model, sc.plant_settings, r.q[k], r.qd[k])
    p.t = sc.t_start
    rec = _Recorder(make_controller(name, sc.controller_model, r, sc.controller_settings))
    simulate(rec, p, r, sc.t_start, sc.t_stop)
    its = np.array([i.gain_iterations for i in rec.infos])
    us = np.array([i.compute_s for i in rec.infos]) * 1e6
    vals, counts = np.unique(its, return_counts=True)
    print(f"{scenario_name} {name}: {its.size} steps; Newton steps per update {dict(zip(vals.tolist(), counts.tolist()))}; "
          f"flagged {sum(i.gain_flagged for i in rec.infos)}; DARE (QZ) solves {rec.controller.state.exact_solves}; "
          f"max residual {max(i.gain_residual for i in rec.infos):.1e}")
    print(f"    step [us]: median {np.median(us):.0f}, p99 {np.percentile(us, 99):.0f}, max {us.max():.0f}; "
          + "; ".join(f"{v} Newton steps: median {np.median(us[its == v]):.0f}" for v in vals))


if __name__ == "__main__":  # pragma: no cover
    import sys

    if len(sys.argv) > 1:  # python tests/test_control_gains.py nominal riapc
        _measure_run(sys.argv[1], sys.argv[2])
    else:
        _measure()
