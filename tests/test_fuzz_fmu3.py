"""Hypothesis fuzzing of the native FMI 3.0 FMUs' C API (issue 21): random sequences of FMI 3.0 calls
through ctypes (tests/fmi3_native.py), the FMI 2.0 suite's model (tests/test_fuzz_fmu.py: its value
strategies, blob mutations and settings are shared).

Each example resets one long-lived instance (``fmi3Reset``) and makes up to ``MAX_CALLS`` random
calls: get/set of every FMI 3.0 type with random value references (valid, unknown, `time`,
`n_joints`) and random ``nValues`` (mostly the right count), values (NaN, inf, huge, out of range),
``fmi3DoStep`` with random points and sizes, Configuration Mode, enter/exit initialisation,
terminate, reset, get/set/serialize/deserialize of states (earlier ones, the other FMU's, the FMI
2.0 instance's, mutated), a state pointer of the other FMU, and the functions the FMU does not provide.

Invariants after every call: the status is fmi3OK, fmi3Discard or fmi3Error (never fmi3Fatal, never
a crash); a non-OK status logged a message with that status, and no message names an FMI 2.0
function or state; a refused call leaves the serialized state byte-identical; an accepted
fmi3SetFMUState round-trips; after an accepted step every Float64 output is finite; after fmi3Reset
the state is a new instance's.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, seed
from hypothesis import strategies as st

from fmi3_native import DISCARD, ERROR, FMI2_WORDS, OK, Fmu3, Instance3
from riapc.fmi.calls import FmuInstance
from test_fuzz_fmu import EXAMPLES, FUZZ_SETTINGS, MAX_CALLS, _mutate, floats, ints, texts
from test_native_fmu3 import UNSUPPORTED

pytestmark = [pytest.mark.fuzz, pytest.mark.fmu]
H = 1e-3
KINDS = ["Float64", "Int32", "Int64", "UInt64", "Boolean", "String"]

values = {
    "Float64": floats, "Int32": ints, "Int64": st.one_of(ints, st.integers(-(2**63), 2**63 - 1)),
    "UInt64": st.one_of(st.sampled_from([6, 7, 0, 2**64 - 1]), st.integers(0, 2**64 - 1)), "Boolean": st.booleans(), "String": texts,
}  # fmt: skip
call = st.one_of(
    *[st.tuples(st.just("set"), st.just(k), st.lists(st.integers(0, 10**9), min_size=1, max_size=3), st.lists(values[k], min_size=1,
                max_size=14), st.booleans()) for k in KINDS],
    st.tuples(st.just("get"), st.sampled_from(KINDS), st.lists(st.integers(0, 10**9), min_size=0, max_size=4), st.integers(-2, 2)),
    st.tuples(st.just("do_step"), st.one_of(st.just(None), floats), st.one_of(st.just(H), st.just(H), floats)),
    st.tuples(st.just("steps"), st.integers(1, 5)),
    st.tuples(st.just("enter"), st.one_of(st.just(0.0), floats)),
    st.tuples(st.just("exit")), st.tuples(st.just("init")), st.tuples(st.just("init")),
    st.tuples(st.just("config")), st.tuples(st.just("exit_config")),
    st.tuples(st.just("get_state")),
    st.tuples(st.just("set_state"), st.sampled_from(["pool", "fresh", "other", "fmi2", "flip", "truncate", "random", "native", "empty"]),
              st.integers(0, 10**9), st.integers(0, 10**9)),
    st.tuples(st.just("set_state"), st.sampled_from(["pool", "fresh"]), st.integers(0, 10**9), st.integers(0, 10**9)),
    st.tuples(st.just("get_state")),
    st.tuples(st.just("foreign_pointer")),
    st.tuples(st.just("unsupported"), st.sampled_from(sorted(UNSUPPORTED))),
    st.tuples(st.just("reset")), st.tuples(st.just("terminate")),
)  # fmt: skip
sequences = st.tuples(st.booleans(), st.lists(call, min_size=1, max_size=MAX_CALLS)).map(
    lambda x: ([("init",), ("steps", 2)] if x[0] else []) + x[1])


@dataclass
class Target3:
    inst: Instance3
    other: Instance3
    fresh_state: bytes
    other_state: bytes
    fmi2_state: bytes
    vrs: list[int]
    outputs: list[str]
    counts: dict = field(default_factory=dict)


@pytest.fixture(scope="module")
def targets3(native3: tuple[Path, Path], native: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("fuzz3")
    fmus = Fmu3(native3[0], d / "c"), Fmu3(native3[1], d / "p")
    made = {}
    for k, name in enumerate(("native_controller", "native_plant")):
        inst, other = fmus[k].instantiate(name), fmus[1 - k].instantiate("other")
        other.init(0.0)
        with FmuInstance(native[k], "fmi2") as i2:
            i2.initialize(0.0)
            fmi2_state = i2.get_state()
        outs = [v.name for v in fmus[k].vars.values() if v.causality == "output" and v.kind == "Float64"]
        vrs = sorted(v.vr for v in fmus[k].vars.values())
        made[name] = Target3(inst, other, inst.serialize(), other.serialize(), fmi2_state, vrs, outs)
    yield made
    for t in made.values():
        t.inst.free()
        t.other.free()


def _status(inst: Instance3, before: int, st: int, c: tuple) -> int:
    """The invariants of one FMI call's status and messages; returns the status."""
    assert st in (OK, DISCARD, ERROR), f"status {st} on {c}"
    new = inst.messages[before:]
    assert not [m for m in new if FMI2_WORDS.search(m[2])], new
    if st != OK:
        assert any(m[0] == st for m in new), f"status {st} without a message on {c}"
    return st


