"""Settings -> FMU parameter dicts, from the interface tables (what ``riapc run`` / ``riapc sweep`` set).

:func:`controller_parameters` maps ``(ControllerSettings, controller name)`` to the parameters of
RIAPCController.fmu and :func:`plant_parameters` maps the plant's settings, start state and
perturbation to those of PUMA560Plant.fmu; both by each table variable's ``feeds``
(:mod:`riapc.fmi.interfaces`), never by a list of names written again.  What an FMU cannot express
is refused through ``refuse(message) -> Exception`` (default: :class:`riapc.errors.FmuScenarioError`),
so a caller can add its own prefix and hint.  :func:`fmu_variables` lists an FMU's variables.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any, Callable, Container, Mapping

import numpy as np

from riapc.control.settings import ControllerSettings
from riapc.errors import FmuScenarioError
from riapc.fmi import description
from riapc.fmi.interfaces import CONTROLLER, IGNORED_SETTINGS, PLANT, Interface

__all__ = ["controller_parameters", "plant_parameters", "fmu_variables"]

Refuse = Callable[[str], Exception]


def fmu_variables(fmu: str | Path) -> dict[str, dict[str, str]]:
    """``{name: {"causality": ..., "description": ...}}`` of an FMU (:func:`riapc.fmi.description.read`)."""
    return description.read(fmu).as_dict()


def _has(variables: Container[str] | None, base: str) -> bool:
    return variables is None or base in variables or f"{base}[1]" in variables


def _plain(value: Any) -> Any:
    """Tuples and arrays as lists of floats (vector parameters), numpy scalars as Python scalars."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return np.asarray(value, float).tolist()
    return value.item() if isinstance(value, np.generic) else value


def controller_parameters(
    settings: ControllerSettings,
    controller: str,
    variables: Container[str] | None = None,
    reference_source: int = 0,
    refuse: Refuse | None = None,
    table: Interface = CONTROLLER,
) -> dict[str, Any]:
    """The parameters of RIAPCController.fmu for ``settings`` and ``controller``.

    Parameters
    ----------
    settings : ControllerSettings
    controller : str
        One of the table's ``controller`` choices (:data:`riapc.fmi.interfaces.FMU_CONTROLLERS`: the catalogue's FMU entries).
    variables : container of str, optional
        The FMU's variable names (e.g. :func:`fmu_variables`); when given, a setting the table
        feeds is sent only if the FMU has it, and one it lacks must keep its default.
    reference_source : {0, 1}
        0: the FMU's built-in reference; 1: the caller feeds ``q_ref, qd_ref, qdd_ref``.
    refuse : callable, optional
        ``refuse(message) -> Exception`` raised for what the FMU cannot express.
    table : Interface

    Returns
    -------
    dict
        ``{"controller": name, "reference_source": 0|1, <parameter>: value}`` by base name, vectors
        as lists (``"tau_max": [75.0, ...]``).

    Raises
    ------
    FmuScenarioError (or what ``refuse`` returns)
        A controller the FMU does not have, or a non-default setting it has no parameter for.
    """
    refuse = refuse or FmuScenarioError
    var = table.feeding("controller.name")
    offered = tuple(i.name for i in var.items) if var.items is not None else (var.choices or ())
    if controller not in offered:
        raise refuse(f"controller {controller!r} is not in the controller FMU (it has {list(offered)})")
    out: dict[str, Any] = {table.feeding("controller.name").name: controller,
                           table.feeding("controller.reference").name: int(reference_source)}  # fmt: skip
    fed = {v.feeds[len("settings."):]: v for v in table.select("parameter", "settings.")}
    default = ControllerSettings()
    for f in dataclasses.fields(ControllerSettings):
        value = getattr(settings, f.name)
        var = fed.get(f.name)
        if var is not None and _has(variables, var.name):
            out[var.name] = _plain(value) if var.is_vector else value
        elif value != getattr(default, f.name) and f.name not in IGNORED_SETTINGS:
            raise refuse(f"{f.name}: the controller FMU has no such parameter (only the default {getattr(default, f.name)!r})")
    return out


def _events(table: Interface) -> int:
    return sum(1 for v in table if re.fullmatch(r"disturbance\[\d+\]\.time", v.feeds))


