"""riapc.model.plant: integration accuracy, saturation, disturbances, state round trip, errors."""

from __future__ import annotations


import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

import numerics

from riapc.model import robots
from riapc.model.plant import Disturbance, Plant, PlantError, PlantSettings, PlantState

H = 1e-3
Q0 = np.array([0.0, np.pi / 4, -np.pi / 2, 0.0, np.pi / 4, 0.0])


@pytest.fixture(scope="module")
def model() -> pin.Model:
    return robots.puma560()


def _gravity(model: pin.Model, q: np.ndarray) -> np.ndarray:
    return pin.computeGeneralizedGravity(model, model.createData(), q).copy()


def _hold_bound(model: pin.Model, q: np.ndarray, t: float) -> float:
    """How far rounding can move an arm held by its own gravity torque, from rest, in t seconds.

    tau - g(q) is the rounding of two RNEA passes (gamma(36) sum|g| each), an acceleration error of at
    most ||M^-1||_2 times that, integrated twice from rest (0.5 a t^2).
    """
    d = model.createData()
    M = pin.crba(model, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    a = np.linalg.norm(np.linalg.inv(M), 2) * 2 * numerics.gamma(36) * np.abs(_gravity(model, q)).sum()
    return 0.5 * a * t**2


def _plant(model, **kw) -> Plant:
    settings = PlantSettings(tau_max=kw.pop("tau_max", robots.PUMA560_TAU_MAX), **kw)
    return Plant(model, settings, Q0, np.zeros(6))


def test_rk4_matches_solve_ivp_free_fall(model):
    """Free fall (tau = 0) for 0.2 s: RK4 at 1 ms agrees with DOP853 (rtol 1e-11) to 1e-8 rad."""
    p = _plant(model)
    data = model.createData()
    for _ in range(200):
        p.step(np.zeros(6), H)

    def f(_t, x):
        return np.concatenate([x[6:], pin.aba(model, data, x[:6], x[6:], np.zeros(6))])

    sol = solve_ivp(f, (0.0, 0.2), np.concatenate([Q0, np.zeros(6)]), method="DOP853", rtol=1e-11, atol=1e-12)
    assert p.t == pytest.approx(0.2)
    # RK4's global error is O(h^4): Richardson's estimate from a run at h/2 is (y_h - y_h/2) * 16/15; the bound is
    # twice that plus DOP853's own tolerance (rtol |y| + atol per unit time, over 0.2 s, 100x for error growth)
    half = _plant(model)
    for _ in range(400):
        half.step(np.zeros(6), H / 2)
    for got, fine, ref in ((p.state.q, half.state.q, sol.y[:6, -1]), (p.state.v, half.state.v, sol.y[6:, -1])):
        bound = 2 * 16 / 15 * np.abs(got - fine) + 100 * (1e-11 * np.abs(ref) + 1e-12)
        assert np.all(np.abs(got - ref) <= bound), (np.abs(got - ref), bound)
    assert np.max(np.abs(p.state.q - Q0)) > 1e-2  # it really fell


def test_energy_conserved_without_friction_and_gravity(model):
    m0 = model.copy()
    m0.gravity = pin.Motion.Zero()
    p = Plant(m0, PlantSettings(tau_max=robots.PUMA560_TAU_MAX), Q0, np.array([1.0, -0.5, 0.8, 2.0, -1.0, 3.0]))
    d = m0.createData()
    e0 = pin.computeKineticEnergy(m0, d, p.state.q, p.state.v)
    half = Plant(m0, PlantSettings(tau_max=robots.PUMA560_TAU_MAX), Q0, p.state.v.copy())
    for _ in range(1000):
        p.step(np.zeros(6), H)
    for _ in range(2000):
        half.step(np.zeros(6), H / 2)
    e1 = pin.computeKineticEnergy(m0, d, p.state.q, p.state.v)
    e2 = pin.computeKineticEnergy(m0, d, half.state.q, half.state.v)
    # RK4's O(h^4) error, by Richardson: e(h) - e0 ~ 16/15 (e(h) - e(h/2)), e(h/2) - e0 ~ 1/15 of it (x2 margin;
    # the second fails for a lower-order method); plus rounding: 2000 state updates, each gamma(6) relative, twice in e
    rounding = 2 * 2000 * numerics.gamma(6) * e0
    assert abs(e1 - e0) <= 2 * 16 / 15 * abs(e1 - e2) + rounding, (e1 - e0, e1 - e2)
    assert abs(e2 - e0) <= 2 * 1 / 15 * abs(e1 - e2) + rounding, (e2 - e0, e1 - e2)


def test_gravity_torque_holds_still_with_friction(model):
    p = _plant(model, friction=True)
    g = _gravity(model, Q0)
    for _ in range(2000):
        p.step(g, H)
    np.testing.assert_allclose(p.state.q, Q0, rtol=0, atol=_hold_bound(model, Q0, 2000 * H))  # exact at rest: rounding only


def test_friction_decelerates(model):
    m0 = model.copy()
    m0.gravity = pin.Motion.Zero()
    v0 = np.full(6, 0.5)
    free = Plant(m0, PlantSettings(tau_max=robots.PUMA560_TAU_MAX), Q0, v0)
    fric = Plant(m0, PlantSettings(tau_max=robots.PUMA560_TAU_MAX, friction=True), Q0, v0)
    for _ in range(100):
        free.step(np.zeros(6), H)
        fric.step(np.zeros(6), H)
    d = m0.createData()
    assert pin.computeKineticEnergy(m0, d, fric.state.q, fric.state.v) < pin.computeKineticEnergy(
        m0, d, free.state.q, free.state.v
    )


def test_saturation_clips_and_flags(model):
    p = _plant(model)
    tau = np.array([100.0, -50.0, 5.0, 0.0, 0.0, 0.0])
    p.step(tau, H)
    assert p.saturated
    np.testing.assert_array_equal(p.tau_applied, [75.0, -36.0, 5.0, 0.0, 0.0, 0.0])
    p.step(np.zeros(6), H)
    assert not p.saturated
    # the clipped run equals a run with the clipped torque
    a, b = _plant(model), _plant(model)
    a.step(tau, H)
    b.step(np.clip(tau, -robots.PUMA560_TAU_MAX, robots.PUMA560_TAU_MAX), H)
    np.testing.assert_array_equal(a.state.q, b.state.q)


def _run(p: Plant, g: np.ndarray, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for _ in range(n):
        p.step(g, H)
        out.append((p.state.q.copy(), p.measure()[0]))
    return out


def test_position_jump_fires_once_at_its_step(model):
    size = np.array([0.1, 0, 0, 0, 0, 0.0])
    p = _plant(model, disturbances=(Disturbance(time=0.005, kind="position_jump", size=size),))
    g = _gravity(model, Q0)
    qs = []
    for k in range(10):
        qs.append(p.state.q.copy())
        p.step(g, H)
    qs.append(p.state.q.copy())
    # steps 0..4 hold, the step starting at t = 0.005 (k = 5) applies the jump at its start
    assert abs(qs[5][0] - Q0[0]) <= _hold_bound(model, Q0, 5 * H)  # held at rest: rounding only
    assert abs(qs[6][0] - Q0[0] - 0.1) < 1e-3
    assert bool(p.state.fired[0])
    assert abs(qs[10][0] - qs[6][0]) < 1e-3  # only once


def test_velocity_kick(model):
    p = _plant(model, disturbances=(Disturbance(time=0.003, kind="velocity_kick", size=np.full(6, 0.2)),))
    g = _gravity(model, Q0)
    vs = []
    for _ in range(5):
        p.step(g, H)
        vs.append(p.state.v.copy())
    assert np.max(np.abs(vs[2])) <= 2 * _hold_bound(model, Q0, 3 * H) / (3 * H)  # held at rest: a t, rounding only
    assert np.all(np.abs(vs[3] - 0.2) < 0.05)


def test_sensor_offset_window(model):
    off = np.array([0, 0.01, 0, 0, 0, 0.0])
    p = _plant(model, disturbances=(Disturbance(time=0.002, kind="sensor_offset", size=off, duration=0.003),))
    g = _gravity(model, Q0)
    diff = []
    for _ in range(7):
        q_meas, _ = p.measure()
        diff.append(q_meas[1] - p.state.q[1])
        p.step(g, H)
    # measured at t = 0, 1, 2, 3, 4, 5, 6 ms: offset for t in [2, 5) ms
    # (q + off) - q: two roundings of numbers below |q| + |off|
    np.testing.assert_allclose(diff, [0, 0, 0.01, 0.01, 0.01, 0, 0], rtol=0, atol=numerics.EPS * (abs(Q0[1]) + 0.01))
    np.testing.assert_allclose(p.state.q, Q0, rtol=0, atol=_hold_bound(model, Q0, 7 * H))  # the true arm does not move


def test_torque_pulse_window(model):
    pulse = np.array([0, 0, 2.0, 0, 0, 0])
    p = _plant(model, disturbances=(Disturbance(time=0.001, kind="torque_pulse", size=pulse, duration=0.002),))
    g = _gravity(model, Q0)
    applied = []
    for _ in range(5):
        p.step(g, H)
        applied.append(p.tau_applied[2] - g[2])
    np.testing.assert_allclose(applied, [0, 2.0, 2.0, 0, 0], atol=1e-12)
    assert abs(p.state.q[2] - Q0[2]) > 1e-7


def test_get_set_state_bit_for_bit(model):
    dist = (
        Disturbance(time=0.02, kind="position_jump", size=np.full(6, 0.01)),
        Disturbance(time=0.03, kind="torque_pulse", size=np.full(6, 1.0), duration=0.01),
    )
    p = _plant(model, friction=True, disturbances=dist)
    rng = np.random.default_rng(0)
    taus = rng.normal(0.0, 5.0, (80, 6)) + _gravity(model, Q0)
    for tau in taus[:10]:
        p.step(tau, H)
    saved = p.get_state()
    ref = p.run(taus[10:], H)
    p.set_state(saved)
    again = p.run(taus[10:], H)
    np.testing.assert_array_equal(ref, again)
    # through the JSON-friendly dict, into a fresh plant
    fresh = _plant(model, friction=True, disturbances=dist)
    fresh.set_state(PlantState.from_dict(saved.to_dict()))
    np.testing.assert_array_equal(fresh.run(taus[10:], H), ref)
    # get_state is a copy
    s = p.get_state()
    s.q[:] = 99.0
    assert not np.any(p.state.q == 99.0)
    p.reset()
    assert p.t == 0.0 and np.array_equal(p.state.q, Q0) and not p.state.fired.any()


def test_aba_consistent_with_rnea(model):
    p = _plant(model)
    rng = np.random.default_rng(1)
    d = model.createData()
    for _ in range(5):
        q, v, tau = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
        a = p._accel(q, v, tau)
        M = pin.crba(model, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        b = pin.rnea(model, d, q, v, np.zeros(6)).copy()
        # both backward stable: rnea(a) - tau is the rounding of M a + b and tau (gamma(36) each pass)
        bound = 2 * numerics.gamma(36) * (np.linalg.norm(M, 2) * np.linalg.norm(a) + np.linalg.norm(b) + np.linalg.norm(tau))
        assert np.linalg.norm(pin.rnea(model, d, q, v, a) - tau) <= bound


def test_ee_pos_matches_forward_kinematics(model):
    p = _plant(model)
    d = model.createData()
    pin.framesForwardKinematics(model, d, Q0)
    np.testing.assert_allclose(p.ee_pos, d.oMf[model.getFrameId("ee")].translation)
    assert p.ee_pos.shape == (3,)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"time": 0.0, "kind": "teleport", "size": np.zeros(6)}, "kind"),
        ({"time": float("nan"), "kind": "position_jump", "size": np.zeros(6)}, "time"),
        ({"time": 0.0, "kind": "sensor_offset", "size": np.zeros(6), "duration": -1.0}, "duration"),
        ({"time": 0.0, "kind": "position_jump", "size": [0.0, float("nan")]}, "size"),
    ],
)
def test_disturbance_validation(kwargs, field):
    with pytest.raises(PlantError, match=field):
        Disturbance(**kwargs)


