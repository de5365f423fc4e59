"""The native core (riapc._native) against the numpy reference: per step, closed loops, state, errors.

The numpy core is the reference (issue 12).  Tolerances come from the mathematics (issue 18,
tests/numerics.py): the two cores run the same arithmetic (the numpy core's one exact DARE is the
native SDA there, ``sda_start``), so they agree within what a gamma(2n) rounding per step grows to
along the same run, measured in each test by a numpy run with perturbed inputs; DARE solutions and
gains are judged by their own residuals through the DARE's perturbation bound.  The extension is built by ``pip install .``;
these tests fail (never skip) when it is missing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg

import numerics
from riapc.control import native
from riapc.control.controllers import Controller, ControllerInputError, ControllerState, make_controller
from riapc.control.linearize import Linearizer
from riapc.control.native import NativeController
from riapc.control.settings import ControllerSettings
from riapc.errors import RobotError, SettingsError
from riapc.model import plant as pl
from riapc.model import robots, trajectory
from riapc.sim.simulate import simulate

NAMES = ("lq", "lq_robust", "iapc", "riapc")


@pytest.fixture(scope="module")
def puma():
    return robots.puma560()


@pytest.fixture(scope="module")
def ref():
    return trajectory.default_reference()


def _jump_plant(model, ref, t0, size=0.2, kind="position_jump", duration=0.0):
    k = ref.index(t0)
    d = (pl.Disturbance(4.8, kind, np.array([0, size, size, 0, 0, 0.0]), duration),)
    p = pl.Plant(model, pl.PlantSettings(tau_max=np.array(robots.PUMA560_TAU_MAX), disturbances=d), ref.q[k], ref.qd[k])
    p.t = t0
    return p


def test_extension_is_built_against_this_pinocchio():
    import pinocchio as pin

    info = native.build_info()
    assert native.available()
    assert info["pinocchio"].split(".")[:2] == pin.__version__.split(".")[:2]
    assert "6" in info["fixed_sizes"].split(",")


@pytest.mark.parametrize("arm", ["puma560", "ur5", "panda"])
def test_model_file_gives_the_same_linearisation(arm):
    """The model reaches C++ through model_text: Euler (A, B) equal numpy's to the bit, ZOH to round-off."""
    model = robots.load(arm)
    n = model.nv
    rng = np.random.default_rng(1)
    for disc in ("euler", "zoh"):
        s = ControllerSettings.generic(n, tau_max=100.0, discretization=disc)
        c = NativeController("lq", model, None, s)
        lin = Linearizer(model, s.sample_time, disc)
        for _ in range(3):
            q, v, tau = rng.uniform(-1, 1, n), rng.normal(size=n), 5 * rng.normal(size=n)
            A, B = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n))
            lin.discrete(q, v, tau, A, B)
            An, Bn = c.linearize(q, v, tau)
            if disc == "euler":
                assert np.array_equal(A, An) and np.array_equal(B, Bn)
            else:
                # scipy's expm and Eigen's exp: scaling-and-squaring Pade, each backward stable (about u) on the
                # (3n x 3n) block matrix; h ||J|| << 1 (condition ~1), so forward within gamma(3n) of ||exp||
                tol = 2 * numerics.gamma(3 * n) * max(1.0, np.abs(A).sum(axis=1).max())
                assert np.abs(A - An).max() <= tol and np.abs(B - Bn).max() <= tol


def test_model_text_round_trips_every_number(puma):
    from riapc import _native

    text = native.model_text(puma)
    assert text.startswith("riapc-model 1\n") and text.endswith("end\n")
    assert f"vector armature {' '.join(repr(float(a)) for a in puma.armature)}" in text
    settings = native.settings_text(ControllerSettings())
    for broken, where in (("riapc-model 1\nnam puma\n", "line 2"), (text.replace("JointModelRZ", "JointModelSpherical", 1), "Spherical"),
                          ("".join(text.splitlines(True)[:10]), "end of file")):
        with pytest.raises(_native.ModelFormatError, match=where):
            _native.Core(broken, "lq", settings, None, None, None, 0.0)
    with pytest.raises(_native.SettingsFormatError, match="horizon"):
        _native.Core(text, "lq", settings.replace("horizon 10", "horizon 0"), None, None, None, 0.0)
    assert "\ninterpolation lm\n" in settings
    with pytest.raises(_native.SettingsFormatError, match="interpolation: the native core implements 'lm' only, got 'lmt'"):
        _native.Core(text, "lq", settings.replace("interpolation lm", "interpolation lmt"), None, None, None, 0.0)


