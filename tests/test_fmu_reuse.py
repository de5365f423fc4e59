"""FMUs built once and reused while their inputs are unchanged (riapc.experiments.fmu_reuse, docs/cache.md)."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from riapc.experiments import fmu_reuse
from riapc.store import cache

NAMES = ("RIAPCController.fmu", "PUMA560Plant.fmu")


@pytest.fixture
def inputs(tmp_path: Path) -> tuple[Path, Path, Path]:
    """A package folder, a scripts folder and a compiled file: what a build reads."""
    pkg, src = tmp_path / "riapc", tmp_path / "fmu_src"
    (pkg / "fmi").mkdir(parents=True)
    (pkg / "fmi" / "interfaces.py").write_text("TABLE = 1\n")
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "x.pyc").write_bytes(b"\0")
    (pkg / "_fmu_bin").mkdir()
    (pkg / "_fmu_bin" / "big.so").write_bytes(b"\1")
    src.mkdir()
    (src / "riapc_controller.py").write_text("class RIAPCController: ...\n")
    so = tmp_path / "_native.so"
    so.write_bytes(b"\x7fELF")
    return pkg, src, so


class Builder:
    """A stand-in for the two pythonfmu builds: writes the two files and counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, folder: Path) -> tuple[Path, Path]:
        self.calls += 1
        out = []
        for name in NAMES:
            (folder / name).write_bytes(f"{name} build {self.calls}".encode())
            out.append(folder / name)
        return out[0], out[1]


def key_of(inputs: tuple[Path, Path, Path], settings: tuple = ()) -> str:
    pkg, src, so = inputs
    key = fmu_reuse.inputs_key(pkg, src, [so], settings)
    assert key is not None
    return key


