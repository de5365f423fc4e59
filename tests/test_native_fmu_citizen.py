"""The native FMUs as FMI citizens (issue 13, point 3): state, instances, reset, refusals, resources.

Every refusal returns fmi2Discard (a step) or fmi2Error (a call) with a message that names the
variable or the call, never fmi2Fatal, and the instance stays usable.
"""

from __future__ import annotations

import ctypes
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from riapc.errors import FmuBuildError
from riapc.fmi import native_build
from riapc.fmi.calls import FmiCallError, FmuInstance

pytestmark = pytest.mark.fmu
OK, DISCARD, ERROR = 0, 2, 3
H = 0.001


def _ref():
    from riapc.model import trajectory

    return trajectory.default_reference("puma560", h=H)


def _raw_status(inst: FmuInstance, fname: str, *args) -> int:
    return int(inst.raw(fname)(inst.fmu.component, *args))


def _last(inst: FmuInstance) -> str:
    assert inst.messages, "the FMU logged nothing"
    return inst.messages[-1][1]


def _set_reals(inst: FmuInstance, name: str, values) -> int:
    names = inst.names(name)
    vr = (ctypes.c_uint * len(names))(*[inst.variables[n].value_reference for n in names])
    val = (ctypes.c_double * len(names))(*map(float, values))
    return _raw_status(inst, "fmi2SetReal", vr, len(names), val)


def _step(inst: FmuInstance, t: float, h: float = H) -> int:
    return _raw_status(inst, "fmi2DoStep", ctypes.c_double(t), ctypes.c_double(h), 1)


def _loop(c: FmuInstance, p: FmuInstance, t0: float, steps: int) -> np.ndarray:
    """Sequential closed loop; rows [q_true, tau]."""
    out = []
    for k in range(steps):
        t = t0 + k * H
        c.set("q", p.get("q"))
        c.set("qd", p.get("qd"))
        c.do_step(t, H)
        tau = c.get("tau")
        p.set("tau", tau)
        p.do_step(t, H)
        out.append(np.concatenate([p.get("q_true"), tau]))
    return np.array(out)


def _start(c: FmuInstance, p: FmuInstance, t0: float = 4.7, plant: dict | None = None) -> None:
    r = _ref()
    k = r.index(t0)
    c.initialize(t0, {"controller": "riapc"})
    params = {"q_start": r.q[k].tolist(), "qd_start": r.qd[k].tolist(), "dist_kind": "sensor_offset",
              "dist1_size": [0.0, 0.2, 0.2, 0.0, 0.0, 0.0], "dist_duration": 0.5, "mass_scale": 1.1, "payload_mass": 0.25}
    params.update(plant or {})
    p.initialize(t0, params)


def test_state_roundtrip_is_bit_exact(native: tuple[Path, Path]) -> None:
    """get/set FMU state and serialise/deserialise (also into other instances): the same continuation to the bit."""
    with FmuInstance(native[0], "c") as c, FmuInstance(native[1], "p") as p:
        _start(c, p)
        _loop(c, p, 4.7, 60)
        sc, sp = c.get_state(), p.get_state()
        first = _loop(c, p, 4.76, 120)  # crosses the disturbance at 4.8 s
        c.set_state(sc)
        p.set_state(sp)
        again = _loop(c, p, 4.76, 120)
        assert np.array_equal(first, again)
    with FmuInstance(native[0], "c2") as c2, FmuInstance(native[1], "p2") as p2:
        _start(c2, p2, plant={"mass_scale": 1.0})  # other parameters: the state brings its own
        c2.set_state(sc)
        p2.set_state(sp)
        assert np.array_equal(_loop(c2, p2, 4.76, 120), first)


def test_several_instances_and_reset(native: tuple[Path, Path]) -> None:
    with FmuInstance(native[0], "a") as a, FmuInstance(native[1], "pa") as pa, \
            FmuInstance(native[0], "b") as b, FmuInstance(native[1], "pb") as pb:  # fmt: skip
        _start(a, pa)
        _start(b, pb)
        ra = []
        rb = []
        for k in range(50):  # interleaved: no shared state between instances
            ra.append(_loop(a, pa, 4.7 + 2 * k * H, 1))
            rb.append(_loop(b, pb, 4.7 + 2 * k * H, 1))
            ra.append(_loop(a, pa, 4.7 + (2 * k + 1) * H, 1))
            rb.append(_loop(b, pb, 4.7 + (2 * k + 1) * H, 1))
        assert np.array_equal(np.vstack(ra), np.vstack(rb))
        a.reset()
        pa.reset()
        _start(a, pa)
        assert np.array_equal(_loop(a, pa, 4.7, 100), np.vstack(ra))


