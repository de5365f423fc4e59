"""Every controller by name: the one place that maps a name of :data:`~riapc.control.settings.CONTROLLERS`
to its class."""

from __future__ import annotations

import pinocchio as pin

from riapc.control.base import ControllerBase, ReferenceLike
from riapc.control.native import NativeController
from riapc.control.perturbation import Controller
from riapc.control.qp_mpc import QPMPCController
from riapc.control.settings import ControllerSettings

__all__ = ["make_controller", "core_of"]


def make_controller(
    name: str, model: pin.Model, reference: ReferenceLike | None, settings: ControllerSettings | None = None
) -> ControllerBase:
    """A controller by name: "lq", "lq_robust", "iapc", "riapc" or "qp_mpc".

    ``settings.core`` picks the implementation of lq/lq_robust/iapc/riapc: "native" (default, the
    compiled core) or "numpy" (the reference); qp_mpc is numpy only.
    Every controller has ``step(t, q, qd, ref=None) -> (tau, StepInfo)``, ``reset()``,
    ``get_state()`` and ``set_state()`` (:class:`riapc.control.base.ControllerLike`).

    Parameters
    ----------
    name : str
        One of :data:`riapc.control.settings.CONTROLLERS`.
    model : pinocchio.Model
        The controller's (nominal) model.
    reference : ReferenceLike or None
        The built-in reference, or ``None`` for an external reference sample at every step.
    settings : ControllerSettings, optional
        Default: the paper's section 6.1 settings (PUMA-560).

    Raises
    ------
    SettingsError
        An unknown name or settings that do not fit the model or reference.

    Examples
    --------
    >>> from riapc.control.factory import make_controller
    >>> from riapc.model import robots, trajectory
    >>> ref = trajectory.default_reference()
    >>> c = make_controller("riapc", robots.puma560(), ref)
    >>> k = ref.index(1.0)
    >>> tau, info = c.step(1.0, ref.q[k] + 0.01, ref.qd[k])
    >>> tau.shape, 0.0 <= info.alpha <= 1.0
    ((6,), True)
    """
    settings = settings if settings is not None else ControllerSettings()
    if name == "qp_mpc":
        return QPMPCController(model, reference, settings)  # numpy only: settings.core does not apply
    if core_of(name, settings) == "native":  # the compiled core (docs/native.md); same interface and state
        return NativeController(name, model, reference, settings)
    return Controller(name, model, reference, settings)


def core_of(name: str, settings: ControllerSettings | None = None) -> str:
    """The implementation :func:`make_controller` builds for ``name`` with ``settings``: ``"native"``
    (the compiled core) or ``"numpy"`` (qp_mpc always; what a run records as its core).

    Examples
    --------
    >>> from riapc.control.settings import ControllerSettings
    >>> core_of("riapc"), core_of("riapc", ControllerSettings(core="numpy")), core_of("qp_mpc")
    ('native', 'numpy', 'numpy')
    """
    settings = settings if settings is not None else ControllerSettings()
    return "numpy" if name == "qp_mpc" else settings.core
