"""riapc.model.native_plant: the compiled plant (riapc._native.Plant, native/fmu/src/plant.cpp) equals the
numpy reference riapc.model.plant.Plant to the bit, state for state, error for error.

Bit equality is the claim, not a tolerance: both run the same operations in the same order on the same
libpinocchio_default.so (ABA, forward kinematics), the C++ compiled with -ffp-contract=off (no fused
multiply-add), so every rounding is the same.
"""

from __future__ import annotations

import numpy as np
import pytest

from riapc.control import native
from riapc.model import robots
from riapc.model.native_plant import NativePlant
from riapc.model.plant import Disturbance, Plant, PlantError, PlantSettings, PlantStepError

try:
    import hypothesis
    from hypothesis import given, settings, strategies as st
except ImportError:  # pragma: no cover - hypothesis is a test requirement
    hypothesis = None

pytestmark = pytest.mark.skipif(not native.available(), reason="riapc._native is not built")
KINDS = ("position_jump", "sensor_offset", "torque_pulse", "velocity_kick")


def _same(a, b, where: str) -> None:
    """Every output and the whole state of two plants, bit for bit."""
    qa, qda = a.measure()
    qb, qdb = b.measure()
    for name, x, y in (("q", a.q, b.q), ("v", a.v, b.v), ("tau_applied", a.tau_applied, b.tau_applied),
                       ("measured q", qa, qb), ("measured qd", qda, qdb), ("ee_pos", a.ee_pos, b.ee_pos),
                       ("fired", a.state.fired, b.state.fired)):  # fmt: skip
        assert np.array_equal(x, y), f"{where}: {name} differs by {np.asarray(x, float) - np.asarray(y, float)}"
    assert a.saturated == b.saturated and a.t == b.t, where


def _pair(model, plant_settings, q0, v0):
    return Plant(model, plant_settings, q0, v0), NativePlant(model, plant_settings, q0, v0)


if hypothesis is not None:

    @st.composite
    def _cases(draw):
        n = 6
        vec = lambda lo, hi: np.array(draw(st.lists(st.floats(lo, hi), min_size=n, max_size=n)))  # noqa: E731
        perturb = dict(mass_scale=draw(st.floats(0.5, 2.0)), length_scale=draw(st.floats(0.8, 1.25)),
                       payload_mass=draw(st.sampled_from([0.0, draw(st.floats(0.0, 3.0))])),
                       payload_offset=vec(-0.1, 0.1)[:3])  # fmt: skip
        friction = draw(st.sampled_from(["none", "puma", "random"]))
        if friction == "random":
            friction = robots.Friction(vec(0.0, 0.5), vec(0.0, 2.0), -vec(0.0, 2.0))
        else:
            friction = friction == "puma"
        h = draw(st.sampled_from([1e-3, draw(st.floats(1e-4, 5e-3))]))
        steps = draw(st.integers(5, 40))
        events = tuple(Disturbance(draw(st.floats(-h, steps * h)), draw(st.sampled_from(KINDS)),
                                   vec(-0.05, 0.05) * draw(st.sampled_from([1.0, 100.0])), draw(st.floats(0.0, 10 * h)))
                       for _ in range(draw(st.integers(0, 3))))  # fmt: skip
        plant_settings = PlantSettings(tau_max=robots.PUMA560_TAU_MAX * draw(st.floats(0.3, 2.0)), friction=friction,
                                       substeps=draw(st.integers(1, 3)), disturbances=events,
                                       coulomb_band=draw(st.sampled_from([0.0, 1e-2, draw(st.floats(0.0, 0.1))])))  # fmt: skip
        q0, v0 = vec(-np.pi, np.pi), vec(-2.0, 2.0)
        amp = draw(st.floats(0.0, 2.0))  # up to twice the limits: saturation on some joints, some steps
        taus = [amp * robots.PUMA560_TAU_MAX * np.sin(np.arange(n) + draw(st.floats(-3.0, 3.0))) for _ in range(steps)]
        return perturb, plant_settings, q0, v0, h, taus

    @settings(max_examples=60, deadline=None)
    @given(_cases())
    def test_native_plant_equals_the_numpy_plant_to_the_bit(case) -> None:
        """Random perturbed models (mass, length, payload), friction (none, the PUMA's, random tables; any
        Coulomb band), sub-steps, disturbances of every kind, start states, steps and torques past the
        limits: every output and the state after every step are the numpy plant's, bit for bit; a state
        taken half way and restored into a fresh compiled plant continues the same."""
        perturb, plant_settings, q0, v0, h, taus = case
        model = robots.perturbed(robots.shared("puma560"), **perturb)
        a, b = _pair(model, plant_settings, q0, v0)
        _same(a, b, "start")
        half = None
        for k, tau in enumerate(taus):
            a.t = b.t = k * h  # as the slave does: the plant's time is the FMU time
            try:
                a.step(tau, h)
            except PlantStepError as exc:
                with pytest.raises(PlantStepError) as got:
                    b.step(tau, h)
                assert str(got.value) == str(exc)
            else:
                b.step(tau, h)
            _same(a, b, f"step {k}")
            if k == len(taus) // 2:
                half = (k, b.get_state())
        k0, state = half
        c = NativePlant(model, plant_settings, q0, v0)
        c.state = state
        a.set_state(state)
        for k in range(k0 + 1, len(taus)):
            a.t = c.t = k * h
            try:
                a.step(taus[k], h)
            except PlantStepError:
                with pytest.raises(PlantStepError):
                    c.step(taus[k], h)
            else:
                c.step(taus[k], h)
            _same(a, c, f"restored, step {k}")


