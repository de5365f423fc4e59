"""The FMI 3.0 C API of the native FMUs (issue 21, the C++ side): the same binaries export every
function of the standard's fmi3Functions.h; the FMI 3.0 Co-Simulation state machine; arrays by
value reference with nValues checked; `time` and the structural parameter `n_joints`; fmi3DoStep's
out-arguments; the FMU state; the refusals (each fmi3Error / fmi3Discard with a message naming FMI
3.0 functions and states only, the instance unchanged).  Called through ctypes (tests/fmi3_native.py).
Instantiation and foreign instances: tests/test_native_fmu3_instances.py.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest

from fmi3_native import DISCARD, ERROR, OK, VR, Fmu3, Instance3, _fmi3_words_only, fmus, standard_functions  # noqa: F401 (fixtures)
from native_loops import dynamic_symbols
from riapc.fmi.calls import FmuInstance

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parent.parent
HEADER = ROOT / "native" / "fmu" / "fmi3" / "fmi3Functions.h"
H = 0.001


def _init(inst: Instance3, start: float = 0.0, **params) -> Instance3:
    inst.init(start, **params)
    return inst


def _steps(inst: Instance3, t0: float, n: int) -> float:
    t = t0
    for _ in range(n):
        st, t, _ = inst.do_step(t, H)
        assert st == OK, inst.last()
    return t


# ------------------------------------------------------------------ the exports
@pytest.mark.parametrize("which", [0, 1])
def test_exports_every_fmi3_function_beside_the_fmi2_ones(fmus, which: int) -> None:
    so = fmus[which].dir / "binaries" / "x86_64-linux" / f"{fmus[which].model}.so"
    syms = dynamic_symbols(so)  # every defined dynamic symbol, of any type
    assert {n: t for n, t in syms.items() if t != "T"} == {}, syms
    funcs = set(syms)
    standard = standard_functions(HEADER)
    assert len(standard) == 75  # fmi3Functions.h of FMI 3.0 (the Modelica Association's header, native/fmu/fmi3)
    assert {f for f in funcs if f.startswith("fmi3")} == standard
    assert {f for f in funcs if not f.startswith("fmi3")} == {f for f in funcs if f.startswith("fmi2")} and "fmi2DoStep" in funcs
    get_version = fmus[which].lib.fmi3GetVersion
    get_version.restype = ctypes.c_char_p
    assert get_version() == b"3.0"


# ------------------------------------------------------------------ the state machine
def _in_state(fmu: Fmu3, state: str) -> Instance3:
    inst = fmu.instantiate(f"sm_{state}")
    if state == "Configuration Mode":
        assert inst.raw("fmi3EnterConfigurationMode") == OK, inst.last()
    elif state in ("Initialization Mode", "Step Mode", "Terminated"):
        assert inst.enter_init(0.0) == OK, inst.last()
        if state != "Initialization Mode":
            assert inst.raw("fmi3ExitInitializationMode") == OK, inst.last()
            _steps(inst, 0.0, 2)
        if state == "Terminated":
            assert inst.raw("fmi3Terminate") == OK, inst.last()
    return inst


STATES = ("Instantiated", "Configuration Mode", "Initialization Mode", "Step Mode", "Terminated")
I, C, N, S, T = STATES


#: Where this FMU accepts fewer states than FMI 3.0: the states a refusal names and why (fmi3_api.cpp).
NO_RECONF = "this FMU offers no Reconfiguration Mode (from Step Mode): it has no tunable structural parameter (n_joints is fixed)"
SET_WHY = "in Configuration Mode only for a structural parameter: here n_joints, set with fmi3SetUInt64"
FEWER = {"fmi3EnterConfigurationMode": ((I, S), NO_RECONF), "fmi3SetFloat64": ((I, N, S), SET_WHY),
         "fmi3SetBoolean": ((I, N, S), SET_WHY)}  # fmt: skip


def _calls(inst: Instance3) -> dict[str, tuple[tuple[str, ...], object]]:
    """Each life-cycle / value call, the states this FMU accepts it in (FMI 3.0's unless in FEWER), and how to make it."""
    q = inst.fmu.vars["tau" if inst.fmu.model == "RIAPCController" else "q"]
    vr = (VR * 1)(q.vr)
    buf = (ctypes.c_double * q.size)()
    ev, term, early, last = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()
    return {
        "fmi3EnterInitializationMode": ((I,), lambda: inst.enter_init(0.0)),
        "fmi3ExitInitializationMode": ((N,), lambda: inst.raw("fmi3ExitInitializationMode")),
        "fmi3Terminate": ((S,), lambda: inst.raw("fmi3Terminate")),
        "fmi3EnterConfigurationMode": ((I,), lambda: inst.raw("fmi3EnterConfigurationMode")),
        "fmi3ExitConfigurationMode": ((C,), lambda: inst.raw("fmi3ExitConfigurationMode")),
        "fmi3GetFloat64": ((I, N, S, T), lambda: inst.raw("fmi3GetFloat64", vr, ctypes.c_size_t(1), buf, ctypes.c_size_t(q.size))),
        "fmi3SetFloat64": ((I, C, N, S), lambda: inst.raw("fmi3SetFloat64", vr, ctypes.c_size_t(1), buf, ctypes.c_size_t(q.size))),
        "fmi3SetBoolean": ((I, C, N, S), lambda: inst.set_raw("Boolean", [], [])),
        "fmi3SetUInt64": ((I, C, N, S), lambda: inst.set_raw("UInt64", [], [])),
        "fmi3DoStep": ((S,), lambda: inst.raw("fmi3DoStep", ctypes.c_double(0.0), ctypes.c_double(H), True, ctypes.byref(ev),
                                              ctypes.byref(term), ctypes.byref(early), ctypes.byref(last))),
    }  # fmt: skip


@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("state", STATES)
def test_every_call_outside_its_states_is_refused_and_changes_nothing(fmus, which: int, state: str) -> None:
    inst = _in_state(fmus[which], state)
    refused = 0
    for name, (allowed, call) in _calls(inst).items():
        if state in allowed:
            continue
        before = inst.serialize()
        assert call() == ERROR, (name, state)
        msg = inst.last()
        shown, why = FEWER.get(name, (allowed, None))
        if why is None:
            expected = f"{name}: not allowed in {state} (FMI 3.0 allows it in: {', '.join(shown)}); nothing was changed"
        elif state in shown:  # FMI 3.0 allows it here, this FMU does not offer it
            expected = f"{name}: not allowed in {state}: {why}; nothing was changed"
        else:
            expected = f"{name}: not allowed in {state} (FMI 3.0 allows it in: {', '.join(shown)}; {why}); nothing was changed"
        assert expected in msg, msg
        assert inst.serialize() == before, (name, state)
        refused += 1
    assert refused >= 4


def test_set_in_terminated_and_do_step_before_initialised(fmus) -> None:
    c = _in_state(fmus[0], T)
    assert c.set("q", np.zeros(6)) == ERROR and "fmi3SetFloat64: not allowed in Terminated" in c.last()
    assert c.raw("fmi3Reset") == OK and c.raw("fmi3Reset") == OK  # Reset from any state, twice
    assert c.enter_init(0.0) == OK
    assert c.set("horizon", 0) == OK  # out of its range [1, 10000]: refused at fmi3ExitInitializationMode
    assert c.raw("fmi3ExitInitializationMode") == ERROR and "fmi3ExitInitializationMode: parameter horizon = 0" in c.last()
    st, last, _ = c.do_step(0.0, H)
    assert st == ERROR and "(not initialised: parameter horizon = 0" in c.last(), c.last()
    assert c.set("horizon", 10) == OK and c.raw("fmi3ExitInitializationMode") == OK
    assert c.set("horizon", 11) == ERROR
    assert "parameter horizon[" not in c.last() and "is fixed: set it before fmi3ExitInitializationMode (fmi3Reset first" in c.last()


# ------------------------------------------------------------------ arrays, types, nValues
def test_arrays_expand_and_nvalues_must_match(fmus) -> None:
    c = fmus[0].instantiate("arrays")
    q, qd = c.fmu.vars["q"], c.fmu.vars["qd"]
    start = c.get("q")
    assert q.size == qd.size == 6 and start.shape == (6,)
    st, _ = c.get_raw("Float64", [q.vr], 5)
    assert st == ERROR and "fmi3GetFloat64: nValues = 5, but the 1 value reference has 6 values" in c.last(), c.last()
    assert c.set_raw("Float64", [q.vr, qd.vr], list(range(11))) == ERROR
    assert "nValues = 11, but the 2 value references have 12 values; nothing was changed" in c.last()
    assert np.array_equal(c.get("q"), start)
    assert c.set_raw("Float64", [q.vr, qd.vr], [float(k) for k in range(12)]) == OK
    assert np.array_equal(c.get("q"), np.arange(6.0)) and np.array_equal(c.get("qd"), np.arange(6.0, 12.0))
    st, vals = c.get_raw("Float64", [qd.vr, c.fmu.vars["time"].vr, q.vr], 13)
    assert st == OK and vals == list(np.arange(6.0, 12.0)) + [0.0] + list(np.arange(6.0))
    # transactional: an output after an input refuses the whole call
    tau = c.fmu.vars["tau"]
    assert c.set_raw("Float64", [q.vr, tau.vr], [9.0] * 12) == ERROR and "tau[1] is an output" in c.last()
    assert np.array_equal(c.get("q"), np.arange(6.0))
    assert c.set_raw("Float64", [99999], [1.0]) == ERROR and "value reference 99999 is not a variable of RIAPCController" in c.last()
    assert c.get_raw("Float64", [], 0)[0] == OK
    assert c.get_raw("Float64", [], 1)[0] == ERROR and "nValues = 1 for no value references" in c.last()
    assert c.raw("fmi3GetFloat64", None, ctypes.c_size_t(1), None, ctypes.c_size_t(6)) == ERROR and "valueReferences is NULL" in c.last()
    assert c.raw("fmi3GetFloat64", (VR * 1)(q.vr), ctypes.c_size_t(1), None, ctypes.c_size_t(6)) == ERROR and "values is NULL" in c.last()


def test_types_enumerations_booleans(fmus) -> None:
    c = fmus[0].instantiate("types")
    ctrl, horizon, look = c.fmu.vars["controller"], c.fmu.vars["horizon"], c.fmu.vars["lookahead"]
    assert (ctrl.kind, horizon.kind, look.kind) == ("Enumeration", "Int32", "Boolean")
    assert c.get("controller") == 4 and c.get("horizon") == 10 and c.get("lookahead") is True
    st, _ = c.get_raw("Int32", [ctrl.vr], 1)
    assert st == ERROR and "(controller) is an Enumeration, not an Int32 (fmi3GetInt64 reads it)" in c.last(), c.last()
    assert c.get_raw("Int64", [horizon.vr], 1)[0] == ERROR and "(horizon) is an Int32, not an Int64 (fmi3GetInt32 reads it)" in c.last()
    assert c.set_raw("Int64", [ctrl.vr], [2**40]) == ERROR and "controller = 1099511627776 is not one of" in c.last()
    assert c.get("controller") == 4
    assert c.set("controller", 3) == OK and c.get("controller") == 3
    assert c.set("lookahead", False) == OK and c.get("lookahead") is False
    q = c.fmu.vars["q"]
    for kind in ("Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32"):
        assert c.raw(f"fmi3Get{kind}", (VR * 1)(q.vr), ctypes.c_size_t(1), (ctypes.c_double * 6)(), ctypes.c_size_t(6)) == ERROR
        assert f"fmi3Get{kind}: value reference {q.vr} (q) is a Float64, not a" in c.last() and "(fmi3GetFloat64 reads it)" in c.last()
        assert c.raw(f"fmi3Set{kind}", None, ctypes.c_size_t(0), None, ctypes.c_size_t(0)) == OK  # nothing asked, nothing refused


# ------------------------------------------------------------------ time, n_joints, fmi3DoStep
def test_time_is_the_start_then_the_end_of_each_step(fmus) -> None:
    p = fmus[1].instantiate("time")
    assert p.get("time") == 0.0
    assert p.enter_init(2.5, stop=3.0) == OK and p.get("time") == 2.5
    assert p.set("time", 1.0) == ERROR and "time (value reference 0) is the independent variable" in p.last()
    assert p.raw("fmi3ExitInitializationMode") == OK
    st, last, flags = p.do_step(2.5, H)
    assert (st, last, flags) == (OK, 2.5 + H, (False, False, False)) and p.get("time") == 2.5 + H
    assert p.set("tau", np.full(6, np.nan)) == OK
    before = p.serialize()
    st, last, flags = p.do_step(2.5 + H, H)  # a NaN torque: the step is refused, the instance stays at 2.501
    assert (st, last, flags) == (DISCARD, 2.5 + H, (False, False, False)) and "fmi3DoStep: input tau[1] = nan" in p.last(), p.last()
    assert p.serialize() == before
    assert p.enter_init(0.0) == ERROR  # (Step Mode)


def test_do_step_refuses_null_out_arguments(fmus) -> None:
    p = _init(fmus[1].instantiate("null"))
    before = p.serialize()
    b, d = ctypes.c_bool(), ctypes.c_double()
    for k, name in enumerate(("eventHandlingNeeded", "terminateSimulation", "earlyReturn", "lastSuccessfulTime")):
        args = [ctypes.byref(b), ctypes.byref(b), ctypes.byref(b), ctypes.byref(d)]
        args[k] = None
        assert p.raw("fmi3DoStep", ctypes.c_double(0.0), ctypes.c_double(H), True, *args) == ERROR
        assert p.last().endswith(f"fmi3DoStep: {name} is NULL; nothing was changed")
    assert p.serialize() == before
    assert p.do_step(0.0, H)[0] == OK


@pytest.mark.parametrize("which", [0, 1])
def test_n_joints_only_in_configuration_mode_and_only_its_value(fmus, which: int) -> None:
    inst = fmus[which].instantiate("nj")
    n = inst.fmu.vars["n_joints"]
    assert (n.kind, n.causality, inst.get("n_joints")) == ("UInt64", "structuralParameter", 6)
    assert inst.set("n_joints", 6) == ERROR and "n_joints (value reference 1) is a structural parameter: it can be set only in " \
        "Configuration Mode" in inst.last()
    assert inst.raw("fmi3EnterConfigurationMode") == OK
    before = inst.serialize()
    assert inst.set("n_joints", 6) == OK
    assert inst.set("n_joints", 7) == ERROR
    assert "n_joints = 7, but the arm of this FMU (resources/model.txt) has 6 joints: n_joints can only be 6" in inst.last()
    name = "q" if which == 0 else "tau"
    assert inst.set(name, np.zeros(6)) == ERROR and f"only the structural parameter n_joints can be set, not {name}" in inst.last()
    assert inst.get_raw("UInt64", [n.vr], 1)[0] == ERROR and "not allowed in Configuration Mode" in inst.last()
    assert inst.enter_init(0.0) == ERROR and inst.serialize() == before
    assert inst.raw("fmi3ExitConfigurationMode") == OK and inst.get("n_joints") == 6
    _init(inst)
    assert inst.raw("fmi3EnterConfigurationMode") == ERROR and "not allowed in Step Mode" in inst.last()


# ------------------------------------------------------------------ FMU state
def test_state_round_trip_and_across_instances_bit_exact(fmus) -> None:
    p = _init(fmus[1].instantiate("s1"), 0.0, tau=np.linspace(-3, 3, 6))
    t20 = _steps(p, 0.0, 20)
    s = p.get_state()
    blob = p.serialize(s)
    assert blob.startswith(b"riapc-native-fmu-state\0\0") and int.from_bytes(blob[24:32], "little") == 3
    _steps(p, t20, 30)
    after = (p.get("q"), p.get("time"))
    assert p.raw("fmi3SetFMUState", s) == OK and p.get("time") == t20
    _steps(p, t20, 30)
    assert np.array_equal(p.get("q"), after[0]) and p.get("time") == after[1]
    p2 = fmus[1].instantiate("s2")
    st, s2 = p2.deserialize(blob)
    assert st == OK and p2.raw("fmi3SetFMUState", s2) == OK
    _steps(p2, t20, 30)
    assert np.array_equal(p2.get("q"), after[0])
    assert p.raw("fmi3FreeFMUState", ctypes.byref(s)) == OK and s.value is None
    assert p2.raw("fmi3SetFMUState", s) == ERROR  # NULL


def test_state_in_configuration_mode_restores_it(fmus) -> None:
    c = fmus[0].instantiate("cfg")
    assert c.raw("fmi3EnterConfigurationMode") == OK
    s = c.get_state()
    assert c.raw("fmi3ExitConfigurationMode") == OK and c.set("q", np.ones(6)) == OK
    assert c.raw("fmi3SetFMUState", s) == OK and c.set("n_joints", 6) == OK  # in Configuration Mode again
    assert c.raw("fmi3ExitConfigurationMode") == OK and np.array_equal(c.get("q"), fmus[0].instantiate("x").get("q"))


def test_state_refusals_truncated_garbage_other_fmu_and_fmi2_blobs(fmus, native: tuple[Path, Path]) -> None:
    c = _init(fmus[0].instantiate("c"))
    p = _init(fmus[1].instantiate("p"))
    _steps(c, 0.0, 3)
    blob, other = c.serialize(), p.serialize()
    with FmuInstance(native[0], "fmi2c") as c2:
        c2.initialize(0.0)
        fmi2_blob = c2.get_state()
    assert int.from_bytes(fmi2_blob[24:32], "little") == 2
    cases = {
        "truncated": (blob[:-1], "checksum"), "short": (blob[:30], "too short"), "garbage": (bytes(len(blob)), "bad magic"),
        "bit flip": (blob[:100] + bytes([blob[100] ^ 4]) + blob[101:], "checksum"),
        "other FMU": (other, "another FMU"), "FMI 2.0 instance": (fmi2_blob, "an FMI 2.0 instance's (state format 2)"),
    }  # fmt: skip
    for what, (bad, needle) in cases.items():
        st, s = c.deserialize(bad)
        assert st == ERROR and s.value is None, what
        assert c.last().startswith("c: fmi3DeserializeFMUState: ") and needle in c.last(), (what, c.last())
        assert c.serialize() == blob, what
    # a state pointer of another instance or of the FMI 2.0 API is never dereferenced
    sp = p.get_state()
    assert c.raw("fmi3SetFMUState", sp) == ERROR and "not a state of this instance" in c.last()
    assert c.serialize() == blob


UNSUPPORTED = {
    "fmi3EnterEventMode": "no Event Mode", "fmi3EnterStepMode": "no Event Mode", "fmi3UpdateDiscreteStates": "no Event Mode",
    "fmi3EvaluateDiscreteStates": "no Event Mode", "fmi3GetClock": "no clocks", "fmi3SetClock": "no clocks",
    "fmi3GetIntervalDecimal": "no clocks", "fmi3GetIntervalFraction": "no clocks", "fmi3GetShiftDecimal": "no clocks",
    "fmi3GetShiftFraction": "no clocks", "fmi3SetIntervalDecimal": "no clocks", "fmi3SetIntervalFraction": "no clocks",
    "fmi3SetShiftDecimal": "no clocks", "fmi3SetShiftFraction": "no clocks", "fmi3EnterContinuousTimeMode": "Co-Simulation only",
    "fmi3CompletedIntegratorStep": "Co-Simulation only", "fmi3SetTime": "Co-Simulation only",
    "fmi3SetContinuousStates": "Co-Simulation only", "fmi3GetContinuousStateDerivatives": "Co-Simulation only",
    "fmi3GetEventIndicators": "Co-Simulation only", "fmi3GetContinuousStates": "Co-Simulation only",
    "fmi3GetNominalsOfContinuousStates": "Co-Simulation only", "fmi3GetNumberOfEventIndicators": "Co-Simulation only",
    "fmi3GetNumberOfContinuousStates": "Co-Simulation only", "fmi3ActivateModelPartition": "Scheduled Execution only",
    "fmi3GetDirectionalDerivative": "providesDirectionalDerivatives = false",
    "fmi3GetAdjointDerivative": "providesAdjointDerivatives = false", "fmi3GetOutputDerivatives": "maxOutputDerivativeOrder = 0",
    "fmi3GetNumberOfVariableDependencies": "providesPerElementDependencies = false",
    "fmi3GetVariableDependencies": "providesPerElementDependencies = false",
}  # fmt: skip


@pytest.mark.parametrize("state", [I, S])
def test_unsupported_functions_answer_error_naming_themselves_and_why(fmus, state: str) -> None:
    inst = _in_state(fmus[0], state)
    before = inst.serialize()
    zero = [None] * 9  # NULL / 0 for every argument: never read
    for name, why in UNSUPPORTED.items():
        assert inst.raw(name, *zero) == ERROR, name
        assert inst.last().startswith(f"sm_{state}: {name}: not provided") and why in inst.last(), inst.last()
    assert inst.serialize() == before
    assert set(UNSUPPORTED) < standard_functions(HEADER)
