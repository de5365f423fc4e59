"""RIAPCController: LQ / LQ+robust / IAPC / RIAPC (riapc.control.controllers) as an FMI 2.0 Co-Simulation slave.

A thin pythonfmu adapter: its variables are those of the table :data:`riapc.fmi.interfaces.CONTROLLER`
(registered by :class:`riapc.fmi.slave.TableSlave`, which also makes every FMI call refuse instead of
raising); here is only what is specific to the controller: build it from the parameters, one
transactional step, and its part of the FMU state.  Interface, units and the master's order:
``docs/fmu.md``.

Timing
------
``tau`` is computed *during* ``fmi2DoStep(t_k, h)`` from the inputs set at ``t_k`` and is readable
right after that call; outputs never change on ``fmi2SetReal``, so the table declares no direct
feedthrough.  A Jacobi master (fmpy's SSP runner, OSP libcosim) therefore closes the loop with one
communication step of delay.  The controller's time is the FMU time ``current_time``.

Notes
-----
* pythonfmu caches Python modules by name across FMUs loaded in one process (PythonFMU issue 228),
  so this module has an FMU-specific name and imports only ``riapc`` (bundled in the resources).
* Every step is all or nothing: the controller state is saved before ``Controller.step`` and put
  back when the step raises, or when an output is not finite or past the table's scale (the
  message names the input largest for its scale).  Bad inputs are refused before, by name.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from riapc.control.factory import make_controller
from riapc.control.settings import ControllerSettings
from riapc.fmi import interfaces, slave
from riapc.fmi import state as fmu_state
from riapc.model import robots

API = slave.PythonFmuApi(Real, Integer, Boolean, String, Fmi2Causality, Fmi2Variability, Fmi2Status)
_INPUTS = ("q", "qd")  # with the built-in reference
_EXTERNAL_INPUTS = ("q", "qd", "q_ref", "qd_ref", "qdd_ref")
_REFERENCES: dict[float, Any] = {}


def _reference(h: float) -> Any:
    """The built-in pick-and-place reference sampled at ``h`` (cached per process)."""
    if h not in _REFERENCES:
        from riapc.model import trajectory

        _REFERENCES[h] = trajectory.default_reference("puma560", h=h)
    return _REFERENCES[h]


class RIAPCController(slave.TableSlave, Fmi2Slave):
    """The paper's perturbation controllers for the PUMA-560 (co-simulation slave)."""

    INTERFACE = interfaces.CONTROLLER
    API = API
    author = "riapc"
    description = "LQ / LQ+robust / IAPC / RIAPC joint-torque controller for the PUMA-560 (riapc.control.controllers)"
    version = "0.1.0"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=interfaces.default_stop_time(), step_size=0.001)
        self._register_table(robots.shared("puma560").nv)
        self._ctrl: Any = None
        self._ctrl_key: tuple | None = None
        self._tau_scale, self._rho_scale = self.INTERFACE["tau"].high, self.INTERFACE["rho"].high  # the outputs' table scales

    # ---------------------------------------------------------------- building
    def _make(self, p: Mapping[str, Any]) -> Any:
        """A controller for the parameters ``p`` (raises SettingsError naming the field)."""
        feeds = self._feeds(p, "settings")  # core = "auto": native where it implements the settings, else numpy
        settings = ControllerSettings().replace(**feeds)
        reference = _reference(settings.sample_time) if self._feed(p, "controller.reference") == interfaces.BUILTIN_REFERENCE else None
        return make_controller(self._feed(p, "controller.name"), robots.shared("puma560"), reference, settings)

    def _on_exit_init(self) -> str | None:
        p = self._params()
        msg = self._check_params(p)
        if msg is not None:
            return msg
        try:
            c = self._make(p)
        except ValueError as exc:  # SettingsError, TrajectoryError, ...
            return f"invalid parameter {exc}"
        self._ctrl, self._ctrl_key = c, self._key(p)
        # Outputs before the first step: the nominal torque at the start time (0 for an external reference).
        self.value("tau")[:] = 0.0 if c.reference is None else c.reference.tau[c.reference.index(self._start_time)]
        self.value("alpha")[0] = 0.0
        self.value("rho")[0] = float(c.state.rho)
        self.value("feasible")[0] = True
        return None

    # ---------------------------------------------------------------- one step
    def _on_step(self, t: float, h: float) -> str | None:
        c = self._ctrl
        hs = c.settings.sample_time
        if not (math.isfinite(h) and abs(h - hs) <= 1e-9 * hs):
            return f"fmi2DoStep: communicationStepSize = {h!r} must equal sample_time = {hs!r} s; step discarded"
        external = c.reference is None
        inputs = _EXTERNAL_INPUTS if external else _INPUTS
        msg = self._check_inputs(inputs, t)
        if msg is not None:
            return msg
        s = self._store
        ref = (s["q_ref"], s["qd_ref"], s["qdd_ref"]) if external else None
        saved = c.get_state()  # all or nothing: put back whatever a refused step changed
        try:
            tau, info = c.step(t, s["q"], s["qd"], ref)
        except Exception as exc:  # noqa: BLE001 - RiccatiError, ControllerInputError, LinAlgError, ...
            c.set_state(saved)
            return f"fmi2DoStep at t = {t}: {exc if isinstance(exc, ValueError) else repr(exc)}; step discarded"
        # The outputs' checks, hot path: -scale <= x <= scale is False for NaN and +-inf too.
        tau_l, rho, alpha, scale = tau.tolist(), info.rho, info.alpha, self._tau_scale
        ok = -self._rho_scale <= rho <= self._rho_scale and 0.0 <= alpha <= 1.0
        for x in tau_l:
            ok = ok and -scale <= x <= scale
        if not ok:
            msg = self._check_outputs(tau_l, info, t, inputs)
            if msg is not None:
                c.set_state(saved)
                return msg
        s["tau"][:] = tau_l
        s["alpha"][0] = alpha
        s["rho"][0] = rho
        s["feasible"][0] = bool(info.feasible)
        return None

    def _check_outputs(self, tau: Any, info: Any, t: float, inputs: tuple[str, ...]) -> str | None:
        """Why the step's outputs cannot be published (None if they can), naming the input behind it."""
        for name, values in (("tau", tau), ("rho", (info.rho,))):
            scale = self.INTERFACE[name].high
            for i, x in enumerate(values):
                if not (math.isfinite(x) and abs(x) <= scale):
                    return (f"output {name}{f'[{i + 1}]' if name == 'tau' else ''} = {float(x)!r} at t = {t} is not a "
                            f"finite value within +-{scale:g} N.m; largest input for its scale: "
                            f"{self._largest_input(inputs)}; step discarded")  # fmt: skip
        if not (math.isfinite(info.alpha) and 0.0 <= info.alpha <= 1.0):
            return f"output alpha = {info.alpha!r} at t = {t} is not in [0, 1]; step discarded"
        return None

    # ---------------------------------------------------------------- FMU state
    def _extra_state(self) -> dict[str, Any]:
        return {"controller_state": None if self._ctrl is None else self._ctrl.state.to_jsonable()}

    def _prepare_restore(self, p: Mapping[str, Any], state: Mapping[str, Any], init_error: str | None) -> Callable[[], None]:
        """Validate the controller part of a blob against the controller it will go to (built here
        if the parameters differ, without touching the instance); return what commits it."""
        data = state["controller_state"]
        if (data is None) != (init_error is not None):
            raise ValueError(f"controller_state {'null' if data is None else 'given'} contradicts init_error = {init_error!r}")
        if data is None:
            return lambda: setattr(self, "_ctrl", None)
        msg = self._check_params(p)
        if msg is not None:
            raise ValueError(msg)
        key = self._key(p)
        target = self._ctrl if self._ctrl is not None and key == self._ctrl_key else self._make(p)
        cs = fmu_state.controller_state(data, target.state)

        def commit() -> None:
            target.set_state(cs)
            self._ctrl, self._ctrl_key = target, key

        return commit

    def _backup(self) -> Any:
        return self._ctrl, self._ctrl_key, None if self._ctrl is None else self._ctrl.get_state()

    def _rollback(self, backup: Any) -> None:
        self._ctrl, self._ctrl_key, st = backup
        if st is not None:
            self._ctrl.set_state(st)
