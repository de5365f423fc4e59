"""LT and LMT in the controller (issue 14 item 1): ``ControllerSettings.interpolation``, the tail in
``ControllerState``, the step of ``docs/interpolation.md`` section 7, and the linearised LMT loop.

The reference for the step is ``tests/test_control_lmt.py``'s ``lmt_closed_loop`` (the sequence of
section 7 written out): with the gain update reduced to the one warm Newton step that loop takes,
the controller must reproduce it bit for bit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from riapc.control import riccati
from riapc.control import tail as tl
from riapc.control.perturbation import Controller, time_interpolation
from riapc.control.factory import resolve_core
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.control.state import ControllerState
from riapc.errors import ControllerInputError
from riapc.model import robots, trajectory
from riapc.model.plant import Disturbance, Plant, PlantSettings

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_control_lmt import lmt_closed_loop  # noqa: E402
import numerics  # noqa: E402

MODES = ("lt", "lmt", "lmt_qp")


@pytest.fixture(scope="module")
def puma():
    return robots.puma560()


@pytest.fixture(scope="module")
def ref():
    return trajectory.default_reference()


def numpy_settings(mode: str, **kw) -> ControllerSettings:
    return ControllerSettings(core="numpy", interpolation=mode, **kw)


def jump_run(ctrl, model, ref, t0=4.75, steps=200, jump=0.2, record=None):
    """The closed loop of lmt_closed_loop (nominal PUMA-560, position jump of joints 2, 3 at 4.8 s)."""
    k0 = ref.index(t0)
    dist = (Disturbance(4.8, "position_jump", np.array([0.0, jump, jump, 0.0, 0.0, 0.0])),)
    p = Plant(model, PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=dist), ref.q[k0], ref.qd[k0])
    p.t = t0
    out = {"tau": [], "lam": [], "feasible": [], "t": [], "q": [], "qd": []}
    for k in range(steps):
        t = t0 + k * ref.h
        q, qd = p.measure()
        if record is not None and k == record[0]:
            record.append((ctrl.get_state(), p.get_state(), k))
        tau, info = ctrl.step(t, q, qd)
        p.step(tau, ref.h)
        lam = (1.0 - info.alpha, info.alpha - info.lam_tail, info.lam_tail)
        for key, v in (("tau", tau), ("lam", lam), ("feasible", info.feasible), ("t", t), ("q", q), ("qd", qd)):
            out[key].append(v)
    return {k: np.array(v) for k, v in out.items()}


# ----------------------------------------------------------------------------- settings
def test_interpolation_setting_values_and_core():
    assert ControllerSettings().interpolation == "lm"
    for mode in MODES:
        assert numpy_settings(mode).interpolation == mode
    with pytest.raises(SettingsError, match="interpolation: expected one of"):
        ControllerSettings(core="numpy", interpolation="lqt")
    for mode in MODES:  # the compiled core implements LM only: an explicit native core is refused where
        # settings are validated; core = "auto" (the default) resolves to numpy (issue 19)
        with pytest.raises(SettingsError, match=f"^interpolation: '{mode}' runs on the numpy core only \\(the native "
                                                "core implements \\['lm'\\]\\); set core = \"auto\" or \"numpy\"$"):
            ControllerSettings(interpolation=mode, core="native")
        with pytest.raises(SettingsError, match="core"):
            numpy_settings(mode).replace(core="native")
        assert resolve_core("riapc", ControllerSettings(interpolation=mode)) == "numpy"
        assert resolve_core("riapc", ControllerSettings()) == "native"


def test_scenario_file_takes_interpolation():
    from riapc.errors import ScenarioError
    from riapc.experiments import scenario

    base = '[scenario]\nname = "x"\nt_start = 4.7\nt_stop = 4.8\n[controller]\n'
    sc = scenario.from_text(base + 'interpolation = "lmt"\ncore = "numpy"\n')
    assert sc.controller_settings.interpolation == "lmt"
    assert scenario.from_text(base + 'interpolation = "lmt"\n').controller_settings.core == "auto"  # numpy, resolved
    with pytest.raises(ScenarioError, match="interpolation.*core"):
        scenario.from_text(base + 'interpolation = "lmt"\ncore = "native"\n')


def test_controllers_without_interpolation_ignore_it(puma, ref):
    k = ref.index(5.0)
    for name in ("lq", "lq_robust"):
        a = Controller(name, puma, ref, numpy_settings("lm"))
        b = Controller(name, puma, ref, numpy_settings("lmt"))
        assert b.mode == "lm" and b.state.tail is None
        for i in range(3):
            ta, ia = a.step(5.0 + i * ref.h, ref.q[k + i] + 0.05, ref.qd[k + i])
            tb, ib = b.step(5.0 + i * ref.h, ref.q[k + i] + 0.05, ref.qd[k + i])
            assert np.array_equal(ta, tb) and ib.lam_tail == 0.0


# ----------------------------------------------------------------------------- the step
@pytest.mark.parametrize("mode", MODES)
def test_step_is_the_reference_sequence_bit_for_bit(puma, ref, mode):
    """Section 7 in Controller.step = lmt_closed_loop (same one-Newton-step gains): the same arithmetic in
    another order and batching, so equal to what rounding grows to along the run (bit-equal on some BLAS
    kernels, not on others: OPENBLAS_CORETYPE=Nehalem)."""
    o = lmt_closed_loop("lt" if mode == "lt" else "lmt", "qp" if mode == "lmt_qp" else "lp", t0=4.75, t1=5.0)
    s = numpy_settings(mode, newton_max_iterations=1, gain_tolerance=1e30)
    r = jump_run(Controller("iapc", puma, ref, s), puma, ref, steps=250)
    # the same run with gamma(2n) rounding per step (tests/numerics.py): what two orders of the same sums may differ by
    rp = jump_run(numerics.PerturbedInputs(Controller("iapc", puma, ref, s), numerics.gamma(12)), puma, ref, steps=250)
    numerics.assert_within_rounding("tau", o["tau"], r["tau"], rp["tau"], 6)
    assert np.array_equal(r["feasible"], o["feasible"])
    numerics.assert_within_rounding("lam", o["lam"], r["lam"], rp["lam"], 6)
    assert r["lam"][:, 2].max() > 0.5  # the tail carried the response


def test_first_step_tail_is_the_ml_solution(puma, ref):
    """Without a previous plan the tail is ML's: LT's first step is LM's first step."""
    k = ref.index(5.0)
    q, qd = ref.q[k] + np.array([0, 0.3, 0.3, 0, 0, 0]), ref.qd[k]
    lm = Controller("iapc", puma, ref, numpy_settings("lm"))
    lt = Controller("iapc", puma, ref, numpy_settings("lt"))
    t_lm, i_lm = lm.step(5.0, q, qd)
    t_lt, i_lt = lt.step(5.0, q, qd)
    assert i_lm.alpha > 0.1  # the LP is active
    assert i_lt.alpha == pytest.approx(i_lm.alpha, abs=1e-12) and i_lt.lam_tail == i_lt.alpha
    np.testing.assert_allclose(t_lt, t_lm, rtol=0, atol=1e-9)
    assert lt.state.have_tail and not lm.state.have_tail and lm.state.tail is None