def test_bad_inputs_are_discarded_by_name_and_the_instance_stays_usable(native: tuple[Path, Path]) -> None:
    with FmuInstance(native[0], "c") as c, FmuInstance(native[1], "p") as p:
        _start(c, p)
        q, qd = p.get("q"), p.get("qd")
        c.set("qd", qd)
        for bad, word in ((np.nan, "not finite"), (np.inf, "not finite"), (-np.inf, "not finite"), (1e9, "exceeds")):
            x = q.copy()
            x[1] = bad
            assert _set_reals(c, "q", x) == OK
            assert _step(c, 4.7) == DISCARD
            assert "q[2]" in _last(c) and word in _last(c)
        c.set("q", q)
        fresh = c.get_state()
        for huge in (1e10, 1e30, 1e200):  # finite, no table scale: the core fails or diverges, named and undone
            c.set("qd", np.full(6, huge))
            assert _step(c, 4.7) == DISCARD and "qd[" in _last(c), _last(c)
        c.set("qd", qd)
        assert c.get_state() == fresh  # the refused steps left the controller and its outputs as they were
        assert _step(c, 4.7, 0.002) == DISCARD and "communicationStepSize" in _last(c) and "sample_time" in _last(c)
        assert _step(c, 4.7) == OK
        for bad in (np.nan, 1e7):
            assert _set_reals(p, "tau", [0.0, bad, 0, 0, 0, 0]) == OK
            assert _step(p, 4.7) == DISCARD and "tau[2]" in _last(p)
        p.set("tau", c.get("tau"))
        for h in (0.0, -1e-3, np.nan, 100.0):
            assert _step(p, 4.7, h) == DISCARD and ("communicationStepSize" in _last(p) or "h: step" in _last(p))
        for h, why in ((np.inf, "= inf is not finite;"), (-np.inf, "= -inf is not finite;"), (np.nan, "= nan is not finite;"),
                       (0.0, "= 0 must be > 0;"), (-1e-3, "= -0.001 must be > 0;")):  # fmt: skip
            assert _step(p, 4.7, h) == DISCARD and f"communicationStepSize {why} step discarded" in _last(p), _last(p)
        assert _step(p, 4.7) == OK
        assert np.all(np.isfinite(p.get("q_true")))


def test_wrong_calls_return_error_naming_the_call(native: tuple[Path, Path]) -> None:
    with FmuInstance(native[0], "c") as c:
        assert _step(c, 0.0) == ERROR and "fmi2DoStep" in _last(c) and "not allowed" in _last(c)
        assert _raw_status(c, "fmi2ExitInitializationMode") == ERROR
        c.initialize(0.0)
        assert _raw_status(c, "fmi2EnterInitializationMode") == ERROR
        assert _set_reals(c, "tau", [1.0] * 6) == ERROR and "tau[1] is an output" in _last(c)
        assert _set_reals(c, "tau_max", [1.0] * 6) == ERROR and "tau_max[1]" in _last(c) and "fixed" in _last(c)
        vr = (ctypes.c_uint * 1)(99999)
        val = (ctypes.c_double * 1)(0.0)
        assert _raw_status(c, "fmi2SetReal", vr, 1, val) == ERROR and "99999" in _last(c)
        horizon = (ctypes.c_uint * 1)(c.variables["horizon"].value_reference)
        assert _raw_status(c, "fmi2GetReal", horizon, 1, val) == ERROR and "horizon" in _last(c) and "is an Integer, not a Real" in _last(c)
        assert _raw_status(c, "fmi2SetupExperiment", 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 0, ctypes.c_double(0.0)) == ERROR
        c.do_step(0.0, H)  # still usable
        bad = (ctypes.c_char * 16)(*b"not a state 1234")
        st = ctypes.c_void_p()
        assert _raw_status(c, "fmi2DeSerializeFMUstate", bad, 16, ctypes.byref(st)) == ERROR
        c.do_step(H, H)


