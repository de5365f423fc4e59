"""The experiment engine: one closed-loop run of a (scenario, controller) pair, in the library or
through the FMUs.  ``riapc run`` and ``riapc sweep`` both run every closed loop through here.

``"library"`` (:class:`LibraryEngine`)
    :func:`riapc.sim.simulate.simulate` with :class:`riapc.model.plant.Plant`.
``"fmu"`` (:class:`FmuEngine`)
    RIAPCController.fmu + PUMA560Plant.fmu under the fixed-step fmpy master of
    :mod:`riapc.fmi.cosim`; :func:`riapc.experiments.fmus.fmu_parameters` expresses the scenario
    through the FMU parameters.

Both start the plant at :meth:`riapc.experiments.scenario.Scenario.start_state` and run
``round((t_stop - t_start) / h)`` control periods.  :func:`run_one` turns a run into an
:class:`Outcome`: the trace, the status (``"ok"`` or ``"diverged"``, with the reason) and the
metrics; a diverged run keeps the rows computed before.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from riapc.control.factory import make_controller
from riapc.control.perturbation import Controller
from riapc.errors import RunnerError
from riapc.experiments.fmus import fmu_parameters, fmu_variable_names
from riapc.experiments.scenario import Scenario
from riapc.fmi import cosim as cs
from riapc.model.plant import Plant
from riapc.sim.metrics import run_metrics
from riapc.sim.simulate import DivergenceError, Trace, simulate

__all__ = ["ENGINES", "FMU_CHUNK_STEPS", "Engine", "LibraryEngine", "FmuEngine", "Outcome", "make_engine", "run_one",
           "steps_of"]

#: Engine names.
ENGINES = ("fmu", "library")
#: Steps per co-simulation chunk (the granularity of the FMU engine's progress callback) [-].
FMU_CHUNK_STEPS = 500

Progress = Callable[[int, int], None]


def steps_of(sc: Scenario) -> int:
    """Control periods of a run of ``sc``: ``round((t_stop - t_start) / h)`` [-]."""
    return int(round((sc.t_stop - sc.t_start) / sc.reference.h))


class Engine(Protocol):
    """What :func:`run_one` needs of an engine."""

    name: str

    def run(self, scenario: Scenario, controller: str, progress: Progress | None = None) -> Trace:
        """One closed loop; raises :class:`DivergenceError` (with the partial trace)."""

    def close(self) -> None:
        """Free what the engine holds."""


#: Controllers a reusing library engine keeps (a sweep worker: one per variant it steps) [-].
MAX_KEPT_CONTROLLERS = 16


class _Same:
    """A dictionary key part that is one object itself (equal only to the same object, which it keeps alive)."""

    __slots__ = ("obj",)

    def __init__(self, obj: Any) -> None:
        self.obj = obj

    def __hash__(self) -> int:
        return id(self.obj)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Same) and other.obj is self.obj


class LibraryEngine:
    """Closed loops in the library (:func:`riapc.sim.simulate.simulate`).

    Parameters
    ----------
    reuse_controllers : bool
        Keep each controller (per name and controller side of the scenario: model, reference and
        settings) and ``reset()`` it before each run, instead of building a new one (what a sweep
        worker does between samples); at most ``max_kept``, the least recently used dropped.
    max_kept : int
    """

    name = "library"

    def __init__(self, reuse_controllers: bool = False, max_kept: int = MAX_KEPT_CONTROLLERS) -> None:
        self.reuse_controllers = bool(reuse_controllers)
        self.max_kept = int(max_kept)
        self._controllers: OrderedDict[tuple[Any, ...], Controller] = OrderedDict()

    def controller(self, sc: Scenario, name: str) -> Controller:
        """The controller ``name`` for the controller side of ``sc`` (reset when re-used).

        Kept controllers are keyed by what they are built from: the name, the model and reference
        objects (by identity: a sweep worker keeps one base scenario) and the settings (by value,
        so every variant of a sweep has its own); the least recently used beyond ``max_kept`` is
        dropped.
        """
        if not self.reuse_controllers:
            return make_controller(name, sc.controller_model, sc.reference, sc.controller_settings)
        key = (name, _Same(sc.controller_model), _Same(sc.reference), sc.controller_settings)
        ctrl = self._controllers.get(key)
        if ctrl is None:
            ctrl = self._controllers[key] = make_controller(name, sc.controller_model, sc.reference, sc.controller_settings)
            while len(self._controllers) > self.max_kept:
                self._controllers.popitem(last=False)
        self._controllers.move_to_end(key)
        ctrl.reset()
        return ctrl

    def run(self, scenario: Scenario, controller: str, progress: Progress | None = None) -> Trace:
        """One closed-loop run; ``progress(done_steps, total_steps)`` every 100 steps.

        Returns
        -------
        Trace
            :func:`steps_of` rows; ``meta``: ``engine = "library"``, ``scenario``, ``controller``.

        Raises
        ------
        DivergenceError
            ``.trace`` holds the rows computed before.
        """
        sc = scenario
        ctrl = self.controller(sc, controller)
        q0, v0 = sc.start_state()
        plant = Plant(sc.plant_model, sc.plant_settings, q0, v0)
        plant.t = sc.t_start
        meta = {"engine": "library", "scenario": sc.name, "controller": controller}
        try:
            tr = simulate(ctrl, plant, sc.reference, sc.t_start, sc.t_stop, progress=progress)
        except DivergenceError as exc:
            exc.trace.meta.update(meta)
            raise
        tr.meta.update(meta)
        return tr

    def close(self) -> None:
        """Drop the kept controllers."""
        self._controllers.clear()


def _concat(parts: Sequence[Trace], meta: Mapping[str, Any]) -> Trace:
    kw = {f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Trace) if f.name != "meta"}
    return Trace(**kw, meta=dict(meta))


def _reason(sim: cs.CoSimulation, exc: cs.FmiCallError) -> str:
    """The refusing FMU's last log line (its reason), else the first line of the error."""
    inst = sim.plant if exc.instance == sim.plant.name else sim.controller
    last = inst.recent(1)
    return last[0] if last else str(exc).splitlines()[0]