@pytest.mark.parametrize("name", ["iapc", "riapc"])
def test_lmt_step_is_feasible_wherever_lm_is(puma, ref, name, monkeypatch):
    """At every step of an LMT run the triangle contains LM's segment: LMT is feasible whenever LM's
    LP on the same rows is, never further from LQ, and its least violation is no larger."""
    from riapc.control import interpolation, lp2, perturbation

    seen = []
    solve = lp2.solve_weights

    def spy(D, e, s=None, M=None, q=None):
        r = solve(D, e, s, M, q)
        seen.append((r, interpolation.solve_alpha(D[0], e, s)))
        return r

    monkeypatch.setattr(perturbation.lp2, "solve_weights", spy)
    runs = [jump_run(Controller(name, puma, ref, numpy_settings("lmt")), puma, ref, steps=150, jump=jump)
            for jump in (0.2, 0.5)]  # 0.2 rad: LM's LP active and feasible; 0.5 rad: no feasible plan at most steps
    assert len(seen) == 300 and (~runs[1]["feasible"]).sum() > 50
    active = 0
    for r, lm in seen:
        if lm.feasible:
            assert r.feasible and r.lam_ml + r.lam_tail <= lm.alpha + 1e-12
            active += lm.alpha > 0
        else:
            assert r.violation <= lm.violation + 1e-9
    assert active > 20
    for run in runs:
        np.testing.assert_allclose(run["lam"].sum(axis=1), 1.0, atol=1e-15)
        assert run["lam"].min() >= 0.0


# ----------------------------------------------------------------------------- the state
@pytest.mark.parametrize("mode", MODES)
def test_state_round_trip_continues_bit_for_bit(puma, ref, mode):
    c = Controller("riapc", puma, ref, numpy_settings(mode))
    saved = [60]
    first = jump_run(c, puma, ref, steps=120, record=saved)
    st, pst, k = saved[1]
    assert st.have_tail and st.tail.shape == (2, 12) and np.abs(st.tail).max() > 0
    blob = json.dumps(st.to_jsonable())
    back = ControllerState.from_jsonable(json.loads(blob))
    assert np.array_equal(back.tail, st.tail) and back.have_tail and back.cost_doublings == st.cost_doublings
    # Restore into a fresh controller and continue from step k.
    c2 = Controller("riapc", puma, ref, numpy_settings(mode))
    c2.set_state(back)
    p = Plant(puma, PlantSettings(tau_max=robots.PUMA560_TAU_MAX,
                                  disturbances=(Disturbance(4.8, "position_jump", np.array([0, 0.2, 0.2, 0, 0, 0.0])),)),
              ref.q[0], ref.qd[0])
    p.set_state(pst)
    for j in range(k, 120):
        q, qd = p.measure()
        tau, _ = c2.step(4.75 + j * ref.h, q, qd)
        p.step(tau, ref.h)
        assert np.array_equal(tau, first["tau"][j]), j
    # reset forgets the tail
    c2.reset()
    assert not c2.state.have_tail and np.array_equal(c2.state.tail, np.zeros((2, 12))) and c2.state.cost_doublings == 0