def test_settings_and_plant_errors(model):
    with pytest.raises(PlantError, match="tau_max"):
        PlantSettings(tau_max=np.array([1.0, 0.0]))
    with pytest.raises(PlantError, match="substeps"):
        PlantSettings(tau_max=np.ones(6), substeps=0)
    with pytest.raises(PlantError, match="tau_max"):
        Plant(model, PlantSettings(tau_max=np.ones(3)), Q0, np.zeros(6))
    with pytest.raises(PlantError, match="q0"):
        Plant(model, PlantSettings(tau_max=np.ones(6)), np.zeros(5), np.zeros(6))
    with pytest.raises(PlantError, match="v0"):
        Plant(model, PlantSettings(tau_max=np.ones(6)), Q0, np.full(6, np.nan))
    with pytest.raises(PlantError, match="size"):
        Plant(model, PlantSettings(tau_max=np.ones(6), disturbances=(Disturbance(0.0, "position_jump", np.ones(2)),)), Q0, np.zeros(6))
    p = _plant(model)
    with pytest.raises(PlantError, match="tau"):
        p.step(np.array([np.nan, 0, 0, 0, 0, 0]), H)
    with pytest.raises(PlantError, match="tau"):
        p.step(np.zeros(4), H)
    with pytest.raises(PlantError, match="h"):
        p.step(np.zeros(6), 0.0)
    assert p.t == 0.0  # failed steps change nothing
    with pytest.raises(PlantError, match="state"):
        p.set_state("not a state")


