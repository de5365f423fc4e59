"""Stable copies of the build requirements' headers and sources (docs/native.md, "Rebuilds").

``python stage_headers.py [--auto] SRC DEST NAME`` copies the folder SRC (e.g. the pip build environment's
``site-packages/nanobind`` or ``site-packages/cmeel.prefix/include``) to ``DEST/NAME-KEY`` and
prints that path.  KEY identifies SRC's content: every file's relative path and SHA-256, taken from
the ``RECORD`` of the wheel that installed it (computed for a file that no RECORD lists).  When
``DEST/NAME-KEY`` already exists it is used as it is: same content, same paths, same timestamps, so
that ninja recompiles nothing when pip builds again in a new temporary build environment (whose
paths and file times are new each time).  Another content gets another folder (and a full
rebuild); the other ``NAME-*`` folders are removed.

``--auto`` copies only when SRC is in a temporary build environment (SRC outside this Python's
``sys.prefix``, as pip's isolated ``/tmp/pip-build-env-*``, or under the temporary folder) and
else prints SRC itself: a ``--no-build-isolation`` build in a kept virtual environment already has
stable paths and times.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import shutil
import sys
import tempfile
from pathlib import Path

SKIP = {"__pycache__"}
DONE = ".riapc-staged"


def _recorded(src: Path) -> dict[str, str]:
    """``{path relative to src: sha256 from a RECORD}`` of the distributions next to ``src``."""
    for site in src.parents:
        if any(site.glob("*.dist-info")):
            break
    else:
        return {}
    prefix = src.relative_to(site).as_posix() + "/"
    out: dict[str, str] = {}
    for dist in importlib.metadata.distributions(path=[str(site)]):
        for f in dist.files or ():
            rel = f.as_posix()
            if rel.startswith(prefix) and f.hash is not None and f.hash.mode == "sha256":
                out[rel[len(prefix):]] = f.hash.value
    return out


def _files(src: Path) -> list[Path]:
    found = []
    for root, dirs, names in os.walk(src):
        dirs[:] = sorted(d for d in dirs if d not in SKIP)
        found += [Path(root) / n for n in sorted(names) if not n.endswith(".pyc")]
    return found


def content_key(src: Path) -> str:
    """16 hex digits identifying the relative paths and contents of the files under ``src``."""
    recorded = _recorded(src)
    h = hashlib.sha256()
    for path in _files(src):
        rel = path.relative_to(src).as_posix()
        digest = recorded.get(rel)
        if digest is None:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        h.update(f"{rel}\0{digest}\n".encode())
    return h.hexdigest()[:16]


def stage(src: Path, dest: Path, name: str) -> Path:
    """``dest/name-KEY``, copied from ``src`` unless it is there already (see the module docstring)."""
    target = dest / f"{name}-{content_key(src)}"
    if not (target / DONE).is_file():
        tmp = dest / f".{target.name}.tmp{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src, tmp, ignore=shutil.ignore_patterns(*SKIP, "*.pyc"))
        (tmp / DONE).write_text(f"copy of {src}\n")
        shutil.rmtree(target, ignore_errors=True)
        os.replace(tmp, target)
    for other in dest.glob(f"{name}-*"):  # older contents: never used again by this build folder
        if other != target and other.is_dir():
            shutil.rmtree(other, ignore_errors=True)
    return target


def temporary(src: Path) -> bool:
    """Whether ``src`` belongs to a temporary build environment (see the module docstring)."""
    prefix = Path(sys.prefix).resolve()
    tmp = Path(tempfile.gettempdir()).resolve()
    return not src.is_relative_to(prefix) or src.is_relative_to(tmp)


def main(argv: list[str]) -> int:
    auto = argv[:1] == ["--auto"]
    argv = argv[1:] if auto else argv
    if len(argv) != 3:
        print("usage: stage_headers.py [--auto] SRC DEST NAME", file=sys.stderr)
        return 2
    src, dest, name = Path(argv[0]).resolve(), Path(argv[1]), argv[2]
    if not src.is_dir():
        print(f"stage_headers.py: {src} is not a folder", file=sys.stderr)
        return 1
    if auto and not temporary(src):
        print(src)
        return 0
    dest.mkdir(parents=True, exist_ok=True)
    print(stage(src, dest, name))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
