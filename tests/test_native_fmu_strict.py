"""The native FMUs refuse what no host may do (issue 18 item 2): state blobs, state pointers, the
state machine, communication points, parameter ranges, outputs, messages and resources.

Every refusal is fmi2Error (a call) or fmi2Discard (a step) with a message, and leaves the instance
exactly as it was (its serialized state byte-identical) and usable.
"""

from __future__ import annotations

import ctypes
import random
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from riapc.fmi.calls import FmiCallError, FmuInstance

pytestmark = pytest.mark.fmu
OK, DISCARD, ERROR = 0, 2, 3
H = 0.001


def _raw(inst: FmuInstance, fname: str, *args) -> int:
    return int(inst.raw(fname)(inst.fmu.component, *args))


def _last(inst: FmuInstance) -> str:
    assert inst.messages, "the FMU logged nothing"
    return inst.messages[-1][1]


def _step(inst: FmuInstance, t: float, h: float = H) -> int:
    return _raw(inst, "fmi2DoStep", ctypes.c_double(t), ctypes.c_double(h), 1)


def _loop(c: FmuInstance, p: FmuInstance, k0: int, steps: int) -> None:
    for k in range(k0, k0 + steps):
        c.set("q", p.get("q"))
        c.set("qd", p.get("qd"))
        c.do_step(k * H, H)
        p.set("tau", c.get("tau"))
        p.do_step(k * H, H)


def _deserialize(inst: FmuInstance, blob: bytes, into: ctypes.c_void_p | None = None) -> tuple[int, ctypes.c_void_p]:
    st = into if into is not None else ctypes.c_void_p()
    buf = (ctypes.c_char * max(len(blob), 1)).from_buffer_copy(blob or b"\0")
    return _raw(inst, "fmi2DeSerializeFMUstate", buf, len(blob), ctypes.byref(st)), st


def _crc64_xz(data: bytes) -> int:
    """CRC-64/XZ, bit by bit (the reference for the FMU's table-driven one)."""
    crc = 0xFFFFFFFFFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xC96C5795D7870F42 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFFFFFFFFFF


@pytest.fixture()
def pair(native: tuple[Path, Path]):
    with FmuInstance(native[0], "c") as c, FmuInstance(native[1], "p") as p:
        c.initialize(0.0)
        p.initialize(0.0)
        _loop(c, p, 0, 5)
        yield c, p


def test_crc_reference_value() -> None:
    assert _crc64_xz(b"123456789") == 0x995DC9BBDF1939FA  # the published check value of CRC-64/XZ


def test_state_blob_header_and_checksum(pair) -> None:
    for inst, kind in zip(pair, ("controller", "plant")):
        blob = inst.get_state()
        assert blob.startswith(b"riapc-native-fmu-state\0\0") and int.from_bytes(blob[24:32], "little") == 2
        assert kind.encode() in blob[:200] and inst.md.guid.encode() in blob[:300]
        assert int.from_bytes(blob[-8:], "little") == _crc64_xz(blob[:-8])