def _refused_row(sim: cs.CoSimulation, sc: Scenario, exc: cs.FmiCallError, t: float) -> Trace:
    """Row k of a step an FMU refused at ``t`` = t_k [s]: the plant's state there (a refused step
    leaves it unchanged) and, when the plant refused, the controller's command; ``tau_applied``
    NaN (as :func:`riapc.sim.simulate.simulate` records it)."""
    n = sc.reference.n_joints
    row = Trace.allocate(1, n, t, sc.reference.h)
    row.t[0] = t
    i = sc.reference.index(t)
    row.q_ref[0], row.qd_ref[0] = sc.reference.q[i], sc.reference.qd[i]
    row.tau_applied[0] = np.nan
    try:
        row.q[0], row.qd[0], row.ee_pos[0] = (sim.plant.get(v) for v in ("q_true", "qd_true", "ee_pos"))
    except cs.CosimError:  # the plant cannot even be read: no state at t_k
        row.q[0] = row.qd[0] = row.ee_pos[0] = np.nan
    row.tau[0] = row.alpha[0] = row.rho[0] = np.nan
    if exc.instance == sim.plant.name:  # the controller did its step: its outputs are the command
        try:
            row.tau[0] = sim.controller.get("tau")
            row.alpha[0], row.rho[0] = sim.controller.get("alpha"), sim.controller.get("rho")
            row.feasible[0] = bool(sim.controller.get("feasible"))
        except cs.CosimError:
            pass
    return row


