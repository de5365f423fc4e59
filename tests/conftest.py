"""Shared fixtures: the PUMA560Plant FMU, built once per test session; the session's own user cache."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

#: The user cache (riapc.store.cache, docs/cache.md) of this test session: a new empty folder, so no
#: test reads what another session or the user's own runs stored; subprocesses inherit it.
_CACHE = tempfile.mkdtemp(prefix="riapc-test-cache-")
os.environ["RIAPC_CACHE_DIR"] = _CACHE
os.environ.pop("RIAPC_NO_CACHE", None)


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A user cache of this test alone (empty, on): ``RIAPC_CACHE_DIR`` set for the test."""
    d = tmp_path / "cache"
    monkeypatch.setenv("RIAPC_CACHE_DIR", str(d))
    monkeypatch.delenv("RIAPC_NO_CACHE", raising=False)
    return d


@pytest.fixture(scope="session")
def plant_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """dist/PUMA560Plant.fmu built by riapc.fmi.fmubuild into a session temp folder."""
    from riapc.fmi import fmubuild

    out = tmp_path_factory.mktemp("fmu")
    return fmubuild.build(fmubuild.fmu_src_dir() / "puma560_plant.py", out)


@pytest.fixture(scope="session")
def plant_fmu_dir(plant_fmu: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The PUMA560Plant FMU extracted once (fmpy needs an unzipped folder)."""
    from fmpy import extract

    return Path(extract(str(plant_fmu), unzipdir=str(tmp_path_factory.mktemp("fmu_x"))))


@pytest.fixture(scope="session")
def controller_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """RIAPCController.fmu built by riapc.fmi.fmubuild into a session temp folder."""
    from riapc.fmi import fmubuild

    out = tmp_path_factory.mktemp("fmu_ctrl")
    return fmubuild.build(fmubuild.fmu_src_dir() / "riapc_controller.py", out)


@pytest.fixture(scope="session")
def closed_loop_ssp(plant_fmu: Path, controller_fmu: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """closed_loop.ssp (controller + plant) built by riapc.fmi.fmubuild.build_ssp."""
    from riapc.fmi import fmubuild

    return fmubuild.build_ssp(plant_fmu, controller_fmu, tmp_path_factory.mktemp("ssp") / "closed_loop.ssp")


@pytest.fixture(scope="session")
def reference_start():
    """``(t, plant_params)``: start at 4.5 s with the plant at the built-in reference's state there."""
    from riapc.model import trajectory

    ref = trajectory.default_reference()
    t = 4.5
    k = ref.index(t)
    return t, {"q_start": ref.q[k].copy(), "qd_start": ref.qd[k].copy()}


@pytest.fixture(scope="module")
def native(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(RIAPCController.fmu, PUMA560Plant.fmu) packaged from the installed native binaries, one pair
    per test module (a module may change its copies); skipped with the reason where they were not built."""
    from riapc.errors import FmuBuildError
    from riapc.fmi import native_build

    try:
        native_build.binaries_dir()
    except FmuBuildError as exc:
        pytest.skip(f"native FMU binaries not built ({exc})")
    return native_build.build_all(tmp_path_factory.mktemp("dist"))


@pytest.fixture(scope="module")
def native3(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(RIAPCController.fmu, PUMA560Plant.fmu), FMI 3.0 (dist/native-fmi3), of the installed native binaries, one
    pair per test module; skipped with the reason where they were not built."""
    from riapc.errors import FmuBuildError
    from riapc.fmi import native_build

    try:
        native_build.binaries_dir()
    except FmuBuildError as exc:
        pytest.skip(f"native FMU binaries not built ({exc})")
    return native_build.build_all(tmp_path_factory.mktemp("dist3"), fmi_version=3)


@pytest.fixture(scope="session")
def win64_bins() -> Path:
    """The folder of RIAPCController.dll and PUMA560Plant.dll, cross-compiled once per session with
    mingw-w64 (riapc.fmi.cross_build: its kept build folder, so a later session only checks it);
    skipped with the reason where mingw-w64 is missing."""
    from riapc.errors import FmuBuildError
    from riapc.fmi import cross_build

    try:
        cross_build.mingw_cxx()
    except FmuBuildError as exc:
        pytest.skip(str(exc))
    return cross_build.win64_binaries()


_FMU_FIXTURES = {"plant_fmu", "plant_fmu_dir", "controller_fmu", "closed_loop_ssp", "native", "native3", "win64_bins"}
_DASK_FIXTURES = {"client"}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests that use a built FMU are marked ``fmu``, those of the win64 binaries also ``win64``, those on a
    Dask cluster ``dask`` (``-m "not fmu and not dask"``, ``-m "not win64"``)."""
    for item in items:
        if _FMU_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.fmu)
        if "win64_bins" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.win64)
        if _DASK_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.dask)
