r"""Co-simulation of the controller and plant FMUs with fmpy: the public names in one place.

The master is split by layer, as in FMPy itself:

* :mod:`riapc.fmi.calls`: the call layer (every FMI status checked in one place; fmpy's
  ``FMICallException`` -> :class:`FmiCallError`, a discarded step -> :class:`StepDiscarded`) and the
  Pythonic layer :class:`FmuInstance` (variables by name, typed from the model description);
  :mod:`riapc.fmi.calls3`: the same for FMI 3.0 (:class:`FmuInstance3`, arrays by base name;
  :func:`open_instance` picks by the FMU's ``fmiVersion``);
* :mod:`riapc.fmi.master`: :class:`CoSimulation`, the fixed-step master wired by name from the
  interface tables (:mod:`riapc.fmi.interfaces`); :func:`cosimulate` (here) runs it once;
* :mod:`riapc.fmi.overhead`: :func:`overhead_benchmark` (library loop vs FMUs).

Only the modules of :mod:`riapc.fmi` import fmpy; nothing in riapc imports pythonfmu.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from riapc.errors import CosimParameterError
from riapc.fmi.calls import STATUS_LABELS, CosimError, FmiCallError, FmuInstance, StepDiscarded
from riapc.fmi.calls3 import FmuInstance3, open_instance
from riapc.fmi.master import CoSimulation
from riapc.fmi.overhead import overhead_benchmark
from riapc.sim.simulate import DivergenceError, Trace

__all__ = [
    "CosimError",
    "FmiCallError",
    "StepDiscarded",
    "CosimParameterError",
    "FmuInstance",
    "FmuInstance3",
    "open_instance",
    "CoSimulation",
    "cosimulate",
    "overhead_benchmark",
    "DivergenceError",
    "STATUS_LABELS",
]


def cosimulate(
    controller_fmu: str | Path,
    plant_fmu: str | Path,
    t_start: float,
    t_stop: float,
    h: float = 0.001,
    controller_params: Mapping[str, Any] | None = None,
    plant_params: Mapping[str, Any] | None = None,
    progress: bool = True,
    order: str = "sequential",
    reference: Any = None,
) -> Trace:
    """Co-simulate the controller and plant FMUs from ``t_start`` to ``t_stop`` (fixed step ``h``).

    A one-shot :class:`CoSimulation` (instantiate, run, free); use the class to run repeatedly.

    Parameters
    ----------
    controller_fmu, plant_fmu : str or Path
        RIAPCController.fmu, PUMA560Plant.fmu.
    t_start, t_stop : float
        [s].
    h : float
        Communication step [s].
    controller_params, plant_params : mapping, optional
        Parameters by name (see :meth:`CoSimulation.start`).
    progress : bool
        Progress on stderr (a tqdm bar on a terminal, else a few plain lines).
    order : {"sequential", "jacobi"}
    reference : riapc.model.trajectory.Reference, optional
        External reference (with ``reference_source = 1``).

    Returns
    -------
    Trace
        (N = round((t_stop - t_start) / h) rows; see :meth:`CoSimulation.advance`.)

    Raises
    ------
    CosimParameterError
        Unknown parameter names (ValueError).
    DivergenceError, StepDiscarded, FmiCallError
        With ``.trace`` = what was computed.
    """
    with CoSimulation(controller_fmu, plant_fmu, h=h, order=order) as cs:
        return cs.run(t_start, t_stop, controller_params, plant_params, progress=progress, reference=reference)
