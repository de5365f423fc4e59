"""riapc.fmi.slave.TableSlave's per-step fast paths (issue 22: the slaves' per-step Python) give exactly what
the plain, checked paths give: the same values for every fmi2Get* call, the same refusal message for every
input check, and the controller slave the same output checks."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pythonfmu")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "fmu_src"))
from puma560_plant_slave import PUMA560Plant  # noqa: E402
from riapc_controller_slave import RIAPCController  # noqa: E402


def _plain_get(slave, type_, vrs):
    """The getters one by one (what _get did before its fast path)."""
    getters = slave._getters[type_]
    return [getters[vr]() for vr in vrs]


@pytest.mark.parametrize("cls", [PUMA560Plant, RIAPCController])
def test_get_fast_path_equals_the_getters(cls) -> None:
    """Random value-reference lists (runs, shuffles, repeats) of each type: the same values and types; lists
    with an unknown vr or one of another type still take the checked path (defaults and a logged refusal)."""
    s = cls(instance_name="x")
    rng = np.random.default_rng(7)
    for arr in s._store.values():  # distinct values everywhere
        if arr.dtype == float:
            arr[:] = rng.normal(size=arr.size)
        elif arr.dtype == bool:
            arr[:] = rng.integers(0, 2, arr.size).astype(bool)
        elif arr.dtype == np.int64:
            arr[:] = rng.integers(-5, 5, arr.size)
    for type_ in ("Real", "Integer", "Boolean"):
        ours = [vr for vr, (_, var, _, _) in enumerate(s._spec) if var.type == type_]
        cases = [ours, ours[::-1], ours[:1], ours[:1] * 3] + [list(rng.choice(ours, rng.integers(1, 12))) for _ in range(30)]
        for vrs in cases:
            vrs = [int(v) for v in vrs]
            got = s._get(type_, vrs)
            want = _plain_get(s, type_, vrs)
            assert got == want and [type(g) for g in got] == [type(w) for w in want], (type_, vrs)
        other = next(vr for vr, (_, var, _, _) in enumerate(s._spec) if var.type != type_)
        logged: list[str] = []
        s._log = lambda msg, status="error": logged.append(msg)  # type: ignore[method-assign]
        assert s._get(type_, [ours[0], other, 10**6]) == [_plain_get(s, type_, [ours[0]])[0], *[{"Real": 0.0, "Integer": 0, "Boolean": False}[type_]] * 2]
        assert len(logged) == 2 and "refused" in logged[0]


def _plain_set_real(slave, vrs, values):
    """set_real element by element (what its hot path did before the runs)."""
    for vr, v in zip(vrs, values):
        arr, i = slave._real_inputs[vr]
        arr[i] = v


@pytest.mark.parametrize("cls", [PUMA560Plant, RIAPCController])
def test_set_real_runs_write_what_the_element_loop_writes(cls) -> None:
    """Random lists of Real inputs (runs, shuffles, repeats: the last value wins): the store ends as the
    element-by-element writes leave it; a list with a parameter or an unknown vr, or a wrong count of values,
    still takes the checked path (nothing written, a logged refusal)."""
    a, b = cls(instance_name="a"), cls(instance_name="b")
    rng = np.random.default_rng(11)
    ours = sorted(a._real_inputs)
    cases = [ours, ours[::-1], ours[:1], ours[:1] * 3, ours[2:5] + ours[:3]]
    cases += [[int(v) for v in rng.choice(ours, rng.integers(1, 2 * len(ours)))] for _ in range(40)]
    for vrs in cases:
        values = rng.normal(size=len(vrs)).tolist()
        a.set_real(vrs, values)
        _plain_set_real(b, vrs, values)
        assert all(np.array_equal(a._store[k], b._store[k]) for k in a._store), vrs
    param = next(vr for vr, (_, var, _, _) in enumerate(a._spec) if var.type == "Real" and var.causality == "parameter")
    logged: list[str] = []
    a._log = lambda msg, status="error": logged.append(msg)  # type: ignore[method-assign]
    before = {k: v.copy() for k, v in a._store.items()}
    a.set_real([ours[0], 10**6], [1.0, 2.0])  # unknown vr: refused, nothing written
    a.set_real([ours[0], ours[1]], [1.0])  # a value short: refused
    a._phase = "step"
    a.set_real([ours[0], param], [3.0, 4.0])  # a fixed parameter after initialisation: refused
    assert all(np.array_equal(a._store[k], before[k]) for k in a._store) and len(logged) == 3


def test_input_check_fast_path_gives_the_plain_message() -> None:
    """Every input value class (finite within the scale, at the scale, past it, +-inf, NaN) on a random joint:
    _check_inputs says None exactly when the plain loop finds nothing, else the plain loop's message."""
    s = RIAPCController(instance_name="c")
    names = ("q", "qd", "q_ref", "qd_ref", "qdd_ref")
    rng = np.random.default_rng(3)
    for _ in range(300):
        for name in names:
            high = s.INTERFACE[name].high
            s._store[name][:] = rng.uniform(-1, 1, 6) * (high or 10.0)
        name = names[rng.integers(len(names))]
        high = s.INTERFACE[name].high or 1e300
        bad = [0.5 * high, high, -high, math.nextafter(high, math.inf), 2 * high, math.inf, -math.inf, math.nan]
        s._store[name][rng.integers(6)] = bad[rng.integers(len(bad))]
        for sel in (names, names[:2]):
            assert s._check_inputs(sel, 1.5) == s._input_message(sel, 1.5)
    s._store["q"][:] = 0.0
    s._store["q"][2] = math.nan
    assert s._check_inputs(("q",), 2.0) == "input q[3] = nan at t = 2.0 is not finite; step discarded"


def test_the_timing_script_runs() -> None:
    """tests/slave_timing.py (the per-step measurement of docs/fmu.md) on a few steps: every figure is there."""
    from riapc.control import native

    if not native.available():
        pytest.skip("riapc._native is not built")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import slave_timing

    r = slave_timing.slave_step_times("riapc", steps=20)
    assert set(r) == {"controller", "plant"}
    for row in r.values():
        assert row["whole_median_us"] >= row["python_median_us"] and row["compiled_median_us"] > 0.0
    assert set(slave_timing.plant_step_cost(blocks=2, per_block=3)) == {"step_us", "publish_us", "publish_without_ee_us"}
