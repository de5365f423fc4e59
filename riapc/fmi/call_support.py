"""What the FMI call layer (:mod:`riapc.fmi.calls`) stands on: its errors (:class:`CosimError`,
:class:`FmiCallError`, :class:`StepDiscarded`, under :class:`riapc.errors.RiapcError`), the messages an
FMU logged (:class:`Messages`) and the process-wide fmi2 callbacks that route them by instance name.
"""

from __future__ import annotations

import ctypes
import threading
from typing import Any, Sequence

from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from riapc.errors import FmuError
from riapc.sim.simulate import Trace

__all__ = ["STATUS_LABELS", "CosimError", "FmiCallError", "StepDiscarded", "Messages"]

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")


def _label(status: int) -> str:
    return STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else f"illegal status {status}"


class CosimError(FmuError, RuntimeError):
    """A co-simulation that cannot go on; ``trace`` holds the rows computed before (or None).

    Under :class:`riapc.errors.RiapcError` (the one root) through :class:`~riapc.errors.FmuError`;
    still a ``RuntimeError`` for callers that catch that."""

    def __init__(self, message: str, trace: Trace | None = None) -> None:
        super().__init__(message)
        self.trace = trace


class FmiCallError(CosimError):
    """An FMI call returned fmi2Error / fmi2Fatal (or an illegal status).

    Attributes
    ----------
    call : str
        The FMI function, e.g. ``"fmi2DoStep"``.
    instance : str
        The instance name.
    status : int
        The returned fmi2Status (3 = fmi2Error also when the call returned fmi2OK but the FMU
        logged an error: ``logged`` is then True).
    logged : bool
        The refusal was seen in the FMU's log, not in the returned status: pythonfmu 0.7.0's C
        wrapper cannot return fmi2Error (:mod:`riapc.fmi.slave`).
    """

    def __init__(self, call: str, instance: str, status: int, messages: Sequence[str] = (), trace: Trace | None = None,
                 logged: bool = False) -> None:  # fmt: skip
        tail = "".join(f"\n  {m}" for m in messages[-5:])
        what = f"logged an error (it returned fmi2OK: the FMU's wrapper cannot return fmi2Error)" if logged else (
            f"returned {_label(status)} ({status})")
        super().__init__(f"{instance}: {call} {what}{'; the FMU logged:' if tail else ''}{tail}", trace)
        self.call, self.instance, self.status, self.logged = call, instance, status, logged


class StepDiscarded(FmiCallError):
    """``fmi2DoStep`` returned fmi2Discard (bad input, invalid parameters, ...); the FMU says why."""


class Messages(list):
    """``(status, message)`` pairs an FMU logged (the last 1000 to 2000), with running counts."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0
        """Messages logged so far (never trimmed)."""
        self.errors = 0
        """Messages with status >= fmi2Error logged so far."""

    def add(self, status: int, text: str) -> None:
        self.append((status, text))
        self.count += 1
        if status >= 3:
            self.errors += 1
        if len(self) > 2000:
            del self[:1000]

    def since(self, count: int) -> list[tuple[int, str]]:
        """The messages logged after the running count was ``count`` (those still kept)."""
        return list(self[max(0, len(self) - (self.count - count)):]) if self.count > count else []


#: instance name (bytes) -> message lists of the live FmuInstances of that name.
_LOG_SINKS: dict[bytes, list[Messages]] = {}
_SINK_LOCK = threading.Lock()
_CALLBACKS: Any = None


def _log_dispatch(_env: Any, instance: bytes | None, status: int, _category: Any, message: bytes | None) -> None:
    """The one fmi2 logger of this module: routes each message to the instances of that name."""
    text = message.decode("utf-8", "replace") if message else ""
    for sink in _LOG_SINKS.get(instance or b"", []):
        sink.add(int(status), text)


def _callbacks() -> Any:
    """Process-wide fmi2CallbackFunctions whose logger dispatches by instance name.

    fmpy's ``addLoggerProxy`` is deliberately not used: its native proxy keeps *one* Python logger
    per process in a static variable, which the next caller overwrites (``fmpy.simulate_fmu``
    registers a closure that dies when it returns), so an FMU instantiated with the proxy crashes
    the process the next time it logs (reproduced: tests/test_fmi_refusals.py). Our logger is called
    directly; pythonfmu FMUs pass formatted messages (no variadic arguments), and a ``%`` in a
    message of another FMU is shown as is.
    """
    global _CALLBACKS
    if _CALLBACKS is None:
        libc = ctypes.CDLL(None)
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_log_dispatch)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(libc.calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(libc.free)
        _CALLBACKS = cb
    return _CALLBACKS
