"""core = "auto" (the default): the native core wherever it implements the settings, numpy otherwise,
recorded in the result; an explicit core that cannot serve the settings is an error (issue 19, item 3)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from riapc import cli
from riapc.control import catalogue
from riapc.control.factory import make_controller, resolve_core
from riapc.control.native import NativeController
from riapc.control.perturbation import Controller
from riapc.control.settings import ControllerSettings
from riapc.errors import SettingsError
from riapc.model import robots, trajectory


def test_auto_resolves_by_catalogue_and_schema() -> None:
    auto, lmt = ControllerSettings(), ControllerSettings(interpolation="lmt")
    assert auto.core == "auto"
    for name in catalogue.names():
        entry = catalogue.get(name)
        assert resolve_core(name, auto) == ("native" if "native" in entry.cores else "numpy")
        assert resolve_core(name, lmt) == "numpy"  # the native core implements lm only (the schema says so)
        assert resolve_core(name, ControllerSettings(core="numpy")) == "numpy"
    model, ref = robots.puma560(), trajectory.default_reference()
    assert isinstance(make_controller("riapc", model, ref, auto), NativeController)
    assert isinstance(make_controller("riapc", model, ref, lmt), Controller)


def test_an_explicit_core_that_cannot_serve_is_an_error() -> None:
    with pytest.raises(SettingsError, match=r"^interpolation: 'lt' runs on the numpy core only .*core = \"auto\""):
        ControllerSettings(core="native", interpolation="lt")
    with pytest.raises(SettingsError, match=r"^core: 'qp_mpc' runs on \['numpy'\] only, not 'native'"):
        resolve_core("qp_mpc", ControllerSettings(core="native"))


def _core_of(out: Path) -> list[str]:
    return [r["core"] for r in json.loads((out / "summary.json").read_text())["runs"]]


def test_the_summary_records_the_resolved_core(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["run", "nominal", "--engine", "library", "--controller", "lq", "--controller", "riapc", "--t-start", "4.78",
            "--t-stop", "4.8", "--quiet", "--jobs", "1"]
    assert cli.main([*base, "--out", str(tmp_path / "a")]) == 0
    assert _core_of(tmp_path / "a") == ["native", "native"]
    assert cli.main([*base, "--set", "interpolation=lmt", "--out", str(tmp_path / "b")]) == 0
    assert _core_of(tmp_path / "b") == ["numpy", "numpy"]
    capsys.readouterr()
    assert cli.main([*base, "--core", "native", "--set", "interpolation=lmt", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "interpolation" in err and "numpy core only" in err
