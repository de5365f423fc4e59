r"""The fixed-step co-simulation master of the closed loop (fmpy), wired by name.

Order of one period (``order="sequential"``, the project's order, the same as
:func:`riapc.sim.simulate.simulate`): at :math:`t_k` read the plant's ``q, qd``, set them on the
controller, ``controller.doStep(t_k, h)``, read ``tau_k, alpha, rho, feasible``, set ``tau_k`` on
the plant, ``plant.doStep(t_k, h)``, read ``tau_applied, saturated, ee_pos``.  The controller
computes its output during its step, so the plant integrates :math:`[t_k, t_k + h]` under
:math:`\tau_k` without extra delay.  ``order="jacobi"`` steps both FMUs from the values exchanged
at :math:`t_k` (the plant gets the controller's previous output): the loop an SSP runner or OSP
libcosim closes, with one step of delay.

Every exchanged variable is resolved by name from the model descriptions
(:data:`riapc.fmi.interfaces.CONNECTIONS` and :data:`TRACE_SOURCES`) into value-reference arrays
built once (:func:`riapc.fmi.wiring.wire`, :mod:`riapc.fmi.buffers`); the hot path then calls the raw ctypes functions on them,
bound by each instance to its FMI version (FMI 2.0: ``fmi2GetReal`` of one reference per scalar;
FMI 3.0: ``fmi3GetFloat64`` of one reference per array with ``nValues`` the elements;
:mod:`riapc.fmi.calls3`).  FMU instances are created once per :class:`CoSimulation` and re-used
through ``fmi2Reset`` / ``fmi3Reset`` (fmpy fails after ~1000 instantiations in one process, FMPy
issues 110 / 608).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from riapc.errors import CosimParameterError, FmuError
from riapc.fmi.buffers import StepRecord
from riapc.fmi.calls import CosimError, FmiCallError
from riapc.fmi.calls3 import open_instance
from riapc.fmi.wiring import _BOOLEAN_FIELDS, REFERENCE_INPUTS, TRACE_SOURCES, wire
from riapc.sim.simulate import DivergenceError, Trace

__all__ = ["CoSimulation", "TRACE_SOURCES"]

class CoSimulation:
    """The closed loop RIAPCController.fmu + PUMA560Plant.fmu under a fixed-step master (fmpy; FMI 2.0 or 3.0 FMUs).

    Instantiates each FMU once; :meth:`run` (or :meth:`start` + :meth:`advance`) may be called
    any number of times (``fmi2Reset`` between runs).

    Parameters
    ----------
    controller_fmu, plant_fmu : str or Path
        The FMUs (files or extracted folders).
    h : float
        Communication step = control period [s] (the controller requires ``h == sample_time``).
    order : {"sequential", "jacobi"}
        The master's order (module docstring).
    unzip_dir : str or Path, optional
        Parent folder for the extracted FMUs (default: one temporary folder per FMU).  Whatever a
        CoSimulation extracts is removed by :meth:`close` (also at the end of a ``with`` block, when
        it is garbage-collected, or at exit).
    """

    def __init__(
        self, controller_fmu: str | Path, plant_fmu: str | Path, h: float = 0.001, order: str = "sequential",
        unzip_dir: str | Path | None = None,
    ) -> None:  # fmt: skip
        if not (isinstance(h, (int, float)) and np.isfinite(h) and h > 0):
            raise CosimParameterError(f"h: must be a finite step > 0 s, got {h!r}")
        if order not in ("sequential", "jacobi"):
            raise CosimParameterError(f"order: expected 'sequential' or 'jacobi', got {order!r}")
        self.h = float(h)
        self.order = order
        sub = (lambda s: None) if unzip_dir is None else (lambda s: Path(unzip_dir) / s)
        self.controller = open_instance(controller_fmu, "controller", sub("controller"))
        try:
            self.plant = open_instance(plant_fmu, "plant", sub("plant"))
        except BaseException:
            self.controller.close()
            raise
        w = wire(self.controller, self.plant)
        self._p_out, self._c_out, self._c_in, self._p_in = w.p_out, w.c_out, w.c_in, w.p_in
        self._c_ref, self._c_b, self._p_b = w.c_ref, w.c_b, w.p_b
        self.n_joints = w.n_joints
        self._started = False
        self._used = False
        self._external: Any = None
        self._record_ref: Any = None
        self.t = float("nan")
        self._k = 0

    # ------------------------------------------------------------------ life cycle
    def reset(self) -> None:
        """``fmi2Reset`` / ``fmi3Reset`` both instances (the next :meth:`start` initialises them again)."""
        self.controller.reset()
        self.plant.reset()
        self._started = False

    def close(self) -> None:
        """Free both instances and remove the folders they were extracted into (idempotent)."""
        for inst in (getattr(self, "controller", None), getattr(self, "plant", None)):
            if inst is not None:
                inst.close()

    def __del__(self) -> None:
        try:
            if not sys.is_finalizing():
                self.close()
        except Exception:  # noqa: BLE001 - nothing may escape __del__
            pass

    def __enter__(self) -> "CoSimulation":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def start(
        self, t_start: float, controller_params: Mapping[str, Any] | None = None, plant_params: Mapping[str, Any] | None = None,
        reference: Any = None,
    ) -> None:  # fmt: skip
        """Reset (if used before) and initialise both FMUs at ``t_start``.

        Parameters
        ----------
        t_start : float
            [s]; the controller's time is the FMU time (it picks the built-in reference sample).
        controller_params, plant_params : mapping, optional
            ``{name: value}`` by structured name (``"tau_max[2]"``) or vector base name
            (``"tau_max"``: a sequence, or a scalar for every element); typed from the model
            description.
        reference : riapc.model.trajectory.Reference, optional
            Fed to the controller's ``q_ref, qd_ref, qdd_ref`` inputs each step; required when
            ``controller_params["reference_source"] == 1``.

        Raises
        ------
        CosimParameterError
            Unknown names (all listed), or a parameter the FMU rejected (its message names it).
        """
        controller_params = dict(controller_params or {})
        plant_params = dict(plant_params or {})
        # Check both sets of names before touching the FMUs.
        errors = []
        for inst, params in ((self.controller, controller_params), (self.plant, plant_params)):
            try:
                inst.check_parameters(params)
            except CosimParameterError as exc:
                errors.append(str(exc))
        if errors:
            raise CosimParameterError(" | ".join(errors))
        source = controller_params.get("reference_source", 0)  # a value (0, 1) or an item name ("builtin", "inputs")
        if isinstance(source, str) and "reference_source" in self.controller.variables:
            try:
                source = self.controller.variables["reference_source"].item_value(source)
            except FmuError as exc:
                raise CosimParameterError(str(exc)) from None
        external = source == 1
        if external and reference is None:
            raise CosimParameterError("reference: controller_params['reference_source'] = 1 needs a reference to feed q_ref, qd_ref, qdd_ref")
        if self._used:
            self.reset()
        self._used = True
        self.controller.initialize(t_start, controller_params)
        self.plant.initialize(t_start, plant_params)
        self._external = reference if external else None
        if external:
            self._record_ref = reference
        else:
            from riapc.model import trajectory

            self._record_ref = trajectory.default_reference("puma560", h=self.h)
        self.t = float(t_start)
        self._t0 = float(t_start)
        self._k = 0
        self._started = True

    # ------------------------------------------------------------------ state
    def save(self) -> dict[str, Any]:
        """Both FMUs' serialised states and the master's time: ``{"t", "k", "t0", "controller", "plant"}``."""
        return {"t": self.t, "k": self._k, "t0": self._t0, "controller": self.controller.get_state(), "plant": self.plant.get_state()}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`save` output (into this or another CoSimulation that was :meth:`start`-ed).

        All or nothing: when an FMU refuses its state (it names the bad field), the other FMU and
        the master are put back as they were and :class:`FmiCallError` is raised.

        Raises
        ------
        CosimError
            Not started, or ``state`` is not a :meth:`save` dict.
        FmiCallError
            An FMU refused its part.
        """
        if not self._started:
            raise CosimError("restore: call start() first (the FMUs must be initialised)")
        keys = {"t", "k", "t0", "controller", "plant"}
        if not isinstance(state, Mapping) or set(state) != keys:
            raise CosimError(f"restore: expected a dict with the keys {sorted(keys)} (from save())")
        try:
            t, k, t0 = float(state["t"]), int(state["k"]), float(state["t0"])
            blobs = bytes(state["controller"]), bytes(state["plant"])
        except (TypeError, ValueError) as exc:
            raise CosimError(f"restore: not a save() dict ({exc})") from None
        before = self.controller.get_state()
        self.controller.set_state(blobs[0])
        try:
            self.plant.set_state(blobs[1])
        except BaseException:
            self.controller.set_state(before)
            raise
        self.t, self._k, self._t0 = t, k, t0

    # ------------------------------------------------------------------ stepping
    def advance(self, t_stop: float, progress: bool = True, q_abs_max: float = 100.0) -> Trace:
        """Run from the current time to ``t_stop`` and return the rows of this span.

        Parameters
        ----------
        t_stop : float
            [s]; the number of steps is ``round((t_stop - t) / h)`` (>= 1).
        progress : bool
            Progress on stderr (:func:`riapc.report.progress.progress_bar`: a tqdm bar on a
            terminal, else a few plain lines).
        q_abs_max : float
            Stop with :class:`riapc.sim.simulate.DivergenceError` when a plant ``|q|`` exceeds it [rad].

        Returns
        -------
        Trace
            Row k is time ``t_k``: ``q, qd, ee_pos`` the plant's outputs at ``t_k`` (measured
            values: sensor offsets included), ``q_ref, qd_ref`` the reference sample,
            ``tau, alpha, rho, feasible`` the controller's outputs of its step at ``t_k``,
            ``tau_applied, saturated`` the plant's of its step ``[t_k, t_k + h]``;
            ``compute_s`` the wall time of the controller's ``fmi2DoStep`` (its compute time as
            the host sees it, FMI call included).

        Raises
        ------
        DivergenceError
            ``|q| > q_abs_max`` or non-finite; ``.trace`` holds the computed rows.
        StepDiscarded, FmiCallError
            An FMU refused a step; the message names the instance, the call and the FMU's reason;
            ``.trace`` holds the rows computed before.
        """
        if not self._started:
            raise CosimError("advance: call start() first")
        h = self.h
        steps = int(round((t_stop - self.t) / h))
        if steps < 1:
            raise CosimParameterError(f"t_stop: must exceed the current time {self.t} s by at least one step of {h} s, got {t_stop}")
        n = self.n_joints
        t0 = self._t0
        k0 = self._k
        tr = Trace.allocate(steps, n, t0 + h * k0, h)
        tr.t[:] = t0 + h * (k0 + np.arange(steps))
        c, p = self.controller, self.plant
        chk_c, chk_p = c._check, p._check
        P, C = self._p_out, self._c_out
        # the raw calls bound to their arrays (FMI 2.0 or 3.0: riapc.fmi.buffers); names for the errors
        p_get, c_get, c_getb, p_getb = P.getter(), C.getter(), self._c_b.get, self._p_b.get
        c_set = self._c_in.setter(P.val)  # the plant buffer starts with the sources
        p_set = self._p_in.setter(C.val)  # the controller buffer starts with tau
        c_step, p_step = c.stepper(), p.stepper()
        c_bval, p_bval = self._c_b.val, self._p_b.val
        GET_C, SET_C, GETB_C, STEP_C = (c.HOT[k] for k in ("get_real", "set_real", "get_boolean", "do_step"))
        GET_P, SET_P, GETB_P, STEP_P = (p.HOT[k] for k in ("get_real", "set_real", "get_boolean", "do_step"))
        # each step records the two output buffers whole and the two Booleans; the columns are cut afterwards
        rows = StepRecord(steps, P, C)
        p_rows, c_rows, feasible, saturated, compute = rows.p, rows.c, rows.feasible, rows.saturated, rows.compute
        columns = {f: (P if el == "plant" else C).slices[b] for f, (el, b) in TRACE_SOURCES.items() if f not in _BOOLEAN_FIELDS}
        qa, qb = P.slices["q"].start, P.slices["q"].stop  # what the sensors read: the divergence check
        da, db = P.slices["qd"].start, P.slices["qd"].stop
        p_val = P.val
        isfinite = math.isfinite
        ext = self._external
        rec = self._record_ref
        if ext is not None:
            R = self._c_ref
            ref_set = R.setter()
            ref_views = [(R.view(b), getattr(ext, attr)) for b, attr in REFERENCE_INPUTS.items()]
        if rec is not None:
            idx = np.array([rec.index(t) for t in tr.t])
            tr.q_ref[:] = rec.q[idx]
            tr.qd_ref[:] = rec.qd[idx]
        else:  # pragma: no cover
            tr.q_ref[:] = np.nan
            tr.qd_ref[:] = np.nan
        times = tr.t.tolist()
        jacobi = self.order == "jacobi"
        bar = None
        if progress:  # imported here: the FMUs bundle riapc/fmi, not riapc/report
            from riapc.report.progress import progress_bar

            bar = progress_bar(steps, "cosim", "step", sys.stderr, leave=False)
        perf = time.perf_counter
        wall = perf()
        k = 0
        try:
            chk_p(GET_P, p_get())
            if jacobi:
                chk_c(GET_C, c_get())
            p_rows[0] = P.arr
            for k in range(steps):
                t = times[k]
                if ext is not None:
                    i = ext.index(t)
                    for view, series in ref_views:
                        view[:] = series[i]
                    chk_c(SET_C, ref_set())
                if (status := c_set()) > 1:  # q, qd from the plant
                    chk_c(SET_C, status)
                if jacobi:  # the plant gets the controller's output of the previous step
                    chk_p(SET_P, p_set())
                tic = perf()
                status = c_step(t, h)
                compute.append(perf() - tic)
                if status > 1:
                    chk_c(STEP_C, status)
                if (status := c_get()) > 1:
                    chk_c(GET_C, status)
                if (status := c_getb()) > 1:
                    chk_c(GETB_C, status)
                c_rows[k] = C.arr
                feasible.append(c_bval[0])
                if not jacobi:
                    if (status := p_set()) > 1:  # tau from the controller
                        chk_p(SET_P, status)
                if (status := p_step(t, h)) > 1:
                    chk_p(STEP_P, status)
                if (status := p_get()) > 1:
                    chk_p(GET_P, status)
                if (status := p_getb()) > 1:
                    chk_p(GETB_P, status)
                p_rows[k + 1] = P.arr
                saturated.append(p_bval[0])
                # |q| < q_abs_max and every q, qd finite (the max and min of finite values are exact)
                mq, mqd = p_val[qa:qb], p_val[da:db]
                if not (all(map(isfinite, mq)) and all(map(isfinite, mqd)) and max(mq) < q_abs_max and -q_abs_max < min(mq)):
                    self._k = k0 + k + 1
                    self.t = t0 + h * self._k
                    rows.fill(tr, k + 1, columns)
                    out = tr.truncated(k + 1)
                    out.meta.update(self._meta(time.perf_counter() - wall))
                    raise DivergenceError(f"co-simulation diverged at t = {t + h:.3f} s (|q| > {q_abs_max} rad or non-finite)", out)
                if bar is not None and k % 100 == 99:
                    bar.update(100)
            if bar is not None:
                bar.update(steps - bar.n)  # the last partial hundred: the display closes at the total
        except FmiCallError as exc:
            self._k = k0 + k
            self.t = t0 + h * self._k
            rows.fill(tr, k, columns)
            out = tr.truncated(k)
            out.meta.update(self._meta(time.perf_counter() - wall))
            exc.trace = out
            exc.args = (f"{exc.args[0]}\n(at t = {tr.t[k]:.6f} s; {k} rows computed, see .trace)",)
            raise
        finally:
            if bar is not None:
                bar.close()
        self._k = k0 + steps
        self.t = t0 + h * self._k
        rows.fill(tr, steps, columns)
        tr.meta.update(self._meta(time.perf_counter() - wall))
        return tr

    def _meta(self, wall: float) -> dict[str, Any]:
        return {"engine": "fmpy", "order": self.order, "wall_s": wall, "controller_fmu": str(self.controller.path), "plant_fmu": str(self.plant.path)}

    def run(
        self, t_start: float, t_stop: float, controller_params: Mapping[str, Any] | None = None,
        plant_params: Mapping[str, Any] | None = None, progress: bool = True, reference: Any = None, q_abs_max: float = 100.0,
    ) -> Trace:  # fmt: skip
        """:meth:`start` at ``t_start`` then :meth:`advance` to ``t_stop`` (see both)."""
        self.start(t_start, controller_params, plant_params, reference)
        return self.advance(t_stop, progress=progress, q_abs_max=q_abs_max)