def test_bad_parameters_error_by_name_then_fixable(native: tuple[Path, Path]) -> None:
    cases = [
        ("c", {"tau_max": [75.0, -1.0, 11.0, 8.0, 8.0, 8.0]}, "tau_max[2]"),
        ("c", {"horizon": 0}, "horizon"),
        ("c", {"controller": 0}, "controller = 0: expected one of lq (1)"),  # an Integer past the items
        ("c", {"epsilon": float("nan")}, "epsilon"),
        ("c", {"sample_time": 0.002}, "sample_time"),
        ("c", {"discretization": 3}, "discretization = 3: expected one of euler (1), zoh (2)"),
        ("c", {"interpolation": 3}, "interpolation = 3: expected one of lm (1)"),  # lmt: the numpy core's, not an item here
        ("p", {"mass_scale": 1e6}, "mass_scale"),
        ("p", {"payload_mass": -1.0}, "payload_mass"),
        ("p", {"substeps": 10**6}, "substeps"),
        ("p", {"dist_kind": 9}, "dist_kind = 9: expected one of position_jump (1)"),
        ("p", {"q_start": [0, float("inf"), 0, 0, 0, 0]}, "q_start[2]"),
    ]
    for which, params, name in cases:
        with FmuInstance(native[0 if which == "c" else 1], "x") as inst:
            inst.fmu.setupExperiment(startTime=0.0)
            inst.fmu.enterInitializationMode()
            for k, v in params.items():
                inst.set(k, v)
            assert _raw_status(inst, "fmi2ExitInitializationMode") == ERROR, params
            assert name in _last(inst), (params, _last(inst))
            # correct it in the same initialisation mode, then it works
            from riapc.fmi import interfaces

            table = interfaces.CONTROLLER if which == "c" else interfaces.PLANT
            for k in params:
                inst.set(k, table[k].start_values(6) if table[k].is_vector else table[k].start_values(6)[0])
            assert _raw_status(inst, "fmi2ExitInitializationMode") == OK, _last(inst)
            if which == "p":
                inst.set("tau", [0.0] * 6)
            inst.do_step(0.0, H)


def _broken_copy(fmu: Path, tmp: Path, edit) -> Path:
    d = tmp / fmu.stem
    shutil.rmtree(d, ignore_errors=True)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d)
    edit(d / "resources")
    return d


