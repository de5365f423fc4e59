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

Several base scenarios (issue 19): ``[sweep] scenario = ["a.toml", "b.toml"]`` is the scenario axis,
the slowest one, each labelled by its file's stem (``iapc+scenario=a+horizon=5``); ``[distributions]``
holds for all of them and ``[distributions.a]`` sets scenario ``a``'s own keys over it.  Different
sample counts per setting are a union of grids, ``[[grid]]`` blocks instead of ``[axes]``
(:mod:`riapc.experiments.sweep.grids`)::

    [[grid]]                         # the base settings on 32 samples
    samples = 32
    [[grid]]                         # LMT on samples 0-7 of scenario a
    samples = 8
    scenario = ["a"]
    axes = {interpolation = ["lmt"]}

Sample ``i`` is the same plant and disturbance in every block and at every grid point (common random
numbers).  The scenarios (texts and distributions) are part of the sweep's identity, the blocks are
not: adding a block, a grid value or samples resumes the sweep.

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

from riapc.control.settings import ControllerSettings
from riapc.errors import SweepError
from riapc.experiments import scenario as scen
from riapc.experiments.sweep import grids
from riapc.experiments.sweep.distributions import KEYS, PER_LINK_DEFAULT, Distribution, distribution, table
from riapc.experiments.sweep.grids import MAX_SAMPLES, Grid
from riapc.experiments.variants import LABEL_RE, Variant

__all__ = ["SweepError", "KEYS", "PER_LINK_DEFAULT", "MAX_SAMPLES", "Distribution", "BaseScenario", "Grid",
           "SweepSpec", "load_sweep", "from_dict", "base_scenario", "scenario_from_text"]

_SWEEP_KEYS = {"name", "scenario", "controllers", "samples", "seed", "t_start", "t_stop"}
_distribution = distribution  # the former private name


@dataclasses.dataclass(frozen=True)
class BaseScenario:
    """One base scenario of a sweep's scenario axis (``[sweep] scenario = [...]``)."""

    label: str
    """Its label in the variants' labels (the file's stem, or the shipped name)."""
    scenario: str
    """As resolved: a shipped name or a TOML path."""
    text: str
    """Its TOML text (sent to the workers, part of the sweep's identity)."""
    file_label: str
    """Its file name (for messages)."""
    distributions: Mapping[str, Distribution]
    """Its distributions: the common ``[distributions]`` with its own ``[distributions.<label>]`` over them."""


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see the module docstring)."""

    name: str
    """Short name."""
    scenario: str
    """The base scenario as resolved: a shipped name or a TOML path (the first of a scenario axis)."""
    scenario_text: str
    """The base scenario's TOML text (sent to the workers, part of the sweep's identity)."""
    scenario_label: str
    """The base scenario's file name (for messages)."""
    controllers: tuple[str, ...]
    """Controllers (empty: the scenario's)."""
    samples: int
    """Number of samples [-] (>= 1; with ``[[grid]]`` blocks the largest block's)."""
    seed: int
    """Root seed (>= 0)."""
    t_start: float | None
    """Span override [s] (None: the scenario's)."""
    t_stop: float | None
    """Span override [s] (None: the scenario's)."""
    distributions: Mapping[str, Distribution]
    """Key of :data:`KEYS` -> distribution (of the first scenario of a scenario axis)."""
    path: Path | None = None
    """Where the sweep was read from."""
    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    """The grid: ``(key, values)`` per ``[axes]`` entry, a setting or a plant key of :data:`KEYS`
    (empty with ``[[grid]]`` blocks: each has its own)."""
    variants: tuple[Variant, ...] = ()
    """What each sample runs: every controller (or base scenario variant) crossed with the grid
    (:func:`riapc.experiments.variants.grid`); rows, summaries and figures are keyed by the label."""
    scenarios: tuple[BaseScenario, ...] = ()
    """The scenario axis (``[sweep] scenario = [...]``); empty for one base scenario (the fields above)."""
    grids: tuple[Grid, ...] = ()
    """The union of grids: which variants run on how many samples (one block without ``[[grid]]``)."""

    @property
    def labels(self) -> tuple[str, ...]:
        """The variant labels (the controllers' names for a sweep without axes)."""
        return tuple(v.label for v in self.variants) or self.controllers

    @property
    def scenario_labels(self) -> tuple[str, ...]:
        """The labels of the scenario axis (``("",)``: one base scenario)."""
        return tuple(s.label for s in self.scenarios) or ("",)

    def variant(self, label: str) -> Variant:
        """The variant of ``label``."""
        for v in self.variants:
            if v.label == label:
                return v
        return Variant(label, label)

    def samples_of(self, label: str) -> int:
        """How many samples variant ``label`` runs (its grid block's ``samples``)."""
        for g in self.grids:
            if label in g.labels:
                return g.samples
        return self.samples

    @property
    def tasks(self) -> tuple[tuple[int, str], ...]:
        """Every (sample, label) of the sweep, sample by sample."""
        n = {lab: self.samples_of(lab) for lab in self.labels}
        return tuple((i, lab) for i in range(max(n.values(), default=0)) for lab in self.labels if i < n[lab])

    def for_scenario(self, label: str) -> SweepSpec:
        """The sweep of one base scenario of the axis (its text and distributions in the single-scenario
        fields, its variants only): what :func:`base_scenario` and
        :func:`riapc.experiments.sweep.sample_parameters` read.  ``""`` (or no axis): this sweep."""
        if not self.scenarios or label == "":
            return self
        for s in self.scenarios:
            if s.label == label:
                mine = tuple(v for v in self.variants if v.scenario == label)
                keep = {v.label for v in mine}
                return dataclasses.replace(
                    self, scenario=s.scenario, scenario_text=s.text, scenario_label=s.file_label,
                    distributions=s.distributions, variants=mine, scenarios=(),
                    grids=tuple(Grid(g.samples, tuple(x for x in g.labels if x in keep)) for g in self.grids))
        raise SweepError(f"scenario: unknown label {label!r}; expected one of {list(self.scenario_labels)}")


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
        raise SweepError(f"{where}: {exc}") from None


