"""riapc.fmi.interfaces: one table per FMU drives the adapter, the build, the master and the parameter mapping."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from riapc.control import catalogue
from riapc.control.settings import ControllerSettings
from riapc.errors import FmuBuildError, FmuError, FmuScenarioError
from riapc.fmi import description, fmubuild, interfaces, parameters
from riapc.fmi.interfaces import CONTROLLER, PLANT, Var
from riapc.model import robots, trajectory
from riapc.model.plant import Disturbance, PlantSettings

ROOT = Path(__file__).resolve().parents[1]
H = 1e-3

#: The variable the tests add to a copy of the controller's table (the same text in the FMU script).
EXTRA = 'interfaces.Var("extra_gain", "parameter", "Real", "a gain only this test knows", "test.extra", unit="N.m", start=2.5)'
EXTRA_SCRIPT = f'''"""RIAPCController with one more parameter, inserted first: every value reference moves."""
from riapc.fmi import interfaces
from riapc_controller_slave import RIAPCController


class RIAPCControllerExtra(RIAPCController):
    INTERFACE = interfaces.CONTROLLER.with_variable({EXTRA}, 0).with_model_name("RIAPCControllerExtra")

    def __init__(self, **kwargs):
        # A function defined here holds a reference to this module's globals: pythonfmu 0.7.0's
        # findClass drops one reference to them per instantiate (docs/pythonfmu.md), and a script
        # without any function would have its module dict freed after a few instances.
        super().__init__(**kwargs)
'''


# --------------------------------------------------------------------------------------------- tables
def test_tables_are_complete_and_consistent():
    for table in (CONTROLLER, PLANT):
        names = [s[0] for s in table.scalars(6)]
        assert len(names) == len(set(names))
        for v in table:
            assert v.description and v.feeds
            starts = v.start_values(6)
            assert len(starts) == v.length(6)
            if v.unit is not None:
                assert v.unit in fmubuild.UNIT_DEFINITIONS, v.name
            if v.display_unit is not None:
                assert v.display_unit in fmubuild.UNIT_DEFINITIONS[v.unit][1], v.name
            if v.causality == "parameter":
                for name, x in zip(v.names(6), starts):
                    assert v.check(x, name) is None, (name, x)  # every default is accepted
    # every table parameter fed by ControllerSettings is a real field, with the field's default
    fields = {f.name for f in dataclasses.fields(ControllerSettings)}
    for v in CONTROLLER.select("parameter", "settings."):
        field = v.feeds.split(".", 1)[1]
        assert field in fields
        expected = getattr(ControllerSettings(), field)
        if v.items is not None:  # an enumeration: the default's item
            expected = v.item_value(expected)
        assert v.start_values(6) == (list(expected) if isinstance(expected, tuple) else [expected])
    assert set(interfaces.FMU_CONTROLLERS) < set(catalogue.names())
    assert [i.name for i in CONTROLLER["controller"].items] == list(interfaces.FMU_CONTROLLERS)
    # vectors expand with the number of joints, fixed-size ones do not
    assert CONTROLLER["tau_max"].names(9)[-1] == "tau_max[9]" and PLANT["ee_pos"].names(9) == ["ee_pos[1]", "ee_pos[2]", "ee_pos[3]"]
    assert len(CONTROLLER.scalars(7)) == len(CONTROLLER.scalars(6)) + sum(v.size == interfaces.JOINTS for v in CONTROLLER)


def test_table_rejects_mistakes():
    with pytest.raises(FmuError, match="causality"):
        Var("x", "local", "Real", "d", "f")
    with pytest.raises(FmuError, match="units"):
        Var("x", "input", "Integer", "d", "f", unit="rad")
    with pytest.raises(FmuError, match="twice"):
        CONTROLLER.with_variable(Var("q", "input", "Real", "d", "f"))
    assert Var("x", "parameter", "Real", "d", "f", low=0.0, low_open=True).check(0.0, "x") == "parameter x = 0.0 must be > 0"
    assert "is not an Integer" in CONTROLLER["controller"].check("pid", "controller")  # an enumeration: by value
    assert "expected one of lq (1)" in CONTROLLER["controller"].check(7, "controller")
    with pytest.raises(FmuError, match="enumeration"):
        Var("x", "parameter", "String", "d", "f", items=interfaces.CONTROLLER_ITEMS)


# ---------------------------------------------------------------------------------------- description
def test_description_is_parsed_in_one_place(controller_fmu, plant_fmu, tmp_path):
    md = description.read(controller_fmu)
    assert md.model_name == md.model_identifier == "RIAPCController" and md.default_experiment["stepSize"] == 0.001
    assert md.names("tau") == [f"tau[{i}]" for i in range(1, 7)] and md.names("alpha") == ["alpha"] and md.names("nope") == []
    assert [v.name for v in md.variables] == [s[0] for s in CONTROLLER.scalars(6)]  # value-reference order = table order
    assert md.by_name["tau_max[2]"].unit == "N.m" and md.by_name["q[1]"].causality == "input"
    assert parameters.fmu_variables(plant_fmu)["q_start[1]"]["causality"] == "parameter"
    with pytest.raises(FmuError, match="not a readable FMU"):
        description.read(tmp_path / "missing.fmu")
    with pytest.raises(FmuError, match="not a model description"):
        description.parse(b"<nope")
    with pytest.raises(FmuBuildError, match="differs from its interface table"):
        fmubuild.complete_from_interface(description.read_xml(plant_fmu), CONTROLLER)
    # the other modules of the FMI layer read the description through riapc.fmi.description only
    for path in (ROOT / "riapc" / "fmi").rglob("*.py"):
        if path.name != "description.py":
            src = path.read_text()
            assert "fromstring(" not in src or "modelDescription" not in src, path
            assert "read_model_description" not in src, path


# ------------------------------------------------------------------------------ one variable more
@pytest.fixture(scope="module")
def extra_fmu(tmp_path_factory) -> Path:
    """RIAPCControllerExtra.fmu: the real adapter with EXTRA inserted first in a copy of its table."""
    src = tmp_path_factory.mktemp("extra_src")
    shutil.copy(fmubuild.fmu_src_dir() / "riapc_controller_slave.py", src)
    script = src / "riapc_controller_extra.py"
    script.write_text(EXTRA_SCRIPT)
    table = CONTROLLER.with_variable(eval(EXTRA), 0).with_model_name("RIAPCControllerExtra")  # noqa: S307 - our own text
    return fmubuild.build(script, tmp_path_factory.mktemp("extra_fmu"), [src / "riapc_controller_slave.py"], interface=table)


def test_added_variable_is_in_the_built_description_and_readable(extra_fmu, controller_fmu, plant_fmu, reference_start):
    from fmpy.validation import validate_fmu

    from riapc.fmi.cosim import CoSimulation, FmuInstance

    assert validate_fmu(str(extra_fmu)) == []
    md = description.read(extra_fmu)
    sv = md.by_name["extra_gain"]
    assert (sv.value_reference, sv.causality, sv.variability, sv.type, sv.unit, sv.start) == (0, "parameter", "fixed", "Real", "N.m", "2.5")
    assert sv.description == "a gain only this test knows"
    assert md.by_name["q[1]"].value_reference == 1  # every other value reference moved by one
    inst = FmuInstance(extra_fmu, "extra")
    try:
        inst.initialize(0.0, {"extra_gain": 4.0})
        assert inst.get("extra_gain") == 4.0
    finally:
        inst.close()
    # the master wires by name: the shifted value references change nothing in the loop
    t0, params = reference_start
    runs = []
    for fmu in (controller_fmu, extra_fmu):
        with CoSimulation(fmu, plant_fmu, h=H) as cs:
            runs.append(cs.run(t0, t0 + 0.05, {"controller": "riapc"}, params, progress=False))
            if fmu == extra_fmu:
                assert cs.controller.get("extra_gain") == 2.5
    for field in ("q", "qd", "tau", "tau_applied", "alpha", "rho", "feasible"):
        np.testing.assert_array_equal(getattr(runs[0], field), getattr(runs[1], field), err_msg=field)


# ------------------------------------------------------------------------------------- parameters
def test_controller_parameters_from_the_table(controller_fmu):
    s = ControllerSettings().replace(epsilon=2.0, horizon=5)
    cp = parameters.controller_parameters(s, "iapc")
    fed = {v.name for v in CONTROLLER.select("parameter", "settings.")}
    assert set(cp) == fed | {"controller", "reference_source"}
    assert cp["controller"] == "iapc" and cp["reference_source"] == 0 and cp["epsilon"] == 2.0 and cp["horizon"] == 5
    assert cp["tau_max"] == [75.0, 36.0, 11.0, 8.0, 8.0, 8.0]
    with pytest.raises(FmuScenarioError, match="qp_mpc.*not in the controller FMU"):
        parameters.controller_parameters(s, "qp_mpc")
    with pytest.raises(FmuScenarioError, match="gamma: the controller FMU has no such parameter"):
        parameters.controller_parameters(ControllerSettings(gamma=3.0), "riapc", variables={"controller", "horizon"})
    with pytest.raises(KeyError, match="engine"):  # a caller's own refusal
        parameters.controller_parameters(ControllerSettings(input_weight=(1.0,) * 6), "riapc", refuse=lambda m: KeyError("engine " + m))
    assert parameters.controller_parameters(s, "riapc", variables=parameters.fmu_variables(controller_fmu)) == {**cp, "controller": "riapc"}
    # interpolation != "lm" runs on the numpy core, which core = "auto" (the FMU's) picks itself; an
    # explicit core the FMU cannot express (it has no core parameter)
    assert parameters.controller_parameters(s.replace(interpolation="lmt"), "riapc")["interpolation"] == "lmt"
    for core in ("numpy", "native"):
        with pytest.raises(FmuScenarioError, match="core: the controller FMU has no such parameter"):
            parameters.controller_parameters(s.replace(core=core), "riapc")
    from riapc.fmi.cosim import FmuInstance

    inst = FmuInstance(controller_fmu, "cp")
    try:
        inst.initialize(0.0, cp)  # every parameter is accepted by the FMU
        assert inst.get("horizon") == 5 and inst.get("controller") == "iapc"
    finally:
        inst.close()


def test_plant_parameters_from_the_table(plant_fmu):
    ref = trajectory.default_reference()
    z = np.zeros(6)
    jump = Disturbance(4.8, "sensor_offset", z + [0, 0.2, 0.2, 0, 0, 0], duration=0.5)
    ps = PlantSettings(tau_max=robots.PUMA560_TAU_MAX, friction=True, substeps=2, disturbances=(jump,))
    prm = {"payload_mass": 0.25, "mass_scale": 1.1, "length_scale": 1.02, "payload_offset": [0.0, 0.0, 0.05]}
    pp = parameters.plant_parameters(ps, ref.q[0], ref.qd[0], prm, variables=parameters.fmu_variables(plant_fmu))
    assert pp["q_start"] == ref.q[0].tolist() and pp["tau_max"] == [75.0, 36.0, 11.0, 8.0, 8.0, 8.0]
    assert pp["friction"] is True and pp["substeps"] == 2 and pp["payload_offset"] == [0.0, 0.0, 0.05]
    assert pp["dist_kind"] == "sensor_offset" and pp["dist1_time"] == 4.8 and pp["dist_duration"] == 0.5
    assert pp["dist1_size"] == [0.0, 0.2, 0.2, 0.0, 0.0, 0.0] and pp["dist2_size"] == [0.0] * 6 and "dist2_time" not in pp
    assert "payload_offset" not in parameters.plant_parameters(ps, ref.q[0], ref.qd[0], {**prm, "payload_offset": [0, 0, 0]})
    with pytest.raises(FmuScenarioError, match="two disturbance"):
        parameters.plant_parameters(dataclasses.replace(ps, disturbances=(jump,) * 3), ref.q[0], ref.qd[0], prm)
    kick = Disturbance(6.0, "velocity_kick", z + 0.1)
    with pytest.raises(FmuScenarioError, match="kind"):
        parameters.plant_parameters(dataclasses.replace(ps, disturbances=(jump, kick)), ref.q[0], ref.qd[0], prm)
    with pytest.raises(FmuScenarioError, match="payload_offset"):
        parameters.plant_parameters(ps, ref.q[0], ref.qd[0], prm, variables={"q_start[1]", "payload_mass"})
    from riapc.fmi.cosim import FmuInstance

    inst = FmuInstance(plant_fmu, "pp")
    try:
        inst.initialize(0.0, pp)
        np.testing.assert_array_equal(inst.get("q"), ref.q[0])
        assert inst.get("payload_mass") == 0.25 and inst.get("dist_kind") == "sensor_offset"
    finally:
        inst.close()
