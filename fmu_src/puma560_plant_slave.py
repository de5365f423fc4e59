"""PUMA560Plant: the true PUMA-560 (riapc.model.plant.Plant) as an FMI 2.0 Co-Simulation slave.

The plant is stepped by compiled code: :class:`riapc.model.native_plant.NativePlant`, the native
plant FMU's C++ (RK4 + Pinocchio's ABA) in ``riapc._native``, equal to the numpy ``Plant`` to the
bit; where ``riapc._native`` is not built, the numpy ``Plant`` itself (as the controller's
``core = "auto"``).

A thin pythonfmu adapter: its variables are those of the table :data:`riapc.fmi.interfaces.PLANT`
(registered by :class:`riapc.fmi.slave.TableSlave`, which also makes every FMI call refuse instead of
raising); here is only what is specific to the plant: build it from the parameters (each table
range is checked by name at initialisation: an impossible mass, scale, start state or sub-step count
is refused there), one step (all or nothing: a step whose result is not finite, or longer than
``riapc.model.plant.MAX_STEP``, is discarded and the last good state kept), and its part of the FMU
state.  Interface and units: ``docs/fmu.md``.

Notes
-----
* pythonfmu caches Python modules by name across FMUs loaded in one process (PythonFMU issue 228),
  so this module has an FMU-specific name and imports only ``riapc`` (bundled in the resources).
* No Python exception escapes an FMI call (the C wrapper would turn it into fmi2Fatal and drop the
  instance): bad inputs are logged by name and value and ``do_step`` returns ``False``
  (fmi2Discard); invalid parameters are logged by name in ``exit_initialization_mode`` with status
  fmi2Error (pythonfmu 0.7.0 ignores its return value) and every later ``fmi2DoStep`` returns
  fmi2Discard until the instance is reset and given valid parameters.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping

import numpy as np
from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from riapc.fmi import interfaces, slave
from riapc.fmi import state as fmu_state
from riapc.model import native_plant, robots
from riapc.model.plant import MAX_STEP, Disturbance, Plant, PlantSettings

API = slave.PythonFmuApi(Real, Integer, Boolean, String, Fmi2Causality, Fmi2Variability, Fmi2Status)


class PUMA560Plant(slave.TableSlave, Fmi2Slave):
    """The true PUMA-560 under zero-order-hold joint torques (co-simulation slave)."""

    INTERFACE = interfaces.PLANT
    API = API
    author = "riapc"
    description = "PUMA-560 rigid-body plant (Pinocchio ABA + RK4), torque saturation, friction, disturbances"
    version = "0.1.0"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=interfaces.default_stop_time(), step_size=0.001)
        self._register_table(robots.shared("puma560").nv)
        self._plant: Plant | native_plant.NativePlant | None = None
        self._plant_key: tuple | None = None
        self._native = native_plant.available()
        # The output arrays, written in one call by NativePlant.publish (the store's arrays never move).
        self._outs = tuple(self.value(name) for name in ("q", "qd", "q_true", "qd_true", "tau_applied", "ee_pos"))

    # ---------------------------------------------------------------- building
    def _make(self, p: Mapping[str, Any]) -> Plant | native_plant.NativePlant:
        """A plant for the parameters ``p`` (raises RobotError / PlantError naming the field)."""
        perturb = {k: (np.array(x, float) if isinstance(x, tuple) else x) for k, x in self._feeds(p, "perturbed").items()}
        model = robots.perturbed(robots.shared("puma560"), **perturb)
        kind, duration = self._feed(p, "disturbance.kind"), self._feed(p, "disturbance.duration")
        events = []
        i = 1
        while f"disturbance[{i}].time" in {v.feeds for v in self.INTERFACE}:
            size = np.array(self._feed(p, f"disturbance[{i}].size"), float)
            if np.any(size != 0.0):  # an all-zero event is off
                events.append(Disturbance(time=self._feed(p, f"disturbance[{i}].time"), kind=kind, size=size, duration=duration))
            i += 1
        settings = PlantSettings(**self._feeds(p, "settings"), disturbances=tuple(events))
        make = native_plant.NativePlant if self._native else Plant
        return make(model, settings, np.array(self._feed(p, "plant.q0"), float), np.array(self._feed(p, "plant.v0"), float))

    def _publish(self) -> None:
        p, v = self._plant, self.value
        if self._native:
            v("saturated")[0] = p.publish(*self._outs)
            return
        q, qd = p.measure()
        v("q")[:] = q
        v("qd")[:] = qd
        v("q_true")[:] = p.state.q
        v("qd_true")[:] = p.state.v
        v("tau_applied")[:] = p.state.tau_applied
        v("saturated")[0] = bool(p.state.saturated)
        v("ee_pos")[:] = p.ee_pos

    def _on_enter_init(self) -> None:
        self.value("q")[:] = self.value("q_start")
        self.value("qd")[:] = self.value("qd_start")

    def _on_exit_init(self) -> str | None:
        p = self._params()
        msg = self._check_params(p)
        if msg is not None:
            return msg
        try:
            plant = self._make(p)
        except ValueError as exc:  # RobotError, PlantError
            return f"invalid parameters: {exc}"
        self._plant, self._plant_key = plant, self._key(p)
        self._publish()
        return None

    # ---------------------------------------------------------------- one step
    def _on_step(self, t: float, h: float) -> str | None:
        msg = self._check_inputs(("tau",), t)
        if msg is not None:
            return msg.replace("is not finite", "is not a finite torque")
        if not (math.isfinite(h) and 0.0 < h <= MAX_STEP):
            return f"fmi2DoStep: communicationStepSize = {h!r} must be > 0 and <= {MAX_STEP:g} s; step discarded"
        plant, t_before = self._plant, self._plant.t
        try:
            plant.t = t
            plant.step(self.value("tau"), h)  # all or nothing: a non-finite result keeps the state
        except ValueError as exc:  # PlantStepError, PlantError
            plant.t = t_before
            return f"fmi2DoStep at t = {t}: {exc}; step discarded"
        self._publish()
        return None

    # ---------------------------------------------------------------- FMU state
    def _extra_state(self) -> dict[str, Any]:
        return {"plant": None if self._plant is None else self._plant.state.to_dict()}

    def _prepare_restore(self, p: Mapping[str, Any], state: Mapping[str, Any], init_error: str | None) -> Callable[[], None]:
        """Validate the plant part of a blob against the plant it will go to (built here if the
        parameters differ, without touching the instance); return what commits it."""
        data = state["plant"]
        if (data is None) != (init_error is not None):
            raise ValueError(f"plant {'null' if data is None else 'given'} contradicts init_error = {init_error!r}")
        if data is None:
            return lambda: setattr(self, "_plant", None)
        msg = self._check_params(p)
        if msg is not None:
            raise ValueError(msg)
        key = self._key(p)
        target = self._plant if self._plant is not None and key == self._plant_key else self._make(p)
        ps = fmu_state.plant_state(data, target.n, len(target.settings.disturbances))

        def commit() -> None:
            target.set_state(ps)
            self._plant, self._plant_key = target, key
            self._publish()

        return commit

    def _backup(self) -> Any:
        return self._plant, self._plant_key, None if self._plant is None else self._plant.get_state()

    def _rollback(self, backup: Any) -> None:
        self._plant, self._plant_key, st = backup
        if st is not None:
            self._plant.set_state(st)
