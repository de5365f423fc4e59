"""The RIAPCController FMU: build + validation, the slave class directly, errors, instances, reset (via riapc.fmi.cosim)."""

from __future__ import annotations

import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from riapc.control import catalogue
from riapc.model import trajectory
from riapc.fmi.cosim import CosimParameterError, FmuInstance, StepDiscarded

H = 1e-3
N = 6


def _names(base: str) -> list[str]:
    return [f"{base}[{i}]" for i in range(1, N + 1)]


# ------------------------------------------------------------------------------------- build checks
# fmpy.validate and fmutool -check (no warning): tests/test_fmu_tools.py, for all four FMUs


def test_model_description_contents(controller_fmu):
    with zipfile.ZipFile(controller_fmu) as z:
        names = z.namelist()
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert "resources/riapc/control/controllers.py" in names and "resources/requirements.txt" in names
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    svs = {sv.get("name"): sv for sv in root.find("ModelVariables").findall("ScalarVariable")}
    for base, causality, unit in (("q", "input", "rad"), ("qd", "input", "rad/s"), ("qdd_ref", "input", "rad/s2"),
                                  ("tau", "output", "N.m"), ("tau_max", "parameter", "N.m")):
        for n in _names(base):
            assert svs[n].get("causality") == causality and svs[n].find("Real").get("unit") == unit, n
    assert svs["rho"].find("Real").get("unit") == "N.m" and svs["alpha"].get("causality") == "output"
    assert svs["feasible"].find("Boolean") is not None and svs["feasible"].get("causality") == "output"
    ctrl_enum = svs["controller"].find("Enumeration")  # item riapc, of the catalogue's FMU entries numbered from 1
    assert ctrl_enum.get("start") == str(1 + catalogue.fmu_names().index("riapc")) and svs["controller"].get("variability") == "fixed"
    items = root.find(f"TypeDefinitions/SimpleType[@name='{ctrl_enum.get('declaredType')}']/Enumeration")
    assert [(i.get("name"), i.get("value")) for i in items] == [(n, str(k + 1)) for k, n in enumerate(catalogue.fmu_names())]
    assert svs["horizon"].find("Integer") is not None and svs["reference_source"].find("Enumeration").get("start") == "0"
    # every input starts where the reference starts (issue 20): q, qd at its first sample
    for base, series in (("q", trajectory.default_reference().q[0]), ("qd", trajectory.default_reference().qd[0])):
        assert [float(svs[n].find("Real").get("start")) for n in _names(base)] == list(series), base
    outputs = root.find("ModelStructure/Outputs")
    assert len(outputs) == N + 3 and all(u.get("dependencies") == "" for u in outputs)  # computed in doStep
    de = root.find("DefaultExperiment")
    assert float(de.get("startTime")) == 0.0 and float(de.get("stepSize")) == 0.001
    assert float(de.get("stopTime")) == pytest.approx(trajectory.default_reference().duration)


# ------------------------------------------------------------------------------ the class directly
def _slave(name: str):
    from fmu_src.riapc_controller import RIAPCController

    s = RIAPCController(instance_name=name, resources=".")
    vr = {v.name: v.value_reference for v in s.vars.values()}
    return s, vr


def test_slave_class_directly_and_state_round_trip():
    ref = trajectory.default_reference()
    s, vr = _slave("direct")
    s.setup_experiment(4.5, None, None)
    s.set_real([vr["rho_start"]], [5.0])
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert not s.log_queue
    k0 = ref.index(4.5)
    # before the first step tau is the nominal torque at the start time
    np.testing.assert_array_equal(s.get_real([vr[n] for n in _names("tau")]), ref.tau[k0])
    qv, qdv, tv = ([vr[n] for n in _names(b)] for b in ("q", "qd", "tau"))
    out_vr = tv + [vr["alpha"], vr["rho"]]

    def run(slave, k_from, k_to):
        rows = []
        for k in range(k_from, k_to):
            slave.set_real(qv, list(ref.q[k] + 0.02))
            slave.set_real(qdv, list(ref.qd[k] + 0.05 * np.sin(k)))
            assert slave.do_step(k * H, H), [m.msg for m in slave.log_queue]
            rows.append(slave.get_real(out_vr) + slave.get_boolean([vr["feasible"]]))
        return rows

    run(s, k0, k0 + 30)
    blob = s._fmu_state_to_bytes(s._get_fmu_state())
    first = run(s, k0 + 30, k0 + 60)
    assert len({r[N + 1] for r in first}) > 1  # rho adapts
    s._set_fmu_state(s._fmu_state_from_bytes(blob))
    assert run(s, k0 + 30, k0 + 60) == first
    fresh, _ = _slave("fresh")
    fresh._set_fmu_state(fresh._fmu_state_from_bytes(blob))
    assert run(fresh, k0 + 30, k0 + 60) == first


