"""Settings fields that carry their schema: :func:`setting` (a dataclass field with its type, unit,
range, choices and docstring) and :class:`Setting` (one field's schema, which validates and parses
values).  :mod:`riapc.control.settings` declares its fields with it; :mod:`riapc.control.schema` is
the reader every consumer uses.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from riapc.errors import SettingsError

__all__ = ["Setting", "setting", "fields_of", "check", "default_text", "KINDS", "SIZES"]

#: Value kinds of a setting: a real, an integer, a flag, a word, a vector of reals.
KINDS = ("float", "int", "bool", "str", "vector")
#: Sizes of a vector setting: one value per joint, or per stacked state [q; v].
SIZES = ("n", "2n")


@dataclasses.dataclass(frozen=True)
class Setting:
    """One field of the schema.

    Attributes
    ----------
    name : str
    kind : {"float", "int", "bool", "str", "vector"}
    default : Any
        The dataclass default (the paper's section 6.1 value for the PUMA-560).
    doc : str
        The docstring (first sentence: the one-line description).
    unit : str
        Physical unit (``"-"``: dimensionless); for vectors, of each entry.
    low, high : float or None
        Accepted range (of each entry for a vector); ``low_open``: strictly above ``low``.
    choices : tuple of str, optional
        The accepted words of a ``str`` setting.
    size : {"n", "2n"} or None
        A vector's length: one per joint, or per stacked state.
    native : bool or tuple
        True: the native core reads it; False: the native core does not (it ignores it); a tuple:
        the only values the native core implements (others need the numpy core).
    fmu : bool
        A parameter of the controller FMU.
    """

    name: str
    kind: str
    default: Any
    doc: str
    unit: str = "-"
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    choices: tuple[str, ...] | None = None
    size: str | None = None
    native: bool | tuple[Any, ...] = True
    fmu: bool = False

    @property
    def summary(self) -> str:
        """The first sentence of :attr:`doc` (one line)."""
        first = " ".join(self.doc.split()).split(". ")[0]
        return first.rstrip(".")

    def range_text(self) -> str:
        """``"(0, inf)"``, ``"[1, 10000]"``, ``"lm | lt | lmt"``, ``"true | false"`` or ``""``."""
        if self.choices is not None:
            return " | ".join(self.choices)
        if self.kind == "bool":
            return "true | false"
        if self.low is None and self.high is None:
            return ""
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        return f"{'(' if self.low_open or self.low is None else '['}{lo}, {hi}{']' if self.high is not None else ')'}"

    def native_supports(self, value: Any) -> bool:
        """Whether the native core implements this value of the setting (a setting it ignores: yes)."""
        return not isinstance(self.native, tuple) or value in self.native

    # ------------------------------------------------------------------ validation
    def validate(self, value: Any) -> Any:
        """``value`` checked against the schema and normalised (tuples of floats, float, int).

        Raises
        ------
        SettingsError
            One line naming the field, the rule and the value.
        """
        n = self.name
        if self.kind == "vector":
            try:
                arr = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise SettingsError(f"{n}: expected a list of numbers, got {value!r}") from exc
            if arr.size == 0 or not np.all(np.isfinite(arr)):
                raise SettingsError(f"{n}: expected finite numbers, got {value!r}")
            for x in arr:
                self._in_range(float(x), value, "every entry must be")
            return tuple(float(x) for x in arr)
        if self.kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise SettingsError(f"{n}: must be true or false, got {value!r}")
            return bool(value)
        if self.kind == "str":
            if self.choices is not None and value not in self.choices:
                raise SettingsError(f"{n}: expected one of {self.choices}, got {value!r}")
            if not isinstance(value, str):
                raise SettingsError(f"{n}: expected a word, got {value!r}")
            return value
        if self.kind == "int":
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise SettingsError(f"{n}: must be an integer in {self._range_unit()}, got {value!r}")
            self._in_range(int(value), value, "must be an integer")
            return int(value)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not math.isfinite(value):
            raise SettingsError(f"{n}: must be a finite number in {self._range_unit()}, got {value!r}")
        self._in_range(float(value), value, "must be a finite number")
        return float(value)

    def _in_range(self, x: float, value: Any, what: str) -> None:
        lo, hi = self.low, self.high
        if (lo is not None and (x <= lo if self.low_open else x < lo)) or (hi is not None and x > hi):
            raise SettingsError(f"{self.name}: {what} in {self._range_unit()}, got {value!r}")

    def _range_unit(self) -> str:
        return f"{self.range_text() or '(-inf, inf)'}{'' if self.unit == '-' else ' ' + self.unit}"

    def parse(self, text: str) -> Any:
        """The value of ``text`` (``riapc run --set name=text``), validated.

        Reals and integers as Python writes them, ``true``/``false``, a word, or a vector as
        comma-separated reals.
        """
        t = text.strip()
        try:
            if self.kind == "vector":
                value: Any = tuple(float(x) for x in t.strip("[]").split(","))
            elif self.kind == "bool":
                value = {"true": True, "false": False}.get(t.lower(), t)
            elif self.kind == "int":
                value = int(t)
            elif self.kind == "float":
                value = float(t)
            else:
                value = t
        except ValueError:
            raise SettingsError(f"{self.name}: {text!r} is not a {self.kind}; expected {self.range_text() or self.kind}"
                                ) from None
        return self.validate(value)


def setting(default: Any, doc: str, *, unit: str = "-", low: float | None = None, high: float | None = None,
            low_open: bool = False, choices: Sequence[str] | None = None, size: str | None = None,
            native: bool | tuple[Any, ...] = True, fmu: bool = False) -> Any:
    """A dataclass field carrying its schema (see :class:`Setting` for the arguments)."""
    if isinstance(default, bool):
        kind = "bool"
    elif isinstance(default, int):
        kind = "int"
    elif isinstance(default, float):
        kind = "float"
    elif isinstance(default, str):
        kind = "str"
    else:
        kind = "vector"
        default = tuple(float(x) for x in default)
        if size not in SIZES:
            raise SettingsError(f"setting: a vector needs size in {SIZES}, got {size!r}")
    meta = {"riapc_setting": dict(kind=kind, doc=" ".join(doc.split()), unit=unit, low=low, high=high,
                                  low_open=low_open, choices=None if choices is None else tuple(choices),
                                  size=size, native=native, fmu=fmu)}
    return dataclasses.field(default=default, metadata=meta)


def fields_of(cls: type) -> tuple[Setting, ...]:
    """The schema of the settings dataclass ``cls``, in field order."""
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata.get("riapc_setting")
        if meta is None:
            raise SettingsError(f"{f.name}: a settings field without its schema (use riapc.control.fields.setting)")
        out.append(Setting(name=f.name, default=f.default, **meta))
    return tuple(out)


def check(obj: Any) -> None:
    """Validate and normalise every field of a settings dataclass instance in place (``__post_init__``)."""
    for s in fields_of(type(obj)):
        object.__setattr__(obj, s.name, s.validate(getattr(obj, s.name)))


def default_text(s: Setting) -> str:
    """The default as ``--set`` takes it (``0.001``, ``true``, ``75,36,11,8,8,8``)."""
    if s.kind == "vector":
        return ",".join(_exact(x) for x in s.default)
    if s.kind == "bool":
        return "true" if s.default else "false"
    return _exact(s.default) if s.kind == "float" else str(s.default)


def _exact(x: float) -> str:
    """Short (``%g``) when that reads back as ``x``, else Python's round-trip repr."""
    return f"{x:g}" if float(f"{x:g}") == x else repr(x)
