"""Refused restores (issue 11 item 1): a well-formed JSON state with wrong content is refused whole.

Through fmpy (riapc.fmi.calls.FmuInstance): ``fmi2DeSerializeFMUstate`` + ``fmi2SetFMUstate`` of a
mutated blob must log an error naming the field (the master raises FmiCallError), leave the
instance's serialized state byte-identical and the instance usable.
"""

from __future__ import annotations

import copy
import json
from typing import Any, Callable

import numpy as np
import pytest

from riapc.fmi import interfaces, slave
from riapc.fmi.cosim import CoSimulation, FmiCallError, FmuInstance
from riapc.model import trajectory

H = 1e-3


def _blob(d: Any) -> bytes:
    """A well-formed serialized state (header + digest) of ``d``: only its content is wrong."""
    return slave.encode_state(d)


def _load(blob: bytes) -> Any:
    return json.loads(blob.partition(b"\n")[2])


def _drive_controller(inst: FmuInstance, k0: int, n: int) -> list[np.ndarray]:
    ref = trajectory.default_reference()
    out = []
    for k in range(k0, k0 + n):
        inst.set("q", ref.q[k] + 0.02)
        inst.set("qd", ref.qd[k])
        inst.do_step(k * H, H)
        out.append(np.append(inst.get("tau"), inst.get("rho")))
    return out


def _drive_plant(inst: FmuInstance, n: int) -> list[np.ndarray]:
    out = []
    for k in range(n):
        inst.set("tau", [0.0, 40.0, 5.0, 0.0, 0.5, 0.0])
        inst.do_step(k * H, H)
        out.append(inst.get("q"))
    return out


@pytest.fixture()
def ctrl(controller_fmu, tmp_path):
    inst = FmuInstance(controller_fmu, "ctrl", tmp_path / "c")
    inst.initialize(1.0, {"controller": "riapc", "rho_start": 1.0})
    _drive_controller(inst, 1000, 5)
    yield inst
    inst.close()


@pytest.fixture()
def plant(plant_fmu, tmp_path):
    inst = FmuInstance(plant_fmu, "plant_s", tmp_path / "p")
    inst.initialize(0.0, {"dist1_time": 0.002, "dist1_size": [0.0, 0.01, 0.0, 0.0, 0.0, 0.0]})
    _drive_plant(inst, 5)
    yield inst
    inst.close()


def _lq_state(controller_fmu, tmp_path) -> dict:
    other = FmuInstance(controller_fmu, "lq", tmp_path / "lq")
    try:
        other.initialize(1.0, {"controller": "lq"})
        _drive_controller(other, 1000, 3)
        return _load(other.get_state())
    finally:
        other.close()


def _set(d: dict, path: tuple, value: Any) -> dict:
    d = copy.deepcopy(d)
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return d


def _drop(d: dict, path: tuple) -> dict:
    d = copy.deepcopy(d)
    node = d
    for p in path[:-1]:
        node = node[p]
    del node[path[-1]]
    return d


CONTROLLER_CASES: list[tuple[str, Callable[[dict, dict, dict], Any], str]] = [
    ("null", lambda d, p, lq: None, "expected a JSON object"),
    ("list", lambda d, p, lq: [1, 2], "expected a JSON object"),
    ("empty object", lambda d, p, lq: {}, "not a state of RIAPCController"),
    ("the plant's state", lambda d, p, lq: p, "not a state of RIAPCController"),
    ("format", lambda d, p, lq: _set(d, ("format",), 2), "format"),
    ("unknown field", lambda d, p, lq: _set(d, ("extra",), 1), "unknown ['extra']"),
    ("missing field", lambda d, p, lq: _drop(d, ("start_time",)), "missing ['start_time']"),
    ("start_time NaN", lambda d, p, lq: _set(d, ("start_time",), float("nan")), "start_time"),
    ("values null", lambda d, p, lq: _set(d, ("values",), None), "values"),
    ("value missing", lambda d, p, lq: _drop(d, ("values", "tau[3]")), "tau[3]"),
    ("unknown value", lambda d, p, lq: _set(d, ("values", "tau[7]"), 0.0), "tau[7]"),
    ("Real as string", lambda d, p, lq: _set(d, ("values", "epsilon"), "1.0"), "epsilon"),
    ("Boolean as int", lambda d, p, lq: _set(d, ("values", "lookahead"), 1), "lookahead"),
    ("invalid parameter", lambda d, p, lq: _set(d, ("values", "horizon"), 0), "horizon"),
    ("unknown controller", lambda d, p, lq: _set(d, ("values", "controller"), 99), "controller"),
    ("state null, initialised", lambda d, p, lq: _set(d, ("controller_state",), None), "controller_state"),
    ("state of another kind", lambda d, p, lq: _set(d, ("controller_state",), lq["controller_state"]), "shape"),
    ("another kind's whole blob with this kind", lambda d, p, lq: _set(lq, ("values", "controller"), interfaces.CONTROLLER["controller"].item_value("riapc")),
     "shape"),
    ("unknown state field", lambda d, p, lq: _set(d, ("controller_state", "extra"), 1), "extra"),
    ("missing state field", lambda d, p, lq: _drop(d, ("controller_state", "rho")), "rho"),
    ("NaN in A", lambda d, p, lq: _set(d, ("controller_state", "A", "__ndarray__", 3), float("nan")), "controller_state.A"),
    ("wrong dtype", lambda d, p, lq: _set(d, ("controller_state", "K", "dtype"), "int64"), "dtype"),
    ("short array", lambda d, p, lq: _set(d, ("controller_state", "B", "__ndarray__"), [0.0]), "controller_state.B"),
    ("negative rho", lambda d, p, lq: _set(d, ("controller_state", "rho"), -1.0), "rho"),
    ("alpha past 1", lambda d, p, lq: _set(d, ("controller_state", "alpha"), 2.0), "alpha"),
    ("steps as float", lambda d, p, lq: _set(d, ("controller_state", "steps"), 1.5), "steps"),
    ("lone surrogate string", lambda d, p, lq: _set(d, ("values", "robust_surface"), "\udc80"), "robust_surface"),
]


