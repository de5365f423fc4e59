"""Corrupted state bytes and calls a host must not make (issue 11 item 2): refused, never fmi2Fatal.

Every case goes through fmpy's C calls (riapc.fmi.calls.FmuInstance): the FMU must not return
fmi2Fatal (fmpy would raise FMICallException), must log an error (the master raises FmiCallError
with ``logged=True``: pythonfmu 0.7.0 cannot return fmi2Error, see riapc.fmi.slave), must leave
its serialized state byte-identical and must go on stepping; ``fmi2Terminate`` and
``fmi2FreeInstance`` afterwards must not crash.
"""

from __future__ import annotations

import hashlib
import random
from typing import Callable

import numpy as np
import pytest

from riapc.fmi import slave
from riapc.fmi.cosim import FmiCallError, FmuInstance, StepDiscarded
from riapc.model import trajectory

H = 1e-3
REF = trajectory.default_reference()


def _ctrl_step(inst: FmuInstance, k: int) -> np.ndarray:
    inst.set("q", REF.q[k] + 0.01)
    inst.set("qd", REF.qd[k])
    inst.do_step(k * H, H)
    return inst.get("tau")


def _plant_step(inst: FmuInstance, k: int) -> np.ndarray:
    inst.set("tau", [0.0, 40.0, 5.0, 0.0, 0.5, 0.0])
    inst.do_step(k * H, H)
    return inst.get("q")


@pytest.fixture(params=["controller", "plant"])
def fmu(request, controller_fmu, plant_fmu, tmp_path):
    """(instance, step function, first step index), initialised and stepped a few times."""
    if request.param == "controller":
        inst, step, k0 = FmuInstance(controller_fmu, "rc", tmp_path / "c"), _ctrl_step, 1000
        inst.initialize(1.0)
    else:
        inst, step, k0 = FmuInstance(plant_fmu, "rp", tmp_path / "p"), _plant_step, 0
        inst.initialize(0.0)
    for k in range(k0, k0 + 3):
        step(inst, k)
    yield inst, step, k0 + 3
    inst.close()  # fmi2Terminate + fmi2FreeInstance after every refusal: must not crash


def _flip(blob: bytes, i: int) -> bytes:
    b = bytearray(blob)
    b[i] ^= 0x01
    return bytes(b)


