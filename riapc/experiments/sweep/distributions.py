"""The ``[distributions]`` table of a sweep file: what is drawn per sample (:class:`Distribution`), and
per base scenario when the sweep has several (``[distributions.<scenario>]``, :func:`table`).

Kinds: ``{kind = "uniform", low, high}``, ``{kind = "normal", mean, std}``, ``{kind = "fixed",
value}``; ``per_link`` on the keys of :data:`PER_LINK_DEFAULT`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from riapc.errors import SweepError

__all__ = ["KEYS", "PER_LINK_DEFAULT", "Distribution", "distribution", "table"]

#: Distribution keys, in the order that fixes their random streams (never reorder; append only).
KEYS = ("payload_mass", "mass_scale", "inertia_scale", "length_scale", "disturbance_scale",
        "disturbance_jitter", "initial_offset")
#: Keys that accept ``per_link`` and their default.
PER_LINK_DEFAULT = {"mass_scale": True, "inertia_scale": True, "length_scale": False, "initial_offset": True}
_KINDS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "fixed": ("value",)}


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


def distribution(key: str, value: Any, where: str) -> Distribution:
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


def table(doc: Any, label: str, scenarios: Sequence[str] = ()) -> tuple[dict[str, Distribution], dict[str, dict[str, Distribution]]]:
    """The ``[distributions]`` table: the distributions of every base scenario, and per scenario label
    of ``scenarios`` (a sweep's scenario axis) its own ones (``[distributions.<label>]``, key by key
    over the common ones).

    Returns
    -------
    common : dict
        Key of :data:`KEYS` -> :class:`Distribution`.
    own : dict
        Scenario label -> (key -> :class:`Distribution`), only the keys that table sets.

    Raises
    ------
    SweepError
        One line naming the file, the key and the valid choices.
    """
    if not isinstance(doc, dict):
        raise SweepError(f"{label}: [distributions] must be a table")
    common: dict[str, Distribution] = {}
    own: dict[str, dict[str, Distribution]] = {}
    for key, value in doc.items():
        if key in KEYS:
            common[key] = distribution(key, value, f"{label}: [distributions]")
        elif key in scenarios:
            if not isinstance(value, dict):
                raise SweepError(f"{label}: [distributions.{key}] must be a table of distributions")
            own[key] = {}
            for k, v in value.items():
                if k not in KEYS:
                    raise SweepError(f"{label}: [distributions.{key}] {k}: unknown key; expected some of {list(KEYS)}")
                own[key][k] = distribution(k, v, f"{label}: [distributions.{key}]")
        else:
            more = f" or a scenario label {list(scenarios)}" if scenarios else ""
            raise SweepError(f"{label}: [distributions] {key}: unknown key; expected some of {list(KEYS)}{more}")
    return common, own