def test_first_step_dare_is_scipys(puma, ref):
    """The SDA (no stabilising start needed) gives scipy's stabilising solution, LQ and ML weights:
    its own residual is at rounding level, and both answers agree within what their residuals allow."""
    from riapc import _native

    s = ControllerSettings()
    lin = Linearizer(puma, s.sample_time)
    A, B = np.zeros((12, 12)), np.zeros((12, 6))
    for t in (0.5, 3.0, 5.0, 9.0):
        k = ref.index(t)
        lin.discrete(ref.q[k], ref.qd[k], ref.tau[k], A, B)
        for f_q, f_r in ((1.0, 1.0), (s.ml_state_factor, s.ml_input_factor)):
            q, r = f_q * np.array(s.state_weight), f_r * np.array(s.input_weight)
            Q, R = np.diag(q), np.diag(r)
            P = scipy.linalg.solve_discrete_are(A, B, Q, R)
            X = _native.sda_dare(A, B, q, r)
            K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            Kx = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
            # the SDA's residual is the rounding of the terms it sums (gamma of three 12-term products)
            assert numerics.dare_terms(A, B, Q, R, X)["rel"] <= numerics.gamma(36)
            # each answer judged by its own residual, through the DARE's perturbation bound (tests/numerics.py)
            assert np.linalg.norm(X - P) <= numerics.solution_difference_bound(A, B, Q, R, X, P)
            assert np.linalg.norm(Kx - K) <= numerics.gain_difference_bound(A, B, Q, R, X, P)


@pytest.fixture
def sda_start(monkeypatch):
    """The numpy core's one exact DARE (first step) by the native SDA instead of scipy's QZ.

    The two cores then run the same arithmetic from the first step on; how QZ and the SDA differ is
    ``test_first_step_dare_is_scipys``'s question (a 1e-8 gain difference times a 0.3 rad/s state
    error is a torque difference no rounding bound covers, and none should).
    """
    from riapc import _native
    from riapc.control import riccati

    def sda(A, B, Q, R):
        X = _native.sda_dare(A, B, np.ascontiguousarray(np.diag(Q)), np.ascontiguousarray(np.diag(R)))
        return 0.5 * (X + X.T)

    monkeypatch.setattr(riccati, "solve_dare", sda)


def _trio(make, name, *args, rel=None):
    """(numpy, native, numpy with gamma(2n)-perturbed inputs, or ``rel``) controllers of ``name``."""
    n = args[0].nv
    return (make(Controller, name, *args), make(NativeController, name, *args),
            numerics.PerturbedInputs(make(Controller, name, *args), numerics.gamma(2 * n) if rel is None else rel))


def _make(cls, name, model, ref, s):
    return cls(name, model, ref, s)


def _assert_traces_agree(tn, tc, tp):
    """Native trace ``tc`` vs numpy ``tn``: within what a gamma(2n) rounding per step grows to over
    this closed loop, measured by the perturbed numpy trace ``tp`` (tests/numerics.py)."""
    n = tn.q.shape[1]
    for what in ("q", "qd", "tau", "alpha", "rho"):
        numerics.assert_within_rounding(what, getattr(tc, what), getattr(tn, what), getattr(tp, what), n)


@pytest.mark.parametrize("name", NAMES)
def test_per_step_on_random_states(puma, ref, name, sda_start):
    """Same random states into both cores: torques, alpha, rho and gains within rounding, the same reports."""
    s = ControllerSettings(rho_start=2.0)
    cn, cc, cp = _trio(lambda cls, *a: cls(*a), name, puma, ref, s)
    rng = np.random.default_rng(7)
    rows = {"tau": ([], [], []), "alpha": ([], [], []), "rho": ([], [], []), "gains": ([], [], [])}
    for i in range(60):
        t = 4.5 + 0.001 * i
        k = ref.index(t)
        q = ref.q[k] + 0.02 * rng.normal(size=6)
        qd = ref.qd[k] + 0.3 * rng.normal(size=6)
        outs = [c.step(t, q, qd) for c in (cn, cc, cp)]
        inf_n, inf_c = outs[0][1], outs[1][1]
        assert (inf_c.feasible, inf_c.exact_gains, inf_c.gain_flagged, inf_c.gain_iterations) == (
            inf_n.feasible, inf_n.exact_gains, inf_n.gain_flagged, inf_n.gain_iterations)
        for j, (c, (tau, info)) in enumerate(zip((cn, cc, cp.controller), outs)):
            rows["tau"][j].append(tau)
            rows["alpha"][j].append(info.alpha)
            rows["rho"][j].append(info.rho)
            rows["gains"][j].append(np.concatenate([K.ravel() for K in c.gains if K is not None]))
    for what, (num, nat, pert) in rows.items():
        # within what a gamma(2n) rounding per step grows to (tests/numerics.py), measured here
        numerics.assert_within_rounding(what, nat, num, pert, 6)


