"""The settings schema: each :class:`~riapc.control.settings.ControllerSettings` field's type, unit, range,
choices and docstring, declared once on the field (:func:`setting`) and read by every consumer.

The dataclass validates itself from it (:func:`check`); the controller FMU's parameters
(:mod:`riapc.fmi.interfaces`), the scenario and sweep parsers, ``riapc run --set`` / ``--list-settings``
(:func:`parse`, :func:`format_table`), the native core's settings text and ``docs/settings.md``
(``python -m riapc.control.docgen``) read :func:`schema`; the fields themselves are declared
with :func:`riapc.control.fields.setting`.  Adding a scalar setting is one
``name: type = setting(...)`` line in ``settings.py`` plus its use in the numerics.

Examples
--------
>>> from riapc.control import schema
>>> h = schema.of("horizon")
>>> h.kind, h.unit, h.low, h.high, h.default
('int', 'samples', 1, 10000, 10)
>>> schema.parse("horizon", "5"), schema.parse("interpolation", "lmt"), schema.parse("tau_max", "1,2,3")
(5, 'lmt', (1.0, 2.0, 3.0))
"""

from __future__ import annotations

from typing import Any

from riapc.control.fields import KINDS, Setting, check, default_text, fields_of, setting
from riapc.control import settings as _settings
from riapc.errors import SettingsError

__all__ = ["Setting", "setting", "schema", "of", "check", "parse", "default_text", "format_table", "KINDS"]


def schema(cls: type | None = None) -> tuple[Setting, ...]:
    """The schema of a settings dataclass (default :class:`~riapc.control.settings.ControllerSettings`),
    in field order; read at call time, so a subclass with one more field has one more entry."""
    return fields_of(_settings.ControllerSettings if cls is None else cls)


def of(name: str, cls: type | None = None) -> Setting:
    """The schema entry of ``name``.

    Raises
    ------
    SettingsError
        An unknown name (the message lists the valid ones).
    """
    for s in schema(cls):
        if s.name == name:
            return s
    raise SettingsError(f"{name}: unknown controller setting; expected one of {[s.name for s in schema(cls)]}")


def parse(name: str, text: str, cls: type | None = None) -> Any:
    """:meth:`Setting.parse` of the setting ``name``."""
    return of(name, cls).parse(text)


def format_table(cls: type | None = None) -> str:
    """The schema for a terminal (``riapc run --list-settings``): per setting, one line with its name,
    type, range and unit and default, then its description, indented."""
    items = schema(cls)
    width = max(len(s.name) for s in items)
    lines = []
    for s in items:
        kind = s.kind if s.size is None else f"vector({s.size})"
        rng = s.range_text()
        unit = "" if s.unit == "-" else f" [{s.unit}]"
        lines.append(f"{s.name.ljust(width)}  {kind:<10} {rng}{unit}  default {default_text(s)}")
        lines.append(f"{'':{width}}  {s.summary}")
    return "\n".join(lines)
