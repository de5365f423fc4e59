"""Sweep files: parsing and validation (:func:`load_sweep`, :func:`from_dict`) into a :class:`SweepSpec`.

A sweep file (TOML) names a base scenario (:mod:`riapc.experiments.scenario`), the controllers, the number of
samples, a seed and the distributions of the true plant's deviations::

    [sweep]
    name = "payload"                 # optional (default: the file's stem)
    scenario = "uncertain"           # shipped name or TOML path (relative to this file or the cwd)
    controllers = ["lq_robust", "riapc"]   # optional (default: the scenario's)
    samples = 40
    seed = 2024
    t_start = 4.5                    # optional span override [s]
    t_stop = 6.5

    [distributions]                  # every key optional; an absent key keeps the scenario's value
    payload_mass = {kind = "uniform", low = 0.0, high = 1.0}                  # [kg]
    mass_scale = {kind = "normal", mean = 1.0, std = 0.05, per_link = true}   # [-]
    inertia_scale = {kind = "normal", mean = 1.0, std = 0.05}                 # [-] (default: = mass_scale)
    length_scale = {kind = "uniform", low = 0.98, high = 1.02}                # [-]
    disturbance_scale = {kind = "uniform", low = 0.5, high = 1.5}             # [-] factor on each size
    disturbance_jitter = {kind = "normal", mean = 0.0, std = 0.05}            # [s] added to each time
    initial_offset = {kind = "normal", mean = 0.0, std = 0.005}               # [rad] added to q(t_start)

    [axes]                           # optional: a grid crossed with every sample (common random numbers)
    horizon = [5, 10, 20]            # any scalar ControllerSettings field (docs/settings.md)
    ml_input_factor = [1e2, 1e4, 1e6]
    mass_scale = [0.9, 1.1]          # or a key above: that fixed value at the grid point

Each controller (or variant of the base scenario) crossed with each grid point is one variant,
labelled ``<controller>+horizon=5+ml_input_factor=100+mass_scale=0.9``; the results database,
``results.csv``, ``sweep_summary.json`` and the figures are keyed by the label (its ``controller``
column holds it), so a resumed sweep with more grid values computes only the new ones.

Kinds: ``{kind = "uniform", low, high}``, ``{kind = "normal", mean, std}``, ``{kind = "fixed",
value}``.  ``per_link`` (mass_scale, inertia_scale, length_scale, initial_offset) draws one value
per joint instead of one shared value; default true for mass_scale, inertia_scale and
initial_offset, false for length_scale.  disturbance_scale and disturbance_jitter are drawn once
per scheduled disturbance.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from riapc.control import catalogue, schema
from riapc.errors import SweepError
from riapc.experiments import scenario as scen
from riapc.experiments.variants import Variant, check_labels, grid, of_controllers

__all__ = ["SweepError", "KEYS", "MAX_SAMPLES", "Distribution", "SweepSpec", "load_sweep", "from_dict", "base_scenario",
           "scenario_from_text"]

#: Distribution keys, in the order that fixes their random streams (never reorder; append only).
KEYS = ("payload_mass", "mass_scale", "inertia_scale", "length_scale", "disturbance_scale",
        "disturbance_jitter", "initial_offset")
#: Keys that accept ``per_link`` and their default.
PER_LINK_DEFAULT = {"mass_scale": True, "inertia_scale": True, "length_scale": False, "initial_offset": True}
_KINDS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "fixed": ("value",)}
#: Largest ``samples`` of a sweep file [-].
MAX_SAMPLES = 100_000
_SWEEP_KEYS = {"name", "scenario", "controllers", "samples", "seed", "t_start", "t_stop"}


@dataclasses.dataclass(frozen=True)
class Distribution:
    """One sampled quantity.

    Attributes
    ----------
    kind : {"uniform", "normal", "fixed"}
    params : tuple of (name, float)
        ``(("low", a), ("high", b))``, ``(("mean", m), ("std", s))`` or ``(("value", v),)``.
    per_link : bool
        Draw one value per joint (else one value shared by every joint).
    """

    kind: str
    params: tuple[tuple[str, float], ...]
    per_link: bool = False

    def draw(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """``size`` draws, shape ``(size,)`` (a ``fixed`` distribution consumes no randomness)."""
        p = dict(self.params)
        if self.kind == "uniform":
            return rng.uniform(p["low"], p["high"], size)
        if self.kind == "normal":
            return rng.normal(p["mean"], p["std"], size)
        return np.full(size, p["value"])

    def as_dict(self) -> dict[str, Any]:
        """The TOML form (for hashing and the summary)."""
        return {"kind": self.kind, **dict(self.params), "per_link": self.per_link}


def _distribution(key: str, value: Any, where: str) -> Distribution:
    w = f"{where} {key}"
    if not isinstance(value, dict):
        raise SweepError(f"{w}: expected a table such as {{kind = \"uniform\", low = 0.0, high = 1.0}}, got {value!r}")
    kind = value.get("kind")
    if kind not in _KINDS:
        raise SweepError(f"{w}.kind: expected one of {sorted(_KINDS)}, got {kind!r}")
    allowed = {"kind", *_KINDS[kind]} | ({"per_link"} if key in PER_LINK_DEFAULT else set())
    for k in value:
        if k not in allowed:
            raise SweepError(f"{w}.{k}: unknown key for kind {kind!r}; expected some of {sorted(allowed)}")
    params = []
    for name in _KINDS[kind]:
        if name not in value:
            raise SweepError(f"{w}.{name}: required by kind {kind!r}")
        x = value[name]
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise SweepError(f"{w}.{name}: expected a finite number, got {x!r}")
        params.append((name, float(x)))
    p = dict(params)
    if kind == "uniform" and not p["low"] <= p["high"]:
        raise SweepError(f"{w}.high: must be >= low, got low = {p['low']:g}, high = {p['high']:g}")
    if kind == "normal" and p["std"] < 0.0:
        raise SweepError(f"{w}.std: must be >= 0, got {p['std']:g}")
    per_link = value.get("per_link", PER_LINK_DEFAULT.get(key, False))
    if not isinstance(per_link, bool):
        raise SweepError(f"{w}.per_link: expected true or false, got {per_link!r}")
    return Distribution(kind, tuple(params), per_link)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see the module docstring)."""

    name: str
    """Short name."""
    scenario: str
    """The base scenario as resolved: a shipped name or a TOML path."""
    scenario_text: str
    """The base scenario's TOML text (sent to the workers, part of the sweep's identity)."""
    scenario_label: str
    """The base scenario's file name (for messages)."""
    controllers: tuple[str, ...]
    """Controllers (empty: the scenario's)."""
    samples: int
    """Number of samples [-] (>= 1)."""
    seed: int
    """Root seed (>= 0)."""
    t_start: float | None
    """Span override [s] (None: the scenario's)."""
    t_stop: float | None
    """Span override [s] (None: the scenario's)."""
    distributions: Mapping[str, Distribution]
    """Key of :data:`KEYS` -> distribution."""
    path: Path | None = None
    """Where the sweep was read from."""
    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    """The grid: ``(key, values)`` per ``[axes]`` entry, a setting or a plant key of :data:`KEYS`."""
    variants: tuple[Variant, ...] = ()
    """What each sample runs: every controller (or base scenario variant) crossed with the grid
    (:func:`riapc.experiments.variants.grid`); rows, summaries and figures are keyed by the label."""

    @property
    def labels(self) -> tuple[str, ...]:
        """The variant labels (the controllers' names for a sweep without axes)."""
        return tuple(v.label for v in self.variants) or self.controllers

    def variant(self, label: str) -> Variant:
        """The variant of ``label``."""
        for v in self.variants:
            if v.label == label:
                return v
        return Variant(label, label)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file.

    Raises
    ------
    SweepError
        One line naming the file and the key (also for a missing file or a bad base scenario).
    """
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"{path}: sweep file does not exist")
    doc = scen.parse_toml(path.read_text(), path.name, SweepError)
    return from_dict(doc, path.name, path)


def _resolve_scenario(value: str, base: Path | None, where: str) -> tuple[str, Path]:
    candidates = [value]
    if value.endswith(".toml") and base is not None and not Path(value).is_absolute():
        candidates.insert(0, str(base.parent / value))
    for c in candidates:
        if c.endswith(".toml") and Path(c).is_file():
            return c, Path(c)
    try:
        return value, scen.resolve(value)
    except ValueError as exc:
        raise SweepError(f"{where}.scenario: {exc}") from None


def from_dict(doc: Mapping[str, Any], label: str = "<sweep>", path: Path | None = None) -> SweepSpec:
    """Build a :class:`SweepSpec` from a parsed TOML document (see the module docstring).

    The base scenario is loaded once here, so that a bad scenario, span or controller name fails
    before anything runs.
    """
    for key in doc:
        if key not in ("sweep", "distributions", "axes"):
            raise SweepError(f"{label}: unknown table [{key}]; expected [sweep], [distributions] and [axes]")
    if "sweep" not in doc or not isinstance(doc["sweep"], dict):
        raise SweepError(f"{label}: missing table [sweep]")
    sw = doc["sweep"]
    w = f"{label}: [sweep]"
    for key in sw:
        if key not in _SWEEP_KEYS:
            raise SweepError(f"{w} {key}: unknown key; expected some of {sorted(_SWEEP_KEYS)}")
    name = sw.get("name", Path(label).stem)
    if not isinstance(name, str) or not name:
        raise SweepError(f"{w} name: expected a non-empty string, got {name!r}")
    if "scenario" not in sw:
        raise SweepError(f"{w} scenario: required (a shipped scenario name or a TOML path)")
    if not isinstance(sw["scenario"], str):
        raise SweepError(f"{w} scenario: expected a string, got {sw['scenario']!r}")
    for key in ("samples", "seed"):
        if key not in sw:
            raise SweepError(f"{w} {key}: required")
        v = sw[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if key == "samples" else 0):
            raise SweepError(f"{w} {key}: expected an integer >= {1 if key == 'samples' else 0}, got {v!r}")
    if sw["samples"] > MAX_SAMPLES:
        raise SweepError(f"{w} samples: at most {MAX_SAMPLES} per sweep file (every task is held in memory and "
                         f"on the scheduler), got {sw['samples']}")
    span: dict[str, float | None] = {}
    for key in ("t_start", "t_stop"):
        v = sw.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
            raise SweepError(f"{w} {key}: expected a finite number [s], got {v!r}")
        span[key] = None if v is None else float(v)
    controllers = sw.get("controllers", [])
    if not isinstance(controllers, list) or not all(isinstance(c, str) for c in controllers):
        raise SweepError(f"{w} controllers: expected a list of names, got {controllers!r}")
    for c in controllers:
        if c not in catalogue.names():
            raise SweepError(f"{w} controllers: unknown controller {c!r}; expected some of {list(catalogue.names())}")
    if len(set(controllers)) != len(controllers):
        raise SweepError(f"{w} controllers: repeated names in {controllers}")

    dist_doc = doc.get("distributions", {})
    if not isinstance(dist_doc, dict):
        raise SweepError(f"{label}: [distributions] must be a table")
    dists: dict[str, Distribution] = {}
    for key, value in dist_doc.items():
        if key not in KEYS:
            raise SweepError(f"{label}: [distributions] {key}: unknown key; expected some of {list(KEYS)}")
        dists[key] = _distribution(key, value, f"{label}: [distributions]")

    scen_name, scen_path = _resolve_scenario(sw["scenario"], path, w)
    text = scen_path.read_text()
    spec = SweepSpec(
        name=name, scenario=scen_name, scenario_text=text, scenario_label=scen_path.name,
        controllers=tuple(controllers), samples=int(sw["samples"]), seed=int(sw["seed"]),
        t_start=span["t_start"], t_stop=span["t_stop"], distributions=dists, path=path,
    )
    try:
        base = base_scenario(spec, f"{label}: ")
    except SweepError:
        raise
    except ValueError as exc:
        raise SweepError(f"{w} scenario: {exc}") from None
    bases = of_controllers(spec.controllers) if spec.controllers else (base.variants or of_controllers(base.controllers))
    axes = _axes(doc.get("axes", {}), base, label)
    found = grid(bases, axes, KEYS)
    for v in found:
        try:
            v.settings(base.controller_settings)
        except ValueError as exc:
            raise SweepError(f"{label}: variant {v.label!r}: {exc}") from None
    check_labels(found, label, SweepError)
    return dataclasses.replace(spec, controllers=tuple(v.controller for v in bases), axes=axes, variants=found)


def _axes(table: Any, base: scen.Scenario, label: str) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """The ``[axes]`` table: each key a scalar controller setting (values parsed by the schema) or a
    plant key of :data:`KEYS` (finite numbers), each value a non-empty list."""
    if not isinstance(table, dict):
        raise SweepError(f"{label}: [axes] must be a table such as {{horizon = [5, 10, 20]}}")
    settings = {s.name: s for s in schema.schema(type(base.controller_settings))}
    out = []
    for key, values in table.items():
        w = f"{label}: [axes] {key}"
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


def scenario_from_text(text: str, label: str, t_start: float | None, t_stop: float | None,
                       where: str = "") -> scen.Scenario:
    """The base scenario from its TOML text and the sweep's span override (what a worker does)."""
    sc = scen.from_dict(scen.parse_toml(text, label, SweepError), label, None)
    if t_start is not None or t_stop is not None:
        try:
            sc = sc.with_span(t_start, t_stop)
        except ValueError as exc:
            raise SweepError(f"{where}[sweep] t_start/t_stop: {exc}") from None
    return sc


def base_scenario(spec: SweepSpec, where: str = "") -> scen.Scenario:
    """The sweep's base scenario (its span overridden)."""
    return scenario_from_text(spec.scenario_text, spec.scenario_label, spec.t_start, spec.t_stop, where)