def test_same_inputs_reuse_the_pair(cache_dir, inputs) -> None:
    build = Builder()
    a = fmu_reuse.reuse(key_of(inputs), NAMES, build)
    b = fmu_reuse.reuse(key_of(inputs), NAMES, build)
    assert build.calls == 1 and a == b and a is not None
    assert a[0].parent.parent == cache_dir / fmu_reuse.KIND and (a[0].parent / fmu_reuse.STAMP).is_file()
    assert not [p for p in a[0].parent.parent.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_a_compiled_cache_file_does_not_count(inputs) -> None:
    pkg, _, _ = inputs
    before = key_of(inputs)
    (pkg / "__pycache__" / "x.pyc").write_bytes(b"\1")  # derived from the sources
    (pkg / "_fmu_bin" / "big.so").write_bytes(b"\2")  # left out of the pythonfmu FMUs
    assert key_of(inputs) == before


CHANGES = {
    "interface table": lambda pkg, src, so: (pkg / "fmi" / "interfaces.py").write_text("TABLE = 2\n"),
    "new package file": lambda pkg, src, so: (pkg / "fmi" / "new.py").write_text(""),
    "script": lambda pkg, src, so: (src / "riapc_controller.py").write_text("class RIAPCController: pass\n"),
    "compiled core": lambda pkg, src, so: so.write_bytes(b"\x7fELF2"),
}


@pytest.mark.parametrize("change", list(CHANGES), ids=list(CHANGES))
def test_any_changed_input_rebuilds(cache_dir, inputs, change) -> None:
    build = Builder()
    first = fmu_reuse.reuse(key_of(inputs), NAMES, build)
    CHANGES[change](*inputs)
    second = fmu_reuse.reuse(key_of(inputs), NAMES, build)
    assert build.calls == 2 and first != second
    assert first is not None and second is not None and second[0].read_bytes() == b"RIAPCController.fmu build 2"


def test_changed_settings_rebuild(cache_dir, inputs) -> None:
    build = Builder()
    fmu_reuse.reuse(key_of(inputs, ("enumerations", True)), NAMES, build)
    fmu_reuse.reuse(key_of(inputs, ("enumerations", False)), NAMES, build)
    assert build.calls == 2


@pytest.mark.parametrize("damage", ["changed FMU", "missing FMU", "missing stamp", "foreign stamp"])
def test_a_damaged_pair_is_built_again(cache_dir, inputs, damage) -> None:
    build = Builder()
    key = key_of(inputs)
    c, p = fmu_reuse.reuse(key, NAMES, build)
    folder = c.parent
    if damage == "changed FMU":
        p.write_bytes(p.read_bytes()[:-1])
    elif damage == "missing FMU":
        c.unlink()
    elif damage == "missing stamp":
        (folder / fmu_reuse.STAMP).unlink()
    else:
        other = fmu_reuse.reuse("f" * 64, NAMES, build)
        shutil.copy(other[0].parent / fmu_reuse.STAMP, folder / fmu_reuse.STAMP)
    calls = build.calls
    again = fmu_reuse.reuse(key, NAMES, build)
    assert build.calls == calls + 1 and again == (c, p) and _stamp_checks(key, again)


def _stamp_checks(key: str, pair: tuple[Path, Path]) -> bool:
    return fmu_reuse._stamp_ok(pair[0].parent, key, NAMES)


def test_cache_off_or_unwritable_leaves_the_build_to_the_caller(tmp_path, inputs, monkeypatch) -> None:
    build = Builder()
    monkeypatch.setenv(cache.ENV_OFF, "1")
    assert fmu_reuse.inputs_key(*inputs[:2], [inputs[2]]) is None and fmu_reuse.reuse(None, NAMES, build) is None
    monkeypatch.delenv(cache.ENV_OFF)
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv(cache.ENV_DIR, str(blocker / "cache"))
    assert fmu_reuse.reuse(key_of(inputs), NAMES, build) is None and build.calls == 0


def test_a_failed_build_leaves_nothing(cache_dir, inputs) -> None:
    def failing(folder: Path) -> tuple[Path, Path]:
        (folder / NAMES[0]).write_bytes(b"half")
        raise RuntimeError("pythonfmu failed")

    with pytest.raises(RuntimeError, match="pythonfmu failed"):
        fmu_reuse.reuse(key_of(inputs), NAMES, failing)
    assert list((cache_dir / fmu_reuse.KIND).iterdir()) == []


def test_old_unused_pairs_are_pruned(cache_dir, inputs) -> None:
    build = Builder()
    keys = [f"{i:x}" * 64 for i in range(fmu_reuse.KEEP + 2)]
    pairs = [fmu_reuse.reuse(k[:64], NAMES, build) for k in keys]
    old = time.time() - 2 * fmu_reuse.MAX_AGE_S
    os.utime(pairs[0][0].parent, (old, old))  # unused for two days: pruned by the next build
    fmu_reuse.reuse("e" * 64, NAMES, build)
    left = {p.name for p in (cache_dir / fmu_reuse.KIND).iterdir()}
    assert pairs[0][0].parent.name not in left and pairs[1][0].parent.name in left  # recent ones stay past KEEP


def _racer(key: str, barrier, log: Path, results) -> None:
    """One of two processes started together on an empty cache: logs each build it makes and each
    deletion of a complete pair (a folder holding the stamp), then reports the pair it got."""
    real_rmtree = shutil.rmtree

    def logged_rmtree(path, *args, **kwargs):
        if (Path(path) / fmu_reuse.STAMP).is_file() and not Path(path).name.startswith("."):
            with open(log, "a") as f:
                f.write(f"deleted {os.getpid()}\n")
        return real_rmtree(path, *args, **kwargs)

    def slow_build(folder: Path) -> tuple[Path, Path]:
        with open(log, "a") as f:
            f.write(f"built {os.getpid()}\n")
        time.sleep(0.5)  # a build takes a while: without the lock both processes are inside one
        for name in NAMES:
            (folder / name).write_bytes(f"{name} by {os.getpid()}".encode())
        return folder / NAMES[0], folder / NAMES[1]

    shutil.rmtree = logged_rmtree
    barrier.wait()
    pair = fmu_reuse.reuse(key, NAMES, slow_build)
    results.put(None if pair is None else [str(pair[0]), pair[0].read_bytes(), pair[1].read_bytes()])


def test_two_processes_started_together_build_once_and_keep_the_pair(cache_dir, inputs, tmp_path) -> None:
    """Issue 22 review: two builders of one key on an empty cache both built, and the second deleted the
    winner's complete pair to put its own.  Now one builds, the other waits and uses that pair."""
    import multiprocessing

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("needs fork (the test's functions are not importable by a spawned child)")
    ctx = multiprocessing.get_context("fork")
    key, log = key_of(inputs), tmp_path / "log.txt"
    barrier, results = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_racer, args=(key, barrier, log, results)) for _ in range(2)]
    for p in procs:
        p.start()
    got = [results.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert [p.exitcode for p in procs] == [0, 0]
    lines = log.read_text().split()
    assert lines.count("built") == 1 and "deleted" not in lines
    assert got[0] == got[1] and got[0] is not None  # the same pair, the one build's bytes
    assert _stamp_checks(key, (Path(got[0][0]), Path(got[0][0]).with_name(NAMES[1])))


@pytest.mark.fmu
def test_ensure_fmus_builds_once_then_reuses(tmp_path, cache_dir, monkeypatch) -> None:
    """Two runs from two empty folders: the second finds the first's pair by its inputs and builds nothing."""
    from riapc.experiments import fmus
    from riapc.fmi import fmubuild

    nodist = tmp_path / "no-dist"
    first = fmus.ensure_fmus(tmp_path / "run1", dist=nodist)
    assert [f.parent for f in first] == [tmp_path / "run1" / "fmu"] * 2  # a run's FMUs are in its <out>/fmu
    (kept,) = (cache_dir / fmu_reuse.KIND).iterdir()
    assert [(kept / f.name).read_bytes() for f in first] == [f.read_bytes() for f in first]
    real_build = fmubuild.build

    def no_build(*args, **kwargs):
        raise AssertionError("built again")

    monkeypatch.setattr(fmubuild, "build", no_build)
    second = fmus.ensure_fmus(tmp_path / "run2", dist=nodist)
    assert [f.parent for f in second] == [tmp_path / "run2" / "fmu"] * 2
    assert [f.read_bytes() for f in second] == [f.read_bytes() for f in first]
    assert [fmus.fmu_kind(f) for f in second] == ["python", "python"]
    monkeypatch.setattr(fmubuild, "build", real_build)
    monkeypatch.setenv(cache.ENV_OFF, "1")  # off: built into <out>/fmu as before the cache
    assert [f.parent for f in fmus.ensure_fmus(tmp_path / "run3", dist=nodist)] == [tmp_path / "run3" / "fmu"] * 2


def test_ensure_fmus_packages_the_native_pair_once_then_reuses(tmp_path, cache_dir, monkeypatch) -> None:
    """The native pair (``--fmu native``) too: packaged once into the cache (issue 22: it was zipped again,
    reference.txt and all, by every run from an empty folder), then copied into each run's <out>/fmu/native."""
    from riapc.experiments import fmus
    from riapc.fmi import native_build

    first = fmus.ensure_fmus(tmp_path / "run1", kind="native")
    assert [f.parent for f in first] == [tmp_path / "run1" / "fmu" / "native"] * 2
    assert [fmus.fmu_kind(f) for f in first] == ["native", "native"]
    (kept,) = (cache_dir / fmu_reuse.KIND).iterdir()
    assert [(kept / f.name).read_bytes() for f in first] == [f.read_bytes() for f in first]
    real_build = native_build.build

    def no_build(*args, **kwargs):
        raise AssertionError("packaged again")

    monkeypatch.setattr(native_build, "build", no_build)
    second = fmus.ensure_fmus(tmp_path / "run2", kind="native")
    assert [f.read_bytes() for f in second] == [f.read_bytes() for f in first]
    with pytest.raises(AssertionError, match="packaged again"):  # FMI 3.0 is another key: packaged
        fmus.ensure_fmus(tmp_path / "run3", kind="native", fmi_version=3)
    monkeypatch.setattr(native_build, "build", real_build)
    monkeypatch.setenv(cache.ENV_OFF, "1")  # off: packaged into <out>/fmu/native as before the cache
    assert [f.parent for f in fmus.ensure_fmus(tmp_path / "run4", kind="native")] == [tmp_path / "run4" / "fmu" / "native"] * 2
