"""What both pythonfmu adapters share: their variables registered from an interface table.

:class:`TableSlave` is a mixin placed before ``pythonfmu.Fmi2Slave`` in an adapter's bases.  It
never imports pythonfmu (``docs/architecture.md``): the adapter hands it pythonfmu's classes as a
:class:`PythonFmuApi`.  Every value lives in one array per table variable (:meth:`TableSlave.value`);
the parameters are read back as ``{base name: scalar or tuple}`` (:meth:`TableSlave._params`) and
routed by each variable's ``feeds`` (:meth:`TableSlave._feeds`), so no adapter lists its fields again.

Why no exception leaves an entry point
--------------------------------------
pythonfmu 0.7.0's C wrapper (``PySlaveInstance.cpp``, ``handle_py_exception``) turns *any* Python
exception escaping an FMI call into ``fmi2Fatal``, and before returning it releases the Python
instance and class (``cleanPyObject``) without clearing the pointers: the next call on that
instance (a host's ``fmi2Terminate``) uses freed memory.  The wrapper also ignores the Python
return value of every call except ``do_step`` (``False`` -> ``fmi2Discard``), so a Python adapter
can produce only ``fmi2OK``, ``fmi2Discard`` and ``fmi2Fatal``.  Hence every entry point here
(``get_*``, ``set_*``, the life cycle, the four state functions) catches everything; a call that
must be refused (``fmi2SetReal`` on an output or an unknown value reference, a fixed parameter set
after ``fmi2ExitInitializationMode``, a call out of order, a blob that is not a state of this FMU)
changes nothing, logs a message with status fmi2Error naming the culprit, and returns: the C
function then reports fmi2OK, and :class:`riapc.fmi.calls.FmuInstance` turns the logged error into
an :class:`riapc.fmi.calls.FmiCallError`.  A refused ``fmi2DoStep`` returns fmi2Discard.

State blobs
-----------
``_get_fmu_state`` returns ``{"fmu", "format", "phase", "start_time", "init_error", "values",
<adapter keys>}``; ``values`` holds every variable (parameters, inputs and outputs).
Serialized, a blob is ``riapc-fmu-state/1 <SHA-256 of the JSON>\n<JSON>`` (:func:`encode_state`).
``_fmu_state_from_bytes`` (called on the class: there is no instance to log to) never raises:
bytes that are not such a blob (empty, random, truncated, one byte flipped, not UTF-8, not JSON)
become an :class:`InvalidState` that ``_set_fmu_state`` refuses with the reason.  ``_set_fmu_state`` validates the whole blob first — this FMU's tag and
format, exactly the expected fields, every variable with its type, then the adapter's part
(``_prepare_restore``, which also builds any new controller or plant without touching the
instance) — and only then commits; a refused blob is logged with status fmi2Error naming the first
bad field and changes nothing.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from riapc.errors import FmuError
from riapc.fmi.interfaces import Interface, Var

__all__ = ["PythonFmuApi", "InvalidState", "TableSlave", "STATE_FORMAT", "PHASES", "MAGIC", "encode_state", "decode_state"]

#: Version of the state blob layout.
STATE_FORMAT = 1
#: First bytes of a serialized state (then the SHA-256 of the JSON that follows the newline).
MAGIC = b"riapc-fmu-state/1"
#: Phases of an instance (the FMI 2.0 co-simulation state machine, simplified).
PHASES = ("instantiated", "initialization", "step", "terminated")
_COMMON_KEYS = ("fmu", "format", "phase", "start_time", "init_error", "values")
_DEFAULT = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}

_DTYPES = {"Real": float, "Integer": np.int64, "Boolean": bool, "String": object}
_CAST = {"Real": float, "Integer": int, "Boolean": bool, "String": str}


def _type_ok(type_: str, value: Any) -> bool:
    """Whether a decoded JSON value fits an FMI type (a String must be encodable as UTF-8)."""
    if type_ == "Real":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if type_ == "Integer":
        return isinstance(value, int) and not isinstance(value, bool) and -(2**31) <= value < 2**31
    if type_ == "Boolean":
        return isinstance(value, bool)
    if not isinstance(value, str):
        return False
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


class InvalidState:
    """What ``fmi2DeSerializeFMUstate`` returns for bytes that are not a state (refused when set)."""

    __slots__ = ("data", "reason")

    def __init__(self, data: bytes, reason: str) -> None:
        self.data = bytes(data)
        self.reason = reason


class PythonFmuApi(NamedTuple):
    """The pythonfmu names the mixin needs (the adapter imports pythonfmu, riapc never does)."""

    Real: Any
    Integer: Any
    Boolean: Any
    String: Any
    Causality: Any
    Variability: Any
    Status: Any


class TableSlave:
    """Mixin for a pythonfmu ``Fmi2Slave``: variables from :attr:`INTERFACE`.

    An adapter sets :attr:`INTERFACE` and :attr:`API`, calls :meth:`_register_table` in
    ``__init__`` and implements the hooks ``_on_exit_init() -> str | None`` (error message),
    ``_on_step(t, h) -> str | None`` (refusal message), ``_extra_state() -> dict``,
    ``_prepare_restore(params, state, init_error) -> commit`` (validates the adapter's part of a
    blob, raising to refuse it, and returns what commits it), ``_backup()`` / ``_rollback(backup)``,
    and optionally ``_on_enter_init()``.  The pythonfmu ``get_*`` / ``set_*`` methods are replaced
    by checked ones that never raise.
    """

    INTERFACE: Interface
    API: PythonFmuApi

    # ================================================================== registration
    def _register_table(self, n: int) -> None:
        """Create the value store and register every scalar of the table (value reference = position)."""
        api = self.API
        causality = {"input": api.Causality.input, "output": api.Causality.output, "parameter": api.Causality.parameter}
        self.n_joints = int(n)
        self._store: dict[str, np.ndarray] = {}
        self._spec: list[tuple[str, Var, np.ndarray, int]] = []
        self._getters: dict[str, dict[int, Callable[[], Any]]] = {t: {} for t in _CAST}
        self._real_inputs: dict[int, tuple[np.ndarray, int]] = {}
        for var in self.INTERFACE.variables:
            arr = np.array(var.start_values(n), dtype=_DTYPES[var.type])
            self._store[var.name] = arr
            cast = _CAST[var.type]
            for i, name in enumerate(var.names(n)):
                getter: Callable[[], Any] = lambda a=arr, i=i, c=cast: c(a[i])
                setter = None if var.causality == "output" else (lambda x, a=arr, i=i, c=cast: a.__setitem__(i, c(x)))
                variability = None if var.fmi_variability is None else getattr(api.Variability, var.fmi_variability)
                sv = getattr(api, var.type)(
                    name, causality=causality[var.causality], variability=variability,
                    description=var.element_description(i if var.is_vector else None), getter=getter, setter=setter,
                )  # fmt: skip
                self.register_variable(sv)  # type: ignore[attr-defined]
                vr = len(self._spec)
                if sv.value_reference != vr:  # pragma: no cover - pythonfmu numbers variables in order
                    raise FmuError(f"{name}: value reference {sv.value_reference}, expected {vr}")
                self._spec.append((name, var, arr, i))
                self._getters[var.type][vr] = getter
                if var.type == "Real" and var.causality == "input":
                    self._real_inputs[vr] = (arr, i)
        self._phase = "instantiated"
        self._start_time = 0.0
        self._init_error: str | None = "fmi2ExitInitializationMode has not succeeded"

    def value(self, name: str) -> np.ndarray:
        """The live value array of a variable (length 1 for a scalar)."""
        return self._store[name]

    def _log(self, msg: str, status: str = "error") -> None:
        try:
            # the C wrapper encodes every message as UTF-8: escape lone surrogates (from a JSON blob)
            text = f"{self.instance_name}: {msg}".encode("utf-8", "backslashreplace").decode("utf-8")
            self.log(text, getattr(self.API.Status, status))  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - logging must never raise into the C wrapper
            pass

    # ================================================================== parameters
    def _params(self, values: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """``{base name: scalar or tuple}`` of every parameter, from the store or from a state's values."""
        out: dict[str, Any] = {}
        for var in self.INTERFACE.select("parameter"):
            cast = _CAST[var.type]
            vals = [cast(x) for x in self._store[var.name]] if values is None else [
                cast(values[s]) for s in var.names(self.n_joints)]  # fmt: skip
            out[var.name] = tuple(vals) if var.is_vector else vals[0]
        return out

    def _check_params(self, p: Mapping[str, Any]) -> str | None:
        """The first parameter outside its table range or choices, as a message naming it (None if none)."""
        for var in self.INTERFACE.select("parameter"):
            vals = p[var.name] if var.is_vector else (p[var.name],)
            for name, x in zip(var.names(self.n_joints), vals):
                msg = var.check(x, name)
                if msg is not None:
                    return msg
        return None

    @staticmethod
    def _key(p: Mapping[str, Any]) -> tuple:
        return tuple(sorted(p.items()))

    def _feed(self, p: Mapping[str, Any], feeds: str) -> Any:
        """The parameter value whose ``feeds`` is exactly ``feeds``."""
        return p[self.INTERFACE.feeding(feeds).name]

    def _feeds(self, p: Mapping[str, Any], prefix: str) -> dict[str, Any]:
        """``{feed key: value}`` of the parameters whose ``feeds`` start with ``prefix + "."``."""
        return {v.feeds[len(prefix) + 1:]: p[v.name] for v in self.INTERFACE.select("parameter", prefix + ".")}

    def _check_inputs(self, names: Sequence[str], t: float) -> str | None:
        """The first non-finite input, or one past its table scale, as a message naming it."""
        for name in names:
            var = self.INTERFACE[name]
            for i, x in enumerate(self._store[name]):
                if not math.isfinite(x):
                    return f"input {name}[{i + 1}] = {float(x)!r} at t = {t} is not finite; step discarded"
                if var.high is not None and abs(x) > var.high:
                    return f"input {name}[{i + 1}] = {float(x)!r} at t = {t} exceeds +-{var.high:g} {var.unit}; step discarded"
        return None

    def _largest_input(self, names: Sequence[str]) -> str:
        """``"qd[3] = 9000.0 rad/s"``: the input largest relative to its table scale (for a refusal message)."""
        best, text = -1.0, ""
        for name in names:
            var = self.INTERFACE[name]
            for i, x in enumerate(self._store[name]):
                r = abs(float(x)) / (var.high or 1.0)
                if r > best:
                    best, text = r, f"{name}[{i + 1}] = {float(x)!r} {var.unit or ''}".rstrip()
        return text

    # ================================================================== get / set
    def _refuse(self, call: str, vr: Any, why: str) -> None:
        self._log(f"{call}: value reference {vr!r} refused ({why}); nothing was changed")

    def _get(self, type_: str, vrs: Sequence[int]) -> list[Any]:
        getters = self._getters[type_]
        try:
            return [getters[vr]() for vr in vrs]
        except Exception:  # noqa: BLE001 - an unknown vr or one of another type: the checked path
            pass
        out = []
        try:
            for vr in vrs:
                g = getters.get(vr) if isinstance(vr, int) else None
                if g is None:
                    known = isinstance(vr, int) and 0 <= vr < len(self._spec)
                    why = f"{self._spec[vr][0]} is a {self._spec[vr][1].type}, not a {type_}" if known else "unknown"
                    self._refuse(f"fmi2Get{type_}", vr, why)
                    out.append(_DEFAULT[type_])
                else:
                    out.append(g())
        except Exception as exc:  # noqa: BLE001
            self._log(f"fmi2Get{type_}: {exc!r}")
            out = [_DEFAULT[type_]] * len(vrs)
        return out

    def _set(self, type_: str, vrs: Sequence[int], values: Sequence[Any]) -> None:
        """All or nothing: every (vr, value) is checked before any is written."""
        call = f"fmi2Set{type_}"
        try:
            vrs, values = list(vrs), list(values)
            if len(vrs) != len(values):
                return self._log(f"{call}: {len(vrs)} value references but {len(values)} values; nothing was changed")
            plan = []
            for vr, value in zip(vrs, values):
                if not (isinstance(vr, int) and 0 <= vr < len(self._spec)):
                    return self._refuse(call, vr, "unknown")
                name, var, arr, i = self._spec[vr]
                if var.type != type_:
                    return self._refuse(call, vr, f"{name} is a {var.type}, not a {type_}")
                if var.causality == "output":
                    return self._refuse(call, vr, f"{name} is an output")
                if self._phase == "terminated":
                    return self._refuse(call, vr, f"{name}: the instance is terminated")
                if var.causality == "parameter" and self._phase not in ("instantiated", "initialization"):
                    return self._refuse(call, vr, f"{name} is a fixed parameter: it can be set only before "
                                                  "fmi2ExitInitializationMode")  # fmt: skip
                if type_ == "String":
                    if not isinstance(value, str):
                        return self._refuse(call, vr, f"{name}: {value!r} is not a string")
                    value = value.encode("utf-8", "backslashreplace").decode("utf-8")
                elif isinstance(value, (str, bytes)) or not isinstance(value, (int, float, np.number, np.bool_)):
                    return self._refuse(call, vr, f"{name}: {value!r} is not a {type_}")
                plan.append((arr, i, _CAST[type_](value)))
            for arr, i, value in plan:
                arr[i] = value
        except Exception as exc:  # noqa: BLE001
            self._log(f"{call}: {exc!r}; nothing was changed")

    def get_real(self, vrs: Sequence[int]) -> list[float]:
        return self._get("Real", vrs)

    def get_integer(self, vrs: Sequence[int]) -> list[int]:
        return self._get("Integer", vrs)

    def get_boolean(self, vrs: Sequence[int]) -> list[bool]:
        return self._get("Boolean", vrs)

    def get_string(self, vrs: Sequence[int]) -> list[str]:
        return self._get("String", vrs)

    def set_real(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        if self._phase != "terminated":  # the hot path: only Real inputs, one value each
            try:
                targets = [self._real_inputs[vr] for vr in vrs]
                if len(targets) == len(values):
                    for (arr, i), v in zip(targets, values):
                        arr[i] = v
                    return
            except Exception:  # noqa: BLE001 - anything else: the checked path
                pass
        self._set("Real", vrs, values)

    def set_integer(self, vrs: Sequence[int], values: Sequence[int]) -> None:
        self._set("Integer", vrs, values)

    def set_boolean(self, vrs: Sequence[int], values: Sequence[bool]) -> None:
        self._set("Boolean", vrs, values)

    def set_string(self, vrs: Sequence[int], values: Sequence[str]) -> None:
        self._set("String", vrs, values)

    # ================================================================== life cycle
    def setup_experiment(self, start_time: float, stop_time: float | None = None, tolerance: float | None = None) -> None:
        try:
            if self._phase != "instantiated":
                self._log(f"fmi2SetupExperiment: refused after fmi2EnterInitializationMode (phase {self._phase})")
            elif not math.isfinite(float(start_time)):
                self._log(f"fmi2SetupExperiment: startTime = {start_time!r} is not finite; refused")
            else:
                self._start_time = float(start_time)
        except Exception as exc:  # noqa: BLE001 - nothing may escape into the C wrapper
            self._log(f"fmi2SetupExperiment: {exc!r}")

    def enter_initialization_mode(self) -> None:
        try:
            if self._phase != "instantiated":
                self._log(f"fmi2EnterInitializationMode: refused in phase {self._phase}")
                return
            self._phase = "initialization"
            self._on_enter_init()
        except Exception as exc:  # noqa: BLE001
            self._log(f"fmi2EnterInitializationMode: {exc!r}")

    def _on_enter_init(self) -> None:
        pass

    def exit_initialization_mode(self) -> None:
        """Build the controller or plant from the parameters; refused (logged by name, the instance
        left in initialization mode, unchanged) when a parameter is impossible."""
        try:
            if self._phase not in ("instantiated", "initialization"):
                self._log(f"fmi2ExitInitializationMode: refused in phase {self._phase}")
                return
            store, core = {k: a.copy() for k, a in self._store.items()}, self._backup()
            try:
                msg = self._on_exit_init()
            except Exception as exc:  # noqa: BLE001
                msg = f"exit_initialization_mode: {exc!r}"
                for k, a in store.items():
                    self._store[k][:] = a
                self._rollback(core)
            if msg is not None:
                self._log(f"{msg} (fmi2ExitInitializationMode refused: the instance stays in initialization mode)")
                return
            self._phase, self._init_error = "step", None
        except Exception as exc:  # noqa: BLE001
            self._log(f"fmi2ExitInitializationMode: {exc!r}")

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            if self._phase != "step" or self._init_error is not None:
                why = self._init_error if self._phase == "step" else (
                    "the instance is terminated" if self._phase == "terminated" else "fmi2ExitInitializationMode has not succeeded")
                msg: str | None = f"fmi2DoStep at t = {current_time}: not initialised ({why}); step discarded"
            else:
                msg = self._on_step(float(current_time), float(step_size))
        except Exception as exc:  # noqa: BLE001
            msg = f"fmi2DoStep at t = {current_time}: {exc!r}; step discarded"
        if msg is not None:
            self._log(msg, "discard")
            return False
        return True

    def terminate(self) -> None:
        self._phase = "terminated"

    # ================================================================== FMU state
    def _get_fmu_state(self) -> Any:
        """This FMU's tag, every variable value (outputs too), the phase and initialisation status + the adapter's part."""
        try:
            return self._state_dict()
        except Exception as exc:  # noqa: BLE001
            self._log(f"fmi2GetFMUstate: {exc!r}")
            return InvalidState(b"", f"fmi2GetFMUstate failed: {exc!r}")

    def _state_dict(self) -> dict[str, Any]:
        out = {
            "fmu": self.INTERFACE.model_name, "format": STATE_FORMAT, "phase": self._phase, "start_time": self._start_time,
            "init_error": self._init_error, "values": {name: _CAST[var.type](arr[i]) for name, var, arr, i in self._spec},
        }  # fmt: skip
        out.update(self._extra_state())
        return out

    def _check_common(self, state: Any) -> tuple[dict[str, Any], str, float, str | None]:
        """Validate the common part of a blob; returns ``(values, phase, start_time, init_error)`` or raises FmuError."""
        if isinstance(state, InvalidState):
            raise FmuError(state.reason)
        if not isinstance(state, dict):
            raise FmuError(f"expected a JSON object, got {type(state).__name__}")
        if state.get("fmu") != self.INTERFACE.model_name:
            raise FmuError(f"not a state of {self.INTERFACE.model_name} (fmu = {str(state.get('fmu'))[:40]!r})")
        expected = set(_COMMON_KEYS) | set(self._extra_state())
        missing, unknown = sorted(expected - set(state)), sorted(set(state) - expected)
        if missing or unknown:
            raise FmuError(f"fields missing {missing}, unknown {unknown[:5]}")
        if isinstance(state["format"], bool) or state["format"] != STATE_FORMAT:
            raise FmuError(f"format = {state['format']!r}, expected {STATE_FORMAT}")
        phase, start, init_error = state["phase"], state["start_time"], state["init_error"]
        if phase not in PHASES:
            raise FmuError(f"phase = {str(phase)[:40]!r}, expected one of {PHASES}")
        if isinstance(start, bool) or not isinstance(start, (int, float)) or not math.isfinite(start):
            raise FmuError(f"start_time = {start!r} is not a finite number")
        if init_error is not None and not _type_ok("String", init_error):
            raise FmuError(f"init_error = {str(init_error)[:40]!r} is neither null nor a string")
        if phase in ("instantiated", "initialization") and init_error is None:
            raise FmuError(f"phase {phase} with init_error = null (nothing is initialised before fmi2ExitInitializationMode)")
        values = state["values"]
        if not isinstance(values, dict):
            raise FmuError("values: expected an object")
        names = [s[0] for s in self._spec]
        missing, unknown = sorted(set(names) - set(values)), sorted(set(values) - set(names))
        if missing or unknown:
            raise FmuError(f"values: variables missing {missing[:5]}, unknown {unknown[:5]}")
        for name, var, _, _ in self._spec:
            if not _type_ok(var.type, values[name]):
                raise FmuError(f"values[{name!r}] = {str(values[name])[:40]} is not a {var.type}")
            if var.causality == "output" and var.type == "Real" and not math.isfinite(values[name]):
                raise FmuError(f"values[{name!r}] = {values[name]!r}: an output is always finite")
        return values, phase, float(start), init_error

    def _set_fmu_state(self, state: Any) -> None:
        try:
            values, phase, start, init_error = self._check_common(state)
            commit = self._prepare_restore(self._params(values), state, init_error)
        except Exception as exc:  # noqa: BLE001 - a refusal: nothing was changed
            self._log(f"fmi2SetFMUstate: state refused, the instance is unchanged: {exc}")
            return
        try:
            saved = ({k: a.copy() for k, a in self._store.items()}, self._phase, self._start_time, self._init_error,
                     self._backup())  # fmt: skip
        except Exception as exc:  # noqa: BLE001
            self._log(f"fmi2SetFMUstate: cannot save the current state, nothing was changed: {exc!r}")
            return
        try:
            for name, var, arr, i in self._spec:
                arr[i] = _CAST[var.type](values[name])
            self._phase, self._start_time, self._init_error = phase, start, init_error
            commit()
        except Exception as exc:  # noqa: BLE001 - not expected after the validation: roll back
            for k, a in saved[0].items():
                self._store[k][:] = a
            self._phase, self._start_time, self._init_error = saved[1], saved[2], saved[3]
            self._rollback(saved[4])
            self._log(f"fmi2SetFMUstate: restoring failed, the instance is unchanged: {exc!r}")

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        try:
            if isinstance(state, InvalidState):
                return state.data  # what fmi2DeSerializeFMUstate was given, unchanged
            return encode_state(state)
        except Exception:  # noqa: BLE001 - called on the class: there is no instance to log to
            return b""

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> Any:
        return decode_state(state)


def encode_state(state: Mapping[str, Any]) -> bytes:
    """The serialized form of a state dict: ``MAGIC <sha256 of the JSON>\n<JSON>``.

    JSON writes floats with ``repr`` (shortest round trip), so restoring is bit-exact; the digest
    makes any corrupted byte (a flipped digit that is still valid JSON) a refused state.
    """
    payload = json.dumps(state, allow_nan=True).encode("utf-8")
    return MAGIC + b" " + hashlib.sha256(payload).hexdigest().encode("ascii") + b"\n" + payload


def decode_state(data: Any) -> Any:
    """Inverse of :func:`encode_state`; never raises: bytes that are not a state give an :class:`InvalidState`."""
    try:
        data = bytes(data)
    except Exception:  # noqa: BLE001
        return InvalidState(b"", "the serialized state is not bytes")
    head, sep, payload = data.partition(b"\n")
    parts = head.split(b" ")
    if not sep or len(parts) != 2 or parts[0] != MAGIC:
        return InvalidState(data, f"the serialized state ({len(data)} bytes) does not start with {MAGIC.decode()} <sha256>")
    if hashlib.sha256(payload).hexdigest().encode("ascii") != parts[1]:
        return InvalidState(data, f"the serialized state ({len(data)} bytes) is corrupted: its SHA-256 does not match")
    try:
        return json.loads(payload.decode("utf-8"))
    except UnicodeDecodeError as exc:
        return InvalidState(data, f"the serialized state is not UTF-8 ({exc.reason} at byte {exc.start})")
    except Exception as exc:  # noqa: BLE001 - JSONDecodeError, RecursionError, ...
        return InvalidState(data, f"the serialized state is not JSON ({type(exc).__name__}: {str(exc)[:80]})")
