"""The controller catalogue: every controller riapc has, the one place its name is written.

Every consumer reads this table at run time: the factory (:func:`riapc.control.factory.make_controller`),
both cores, the CLI's choices and help, scenario and sweep validation, the controller FMU's
``controller`` parameter (:mod:`riapc.fmi.interfaces`), the engines, ``riapc bench``, the figures and
``docs/settings.md``.  Adding a controller is one :class:`ControllerEntry` in :data:`CATALOGUE` plus
its code.

Examples
--------
>>> from riapc.control import catalogue
>>> catalogue.names()
('lq', 'lq_robust', 'iapc', 'riapc', 'qp_mpc', 'nmpc_acados')
>>> catalogue.get("riapc").cores
('native', 'numpy')
>>> catalogue.fmu_names()
('lq', 'lq_robust', 'iapc', 'riapc')
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any, Mapping

from riapc.errors import SettingsError

__all__ = ["ControllerEntry", "CATALOGUE", "CORES", "names", "get", "check_names", "fmu_names", "default_names", "core_names",
           "implementation"]

#: Every implementation ("core") a controller can run on, by name: the compiled C++ core
#: (riapc.control.native, docs/native.md) and the numpy reference (riapc.control.perturbation).
CORES = ("native", "numpy")

#: Settings every linearising controller reads (model, LQ gain, Newton-Kleinman updates).
_LQ = ("sample_time", "state_weight", "input_weight", "tau_max", "relinearize_every", "discretization",
       "gain_tolerance", "newton_max_iterations", "core")
#: Settings of the robust term (12)-(16).
_ROBUST = ("epsilon", "robust_weight", "robust_surface", "gamma", "adapt_state_weight", "adapt_input_weight",
           "rho_start", "rho_sensitivity", "rho_cost_torque")
#: Settings of the interpolation (LP (11), ML gain, look-ahead).
_INTERP = ("ml_state_factor", "ml_input_factor", "dq_max", "horizon", "lookahead", "interpolation")


@dataclasses.dataclass(frozen=True)
class ControllerEntry:
    """One controller of the catalogue.

    Attributes
    ----------
    name : str
        The name users write (CLI, scenario files, the FMU's ``controller`` parameter).
    description : str
        One line for help texts and docs.
    implementations : mapping of str to str
        ``core -> "module:Class"``, the cores that implement it, the preferred (``core = "auto"``)
        first.  The class is built by ``Class.build(name, model, reference, settings)``
        (:meth:`riapc.control.base.ControllerBase.build`).
    settings : tuple of str
        The :class:`~riapc.control.settings.ControllerSettings` fields it reads.
    interpolates : bool
        Interpolates the LQ solution with the ML (and tail) solutions by the LP (11) (IAPC family).
    robust : bool
        Adds the adaptive robust term (12)-(16).
    fmu : bool
        Offered by the controller FMU's ``controller`` parameter.
    compared : bool
        Compared by default by a scenario that names no ``controllers`` (the paper's three).
    color, linestyle : str
        Line style of its curves in the figures.
    extra : str or None
        The optional extra of riapc its implementation needs (``"peers"``: ``pip install "riapc[peers]"``);
        None: the base install runs it (``riapc bench`` skips a peer without its extra:
        :func:`riapc.experiments.bench_setup.missing_extra`).  The one place the extra is named
        (:attr:`install`, :attr:`extra_modules`); pyproject.toml's ``[project.optional-dependencies]``
        has it (a test).
    extra_modules : tuple of str
        Top-level modules the extra brings; one that does not import means the extra is missing.
    lq_gain : bool
        Keeps an LQ gain of the linearised model (``gains``, ``model_matrices``): ``riapc bench``
        checks it against scipy's DARE solution.  False for the nonlinear MPC (its step has none).
    """

    name: str
    description: str
    implementations: Mapping[str, str]
    settings: tuple[str, ...]
    interpolates: bool = False
    robust: bool = False
    fmu: bool = True
    compared: bool = False
    color: str | None = None
    linestyle: str = "-"
    extra: str | None = None
    extra_modules: tuple[str, ...] = ()
    lq_gain: bool = True

    @property
    def cores(self) -> tuple[str, ...]:
        """The cores that implement this controller, the preferred first."""
        return tuple(self.implementations)

    @property
    def install(self) -> str | None:
        """The command that brings its extra (``'pip install "riapc[peers]"'``), None without one."""
        return None if self.extra is None else f'pip install "riapc[{self.extra}]"'


_NATIVE = "riapc.control.native:NativeController"
_NUMPY = "riapc.control.perturbation:Controller"

#: The catalogue, in display order.  Tests may add an entry (``monkeypatch.setitem``); every
#: consumer reads it when it runs.
CATALOGUE: dict[str, ControllerEntry] = {
    e.name: e
    for e in (
        ControllerEntry("lq", "LQ: the linearised optimal state feedback alone (section 3.1)",
                        {"native": _NATIVE, "numpy": _NUMPY}, _LQ, color="tab:gray"),
        ControllerEntry("lq_robust", "LQ + the adaptive robust term (12)-(16)",
                        {"native": _NATIVE, "numpy": _NUMPY}, _LQ + _ROBUST, robust=True, compared=True,
                        color="tab:red"),
        ControllerEntry("iapc", "IAPC: LQ interpolated with the mean-level solution by the LP (11) (section 3)",
                        {"native": _NATIVE, "numpy": _NUMPY}, _LQ + _INTERP, interpolates=True, compared=True,
                        color="tab:blue", linestyle="--"),
        ControllerEntry("riapc", "RIAPC: IAPC + the adaptive robust term (section 5)",
                        {"native": _NATIVE, "numpy": _NUMPY}, _LQ + _INTERP + _ROBUST + ("robust_in_constraints",),
                        interpolates=True, robust=True, compared=True, color="tab:green"),
        ControllerEntry("qp_mpc", "linear MPC solved as a QP each step (the conventional baseline; not in the FMU)",
                        {"numpy": "riapc.control.qp_mpc:QPMPCController"},
                        ("sample_time", "state_weight", "input_weight", "tau_max", "dq_max", "horizon",
                         "relinearize_every", "discretization", "gain_tolerance", "newton_max_iterations", "qp_solver"),
                        fmu=False, color="tab:purple", linestyle=":"),
        # "numpy": the core names riapc's implementation layer (CORES); this one is Python driving acados'
        # generated C, as qp_mpc is Python driving OSQP/DAQP (the extra "peers", riapc.control.nmpc_acados).
        ControllerEntry("nmpc_acados", "nonlinear MPC by acados, SQP-RTI + HPIPM (the optimisation peer; extra "
                        "'peers'; not in the FMU)",
                        {"numpy": "riapc.control.nmpc_acados:NmpcAcadosController"},
                        ("sample_time", "state_weight", "input_weight", "tau_max", "dq_max", "horizon",
                         "discretization", "gain_tolerance", "newton_max_iterations"),
                        fmu=False, color="tab:orange", linestyle="-.", extra="peers",
                        extra_modules=("acados", "casadi"), lq_gain=False),
    )
}  # fmt: skip


def names() -> tuple[str, ...]:
    """Every controller name, in catalogue order."""
    return tuple(CATALOGUE)


def fmu_names() -> tuple[str, ...]:
    """The controllers the controller FMU offers (its ``controller`` parameter's choices)."""
    return tuple(n for n, e in CATALOGUE.items() if e.fmu)


def default_names() -> tuple[str, ...]:
    """The controllers a scenario compares when it names none."""
    return tuple(n for n, e in CATALOGUE.items() if e.compared)


def core_names(core: str) -> tuple[str, ...]:
    """The controllers ``core`` implements."""
    return tuple(n for n, e in CATALOGUE.items() if core in e.implementations)


def get(name: Any, where: str = "controller") -> ControllerEntry:
    """The entry of ``name``.

    Raises
    ------
    SettingsError
        An unknown name (the message lists the known ones).
    """
    entry = CATALOGUE.get(name) if isinstance(name, str) else None
    if entry is None:
        raise SettingsError(f"{where}: unknown controller {name!r}; expected one of {list(CATALOGUE)}")
    return entry


def check_names(names: Any, where: str, error: type[Exception] = SettingsError) -> tuple[str, ...]:
    """``names`` as a tuple when it is a list of distinct catalogue names.

    Parameters
    ----------
    names : sequence of str
        Controller names (``--controller``, a sweep's ``controllers``).
    where : str
        Starts the message (``"controller"``, ``"[[grid]] 2 controllers"``).
    error : type
        The exception raised (the caller's :class:`riapc.errors.RiapcError` subclass).

    Raises
    ------
    error
        A name that is not a string or not in the catalogue (the message lists the known ones),
        or a name given twice.
    """
    names = tuple(names)
    for c in names:
        if not isinstance(c, str) or c not in CATALOGUE:
            raise error(f"{where}: unknown controller {c!r}; expected some of {list(CATALOGUE)}")
    if len(set(names)) != len(names):
        raise error(f"{where}: repeated names in {list(names)}")
    return names


def implementation(name: str, core: str) -> Any:
    """The class that runs controller ``name`` on ``core`` (imported on first use).

    Raises
    ------
    SettingsError
        An unknown name, or a core that does not implement it.
    """
    entry = get(name)
    if core not in entry.implementations:
        raise SettingsError(f"core: {core!r} does not implement {name!r}; it runs on {list(entry.cores)}")
    module, attr = entry.implementations[core].split(":")
    return getattr(importlib.import_module(module), attr)
