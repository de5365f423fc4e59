r"""The native core: LQ, LQ+robust, IAPC and RIAPC stepped by the compiled extension ``riapc._native``.

The C++ core (``native/``, docs/native.md) mirrors the numpy reference
(:mod:`riapc.control.controllers`, :mod:`riapc.control.riccati`, :mod:`riapc.control.interpolation`,
:mod:`riapc.control.robust`, :mod:`riapc.control.linearize`) equation by equation; this module is
its Python face:

* :func:`model_text` / :func:`settings_text`: the plain-text forms of a ``pin.Model`` and of
  :class:`~riapc.control.settings.ControllerSettings` that the core reads (the native FMU of
  issue 13 reads the same files from its ``resources/``), in :mod:`riapc.control.native_text`;
* :class:`NativeController`: the same interface as the numpy controller
  (``step(t, q, qd, ref=None) -> (tau, StepInfo)``, ``reset``, ``get_state``/``set_state`` with the
  same :class:`~riapc.control.controllers.ControllerState`, the same errors);
* :func:`time_steps`: per-step cost of a controller on recorded states (for ``riapc bench``).

Two differences from the numpy core, both at round-off level: the first step's DAREs are solved
by the structure-preserving doubling algorithm (SDA) instead of scipy's QZ, and the gain solves
use a Cholesky factorisation instead of LU.
"""

from __future__ import annotations

import atexit
import time
import weakref
from typing import Any, Callable, Sequence

import numpy as np
import pinocchio as pin

from riapc.control import catalogue, native_ext, schedule
from riapc.control.base import ControllerBase, ExternalSample, ReferenceLike
from riapc.control.native_text import model_text, settings_text  # re-exported (the core's text forms)
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.control.state import ControllerState, StepInfo
from riapc.errors import ControllerInputError, RiccatiError, RobotError

__all__ = ["NativeController", "available", "build_info", "model_text", "settings_text", "time_steps", "NativeCoreError"]

# the extension is built by `pip install .`; a missing one is an error when used, never numpy
_native = native_ext.EXTENSION
_IMPORT_ERROR = native_ext.IMPORT_ERROR


#: Threads that compute a "reference" table (0: one per hardware thread; the table does not depend on it).
_THREADS = 0


def _extension_digest() -> str | None:
    """SHA-256 of the compiled core (the code of its "reference" tables), None when it cannot be read."""
    import hashlib

    path = getattr(_native, "__file__", None)
    try:
        return hashlib.sha256(open(path, "rb").read()).hexdigest() if path else None
    except OSError:
        return None


class NativeCoreError(SettingsError):
    """The native core cannot be used here (not built, or built against another Pinocchio)."""


def available() -> bool:
    """True when ``riapc._native`` is importable and matches the running Pinocchio."""
    try:
        _require()
    except NativeCoreError:
        return False
    return True


def _require() -> Any:
    if _native is None:
        raise NativeCoreError(
            f"core: the native core riapc._native is not built ({_IMPORT_ERROR}); reinstall riapc with "
            "`pip install .` (it compiles the extension) or use core='numpy'"
        )
    built = _native.build_info["pinocchio"]
    if built.split(".")[:2] != pin.__version__.split(".")[:2]:
        raise NativeCoreError(
            f"core: riapc._native was built against Pinocchio {built}, but Pinocchio {pin.__version__} is "
            "installed; reinstall riapc (pip install .) or use core='numpy'"
        )
    return _native


def build_info() -> dict[str, str]:
    """How the extension was built: Pinocchio and Eigen versions, SIMD set, -march, compiler."""
    return dict(_require().build_info)


# ------------------------------------------------------------------ the controller
def _translate(exc: Exception) -> Exception:
    """A core error as the riapc.errors class the numpy core raises for the same cause."""
    nat = _native
    if isinstance(exc, nat.InputError):
        return ControllerInputError(str(exc))
    if isinstance(exc, nat.RiccatiError):
        return RiccatiError(str(exc))
    if isinstance(exc, nat.ModelFormatError):
        return RobotError(str(exc))
    if isinstance(exc, nat.SettingsFormatError):
        return SettingsError(str(exc))
    return exc