@pytest.mark.parametrize("name, mutate, needle", CONTROLLER_CASES, ids=[c[0] for c in CONTROLLER_CASES])
def test_controller_refuses_wrong_content_and_stays_as_it_was(ctrl, plant, controller_fmu, tmp_path, name, mutate, needle):
    before = ctrl.get_state()
    good = _load(before)
    bad = mutate(good, _load(plant.get_state()), _lq_state(controller_fmu, tmp_path) if "kind" in name else {})
    with pytest.raises(FmiCallError, match="fmi2SetFMUstate logged an error") as err:
        ctrl.set_state(_blob(bad))
    assert needle in str(err.value) and "unchanged" in str(err.value), str(err.value)
    assert err.value.status == 3 and err.value.logged
    assert ctrl.get_state() == before  # byte-identical
    # still usable, and it continues exactly as an untouched copy restored from the same state
    twin = FmuInstance(controller_fmu, "twin", tmp_path / "t")
    try:
        twin.initialize(0.0)
        twin.set_state(before)
        for a, b in zip(_drive_controller(ctrl, 1005, 4), _drive_controller(twin, 1005, 4)):
            np.testing.assert_array_equal(a, b)
    finally:
        twin.close()


PLANT_CASES: list[tuple[str, Callable[[dict, dict], Any], str]] = [
    ("null", lambda d, c: None, "expected a JSON object"),
    ("the controller's state", lambda d, c: c, "not a state of PUMA560Plant"),
    ("NaN position", lambda d, c: _set(d, ("plant", "q", 2), float("nan")), "plant.q[2]"),
    ("inf velocity", lambda d, c: _set(d, ("plant", "v", 0), float("inf")), "plant.v[0]"),
    ("short q", lambda d, c: _set(d, ("plant", "q"), [0.0] * 5), "plant.q"),
    ("fired of another plant", lambda d, c: _set(d, ("plant", "fired"), []), "fired"),
    ("saturated as int", lambda d, c: _set(d, ("plant", "saturated"), 0), "saturated"),
    ("unknown plant field", lambda d, c: _set(d, ("plant", "a"), 0.0), "unknown ['a']"),
    ("t as string", lambda d, c: _set(d, ("plant", "t"), "0"), "plant.t"),
    ("impossible parameter", lambda d, c: _set(d, ("values", "tau_max[2]"), -1.0), "tau_max[2]"),
    ("unknown kind", lambda d, c: _set(d, ("values", "dist_kind"), 99), "dist_kind"),
    ("plant null, initialised", lambda d, c: _set(d, ("plant",), None), "plant"),
]


@pytest.mark.parametrize("name, mutate, needle", PLANT_CASES, ids=[c[0] for c in PLANT_CASES])
def test_plant_refuses_wrong_content_and_stays_as_it_was(plant, ctrl, plant_fmu, tmp_path, name, mutate, needle):
    before = plant.get_state()
    bad = mutate(_load(before), _load(ctrl.get_state()))
    with pytest.raises(FmiCallError, match="fmi2SetFMUstate logged an error") as err:
        plant.set_state(_blob(bad))
    assert needle in str(err.value), str(err.value)
    assert plant.get_state() == before
    twin = FmuInstance(plant_fmu, "twin_p", tmp_path / "tp")
    try:
        twin.initialize(0.0)
        twin.set_state(before)
        for a, b in zip(_drive_plant(plant, 5), _drive_plant(twin, 5)):
            np.testing.assert_array_equal(a, b)
    finally:
        twin.close()


def test_good_blob_into_another_instance_with_other_parameters(ctrl, controller_fmu, tmp_path):
    """The parameters travel with the state: a fresh instance with other parameters takes it whole."""
    blob = ctrl.get_state()
    other = FmuInstance(controller_fmu, "other", tmp_path / "o")
    try:
        other.initialize(0.0, {"controller": "lq", "horizon": 3})
        other.set_state(blob)
        assert other.get_state() == blob and other.get("controller") == "riapc" and other.get("rho_start") == 1.0
    finally:
        other.close()


def test_cosimulation_restore_is_all_or_nothing(controller_fmu, plant_fmu, reference_start):
    t0, params = reference_start
    with CoSimulation(controller_fmu, plant_fmu, h=H) as cs:
        cs.start(t0, {}, params)
        cs.advance(t0 + 0.01, progress=False)
        good = cs.save()
        cs.advance(t0 + 0.02, progress=False)
        now = cs.save()
        bad = dict(good, plant=_blob(_set(_load(good["plant"]), ("plant", "q", 0), float("nan"))))
        with pytest.raises(FmiCallError, match=r"(?s)plant: fmi2SetFMUstate logged an error.*plant.q\[0\]"):
            cs.restore(bad)
        assert cs.save() == now  # the controller was put back, the master's time too
        with pytest.raises(FmiCallError, match="not a state of RIAPCController"):
            cs.restore(dict(good, controller=good["plant"]))
        assert cs.save() == now
        cs.restore(good)
        assert cs.save() == good
