"""The FMU side of an experiment: which FMUs, and the parameters that express a scenario through them.

:func:`fmu_parameters` is the ONE place that maps a :class:`riapc.experiments.scenario.Scenario` and a
controller name to the parameters of RIAPCController.fmu and PUMA560Plant.fmu (``riapc run`` and
``riapc sweep`` both call it); it refuses (:class:`FmuScenarioError`) what the FMUs cannot express.
:func:`ensure_fmus` finds or builds up-to-date FMUs.
"""

from __future__ import annotations

import concurrent.futures
import importlib.machinery
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from riapc.control.settings import ControllerSettings
from riapc.errors import FmuScenarioError, RiapcError, RunnerError
from riapc.experiments import fmu_reuse, scenario as scen
from riapc.fmi import description, interfaces, parameters
from riapc.installed import compiled_path
from riapc.model import robots, trajectory

__all__ = ["FmuScenarioError", "FMU_KINDS", "CONTROLLER_FMU", "PLANT_FMU", "FMU_LAYERS", "fmu_variable_names", "fmu_parameters", "ensure_fmus",
           "fmi_version_of", "fmu_kind"]

#: FMU file names (class names of the fmu_src scripts).
CONTROLLER_FMU = "RIAPCController.fmu"
PLANT_FMU = "PUMA560Plant.fmu"
#: Subpackages of riapc that the FMUs run (the freshness rule of :func:`ensure_fmus`).
FMU_LAYERS = ("store", "control", "model", "sim", "fmi")


def fmu_variable_names(fmu: str | Path) -> dict[str, dict[str, str]]:
    """Variables of an FMU: ``{name: {"causality": ..., "description": ...}}`` (:func:`riapc.fmi.parameters.fmu_variables`)."""
    return parameters.fmu_variables(fmu)


def _is_default_reference(sc: scen.Scenario) -> bool:
    ref = sc.reference
    try:
        base = trajectory.default_reference("puma560", h=ref.h)
    except ValueError:
        return False
    return ref is base or (ref.q.shape == base.q.shape and np.array_equal(ref.q, base.q) and np.array_equal(ref.tau, base.tau))


def fmu_parameters(
    scenario: scen.Scenario,
    controller_name: str,
    controller_vars: Mapping[str, Any] | None = None,
    plant_vars: Mapping[str, Any] | None = None,
) -> tuple[dict[str, Any], dict[str, Any], Any]:
    """Map a scenario to the parameters of RIAPCController.fmu and PUMA560Plant.fmu.

    Parameters
    ----------
    scenario : Scenario
    controller_name : str
    controller_vars, plant_vars : mapping, optional
        The FMUs' variables (:func:`fmu_variable_names`); when given, every setting that differs
        from the FMU's fixed defaults must have a parameter of that name.

    Returns
    -------
    controller_params, plant_params : dict
        ``{name: value}`` with vector base names (``"tau_max"``: a list of n values).
    reference : Reference or None
        The external reference to feed (``reference_source = 1``), None for the built-in one.

    Raises
    ------
    FmuScenarioError
        The scenario needs something the FMUs cannot do (another robot or reference with
        look-ahead, more than two disturbances or different kinds or durations, a payload offset,
        non-default weights, ...); the message says which key and suggests ``--engine library``.
    """
    sc = scenario
    hint = f"; run it with --engine library (scenario {sc.name!r})"

    def refuse(msg: str) -> FmuScenarioError:
        return FmuScenarioError(f"--engine fmu: {msg}{hint}")

    base = robots.puma560()
    m = sc.controller_model
    if m.nv != base.nv or m.name != base.name or not np.allclose(m.armature, base.armature):
        raise refuse("[robot]: the controller FMU holds the PUMA-560 with motor inertia only")
    s: ControllerSettings = sc.controller_settings
    reference = None
    if not _is_default_reference(sc):
        if s.lookahead:
            raise refuse("[reference]: a non-default reference goes to the FMU as inputs, without look-ahead; "
                         "set [controller] lookahead = false to accept that")
        reference = sc.reference
    cp = parameters.controller_parameters(s, controller_name, controller_vars,
                                          reference_source=int(reference is not None), refuse=refuse)
    q0, v0 = sc.start_state()
    pp = parameters.plant_parameters(sc.plant_settings, q0, v0, sc.plant_params, plant_vars, refuse=refuse)
    return cp, pp, reference


def _fmu_sources() -> list[Path]:
    """What the FMUs run: the ``fmu_src`` scripts and the bundled layers below the experiments."""
    from riapc.fmi import fmubuild

    pkg = Path(__file__).resolve().parents[1]  # riapc/
    below = [pkg / "__init__.py", pkg / "errors.py"]
    for layer in FMU_LAYERS:
        below += sorted((pkg / layer).rglob("*.py"))
    return [*fmubuild.fmu_src_dir().glob("*.py"), *(p for p in below if p.is_file())]


def _fresh(fmu: Path, sources: Sequence[Path]) -> bool:
    if not fmu.is_file():
        return False
    built = fmu.stat().st_mtime
    return all(p.stat().st_mtime <= built for p in sources)


#: The FMU implementations ``riapc run --fmu`` can co-simulate.
FMU_KINDS = ("python", "native")


