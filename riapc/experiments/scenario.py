"""Scenario files: one TOML file holds every parameter of a run (robot, reference, plant, disturbances,
controller settings, span).  Code reads them; nothing scenario-specific lives in ``riapc``.

Layout (every table optional except ``[scenario]``; unknown keys are errors)::

    [scenario]   name, description, t_start [s], t_stop [s], controllers = [...]
    [robot]      name ("puma560", "ur5", "panda" or a URDF path), motor_inertia
    [reference]  kind = "pick_and_place", waypoints [[x, y, z], ...] [m], segment_time [s], dwell [s]
    [plant]      mass_scale, length_scale, payload_mass [kg], payload_offset [m], friction, substeps,
                 tau_max [N m]   (the true plant's deviations from the controller's model)
    [[disturbance]]  time [s], kind, size [rad | rad/s | N m], duration [s]
    [controller] any field of riapc.control.settings.ControllerSettings (docs/settings.md)
    [[variant]]  label, controller, overrides = {setting = value, ...}  (riapc.experiments.variants;
                 with [[variant]] tables and no controllers = [...], only the variants are compared)

A malformed file raises :class:`ScenarioError` whose one-line message names the file, the key and
the problem.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from riapc.control import catalogue, schema
from riapc.control.settings import ControllerSettings
from riapc.errors import RiapcError, ScenarioError
from riapc.experiments import variants
from riapc.model import plant as pl
from riapc.model import robots, trajectory

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Scenario", "ScenarioError", "load", "from_dict", "from_text", "parse_toml", "available", "resolve"]

_TABLES = {
    "scenario": {"name", "description", "t_start", "t_stop", "controllers"},
    "robot": {"name", "motor_inertia"},
    "reference": {"kind", "waypoints", "segment_time", "dwell"},
    "plant": {"mass_scale", "length_scale", "payload_mass", "payload_offset", "friction", "substeps", "tau_max"},
    "disturbance": {"time", "kind", "size", "duration"},
    "variant": {"label", "controller", "overrides"},
}
#: The table whose keys are the settings schema's (riapc.control.schema), read when a file is parsed.
_SETTINGS_TABLE = "controller"


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """Everything one scenario fixes (built once, shared by every controller of the run)."""

    name: str
    """Short name (used in file names)."""
    description: str
    """Why the scenario is what it is."""
    path: Path | None
    """Where it was read from."""
    controller_model: pin.Model
    """The model the controllers use (nominal)."""
    plant_model: pin.Model
    """The true robot (perturbed copy, or the nominal model itself)."""
    reference: trajectory.Reference
    """The reference the controllers track."""
    controller_settings: ControllerSettings
    """Controller settings (shared by every controller)."""
    plant_settings: pl.PlantSettings
    """Plant limits, friction, integration and disturbances."""
    plant_params: dict[str, Any]
    """The plant deviations as given (mass_scale, length_scale, payload_mass, payload_offset,
    friction, substeps): the FMU parameters."""
    t_start: float
    """Start of the run [s]."""
    t_stop: float
    """End of the run [s]."""
    controllers: tuple[str, ...]
    """The controller of each variant this scenario compares."""
    variants: tuple[variants.Variant, ...] = ()
    """What this scenario compares: one variant per name of ``controllers`` (label = the name) and one
    per ``[[variant]]`` table (:mod:`riapc.experiments.variants`); empty: :attr:`controllers` plain."""
    initial_offset: tuple[float, ...] | None = None
    """(n,) offset added to the reference position at ``t_start`` to start the plant from [rad]
    (None: start on the reference; a sweep sample sets it)."""

    @property
    def disturbances(self) -> tuple[pl.Disturbance, ...]:
        """The scheduled disturbances."""
        return self.plant_settings.disturbances

    def start_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant's state at ``t_start`` (the same for every engine and every controller).

        Returns
        -------
        q0 : (n,) ndarray [rad]
            The reference position at ``t_start`` (+ :attr:`initial_offset`).
        v0 : (n,) ndarray [rad/s]
            The reference velocity at ``t_start``.
        """
        k = self.reference.index(self.t_start)
        q0 = self.reference.q[k].copy() if self.initial_offset is None else self.reference.q[k] + np.asarray(self.initial_offset, float)
        return q0, self.reference.qd[k].copy()

    def with_span(self, t_start: float | None = None, t_stop: float | None = None) -> "Scenario":
        """The same scenario over another span (validated)."""
        t0 = self.t_start if t_start is None else float(t_start)
        t1 = self.t_stop if t_stop is None else float(t_stop)
        _check_span(t0, t1, self.reference, self.name)
        return dataclasses.replace(self, t_start=t0, t_stop=t1)


def _check_span(t0: float, t1: float, ref: trajectory.Reference, where: str) -> None:
    if not (0.0 <= t0 < t1 <= ref.duration + 1e-9):
        raise ScenarioError(f"{where}: [scenario] t_start/t_stop: need 0 <= t_start < t_stop <= {ref.duration:g} s "
                            f"(the reference's duration), got {t0:g} .. {t1:g}")


