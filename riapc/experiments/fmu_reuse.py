"""The pythonfmu FMUs built once and reused while their inputs are unchanged (docs/cache.md).

``riapc run`` from an empty folder needs RIAPCController.fmu and PUMA560Plant.fmu, and building
them is two ``pythonfmu build`` subprocesses (~10 s).  :func:`inputs_key` hashes everything such a
build reads: every file of the riapc package that the FMUs bundle (the interface tables, the
builder, the slaves and the code they run), the ``fmu_src`` scripts, the compiled core they load,
pythonfmu's version and this Python.  The pair is kept in the user cache
(:mod:`riapc.store.cache`) as ``<cache>/fmu/<key>/`` with a stamp beside the FMUs
(``inputs.json``: the key and each FMU's SHA-256).  :func:`reuse` returns that pair when the stamp
checks, else builds a new one into a temporary folder there, stamps it and renames it into place,
under a lock per key (:func:`riapc.store.cache.install_entry`: processes started together build it once).
A changed byte in any input is another key, so another build; a changed or truncated FMU fails its
SHA-256 and is built again.  Pairs past the :data:`KEEP` newest, unused for a day, are deleted.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Callable

from riapc.store import cache
from riapc.store.atomic import atomic_file, write_atomic

__all__ = ["KIND", "STAMP", "KEEP", "MAX_AGE_S", "inputs_key", "reuse", "copy_into"]

#: The cache's folder for FMU pairs.
KIND = "fmu"
#: The stamp beside the FMUs.
STAMP = "inputs.json"
#: Pairs kept: the newest by their last use; older ones not used for :data:`MAX_AGE_S` are deleted.
KEEP = 4
MAX_AGE_S = 86400.0


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _tree(root: Path, skip: tuple[str, ...] = ()) -> list[tuple[str, str]]:
    """``(relative path, SHA-256)`` of every file under ``root`` (sorted), without ``__pycache__`` and ``skip``."""
    out = []
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if path.is_file() and "__pycache__" not in rel.parts and not (rel.parts and rel.parts[0] in skip):
            out.append((rel.as_posix(), _sha256(path)))
    return out


def inputs_key(package: Path, scripts: Path, compiled: list[Path], settings: tuple = ()) -> str | None:
    """The key of a pair built from the riapc ``package`` folder, the ``scripts`` folder (fmu_src) and
    the ``compiled`` files the FMUs load; ``settings``: the build's own choices.  None when the cache is off."""
    if not cache.enabled():
        return None
    import importlib.metadata  # here: ~0.1 s of imports that a process stepping FMUs never needs

    try:
        pythonfmu = importlib.metadata.version("pythonfmu")
    except importlib.metadata.PackageNotFoundError:
        pythonfmu = None
    return cache.key("fmu pair", _tree(package, skip=("_fmu_bin",)), _tree(scripts),
                     [(p.name, _sha256(p)) for p in compiled], pythonfmu, sys.version, sys.platform,
                     os.path.realpath(sys.prefix), list(settings))


def _stamp_ok(folder: Path, key: str, names: tuple[str, str]) -> bool:
    try:
        stamp = json.loads((folder / STAMP).read_text())
        return (isinstance(stamp, dict) and stamp.get("key") == key and isinstance(stamp.get("sha256"), dict)
                and all(stamp["sha256"].get(n) == _sha256(folder / n) for n in names))
    except (OSError, ValueError):
        return False


def reuse(key: str | None, names: tuple[str, str],
          build: Callable[[Path], tuple[Path, Path]]) -> tuple[Path, Path] | None:
    """The pair ``names`` kept under ``key``, built by ``build(folder)`` when it is not there or fails its stamp.

    Concurrent callers (processes started together on an empty cache) build it once: the others wait
    for it, and none deletes a pair that checks (:func:`riapc.store.cache.install_entry`).
    Returns None when there is no key or the cache cannot be written (then the caller builds as before).
    """
    if key is None:
        return None
    folder = cache.entry_dir(KIND, key)
    if folder is None:
        return None

    def build_stamped(tmp: Path) -> None:
        built = build(tmp)
        if tuple(p.name for p in built) != names:
            raise RuntimeError(f"fmu_reuse: the build wrote {[p.name for p in built]}, not {list(names)}")
        write_atomic(tmp / STAMP, json.dumps({"key": key, "sha256": {n: _sha256(tmp / n) for n in names}}, indent=1))

    try:
        cache.install_entry(folder, lambda f: _stamp_ok(f, key, names), build_stamped, keep=KEEP, max_age_s=MAX_AGE_S)
    except cache.UnwritableError:
        return None
    return folder / names[0], folder / names[1]


def copy_into(pair: tuple[Path, Path], folder: Path) -> tuple[Path, Path]:
    """Copy a kept pair into ``folder`` (each file atomically, its time kept): a run's FMUs stay in its
    own ``<out>/fmu``, readable wherever ``<out>`` is (a sweep's remote workers), and pruning the cache
    never removes a pair that a run is using."""
    out = []
    for src in pair:
        dest = folder / src.name
        with atomic_file(dest) as tmp:
            shutil.copy2(src, tmp)
        out.append(dest)
    return out[0], out[1]
