"""The compiled extension ``riapc._native`` (built by ``pip install .``), loaded once for
:mod:`riapc.control.native` and :mod:`riapc.control.schedule`.

``EXTENSION`` is the module, or None when it is not built (``IMPORT_ERROR`` says why): a missing
extension is an error when the native core is used, never a silent numpy fallback.
"""
from __future__ import annotations

from typing import Any

from riapc.installed import compiled_path

__all__ = ["EXTENSION", "IMPORT_ERROR"]


def _installed_extension() -> Any:
    """``riapc._native`` from an installed riapc when ``riapc`` itself is imported from a source tree
    (:mod:`riapc.installed`): the same compiled core, not a fallback; None when there is none."""
    import importlib.machinery
    import importlib.util
    import sys

    loaded = sys.modules.get("riapc._native")
    if loaded is not None:  # an extension module is initialised once per process: never exec it again
        return loaded
    path = compiled_path(*(f"_native{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES))
    if path is None:
        return None
    spec = importlib.util.spec_from_file_location("riapc._native", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["riapc._native"] = module
    spec.loader.exec_module(module)
    return module


IMPORT_ERROR: ImportError | None
try:
    from riapc import _native as EXTENSION
except ImportError as _exc:
    EXTENSION = _installed_extension()
    IMPORT_ERROR = None if EXTENSION is not None else _exc
else:
    IMPORT_ERROR = None