def _run_call(t: Target3, c: tuple, pool: list[bytes], clock: list[float]) -> int:
    """Make one call; the worst status of the FMI calls it made."""
    inst = t.inst
    kind = c[0]
    vars_ = inst.fmu.vars

    def vr(x: int) -> int:  # mostly this FMU's value references, sometimes unknown ones
        return t.vrs[x % len(t.vrs)] if x % 7 else (10_000 + x % 50 if x % 2 else 2**32 - 1)

    if kind == "set":
        vrs = [vr(x) for x in c[2]]
        vals = list(c[3])
        if c[4]:  # the right number of values
            n = sum(next((v.size for v in vars_.values() if v.vr == r), 1) for r in vrs)
            vals = (vals * n)[:n]
        return inst.set_raw(c[1], vrs, vals)
    if kind == "get":
        vrs = [vr(x) for x in c[2]]
        n = max(0, sum(next((v.size for v in vars_.values() if v.vr == r), 1) for r in vrs) + (c[3] if abs(c[3]) == 2 else 0))
        return inst.get_raw(c[1], vrs, n)[0]
    if kind == "do_step":
        tc = clock[0] if c[1] is None else c[1]
        st, last, flags = inst.do_step(tc, c[2])
        if st in (OK, DISCARD):  # (after fmi3Error the out-arguments are undefined)
            assert flags == (False, False, False), flags
        if st == OK:
            assert last == tc + c[2]
            clock[0] = last
        return st
    if kind == "steps":
        worst = OK
        for _ in range(c[1]):
            st, last, _ = inst.do_step(clock[0], H)
            worst = max(worst, st)
            if st == OK:
                clock[0] = last
        return worst
    if kind == "enter":
        st = inst.enter_init(c[1])
        if st == OK:
            clock[0] = c[1]
        return st
    if kind == "exit":
        return inst.raw("fmi3ExitInitializationMode")
    if kind == "init":
        st = inst.enter_init(0.0)
        if st == OK:
            clock[0] = 0.0
            st = max(st, inst.raw("fmi3ExitInitializationMode"))
        return st
    if kind == "config":
        return inst.raw("fmi3EnterConfigurationMode")
    if kind == "exit_config":
        return inst.raw("fmi3ExitConfigurationMode")
    if kind == "get_state":
        pool.append(inst.serialize())
        return OK
    if kind == "set_state":
        how = c[1]
        base = pool[c[2] % len(pool)] if pool else t.fresh_state
        blob = {"pool": base, "fresh": t.fresh_state, "other": t.other_state, "fmi2": t.fmi2_state}.get(how)
        if blob is None:
            blob = _mutate(base, "flip" if how == "native" else how, c[2], c[3], native=how == "native")
        st, s = inst.deserialize(blob)
        if st != OK:
            return st
        try:
            st = inst.raw("fmi3SetFMUState", s)
        finally:
            inst.raw("fmi3FreeFMUState", ctypes.byref(s))
        if st == OK:
            clock[0] = inst.get("time") if inst.get_raw("Float64", [vars_["time"].vr], 1)[0] == OK else clock[0]
        return st
    if kind == "foreign_pointer":
        s = t.other.get_state()
        try:
            st = inst.raw("fmi3SetFMUState", s)
        finally:
            t.other.raw("fmi3FreeFMUState", ctypes.byref(s))
        assert st == ERROR, f"fmi3SetFMUState with the other FMU's state pointer returned {st}"
        return st
    if kind == "unsupported":
        st = inst.raw(c[1], *([None] * 9))
        assert st == ERROR, c
        return st
    if kind == "reset":
        clock[0] = 0.0
        return inst.raw("fmi3Reset")
    if kind == "terminate":
        return inst.raw("fmi3Terminate")
    raise AssertionError(kind)