def test_gains_exact_along_the_run(puma, ref):
    """The native gains stay scipy's DARE gains (within what both residuals allow) through a 0.1 rad jump."""
    s = ControllerSettings()
    c = NativeController("riapc", puma, ref, s)
    V, W = np.diag(s.state_weight), np.diag(s.input_weight)
    p = _jump_plant(puma, ref, 4.6, 0.1)
    checked = 0
    for k in range(400):  # 4.6 .. 5.0 s, through the jump at 4.8 s
        q, qd = p.measure()
        tau, info = c.step(4.6 + k * ref.h, q, qd)
        p.step(tau, ref.h)
        if k % 8:
            continue
        A, B = c.model_matrices
        for Q, R, K, X in zip((V, s.ml_state_factor * V), (W, s.ml_input_factor * W), c.gains, c.get_state().P):
            P = scipy.linalg.solve_discrete_are(A, B, Q, R)
            K_ref = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            # the Newton gains (residual <= gain_tolerance) vs QZ's: the DARE's perturbation bound
            assert np.linalg.norm(K - K_ref) <= numerics.gain_difference_bound(A, B, Q, R, X, P), (k, Q[0, 0])
            checked += 1
    assert checked == 100
    assert c.get_state().exact_solves == 1 and c.get_state().flagged_updates == 0


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_puma_through_a_jump(puma, ref, name, sda_start):
    """4.7-5.3 s through a 0.2 rad jump (saturation, alpha > 0, rho adaptation): cores agree."""
    s = ControllerSettings()
    tn, tc, tp = (simulate(c, _jump_plant(puma, ref, 4.7), ref, 4.7, 5.3) for c in _trio(_make, name, puma, ref, s))
    _assert_traces_agree(tn, tc, tp)
    assert np.array_equal(tn.saturated, tc.saturated) and np.array_equal(tn.feasible, tc.feasible)
    if name in ("iapc", "riapc"):
        assert tn.alpha.max() > 0.1  # the LP was active


@pytest.mark.parametrize(
    "changes",
    [dict(relinearize_every=10), dict(discretization="zoh"), dict(robust_surface="riccati"),
     dict(rho_sensitivity="discrete", rho_cost_torque="robust"), dict(lookahead=False, robust_in_constraints=False),
     dict(horizon=30), dict(newton_max_iterations=1)],
    ids=lambda c: ",".join(c),
)
def test_closed_loop_settings_variants(puma, ref, changes, sda_start):
    s = ControllerSettings(**changes)
    # ZOH: the cores' (A, B) come from two algorithms (scipy's expm, Eigen's exp), each within gamma(3n) of exp
    rel = numerics.gamma(3 * 6) if s.discretization == "zoh" else None
    traces = (simulate(c, _jump_plant(puma, ref, 4.75), ref, 4.75, 5.1) for c in _trio(_make, "riapc", puma, ref, s, rel=rel))
    _assert_traces_agree(*traces)


def test_bounded_newton_reports_like_numpy(puma, ref):
    """With a cap of 1 Newton step, a 0.4 rad sensor jump flags updates; both cores say so alike."""
    s = ControllerSettings(newton_max_iterations=1)
    cores = [Controller("riapc", puma, ref, s), NativeController("riapc", puma, ref, s)]
    p = _jump_plant(puma, ref, 4.79, 0.4, "sensor_offset", 0.5)
    reports = [[], []]
    for k in range(30):
        q, qd = p.measure()
        t = 4.79 + k * ref.h
        taus = []
        for c, rep in zip(cores, reports):
            tau, info = c.step(t, q, qd)
            rep.append((info.gain_iterations, info.gain_flagged, info.exact_gains))
            taus.append(tau)
        p.step(taus[0], ref.h)
    assert reports[0] == reports[1]
    assert any(flag for _, flag, _ in reports[0])
    assert cores[0].get_state().flagged_updates == cores[1].get_state().flagged_updates > 0


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_nine_joint_panda(name, sda_start):
    """Any n: the 9-joint Panda (the dynamic-size core) holds a pose after a 0.01 rad offset, like numpy."""
    panda = robots.load("panda")
    n = panda.nv
    q0 = 0.5 * (panda.lowerPositionLimit + panda.upperPositionLimit)
    N = 300
    r = trajectory.Reference.from_joint_samples(panda, 0.001, np.tile(q0, (N, 1)), np.zeros((N, n)), np.zeros((N, n)))
    tau_max = np.maximum(np.abs(r.tau).max(axis=0) * 3.0, 5.0)
    s = ControllerSettings.generic(n, tau_max=tau_max)
    traces = []
    for c in _trio(_make, name, panda, r, s):
        p = pl.Plant(panda, pl.PlantSettings(tau_max=tau_max), q0 + 0.01, np.zeros(n))
        traces.append(simulate(c, p, r, 0.0, 0.2))
    _assert_traces_agree(*traces)
    assert np.abs(traces[1].error[-1]).max() < np.abs(traces[1].error[0]).max()


