"""The grid part of a sweep file: ``[axes]`` (one grid) or ``[[grid]]`` blocks (a union of grids), each
crossed with the base scenarios and the controllers into labelled variants (:func:`variants`).

A block::

    [[grid]]
    samples = 8                                   # samples 0 .. 7 (default: [sweep] samples)
    scenario = ["puma_nominal_offset05"]          # optional: some labels of [sweep] scenario = [...]
    controllers = ["iapc"]                        # optional (default: [sweep] controllers, else the scenario's)
    axes = {interpolation = ["lm", "lmt"], ml_input_factor = [1e2, 1e6]}   # optional, as [axes]

Sample ``i`` is the same plant and disturbance in every block (its draws depend on the seed, ``i``
and the scenario's distributions only), so the blocks are compared on paired samples.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

from riapc.control import catalogue, schema
from riapc.errors import SweepError
from riapc.experiments import scenario as scen
from riapc.experiments.sweep.distributions import KEYS
from riapc.experiments.variants import Variant, grid, of_controllers

__all__ = ["Grid", "MAX_SAMPLES", "axes", "controllers", "blocks", "variants"]

#: Largest ``samples`` of a sweep file or grid block [-].
MAX_SAMPLES = 100_000
_GRID_KEYS = ("samples", "scenario", "controllers", "axes")


@dataclasses.dataclass(frozen=True)
class Grid:
    """One block of a sweep's union of grids: samples ``0 .. samples - 1`` of each variant ``labels``."""

    samples: int
    """Number of samples [-] (>= 1)."""
    labels: tuple[str, ...]
    """The variants' labels."""


def samples(value: Any, where: str) -> int:
    """A ``samples`` value: an integer in [1, :data:`MAX_SAMPLES`]."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SweepError(f"{where}: expected an integer >= 1, got {value!r}")
    if value > MAX_SAMPLES:
        raise SweepError(f"{where}: at most {MAX_SAMPLES} per sweep file (every task is held in memory and "
                         f"on the scheduler), got {value}")
    return value


def controllers(value: Any, where: str) -> tuple[str, ...]:
    """A ``controllers`` list: distinct names of the catalogue."""
    if not isinstance(value, list) or not all(isinstance(c, str) for c in value):
        raise SweepError(f"{where}: expected a list of names, got {value!r}")
    return catalogue.check_names(value, where, SweepError)


def axes(table: Any, settings_type: type, where: str) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """An ``[axes]`` table: each key a scalar controller setting (values parsed by the schema) or a
    plant key of :data:`KEYS` (finite numbers), each value a non-empty list."""
    if not isinstance(table, dict):
        raise SweepError(f"{where} must be a table such as {{horizon = [5, 10, 20]}}")
    settings = {s.name: s for s in schema.schema(settings_type)}
    out = []
    for key, values in table.items():
        w = f"{where} {key}"
        if not isinstance(values, list) or not values:
            raise SweepError(f"{w}: expected a non-empty list of values, got {values!r}")
        if key in KEYS:
            for x in values:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise SweepError(f"{w}: expected finite numbers, got {x!r}")
            vals = tuple(float(x) for x in values)
        elif key in settings and settings[key].kind != "vector":
            try:
                vals = tuple(settings[key].validate(x) for x in values)
            except ValueError as exc:
                raise SweepError(f"{w}: {exc}") from None
        else:
            scalars = [n for n, s in settings.items() if s.kind != "vector"]
            raise SweepError(f"{w}: unknown axis; expected a scalar controller setting {scalars} or a plant key {list(KEYS)}")
        if len(set(vals)) != len(vals):
            raise SweepError(f"{w}: repeated values in {values!r}")
        out.append((key, vals))
    return tuple(out)


def blocks(doc: Mapping[str, Any], label: str, default_samples: int | None, scenarios: Sequence[str],
           settings_type: type) -> list[dict[str, Any]]:
    """The grid blocks of a sweep document: ``[[grid]]``'s, else one of ``[sweep] samples`` and ``[axes]``.

    Each is ``{"samples", "scenario" (labels; ``("",)`` for the one base scenario), "controllers"
    (None: the sweep's), "axes", "where"}``.
    """
    if "grid" not in doc:
        if default_samples is None:
            raise SweepError(f"{label}: [sweep] samples: required")
        return [{"samples": default_samples, "scenario": tuple(scenarios) or ("",), "controllers": None,
                 "axes": axes(doc.get("axes", {}), settings_type, f"{label}: [axes]"), "where": f"{label}: [axes]"}]
    if "axes" in doc:
        raise SweepError(f"{label}: [axes] and [[grid]]: use one (the axes of each block go in its axes = {{...}})")
    raw = doc["grid"]
    if not isinstance(raw, list) or not raw or not all(isinstance(g, dict) for g in raw):
        raise SweepError(f"{label}: [[grid]] must be one or more tables with some of {list(_GRID_KEYS)}")
    out = []
    for j, g in enumerate(raw, 1):
        w = f"{label}: [[grid]] {j}"
        for key in g:
            if key not in _GRID_KEYS:
                raise SweepError(f"{w} {key}: unknown key; expected some of {list(_GRID_KEYS)}")
        if "samples" not in g and default_samples is None:
            raise SweepError(f"{w} samples: required (or [sweep] samples for every block)")
        n = samples(g.get("samples", default_samples), f"{w} samples")
        chosen: tuple[str, ...] = tuple(scenarios) or ("",)
        if "scenario" in g:
            if not scenarios:
                raise SweepError(f"{w} scenario: the sweep has one base scenario; list several in "
                                 "[sweep] scenario = [...] to choose some per block")
            v = g["scenario"]
            if not isinstance(v, list) or not v or not all(isinstance(s, str) for s in v):
                raise SweepError(f"{w} scenario: expected a non-empty list of scenario labels {list(scenarios)}, got {v!r}")
            for s in v:
                if s not in scenarios:
                    raise SweepError(f"{w} scenario: unknown scenario label {s!r}; expected some of {list(scenarios)}")
            if len(set(v)) != len(v):
                raise SweepError(f"{w} scenario: repeated labels in {v}")
            chosen = tuple(v)
        ctrls = controllers(g["controllers"], f"{w} controllers") if "controllers" in g else None
        out.append({"samples": n, "scenario": chosen, "controllers": ctrls,
                    "axes": axes(g.get("axes", {}), settings_type, f"{w} axes"), "where": w})
    return out


def variants(block: Mapping[str, Any], default_controllers: Sequence[str], bases: Mapping[str, scen.Scenario],
             axis: bool) -> tuple[Variant, ...]:
    """The variants of one block: each base scenario's controllers (or ``[[variant]]``'s) crossed with
    the block's axes, labelled ``<controller>[+scenario=<label>]+<axis>=<value>...`` (the scenario
    part when the sweep has a scenario axis, ``axis``).

    Raises
    ------
    SweepError
        A variant whose settings the base scenario's schema refuses.
    """
    out: list[Variant] = []
    ctrls = block["controllers"] or tuple(default_controllers)
    for s in block["scenario"]:
        base = bases[s]
        found = of_controllers(ctrls) if ctrls else (base.variants or of_controllers(base.controllers))
        if axis:
            found = tuple(dataclasses.replace(v, label=f"{v.label}+scenario={s}", scenario=s) for v in found)
        for v in grid(found, block["axes"], KEYS):
            try:
                v.settings(base.controller_settings)
            except ValueError as exc:
                raise SweepError(f"{block['where']}: variant {v.label!r}: {exc}") from None
            out.append(v)
    return tuple(out)