def _fuzz(t: Target3, calls: list[tuple]) -> None:
    inst = t.inst
    assert inst.raw("fmi3Reset") == OK
    assert inst.serialize() == t.fresh_state  # after a reset: a new instance
    pool: list[bytes] = []
    clock = [0.0]
    t.counts["examples"] = t.counts.get("examples", 0) + 1
    for c in calls:
        t.counts["calls"] = t.counts.get("calls", 0) + 1
        before, n_msgs = inst.serialize(), len(inst.messages)
        st = _status(inst, n_msgs, _run_call(t, c, pool, clock), c)
        if st != OK:
            if c[0] in ("init", "steps"):  # composite: part of it may have been accepted
                continue
            t.counts["refused"] = t.counts.get("refused", 0) + 1
            assert inst.serialize() == before, f"a refused {c[0]} changed the state: {c}\n{inst.messages[n_msgs:]}"
            continue
        if c[0] == "reset":
            assert inst.serialize() == t.fresh_state
        if c[0] == "set_state":
            t.counts["accepted_restores"] = t.counts.get("accepted_restores", 0) + 1
            again = inst.serialize()
            st2, s = inst.deserialize(again)
            assert st2 == OK and inst.raw("fmi3SetFMUState", s) == OK and inst.raw("fmi3FreeFMUState", ctypes.byref(s)) == OK
            assert inst.serialize() == again, f"restoring an accepted state is not idempotent: {c}"
        if c[0] in ("do_step", "steps"):
            t.counts["accepted_steps"] = t.counts.get("accepted_steps", 0) + 1
            for name in t.outputs:
                assert np.all(np.isfinite(inst.get(name))), f"non-finite {name} after {c}"
    del inst.messages[:]  # (checked call by call above)
    assert inst.raw("fmi3Reset") == OK and inst.serialize() == t.fresh_state


@pytest.mark.parametrize("which", ["native_controller", "native_plant"])
def test_random_fmi3_call_sequences(targets3, which):
    t = targets3[which]

    @seed({"native_controller": 23, "native_plant": 24}[which])
    @FUZZ_SETTINGS
    @given(calls=sequences)
    def run(calls: list[tuple]) -> None:
        _fuzz(t, calls)

    run()
    assert t.counts["examples"] >= EXAMPLES and t.counts.get("accepted_steps", 0) > 0 and t.counts.get("refused", 0) > 0
    assert t.counts.get("accepted_restores", 0) > 0
    print(f"\n{which}: {t.counts}")