def plant_parameters(
    settings: Any,
    q0: Any,
    v0: Any,
    params: Mapping[str, Any],
    variables: Container[str] | None = None,
    refuse: Refuse | None = None,
    table: Interface = PLANT,
) -> dict[str, Any]:
    """The parameters of PUMA560Plant.fmu for a plant.

    Parameters
    ----------
    settings : riapc.model.plant.PlantSettings
        ``tau_max``, ``friction`` (a bool: the FMU knows only the PUMA-560 friction), ``substeps``
        and at most as many ``disturbances`` as the table has events (one kind, one duration).
    q0, v0 : (n,) array_like
        Start state [rad], [rad/s].
    params : mapping
        The perturbation of the true robot: the keywords of :func:`riapc.model.robots.perturbed`
        the table feeds (``payload_mass``, ``mass_scale``, ``length_scale``, ``payload_offset``).
    variables : container of str, optional
        The FMU's variable names; when given, every parameter must exist (``payload_offset`` is
        sent only when non-zero).
    refuse : callable, optional
        ``refuse(message) -> Exception`` raised for what the FMU cannot express.
    table : Interface

    Returns
    -------
    dict
        ``{name: value}`` by base name, vectors as lists.

    Raises
    ------
    FmuScenarioError (or what ``refuse`` returns)
    """
    refuse = refuse or FmuScenarioError
    ps = settings
    n = len(np.ravel(q0))
    if not isinstance(ps.friction, (bool, np.bool_)):
        raise refuse("friction: the plant FMU knows only the PUMA-560 friction (true/false)")
    dist = tuple(ps.disturbances)
    m = _events(table)
    if len(dist) > m:
        raise refuse(f"disturbances: the plant FMU has two disturbance events, the scenario has {len(dist)}"
                     if m == 2 else f"disturbances: the plant FMU has {m} disturbance events, the scenario has {len(dist)}")
    kinds = {d.kind for d in dist}
    if len(kinds) > 1:
        raise refuse(f"disturbance kind: the plant FMU's events share one kind, the scenario has {sorted(kinds)}")
    windowed = [d.duration for d in dist if d.kind in ("sensor_offset", "torque_pulse")]
    if len(set(windowed)) > 1:
        raise refuse(f"disturbance duration: the plant FMU's events share one duration, got {windowed}")
    out: dict[str, Any] = {}
    for var in table.select("parameter"):
        key = var.feeds.split(".", 1)[1] if "." in var.feeds else ""
        if var.feeds == "plant.q0":
            out[var.name] = _plain(q0)
        elif var.feeds == "plant.v0":
            out[var.name] = _plain(v0)
        elif var.feeds.startswith("settings."):
            out[var.name] = _plain(getattr(ps, key))
        elif var.feeds.startswith("perturbed."):
            value = params.get(key, var.start_values(n) if var.is_vector else var.start_values(n)[0])
            if var.is_vector:
                arr = np.asarray(value, float)
                if not np.any(arr != 0.0):
                    continue  # zero: the FMU's default
                if not _has(variables, var.name):
                    raise refuse(f"{var.name} = {arr.tolist()}: the plant FMU has no {var.name} parameter")
            out[var.name] = _plain(value)
        elif var.feeds == "disturbance.kind":
            out[var.name] = dist[0].kind if dist else var.start_values(n)[0]
        elif var.feeds == "disturbance.duration":
            out[var.name] = float(windowed[0]) if windowed else 0.0
        else:
            i, field = re.fullmatch(r"disturbance\[(\d+)\]\.(\w+)", var.feeds).groups()  # type: ignore[union-attr]
            k = int(i) - 1
            if k >= len(dist):
                if field == "size":
                    out[var.name] = [0.0] * n  # event off
                continue
            if not np.any(dist[k].size != 0.0):
                continue  # an all-zero event does nothing, in the library too
            out[var.name] = float(dist[k].time) if field == "time" else np.asarray(dist[k].size, float).tolist()
    if variables is not None:
        missing = [k for k in out if not _has(variables, k)]
        if missing:
            raise refuse(f"the plant FMU lacks the parameters {missing}")
    return out
