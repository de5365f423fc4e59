"""The user cache: results that take seconds to compute, kept once per content hash of their inputs.

A cached result is named by :func:`key`, a SHA-256 over everything it depends on: the caller lists
it (the model, the inputs, the source of the code that computes it: :func:`source_digest`), and
:func:`environment` adds, for every kind, what the arithmetic depends on besides them (CPU
architecture, the versions of numpy, SciPy and Pinocchio, the CPU kernels BLAS chose).  It is one file ``<cache_dir()>/<kind>/<key>.bin``, written
atomically (:func:`riapc.store.atomic.write_atomic`): the line ``riapc-cache 1``, a JSON header
(kind, key, each array's name, dtype and shape, and a SHA-256 over the header and the payload),
then the arrays' bytes (little-endian float64 or int64, C order).  :func:`load` returns the arrays
only if every check passes; a corrupt, truncated, foreign or other-format file is a miss (the
caller computes the result again and :func:`store` replaces the file), never trusted.

Where (docs/cache.md): ``$RIAPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/riapc``, else
``~/.cache/riapc``.  Off: ``RIAPC_NO_CACHE`` set to anything but ``""`` or ``"0"`` (nothing is read
or written).  The folder may be deleted at any time; a file that cannot be written (a read-only
home) is skipped, the result is the same.

A folder entry (a pair of FMUs, a compiled solver) is made by :func:`install_entry`: under an
exclusive ``flock`` per key (:func:`entry_lock`), checked again, built in a temporary folder beside
it and renamed into place, so concurrent builders of one key build it once and never delete each
other's; then :func:`prune_entries` deletes the old ones.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import platform
import re
import shutil
import struct
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from riapc.errors import RiapcError
from riapc.store.atomic import write_atomic

__all__ = ["ENV_DIR", "ENV_OFF", "enabled", "cache_dir", "key", "environment", "source_digest", "entry_dir", "path_of",
           "load", "store", "UnwritableError", "entry_lock", "install_entry", "prune_entries"]

#: The folder of the cache (overrides the XDG default).
ENV_DIR = "RIAPC_CACHE_DIR"
#: Set to anything but ``""`` or ``"0"``: the cache is off.
ENV_OFF = "RIAPC_NO_CACHE"

_MAGIC = b"riapc-cache 1\n"
_DTYPES = ("<f8", "<i8")
_MAX_HEADER = 1 << 16  # bytes
_MAX_FILE = 1 << 30  # bytes: a larger file is not read (not one of ours)
_KIND = re.compile(r"[a-z0-9_-]{1,40}")
_KEY = re.compile(r"[0-9a-f]{64}")


def enabled() -> bool:
    """Whether the cache is on (``RIAPC_NO_CACHE`` unset, empty or ``"0"``)."""
    return os.environ.get(ENV_OFF, "") in ("", "0")


def cache_dir() -> Path | None:
    """The cache folder, or None when the cache is off (or there is no home folder to put it in)."""
    if not enabled():
        return None
    given = os.environ.get(ENV_DIR, "")
    if given:
        return Path(given).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    if xdg and os.path.isabs(xdg):  # the XDG spec: a relative path is invalid and ignored
        return Path(xdg) / "riapc"
    try:
        return Path.home() / ".cache" / "riapc"
    except (RuntimeError, KeyError):  # no home folder
        return None


def _blob(h: Any, tag: bytes, data: bytes) -> None:
    h.update(tag + struct.pack("<Q", len(data)) + data)


def _feed(h: Any, part: Any) -> None:
    """Hash ``part`` unambiguously: a type tag, lengths before contents, floats by their bits."""
    if isinstance(part, np.generic):
        part = part.item()
    if part is None:
        h.update(b"N")
    elif isinstance(part, bool):
        h.update(b"T" if part else b"F")
    elif isinstance(part, int):
        _blob(h, b"I", str(part).encode())
    elif isinstance(part, float):
        h.update(b"D" + struct.pack("<d", part))
    elif isinstance(part, str):
        _blob(h, b"S", part.encode("utf-8"))
    elif isinstance(part, bytes):
        _blob(h, b"Y", part)
    elif isinstance(part, np.ndarray):
        a = np.ascontiguousarray(part)
        _blob(h, b"A", a.dtype.str.encode())
        _feed(h, list(a.shape))
        _blob(h, b"", a.tobytes())
    elif isinstance(part, (list, tuple)):
        _blob(h, b"L", b"")
        h.update(struct.pack("<Q", len(part)))
        for p in part:
            _feed(h, p)
    elif isinstance(part, Mapping):
        items = sorted((str(k), v) for k, v in part.items())
        _feed(h, [x for item in items for x in item])
    else:
        raise TypeError(f"cache.key: cannot hash a {type(part).__name__}")


def key(*parts: Any) -> str:
    """The SHA-256 (64 hex digits) of ``parts`` and :func:`environment`.

    ``parts``: None, bool, int, float (by its bits: ``-0.0`` and ``0.0`` differ), str, bytes,
    ndarray (dtype, shape and bytes), and lists, tuples and str-keyed mappings of those.
    """
    h = hashlib.sha256()
    _feed(h, [environment(), list(parts)])
    return h.hexdigest()


def environment() -> tuple[str, str, str, str, tuple[str, ...]]:
    """``(machine, numpy version, SciPy version, Pinocchio version, BLAS architectures)``: what a
    result's last bits may depend on besides its inputs (SciPy's solve_discrete_are and expm start
    the tables; the BLAS kernels are chosen per CPU at run time, threadpoolctl reads them).  The
    versions are read at every call (cheap), the BLAS kernels once."""
    import pinocchio
    import scipy

    return platform.machine(), np.__version__, scipy.__version__, pinocchio.__version__, _blas_archs()


@functools.lru_cache(maxsize=1)
def _blas_archs() -> tuple[str, ...]:
    try:
        from threadpoolctl import ThreadpoolController

        return tuple(sorted({str(getattr(lib, "architecture", None))
                             for lib in ThreadpoolController().select(user_api="blas").lib_controllers}))
    except Exception:  # pragma: no cover - threadpoolctl is a dependency; a broken one only costs hits
        return ("unknown",)


@functools.lru_cache(maxsize=None)
def source_digest(folder: Path, names: tuple[str, ...]) -> str | None:
    """SHA-256 of the files ``names`` in ``folder`` (the code that computes a cached result: any change
    of it is a new key); None if one cannot be read (a zipped install: then nothing is cached)."""
    h = hashlib.sha256()
    try:
        for name in names:
            h.update(name.encode() + b"\0" + (folder / name).read_bytes())
    except OSError:
        return None
    return h.hexdigest()


def entry_dir(kind: str, key_: str) -> Path | None:
    """``<cache_dir()>/<kind>/<key_>``: the name of an entry (:func:`path_of` adds ``.bin``; a folder
    entry, such as a pair of FMUs, uses it as is); None when the cache is off."""
    if not _KIND.fullmatch(kind) or not _KEY.fullmatch(key_):
        raise ValueError(f"cache: bad kind {kind!r} or key {key_!r}")
    root = cache_dir()
    return None if root is None else root / kind / key_


def path_of(kind: str, key_: str) -> Path | None:
    """The file of ``kind``/``key_`` in :func:`cache_dir` (None when the cache is off)."""
    entry = entry_dir(kind, key_)
    return None if entry is None else entry.with_name(f"{key_}.bin")


def _digest(head: Mapping[str, Any], payload: bytes | memoryview) -> str:
    body = {k: v for k, v in head.items() if k != "sha256"}
    h = hashlib.sha256(json.dumps(body, sort_keys=True).encode())
    h.update(payload)
    return h.hexdigest()


def store(kind: str, key_: str, arrays: Mapping[str, np.ndarray]) -> Path | None:
    """Write ``arrays`` (float64 or int64) as ``kind``/``key_``; returns the file, or None when the
    cache is off or the file cannot be written."""
    path = path_of(kind, key_)
    if path is None:
        return None
    specs, chunks = [], []
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.dtype not in (np.float64, np.int64):
            raise TypeError(f"cache.store: {name}: only float64 and int64 arrays, got {a.dtype}")
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        specs.append({"name": str(name), "dtype": a.dtype.str, "shape": list(a.shape)})
        chunks.append(a.tobytes())
    payload = b"".join(chunks)
    head: dict[str, Any] = {"kind": kind, "key": key_, "arrays": specs}
    head["sha256"] = _digest(head, payload)
    try:
        write_atomic(path, _MAGIC + json.dumps(head, sort_keys=True).encode() + b"\n" + payload)
    except OSError:
        return None
    return path


def load(kind: str, key_: str) -> dict[str, np.ndarray] | None:
    """The arrays stored as ``kind``/``key_`` (writable copies), or None: the cache is off, there is
    no such file, or the file fails a check (then it is not one to trust)."""
    path = path_of(kind, key_)
    if path is None:
        return None
    try:
        with open(path, "rb") as f:
            raw = f.read(_MAX_FILE + 1)
    except OSError:
        return None
    if len(raw) > _MAX_FILE:
        return None
    return _decode(raw, kind, key_)


def _decode(raw: bytes, kind: str, key_: str) -> dict[str, np.ndarray] | None:
    if not raw.startswith(_MAGIC):
        return None
    end = raw.find(b"\n", len(_MAGIC), len(_MAGIC) + _MAX_HEADER)
    if end < 0:
        return None
    try:
        head = json.loads(raw[len(_MAGIC):end].decode("utf-8"))
    except ValueError:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        return None
    payload = memoryview(raw)[end + 1:]
    if (not isinstance(head, dict) or head.get("kind") != kind or head.get("key") != key_
            or not isinstance(head.get("arrays"), list) or head.get("sha256") != _digest(head, payload)):
        return None
    out: dict[str, np.ndarray] = {}
    offset = 0
    for spec in head["arrays"]:
        if not isinstance(spec, dict):
            return None
        name, dtype, shape = spec.get("name"), spec.get("dtype"), spec.get("shape")
        if (not isinstance(name, str) or name in out or dtype not in _DTYPES or not isinstance(shape, list)
                or not all(type(s) is int and s >= 0 for s in shape)):
            return None
        count = math.prod(shape)
        if offset + 8 * count > len(payload):
            return None
        out[name] = np.frombuffer(payload, dtype=dtype, count=count, offset=offset).reshape(shape).astype(dtype[1:])
        offset += 8 * count
    return out if offset == len(payload) else None


class UnwritableError(RiapcError, OSError):
    """The cache folder cannot be written: :func:`install_entry` built nothing (the caller goes on without the cache).

    Under :class:`~riapc.errors.RiapcError` like every riapc exception, and an :class:`OSError` (what it reports).
    """


def _lock_path(entry: Path) -> Path:
    return entry.parent / f".{entry.name}.lock"


def _flock(entry: Path, blocking: bool) -> Any:
    """The open lock file of ``entry``, held exclusively; None when it cannot be (no ``fcntl``, an
    unwritable folder, or ``blocking`` False and another holder).  A lock file unlinked by
    :func:`prune_entries` while this one waited is not the one others will lock: locked again."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return None
    path = _lock_path(entry)
    while True:
        try:
            f = open(path, "a+b")
        except OSError:
            return None
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX if blocking else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held (LOCK_NB), or no locks on this file system
            f.close()
            return None
        try:
            if os.fstat(f.fileno()).st_ino == os.stat(path).st_ino:
                return f
        except OSError:  # the file unlinked meanwhile
            pass
        f.close()