@pytest.mark.parametrize("which", [0, 1])
def test_every_bit_flip_is_refused(pair, which: int) -> None:
    """Every bit of the header, the first values and the checksum, and 150 random bits: fmi2Error, nothing changed."""
    inst = pair[which]
    blob = inst.get_state()
    rnd = random.Random(18 + which)
    bits = list(range(64 * 8)) + list(range((len(blob) - 16) * 8, len(blob) * 8)) + rnd.sample(range(len(blob) * 8), 150)
    for bit in bits:
        x = bytearray(blob)
        x[bit // 8] ^= 1 << (bit % 8)
        status, st = _deserialize(inst, bytes(x))
        assert status == ERROR and st.value is None, bit
        assert "fmi2DeSerializeFMUstate" in _last(inst) and ("checksum" in _last(inst) or "magic" in _last(inst)), _last(inst)
    assert inst.get_state() == blob
    for bad in (b"", blob[:-1], blob[:40], blob + b"\0"):
        assert _deserialize(inst, bad)[0] == ERROR
    assert inst.get_state() == blob
    inst.set_state(blob)  # the intact blob is still accepted


def test_blob_of_the_other_fmu_refused_and_second_instance_bit_exact(native: tuple[Path, Path], pair) -> None:
    c, p = pair
    sc, sp = c.get_state(), p.get_state()
    assert _deserialize(c, sp)[0] == ERROR and "another FMU" in _last(c)
    assert _deserialize(p, sc)[0] == ERROR and "another FMU" in _last(p)
    _loop(c, p, 5, 30)
    first = (c.get_state(), p.get_state())
    with FmuInstance(native[0], "c2") as c2, FmuInstance(native[1], "p2") as p2:
        c2.initialize(0.0)
        p2.initialize(0.0)
        c2.set_state(sc)
        p2.set_state(sp)
        _loop(c2, p2, 5, 30)
        assert (c2.get_state(), p2.get_state()) == first  # bit for bit


def test_state_pointers_of_another_instance_or_fmu_are_refused(native: tuple[Path, Path], pair) -> None:
    c, p = pair
    with FmuInstance(native[0], "c_other") as c_other:
        ptrs = {}
        for name, inst in (("plant", p), ("other controller", c_other)):
            st = ctypes.c_void_p()
            assert _raw(inst, "fmi2GetFMUstate", ctypes.byref(st)) == OK
            ptrs[name] = (inst, st)
        garbage = ctypes.create_string_buffer(b"\x00riapc garbage state" * 8)
        ptrs["garbage"] = (None, ctypes.c_void_p(ctypes.addressof(garbage)))
        before = c.get_state()
        for name, (owner, st) in ptrs.items():
            keep = st.value
            size = ctypes.c_size_t()
            out = (ctypes.c_char * 100000)()
            copy = ctypes.c_void_p(keep)
            assert _raw(c, "fmi2SetFMUstate", st) == ERROR, name
            assert "not a state of this instance" in _last(c)
            assert _raw(c, "fmi2SerializedFMUstateSize", st, ctypes.byref(size)) == ERROR, name
            assert _raw(c, "fmi2SerializeFMUstate", st, out, 100000) == ERROR, name
            assert _raw(c, "fmi2GetFMUstate", ctypes.byref(copy)) == ERROR and copy.value == keep, name
            assert _raw(c, "fmi2FreeFMUstate", ctypes.byref(copy)) == ERROR and copy.value == keep, name
            assert _deserialize(c, before, copy)[0] == ERROR and copy.value == keep, name
            if owner is not None:  # still the owner's, intact
                assert _raw(owner, "fmi2SerializedFMUstateSize", st, ctypes.byref(size)) == OK and size.value > 100
                assert _raw(owner, "fmi2FreeFMUstate", ctypes.byref(st)) == OK
        assert c.get_state() == before
        assert bytes(garbage.raw).startswith(b"\x00riapc garbage state")  # never written to


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def test_states_never_leak(native: tuple[Path, Path], tmp_path: Path) -> None:
    """2000 fmi2GetFMUstate never freed by the host, then fmi2FreeInstance; 2000 fmi2DeSerializeFMUstate
    into the same state: six rounds.  Before issue 18 each round leaked 4000 states (the controller's
    is 6.2 kB serialized: >= 24 MB per round); malloc's arenas grow during the first rounds, then stay
    (measured: +2.5, +9.5, +0.0, +0.0, +0.1 MB), so rounds 3-6 may grow by 6 MB, a quarter of one
    round's leak.  One extracted folder for all rounds, and an instance kept open throughout: the
    same binary, loaded once, and its resources (10 MB of reference text) parsed once."""
    d = tmp_path / "c"
    with zipfile.ZipFile(native[0]) as z:
        z.extractall(d)
    keeper = FmuInstance(d, "keeper")
    rss = []
    for _ in range(6):
        inst = FmuInstance(d, "leak")
        inst.initialize(0.0)
        blob = inst.get_state()
        st = ctypes.c_void_p()
        for _ in range(2000):
            fresh = ctypes.c_void_p()
            assert _raw(inst, "fmi2GetFMUstate", ctypes.byref(fresh)) == OK
        for _ in range(2000):
            status, st = _deserialize(inst, blob, st)
            assert status == OK
        inst.close()  # fmi2FreeInstance frees all 2001 states
        rss.append(_rss_mb())
    keeper.close()
    assert rss[-1] - rss[2] < 6.0, rss


@pytest.mark.parametrize("which", [0, 1])
def test_non_contiguous_communication_points_are_errors(pair, which: int) -> None:
    c, p = pair
    inst = pair[which]
    before = inst.get_state()
    t_end = 5 * H
    for t in (t_end - H, 0.0, t_end + 10 * H, t_end + 0.5 * H, float("nan"), float("inf")):
        assert _step(inst, t) == ERROR, t
        assert "fmi2DoStep" in _last(inst) and "currentCommunicationPoint" in _last(inst), _last(inst)
        assert inst.get_state() == before
    if which == 0:
        c.set("q", p.get("q"))
        c.set("qd", p.get("qd"))
    # a host computing t = k h instead of t += h: within a few ulp of our end, accepted
    assert _step(inst, 0.001 + 0.001 + 0.001 + 0.001 + 0.001) == OK, _last(inst)


def test_state_machine_table(native: tuple[Path, Path]) -> None:
    with FmuInstance(native[0], "sm") as c:
        val = (ctypes.c_double * 1)()
        vr = (ctypes.c_uint * 1)(c.variables["tau[1]"].value_reference)
        assert _raw(c, "fmi2GetReal", vr, 1, val) == ERROR and "not allowed in state instantiated" in _last(c)
        assert _raw(c, "fmi2Terminate") == ERROR
        c.fmu.setupExperiment(startTime=0.0)
        c.fmu.enterInitializationMode()
        assert _raw(c, "fmi2Terminate") == ERROR and "fmi2Terminate: not allowed in state initializationMode" in _last(c)
        assert _raw(c, "fmi2SetupExperiment", 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 0, ctypes.c_double(0.0)) == ERROR
        assert _raw(c, "fmi2ExitInitializationMode") == OK  # still usable
        assert _raw(c, "fmi2GetReal", vr, 1, val) == OK
        assert _raw(c, "fmi2Terminate") == OK
        assert _step(c, 0.0) == ERROR and "not allowed in state terminated" in _last(c)
        q = (ctypes.c_uint * 1)(c.variables["q[1]"].value_reference)
        assert _raw(c, "fmi2SetReal", q, 1, val) == ERROR
        assert _raw(c, "fmi2Reset") == OK and _raw(c, "fmi2Reset") == OK


def test_messages_name_fmi_functions_compact_numbers_clipped_host_text(native: tuple[Path, Path]) -> None:
    long_name = "n" * 100_000
    with FmuInstance(native[0], long_name) as c:
        c.initialize(0.0)
        c.set("q", np.full(6, 1000.0 / 3.0))
        c.set("qd", np.zeros(6))
        assert _step(c, 0.0) == DISCARD
        msg = _last(c)
        assert msg.startswith("n" * 200 + "...[truncated, 100000 bytes]: fmi2DoStep: input q[1] = 333.333333333 ")
        assert "333.3333333333333" not in msg and len(msg) < 500
        cats = (ctypes.c_char_p * 1)(b"x" * 100_000)
        assert _raw(c, "fmi2SetDebugLogging", 1, 1, cats) == ERROR
        assert "[truncated, 100000 bytes]" in _last(c) and len(_last(c)) < 1000
    with FmuInstance(native[0], "s") as c:
        c.fmu.setupExperiment(startTime=0.0)
        c.fmu.enterInitializationMode()
        c.set("rho_sensitivity", 2**31 - 1)  # an enumeration (no String parameter is left): the items are named
        assert _raw(c, "fmi2ExitInitializationMode") == ERROR
        assert _last(c).endswith("parameter rho_sensitivity = 2147483647: expected one of per_second (1), discrete (2)"), _last(c)[:300]


def test_instantiate_clips_the_guid_and_the_resource_location(native: tuple[Path, Path], tmp_path: Path) -> None:
    """fmi2Instantiate called directly (ctypes): a 100 kB GUID or resource location is echoed clipped."""
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    from riapc.fmi import description

    d = tmp_path / "c"
    with zipfile.ZipFile(native[0]) as z:
        z.extractall(d)
    md = description.read(d)
    lib = ctypes.CDLL(str(d / "binaries" / "linux64" / f"{md.model_identifier}.so"))
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    got: list[bytes] = []
    logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: got.append(msg))
    cb = fmi2CallbackFunctions(logger=logger)
    resources = (d / "resources").as_uri().encode()
    for guid, loc in ((b"{" + b"g" * 100_000 + b"}", resources), (md.guid.encode(), b"file:///" + b"r" * 100_000)):
        got.clear()
        assert lib.fmi2Instantiate(b"i", 1, guid, loc, ctypes.byref(cb), 0, 1) is None
        assert got and b"[truncated, 100002 bytes]" in got[-1] or b"[truncated, 100008 bytes]" in got[-1], got[-1][:300]
        assert len(got[-1]) < 2000


