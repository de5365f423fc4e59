"""Every controller by name: builds an entry of the catalogue (:mod:`riapc.control.catalogue`) on its core."""

from __future__ import annotations

import pinocchio as pin

from riapc.control import catalogue
from riapc.control.base import ControllerBase, ReferenceLike
from riapc.control.settings import ControllerSettings
from riapc.errors import SettingsError

__all__ = ["make_controller", "resolve_core", "core_of"]


def resolve_core(name: str, settings: ControllerSettings) -> str:
    """The core that runs controller ``name`` with ``settings`` (what a result records as ``core``).

    ``settings.core = "auto"``: the native core when the catalogue entry has one and it implements
    every setting's value (:meth:`ControllerSettings.native_limits` empty), else the entry's numpy
    core.  An explicit core must implement the controller.

    Raises
    ------
    SettingsError
        An unknown controller name, or an explicit core the controller does not run on.

    Examples
    --------
    >>> from riapc.control.settings import ControllerSettings
from riapc.errors import SettingsError
    >>> resolve_core("riapc", ControllerSettings()), resolve_core("riapc", ControllerSettings(interpolation="lmt"))
    ('native', 'numpy')
    >>> resolve_core("qp_mpc", ControllerSettings())
    'numpy'
    """
    entry = catalogue.get(name)
    if settings.core == "auto":
        if "native" in entry.implementations and not settings.native_limits():
            return "native"
        return "numpy" if "numpy" in entry.implementations else entry.cores[0]
    if settings.core not in entry.implementations:
        raise SettingsError(f"core: {name!r} runs on {list(entry.cores)} only, not {settings.core!r}; "
                            "set core = \"auto\"")
    return settings.core


def make_controller(
    name: str, model: pin.Model, reference: ReferenceLike | None, settings: ControllerSettings | None = None
) -> ControllerBase:
    """A controller by its catalogue name (:func:`riapc.control.catalogue.names`).

    ``settings.core`` picks the implementation (:func:`resolve_core`): "auto" (default: the compiled
    core wherever it implements the settings, else numpy), "native" or "numpy" for
    lq/lq_robust/iapc/riapc; qp_mpc is numpy only.
    Every controller has ``step(t, q, qd, ref=None) -> (tau, StepInfo)``, ``reset()``,
    ``get_state()`` and ``set_state()`` (:class:`riapc.control.base.ControllerLike`).

    Parameters
    ----------
    name : str
        One of :func:`riapc.control.catalogue.names`.
    model : pinocchio.Model
        The controller's (nominal) model.
    reference : ReferenceLike or None
        The built-in reference, or ``None`` for an external reference sample at every step.
    settings : ControllerSettings, optional
        Default: the paper's section 6.1 settings (PUMA-560).

    Raises
    ------
    SettingsError
        An unknown name (the message lists the catalogue), an explicit core that does not run it,
        or settings that do not fit the model or reference.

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
    core = resolve_core(name, settings)
    return catalogue.implementation(name, core).build(name, model, reference, settings)


def core_of(name: str, settings: ControllerSettings | None = None) -> str:
    """:func:`resolve_core` with the default settings when none are given (what a run records as its core).

    Examples
    --------
    >>> from riapc.control.settings import ControllerSettings
    >>> core_of("riapc"), core_of("riapc", ControllerSettings(core="numpy")), core_of("qp_mpc")
    ('native', 'numpy', 'numpy')
    """
    return resolve_core(name, settings if settings is not None else ControllerSettings())
