"""Computed references kept in the user cache (:mod:`riapc.store.cache`, docs/cache.md).

:func:`riapc.model.trajectory.pick_and_place` solves 16,001 inverse kinematics problems for the
default 23.5 s path (~3 s); the result depends only on its inputs, so it is stored once per
:func:`key` and read back bit for bit.  The key covers the arm (Pinocchio's full serialisation of
the model: kinematics, inertias, armature, limits, frames), every input of the path, the source of
the modules that compute it (trajectory, ik, reference: any change of the algorithm is a new key)
and :func:`riapc.store.cache.environment` (the library versions, Pinocchio's among them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pinocchio as pin

from riapc.errors import TrajectoryError
from riapc.model.reference import Reference
from riapc.store import cache

__all__ = ["KIND", "key", "load", "store"]

#: The cache's folder for references.
KIND = "reference"
_ARRAYS = ("t", "q", "qd", "qdd", "tau", "waypoints")
_SOURCES = ("trajectory.py", "ik.py", "reference.py", "refcache.py")


def _source_digest() -> str | None:
    """SHA-256 of the code that computes a reference; None if its source cannot be read (then nothing is cached)."""
    return cache.source_digest(Path(__file__).resolve().parent, _SOURCES)


def key(model: pin.Model, algorithm: str, *inputs: Any) -> str | None:
    """The cache key of a reference that ``algorithm`` computes from ``model`` and ``inputs``
    (None: the cache is off, or the code's source is not there to hash)."""
    source = _source_digest()
    if source is None or not cache.enabled():
        return None
    return cache.key(algorithm, source, model.saveToString(), *inputs)


def load(key_: str | None, model: pin.Model, h: float) -> Reference | None:
    """The reference stored under ``key_``, or None (no key, no entry, or a file that fails a check)."""
    if key_ is None:
        return None
    arrays = cache.load(KIND, key_)
    if arrays is None or set(arrays) != set(_ARRAYS):
        return None
    try:
        ref = Reference(h=h, **arrays)
    except TrajectoryError:
        return None
    return ref if ref.n_joints == model.nv else None


def store(key_: str | None, reference: Reference) -> None:
    """Keep ``reference`` under ``key_`` (nothing without a key, or when the cache cannot be written)."""
    if key_ is not None:
        cache.store(KIND, key_, {name: getattr(reference, name) for name in _ARRAYS})