def test_external_reference_matches_numpy(puma, ref, sda_start):
    k = ref.index(3.0)
    sample = (ref.q[k], ref.qd[k], ref.qdd[k])
    cores = _trio(_make, "riapc", puma, None, ControllerSettings())
    for i in range(3):
        q = ref.q[k] + 0.01 * (i + 1)
        tn, tc, tp = (c.step(3.0, q, ref.qd[k], ref=sample)[0] for c in cores)
        numerics.assert_within_rounding("tau", tc, tn, tp, 6)  # gamma(2n) per step, measured (tests/numerics.py)


def test_state_round_trip_is_bit_exact(puma, ref):
    c = NativeController("riapc", puma, ref, ControllerSettings())
    p = _jump_plant(puma, ref, 4.7, 0.15)
    for k in range(150):
        q, qd = p.measure()
        tau, _ = c.step(4.7 + k * ref.h, q, qd)
        p.step(tau, ref.h)
    saved_c, saved_p = c.get_state(), p.get_state()
    blob = json.dumps(saved_c.to_jsonable())

    def run():
        out = []
        for k in range(150, 260):
            q, qd = p.measure()
            tau, info = c.step(4.7 + k * ref.h, q, qd)
            p.step(tau, ref.h)
            out.append(np.concatenate([tau, [info.rho, info.alpha, info.gain_residual]]))
        return np.array(out)

    first = run()
    c.set_state(saved_c)
    p.set_state(saved_p)
    second = run()
    assert np.array_equal(first, second)
    c.reset()
    c.set_state(ControllerState.from_jsonable(json.loads(blob)))  # what the FMU state blob holds
    p.set_state(saved_p)
    assert np.array_equal(run(), first)


def test_state_fields_and_exchange_with_numpy(puma, ref, sda_start):
    """The native state has every ControllerState field with numpy's shapes, and each core accepts the other's."""
    cn, cc, cp = _trio(_make, "iapc", puma, ref, ControllerSettings())
    k = ref.index(5.0)
    for c in (cn, cc, cp):
        for i in range(4):
            c.step(5.0 + i * ref.h, ref.q[k + i] + 0.03, ref.qd[k + i] - 0.2)
    sn, sc, sp = cn.get_state(), cc.get_state(), cp.controller.get_state()
    for field, value in sn.to_dict().items():
        other = getattr(sc, field)
        if isinstance(value, np.ndarray):
            assert other.shape == value.shape and other.dtype == value.dtype
            if value.size and np.isfinite(value).all():  # within rounding of the same arithmetic (tests/numerics.py)
                numerics.assert_within_rounding(field, other, value, getattr(sp, field), 6)
            else:
                assert np.array_equal(other, value, equal_nan=True), field
        else:
            assert type(other) is type(value), field
    assert (sc.steps, sc.exact_solves, sc.have_previous) == (sn.steps, sn.exact_solves, sn.have_previous)
    cc.set_state(sn)
    cn.set_state(sc)
    tn, tc, tp = (c.step(5.004, ref.q[k + 4], ref.qd[k + 4])[0] for c in (cn, cc, cp))
    numerics.assert_within_rounding("tau", tc, tn, tp, 6)  # states exchanged: still within rounding
    with pytest.raises(ControllerInputError, match="another kind or size"):
        cc.set_state(Controller("lq", puma, ref, ControllerSettings()).get_state())


def _error(c, *args, **kwargs):
    with pytest.raises(Exception) as info:
        c.step(*args, **kwargs)
    return type(info.value), str(info.value)