def test_state_of_another_interpolation_is_refused(puma, ref):
    lm = Controller("iapc", puma, ref, numpy_settings("lm"))
    lmt = Controller("iapc", puma, ref, numpy_settings("lmt"))
    with pytest.raises(ControllerInputError, match="another kind or size"):
        lmt.set_state(lm.get_state())
    with pytest.raises(ControllerInputError, match="another kind or size"):
        lm.set_state(lmt.get_state())
    lm.set_state(lm.get_state())
    lmt.set_state(lmt.get_state())


# ----------------------------------------------------------------------------- linearised loop
def test_closed_loop_matrix_is_the_step_at_frozen_weights(puma, ref):
    """tail.closed_loop = reanchor, torque, advance and the model x+ = A x + B u, iterated."""
    from riapc.control.linearize import Linearizer

    cs = ControllerSettings()
    k = ref.index(4.8)
    n = puma.nv
    A, B = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n))
    Linearizer(puma, cs.sample_time).discrete(ref.q[k], ref.qd[k], ref.tau[k], A, B)
    V, W = np.diag(cs.state_weight), np.diag(cs.input_weight)
    Q, R = np.stack([V, 0.1 * V]), np.stack([W, 1e4 * W])
    P = np.stack([riccati.solve_dare(A, B, Q[c], R[c]) for c in range(2)])
    K = riccati.lq_gain(np.stack([A, A]), np.stack([B, B]), P, R)
    Phi = np.stack([A, A]) - np.stack([B, B]) @ K
    rng = np.random.default_rng(3)
    Ap, Bp = A + 1e-3 * rng.normal(size=A.shape), B * 1.1  # another plant: the robust check's case
    for mode in ("ml", "lq"):
        for lam in ((0.2, 0.3, 0.5), (0.0, 0.0, 1.0), (0.6, 0.4, 0.0)):
            F = tl.closed_loop(A, B, K, lam, mode, Ap, Bp)
            x, z = rng.normal(size=2 * n), rng.normal(size=(2, 2 * n))
            w = z[0] if mode == "ml" else z[1]
            s = np.concatenate([x, w])
            for _ in range(5):
                zt = tl.reanchor(z, x, mode)
                X, U = tl.predict(Phi, K, x, zt, 1)
                u0 = lam[0] * U[0, 0, :, 0] + lam[1] * U[0, 1, :, 0] + lam[2] * U[0, :, :, 1].sum(axis=0)
                x = Ap @ x - Bp @ u0
                z = tl.advance(X[1], lam)
                s = F @ s
                np.testing.assert_allclose(s[:2 * n], x, rtol=1e-10, atol=1e-12)
                np.testing.assert_allclose(s[2 * n:], z[0] if mode == "ml" else z[1], rtol=1e-10, atol=1e-12)
    # Vertices: LM's weights give LM's closed loop (and zeros), the pure tail A - B K_ML and Phi_LQ.
    rad = lambda M: np.sort(np.abs(np.linalg.eigvals(M)))
    a = 0.3
    lm = rad(tl.closed_loop(A, B, K, (1 - a, a, 0.0)))
    np.testing.assert_allclose(lm[2 * n:], rad(A - B @ ((1 - a) * K[0] + a * K[1])), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(lm[:2 * n], 0.0, atol=1e-7)
    pure = rad(tl.closed_loop(A, B, K, (0.0, 0.0, 1.0)))
    np.testing.assert_allclose(pure, np.sort(np.concatenate([rad(Phi[0]), rad(Phi[1])])), rtol=1e-7)
    with pytest.raises(tl.RiapcError):
        tl.closed_loop(A, B, K, (1.0, 0.0, 0.0), "tail")


# ----------------------------------------------------------------------------- bench entry point
def test_time_interpolation_reports_every_mode(puma, ref):
    r = jump_run(Controller("riapc", puma, ref, numpy_settings("lm")), puma, ref, steps=80)
    doc = time_interpolation(puma, ref, r["t"], r["q"], r["qd"], modes=("lmt", "lt"))
    assert list(doc["modes"]) == ["lm", "lmt", "lt"]
    assert doc["steps"] == 79 and 0 < doc["active_steps"] < 79
    assert doc["ratio"]["lm"] == 1.0 and doc["ratio_active"]["lm"] == 1.0
    for v in doc["modes"].values():
        assert 0 < v["median_us"] <= v["p99_us"] <= v["max_us"] and v["infeasible_steps"] >= 0
    assert json.loads(json.dumps(doc)) == doc