def ensure_fmus(out: str | Path, dist: str | Path = "dist", kind: str = "python", fmi_version: int = 2) -> tuple[Path, Path]:
    """RIAPCController.fmu and PUMA560Plant.fmu, up to date with the sources; built when missing.

    ``kind="native"``: the native FMUs (no Python inside) in ``<out>/fmu/native`` (``fmi_version=3``:
    the FMI 3.0 ones in ``<out>/fmu/native-fmi3``), packaged from the binaries ``pip install .``
    compiled (:func:`riapc.fmi.native_build.build`) unless those there are newer than the
    binaries and the sources; packaged once into the user cache, keyed by the same inputs as the
    pythonfmu pair with the binaries for the compiled core, and copied from there.  The pythonfmu
    FMUs are FMI 2.0 only.

    Uses ``dist/`` when both FMUs there are newer than ``fmu_src/*.py`` and the bundled layers
    they run (``riapc/{errors,__init__}.py`` and ``riapc/`` :data:`FMU_LAYERS`), else ``<out>/fmu``
    under the same rule, else the pair in the user cache built from the same inputs (a content
    hash, :mod:`riapc.experiments.fmu_reuse`, docs/cache.md; built there once by
    :func:`riapc.fmi.fmubuild.build`) copied into ``<out>/fmu``; with the cache off, builds into
    ``<out>/fmu``.  ``dist/`` is never overwritten.

    Returns
    -------
    controller_fmu, plant_fmu : Path
    """
    # the builders are imported here: a worker process of riapc run, which only steps FMUs, never needs them
    from riapc.fmi import fmubuild, native_build

    if kind not in FMU_KINDS:
        raise RunnerError(f"--fmu: expected one of {FMU_KINDS}, got {kind!r}")
    if fmi_version not in native_build.FMI_VERSIONS or (fmi_version == 3 and kind != "native"):
        raise RunnerError(f"--fmi-version {fmi_version}: expected 2, or 3 with --fmu native (the pythonfmu FMUs are FMI 2.0)")
    sources = _fmu_sources()
    if kind == "native":  # re-packaged when older than the compiled binaries or the sources they read
        binaries = sorted(native_build.binaries_dir().iterdir())
        folder = Path(out) / "fmu" / native_build.NATIVE_DIRS[fmi_version]
        c, p = folder / CONTROLLER_FMU, folder / PLANT_FMU
        if _fresh(c, [*sources, *binaries]) and _fresh(p, [*sources, *binaries]):
            return c, p
        key = fmu_reuse.inputs_key(Path(__file__).resolve().parents[1], fmubuild.fmu_src_dir(),
                                   [b for b in binaries if b.is_file()], ("native", f"fmi{fmi_version}"))
        kept = fmu_reuse.reuse(key, (CONTROLLER_FMU, PLANT_FMU), lambda d: _package_native(d, fmi_version))
        return _package_native(folder, fmi_version) if kept is None else fmu_reuse.copy_into(kept, folder)
    for folder in (Path(dist), Path(out) / "fmu"):
        c, p = folder / CONTROLLER_FMU, folder / PLANT_FMU
        if _fresh(c, sources) and _fresh(p, sources):
            return c, p
    core = compiled_path(*(f"_native{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES))
    key = fmu_reuse.inputs_key(Path(__file__).resolve().parents[1], fmubuild.fmu_src_dir(), [core] if core else [],
                               ("pythonfmu", "fmi2"))
    kept = fmu_reuse.reuse(key, (CONTROLLER_FMU, PLANT_FMU), _build)
    return _build(Path(out) / "fmu") if kept is None else fmu_reuse.copy_into(kept, Path(out) / "fmu")


def _package_native(folder: Path, fmi_version: int) -> tuple[Path, Path]:
    """Package the native pair into ``folder`` itself (:func:`riapc.fmi.native_build.build`, both tables)."""
    from riapc.fmi import native_build

    return (native_build.build(interfaces.CONTROLLER, folder, fmi_version=fmi_version),
            native_build.build(interfaces.PLANT, folder, fmi_version=fmi_version))


def _build(folder: Path) -> tuple[Path, Path]:
    """Build the pythonfmu pair into ``folder``: the two ``pythonfmu build`` subprocesses at the same time.

    Each build reads the built-in reference (the FMUs' start values): :func:`ensure_fmus` is called
    after the scenarios are loaded, so that both read it from the user cache instead of computing it.
    """
    from riapc.fmi import fmubuild

    src = fmubuild.fmu_src_dir()
    with concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="riapc-fmubuild") as pool:
        c, p = (pool.submit(fmubuild.build, src / script, folder) for script in ("riapc_controller.py", "puma560_plant.py"))
        return c.result(), p.result()


def fmi_version_of(fmu: str | Path) -> int:
    """The FMI major version of an FMU (2 or 3), from its model description's ``fmiVersion``."""
    return int(description.read(fmu).fmi_version.split(".")[0] or 2)


def fmu_kind(fmu: str | Path) -> str | None:
    """``"native"`` for an FMU packaged by :mod:`riapc.fmi.native_build` (its ``generationTool``),
    ``"python"`` for a pythonfmu one, else None (another tool, or not a readable FMU)."""
    try:
        tool = description.parse(description.read_xml(fmu)).get("generationTool", "")
    except RiapcError:
        return None
    if tool == "riapc.fmi.native_build":  # riapc.fmi.native_build's generationTool: its module name
        return "native"
    return "python" if tool.lower().startswith("pythonfmu") else None
