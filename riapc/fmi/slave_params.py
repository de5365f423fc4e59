"""The parameters and the input checks of :class:`riapc.fmi.slave.TableSlave` (a base of it).

The parameters are read back as ``{base name: scalar or tuple}`` (:meth:`ParamsMixin._params`),
checked against their table ranges and choices (:meth:`ParamsMixin._check_params`) and routed by
each variable's ``feeds`` (:meth:`ParamsMixin._feeds`, :meth:`ParamsMixin._feed`); a step's inputs
are checked finite and within their table scale (:meth:`ParamsMixin._check_inputs`).  The mixin
reads what :meth:`riapc.fmi.slave.TableSlave._register_table` sets: ``INTERFACE``, ``n_joints``,
``_store`` and ``_input_plans``.  Like the rest of the slave, it never imports pythonfmu.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from riapc.fmi.interfaces import Interface, Var
from riapc.fmi.slave_state import _CAST

__all__ = ["ParamsMixin"]


class ParamsMixin:
    """Parameters and input checks of a table slave (see the module docstring)."""

    INTERFACE: Interface
    n_joints: int
    _store: dict[str, np.ndarray]
    _input_plans: dict[tuple[str, ...], tuple[tuple[np.ndarray, float | None], ...]]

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

    @staticmethod
    def _word(var: Var, value: Any) -> Any:
        """An enumeration's value as its item name (what the library reads), any other value as it is."""
        return var.item_name(value) if var.items is not None else value

    def _feed(self, p: Mapping[str, Any], feeds: str) -> Any:
        """The parameter value whose ``feeds`` is exactly ``feeds`` (an enumeration: its item name)."""
        var = self.INTERFACE.feeding(feeds)
        return self._word(var, p[var.name])

    def _feeds(self, p: Mapping[str, Any], prefix: str) -> dict[str, Any]:
        """``{feed key: value}`` of the parameters whose ``feeds`` start with ``prefix + "."`` (enumerations by item name)."""
        return {v.feeds[len(prefix) + 1:]: self._word(v, p[v.name]) for v in self.INTERFACE.select("parameter", prefix + ".")}

    def _check_inputs(self, names: tuple[str, ...], t: float) -> str | None:
        """The first non-finite input, or one past its table scale, as a message naming it.

        The hot path compares each value with its scale once (``-high <= x <= high`` is False for
        NaN and +-inf too); only a failing input goes through the naming loop below.
        """
        plan = self._input_plans.get(names)
        if plan is None:
            plan = tuple((self._store[name], self.INTERFACE[name].high) for name in names)
            self._input_plans[names] = plan
        for arr, high in plan:
            if high is None:
                for x in arr.tolist():
                    if not math.isfinite(x):
                        return self._input_message(names, t)
            else:
                for x in arr.tolist():
                    if not -high <= x <= high:
                        return self._input_message(names, t)
        return None

    def _input_message(self, names: Sequence[str], t: float) -> str | None:
        """The message of :meth:`_check_inputs` (the first failing input, in table order), None if none fails."""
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