def test_non_finite_step_is_refused_and_state_kept(model):
    """A step whose integration overflows raises PlantStepError and leaves the state exactly as it was."""
    from riapc.errors import PlantStepError

    plant = Plant(model, PlantSettings(tau_max=robots.PUMA560_TAU_MAX), np.zeros(6), np.full(6, 1e150))
    before = plant.get_state()
    with pytest.raises(PlantStepError, match="non-finite"):
        plant.step(np.zeros(6), 0.001)
    after = plant.get_state()
    for name in ("q", "v", "tau_applied", "fired"):
        assert np.array_equal(getattr(after, name), getattr(before, name)), name
    assert after.t == before.t and after.saturated == before.saturated
    # and the plant is still usable from a sane state
    plant.set_state(PlantState(0.0, np.zeros(6), np.zeros(6), before.fired, np.zeros(6), False))
    plant.step(np.zeros(6), 0.001)
    assert np.isfinite(plant.state.q).all() and plant.t == pytest.approx(0.001)


@pytest.mark.parametrize("h", [0.0, -1e-3, float("nan"), 1e6])
def test_step_size_bounds(model, h):
    from riapc.model.plant import MAX_STEP

    plant = Plant(model, PlantSettings(tau_max=robots.PUMA560_TAU_MAX), np.zeros(6), np.zeros(6))
    with pytest.raises(PlantError, match=f"h: step must be finite, > 0 and <= {MAX_STEP:g} s"):
        plant.step(np.zeros(6), h)


@pytest.mark.parametrize("substeps", [0, 10_001, 10**7, True, 2.5])
def test_substeps_bounded(substeps):
    with pytest.raises(PlantError, match=r"substeps: expected an integer in \[1, 10000\]"):
        PlantSettings(tau_max=robots.PUMA560_TAU_MAX, substeps=substeps)


@pytest.mark.parametrize("kwargs, field", [
    ({"payload_mass": 1e300}, "payload_mass"), ({"payload_mass": -1.0}, "payload_mass"),
    ({"length_scale": 1e300}, "length_scale"), ({"mass_scale": 0.0}, "mass_scale"),
    ({"inertia_scale": 1e-9}, "inertia_scale"), ({"payload_offset": (0.0, 0.0, 1e6)}, "payload_offset"),
])
def test_impossible_perturbations_are_refused_by_name(model, kwargs, field):
    with pytest.raises(robots.RobotError, match=f"^{field}: "):
        robots.perturbed(model, **kwargs)
