"""Variants: a label, a controller and setting overrides, the unit every experiment compares.

A scenario's ``controllers = [...]`` are variants labelled by the controller's name with no
overrides; a ``[[variant]]`` table adds one more::

    [[variant]]
    label = "iapc_h5"            # optional: default the controller's name; used in file names
    controller = "iapc"          # a name of the controller catalogue (riapc.control.catalogue)
    overrides = {horizon = 5, interpolation = "lmt"}   # optional: any ControllerSettings field

``summary.json`` (``"variant"``), the CSV files (``<scenario>_<label>.csv``), the tables and the
figures are keyed by the label, so two variants of one controller sit side by side.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, Mapping, Sequence

from riapc.control import catalogue, schema
from riapc.control.settings import ControllerSettings
from riapc.errors import RiapcError, ScenarioError

__all__ = ["Variant", "from_table", "of_controllers", "check_labels", "grid", "LABEL_RE"]

#: A label is a file-name part: letters, digits, ``_``, ``-``, ``.``, ``+``, ``=``.
LABEL_RE = re.compile(r"[A-Za-z0-9_.+=-]{1,80}")
_KEYS = ("label", "controller", "overrides")


@dataclasses.dataclass(frozen=True)
class Variant:
    """One compared configuration.

    Attributes
    ----------
    label : str
        What results, files and figures are keyed by.
    controller : str
        A catalogue name.
    overrides : tuple of (str, value)
        Settings changed from the scenario's ``[controller]`` table, validated by the schema.
    plant : tuple of (str, float)
    """

    label: str
    controller: str
    overrides: tuple[tuple[str, Any], ...] = ()
    plant: tuple[tuple[str, float], ...] = ()
    """A sweep grid point's fixed values of plant distribution keys (``[axes] mass_scale = [...]``)."""
    scenario: str = ""
    """A sweep's base scenario label (``[sweep] scenario = [...]``); empty: the one base scenario."""

    def settings(self, base: ControllerSettings) -> ControllerSettings:
        """``base`` with the overrides (validated again)."""
        return base.replace(**dict(self.overrides)) if self.overrides else base


def of_controllers(names: Sequence[str]) -> tuple[Variant, ...]:
    """The variants of plain controller names (label = name, no overrides)."""
    return tuple(Variant(n, n) for n in names)


def from_table(row: Any, base: ControllerSettings, where: str, error: type[RiapcError] = ScenarioError) -> Variant:
    """A :class:`Variant` from a ``[[variant]]`` table, validated against the catalogue, the schema
    and the scenario's settings ``base``.

    Raises
    ------
    RiapcError
        ``error`` with one line naming the table, the key and the valid choices.
    """
    if not isinstance(row, Mapping):
        raise error(f"{where}: must be a table with {', '.join(_KEYS)}")
    unknown = sorted(set(row) - set(_KEYS))
    if unknown:
        raise error(f"{where}: {unknown[0]}: unknown key; expected some of {list(_KEYS)} (settings go in overrides)")
    controller = row.get("controller")
    if controller not in catalogue.names():
        raise error(f"{where}.controller: unknown controller {controller!r}; expected one of {list(catalogue.names())}")
    label = row.get("label", controller)
    if not isinstance(label, str) or not LABEL_RE.fullmatch(label):
        raise error(f"{where}.label: {label!r} must be 1-80 letters, digits or _.+=- (it names files)")
    overrides = row.get("overrides", {})
    if not isinstance(overrides, Mapping):
        raise error(f"{where}.overrides: expected a table such as {{horizon = 5}}, got {overrides!r}")
    names = [s.name for s in schema.schema(type(base))]
    for key in overrides:
        if key not in names:
            raise error(f"{where}.overrides.{key}: unknown controller setting; expected one of {names}")
    variant = Variant(label, controller, tuple(sorted(overrides.items())))
    try:
        variant.settings(base)
    except (ValueError, TypeError) as exc:
        raise error(f"{where}.overrides: {exc}") from None
    return variant


def check_labels(variants: Sequence[Variant], where: str, error: type[RiapcError] = ScenarioError) -> None:
    """Refuse two variants with one label (their files would collide)."""
    seen: set[str] = set()
    for v in variants:
        if v.label in seen:
            raise error(f"{where}: two variants are labelled {v.label!r}; give each [[variant]] its own label")
        seen.add(v.label)


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return f"{value:g}" if isinstance(value, float) else str(value)


def grid(bases: Sequence[Variant], axes: Sequence[tuple[str, Sequence[Any]]], plant_keys: Sequence[str]) -> tuple[Variant, ...]:
    """Every base variant crossed with every point of the grid ``axes`` (``(key, values)``, the first
    axis slowest); a key of ``plant_keys`` becomes a fixed plant value, any other a setting override
    (the axis wins over the base's own).  Labels: ``<base label>+<key>=<value>...`` (no axes: the
    bases unchanged).

    Examples
    --------
    >>> [v.label for v in grid(of_controllers(["iapc"]), [("horizon", [5, 10])], ())]
    ['iapc+horizon=5', 'iapc+horizon=10']
    """
    if not axes:
        return tuple(bases)
    points: list[list[tuple[str, Any]]] = [[]]
    for key, values in axes:
        points = [p + [(key, v)] for p in points for v in values]
    out = []
    for b in bases:
        for p in points:
            sets = dict(b.overrides)
            sets.update((k, v) for k, v in p if k not in plant_keys)
            label = b.label + "".join(f"+{k}={_text(v)}" for k, v in p)
            out.append(dataclasses.replace(b, label=label, overrides=tuple(sorted(sets.items())),
                                           plant=tuple((k, float(v)) for k, v in p if k in plant_keys)))
    return tuple(out)
