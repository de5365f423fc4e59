r"""``linearization = "reference"``: the linear model and the gains along the reference, computed before the run.

Section 4.1 of the paper linearises "around the desired (or nominal) trajectory"; section 4.2
(``linearization = "state"``, the default) at the measured state on-line.  With "reference" every
quantity that depends only on the reference is tabulated once, one row per reference sample k:

    A_k, B_k     the discrete linearisation (7) at (q_N(k), v_N(k), tau_N(k))    (2n, 2n), (2n, n)
    K_k          the gains [K_LQ] or [K_LQ, K_ML] of (A_k, B_k)                    (g, n, 2n)
    P_k          the LQ DARE solution (only for robust_surface = "riccati" and qp_mpc's terminal cost)
    residual_k   the largest relative DARE residual of the row's gains            [-]
    flagged_k    the row missed gain_tolerance (the bounded step's flag)

and the on-line step reads row k (the reference sample of the step's time, ``Reference.index``:
the nearest sample; a time outside the reference is the usual error), forms the closed loops
:math:`\Phi_i = A_k - B_k K_{i,k}` (one product per gain, 12x12x6 flops: cheaper to recompute than to
store), and does the predictions, the LP (11) and the robust term as before.  Storing A, B and K
(not Phi, not powers of Phi) keeps a row at (2n)^2 + 2n^2 + g 2n^2 numbers: 360 float64 = 2880 B
of arrays for RIAPC on six joints (2,889 B with the row's residual and flag, measured).

How a table is computed (the same in the C++ core, ``native/src/schedule_impl.hpp``): the reference is cut
into chunks of :data:`CHUNK` samples at fixed boundaries; each chunk starts from a fresh state (the
exact DARE at its first sample) and runs the controller's own bounded gain update
(:class:`riapc.control.gains.GainUpdater`: warm Newton-Kleinman steps up to
``newton_max_iterations`` until ``gain_tolerance``) sample after sample, as the "state"
controller would if the arm were exactly on the reference.  Chunks are independent, so the table
does not depend on how many workers compute it, nor in which order.

:func:`table` adds the user cache (:mod:`riapc.store.cache`, docs/cache.md): one file per (model,
reference, settings that enter the table, code), read back to the bit, verified, recomputed when
corrupt; ``RIAPC_NO_CACHE=1`` turns it off; the :data:`MAX_KEPT` most recently used tables are kept.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from riapc.control.gains import GainUpdater
from riapc.control.settings import ControllerSettings, SettingsError
from riapc.control.state import ControllerState
from riapc.store import cache

__all__ = ["CHUNK", "TABLE_FIELDS", "Schedule", "compute", "table", "cache_key", "native_lookup", "native_store"]

#: Samples per chunk: the fixed boundaries of the table's independent pieces (each starts with an
#: exact DARE).  Part of the table's definition: changing it changes the last bits of the table.
#: The C++ ``Schedule::kChunk``, exposed as ``riapc._native.SCHEDULE_CHUNK``; tests/test_linearization.py
#: asserts the two are equal.  Not read from the extension here: importing it from this module loads
#: ``riapc._native`` into every process that imports the controllers (the pythonfmu plant FMU too),
#: and a pythonfmu pair in a C host then corrupted the heap when Python was finalised from exit()
#: (tests/test_exit.py; bisected to the commit that added the import).
CHUNK: int = 256
#: The settings the table depends on (any other setting changes only the on-line step).
TABLE_FIELDS = ("sample_time", "state_weight", "input_weight", "ml_state_factor", "ml_input_factor",
                "discretization", "gain_tolerance", "newton_max_iterations")
KIND = "linearization"
#: Tables kept in the cache (the most recently used; one nominal RIAPC table is 68 MB).
MAX_KEPT = 4
_SOURCES = ("schedule.py", "gains.py", "riccati.py", "linearize.py", "weights.py")


@dataclasses.dataclass(frozen=True)
class Schedule:
    """The table along the reference (see the module docstring); N = reference samples.

    Attributes
    ----------
    A : (N, 2n, 2n) ndarray
    B : (N, 2n, n) ndarray
    K : (N, g, n, 2n) ndarray
    P : (N, 2n, 2n) ndarray or None
        The LQ DARE solution, kept only when asked for (``keep_P``).
    residual : (N,) ndarray
        Largest relative Frobenius DARE residual of row k's gains [-].
    flagged : (N,) ndarray of bool
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    P: np.ndarray | None
    residual: np.ndarray
    flagged: np.ndarray

    @property
    def nbytes(self) -> int:
        """Memory of the table [bytes]."""
        return sum(a.nbytes for a in (self.A, self.B, self.K, self.P, self.residual, self.flagged) if a is not None)

    def arrays(self) -> dict[str, np.ndarray]:
        """The table as float64 arrays (for the cache)."""
        out = {"A": self.A, "B": self.B, "K": self.K, "residual": self.residual,
               "flagged": self.flagged.astype(np.float64)}
        if self.P is not None:
            out["P"] = self.P
        return out