@pytest.mark.parametrize(
    "setter, vr_name, value, needle",
    [
        ("set_integer", "controller", 0, "controller = 0: expected one of lq (1)"),
        ("set_integer", "horizon", 0, "horizon"),
        ("set_real", "tau_max[3]", 0.0, "tau_max[3]"),
        ("set_real", "epsilon", -1.0, "epsilon"),
        ("set_integer", "rho_sensitivity", 3, "rho_sensitivity = 3: expected one of per_second (1), discrete (2)"),
        ("set_integer", "reference_source", 7, "reference_source"),
    ],
)
def test_invalid_parameter_named_at_initialisation(setter, vr_name, value, needle):
    s, vr = _slave("bad")
    getattr(s, setter)([vr[vr_name]], [value])
    s.exit_initialization_mode()  # must not raise
    assert any(needle in m.msg and m.status == 3 for m in s.log_queue), [m.msg for m in s.log_queue]
    assert s.do_step(0.0, H) is False
    assert "not initialised" in s.log_queue[-1].msg


# ------------------------------------------------------------------------------- through fmpy/C API
@pytest.fixture()
def ctrl(controller_fmu, tmp_path):
    inst = FmuInstance(controller_fmu, "ctrl", tmp_path / "x")
    yield inst
    inst.close()


def _measure(t: float) -> tuple[np.ndarray, np.ndarray]:
    ref = trajectory.default_reference()
    k = ref.index(t)
    return ref.q[k].copy(), ref.qd[k].copy()


def test_bad_input_discards_names_variable_and_stays_usable(ctrl):
    ctrl.initialize(0.0)
    q, qd = _measure(0.0)
    ctrl.set("q", q)
    ctrl.set("qd", qd)
    ctrl.do_step(0.0, H)
    good = ctrl.get("tau")
    for name, index, value, text in (("qd", 2, np.nan, "nan"), ("q", 5, np.inf, "inf"), ("q", 1, 150.0, "150.0")):
        ctrl.set(f"{name}[{index}]", value)
        with pytest.raises(StepDiscarded) as err:
            ctrl.do_step(H, H)
        msg = str(err.value)
        assert err.value.status == 2 and "fmi2DoStep" in msg and "ctrl" in msg
        assert f"{name}[{index}]" in msg and text in msg, msg
        ctrl.set("q", q)
        ctrl.set("qd", qd)
    np.testing.assert_array_equal(ctrl.get("tau"), good)  # outputs untouched by the discarded steps
    ctrl.do_step(H, H)
    assert np.all(np.isfinite(ctrl.get("tau")))
    # a communication step that is not the control period is refused by name
    with pytest.raises(StepDiscarded, match="sample_time"):
        ctrl.do_step(2 * H, 2 * H)


def test_invalid_parameter_through_fmi(ctrl):
    with pytest.raises(CosimParameterError, match="horizon"):
        ctrl.initialize(0.0, {"horizon": 0})
    with pytest.raises(StepDiscarded, match="not initialised"):
        ctrl.do_step(0.0, H)
    ctrl.reset()
    with pytest.raises(CosimParameterError, match=r"unknown parameter\(s\) \['horizn'\]"):
        ctrl.initialize(0.0, {"horizn": 3})
    with pytest.raises(CosimParameterError, match="not parameters"):
        ctrl.initialize(0.0, {"q": np.zeros(N)})
    with pytest.raises(CosimParameterError, match="lookahead"):
        ctrl.initialize(0.0, {"lookahead": "yes"})
    ctrl.reset()
    ctrl.initialize(0.0, {"controller": "iapc", "tau_max": [70, 30, 10, 7, 7, 7], "lookahead": False})
    np.testing.assert_array_equal(ctrl.get("tau_max"), [70, 30, 10, 7, 7, 7])
    assert ctrl.get("controller") == "iapc" and ctrl.get("lookahead") is False


