"""The PUMA560Plant FMU: build + validation, direct use of the slave class, co-simulation via fmpy."""

from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

from riapc.model import robots

H = 1e-3


# ------------------------------------------------------------------------------------------- helpers
class Host:
    """One fmpy FMU2Slave instance with a logger that records the FMU's messages."""

    def __init__(self, fmu_dir: Path, fmu_file: Path, name: str) -> None:
        from ctypes import CDLL, util

        self.md = read_model_description(str(fmu_file))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def logger(_env, _inst, status, _cat, message):
            self.messages.append((status, message.decode("utf-8", "replace")))

        libc = CDLL(util.find_library("c"))
        cb = fmi2CallbackFunctions()
        # no fmpy.logging.addLoggerProxy: its one process-wide logger would point to this closure
        # after the Host is gone, and the next FMU using the proxy would crash when it logs
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(libc.calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(libc.free)
        self._cb = cb
        self.fmu = FMU2Slave(
            guid=self.md.guid, unzipDirectory=str(fmu_dir), modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name
        )
        self.fmu.instantiate(callbacks=cb, loggingOn=True)

    def vrs(self, base: str, n: int = 6) -> list[int]:
        return [self.vr[f"{base}[{i + 1}]"] for i in range(n)]

    def init(self, **params: float) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for name, value in params.items():
            if isinstance(value, bool):
                self.fmu.setBoolean([self.vr[name]], [value])
            else:
                self.fmu.setReal([self.vr[name]], [float(value)])
        self.fmu.exitInitializationMode()

    def q(self) -> np.ndarray:
        return np.array(self.fmu.getReal(self.vrs("q")))

    def set_tau(self, tau: np.ndarray) -> None:
        self.fmu.setReal(self.vrs("tau"), list(map(float, tau)))

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def _gravity(q: np.ndarray) -> np.ndarray:
    model = robots.puma560()
    return pin.computeGeneralizedGravity(model, model.createData(), q).copy()


# ------------------------------------------------------------------------------------- build checks
# fmpy.validate and fmutool -check (no warning): tests/test_fmu_tools.py, for all four FMUs


def test_model_description_contents(plant_fmu):
    with zipfile.ZipFile(plant_fmu) as z:
        names = z.namelist()
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert "resources/requirements.txt" in names and "resources/riapc/model/plant.py" in names
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    assert {"rad", "rad/s", "N.m", "kg", "m", "s"} <= units
    svs = root.find("ModelVariables").findall("ScalarVariable")
    by_name = {sv.get("name"): (i + 1, sv) for i, sv in enumerate(svs)}
    assert all(sv.get("description") for sv in svs)
    assert by_name["q[1]"][1].find("Real").get("unit") == "rad"
    assert by_name["tau[6]"][1].find("Real").get("unit") == "N.m"
    assert by_name["ee_pos[3]"][1].find("Real").get("unit") == "m"
    assert by_name["friction"][1].get("variability") == "fixed"
    outputs = [i for i, sv in by_name.values() if sv.get("causality") == "output"]
    ms = root.find("ModelStructure")
    assert [int(u.get("index")) for u in ms.find("Outputs")] == sorted(outputs)
    assert [int(u.get("index")) for u in ms.find("InitialUnknowns")] == sorted(outputs)
    assert len(outputs) == 6 + 6 + 6 + 1 + 3 + 6 + 6  # q, qd, tau_applied, saturated, ee_pos, q_true, qd_true
    de = root.find("DefaultExperiment")
    assert float(de.get("startTime")) == 0.0 and float(de.get("stepSize")) == 0.001


# ------------------------------------------------------------------------------ the class directly
def test_slave_class_directly(plant_fmu):
    from fmu_src.puma560_plant import PUMA560Plant

    s = PUMA560Plant(instance_name="direct", resources=str(plant_fmu.parent))
    vr = {v.name: v.value_reference for v in s.vars.values()}
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    q0 = np.array(s.get_real([vr[f"q[{i}]"] for i in range(1, 7)]))
    s.set_real([vr[f"tau[{i}]"] for i in range(1, 7)], list(_gravity(q0)))
    for k in range(50):
        assert s.do_step(k * H, H)
    np.testing.assert_allclose(s.get_real([vr[f"q[{i}]"] for i in range(1, 7)]), q0, atol=1e-9)
    # a bad parameter is reported by name at initialisation and makes do_step discard
    bad = PUMA560Plant(instance_name="bad", resources=".")
    bad.set_real([vr["tau_max[2]"]], [-1.0])
    bad.exit_initialization_mode()
    assert any("tau_max[2]" in m.msg and m.status == 3 for m in bad.log_queue)
    assert bad.do_step(0.0, H) is False
    neg = PUMA560Plant(instance_name="neg", resources=".")
    neg.set_real([vr["payload_mass"]], [-2.0])
    neg.exit_initialization_mode()
    assert any("payload_mass" in m.msg for m in neg.log_queue)


# ------------------------------------------------------------------------------- through fmpy/C API
def test_gravity_torque_holds_still(plant_fmu, plant_fmu_dir):
    h = Host(plant_fmu_dir, plant_fmu, "hold")
    try:
        h.init()
        q0 = h.q()
        h.set_tau(_gravity(q0))
        for k in range(500):
            h.fmu.doStep(k * H, H)
        np.testing.assert_allclose(h.q(), q0, atol=1e-9)
        assert h.fmu.getBoolean([h.vr["saturated"]]) == [False]
        ee = np.array(h.fmu.getReal(h.vrs("ee_pos", 3)))
        assert ee.shape == (3,) and np.all(np.isfinite(ee)) and np.linalg.norm(ee) > 0.1
    finally:
        h.close()


def _drive(h: Host, k0: int, n: int, taus: np.ndarray) -> np.ndarray:
    out = []
    for k in range(k0, k0 + n):
        h.set_tau(taus[k])
        h.fmu.doStep(k * H, H)
        out.append(h.fmu.getReal(h.vrs("q") + h.vrs("qd") + h.vrs("tau_applied")))
    return np.array(out)


def test_state_save_restore_bit_for_bit(plant_fmu, plant_fmu_dir):
    rng = np.random.default_rng(3)
    h = Host(plant_fmu_dir, plant_fmu, "state")
    fresh = Host(plant_fmu_dir, plant_fmu, "fresh")
    try:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.fmu.setBoolean([h.vr["friction"]], [True])
        h.fmu.setReal([h.vr["payload_mass"], h.vr["dist1_time"], h.vr["dist1_size[2]"]], [1.5, 0.15, 0.02])
        h.fmu.exitInitializationMode()
        g = _gravity(h.q())
        taus = g + rng.normal(0.0, 3.0, (300, 6))
        _drive(h, 0, 100, taus)
        state = h.fmu.getFMUstate()
        blob = h.fmu.serializeFMUstate(state)
        first = _drive(h, 100, 100, taus)
        h.fmu.setFMUstate(state)
        second = _drive(h, 100, 100, taus)
        np.testing.assert_array_equal(first, second)
        h.fmu.freeFMUstate(state)
        # into a fresh instance (parameters travel with the state)
        restored = fresh.fmu.deSerializeFMUstate(blob)
        fresh.fmu.setFMUstate(restored)
        third = _drive(fresh, 100, 100, taus)
        np.testing.assert_array_equal(first, third)
        assert abs(first[-1, 1] - first[0, 1]) > 1e-4  # it moved (jump at 0.15 s included)
    finally:
        h.close()
        fresh.close()


def test_nan_input_discards_and_names_variable(plant_fmu, plant_fmu_dir):
    h = Host(plant_fmu_dir, plant_fmu, "nan")
    try:
        h.init()
        q0 = h.q()
        tau = _gravity(q0)
        tau[3] = np.nan
        h.set_tau(tau)
        with pytest.raises(FMICallException) as err:
            h.fmu.doStep(0.0, H)
        assert err.value.status == 2  # fmi2Discard
        assert any("tau[4]" in m and "nan" in m for _, m in h.messages), h.messages
        tau[3] = 2e6
        h.set_tau(tau)
        with pytest.raises(FMICallException):
            h.fmu.doStep(0.0, H)
        assert any("tau[4]" in m and "2000000" in m for _, m in h.messages), h.messages
        # the instance is still usable
        h.set_tau(_gravity(q0))
        h.fmu.doStep(0.0, H)
        np.testing.assert_allclose(h.q(), q0, atol=1e-9)
    finally:
        h.close()


def test_invalid_parameter_reported_at_initialisation(plant_fmu, plant_fmu_dir):
    h = Host(plant_fmu_dir, plant_fmu, "badpar")
    try:
        h.init(**{"tau_max[3]": 0.0})
        assert any(s == 3 and "tau_max[3]" in m for s, m in h.messages), h.messages
        with pytest.raises(FMICallException):
            h.fmu.doStep(0.0, H)
    finally:
        h.close()


def test_two_instances_and_reset(plant_fmu, plant_fmu_dir):
    a = Host(plant_fmu_dir, plant_fmu, "a")
    b = Host(plant_fmu_dir, plant_fmu, "b")
    try:
        a.init()
        b.init(**{"q_start[2]": 1.0})
        qa0, qb0 = a.q(), b.q()
        assert qb0[1] == 1.0 and qa0[1] != 1.0
        a.set_tau(np.zeros(6))
        b.set_tau(_gravity(qb0))
        for k in range(100):
            a.fmu.doStep(k * H, H)
            b.fmu.doStep(k * H, H)
        assert np.max(np.abs(a.q() - qa0)) > 1e-3  # a falls
        np.testing.assert_allclose(b.q(), qb0, atol=1e-9)  # b holds
        a.fmu.reset()
        a.init()
        np.testing.assert_array_equal(a.q(), qa0)
        a.set_tau(_gravity(qa0))
        a.fmu.doStep(0.0, H)
        np.testing.assert_allclose(a.q(), qa0, atol=1e-9)
    finally:
        a.close()
        b.close()


def test_complete_model_description_rejects_unknown_unit():
    from riapc.fmi.fmubuild import FmuBuildError, complete_model_description

    xml = (
        b'<fmiModelDescription fmiVersion="2.0" modelName="M" guid="g"><CoSimulation modelIdentifier="M"/>'
        b'<ModelVariables><ScalarVariable name="x[1]" valueReference="0" causality="output"><Real/></ScalarVariable>'
        b'<ScalarVariable name="on" valueReference="1" causality="parameter"><Boolean start="true"/></ScalarVariable>'
        b"</ModelVariables><ModelStructure/></fmiModelDescription>"
    )
    with pytest.raises(FmuBuildError, match="furlong"):
        complete_model_description(xml, {"x": "furlong"})
    root = ET.fromstring(complete_model_description(xml, {"x": "m"}, direct_feedthrough=False))
    assert [c.tag for c in root] == ["CoSimulation", "UnitDefinitions", "DefaultExperiment", "ModelVariables", "ModelStructure"]
    sv = root.find("ModelVariables").findall("ScalarVariable")
    assert sv[0].find("Real").get("unit") == "m" and sv[1].get("variability") == "fixed"
    assert root.find("ModelStructure/Outputs/Unknown").get("dependencies") == ""
    assert root.find("ModelStructure/InitialUnknowns/Unknown").get("index") == "1"
