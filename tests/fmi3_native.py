"""A minimal ctypes FMI 3.0 Co-Simulation importer for the tests of the native FMI 3.0 FMUs
(tests/test_native_fmu3.py, the fuzzing in tests/test_fuzz_fmu3.py): every call goes straight to the
binary, so a test sees exactly what the C API answers (status, out-arguments, every logged message).
"""

from __future__ import annotations

import ctypes
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
VR = ctypes.c_uint32
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
_CTYPE = {"Float64": ctypes.c_double, "Int32": ctypes.c_int32, "Int64": ctypes.c_int64, "Enumeration": ctypes.c_int64,
          "UInt64": ctypes.c_uint64, "Boolean": ctypes.c_bool, "String": ctypes.c_char_p}
_FN = {"Enumeration": "Int64"}


@dataclass(frozen=True)
class Var3:
    """An FMI 3.0 variable of the model description: value reference, type, number of values."""

    name: str
    vr: int
    kind: str
    size: int
    causality: str


def standard_functions(header: Path) -> set[str]:
    """The function names the standard's fmi3Functions.h declares (``FMI3_Export fmi3XTYPE fmi3X;``)."""
    names = set()
    for line in header.read_text().splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "FMI3_Export" and parts[1].endswith("TYPE"):
            names.add(parts[2].rstrip(";"))
    return names


class Fmu3:
    """An extracted FMI 3.0 FMU: its variables and its linux binary loaded with ctypes."""

    def __init__(self, fmu: Path, into: Path) -> None:
        into.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(fmu) as z:
            z.extractall(into)
        self.dir = into
        root = ET.parse(into / "modelDescription.xml").getroot()
        self.token = root.get("instantiationToken")
        self.model = root.find("CoSimulation").get("modelIdentifier")
        starts = {v.get("valueReference"): int(v.get("start", "0")) for v in root.find("ModelVariables") if v.tag == "UInt64"}
        self.vars: dict[str, Var3] = {}
        for v in root.find("ModelVariables"):
            size = 1
            for d in v.findall("Dimension"):
                size *= int(d.get("start")) if d.get("start") is not None else starts[d.get("valueReference")]
            self.vars[v.get("name")] = Var3(v.get("name"), int(v.get("valueReference")), v.tag, size, v.get("causality", "local"))
        self.lib = ctypes.CDLL(str(into / "binaries" / "x86_64-linux" / f"{self.model}.so"))
        self.lib.fmi3InstantiateCoSimulation.restype = ctypes.c_void_p
        self.lib.fmi3InstantiateCoSimulation.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_bool, ctypes.c_bool,
                                                         ctypes.c_bool, ctypes.c_bool, ctypes.POINTER(VR), ctypes.c_size_t,
                                                         ctypes.c_void_p, LOGGER, ctypes.c_void_p]  # fmt: skip
        self.lib.fmi3FreeInstance.argtypes = [ctypes.c_void_p]
        self.lib.fmi3FreeInstance.restype = None

    @property
    def resources(self) -> str:
        return str(self.dir / "resources") + "/"

    def instantiate(self, name: str = "inst", token: str | None = None, resources: str | None = None, event_mode: bool = False,
                    early_return: bool = False, required: list[int] | None = None, logging: bool = False) -> Instance3 | None:
        """fmi3InstantiateCoSimulation; None when it returns NULL (the messages are in ``last_messages``)."""
        messages: list[tuple[int, str, str]] = []
        cb = LOGGER(lambda env, st, cat, msg: messages.append((st, (cat or b"").decode(), msg.decode(errors="replace"))))
        req = (VR * max(len(required or []), 1))(*(required or []))
        path = (resources if resources is not None else self.resources).encode()
        ptr = self.lib.fmi3InstantiateCoSimulation(name.encode(), (token or self.token).encode(), path, False, logging, event_mode,
                                                   early_return, req, len(required or []), None, cb, None)
        self.last_messages = messages
        if not ptr:
            return None
        return Instance3(self, ctypes.c_void_p(ptr), cb, messages)