def compute(model: pin.Model, reference: Any, settings: ControllerSettings, g: int, keep_P: bool = False) -> Schedule:
    """The table of ``g`` gains (1: LQ; 2: LQ and ML) along ``reference`` (numpy; see the module docstring).

    Parameters
    ----------
    model : pinocchio.Model
        The controller's model.
    reference : ReferenceLike
        q, qd, tau sampled at ``settings.sample_time``.
    settings : ControllerSettings
        Only :data:`TABLE_FIELDS` are read.
    g : {1, 2}
    keep_P : bool
        Keep the LQ DARE solution of every row.
    """
    q_n, v_n, tau_n = (np.ascontiguousarray(getattr(reference, a), dtype=float) for a in ("q", "qd", "tau"))
    N, n = q_n.shape
    upd = GainUpdater(model, settings, g)
    A, B = np.empty((N, 2 * n, 2 * n)), np.empty((N, 2 * n, n))
    K = np.empty((N, g, n, 2 * n))
    P = np.empty((N, 2 * n, 2 * n)) if keep_P else None
    residual, flagged = np.empty(N), np.zeros(N, dtype=bool)
    Phi = np.empty((g, 2 * n, 2 * n))
    for start in range(0, N, CHUNK):
        st = fresh_state(n, g)
        for k in range(start, min(start + CHUNK, N)):
            rep = upd.update(st, q_n[k], v_n[k], tau_n[k], Phi)
            A[k], B[k], K[k] = st.A, st.B, st.K
            if P is not None:
                P[k] = st.P[0]
            residual[k], flagged[k] = rep.residual, rep.flagged
    return Schedule(A, B, K, P, residual, flagged)


def fresh_state(n: int, g: int) -> ControllerState:
    """A state before its first gain update (no warm start: the next update solves the DARE exactly)."""
    return ControllerState(P=np.zeros((g, 2 * n, 2 * n)), K=np.zeros((g, n, 2 * n)),
                           A=np.zeros((2 * n, 2 * n)), B=np.zeros((2 * n, n)))


def _source_digest() -> str | None:
    return cache.source_digest(Path(__file__).resolve().parent, _SOURCES)


def cache_key(model: pin.Model, reference: Any, settings: ControllerSettings, g: int, keep_P: bool,
              core: str = "numpy", code: str | None = None) -> str | None:
    """The cache key of a table (None: the cache is off or the source cannot be hashed).

    ``core`` names the implementation that computes it ("numpy" or "native": their last bits
    differ); ``code`` identifies that implementation (default: the numpy sources' digest).
    """
    code = _source_digest() if code is None else code
    if code is None or not cache.enabled():
        return None
    fields = {name: getattr(settings, name) for name in TABLE_FIELDS}
    arrays = [np.ascontiguousarray(getattr(reference, a), dtype=float) for a in ("q", "qd", "tau")]
    return cache.key(KIND, core, code, CHUNK, model.saveToString(), float(reference.h), arrays,
                     fields, int(g), bool(keep_P))