def _corruptions(blob: bytes) -> list[tuple[str, bytes]]:
    rng = random.Random(11)
    n = len(blob)
    head = blob.index(b"\n")
    out = [
        ("empty", b""),
        ("random", bytes(rng.randrange(256) for _ in range(600))),
        ("random ascii", bytes(rng.randrange(32, 127) for _ in range(600))),
        ("truncated to half", blob[: n // 2]),
        ("truncated by one", blob[:-1]),
        ("one byte more", blob + b" "),
        ("not UTF-8", blob[: head + 1] + b"\xff\xfe" + blob[head + 3:]),
        ("header only", blob[: head + 1]),
        ("plain JSON without the header", blob[head + 1:]),
        ("well-formed header, JSON null", slave.MAGIC + b" " + hashlib.sha256(b"null").hexdigest().encode() + b"\nnull"),
        ("well-formed header, bad JSON", slave.MAGIC + b" " + hashlib.sha256(b"{,").hexdigest().encode() + b"\n{,"),
    ]
    for i in sorted({0, 5, head - 1, head, head + 1, head + 2, n // 3, n // 2, n - 2, n - 1} | {rng.randrange(n) for _ in range(8)}):
        out.append((f"byte {i} flipped", _flip(blob, i)))
    return out


def _assert_refused(inst: FmuInstance, call: Callable[[], object], before: bytes, needle: str = "") -> FmiCallError:
    with pytest.raises(FmiCallError) as err:
        call()
    assert err.value.status == 3 and err.value.logged, str(err.value)  # an error, not fmi2Fatal (4)
    assert needle in str(err.value), str(err.value)
    assert inst.get_state() == before
    return err.value


def test_corrupted_bytes_are_refused_and_change_nothing(fmu):
    inst, step, k = fmu
    before = inst.get_state()
    cases = _corruptions(before)
    assert len(cases) >= 25
    for name, bad in cases:
        err = _assert_refused(inst, lambda: inst.set_state(bad), before, "state refused, the instance is unchanged")
        assert any(w in str(err) for w in ("SHA-256", "does not start with", "UTF-8", "JSON")), (name, str(err))
    a = step(inst, k)  # still usable, and as if nothing happened
    inst.set_state(before)
    np.testing.assert_array_equal(step(inst, k), a)


def test_set_and_get_that_a_host_must_not_do(fmu):
    inst, step, k = fmu
    before = inst.get_state()
    md = inst.md
    out = next(v for v in md.variables if v.causality == "output" and v.type == "Real")
    par = next(v for v in md.variables if v.causality == "parameter" and v.type == "Real")
    inp = next(v for v in md.variables if v.causality == "input")
    boolean = next(v for v in md.variables if v.type == "Boolean")
    f = inst.fmu
    cases = [
        ("setReal on an output", lambda: inst._call("fmi2SetReal", f.setReal, [out.value_reference], [1.0]), "is an output"),
        ("setReal on an unknown vr", lambda: inst._call("fmi2SetReal", f.setReal, [99999], [1.0]), "unknown"),
        ("setReal on vr 2**32-1", lambda: inst._call("fmi2SetReal", f.setReal, [2**32 - 1], [1.0]), "unknown"),
        ("setReal of an input and an output", lambda: inst._call(
            "fmi2SetReal", f.setReal, [inp.value_reference, out.value_reference], [0.5, 1.0]), "is an output"),
        ("setInteger on a Real", lambda: inst._call("fmi2SetInteger", f.setInteger, [par.value_reference], [1]), "is a Real, not an Integer"),
        ("setBoolean on a Real", lambda: inst._call("fmi2SetBoolean", f.setBoolean, [inp.value_reference], [True]), "not a Boolean"),
        ("setString on a Boolean", lambda: inst._call("fmi2SetString", f.setString, [boolean.value_reference], ["x"]), "not a String"),
        ("a fixed parameter after initialisation", lambda: inst._call("fmi2SetReal", f.setReal, [par.value_reference], [1.0]),
         "fixed parameter"),
        ("getReal of an unknown vr", lambda: inst._call("fmi2GetReal", f.getReal, [99999]), "unknown"),
        ("getBoolean of a Real", lambda: inst._call("fmi2GetBoolean", f.getBoolean, [inp.value_reference]), "not a Boolean"),
        ("setupExperiment after initialisation", lambda: inst._call("fmi2SetupExperiment", f.setupExperiment, None, 0.0), "refused"),
        ("enterInitializationMode twice", lambda: inst._call("fmi2EnterInitializationMode", f.enterInitializationMode), "refused"),
        ("exitInitializationMode twice", lambda: inst._call("fmi2ExitInitializationMode", f.exitInitializationMode), "refused"),
    ]
    for name, call, needle in cases:
        _assert_refused(inst, call, before, needle)
    a = step(inst, k)
    inst.set_state(before)
    np.testing.assert_array_equal(step(inst, k), a)


def test_refusals_before_initialisation_and_after_terminate(controller_fmu, tmp_path):
    inst = FmuInstance(controller_fmu, "life", tmp_path / "l")
    try:
        with pytest.raises(StepDiscarded, match="not initialised"):
            inst.do_step(0.0, H)
        f = inst.fmu
        inst._call("fmi2SetupExperiment", f.setupExperiment, None, 1.0)
        inst._call("fmi2EnterInitializationMode", f.enterInitializationMode)
        inst._call("fmi2ExitInitializationMode", f.exitInitializationMode)
        _ctrl_step(inst, 1000)
        inst._call("fmi2Terminate", f.terminate)
        before = inst.get_state()
        with pytest.raises(StepDiscarded, match="terminated"):
            inst.do_step(1.001, H)
        _assert_refused(inst, lambda: inst._call("fmi2SetReal", f.setReal, [0], [0.1]), before, "terminated")
        inst.reset()  # behaves as new
        inst.initialize(1.0)
        _ctrl_step(inst, 1000)
    finally:
        inst.close()


LOGGER_AFTER_SIMULATE_FMU = """
import gc, sys
import numpy as np
from fmpy import simulate_fmu
from riapc.fmi.cosim import FmuInstance, StepDiscarded
inst = FmuInstance(sys.argv[1], "after")
inst.initialize(0.0)
simulate_fmu(sys.argv[1], stop_time=0.002, step_size=0.001, logger=lambda *a: None)  # the proxy: then a dead closure
gc.collect()
import ctypes
junk = [ctypes.CFUNCTYPE(None, ctypes.c_int)(lambda x: None) for _ in range(2000)]  # reuse the freed memory
del junk
junk = [bytearray(64) for _ in range(100000)]
inst.set("tau[1]", float("nan"))
try:
    inst.do_step(0.0, 0.001)  # the FMU logs: must reach our logger, not the dead one
except StepDiscarded as exc:
    print("discarded:", "tau[1]" in str(exc))
inst.close()
"""


def test_our_logger_survives_fmpy_simulate_fmu(plant_fmu, tmp_path):
    """fmpy.s addLoggerProxy keeps one logger per process; riapc.fmi.calls does not use it, so an
    FMU that logs after ``fmpy.simulate_fmu(..., logger=...)`` has returned does not crash the
    process (it did: SIGSEGV in fmpy's native logMessage calling the freed ctypes closure)."""
    import subprocess
    import sys

    script = tmp_path / "after_simulate.py"
    script.write_text(LOGGER_AFTER_SIMULATE_FMU)
    proc = subprocess.run([sys.executable, str(script), str(plant_fmu)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "discarded: True" in proc.stdout


@pytest.mark.parametrize("which, bad, good", [("controller", {"horizon": 0}, {"horizon": 3}),
                                              ("plant", {"payload_offset[1]": 100.0}, {"payload_offset[1]": 0.1})])
def test_a_refused_exit_initialization_changes_nothing_and_can_be_retried(controller_fmu, plant_fmu, tmp_path, which, bad, good):
    """Found by the fuzz suite: an impossible parameter used to move the instance to the step phase
    with an error; now fmi2ExitInitializationMode is refused and the instance stays as it was."""
    inst = FmuInstance(controller_fmu if which == "controller" else plant_fmu, "exit", tmp_path / "e")
    try:
        f = inst.fmu
        inst._call("fmi2SetupExperiment", f.setupExperiment, None, 1.0)
        inst._call("fmi2EnterInitializationMode", f.enterInitializationMode)
        for name, value in bad.items():
            inst.set(name, value)
        before = inst.get_state()
        _assert_refused(inst, lambda: inst._call("fmi2ExitInitializationMode", f.exitInitializationMode), before,
                        next(iter(bad)).split("[")[0])
        with pytest.raises(StepDiscarded, match="not initialised"):
            inst.do_step(1.0, H)
        for name, value in good.items():  # still in initialization mode: fix it and exit again
            inst.set(name, value)
        inst._call("fmi2ExitInitializationMode", f.exitInitializationMode)
        (_ctrl_step if which == "controller" else _plant_step)(inst, 1000)
    finally:
        inst.close()
