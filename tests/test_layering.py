"""Architecture rules that code review alone would let slip: layer direction, no cycles, FMI imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "riapc"
FMI_MODULES = {"pythonfmu", "fmpy"}

#: The layers, lowest first: a module may import its own layer and any lower one, never a higher one.
#: ``riapc/__init__.py`` (the public facade) and ``fmu_src/`` (the adapters) stand above them all.
LAYERS = ("errors", "installed", "store", "_native", "control", "model", "sim", "report", "fmi", "experiments", "cli")
RANK = {name: i for i, name in enumerate(LAYERS)}


def _layer(module: str) -> str | None:
    """``riapc.control.riccati`` -> ``control``; ``riapc`` (the facade) -> None."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "riapc" else None


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(name: str) -> bool:
    """Whether ``riapc.x.y`` names a module or package of riapc (source, or the compiled ``_native``)."""
    parts = name.split(".")
    if parts[0] != "riapc":
        return False
    base = ROOT.joinpath(*parts)
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file() or name == "riapc._native"


def _imports(path: Path, module: str | None = None) -> set[str]:
    """Every module ``path`` imports (absolute names; relative imports resolved), at any depth."""
    tree = ast.parse(path.read_text())
    here = (module or _module_name(path)).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # ``from riapc.control import riccati`` imports the module riapc.control.riccati (and
            # the package riapc.control only to reach it); ``from riapc import _native`` the extension.
            subs = {f"{mod}.{a.name}" for a in node.names}
            names |= subs
            if not any(_is_module(m) for m in subs):
                names.add(mod)
    return names


def _riapc_modules() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _internal(path: Path) -> set[str]:
    known = {_module_name(p) for p in _riapc_modules()} | {"riapc._native"}
    return {m for m in _imports(path) if m in known and m != _module_name(path)}


@pytest.mark.parametrize("path", _riapc_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_layer_direction(path: Path) -> None:
    """No module imports a higher layer (docs/architecture.md), nor the facade ``riapc`` itself."""
    src = _layer(_module_name(path))
    if src is None:
        return  # the facade may import every layer
    assert src in RANK, f"{path}: {src!r} is not a known layer; add it to LAYERS (and docs/architecture.md)"
    for target in _internal(path):
        dst = _layer(target)
        assert dst is not None, f"{path} imports the facade {target!r}: import the module that defines the name"
        assert RANK[dst] <= RANK[src], f"{path} ({src}) imports {target} ({dst}), a higher layer"


def test_no_import_cycle() -> None:
    """The module graph (imports at any depth, inside functions too) has no cycle."""
    graph = {_module_name(p): _internal(p) for p in _riapc_modules()}
    state: dict[str, int] = {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, set())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt] if nxt in stack else [node, nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for mod in sorted(graph):
        if mod not in state:
            visit(mod, [mod])


def test_the_rules_can_fail(tmp_path: Path) -> None:
    """The checkers see relative, absolute and function-level imports."""
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy\nfrom fmpy import simulate_fmu\ndef f():\n    from riapc.experiments import run\n"
                   "    from ..sim import trace\n")
    found = _imports(bad, "riapc.control.bad")
    assert "fmpy" in found and "riapc.experiments.run" in found and "riapc.sim.trace" in found
    assert _layer("riapc.experiments.run") == "experiments" and RANK["experiments"] > RANK["control"]


@pytest.mark.parametrize("path", _riapc_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_only_the_fmi_layer_imports_fmpy(path: Path) -> None:
    """riapc/ is numerics + orchestration: only riapc/fmi/ imports fmpy; nothing imports pythonfmu."""
    found = {m.split(".")[0] for m in _imports(path)} & FMI_MODULES
    if _layer(_module_name(path)) == "fmi":
        assert found <= {"fmpy"}
    else:
        assert not found, f"{path} imports {found}"


@pytest.mark.parametrize("path", _riapc_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_short_modules(path: Path) -> None:
    """One job per module, with room to grow: none over ~400 lines (issue 19)."""
    lines = len(path.read_text().splitlines())
    assert lines <= 420, f"{path}: {lines} lines; split it"


@pytest.mark.parametrize("path", sorted((ROOT / "fmu_src").glob("*.py")), ids=lambda p: p.name)
def test_fmu_adapters_are_thin(path: Path) -> None:
    """The adapters call riapc; they do not do dynamics or control math themselves."""
    src = path.read_text()
    for forbidden in ("pin.aba", "pin.rnea", "solve_discrete_are", "computeABADerivatives", "np.linalg.solve"):
        assert forbidden not in src, f"{path.name} does math: {forbidden}"
    assert len(src.splitlines()) <= 220, f"{path.name}: {len(src.splitlines())} lines; an adapter holds only what is FMU-specific"


def test_fmu_module_names_differ() -> None:
    """pythonfmu caches modules by name (PythonFMU issue 228): the two FMU scripts must not share one."""
    names = [p.stem for p in (ROOT / "fmu_src").glob("*.py") if p.stem != "__init__"]
    assert len(names) == len(set(names)) and {"riapc_controller", "puma560_plant"} <= set(names)