@pytest.mark.parametrize("which, name, value, rng", [
    (0, "ml_state_factor", 1e300, "[1e-06, 1e+10]"), (0, "ml_input_factor", 1e300, "[1e-06, 1e+10]"),
    (0, "gamma", 1e300, "[0, 1e+06]"), (0, "epsilon", 1e300, "(0, 1e+06]"), (0, "tau_max", 1e300, "(0, 1e+06] N.m"),
    (0, "horizon", 10**9, "[1, 10000]"), (1, "tau_max", 1e300, "(0, 1e+06] N.m"),
])  # fmt: skip
def test_absurd_parameters_refused_naming_the_range(native: tuple[Path, Path], which: int, name: str, value, rng: str) -> None:
    with FmuInstance(native[which], "x") as inst:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(name, [value] * 6 if name == "tau_max" else value)
        assert _raw(inst, "fmi2ExitInitializationMode") == ERROR
        assert f"parameter {name}" in _last(inst) and f"must be in {rng}" in _last(inst), _last(inst)
        inst.set(name, [50.0] * 6 if name == "tau_max" else {"horizon": 10}.get(name, 1.0))
        assert _raw(inst, "fmi2ExitInitializationMode") == OK, _last(inst)  # corrected: usable


@pytest.mark.parametrize("kind", ["native", "pythonfmu"])
def test_modeldescription_has_the_ranges(native: tuple[Path, Path], request: pytest.FixtureRequest, kind: str) -> None:
    """min/max from the table in both FMU kinds (fmubuild.complete_from_interface completes both)."""
    from riapc.fmi import description

    fmu = native[0] if kind == "native" else request.getfixturevalue("controller_fmu")
    md = description.parse(description.read_xml(fmu))
    by = {sv.get("name"): next(iter(sv)) for sv in md.find("ModelVariables")}
    assert by["ml_input_factor"].get("min") == "1e-06" and by["ml_input_factor"].get("max") == "10000000000.0"
    assert by["gamma"].get("min") == "0.0" and by["gamma"].get("max") == "1000000.0"
    assert by["horizon"].get("min") == "1" and by["horizon"].get("max") == "10000"
    assert by["tau[1]"].get("max") == "1000000000.0" and by["tau[1]"].get("min") == "-1000000000.0"