def test_bad_input_same_error_as_numpy(puma, ref, sda_start):
    s = ControllerSettings()
    cn, cc = Controller("riapc", puma, ref, s), NativeController("riapc", puma, ref, s)
    en, ec = Controller("riapc", puma, None, s), NativeController("riapc", puma, None, s)
    k = ref.index(1.0)
    q, qd = ref.q[k], ref.qd[k]
    cases = [
        (1.0, np.full(6, np.nan), qd),
        (1.0, q, np.zeros(5)),
        (1.0, q[:, None], qd),
        (1.0, q, [0.0, 0.0, np.inf, 0.0, 0.0, 0.0]),
        (1.0, "abc", qd),
        (-3.0, q, qd),
        (float("nan"), q, qd),
        ("soon", q, qd),
        (1e9, q, qd),
    ]
    for args in cases:
        err = _error(cn, *args)
        assert issubclass(err[0], ValueError)
        assert _error(cc, *args) == err, args
    ext = [((q, qd), {}), ((q, qd, np.zeros(3)), {}), ((q, qd, np.full(6, np.nan)), {})]
    for sample, _ in ext:
        assert _error(ec, 1.0, q, qd, ref=sample) == _error(en, 1.0, q, qd, ref=sample)
    assert _error(ec, 1.0, q, qd) == _error(en, 1.0, q, qd)  # no built-in reference
    # the controller is still usable, and int or list input goes through the checked path
    qd32 = qd.astype(np.float32).astype(float)
    tau_c, _ = cc.step(1.0, list(q), qd32)
    tau_n, _ = cn.step(1.0, list(q), qd32)
    tau_p, _ = numerics.PerturbedInputs(Controller("riapc", puma, ref, s), numerics.gamma(12)).step(1.0, q, qd32)
    numerics.assert_within_rounding("tau", tau_c, tau_n, tau_p, 6)  # gamma(2n) per step, measured (tests/numerics.py)


def test_every_setting_is_read_or_refused():
    """A ControllerSettings field the native core does not read is an error, never ignored."""
    fields = set(ControllerSettings().to_dict())
    sent = {line.split()[0] for line in native.settings_text(ControllerSettings()).splitlines()[:-1]}
    assert fields == sent | {"qp_solver", "core"}  # every field but what is not the core's business
    with pytest.raises(SettingsError, match="interpolation"):
        native.settings_text(ControllerSettings(interpolation="lt", core="numpy"))
    text = native.settings_text(ControllerSettings(horizon=7, lookahead=False))
    assert "horizon 7\n" in text and "lookahead false\n" in text and text.endswith("end\n")
    with pytest.raises(SettingsError, match="controller"):
        NativeController("qp_mpc", robots.puma560(), None, ControllerSettings())


def test_extension_rpath_is_relative():
    """The module finds libpinocchio_default.so next to it (site-packages/cmeel.prefix/lib), no absolute path."""
    import shutil
    import subprocess

    from riapc import _native

    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf is not installed")
    if "site-packages" not in _native.__file__:
        pytest.skip(f"{_native.__file__} is a development build, not an installed one")
    out = subprocess.run([readelf, "-d", _native.__file__], capture_output=True, text=True, check=True).stdout
    paths = [line for line in out.splitlines() if "RUNPATH" in line or "RPATH" in line]
    assert paths and all("$ORIGIN/../cmeel.prefix/lib" in line for line in paths), paths
    assert "libpinocchio_default.so" in out and "libpython" not in out


@pytest.mark.parametrize("name", ("lq_robust", "iapc", "riapc"))
def test_golden_spans_agree_between_cores(name, sda_start):
    """The golden-trace runs (nominal scenario, 4.75-5.05 s, through the sensor offset): both cores
    within what rounding grows to along the run (tests/numerics.py)."""
    from riapc.experiments import scenario

    sc = scenario.load("nominal").with_span(4.75, 5.05)
    ref = sc.reference
    k = ref.index(sc.t_start)
    traces = []
    for core in ("numpy", "native", "perturbed"):
        p = pl.Plant(sc.plant_model, sc.plant_settings, ref.q[k], ref.qd[k])
        p.t = sc.t_start
        c = make_controller(name, sc.controller_model, ref, sc.controller_settings.replace(core=core.replace("perturbed", "numpy")))
        assert isinstance(c, NativeController) == (core == "native")
        if core == "perturbed":
            c = numerics.PerturbedInputs(c, numerics.gamma(2 * ref.q.shape[1]))
        traces.append(simulate(c, p, ref, 4.75, 5.05))
    _assert_traces_agree(*traces)