@dataclass
class Instance3:
    """One FMI 3.0 instance; ``messages`` holds (status, category, text) of every log call."""

    fmu: Fmu3
    ptr: ctypes.c_void_p
    _cb: object
    messages: list = field(default_factory=list)

    def raw(self, fname: str, *args) -> int:
        return int(getattr(self.fmu.lib, fname)(self.ptr, *args))

    def last(self) -> str:
        assert self.messages, "the FMU logged nothing"
        return self.messages[-1][2]

    # ---------------------------------------------------------------- values
    def _refs(self, names: list[str]) -> tuple[list[Var3], ctypes.Array, int]:
        vs = [self.fmu.vars[n] for n in names]
        return vs, (VR * len(vs))(*[v.vr for v in vs]), sum(v.size for v in vs)

    def get_raw(self, kind: str, vrs: list[int], n_values: int) -> tuple[int, list]:
        buf = (_CTYPE[kind] * max(n_values, 1))()
        st = self.raw(f"fmi3Get{_FN.get(kind, kind)}", (VR * max(len(vrs), 1))(*vrs), ctypes.c_size_t(len(vrs)), buf,
                      ctypes.c_size_t(n_values))
        return st, list(buf)[:n_values]

    def set_raw(self, kind: str, vrs: list[int], values: list) -> int:
        if kind == "String":
            values = [v.encode() if isinstance(v, str) else v for v in values]
        buf = (_CTYPE[kind] * max(len(values), 1))(*values)
        return self.raw(f"fmi3Set{_FN.get(kind, kind)}", (VR * max(len(vrs), 1))(*vrs), ctypes.c_size_t(len(vrs)), buf,
                        ctypes.c_size_t(len(values)))

    def get(self, name: str):
        v = self.fmu.vars[name]
        st, vals = self.get_raw(v.kind, [v.vr], v.size)
        assert st == OK, self.last()
        if v.kind == "String":
            vals = [x.decode() for x in vals]
        return np.array(vals) if v.kind == "Float64" and (v.size > 1 or name != "time") else (vals if v.size > 1 else vals[0])

    def set(self, name: str, value) -> int:
        v = self.fmu.vars[name]
        vals = list(np.atleast_1d(value)) if v.kind != "String" else [value]
        return self.set_raw(v.kind, [v.vr], vals)

    # ---------------------------------------------------------------- life cycle
    def enter_init(self, start: float = 0.0, stop: float | None = None) -> int:
        return self.raw("fmi3EnterInitializationMode", False, ctypes.c_double(0.0), ctypes.c_double(start), stop is not None,
                        ctypes.c_double(stop or 0.0))

    def init(self, start: float = 0.0, **params) -> None:
        assert self.enter_init(start) == OK, self.last()
        for k, v in params.items():
            assert self.set(k, v) == OK, self.last()
        assert self.raw("fmi3ExitInitializationMode") == OK, self.last()

    def do_step(self, t: float, h: float) -> tuple[int, float, tuple[bool, bool, bool]]:
        ev, term, early, last = ctypes.c_bool(True), ctypes.c_bool(True), ctypes.c_bool(True), ctypes.c_double(-1.0)
        st = self.raw("fmi3DoStep", ctypes.c_double(t), ctypes.c_double(h), True, ctypes.byref(ev), ctypes.byref(term),
                      ctypes.byref(early), ctypes.byref(last))
        return st, last.value, (ev.value, term.value, early.value)

    # ---------------------------------------------------------------- FMU state
    def get_state(self) -> ctypes.c_void_p:
        s = ctypes.c_void_p()
        assert self.raw("fmi3GetFMUState", ctypes.byref(s)) == OK, self.last()
        return s

    def serialize(self, state: ctypes.c_void_p | None = None) -> bytes:
        own = state is None
        s = self.get_state() if own else state
        size = ctypes.c_size_t()
        assert self.raw("fmi3SerializedFMUStateSize", s, ctypes.byref(size)) == OK, self.last()
        buf = (ctypes.c_uint8 * size.value)()
        assert self.raw("fmi3SerializeFMUState", s, buf, size) == OK, self.last()
        if own:
            assert self.raw("fmi3FreeFMUState", ctypes.byref(s)) == OK
        return bytes(buf)

    def deserialize(self, blob: bytes) -> tuple[int, ctypes.c_void_p]:
        s = ctypes.c_void_p()
        buf = (ctypes.c_uint8 * max(len(blob), 1)).from_buffer_copy(blob or b"\0")
        return self.raw("fmi3DeserializeFMUState", buf, ctypes.c_size_t(len(blob)), ctypes.byref(s)), s

    def free(self) -> None:
        if self.ptr:
            self.fmu.lib.fmi3FreeInstance(self.ptr)
            self.ptr = ctypes.c_void_p()


# ------------------------------------------------------------------ the test modules' fixtures
#: FMI 2.0 words no message of an FMI 3.0 instance may contain (its functions, its state names).
FMI2_WORDS = re.compile(r"fmi2|stepComplete|initializationMode|fmuResourceLocation|fmuGUID|FMUstate\b")


@pytest.fixture(scope="module")
def fmus(native3: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Fmu3, Fmu3]:
    d = tmp_path_factory.mktemp("fmi3")
    return Fmu3(native3[0], d / "c"), Fmu3(native3[1], d / "p")


@pytest.fixture(autouse=True)
def _fmi3_words_only(request: pytest.FixtureRequest):
    """After every test: no message of an FMI 3.0 instance names an FMI 2.0 function or state."""
    made: list[Instance3] = []
    if "fmus" in request.fixturenames:
        fmus = request.getfixturevalue("fmus")
        originals = [f.instantiate for f in fmus]

        def wrap(orig):
            def inst(*a, **kw):
                i = orig(*a, **kw)
                if i is not None:
                    made.append(i)
                return i
            return inst

        for f, o in zip(fmus, originals):
            f.instantiate = wrap(o)
        yield
        for f, o in zip(fmus, originals):
            f.instantiate = o
    else:
        yield
    for i in made:
        bad = [m[2] for m in i.messages if FMI2_WORDS.search(m[2])]
        assert not bad, bad[:3]
        i.free()