def test_another_arm_and_the_run_helper() -> None:
    """A 9-joint Panda (another joint tree) under gravity plus a sine: the same trajectory to the bit."""
    model = robots.load("panda")
    n = model.nv
    q0 = 0.5 * np.clip(np.zeros(n), model.lowerPositionLimit, model.upperPositionLimit)
    a, b = _pair(model, PlantSettings(tau_max=np.full(n, 50.0), friction=False, substeps=2), q0, np.zeros(n))
    taus = [20.0 * np.sin(np.arange(n) + 0.1 * k) for k in range(100)]
    assert np.array_equal(a.run(taus, 1e-3), b.run(taus, 1e-3))
    assert np.array_equal(a.ee_pos, b.ee_pos)


def test_refusals_are_the_numpy_plants_and_change_nothing() -> None:
    """A bad torque, shape or step is refused with the numpy plant's error and message; a step whose
    integration overflows raises PlantStepError with the same message; each keeps the state."""
    model = robots.shared("puma560")
    ps = PlantSettings(tau_max=robots.PUMA560_TAU_MAX, friction=True)
    q0 = np.array([0.0, 0.8, -0.8, 0.0, 0.5, 0.0])
    fast = _pair(model, ps, q0, np.full(6, 1e150))  # its first step overflows
    for a, b in (_pair(model, ps, q0, np.zeros(6)), fast):
        if a is not fast[0]:
            for k in range(5):
                a.step(np.full(6, 3.0), 1e-3)
                b.step(np.full(6, 3.0), 1e-3)
        before = b.get_state()
        bad = [(np.zeros(6), 1e-3)] if a is fast[0] else [
            (np.array([1.0, np.nan, 0, 0, 0, 0]), 1e-3), (np.zeros(5), 1e-3), (np.zeros(6), 0.0), (np.zeros(6), np.inf),
            (np.zeros(6), 11.0), ("x", 1e-3)]  # fmt: skip
        for tau, h in bad:
            with pytest.raises(PlantError) as want:
                a.step(tau, h)
            with pytest.raises(type(want.value)) as got:
                b.step(tau, h)
            assert str(got.value) == str(want.value), (tau, h)
            _same(a, b, f"after refusing {tau!r}, {h}")
            now = b.get_state()
            assert all(np.array_equal(getattr(now, f), getattr(before, f)) for f in ("q", "v", "fired", "tau_applied"))
            assert now.t == before.t and now.saturated == before.saturated
        assert isinstance(want.value, PlantStepError) == (a is fast[0])


def test_construction_errors_and_ee() -> None:
    """The constructor refuses what Plant refuses, with its message; a model without "ee" has no ee_pos."""
    model = robots.shared("puma560")
    for args in ((PlantSettings(tau_max=np.ones(5)), np.zeros(6), np.zeros(6)),
                 (PlantSettings(tau_max=np.ones(6)), np.full(6, np.nan), np.zeros(6)),
                 (PlantSettings(tau_max=np.ones(6), disturbances=(Disturbance(0.0, "position_jump", np.ones(3)),)),
                  np.zeros(6), np.zeros(6))):  # fmt: skip
        with pytest.raises(PlantError) as want:
            Plant(model, *args)
        with pytest.raises(PlantError) as got:
            NativePlant(model, *args)
        assert str(got.value) == str(want.value)
    bare = model.copy()
    i = bare.getFrameId("ee")
    frame = bare.frames[i]
    frame.name = "tool"  # no frame "ee" any more
    bare.frames[i] = frame
    assert not bare.existFrame("ee")
    p = NativePlant(bare, PlantSettings(tau_max=np.ones(6)), np.zeros(6), np.zeros(6))
    with pytest.raises(PlantError, match="no 'ee' frame"):
        p.ee_pos
    empty = np.zeros(0)
    outs = [np.zeros(6) for _ in range(5)]
    assert p.publish(*outs, empty) is False
    with pytest.raises(ValueError, match="ee_pos"):
        p.publish(*outs, np.zeros(3))


def test_publish_writes_every_output() -> None:
    """publish() writes measure(), q, v, tau_applied and ee_pos into the given arrays and returns saturated."""
    model = robots.shared("puma560")
    ev = (Disturbance(0.0, "sensor_offset", np.full(6, 0.01), 1.0),)
    p = NativePlant(model, PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=ev), np.full(6, 0.3), np.zeros(6))
    p.step(2.0 * robots.PUMA560_TAU_MAX, 1e-3)
    outs = [np.full(6, np.nan) for _ in range(5)] + [np.full(3, np.nan)]
    assert p.publish(*outs) is True
    q, qd = p.measure()
    for got, want in zip(outs, (q, qd, p.q, p.v, p.tau_applied, p.ee_pos)):
        assert np.array_equal(got, want)
    assert not np.array_equal(q, p.q)  # the offset is active
