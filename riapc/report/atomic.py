"""Atomic file writes, as :mod:`riapc.store.atomic` (their home since the user cache of the model
layer writes atomically too, docs/cache.md); this name stays for the report and experiment writers."""

from __future__ import annotations

from riapc.store.atomic import atomic_file, unusable_dir, write_atomic

__all__ = ["atomic_file", "write_atomic", "unusable_dir"]
