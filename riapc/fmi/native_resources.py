"""The ``resources/`` files of a native FMU besides variables.txt (:mod:`riapc.fmi.native_build`, docs/native_fmu.md).

``model.txt`` (the arm), and the controller's ``settings.txt`` and ``reference.txt`` or the plant's
``plant.txt``, all derived from the library; the same files in the FMI 2.0 and the FMI 3.0 FMUs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from riapc.errors import FmuBuildError
from riapc.fmi import interfaces
from riapc.fmi.interfaces import Interface

__all__ = ["KIND", "binary_kind", "num", "resources"]

#: The binary (``"controller"`` or ``"plant"``) of each table by model name.
KIND = {interfaces.CONTROLLER.model_name: "controller", interfaces.PLANT.model_name: "plant"}


def binary_kind(table: Interface, kind: str | None = None) -> str:
    """``"controller"`` or ``"plant"``: which binary implements ``table`` (by its model name unless given)."""
    k = kind if kind is not None else KIND.get(table.model_name)
    if k not in ("controller", "plant"):
        raise FmuBuildError(f"{table.model_name}: no native binary implements this table (known: {sorted(KIND)}; or pass kind=)")
    return k


def num(x: float) -> str:
    return repr(float(x))


def _rows(a: np.ndarray) -> str:
    return " ".join(num(x) for x in np.asarray(a, float).ravel())


def resources(
    table: Interface, robot: str = "puma560", sample_time: float | None = None, reference: Any = None, kind: str | None = None,
) -> dict[str, str]:  # fmt: skip
    """The ``resources/`` files (name -> text) of the native FMU of ``table``, without variables.txt.

    Parameters
    ----------
    table : Interface
    robot : str
        Any name or URDF that :func:`riapc.model.robots.load` accepts.
    sample_time : float, optional
        Sampling period of the built-in reference [s]; default: the table's ``sample_time`` start.
    reference : riapc.model.reference.Reference, optional
        The controller's built-in reference; default :func:`riapc.model.trajectory.default_reference`.
    """
    from riapc.control.native import model_text, settings_text
    from riapc.control.settings import ControllerSettings
    from riapc.model import plant, robots

    model = robots.load(robot)
    files = {"model.txt": model_text(model)}
    kind = binary_kind(table, kind)
    if kind == "controller":
        defaults = ControllerSettings()
        h = float(sample_time if sample_time is not None else defaults.sample_time)
        settings = defaults if h == defaults.sample_time else defaults.replace(sample_time=h)
        files["settings.txt"] = settings_text(settings)
        if reference is None:
            from riapc.model import trajectory

            reference = trajectory.default_reference(robot, h=h)
        if abs(reference.h - h) > 1e-12 * h or reference.q.shape[1] != model.nv:
            raise FmuBuildError(f"reference: sampled at {reference.h} s for {reference.q.shape[1]} joints, the FMU needs {h} s, {model.nv}")
        lines = ["riapc-reference 1", f"joints {model.nv}", f"samples {reference.n_samples}", f"h {num(reference.h)}",
                 f"t0 {num(reference.t[0])}"]  # fmt: skip
        for k in range(reference.n_samples):
            lines.append("row " + " ".join(_rows(a[k]) for a in (reference.q, reference.qd, reference.qdd, reference.tau)))
        lines.append("end")
        files["reference.txt"] = "\n".join(lines) + "\n"
    else:
        band = plant.PlantSettings(tau_max=np.ones(model.nv)).coulomb_band
        lines = ["riapc-plant 1", f"coulomb_band {num(band)}", f"max_substeps {plant.MAX_SUBSTEPS}",
                 f"max_step {num(plant.MAX_STEP)}", f"scale_range {num(robots.SCALE_RANGE[0])} {num(robots.SCALE_RANGE[1])}",
                 f"payload_mass_max {num(robots.PAYLOAD_MASS_MAX)}", f"payload_offset_max {num(robots.PAYLOAD_OFFSET_MAX)}",
                 "payload_frame ee"]  # fmt: skip
        if model.nv == len(robots.PUMA560_FRICTION.viscous):  # PlantSettings(friction=True): the 6-joint table
            f = robots.PUMA560_FRICTION
            lines += [f"friction_viscous {_rows(f.viscous)}", f"friction_coulomb_pos {_rows(f.coulomb_pos)}",
                      f"friction_coulomb_neg {_rows(f.coulomb_neg)}"]  # fmt: skip
        lines.append("end")
        files["plant.txt"] = "\n".join(lines) + "\n"
    return files