class NativeController(ControllerBase):
    """LQ, LQ+robust, IAPC or RIAPC stepped by the C++ core (same interface and state as the numpy one).

    Parameters
    ----------
    name : str
        A catalogue name the native core implements (:func:`riapc.control.catalogue.core_names`);
        the C++ reader checks it again (``parse_kind``).
    model : pinocchio.Model
        The controller's (nominal) model, copied into the core (:func:`model_text`).
    reference : ReferenceLike or None
        The built-in reference (copied into the core), or ``None`` for an external sample per step.
    settings : ControllerSettings

    Notes
    -----
    ``state`` is a snapshot (:meth:`get_state`): the live state is in the core; assigning
    ``state`` restores it (:meth:`set_state`).  Within this core, ``set_state(get_state())``
    continues to the bit; a state from the numpy core is accepted too (same fields and meaning).
    """

    _tabulates = False  # the core computes (or is given) its own "reference" table

    def __init__(
        self, name: str, model: pin.Model, reference: ReferenceLike | None, settings: ControllerSettings
    ) -> None:
        nat = _require()
        entry = catalogue.get(name)
        if "native" not in entry.implementations:
            raise SettingsError(f"controller: the native core does not implement {name!r}; it implements "
                                f"{list(catalogue.core_names('native'))}")
        self.name = name
        self.interpolate = entry.interpolates
        self.use_robust = entry.robust
        self._core = None
        super().__init__(model, reference, settings, 2 if self.interpolate else 1)
        table, key = None, None
        tic = time.perf_counter()
        if settings.linearization == "reference":  # the C++ table through the user cache (schedule.native_lookup)
            table, key = schedule.native_lookup(model, reference, settings, self._g, _extension_digest())
        t0 = 0.0
        ref_arrays: tuple[Any, Any, Any] = (None, None, None)
        if reference is not None:
            t0 = float(reference.t[0]) if hasattr(reference, "t") else 0.0
            ref_arrays = tuple(np.ascontiguousarray(a, dtype=float) for a in (reference.q, reference.qd, reference.tau))
        try:
            self._core = nat.Core(model_text(model), name, settings_text(settings), *ref_arrays, t0, table, _THREADS)
        except (nat.ModelFormatError, nat.SettingsFormatError, nat.RiccatiError) as exc:
            raise _translate(exc) from None
        if key is not None and table is None:
            schedule.native_store(key, self._core.table())
        if settings.linearization == "reference":
            t = self._core.table_info()  # the summary only: table() copies the whole table into numpy
            self._precomputation = {"seconds": time.perf_counter() - tic, "compute_s": t["seconds"],
                                    "threads": t["threads"], "cached": table is not None, "steps": t["steps"],
                                    "bytes": t["bytes"], "bytes_per_step": t["bytes"] / t["steps"]}
        _LIVE.add(self)
        # The core samples the reference itself when the reference's index(t) is the nearest-sample
        # rule it implements (riapc.model.reference.Reference.index); otherwise Python indexes.
        self._core_indexes = reference is not None and self._same_index_rule(reference, t0)

    @staticmethod
    def _same_index_rule(reference: ReferenceLike, t0: float) -> bool:
        h, last = reference.h, len(reference.q) - 1
        probes = [t0, t0 + 0.4 * h, t0 + 0.5 * h, t0 + 0.6 * h, t0 + 1.5 * h, t0 + 2.5 * h, t0 + 0.37 * last * h,
                  t0 + last * h, t0 + (last + 0.4) * h, t0 - 0.4 * h]
        for t in probes:
            k = int(np.rint((t - t0) / h))
            if reference.index(t) != min(max(k, 0), last):
                return False
        return True

    def table(self) -> dict[str, Any] | None:
        """The core's "reference" table (:meth:`riapc.control.schedule.Schedule.arrays` plus ``seconds``,
        ``threads``, ``bytes``), or None with ``linearization = "state"``."""
        return self._core.table()

    def release(self) -> None:
        """Destroy the C++ core now (done for every live controller at interpreter exit); unusable after."""
        self._core = None

    # ------------------------------------------------------------------ state
    @property  # type: ignore[override]
    def state(self) -> ControllerState:
        """A snapshot of the core's complete state (see the class notes)."""
        return self.get_state()

    @state.setter
    def state(self, value: ControllerState) -> None:
        if getattr(self, "_core", None) is not None:  # ControllerBase.__init__ assigns before the core exists
            self.set_state(value)

    def reset(self) -> None:
        """Back to the state before the first step (rho = rho_start)."""
        if getattr(self, "_core", None) is not None:
            self._core.reset()

    def get_state(self) -> ControllerState:
        """A deep copy of the complete mutable state."""
        return ControllerState(**self._core.get_state())

    def set_state(self, state: ControllerState) -> None:
        """Restore a state from :meth:`get_state` (copied in)."""
        if not isinstance(state, ControllerState):
            raise TypeError(f"state: expected ControllerState, got {type(state).__name__}")
        g, n = self._g, self.n
        shapes = {"P": (g, 2 * n, 2 * n), "K": (g, n, 2 * n), "A": (2 * n, 2 * n), "B": (2 * n, n),
                  "tau_fb_prev": (n,), "dxi_drho_prev": (2 * n,), "dtau_drho_prev": (n,)}
        data = state.to_dict()
        for key, shape in shapes.items():
            value = data[key]
            if value is None or np.shape(value) != shape:
                raise ControllerInputError("state: it belongs to a controller of another kind or size")
            data[key] = np.ascontiguousarray(value, dtype=float).ravel()  # row-major, as the core keeps it
        try:
            self._core.set_state(data)
        except _native.InputError as exc:
            raise _translate(exc) from None

    def update_model(self, q: np.ndarray, v: np.ndarray, tau_n: np.ndarray) -> bool:
        """Not available separately: the native core updates the gains inside :meth:`step`."""
        raise NotImplementedError("the native core updates the gains inside step(); use core='numpy' for update_model")

    def linearize(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The core's discrete (A (2n, 2n), B (2n, n)) at (q [rad], v [rad/s], tau [N m]) (for tests)."""
        n = self.n
        return self._core.linearize(*(self._check(a, name, (n,)) for a, name in ((q, "q"), (v, "v"), (tau, "tau"))))

    # ------------------------------------------------------------------ step
    def step(
        self, t: float, q: np.ndarray, qd: np.ndarray, ref: ExternalSample | None = None
    ) -> tuple[np.ndarray, StepInfo]:
        """One control step at time ``t``; see :meth:`riapc.control.perturbation.Controller.step`.

        Parameters
        ----------
        t : float
            Time [s] (selects the built-in reference sample).
        q : (n,) ndarray [rad]
        qd : (n,) ndarray [rad/s]
        ref : tuple of three (n,) ndarrays, optional
            External reference sample ``(q_ref [rad], qd_ref [rad/s], qdd_ref [rad/s^2])``.

        Returns
        -------
        tau : (n,) ndarray [N m]
        info : StepInfo
        """
        t0 = time.perf_counter()
        core = self._core
        try:  # fast path: float64 arrays of the right size straight into the core
            if ref is None:
                if self._core_indexes:
                    r = core.step(t, q, qd)
                else:
                    r = core.step_sample(self._sample(t) if self.reference is not None else -1, q, qd)
            elif len(ref) == 3:
                r = core.step_external(q, qd, ref[0], ref[1], ref[2])
            else:
                raise ControllerInputError("ref: expected (q_ref, qd_ref, qdd_ref)")
        except (TypeError, _native.InputError):
            r = self._checked_step(t, q, qd, ref)  # the numpy core's checks, in its order and words
        except _native.RiccatiError as exc:
            raise _translate(exc) from None
        tau, alpha, rho, feasible, tau_s, tau_r, tau_n, violation, exact, iters, residual, flagged = r
        return tau, StepInfo(alpha=alpha, rho=rho, feasible=feasible, tau_feedback=tau_s, tau_robust=tau_r,
                             tau_nominal=tau_n, violation=violation, exact_gains=exact, gain_iterations=iters,
                             gain_residual=residual, gain_flagged=flagged, compute_s=time.perf_counter() - t0)

    def _checked_step(self, t: Any, q: Any, qd: Any, ref: Any) -> tuple:
        n = self.n
        q = np.ascontiguousarray(self._check(q, "q", (n,)))
        qd = np.ascontiguousarray(self._check(qd, "qd", (n,)))
        try:
            if ref is None:
                if self.reference is None:
                    raise ControllerInputError("ref: this controller has no built-in reference; pass ref=(q, qd, qdd)")
                return self._core.step_sample(self._sample(t), q, qd)
            if len(ref) != 3:
                raise ControllerInputError("ref: expected (q_ref, qd_ref, qdd_ref)")
            sample = [np.ascontiguousarray(self._check(a, name, (n,))) for a, name in zip(ref, ("q_ref", "qd_ref", "qdd_ref"))]
            return self._core.step_external(q, qd, *sample)
        except (_native.InputError, _native.RiccatiError) as exc:
            raise _translate(exc) from None


#: Every live NativeController, so that their cores are released at interpreter exit (issue 18).
_LIVE: "weakref.WeakSet[NativeController]" = weakref.WeakSet()


@atexit.register
def _release_cores() -> None:
    """Destroy the C++ core of every controller still alive at interpreter exit.

    A controller can outlive the interpreter's own teardown: held by an FMU instance its host never
    freed (pythonfmu keeps the slave until fmi2FreeInstance), by a module global or an uncollected
    cycle.  Its core would then still exist when nanobind checks for leaks (after finalisation) and be
    reported as leaked.  ``atexit`` runs first in finalisation, with everything still alive; a
    controller used after this raises (there is no "after" but other exit handlers).
    """
    for controller in list(_LIVE):
        controller.release()


# ------------------------------------------------------------------ timing
def time_steps(
    controller: Any, t: Sequence[float], q: np.ndarray, qd: np.ndarray, warmup: int = 1,
    clock: Callable[[], float] = time.perf_counter,
) -> np.ndarray:
    """Wall time of each ``controller.step(t[k], q[k], qd[k])`` [s], BLAS pinned to one thread.

    Parameters
    ----------
    controller : a controller (either core)
    t : (N,) times [s]; q, qd : (N, n) measured states [rad], [rad/s]
    warmup : int
        Steps taken before the timed ones (on the first samples; the controller is reset after).

    Returns
    -------
    (N,) ndarray [s]
    """
    from threadpoolctl import threadpool_limits

    q = np.ascontiguousarray(q, dtype=float)
    qd = np.ascontiguousarray(qd, dtype=float)
    out = np.empty(len(t))
    with threadpool_limits(limits=1):
        for k in range(min(warmup, len(t))):
            controller.step(float(t[k]), q[k], qd[k])
        controller.reset()
        for k in range(len(t)):
            tk, qk, qdk = float(t[k]), q[k], qd[k]
            tic = clock()
            controller.step(tk, qk, qdk)
            out[k] = clock() - tic
    return out
