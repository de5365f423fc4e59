"""Every result says how it was made (issue 18 item 4): the ``provenance`` block and the per-run
fields of ``summary.json`` (the sweep rows: tests/test_sweep.py)."""

from __future__ import annotations

import importlib.metadata
import json
import platform
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from riapc import cli
from riapc.control.settings import ControllerSettings
from riapc.experiments import fmus, provenance, run

ROOT = Path(provenance.__file__).resolve().parents[2]
SPAN = ["--t-start", "4.78", "--t-stop", "4.8"]  # 20 steps


def _head() -> str | None:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        return None
    res = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    return res.stdout.strip() if res.returncode == 0 else None


def test_summary_json_says_how_each_run_was_made(tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert cli.main(["run", "nominal", "--controller", "riapc", "--controller", "qp_mpc", "--engine", "library",
                     "--core", "numpy", *SPAN, "--out", str(out), "--quiet", "--jobs", "1"]) == 0
    doc = json.loads((out / "summary.json").read_text())
    prov = doc["provenance"]
    assert prov["riapc"]["version"] == importlib.metadata.version("riapc")
    head = _head()
    if head is not None:  # a source checkout with git (the README's and CI's case)
        assert prov["riapc"]["commit"] == head and isinstance(prov["riapc"]["dirty"], bool)
        assert prov["riapc"]["git"] == "checkout"
    assert prov["platform"]["platform"] == platform.platform() and prov["platform"]["machine"] == platform.machine()
    assert prov["platform"]["python"] == platform.python_version()
    assert prov["packages"]["numpy"] == np.__version__ and prov["packages"]["pin"] == importlib.metadata.version("pin")
    assert doc["engine"] == "library" and doc["fmu"] is None
    settings = ControllerSettings(core="numpy").to_dict()
    for r, name in zip(doc["runs"], ("riapc", "qp_mpc")):
        assert r["controller"] == name
        assert (r["engine"], r["fmu"], r["core"], r["interpolation"]) == ("library", None, "numpy", "lm")
        assert r["settings"] == json.loads(json.dumps(settings))  # complete, as JSON


def test_core_is_the_one_used(tmp_path: Path) -> None:
    """Default settings: the compiled core steps riapc, numpy steps qp_mpc (it has no other)."""
    doc = run.run_scenarios(run.load_scenarios(["nominal"], 4.78, 4.8), ["riapc", "qp_mpc"], tmp_path, engine="library",
                            progress=False, figures=False)
    assert [(r["controller"], r["core"]) for r in doc["runs"]] == [("riapc", "native"), ("qp_mpc", "numpy")]
    assert doc["runs"][0]["settings"]["core"] == "auto"  # what was asked; "core" above is what core = "auto" chose


def test_git_state_without_checkout_or_git(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Installed from a wheel (no checkout around the package) or no git program: no commit, said so,
    never an error."""
    got = provenance.git_state(tmp_path)
    assert got == {"commit": None, "dirty": None, "git": "installed package, no git checkout"}
    (tmp_path / ".git").mkdir()
    (tmp_path / "pyproject.toml").write_text("")
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    got = provenance.git_state(tmp_path)
    assert got["commit"] is None and got["git"].startswith("git not available")
    monkeypatch.undo()
    if _head() is not None:
        assert provenance.git_state(ROOT)["commit"] == _head()


@pytest.mark.fmu
def test_fmu_runs_name_their_kind(controller_fmu: Path, plant_fmu: Path, tmp_path: Path) -> None:
    """The pythonfmu pair: fmu "python" (read from the FMU when it is given), the settings' core;
    the native pair: fmu "native", the compiled core."""
    scs = run.load_scenarios(["nominal"], 4.78, 4.8)
    doc = run.run_scenarios(scs, ["riapc"], tmp_path / "py", engine="fmu", progress=False, figures=False,
                            fmus=(controller_fmu, plant_fmu))
    assert doc["fmu"] == "python" and fmus.fmu_kind(controller_fmu) == "python"
    (r,) = doc["runs"]
    assert (r["engine"], r["fmu"], r["core"], r["interpolation"]) == ("fmu", "python", "native", "lm")
    doc = run.run_scenarios(scs, ["riapc"], tmp_path / "nat", engine="fmu", progress=False, figures=False, fmu="native")
    (r,) = doc["runs"]
    assert doc["fmu"] == "native" and (r["fmu"], r["core"]) == ("native", "native")
    assert fmus.fmu_kind(tmp_path / "nat" / "fmu" / "native" / fmus.CONTROLLER_FMU) == "native"
    assert fmus.fmu_kind(tmp_path / "no.fmu") is None
