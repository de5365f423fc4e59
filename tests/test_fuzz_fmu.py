"""Hypothesis fuzz suite (issue 11 item 9, issue 18): random sequences of FMI calls on the four FMUs
(pythonfmu and native controller and plant) through fmpy.

Each example resets one long-lived instance of the FMU (``fmi2Reset``) and makes up to
:data:`MAX_CALLS` random calls: get/set of random value references (valid or not) with random
values (NaN, inf, huge, wrong types), ``fmi2DoStep`` with random communication points and sizes,
get/set/serialize/deserialize of states (taken earlier in the sequence, of the other FMU, or
mutated: a flipped byte, truncated, random bytes, or well-formed JSON with a random field
replaced; for the native FMUs, whose blobs are binary with a CRC-64: a byte changed and the
checksum recomputed, so that only the content is wrong), fmi2SetFMUstate with a state pointer of
the other FMU, setupExperiment, enter/exit initialisation, reset and terminate, in random order, and
the shortcut "initialise with the defaults" so that many sequences step.  Communication points are
random (mostly where the last step ended, else anywhere: the native FMUs refuse those).

Invariants, checked after every call:

* never fmi2Fatal and never a crash (fmpy raises ``FMICallException`` for any status >= fmi2Error;
  the process must survive);
* a refused call (fmi2Discard, fmi2Error, or fmi2OK with a logged error: pythonfmu cannot return
  fmi2Error, ``riapc.fmi.slave``) leaves the serialized state byte-identical;
* an accepted ``fmi2SetFMUstate`` round-trips: its state restored again gives the same bytes;
* after an accepted step every Real output is finite;
* after ``fmi2Reset`` the state is byte-identical to a new instance's, and at the end of each
  example reset -> initialise -> one step gives exactly a new instance's outputs.

``RIAPC_FUZZ_EXAMPLES`` (default :data:`EXAMPLES`) sets the number of examples per FMU; the count
run is printed (``pytest -s -m fuzz tests/test_fuzz_fmu.py``) and recorded in ``docs/fmu.md``.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import random
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from riapc.errors import FmuBuildError
from riapc.fmi import native_build, slave
from riapc.fmi.cosim import FmiCallError, FmuInstance

pytestmark = [pytest.mark.fuzz, pytest.mark.fmu]  # fmu: the targets build FMUs (getfixturevalue hides it from conftest)

#: Examples per FMU (each up to MAX_CALLS calls).
EXAMPLES = int(os.environ.get("RIAPC_FUZZ_EXAMPLES", "200"))
MAX_CALLS = 25
H = 1e-3

SPECIAL_FLOATS = [0.0, -0.0, 1e-3, -1.0, 0.5, 2.0, 100.0, 1e3, 1e6, 1e20, 1e300, -1e300, 5e-324, math.nan, math.inf, -math.inf]
floats = st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(allow_nan=True, allow_infinity=True, width=64))
ints = st.one_of(st.sampled_from([0, 1, -1, 2, 5, 10, 10_000, 10**7, 2**31 - 1, -(2**31)]), st.integers(-(2**31), 2**31 - 1))
texts = st.one_of(
    st.sampled_from(["riapc", "lq", "iapc", "lq_robust", "qp_mpc", "paper", "riccati", "zoh", "euler", "discrete",
                     "per_second", "position_jump", "sensor_offset", "torque_pulse", "velocity_kick", "", "%s%n"]),
    st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=20),
)  # fmt: skip
JSON_VALUES = [None, math.nan, math.inf, -1, 0, 1.5, 1e300, "x", True, [], {}, [0.0] * 3, {"__ndarray__": [], "dtype": "float64", "shape": [0]}]

#: One FMI call: (kind, arguments drawn by Hypothesis; interpreted against the instance's variables).
call = st.one_of(
    st.tuples(st.just("set_real"), st.lists(st.integers(0, 10**9), min_size=1, max_size=4), st.lists(floats, min_size=1, max_size=4)),
    st.tuples(st.just("set_integer"), st.lists(st.integers(0, 10**9), min_size=1, max_size=2), st.lists(ints, min_size=1, max_size=2)),
    st.tuples(st.just("set_boolean"), st.lists(st.integers(0, 10**9), min_size=1, max_size=2), st.lists(st.booleans(), min_size=1, max_size=2)),
    st.tuples(st.just("set_string"), st.lists(st.integers(0, 10**9), min_size=1, max_size=2), st.lists(texts, min_size=1, max_size=2)),
    # an Enumeration parameter (controller, interpolation, dist_kind, ...): an item's value, one just past them, or any Integer
    st.tuples(st.just("set_enum"), st.integers(0, 10**9), st.one_of(st.integers(-1, 6), ints)),
    st.tuples(st.just("get"), st.sampled_from(["Real", "Integer", "Boolean", "String"]), st.lists(st.integers(0, 10**9), min_size=1, max_size=5)),
    st.tuples(st.just("do_step"), st.one_of(st.just(None), floats), st.one_of(st.just(H), st.just(H), floats)),
    st.tuples(st.just("steps"), st.integers(1, 5)),
    st.tuples(st.just("steps"), st.integers(1, 5)),
    st.tuples(st.just("setup"), floats),
    st.tuples(st.just("enter")),
    st.tuples(st.just("exit")),
    st.tuples(st.just("init")),
    st.tuples(st.just("get_state")),
    st.tuples(st.just("get_state")),
    st.tuples(st.just("set_state"), st.sampled_from(["pool", "fresh", "other", "flip", "truncate", "random", "json", "empty"]),
              st.integers(0, 10**9), st.integers(0, 10**9)),
    st.tuples(st.just("foreign_pointer")),
    st.tuples(st.just("reset")),
    st.tuples(st.just("terminate")),
)  # fmt: skip


@dataclass
class Target:
    """One FMU under fuzzing: a long-lived instance, and what a new instance looks like."""

    inst: FmuInstance
    fresh_state: bytes
    fresh_outputs: list[float]
    inputs: dict[str, np.ndarray]
    other_state: bytes
    stepping_state: bytes
    other: FmuInstance | None = None  # an instance of the other FMU, kept open (native: its state pointers)
    native: bool = False
    counts: dict[str, int] = field(default_factory=dict)


def _real_outputs(inst: FmuInstance) -> list[int]:
    return [v.value_reference for v in inst.md.variables if v.causality == "output" and v.type == "Real"]


def _default_inputs(inst: FmuInstance) -> dict[str, np.ndarray]:
    from riapc.model import trajectory

    ref = trajectory.default_reference()
    if "qd" in {v.name.split("[")[0] for v in inst.md.variables if v.causality == "input"}:
        return {"q": ref.q[0] + 0.01, "qd": ref.qd[0]}
    return {"tau": np.array([0.0, 40.0, 5.0, 0.0, 0.5, 0.0])}


def _init_and_step(inst: FmuInstance, inputs: dict[str, np.ndarray]) -> list[float]:
    inst.initialize(0.0)
    for name, value in inputs.items():
        inst.set(name, value)
    inst.do_step(0.0, H)
    return list(inst.fmu.getReal(_real_outputs(inst)))


def _make_target(fmu, other_fmu, tmp, native: bool = False) -> Target:
    inst = FmuInstance(fmu, "fuzz", tmp / "f")
    fresh = inst.get_state()
    inputs = _default_inputs(inst)
    fresh_out = _init_and_step(inst, inputs)
    stepping = inst.get_state()
    inst.reset()
    other = FmuInstance(other_fmu, "fuzz_other", tmp / "o")
    other.initialize(0.0)
    other_state = other.get_state()
    if not native:
        other.close()
    return Target(inst, fresh, fresh_out, inputs, other_state, stepping, other if native else None, native)


@pytest.fixture(scope="module")
def targets(request, tmp_path_factory):
    """The pythonfmu pair (built on first use) and the native pair (skipped when not built)."""
    tmp = tmp_path_factory.mktemp("fuzz")
    out: dict[str, Target] = {}

    def get(which: str) -> Target:
        if which not in out:
            if which.startswith("native"):
                try:
                    native_build.binaries_dir()
                except FmuBuildError as exc:
                    pytest.skip(f"native FMU binaries not built ({exc})")
                c, p = native_build.build_all(tmp / "dist")
                pair = (c, p) if which == "native_controller" else (p, c)
                out[which] = _make_target(*pair, tmp / which, native=True)
            else:
                c, p = request.getfixturevalue("controller_fmu"), request.getfixturevalue("plant_fmu")
                pair = (c, p) if which == "controller" else (p, c)
                out[which] = _make_target(*pair, tmp / which)
        return out[which]

    yield get
    for t in out.values():
        t.inst.close()
        if t.other is not None:
            t.other.close()
    for name, t in out.items():
        print(f"fuzz {name}: {t.counts.get('examples', 0)} examples, {t.counts.get('calls', 0)} calls, "
              f"{t.counts.get('refused', 0)} refused, {t.counts.get('accepted_steps', 0)} accepted steps, "
              f"{t.counts.get('accepted_restores', 0)} accepted restores")


def _crc64_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0xC96C5795D7870F42 if c & 1 else c >> 1
        table.append(c)
    return table


_CRC64 = _crc64_table()


def _crc64_xz(data: bytes) -> int:
    """CRC-64/XZ, the checksum closing a native FMU's state blob (native/fmu/src/slave_state.cpp)."""
    crc = 0xFFFFFFFFFFFFFFFF
    for x in data:
        crc = _CRC64[(crc ^ x) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFFFFFFFFFF


def _mutate(blob: bytes, how: str, a: int, b: int, native: bool = False) -> bytes:
    n = len(blob)
    if how == "flip":
        x = bytearray(blob)
        x[a % n] ^= 1 << (b % 8)
        return bytes(x)
    if how == "truncate":
        return blob[: a % n]
    if how == "random":
        return random.Random(a).randbytes(b % 3000)
    if how == "empty":
        return b""
    if native:  # a well-formed native blob: one byte after the header changed, the CRC-64 recomputed
        body = bytearray(blob[:-8])
        body[32 + a % (len(body) - 32)] ^= 1 + b % 255
        return bytes(body) + _crc64_xz(bytes(body)).to_bytes(8, "little")
    # well-formed JSON, a random field replaced (the digest recomputed: only the content is wrong)
    d = json.loads(blob.partition(b"\n")[2])
    paths: list[tuple] = []

    def walk(node: Any, path: tuple) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                paths.append(path + (k,))
                if len(paths) < 400:
                    walk(v, path + (k,))

    walk(d, ())
    path = paths[a % len(paths)]
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = JSON_VALUES[b % len(JSON_VALUES)]
    return slave.encode_state(d)


def _run_call(t: Target, c: tuple, pool: list[bytes], clock: list[float]) -> None:
    inst, f = t.inst, t.inst.fmu
    nvars = len(inst.md.variables)
    kind = c[0]

    def vr(x: int) -> int:  # mostly valid references, sometimes unknown ones
        return x % nvars if x % 7 else (nvars + x % 50 if x % 2 else 2**32 - 1)

    if kind.startswith("set_") and kind not in ("set_state", "set_enum"):
        vrs, values = [vr(x) for x in c[1]], list(c[2])[: len(c[1])]
        vrs = vrs[: len(values)]
        fn = {"set_real": f.setReal, "set_integer": f.setInteger, "set_boolean": f.setBoolean, "set_string": f.setString}[kind]
        inst._call("fmi2" + kind.title().replace("_", ""), fn, vrs, values)
    elif kind == "set_enum":
        enums = [v.value_reference for v in inst.md.variables if v.type == "Enumeration"]
        inst._call("fmi2SetInteger", f.setInteger, [enums[c[1] % len(enums)]], [c[2]])
    elif kind == "get":
        fn = {"Real": f.getReal, "Integer": f.getInteger, "Boolean": f.getBoolean, "String": f.getString}[c[1]]
        inst._call("fmi2Get" + c[1], fn, [vr(x) for x in c[2]])
    elif kind == "do_step":
        tc = clock[0] if c[1] is None else c[1]
        inst.do_step(tc, c[2])
        clock[0] = tc + c[2]
    elif kind == "steps":
        for name, value in t.inputs.items():
            inst.set(name, value)
        for _ in range(c[1]):
            inst.do_step(clock[0], H)
            clock[0] += H
    elif kind == "setup":
        inst._call("fmi2SetupExperiment", f.setupExperiment, None, c[1])
    elif kind == "enter":
        inst._call("fmi2EnterInitializationMode", f.enterInitializationMode)
    elif kind == "exit":
        inst._call("fmi2ExitInitializationMode", f.exitInitializationMode)
    elif kind == "init":
        inst.initialize(0.0)
        clock[0] = 0.0
    elif kind == "get_state":
        pool.append(inst.get_state())
    elif kind == "set_state":
        how = c[1]
        base = pool[c[2] % len(pool)] if pool else t.stepping_state
        blob = {"pool": base, "fresh": t.fresh_state, "other": t.other_state}.get(how) or _mutate(base, how, c[2], c[3], t.native)
        inst.set_state(blob)
        if t.native:  # continue from where the restored state's last step ended
            try:
                clock[0] = inst.fmu.getRealStatus(2)  # fmi2LastSuccessfulTime
            except FMICallException:
                pass
    elif kind == "foreign_pointer" and t.other is not None:  # native: a state pointer of the other FMU's instance
        st = ctypes.c_void_p()
        t.other.raw("fmi2GetFMUstate")(t.other.fmu.component, ctypes.byref(st))
        try:
            status = inst.raw("fmi2SetFMUstate")(f.component, st)
        finally:
            t.other.raw("fmi2FreeFMUstate")(t.other.fmu.component, ctypes.byref(st))
        assert status == 3, f"fmi2SetFMUstate with the other FMU's state pointer returned {status}"
        raise FmiCallError("fmi2SetFMUstate", inst.name, 3, ["the other FMU's state refused"])
    elif kind == "reset":
        inst.reset()
        clock[0] = 0.0
    elif kind == "terminate":
        inst._call("fmi2Terminate", f.terminate)


def _fuzz(t: Target, calls: list[tuple]) -> None:
    inst = t.inst
    inst.reset()
    assert inst.get_state() == t.fresh_state  # after a reset: a new instance
    pool: list[bytes] = []
    clock = [0.0]
    t.counts["examples"] = t.counts.get("examples", 0) + 1
    for c in calls:
        t.counts["calls"] = t.counts.get("calls", 0) + 1
        before = inst.get_state()
        try:
            _run_call(t, c, pool, clock)
        except FMICallException as exc:  # a status fmpy itself raised on (not through our _call)
            assert exc.status != 4, f"fmi2Fatal on {c}"
            raise AssertionError(f"unexpected FMICallException {exc} on {c}") from exc
        except (FmiCallError, ValueError) as exc:  # refused (Discard, Error, logged error, parameter error)
            if isinstance(exc, FmiCallError):
                assert exc.status in (2, 3), f"status {exc.status} on {c}: {exc}"
            if c[0] in ("init", "steps"):  # composite calls: part of them may have been accepted
                continue
            t.counts["refused"] = t.counts.get("refused", 0) + 1
            assert inst.get_state() == before, f"a refused {c[0]} changed the state: {c}\n{exc}"
            continue
        if c[0] == "reset":
            assert inst.get_state() == t.fresh_state
        if c[0] == "set_state":
            t.counts["accepted_restores"] = t.counts.get("accepted_restores", 0) + 1
            again = inst.get_state()
            inst.set_state(again)
            assert inst.get_state() == again, f"restoring an accepted state is not idempotent: {c}"
        if c[0] in ("do_step", "steps"):
            t.counts["accepted_steps"] = t.counts.get("accepted_steps", 0) + 1
            out = inst.fmu.getReal(_real_outputs(inst))
            assert all(math.isfinite(x) for x in out), f"non-finite output after {c}: {out}"
    inst.reset()  # behaves as new
    assert inst.get_state() == t.fresh_state
    assert _init_and_step(inst, t.inputs) == t.fresh_outputs


#: A sequence: optionally started by "initialise with the defaults and step", then random calls.
sequences = st.tuples(st.booleans(), st.lists(call, min_size=1, max_size=MAX_CALLS)).map(
    lambda x: ([("init",), ("steps", 2)] if x[0] else []) + x[1])

FUZZ_SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None,
                         suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                                HealthCheck.data_too_large])  # fmt: skip


@pytest.mark.parametrize("which", ["controller", "plant", "native_controller", "native_plant"])
def test_random_fmi_call_sequences(targets, which):
    t = targets(which)

    @seed({"controller": 11, "plant": 12, "native_controller": 13, "native_plant": 14}[which])  # a stream per FMU
    @FUZZ_SETTINGS
    @given(calls=sequences)
    def run(calls: list[tuple]) -> None:
        _fuzz(t, calls)

    run()
    assert t.counts["examples"] >= EXAMPLES and t.counts.get("accepted_steps", 0) > 0 and t.counts.get("refused", 0) > 0
