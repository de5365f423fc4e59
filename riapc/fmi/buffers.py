"""The value buffers of the master's hot path (:mod:`riapc.fmi.master`), for FMI 2.0 and FMI 3.0 instances alike.

A :class:`RealBuffer` holds the Real (FMI 3.0: Float64) variables of one FMU, read or written by one
raw call; its value references are what the instance's :meth:`~riapc.fmi.calls.FmuInstance.layout`
says (FMI 2.0: one per scalar; FMI 3.0: one per array, ``nValues`` the elements), so the master's
loop is the same for both versions.  The calls themselves are bound by the instance
(:meth:`~riapc.fmi.calls.FmuInstance.bind`, :meth:`~riapc.fmi.calls.FmuInstance.stepper`).
"""

from __future__ import annotations

import ctypes
from typing import Any, Callable, Sequence

import numpy as np

from riapc.fmi.calls import FmuInstance

__all__ = ["RealBuffer", "BooleanBuffer", "StepRecord"]


class RealBuffer:
    """Real variables of one FMU, read or written with one raw call; a view per base name.

    ``bases`` are laid out in that order, so a buffer whose first bases are the sources of some
    connections can be handed, as is, to the set call of a buffer holding the destinations in the
    same order (:meth:`setter`).
    """

    def __init__(self, inst: FmuInstance, bases: Sequence[str]) -> None:
        self.inst = inst
        vrs: list[int] = []
        self.slices: dict[str, slice] = {}
        n = 0
        for b in bases:
            refs, k = inst.layout(b)
            self.slices[b] = slice(n, n + k)
            vrs += refs
            n += k
        self.n_vr, self.n = len(vrs), n
        self.vr = (ctypes.c_uint * len(vrs))(*vrs)
        self.val = (ctypes.c_double * n)()
        self.arr = np.ctypeslib.as_array(self.val)

    def view(self, base: str) -> np.ndarray:
        return self.arr[self.slices[base]]

    def getter(self) -> Callable[[], int]:
        """``get() -> status``: read every variable into the buffer."""
        return self.inst.bind("get_real", self.vr, self.n_vr, self.val, self.n)

    def setter(self, values: Any = None) -> Callable[[], int]:
        """``set() -> status``: write the first :attr:`n` values of ``values`` (a ctypes array; default this buffer's)."""
        return self.inst.bind("set_real", self.vr, self.n_vr, self.val if values is None else values, self.n)


class BooleanBuffer:
    """One Boolean variable (fmi2Boolean: an int; fmi3Boolean: a C bool), read with one raw call."""

    def __init__(self, inst: FmuInstance, name: str) -> None:
        self.vr = (ctypes.c_uint * 1)(inst.variables[inst.names(name)[0]].value_reference)
        self.val = (inst.BOOLEAN * 1)()
        self.get = inst.bind("get_boolean", self.vr, 1, self.val, 1)

    @property
    def value(self) -> bool:
        return bool(self.val[0])


class StepRecord:
    """What :meth:`riapc.fmi.master.CoSimulation.advance` records per step: the plant's and the controller's
    output buffers whole (one numpy row each), their two Booleans and the controller's step time.

    ``p`` (steps + 1, plant outputs): row k the plant's outputs at t_k (row k + 1 what it gave after step k:
    the state at t_{k + 1}, tau_applied of [t_k, t_k + h]); ``c`` (steps, controller outputs): the
    controller's after its step k; ``feasible``, ``saturated``, ``compute`` one item per step.
    """

    def __init__(self, steps: int, plant: RealBuffer, controller: RealBuffer) -> None:
        self.p = np.empty((steps + 1, plant.arr.size))
        self.c = np.empty((steps, controller.arr.size))
        self.feasible: list[int] = []
        self.saturated: list[int] = []
        self.compute: list[float] = []

    def fill(self, tr: Any, rows: int, columns: dict[str, slice]) -> None:
        """Write the first ``rows`` complete rows into the trace ``tr``; ``columns``: trace field -> its
        slice of its FMU's buffer (``q``, ``qd``, ``ee_pos``, ``tau_applied`` the plant's, the rest the controller's)."""
        for f in ("q", "qd", "ee_pos"):  # the true state at t_k
            getattr(tr, f)[:rows] = self.p[:rows, columns[f]]
        tr.tau_applied[:rows] = self.p[1:rows + 1, columns["tau_applied"]]
        tr.tau[:rows] = self.c[:rows, columns["tau"]]
        tr.alpha[:rows] = self.c[:rows, columns["alpha"]][:, 0]
        tr.rho[:rows] = self.c[:rows, columns["rho"]][:, 0]
        tr.feasible[:rows] = np.array(self.feasible[:rows], dtype=bool)
        tr.saturated[:rows] = np.array(self.saturated[:rows], dtype=bool)
        tr.compute_s[:rows] = self.compute[:rows]