def _broken(fmu: Path, tmp: Path, file: str, edit) -> Path:
    d = tmp / fmu.stem
    shutil.rmtree(d, ignore_errors=True)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d)
    f = d / "resources" / file
    f.write_text(edit(f.read_text()))
    return d


def _mass(text: str, mass: str) -> str:
    """model.txt with the second joint's mass replaced."""
    lines = text.splitlines()
    k = [i for i, line in enumerate(lines) if line.startswith("inertia ")][1]
    lines[k] = " ".join(["inertia", mass] + lines[k].split()[2:])
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("which, file, edit, needle", [
    (0, "variables.txt", lambda t: t.replace(" 1e-06 10000000000.0 ", " abc 10000000000.0 ", 1), "'abc' is not a finite number"),
    (1, "model.txt", lambda t: _mass(t, "nan"), "mass: 'nan' is not a finite number"),
    (1, "model.txt", lambda t: _mass(t, "inf"), "mass: 'inf' is not a finite number"),
    (1, "model.txt", lambda t: _mass(t, "-1.0"), "must be >= 0"),
    (0, "reference.txt", lambda t: re.sub(r"\nsamples \d+", "\nsamples 2000000", t, count=1), "cannot hold"),
    (0, "reference.txt", lambda t: re.sub(r"\nsamples \d+", "\nsamples 99999999", t, count=1), "cannot hold"),
    (0, "settings.txt", lambda t: re.sub(r"\nepsilon \S+", "\nepsilon inf", t, count=1), "settings, line"),
])  # fmt: skip
def test_strict_resources_name_file_and_line(native: tuple[Path, Path], tmp_path: Path, which, file, edit, needle) -> None:
    d = _broken(native[which], tmp_path, file, edit)
    with pytest.raises(FmiCallError) as info:
        FmuInstance(d, "broken")
    text = str(info.value)
    assert f"resources/{file}" in text and ", line " in text and needle in text, text


def test_outputs_beyond_their_bound_are_discarded(native: tuple[Path, Path], pair) -> None:
    """A first step with qd = 1e5 rad/s (within the input scale 1e6) gives |tau| ~ 5e11 N m, past tau's
    bound 1e9: discarded (before issue 18 it was returned with fmi2OK); the plant driven past q's
    bound 1e6 rad likewise."""
    _, p = pair
    with FmuInstance(native[0], "c0") as c:
        c.initialize(0.0)
        c.set("q", p.get("q"))
        c.set("qd", np.full(6, 1e5))
        before = c.get_state()
        assert _step(c, 0.0) == DISCARD and "output tau[" in _last(c) and "exceeds its bound +-1e+09 N.m" in _last(c)
        assert c.get_state() == before
    p.set("tau", np.full(6, 9e5))
    before = p.get_state()
    assert _step(p, 5 * H, 10.0) == DISCARD and "output q" in _last(p) and "+-1e+06 rad" in _last(p), _last(p)
    assert p.get_state() == before
    assert _step(p, 5 * H, 0.01) == OK and np.all(np.abs(p.get("q_true")) < 1e6)