@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("damage", ["missing_model", "truncated_model", "bad_variables", "wrong_guid"])
def test_missing_or_malformed_resources(native: tuple[Path, Path], tmp_path: Path, which: int, damage: str) -> None:
    def edit(res: Path) -> None:
        if damage == "missing_model":
            (res / "model.txt").unlink()
        elif damage == "truncated_model":
            text = (res / "model.txt").read_text()
            (res / "model.txt").write_text(text[: len(text) // 2])
        elif damage == "bad_variables":
            text = (res / "variables.txt").read_text()
            (res / "variables.txt").write_text(text.replace("var 3 ", "var x3 ", 1))
        else:
            text = (res / "variables.txt").read_text()
            (res / "variables.txt").write_text(text.replace("guid {", "guid {0", 1))

    d = _broken_copy(native[which], tmp_path, edit)
    with pytest.raises(FmiCallError) as info:
        FmuInstance(d, "broken")
    text = str(info.value)
    assert "fmi2Instantiate" in text
    want = {"missing_model": "model.txt", "truncated_model": "model.txt", "bad_variables": "variables.txt",
            "wrong_guid": "fmuGUID"}[damage]  # fmt: skip
    assert want in text, text


def test_controller_reference_missing(native: tuple[Path, Path], tmp_path: Path) -> None:
    d = _broken_copy(native[0], tmp_path, lambda res: (res / "reference.txt").unlink())
    with pytest.raises(FmiCallError, match="reference.txt"):
        FmuInstance(d, "broken")


def test_external_reference_and_settings(native: tuple[Path, Path], controller_fmu: Path) -> None:
    """reference_source = 1 (inputs q_ref, qd_ref, qdd_ref) and non-default settings: native == pythonfmu."""
    r = _ref()
    params = {"controller": "iapc", "reference_source": 1, "lookahead": False, "horizon": 5, "discretization": "zoh",
              "robust_surface": "riccati", "gamma": 0.5}  # fmt: skip
    outs = []
    for fmu in (native[0], controller_fmu):
        with FmuInstance(fmu, "c") as c:
            c.initialize(1.0, params)
            rows = []
            for k in range(30):
                t = 1.0 + k * H
                i = r.index(t)
                c.set("q", r.q[i] + 0.01)
                c.set("qd", r.qd[i])
                c.set("q_ref", r.q[i])
                c.set("qd_ref", r.qd[i])
                c.set("qdd_ref", r.qdd[i])
                c.do_step(t, H)
                rows.append(np.concatenate([c.get("tau"), [c.get("alpha"), c.get("rho")]]))
            outs.append(np.array(rows))
    assert np.abs(outs[0] - outs[1]).max() <= 1e-6


def test_state_in_every_mode(native: tuple[Path, Path]) -> None:
    """A state taken before initialisation restores into a stepped instance (and back), then initialises as usual."""
    with FmuInstance(native[0], "c") as c, FmuInstance(native[1], "p") as p:
        early_c, early_p = c.get_state(), p.get_state()  # instantiated, never initialised
        _start(c, p)
        ref = _loop(c, p, 4.7, 30)
        late_c, late_p = c.get_state(), p.get_state()
        c.set_state(early_c)
        p.set_state(early_p)
        assert _step(c, 4.73) == ERROR  # back in the instantiated mode
        c.set_state(late_c)  # a stepped state into the instance (its controller is rebuilt if needed)
        p.set_state(late_p)
        cont = _loop(c, p, 4.73, 30)
        c.set_state(early_c)
        p.set_state(early_p)
        _start(c, p)
        again = _loop(c, p, 4.7, 60)
        assert np.array_equal(again[:30], ref) and np.array_equal(again[30:], cont)


FUZZ_RUNNER = r'''
import ctypes, random, sys
from fmpy.fmi2 import FMU2Slave
from riapc.fmi import description
from riapc.fmi.calls import _callbacks

path, seed, calls = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
md = description.read(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=path, modelIdentifier=md.model_identifier, instanceName="fuzz")
fmu.instantiate(callbacks=_callbacks(), loggingOn=True)
f, c = fmu._functions if hasattr(fmu, "_functions") else None, fmu.component
lib = fmu.dll
rnd = random.Random(seed)
vrs = [v.value_reference for v in md.variables]
types = {v.value_reference: v.type for v in md.variables}
reals = [0.0, 1.0, -1.0, 0.001, 1e-300, 1e300, -1e300, float("nan"), float("inf"), -float("inf"), 75.0, 1e7, 5e-324]
strings = [b"riapc", b"lq", b"iapc", b"", b"zoh", b"euler", b"sensor_offset", b"x" * 1000, b"%s%n%d", b"riccati", b"bad word"]
state = ctypes.c_void_p()
blob = None
counts = [0] * 6
for k in range(calls):
    op = rnd.randrange(12)
    n = rnd.randrange(1, 5)
    vr = (ctypes.c_uint * n)(*[rnd.choice(vrs) if rnd.random() < 0.9 else rnd.randrange(10**6) for _ in range(n)])
    if op == 0:
        s = lib.fmi2SetReal(c, vr, n, (ctypes.c_double * n)(*[rnd.choice(reals) for _ in range(n)]))
    elif op == 1:
        s = lib.fmi2SetInteger(c, vr, n, (ctypes.c_int * n)(*[rnd.choice([0, 1, -1, 10, 10**9, -2**31]) for _ in range(n)]))
    elif op == 2:
        s = lib.fmi2SetBoolean(c, vr, n, (ctypes.c_int * n)(*[rnd.choice([0, 1, 7]) for _ in range(n)]))
    elif op == 3:
        s = lib.fmi2SetString(c, vr, n, (ctypes.c_char_p * n)(*[rnd.choice(strings) for _ in range(n)]))
    elif op == 4:
        s = lib.fmi2DoStep(c, ctypes.c_double(rnd.choice([0.0, 4.7, 1e9, -5.0, float("nan"), 20.0])),
                           ctypes.c_double(rnd.choice([0.001, 0.001, 0.0, -0.001, 1e-9, 11.0, float("nan")])), 1)
    elif op == 5:
        s = lib.fmi2GetReal(c, vr, n, (ctypes.c_double * n)())
    elif op == 6:
        s = lib.fmi2SetupExperiment(c, 0, ctypes.c_double(0.0), ctypes.c_double(rnd.choice([0.0, 4.7, float("nan")])), 0, ctypes.c_double(0.0))
    elif op == 7:
        s = rnd.choice([lib.fmi2EnterInitializationMode, lib.fmi2ExitInitializationMode, lib.fmi2Terminate])(c)
    elif op == 8:
        s = lib.fmi2Reset(c) if rnd.random() < 0.3 else lib.fmi2ExitInitializationMode(c)
    elif op == 9:
        s = lib.fmi2GetFMUstate(c, ctypes.byref(state))
    elif op == 10:
        s = lib.fmi2SetFMUstate(c, state) if state.value else 0
    else:
        size = ctypes.c_size_t()
        if state.value and lib.fmi2SerializedFMUstateSize(c, state, ctypes.byref(size)) == 0:
            buf = (ctypes.c_char * size.value)()
            lib.fmi2SerializeFMUstate(c, state, buf, size)
            data = bytearray(buf.raw)
            for _ in range(rnd.randrange(3)):
                if data:
                    data[rnd.randrange(len(data))] ^= 1 << rnd.randrange(8)
            if rnd.random() < 0.3:
                data = data[: rnd.randrange(len(data) + 1)]
            out = ctypes.c_void_p()
            raw = (ctypes.c_char * len(data)).from_buffer(data) if data else (ctypes.c_char * 1)()
            s = lib.fmi2DeSerializeFMUstate(c, raw, len(data), ctypes.byref(out))
            if s == 0:
                lib.fmi2SetFMUstate(c, out)
                lib.fmi2FreeFMUstate(c, ctypes.byref(out))
        else:
            s = 0
    if s not in (0, 1, 2, 3):
        print(f"call {k} op {op} returned {s}")
        sys.exit(5)
    counts[s] += 1
if state.value:
    lib.fmi2FreeFMUstate(c, ctypes.byref(state))
lib.fmi2FreeInstance(c)
print("statuses", counts)
'''


@pytest.mark.fuzz
@pytest.mark.parametrize("which", [0, 1])
def test_random_calls_never_crash_nor_fatal(native: tuple[Path, Path], tmp_path: Path, which: int) -> None:
    """3000 random FMI calls (bad value references, NaN/inf/absurd values, wrong states, corrupted state blobs)
    in a subprocess: every status is OK/warning/discard/error, never fmi2Fatal, no crash, a clean exit."""
    import subprocess
    import sys

    d = tmp_path / "x"
    with zipfile.ZipFile(native[which]) as z:
        z.extractall(d)
    for so in (d / "binaries" / "linux64").iterdir():
        so.chmod(0o755)
    script = tmp_path / "fuzz.py"
    script.write_text(FUZZ_RUNNER)
    for seed in (1, 2):
        proc = subprocess.run([sys.executable, str(script), str(d), str(seed), "3000"], capture_output=True, text=True,
                              timeout=600)  # fmt: skip
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        counts = [int(x) for x in proc.stdout.split("statuses", 1)[1].strip(" []\n").split(",")]
        assert counts[4] == 0 and counts[0] > 100 and counts[3] > 100, counts  # it did reach both paths


def test_controller_built_for_another_sample_time(tmp_path: Path) -> None:
    """build(sample_time=0.002): the reference in resources/ and the FMU's default sample_time are 2 ms; it steps at 2 ms."""
    from riapc.fmi import interfaces

    try:
        native_build.binaries_dir()
    except FmuBuildError as exc:
        pytest.skip(f"native FMU binaries not built ({exc})")
    fmu = native_build.build(interfaces.CONTROLLER, tmp_path, sample_time=0.002)
    r = _ref()
    with FmuInstance(fmu, "c2ms") as c:
        assert c.variables["sample_time"].start == "0.002"
        c.initialize(1.0)
        c.set("q", r.q[r.index(1.0)])
        c.set("qd", r.qd[r.index(1.0)])
        assert _step(c, 1.0, H) == DISCARD and "sample_time" in _last(c)
        c.do_step(1.0, 0.002)
        assert np.all(np.isfinite(c.get("tau")))
