"""The plain-text forms the C++ core reads (the native FMU reads the same files from its ``resources/``):
:func:`model_text` (a ``pin.Model``, format ``native/include/riapc/model_io.hpp``) and :func:`settings_text`
(:class:`~riapc.control.settings.ControllerSettings`, the fields the settings schema marks ``native``;
``native/src/settings_io.cpp`` reads them).  :mod:`riapc.control.native` re-exports both.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from riapc.control import schema
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.errors import RobotError

__all__ = ["model_text", "settings_text"]

_JOINTS = {
    "JointModelRX", "JointModelRY", "JointModelRZ", "JointModelPX", "JointModelPY", "JointModelPZ",
    "JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned",
}
_VECTORS = (
    "armature", "rotorInertia", "rotorGearRatio", "lowerDryFrictionLimit", "upperDryFrictionLimit", "damping",
    "lowerEffortLimit", "upperEffortLimit", "lowerVelocityLimit", "upperVelocityLimit",
    "lowerPositionLimit", "upperPositionLimit", "positionLimitMargin",
)


def _num(x: float) -> str:
    return repr(float(x))  # shortest string that round-trips to the bit (C's strtod reads it back)


def _nums(values: Any) -> str:
    return " ".join(_num(v) for v in np.asarray(values, dtype=float).ravel())


def _word(name: str, what: str) -> str:
    if not name or any(c.isspace() for c in name):
        raise RobotError(f"{what}: name {name!r} has white space; the native model file cannot hold it")
    return name


def _se3(M: pin.SE3) -> str:
    return _nums(M.rotation) + " " + _nums(M.translation)


def _inertia(Y: pin.Inertia) -> str:
    I = np.asarray(Y.inertia)
    sym = [I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]]  # Pinocchio's Symmetric3 order
    return f"{_num(Y.mass)} {_nums(Y.lever)} {_nums(sym)}"


def model_text(model: pin.Model) -> str:
    """The arm's model as the plain text the C++ core reads (format: ``native/include/riapc/model_io.hpp``).

    Joint tree, placements, inertias, armature, damping, limits and frames, every number to the bit.

    Parameters
    ----------
    model : pinocchio.Model
        Revolute or prismatic joints with nq == nv (what a controller on ``x = [q; v]`` needs).

    Raises
    ------
    RobotError
        A joint type the core does not implement, or a name with white space.
    """
    lines = ["riapc-model 1", f"name {_word(model.name or 'model', 'model')}", f"gravity {_nums(model.gravity.linear)}",
             f"joints {model.njoints - 1}"]
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        if kind not in _JOINTS:
            raise RobotError(f"model: joint {model.names[j]!r} is a {kind}; the native core supports {sorted(_JOINTS)}")
        axis = np.asarray(joint.extract().axis) if "Unaligned" in kind else np.zeros(3)
        lines.append(f"joint {_word(model.names[j], 'joint')} {kind} {model.parents[j]} {_nums(axis)} "
                     f"{_se3(model.jointPlacements[j])}")
        lines.append(f"inertia {_inertia(model.inertias[j])}")
    for name in _VECTORS:
        lines.append(f"vector {name} {_nums(getattr(model, name))}".rstrip())
    lines.append(f"frames {model.nframes - 1}")
    for f in list(model.frames)[1:]:
        lines.append(f"frame {_word(f.name, 'frame')} {f.parentJoint} {f.parentFrame} {int(f.type)} {_se3(f.placement)} "
                     f"{_inertia(f.inertia)}")
    lines.append("end")
    return "\n".join(lines) + "\n"


def settings_text(settings: ControllerSettings) -> str:
    """The settings as the plain text the C++ core reads: one ``name value...`` line per field, then ``end``.

    Raises
    ------
    SettingsError
        A value the native core does not implement (use ``core="numpy"``).  A field the schema
        marks ``native`` that the C++ reader does not know is refused by the C++ reader
        ("unknown setting"); tests/test_settings_schema.py holds both sides against each other.
    """
    fields = settings.to_dict()
    sent = []
    for entry in schema.schema(type(settings)):  # the schema says what the C++ reader reads
        if entry.native is False:
            continue  # not the core's business (qp_mpc's solver, the core choice itself)
        if not entry.native_supports(fields[entry.name]):
            raise SettingsError(f"{entry.name}: the native core implements {list(entry.native)} only, got "
                                f"{fields[entry.name]!r}; use core='numpy'")
        sent.append(entry.name)
    lines = []
    for name in sent:  # the one-value fields too (the C++ reader checks them again)
        value = fields[name]
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            text = _nums(value)
        elif isinstance(value, str):
            text = value
        elif isinstance(value, int):
            text = str(value)
        else:
            text = _num(value)
        lines.append(f"{name} {text}")
    lines.append("end")
    return "\n".join(lines) + "\n"