def from_arrays(arrays: dict[str, np.ndarray] | None, N: int, n: int, g: int, keep_P: bool) -> Schedule | None:
    """A table from the cache's arrays, or None when they do not have the expected names and shapes."""
    shapes = {"A": (N, 2 * n, 2 * n), "B": (N, 2 * n, n), "K": (N, g, n, 2 * n), "residual": (N,), "flagged": (N,)}
    if keep_P:
        shapes["P"] = (N, 2 * n, 2 * n)
    if arrays is None or set(arrays) != set(shapes) or any(arrays[k].shape != s for k, s in shapes.items()):
        return None
    return Schedule(arrays["A"], arrays["B"], arrays["K"], arrays.get("P"), arrays["residual"],
                    arrays["flagged"] != 0.0)


def _load(key_: str) -> dict[str, np.ndarray] | None:
    """The cached arrays of ``key_``; a hit marks the file as used (its time) for :func:`_store`'s pruning."""
    arrays = cache.load(KIND, key_)
    path = cache.path_of(KIND, key_)
    if arrays is not None and path is not None:
        try:
            os.utime(path)
        except OSError:
            pass
    return arrays


def _store(key_: str, arrays: dict[str, np.ndarray]) -> None:
    """Keep ``arrays`` under ``key_``, and only the :data:`MAX_KEPT` most recently used tables."""
    path = cache.store(KIND, key_, arrays)
    if path is None:
        return
    try:
        # the new table is kept whatever the clocks say (mtime ties, skew): MAX_KEPT - 1 of the others
        others = [f for f in path.parent.glob("*.bin") if f != path]
        files = sorted(others, key=lambda f: f.stat().st_mtime, reverse=True)
        for old in files[MAX_KEPT - 1:]:
            old.unlink(missing_ok=True)
    except OSError:
        pass  # another process pruned first: nothing to do


def table(model: pin.Model, reference: Any, settings: ControllerSettings, g: int, keep_P: bool = False,
          with_hit: bool = False) -> Schedule | tuple[Schedule, bool]:
    """:func:`compute` through the user cache (a hit is the stored table, to the bit); with ``with_hit``
    also whether it was a hit."""
    if reference is None:
        raise SettingsError("linearization: 'reference' linearises along the built-in reference; a controller "
                            "without one (external reference samples) needs linearization = 'state'")
    key_ = cache_key(model, reference, settings, g, keep_P)
    N, n = np.shape(reference.q)
    if key_ is not None:
        hit = from_arrays(_load(key_), N, n, g, keep_P)
        if hit is not None:
            return (hit, True) if with_hit else hit
    sched = compute(model, reference, settings, g, keep_P)
    if key_ is not None:
        _store(key_, sched.arrays())
    return (sched, False) if with_hit else sched


def native_lookup(model: pin.Model, reference: Any, settings: ControllerSettings, g: int,
                  code: str | None) -> tuple[dict[str, np.ndarray] | None, str | None]:
    """(the native core's cached table or None, its cache key or None) for :class:`riapc.control.native.NativeController`.

    ``code``: the digest of the compiled core (its table's last bits are the core's own, so its
    own key); the core keeps P_LQ with the riccati surface only.
    """
    if reference is None:
        return None, None  # the core refuses it with the numpy core's message
    keep_P = settings.robust_surface == "riccati"
    key_ = None if code is None else cache_key(model, reference, settings, g, keep_P, core="native", code=code)
    if key_ is None:
        return None, None
    N, n = np.shape(reference.q)
    hit = from_arrays(_load(key_), N, n, g, keep_P)
    return (None if hit is None else hit.arrays()), key_


def native_store(key_: str, arrays: dict[str, Any] | None) -> None:
    """Keep the native core's table (its arrays; the timing entries are not part of it)."""
    if arrays is not None:
        _store(key_, {k: v for k, v in arrays.items() if isinstance(v, np.ndarray)})
