"""The controller catalogue is the one list of controllers: every consumer reads it (issue 19, item 1)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from riapc import cli
from riapc.control import catalogue
from riapc.control.settings import ControllerSettings
from riapc.errors import RiapcError, ScenarioError, SettingsError, SweepError
from riapc.experiments import scenario as scen

ROOT = Path(__file__).resolve().parent.parent
#: A controller that exists nowhere but in the catalogue: the numpy LQ code under another name (the
#: C++ core knows its controllers by name, so a new one runs on numpy until the C++ learns it).
DUMMY = dataclasses.replace(catalogue.get("lq"), name="dummy_lq", description="a test entry",
                            implementations={"numpy": catalogue.get("lq").implementations["numpy"]})


@pytest.fixture
def dummy(monkeypatch: pytest.MonkeyPatch) -> catalogue.ControllerEntry:
    monkeypatch.setitem(catalogue.CATALOGUE, DUMMY.name, DUMMY)
    return DUMMY


def _scenario_text(controllers: list[str]) -> str:
    return f'[scenario]\nname = "t"\nt_stop = 0.01\ncontrollers = {controllers!r}\n'.replace("'", '"')


def test_every_entry_is_consistent() -> None:
    fields = {f.name for f in dataclasses.fields(ControllerSettings)}
    for entry in catalogue.CATALOGUE.values():
        assert entry.cores and set(entry.cores) <= set(catalogue.CORES), entry
        assert set(entry.settings) <= fields, (entry.name, set(entry.settings) - fields)
        assert entry.description and "\n" not in entry.description
        for core in entry.cores:  # every implementation is importable and builds through one protocol
            assert callable(catalogue.implementation(entry.name, core).build)
    assert set(catalogue.default_names()) <= set(catalogue.names())


def test_check_names_one_rule_for_every_list_of_controllers() -> None:
    # the --controller option and a sweep's controllers list go through it (duplicates D2)
    assert catalogue.check_names(["riapc", "lq"], "controller") == ("riapc", "lq")
    assert catalogue.check_names((), "controller") == ()
    with pytest.raises(SettingsError, match=r"^grid: unknown controller 'pid'; expected some of \['lq', "):
        catalogue.check_names(["lq", "pid"], "grid")
    with pytest.raises(SettingsError, match=r"^x: unknown controller 3; "):
        catalogue.check_names([3], "x")

    class Mine(ValueError):
        pass

    with pytest.raises(Mine, match=r"^controller: repeated names in \['lq', 'lq'\]$"):
        catalogue.check_names(["lq", "lq"], "controller", Mine)


def test_unknown_name_lists_the_catalogue() -> None:
    with pytest.raises(SettingsError, match="unknown controller 'pid'.*'lq', 'lq_robust', 'iapc', 'riapc', 'qp_mpc'"):
        catalogue.get("pid")
    with pytest.raises(SettingsError, match=r"core: 'native' does not implement 'qp_mpc'; it runs on \['numpy'\]"):
        catalogue.implementation("qp_mpc", "native")


def test_a_dummy_entry_reaches_the_cli_scenarios_and_sweeps(dummy: catalogue.ControllerEntry, tmp_path: Path, capsys) -> None:
    run = next(a for a in cli._parser()._subparsers._group_actions[0].choices["run"]._actions
               if "--controller" in a.option_strings)
    assert dummy.name in run.help and dummy.description in run.help
    assert cli.main(["run", "nominal", "--engine", "library", "--controller", "pid", "--out", str(tmp_path / "r")]) == 2
    assert "dummy_lq" in capsys.readouterr().err  # riapc run's one-line refusal lists it
    assert cli.main(["run", "nominal", "--engine", "library", "--controller", dummy.name, "--t-start", "1",
                     "--t-stop", "1.01", "--jobs", "1", "--quiet", "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / f"nominal_{dummy.name}.csv").is_file()
    sc = scen.from_text(_scenario_text(["lq", dummy.name]))
    assert sc.controllers == ("lq", dummy.name)
    with pytest.raises(ScenarioError, match="dummy_lq"):  # the valid choices name it
        scen.from_text(_scenario_text(["pid"]))
    from riapc.experiments.sweep import spec

    doc = {"sweep": {"name": "t", "scenario": "nominal", "controllers": [dummy.name], "samples": 1, "seed": 0}}
    assert spec.from_dict(doc).controllers == (dummy.name,)
    with pytest.raises(SweepError, match="dummy_lq"):
        spec.from_dict({**doc, "sweep": {**doc["sweep"], "controllers": ["pid"]}})


def test_a_dummy_entry_builds_and_plots(dummy: catalogue.ControllerEntry) -> None:
    from riapc.control.factory import make_controller
    from riapc.model import robots, trajectory
    from riapc.report import plots

    ctrl = make_controller(dummy.name, robots.puma560(), trajectory.default_reference(), ControllerSettings())
    assert ctrl.name == dummy.name and not ctrl.interpolate and not ctrl.use_robust
    assert plots._style(dummy.name) == {"color": dummy.color, "ls": dummy.linestyle}


def test_a_dummy_entry_reaches_the_fmu_parameter() -> None:
    """The controller FMU's ``controller`` items are the catalogue's (read when interfaces is imported)."""
    code = textwrap.dedent(f"""
        import dataclasses
        from riapc.control import catalogue
        catalogue.CATALOGUE["dummy_lq"] = dataclasses.replace(catalogue.get("lq"), name="dummy_lq", implementations={{"numpy": "riapc.control.perturbation:Controller"}})
        catalogue.CATALOGUE["no_fmu"] = dataclasses.replace(catalogue.get("lq"), name="no_fmu", fmu=False)
        from riapc.fmi import interfaces, parameters
        from riapc.control.settings import ControllerSettings
        var = interfaces.CONTROLLER["controller"]  # an enumeration of the catalogue's FMU entries
        names = [i.name for i in var.items]
        assert "dummy_lq" in names and "no_fmu" not in names, names
        assert var.check(var.item_value("dummy_lq"), "controller") is None
        assert "dummy_lq (5)" in var.check(0, "controller")
        assert parameters.controller_parameters(ControllerSettings(), "dummy_lq")["controller"] == "dummy_lq"
        print("ok")
    """)
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


@pytest.mark.skipif("not __import__('riapc.control.native', fromlist=['x']).available()")
def test_the_cpp_reader_knows_exactly_the_catalogues_native_controllers() -> None:
    """Both sides of the C++ settings reader's ``parse_kind``: each native entry is accepted, others refused."""
    from riapc.control import native
    from riapc.model import robots

    model = native.model_text(robots.puma560())
    text = native.settings_text(ControllerSettings())
    for name in catalogue.names():
        if "native" in catalogue.get(name).cores:
            native._native.Core(model, name, text, None, None, None, 0.0)
        else:
            with pytest.raises(native._native.SettingsFormatError, match="unknown name"):
                native._native.Core(model, name, text, None, None, None, 0.0)
    with pytest.raises(RiapcError, match="native core does not implement 'qp_mpc'"):
        native.NativeController("qp_mpc", robots.puma560(), None, ControllerSettings())


def test_one_exception_root() -> None:
    """Every exception class riapc defines is under RiapcError (issue 19, item 5); the two that carry a
    trace stay RuntimeErrors too."""
    import importlib
    import inspect

    from riapc.fmi import calls
    from riapc.sim.simulate import DivergenceError

    found = []
    for path in sorted((ROOT / "riapc").rglob("*.py")):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        if name.endswith("__main__"):
            continue
        try:
            module = importlib.import_module(name)
        except ImportError:  # optional dependencies (dask, fmpy) of a module not installed here
            continue
        found += [c for _, c in inspect.getmembers(module, inspect.isclass)
                  if issubclass(c, BaseException) and c.__module__ == name]
    assert len(found) > 20
    assert [c for c in found if not issubclass(c, RiapcError)] == []
    for cls in (DivergenceError, calls.CosimError, calls.FmiCallError, calls.StepDiscarded):
        assert issubclass(cls, RiapcError) and issubclass(cls, RuntimeError)