@contextlib.contextmanager
def entry_lock(entry: Path) -> Iterator[bool]:
    """Across processes, one holder per folder entry: an exclusive ``flock`` on ``.<key>.lock`` beside
    ``entry`` (waits for the holder; the file is removed on release).  Yields whether it is held: without ``fcntl`` (Windows) or a
    writable folder there is no lock, and :func:`install_entry`'s checks alone keep the entry whole."""
    f = _flock(entry, blocking=True)
    if f is None:
        yield False
        return
    with f:  # closing the file releases the lock
        try:
            yield True
        finally:  # no lock files left behind: a waiter on this one finds it unlinked and locks a new one
            with contextlib.suppress(OSError):
                _lock_path(entry).unlink()


def install_entry(entry: Path, ok: Callable[[Path], bool], build: Callable[[Path], object], *,
                  keep: int, max_age_s: float) -> bool:
    """Make the folder entry ``entry`` whole: found when ``ok(entry)``, else built by ``build(folder)``.

    Under :func:`entry_lock`, ``ok`` is asked again (another process may have built it while this one
    waited); if it still fails, ``build`` writes into a temporary folder beside ``entry`` (its stamp
    included, so that ``ok`` passes on it), and that folder is renamed into place.  ``ok`` is asked
    once more before the failed entry is deleted: one that a builder without the lock put there
    meanwhile is kept and this build dropped.  A found entry's time is renewed (the last to be pruned);
    after a build, :func:`prune_entries` runs with ``keep`` and ``max_age_s``.

    Returns
    -------
    bool
        True when this call built the entry, False when it was found.

    Raises
    ------
    UnwritableError
        The folder beside ``entry`` cannot be written (nothing was built).
    RuntimeError
        The build's folder fails ``ok``.
    """
    if ok(entry):
        os.utime(entry)
        return False
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UnwritableError(f"cache: cannot write {entry.parent}: {e}") from e
    with entry_lock(entry):
        if ok(entry):  # built by the process this one waited for
            os.utime(entry)
            return False
        try:
            tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name[:12]}.", dir=entry.parent))
        except OSError as e:
            raise UnwritableError(f"cache: cannot write {entry.parent}: {e}") from e
        try:
            build(tmp)
            if not ok(tmp):
                raise RuntimeError(f"cache: the build of {entry.name} fails its own check")
            if ok(entry):  # a builder without the lock finished first: keep its entry
                return False
            shutil.rmtree(entry, ignore_errors=True)  # one that failed its check, just now
            try:
                os.replace(tmp, entry)
            except OSError:  # another builder without the lock put its entry there: use it if it checks
                if not ok(entry):
                    raise
                return False
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    prune_entries(entry.parent, keep, max_age_s)
    return True


def prune_entries(root: Path, keep: int, max_age_s: float) -> None:
    """Delete the folder entries of ``root`` past the ``keep`` newest (by time of last use) that were not
    used for ``max_age_s``, each with its lock file, under its lock: one that another process holds
    (building or checking it) is left.  Errors only cost space (another process pruning, a folder
    not ours to change)."""
    try:
        entries = sorted((p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")),
                         key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for old in entries[keep:]:
        try:
            if time.time() - old.stat().st_mtime <= max_age_s:
                continue
            f = _flock(old, blocking=False)
            if f is None and _lock_path(old).exists():  # held by another process (or no fcntl): left
                continue
            try:
                if time.time() - old.stat().st_mtime > max_age_s:  # not used while this one locked it
                    shutil.rmtree(old, ignore_errors=True)
                    _lock_path(old).unlink(missing_ok=True)  # waiters then lock a new file (_flock)
            finally:
                if f is not None:
                    f.close()
        except OSError:
            continue