def scenario_dir() -> Path:
    """The folder of the shipped scenario files.

    Installed, ``scenarios/`` is the package ``riapc.scenarios``; run from a source checkout
    (``python -m pytest`` puts the checkout first on ``sys.path``) it is the top-level folder.
    """
    try:
        return Path(str(importlib.resources.files("riapc.scenarios")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "scenarios"


def available() -> list[str]:
    """Names of the scenario files shipped with riapc."""
    return sorted(p.stem for p in scenario_dir().glob("*.toml"))


def resolve(name_or_path: str | Path) -> Path:
    """A shipped scenario by name, or a TOML path."""
    key = str(name_or_path)
    path = Path(key)
    if path.suffix == ".toml":
        if not path.is_file():
            raise ScenarioError(f"{key}: scenario file does not exist")
        return path
    res = scenario_dir() / f"{key}.toml"
    if not res.is_file():
        raise ScenarioError(f"scenario {key!r}: unknown; shipped ones are {available()} (or give a .toml path)")
    return Path(str(res))


def _get(table: dict[str, Any], key: str, kind: type | tuple[type, ...], default: Any, where: str) -> Any:
    if key not in table:
        return default
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        name = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise ScenarioError(f"{where}.{key}: expected {name}, got {value!r}")
    return value


def _vector(table: dict[str, Any], key: str, default: Any, where: str, n: int | None = None) -> Any:
    if key not in table:
        return default
    value = table[key]
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}.{key}: expected a list of numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{where}.{key}: every value must be finite, got {value!r}")
    if n is not None and arr.shape != (n,):
        raise ScenarioError(f"{where}.{key}: expected {n} values, got {arr.size}")
    return arr


def load(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario (shipped name or TOML path).

    Parameters
    ----------
    name_or_path : str or Path
        A shipped scenario's name (``"nominal"``, ``"uncertain"``: ``scenarios/*.toml``) or the
        path of a TOML file.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line naming the file, the key and the problem.

    Examples
    --------
    >>> from riapc.experiments import scenario
    >>> sc = scenario.load("nominal")
    >>> sc.name, sc.t_start, sc.t_stop, sc.controllers
    ('nominal', 0.0, 23.5, ('lq_robust', 'iapc', 'riapc'))
    >>> [(d.kind, d.time) for d in sc.plant_settings.disturbances]
    [('sensor_offset', 4.8), ('sensor_offset', 16.0)]
    """
    path = resolve(name_or_path)
    return from_dict(parse_toml(path.read_text(), path.name), path.name, path)


def parse_toml(text: str, label: str, error: type[RiapcError] = ScenarioError) -> dict[str, Any]:
    """Parse TOML text (the one TOML reader of riapc: ``tomllib``, or ``tomli`` before Python 3.11).

    Raises
    ------
    RiapcError
        ``error("<label>: not valid TOML: ...")`` (one line).
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{label}: not valid TOML: {exc}") from None


def from_text(text: str, label: str = "<scenario>", path: Path | None = None) -> Scenario:
    """:func:`from_dict` of TOML text (e.g. a scenario sent to a sweep worker)."""
    return from_dict(parse_toml(text, label), label, path)


def from_dict(doc: dict[str, Any], label: str = "<scenario>", path: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML document (see the module docstring)."""
    tables = {**_TABLES, _SETTINGS_TABLE: {s.name for s in schema.schema(ControllerSettings)}}
    for key, value in doc.items():
        if key not in tables:
            raise ScenarioError(f"{label}: unknown table [{key}]; expected one of {sorted(tables)}")
        rows = value if key in ("disturbance", "variant") else [value]
        if key in ("disturbance", "variant") and not isinstance(value, list):
            raise ScenarioError(f"{label}: [{key}] must be an array of tables ([[{key}]])")
        for row in rows:
            if not isinstance(row, dict):
                raise ScenarioError(f"{label}: [{key}] must be a table")
            unknown = set(row) - tables[key]
            if unknown:
                raise ScenarioError(f"{label}: [{key}] {sorted(unknown)[0]}: unknown key; expected one of {sorted(tables[key])}")
    if "scenario" not in doc:
        raise ScenarioError(f"{label}: missing table [scenario]")
    sc = doc["scenario"]
    w = f"{label}: [scenario]"
    name = _get(sc, "name", str, Path(label).stem, w)
    description = _get(sc, "description", str, "", w)

    rb = doc.get("robot", {})
    w = f"{label}: [robot]"
    robot_name = _get(rb, "name", str, "puma560", w)
    motor_inertia = _get(rb, "motor_inertia", bool, True, w)
    try:
        if robot_name == "puma560":
            model = robots.puma560(motor_inertia=motor_inertia)
        else:
            urdf = robot_name
            if robot_name.endswith(".urdf") and path is not None and not Path(robot_name).is_absolute():
                urdf = str(path.parent / robot_name)
            model = robots.load(urdf)
    except ValueError as exc:
        raise ScenarioError(f"{w}.name: {exc}") from None
    n = model.nv

    rf = doc.get("reference", {})
    w = f"{label}: [reference]"
    kind = _get(rf, "kind", str, "pick_and_place", w)
    if kind != "pick_and_place":
        raise ScenarioError(f"{w}.kind: unknown reference kind {kind!r}; expected 'pick_and_place'")
    waypoints = _vector(rf, "waypoints", None, w)
    kwargs: dict[str, Any] = {}
    if "segment_time" in rf:
        kwargs["segment_time"] = _vector(rf, "segment_time", None, w).tolist() if isinstance(rf["segment_time"], list) else _get(rf, "segment_time", float, None, w)
    if "dwell" in rf:
        kwargs["dwell"] = _vector(rf, "dwell", None, w).tolist() if isinstance(rf["dwell"], list) else _get(rf, "dwell", float, None, w)
    cs_table = doc.get("controller", {})
    h = float(cs_table.get("sample_time", 0.001)) if isinstance(cs_table.get("sample_time", 0.001), (int, float)) else 0.001
    try:
        if waypoints is None and not kwargs and robot_name == "puma560" and motor_inertia:
            reference = trajectory.default_reference("puma560", h=h)
        else:
            reference = trajectory.pick_and_place(model, waypoints=waypoints, h=h, **kwargs)
    except ValueError as exc:
        raise ScenarioError(f"{w}: {exc}") from None

    # Controller settings.
    w = f"{label}: [controller]"
    try:
        if robot_name == "puma560":
            settings = ControllerSettings(**cs_table)
        else:
            tau_lim = np.asarray(model.effortLimit, float)
            settings = ControllerSettings.generic(n, tau_max=tau_lim, **cs_table)
        settings.check_joints(n)
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"{w} {exc}") from None

    # Plant.
    pt = doc.get("plant", {})
    w = f"{label}: [plant]"
    mass_scale = _get(pt, "mass_scale", float, 1.0, w)
    length_scale = _get(pt, "length_scale", float, 1.0, w)
    payload_mass = _get(pt, "payload_mass", float, 0.0, w)
    payload_offset = _vector(pt, "payload_offset", np.zeros(3), w, 3)
    friction = _get(pt, "friction", bool, False, w)
    substeps = _get(pt, "substeps", int, 1, w)
    tau_max = _vector(pt, "tau_max", np.asarray(settings.tau_max), w, n)
    try:
        plant_model = (
            model if (mass_scale == 1.0 and length_scale == 1.0 and payload_mass == 0.0)
            else robots.perturbed(model, mass_scale=mass_scale, length_scale=length_scale,
                                  payload_mass=payload_mass, payload_offset=payload_offset)
        )
    except ValueError as exc:
        raise ScenarioError(f"{w} {exc}") from None
    if friction and robot_name != "puma560":
        raise ScenarioError(f"{w}.friction: friction data exist only for the PUMA-560")
    disturbances = []
    for i, row in enumerate(doc.get("disturbance", [])):
        w = f"{label}: [[disturbance]] #{i + 1}"
        try:
            disturbances.append(pl.Disturbance(
                time=_get(row, "time", float, None, w), kind=_get(row, "kind", str, None, w),
                size=_vector(row, "size", None, w, n), duration=_get(row, "duration", float, 0.0, w),
            ))
        except ScenarioError:
            raise
        except (ValueError, TypeError) as exc:
            raise ScenarioError(f"{w} {exc}") from None
        if row.get("time") is None or row.get("kind") is None or row.get("size") is None:
            raise ScenarioError(f"{w}: time, kind and size are required")
    try:
        plant_settings = pl.PlantSettings(tau_max=tau_max, friction=friction, substeps=substeps,
                                          disturbances=tuple(disturbances))
    except ValueError as exc:
        raise ScenarioError(f"{label}: [plant] {exc}") from None

    w = f"{label}: [scenario]"
    t_start = _get(sc, "t_start", float, 0.0, w)
    t_stop = _get(sc, "t_stop", float, reference.duration, w)
    _check_span(t_start, t_stop, reference, label)
    tables = doc.get("variant", [])
    controllers = tuple(_get(sc, "controllers", list, [] if tables else list(catalogue.default_names()), w))
    for c in controllers:
        if c not in catalogue.names():
            raise ScenarioError(f"{w}.controllers: unknown controller {c!r}; expected some of {list(catalogue.names())}")
    found = variants.of_controllers(controllers) + tuple(
        variants.from_table(row, settings, f"{label}: [[variant]] #{i + 1}") for i, row in enumerate(tables))
    variants.check_labels(found, label)
    return Scenario(
        name=name, description=description, path=path, controller_model=model, plant_model=plant_model,
        reference=reference, controller_settings=settings, plant_settings=plant_settings,
        plant_params={"mass_scale": mass_scale, "length_scale": length_scale, "payload_mass": payload_mass,
                      "payload_offset": payload_offset.tolist(), "friction": friction, "substeps": substeps},
        t_start=t_start, t_stop=t_stop, controllers=tuple(v.controller for v in found), variants=found,
    )