def _scenario_axis(value: Any, path: Path | None, w: str) -> list[tuple[str, str, Path]]:
    """``[sweep] scenario`` as (label, resolved, path) per base scenario (label "" for a single string)."""
    if isinstance(value, str):
        return [("", *_resolve_scenario(value, path, f"{w}.scenario"))]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise SweepError(f"{w} scenario: expected a scenario (shipped name or TOML path) or a non-empty list of them, "
                         f"got {value!r}")
    out = []
    for v in value:
        label = Path(v).stem if v.endswith(".toml") else v
        if not LABEL_RE.fullmatch(label) or label in KEYS:
            raise SweepError(f"{w} scenario: label {label!r} of {v!r} must be 1-80 letters, digits or _.+=- and not a "
                             f"distribution key (it names the variants and [distributions.<label>])")
        if label in [o[0] for o in out]:
            raise SweepError(f"{w} scenario: two scenarios are labelled {label!r} (the file's stem); rename one")
        out.append((label, *_resolve_scenario(v, path, f"{w}.scenario {label}")))
    return out


def from_dict(doc: Mapping[str, Any], label: str = "<sweep>", path: Path | None = None) -> SweepSpec:
    """Build a :class:`SweepSpec` from a parsed TOML document (see the module docstring).

    The base scenarios are loaded once here, so that a bad scenario, span or controller name fails
    before anything runs.
    """
    for key in doc:
        if key not in ("sweep", "distributions", "axes", "grid"):
            raise SweepError(f"{label}: unknown table [{key}]; expected [sweep], [distributions], [axes] or [[grid]]")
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
        raise SweepError(f"{w} scenario: required (a shipped scenario name or a TOML path, or a list of them)")
    if "seed" not in sw:
        raise SweepError(f"{w} seed: required")
    if isinstance(sw["seed"], bool) or not isinstance(sw["seed"], int) or sw["seed"] < 0:
        raise SweepError(f"{w} seed: expected an integer >= 0, got {sw['seed']!r}")
    if "samples" not in sw and "grid" not in doc:
        raise SweepError(f"{w} samples: required")
    samples = grids.samples(sw["samples"], f"{w} samples") if "samples" in sw else None
    span: dict[str, float | None] = {}
    for key in ("t_start", "t_stop"):
        v = sw.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
            raise SweepError(f"{w} {key}: expected a finite number [s], got {v!r}")
        span[key] = None if v is None else float(v)
    controllers = grids.controllers(sw.get("controllers", []), f"{w} controllers")

    found = _scenario_axis(sw["scenario"], path, w)
    axis = found[0][0] != ""
    common, own = table(doc.get("distributions", {}), label, [f[0] for f in found] if axis else [])
    bases_ = tuple(BaseScenario(lab, res, p.read_text(), p.name, {**common, **own.get(lab, {})}) for lab, res, p in found)
    first = bases_[0]
    spec = SweepSpec(
        name=name, scenario=first.scenario, scenario_text=first.text, scenario_label=first.file_label,
        controllers=controllers, samples=samples or 1, seed=int(sw["seed"]),
        t_start=span["t_start"], t_stop=span["t_stop"], distributions=first.distributions, path=path,
        scenarios=bases_ if axis else (),
    )
    loaded: dict[str, scen.Scenario] = {}
    for s in spec.scenario_labels:
        try:
            loaded[s] = base_scenario(spec.for_scenario(s), f"{label}: ")
        except SweepError:
            raise
        except ValueError as exc:
            raise SweepError(f"{w} scenario{' ' + s if s else ''}: {exc}") from None
    shape = {s: (b.controller_model.nv, len(b.disturbances)) for s, b in loaded.items()}
    if len(set(shape.values())) > 1:
        raise SweepError(f"{w} scenario: the scenarios must have one number of joints and of disturbances (the results "
                         f"table has one layout), got (joints, disturbances) {shape}")
    blocks = grids.blocks(doc, label, samples, [s.label for s in spec.scenarios], ControllerSettings)
    variants: list[Variant] = []
    made: list[Grid] = []
    where: dict[str, str] = {}
    for b in blocks:
        vs = grids.variants(b, controllers, loaded, axis)
        for v in vs:
            if v.label in where:
                raise SweepError(f"{b['where']}: two variants are labelled {v.label!r} (also in {where[v.label]}); "
                                 "give the blocks different axes, controllers or scenarios")
            where[v.label] = b["where"].removeprefix(f"{label}: ")
        variants += vs
        made.append(Grid(b["samples"], tuple(v.label for v in vs)))
    ctrls = tuple(dict.fromkeys(v.controller for v in variants))
    return dataclasses.replace(spec, controllers=ctrls, samples=max(g.samples for g in made),
                               axes=blocks[0]["axes"] if "grid" not in doc else (), variants=tuple(variants),
                               grids=tuple(made))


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
    """The sweep's base scenario (its span overridden; the first of a scenario axis: see
    :meth:`SweepSpec.for_scenario`)."""
    return scenario_from_text(spec.scenario_text, spec.scenario_label, spec.t_start, spec.t_stop, where)
