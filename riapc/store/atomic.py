"""Atomic file writes: a result file is either complete or absent, never half-written.

Every writer in riapc (summaries, CSV traces, figures, FMUs, SSP, verify and bench JSON, sweep
exports, the user cache of :mod:`riapc.store.cache`) goes through :func:`atomic_file`: write to a temporary file in the target's folder, then
``os.replace`` it over the target (atomic on POSIX and Windows).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_file", "write_atomic", "unusable_dir"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``, on error it is removed.

    The file gets the usual permissions (0666 & ~umask), not ``mkstemp``'s 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Write text (UTF-8) or bytes to ``path`` atomically; returns ``path``."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


def unusable_dir(path: str | Path) -> str | None:
    """Why ``path`` cannot be used (or created) as an output folder, or None; creates nothing.

    The folder, or the nearest of its ancestors that exists, must be a folder where a file can be
    created (probed with an anonymous temporary file, so that permissions, read-only mounts and
    pseudo file systems such as ``/sys`` all count).

    Returns
    -------
    str or None
        A short reason, e.g. ``"/tmp/x is a file, not a folder"``.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{p} is a file, not a folder"
    probe = p
    while not probe.exists() and probe.parent != probe:  # exists() is False under a file too
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is a file: the folder {p} cannot be created under it"
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        return f"cannot write into {probe} ({exc.strerror or exc})"
    return None

