"""How a result was made: the provenance recorded with every ``riapc run`` summary and sweep row.

:func:`provenance` is what does not depend on the run (riapc's version and git commit, the
platform, the versions of the numerical packages, the compiled core's build); it is computed once
per process.  :func:`run_provenance` is the per-run part: the engine, the FMU kind, the core that
stepped the controller, the interpolation and the complete controller settings.

Nothing here fails: a missing git, a package without metadata or an unreadable ``/proc/cpuinfo``
gives ``None`` (with a ``git`` note saying why there is no commit).
"""

from __future__ import annotations

import copy
import functools
import importlib.metadata
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

from riapc.control.factory import core_of
from riapc.control.settings import ControllerSettings

__all__ = ["PACKAGES", "provenance", "git_state", "run_provenance"]

#: Distributions whose versions are recorded (the numerics and the FMI stack).
PACKAGES = ("numpy", "scipy", "pin", "fmpy", "pythonfmu", "osqp", "daqp", "control")

_ROOT = Path(__file__).resolve().parents[2]  # the checkout root when riapc is imported from a source tree


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    try:
        res = subprocess.run(["git", "-C", str(_ROOT), *args], capture_output=True, text=True, timeout=10,
                             stdin=subprocess.DEVNULL)
    except (OSError, subprocess.SubprocessError):  # no git, or it hangs
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def git_state(root: Path | None = None) -> dict[str, Any]:
    """The git commit of the source checkout riapc is imported from.

    Returns
    -------
    dict
        ``commit`` (40 hex digits, or None), ``dirty`` (bool: tracked or untracked, not ignored,
        changes; None without a commit) and ``git``: ``"checkout"``, or why there is no commit
        (``"installed package, no git checkout"`` when riapc is imported from site-packages, e.g.
        a wheel; ``"git not available"``).
    """
    root = _ROOT if root is None else root
    none = {"commit": None, "dirty": None}
    if not (root / ".git").exists() or not (root / "pyproject.toml").is_file():
        return {**none, "git": "installed package, no git checkout"}
    top = _git("rev-parse", "--show-toplevel")
    if top is None:
        return {**none, "git": "git not available (or not a git checkout)"}
    if Path(top).resolve() != root.resolve():  # riapc's folder inside another project's repository
        return {**none, "git": "installed package, no git checkout"}
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain")
    if commit is None:
        return {**none, "git": "git checkout without a commit"}
    return {"commit": commit, "dirty": None if status is None else bool(status), "git": "checkout"}


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _native_build() -> dict[str, str] | None:
    try:
        from riapc.control import native

        return native.build_info() if native.available() else None
    except Exception:  # noqa: BLE001 - provenance never fails
        return None


def provenance() -> dict[str, Any]:
    """The run-independent part (computed once per process, a new copy each call).

    Returns
    -------
    dict
        ``riapc`` {``version`` (importlib.metadata, None when not installed), ``location`` (the
        imported package folder), ``commit``, ``dirty``, ``git``} (:func:`git_state`),
        ``platform`` {``platform``, ``machine``, ``cpu`` (model name), ``cpus``, ``python``,
        ``implementation``}, ``packages`` {name: version} of :data:`PACKAGES`, ``native``: the
        compiled core's :func:`riapc.control.native.build_info` (None when it is not installed).
    """
    return copy.deepcopy(_provenance())


@functools.lru_cache(maxsize=1)
def _provenance() -> dict[str, Any]:
    return {
        "riapc": {"version": _version("riapc"), "location": str(Path(__file__).resolve().parents[1]), **git_state()},
        "platform": {"platform": platform.platform(), "machine": platform.machine(), "cpu": _cpu_model(),
                     "cpus": os.cpu_count(), "python": platform.python_version(),
                     "implementation": sys.implementation.name},
        "packages": {name: _version(name) for name in PACKAGES},
        "native": _native_build(),
    }


def run_provenance(controller: str, settings: ControllerSettings, engine: str, fmu: str | None) -> dict[str, Any]:
    """The per-run part: how one (controller, settings) run was stepped.

    Parameters
    ----------
    controller : str
    settings : ControllerSettings
        The controller side of the run's scenario.
    engine : {"fmu", "library"}
    fmu : {"python", "native"} or None
        The FMU kind of the ``"fmu"`` engine (None for the library engine).

    Returns
    -------
    dict
        ``engine``, ``fmu``, ``core`` ("native" or "numpy": the native controller FMU is the
        compiled core; otherwise :func:`riapc.control.factory.core_of`, what the library and the
        pythonfmu controller FMU build), ``interpolation`` and ``settings``
        (:meth:`ControllerSettings.to_dict`).
    """
    fmu = fmu if engine == "fmu" else None
    core = "native" if fmu == "native" else core_of(controller, settings)
    return {"engine": engine, "fmu": fmu, "core": core, "interpolation": settings.interpolation,
            "settings": settings.to_dict()}