class FmuEngine:
    """Closed loops through RIAPCController.fmu + PUMA560Plant.fmu (:class:`riapc.fmi.cosim.CoSimulation`).

    One pair of FMU instances is kept and re-used (``fmi2Reset`` between runs; new instances
    only when the sample time changes).

    Parameters
    ----------
    fmus : (controller_fmu, plant_fmu)
        The FMU files (:func:`riapc.experiments.fmus.ensure_fmus`).
    chunk_steps : int
        Steps per :meth:`riapc.fmi.cosim.CoSimulation.advance` call (progress granularity).
    """

    name = "fmu"

    def __init__(self, fmus: tuple[str | Path, str | Path], chunk_steps: int = FMU_CHUNK_STEPS) -> None:
        self.fmus = (Path(fmus[0]), Path(fmus[1]))
        self.chunk_steps = int(chunk_steps)
        self.variables = (fmu_variable_names(self.fmus[0]), fmu_variable_names(self.fmus[1]))
        self._sim: cs.CoSimulation | None = None

    def parameters(self, sc: Scenario, controller: str) -> tuple[dict[str, Any], dict[str, Any], Any]:
        """:func:`riapc.experiments.fmus.fmu_parameters` against these FMUs' variables."""
        return fmu_parameters(sc, controller, *self.variables)

    def cosimulation(self, h: float) -> cs.CoSimulation:
        """The kept instances for sample time ``h`` [s]."""
        if self._sim is not None and abs(self._sim.h - h) > 1e-15:
            self._sim.close()
            self._sim = None
        if self._sim is None:
            self._sim = cs.CoSimulation(*self.fmus, h=h)
        return self._sim

    def run(self, scenario: Scenario, controller: str, progress: Progress | None = None) -> Trace:
        """One co-simulated run; ``progress(done_steps, total_steps)`` after every chunk.

        Returns
        -------
        Trace
            ``meta``: ``engine = "fmu"``, ``scenario``, ``controller``, ``wall_s`` and the
            master's; ``compute_s`` is NaN.

        Raises
        ------
        FmuScenarioError
            The scenario cannot be expressed through the FMU parameters.
        DivergenceError
            With ``.trace`` = the rows computed (also when an FMU refused a step).
        """
        sc = scenario
        cp, pp, reference = self.parameters(sc, controller)
        h = sc.reference.h
        steps = steps_of(sc)
        if steps < 1:
            raise RunnerError(f"t_stop: must exceed t_start by one sample of {h} s, got {sc.t_start} .. {sc.t_stop}")
        sim = self.cosimulation(h)
        meta: dict[str, Any] = {"engine": "fmu", "scenario": sc.name, "controller": controller}
        parts: list[Trace] = []
        wall = time.perf_counter()
        sim.start(sc.t_start, cp, pp, reference=reference)
        done = 0
        while done < steps:
            k = min(steps, done + self.chunk_steps)
            try:
                parts.append(sim.advance(sc.t_start + k * h, progress=False))
            except (DivergenceError, cs.CosimError) as exc:
                if exc.trace is not None and exc.trace.t.size:
                    parts.append(exc.trace)
                message = str(exc)
                if isinstance(exc, cs.FmiCallError):  # an FMU refused the step at t_k: add row k
                    rows = sum(p.t.size for p in parts)
                    parts.append(_refused_row(sim, sc, exc, sc.t_start + h * rows))
                    message = f"co-simulation diverged at t = {parts[-1].t[0]:.3f} s: {_reason(sim, exc)}"
                meta["wall_s"] = time.perf_counter() - wall
                partial = _concat(parts, meta) if parts else Trace.allocate(0, sc.reference.n_joints, sc.t_start, h)
                partial.meta.update(meta, error=message)
                raise DivergenceError(message, partial) from exc
            done = k
            if progress is not None:
                progress(done, steps)
        meta["wall_s"] = time.perf_counter() - wall
        meta.update({k: v for k, v in parts[-1].meta.items() if k not in meta})
        return _concat(parts, meta)

    def close(self) -> None:
        """Free the FMU instances."""
        if self._sim is not None:
            self._sim.close()
            self._sim = None


def make_engine(name: str, fmus: tuple[str | Path, str | Path] | None = None, reuse_controllers: bool = False) -> Engine:
    """An engine by name (:data:`ENGINES`); ``fmus`` is required by ``"fmu"``."""
    if name == "library":
        return LibraryEngine(reuse_controllers)
    if name == "fmu":
        if fmus is None:
            raise RunnerError("engine fmu: the FMU files are required (riapc.experiments.fmus.ensure_fmus)")
        return FmuEngine(fmus)
    raise RunnerError(f"engine: expected one of {ENGINES}, got {name!r}")


@dataclasses.dataclass
class Outcome:
    """What one run gave."""

    trace: Trace
    """The rows computed (all of them, or those before the divergence)."""
    status: str
    """``"ok"`` or ``"diverged"``."""
    error: str | None
    """Why the run diverged (None when ok)."""
    wall_s: float
    """Wall time of the run [s]."""
    metrics: dict[str, Any] | None
    """:func:`riapc.sim.metrics.run_metrics` of the trace (``wall_s`` = :attr:`wall_s`); None
    without rows."""

    @property
    def diverged(self) -> bool:
        """The run diverged."""
        return self.status == "diverged"


def run_one(engine: Engine, scenario: Scenario, controller: str, progress: Progress | None = None) -> Outcome:
    """Run ``controller`` on ``scenario`` with ``engine``; a divergence is an outcome, not an error.

    Raises
    ------
    RiapcError
        A run that cannot be set up (e.g. :class:`riapc.errors.FmuScenarioError`).
    """
    t0 = time.perf_counter()
    try:
        tr, status, error = engine.run(scenario, controller, progress), "ok", None
    except DivergenceError as exc:
        tr, status, error = exc.trace, "diverged", str(exc)
    wall = time.perf_counter() - t0
    metrics = None
    if tr.t.size:
        metrics = run_metrics(tr, scenario.controller_settings.dq_max, scenario.disturbances, wall_s=wall)
    return Outcome(tr, status, error, wall, metrics)