def test_external_reference_input(ctrl, controller_fmu, tmp_path):
    """reference_source = 1 with the built-in samples fed as inputs: close to the built-in reference
    (lookahead off; tau_N from RNEA instead of the stored one, equal up to round-off)."""
    ref = trajectory.default_reference()
    ctrl.initialize(1.0, {"reference_source": 1, "lookahead": False})
    builtin = FmuInstance(controller_fmu, "builtin", tmp_path / "y")
    try:
        builtin.initialize(1.0, {"lookahead": False})
        for k in range(ref.index(1.0), ref.index(1.0) + 20):
            for inst in (ctrl, builtin):
                inst.set("q", ref.q[k] + 0.01)
                inst.set("qd", ref.qd[k])
            ctrl.set("q_ref", ref.q[k])
            ctrl.set("qd_ref", ref.qd[k])
            ctrl.set("qdd_ref", ref.qdd[k])
            ctrl.do_step(k * H, H)
            builtin.do_step(k * H, H)
            np.testing.assert_allclose(ctrl.get("tau"), builtin.get("tau"), rtol=1e-9, atol=1e-9)
        ctrl.set("qdd_ref[4]", np.nan)
        with pytest.raises(StepDiscarded, match=r"qdd_ref\[4\]"):
            ctrl.do_step(2.0, H)
    finally:
        builtin.close()


def test_several_instances_and_reset(controller_fmu, tmp_path):
    a = FmuInstance(controller_fmu, "a", tmp_path / "a")
    b = FmuInstance(controller_fmu, "b", tmp_path / "b")
    try:
        a.initialize(0.0, {"controller": "lq"})
        b.initialize(0.0, {"controller": "riapc", "rho_start": 2.0})
        q, qd = _measure(0.0)
        outs = {}
        for inst in (a, b):
            inst.set("q", q + 0.05)
            inst.set("qd", qd + 0.1)
            inst.do_step(0.0, H)
            outs[inst.name] = (inst.get("tau"), inst.get("rho"))
        assert outs["a"][1] == 0.0 and outs["b"][1] == 2.0
        assert not np.array_equal(outs["a"][0], outs["b"][0])
        a.reset()
        a.initialize(0.0, {"controller": "riapc", "rho_start": 2.0})
        a.set("q", q + 0.05)
        a.set("qd", qd + 0.1)
        a.do_step(0.0, H)
        np.testing.assert_array_equal(a.get("tau"), outs["b"][0])  # same as b after the reset
    finally:
        a.close()
        b.close()


def test_interpolation_lmt_runs_the_numpy_lmt_loop(controller_fmu, tmp_path):
    """interpolation = "lmt": the FMU switches to the numpy core and closes the library loop of the
    numpy LMT controller (ControllerSettings(interpolation="lmt", core="numpy")) to 1e-9 rad."""
    from types import SimpleNamespace

    from riapc.control.factory import make_controller
    from riapc.control.settings import ControllerSettings
    from riapc.model import robots
    from riapc.model.plant import Plant, PlantSettings
    from riapc.sim.simulate import simulate

    ref = trajectory.default_reference()
    t0, t1 = 4.78, 4.84
    inst = FmuInstance(controller_fmu, "lmt", tmp_path / "lmt")

    class Fmu:  # the FMU as a library controller: step(t, q, qd) -> (tau, info)
        def step(self, t, q, qd):
            inst.set("q", q)
            inst.set("qd", qd)
            inst.do_step(t, H)
            info = SimpleNamespace(alpha=inst.get("alpha"), rho=inst.get("rho"), feasible=inst.get("feasible"), compute_s=0.0)
            return inst.get("tau"), info

    def loop(ctrl):
        k = ref.index(t0)
        q0 = ref.q[k] + 0.2  # far enough from the reference for the LP to act
        plant = Plant(robots.puma560(), PlantSettings(tau_max=robots.PUMA560_TAU_MAX), q0, ref.qd[k])
        plant.t = t0
        return simulate(ctrl, plant, ref, t0, t1).q

    try:
        inst.initialize(t0, {"controller": "riapc", "interpolation": "lmt"})
        fmu = loop(Fmu())
    finally:
        inst.close()
    s = ControllerSettings(interpolation="lmt", core="numpy")
    lib = loop(make_controller("riapc", robots.puma560(), ref, s))
    lm = loop(make_controller("riapc", robots.puma560(), ref, ControllerSettings(core="numpy")))
    assert fmu.shape == lib.shape and len(fmu) >= 50
    assert np.abs(fmu - lib).max() <= 1e-9
    assert np.abs(fmu - lm).max() > 1e-9  # LMT, not LM
