"""Shared fixtures: the PUMA560Plant FMU, built once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def plant_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """dist/PUMA560Plant.fmu built by riapc.fmubuild into a session temp folder."""
    from riapc import fmubuild

    out = tmp_path_factory.mktemp("fmu")
    return fmubuild.build(fmubuild.fmu_src_dir() / "puma560_plant.py", out)


@pytest.fixture(scope="session")
def plant_fmu_dir(plant_fmu: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The PUMA560Plant FMU extracted once (fmpy needs an unzipped folder)."""
    from fmpy import extract

    return Path(extract(str(plant_fmu), unzipdir=str(tmp_path_factory.mktemp("fmu_x"))))
