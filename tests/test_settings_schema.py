"""The settings schema is the one source of every setting (issue 19, item 2): the dataclass validates
from it, the FMU parameters, scenario parser, CLI, native settings text and docs read it, and the C++
reader knows exactly its keys."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from riapc import cli
from riapc.control import docgen, schema
from riapc.control.settings import ControllerSettings
from riapc.errors import SettingsError

ROOT = Path(__file__).resolve().parent.parent


def test_every_field_has_its_schema_and_its_default_validates() -> None:
    entries = schema.schema()
    assert [s.name for s in entries] == [f.name for f in dataclasses.fields(ControllerSettings)]
    for s in entries:
        assert s.kind in schema.KINDS and s.doc and s.summary
        assert s.validate(s.default) == getattr(ControllerSettings(), s.name)
        assert s.parse(schema.default_text(s)) == s.validate(s.default)  # what --list-settings prints, --set takes
        if s.choices is not None:
            assert s.kind == "str" and s.default in s.choices


@pytest.mark.parametrize("name, bad", [("horizon", 0), ("horizon", 10001), ("horizon", 2.5), ("epsilon", 0.0),
                                       ("gamma", -1.0), ("gamma", float("nan")), ("lookahead", 1),
                                       ("interpolation", "lqt"), ("tau_max", (1.0, -1.0, 1, 1, 1, 1)),
                                       ("newton_max_iterations", 101)])
def test_the_dataclass_refuses_what_the_schema_refuses(name: str, bad) -> None:
    with pytest.raises(SettingsError, match=f"^{name}: "):
        ControllerSettings(**{name: bad})
    with pytest.raises(SettingsError, match=f"^{name}: "):
        schema.of(name).validate(bad)


def test_parse_values_and_refusals_name_the_valid_ones() -> None:
    assert schema.parse("horizon", "5") == 5 and schema.parse("lookahead", "false") is False
    assert schema.parse("ml_input_factor", "1e6") == 1e6 and schema.parse("tau_max", "1,2,3") == (1.0, 2.0, 3.0)
    with pytest.raises(SettingsError, match=r"horizon: 'five' is not a int; expected \[1, 10000\]"):
        schema.parse("horizon", "five")
    with pytest.raises(SettingsError, match=r"interpolation: expected one of \('lm', 'lt', 'lmt', 'lmt_qp'\)"):
        schema.parse("interpolation", "lqt")
    with pytest.raises(SettingsError, match=r"horizonn: unknown controller setting; expected one of \['sample_time'"):
        schema.parse("horizonn", "5")


def test_list_settings_prints_every_setting(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "--list-settings"]) == 0
    out = capsys.readouterr().out
    for s in schema.schema():
        assert re.search(rf"^{s.name} ", out, re.M), s.name
    assert re.search(r"^horizon +int +\[1, 10000\] \[samples\]  default 10$", out, re.M)


def test_docs_settings_md_is_up_to_date() -> None:
    """docs/settings.md is what ``python -m riapc.control.docgen docs/settings.md`` writes."""
    assert (ROOT / "docs" / "settings.md").read_text() == docgen.markdown()


def test_a_dummy_setting_reaches_every_consumer() -> None:
    """One more field (a subclass standing for one edit in settings.py): every consumer sees it."""
    code = textwrap.dedent("""
        import dataclasses, io, contextlib
        from riapc.control import settings as st
        from riapc.control.fields import setting
        base = st.ControllerSettings
        st.ControllerSettings = dataclasses.make_dataclass(
            "ControllerSettings", [("dummy_gain", float, setting(2.0, "A dummy gain. Used nowhere.", unit="s", low=0.0,
                                                                 high=5.0, native=False, fmu=True))],
            bases=(base,), frozen=True)
        from riapc import cli
        from riapc.control import docgen, native, schema
        from riapc.errors import SettingsError, ScenarioError
        from riapc.experiments import scenario
        from riapc.fmi import interfaces, parameters
        S = st.ControllerSettings
        assert S().dummy_gain == 2.0 and S(dummy_gain=3).dummy_gain == 3.0
        for bad in (6.0, "x"):
            try:
                S(dummy_gain=bad)
                raise AssertionError(bad)
            except SettingsError as exc:
                assert str(exc).startswith("dummy_gain: ") and "[0, 5] s" in str(exc), exc
        var = interfaces.CONTROLLER["dummy_gain"]  # an FMU parameter, its range and unit from the schema
        assert (var.type, var.unit, var.low, var.high, var.causality) == ("Real", "s", 0.0, 5.0, "parameter")
        assert var.check(6.0, "dummy_gain") is not None and var.start_values(6) == [2.0]
        assert parameters.controller_parameters(S(dummy_gain=1.5), "riapc")["dummy_gain"] == 1.5
        sc = scenario.from_text('[scenario]\\nname = "x"\\n[controller]\\ndummy_gain = 4.0\\n')
        assert sc.controller_settings.dummy_gain == 4.0
        try:
            scenario.from_text('[scenario]\\nname = "x"\\n[controller]\\ndummy_gain = 9.0\\n')
            raise AssertionError("scenario took 9")
        except ScenarioError as exc:
            assert "dummy_gain" in str(exc)
        assert schema.parse("dummy_gain", "0.5") == 0.5
        assert "| `dummy_gain` | float | s | [0, 5] | `2` |" in docgen.markdown()
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert cli.main(["run", "--list-settings"]) == 0
        assert "dummy_gain" in buf.getvalue()
        assert "dummy_gain" not in native.settings_text(S())  # native = False: not sent to the C++ reader
        print("ok")
    """)
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]


# ---------------------------------------------------------------- the C++ reader, both sides
def _cpp_keys() -> set[str]:
    """The setting names the C++ reader (native/src/settings_io.cpp) matches, read from its source."""
    src = (ROOT / "native" / "src" / "settings_io.cpp").read_text()
    body = src[src.index("Settings read_settings"):]
    keys = set(re.findall(r'\{"([a-z_]+)",\s*&s\.', body)) | set(re.findall(r'key == "([a-z_]+)"', body))
    return keys - {"end"}


def test_the_cpp_reader_source_knows_exactly_the_schemas_native_keys() -> None:
    native_keys = {s.name for s in schema.schema() if s.native is not False}
    ignored = {s.name for s in schema.schema() if s.native is False}
    assert native_keys <= _cpp_keys(), native_keys - _cpp_keys()
    assert _cpp_keys() <= native_keys | ignored, _cpp_keys() - native_keys - ignored


@pytest.mark.skipif("not __import__('riapc.control.native', fromlist=['x']).available()")
def test_the_compiled_reader_takes_every_native_key_and_refuses_others() -> None:
    from riapc.control import native
    from riapc.model import robots

    model = native.model_text(robots.puma560())
    text = native.settings_text(ControllerSettings())
    assert [line.split()[0] for line in text.splitlines()[:-1]] == [s.name for s in schema.schema()
                                                                     if s.native is not False]
    native._native.Core(model, "riapc", text, None, None, None, 0.0)
    with pytest.raises(native._native.SettingsFormatError, match="dummy_gain"):
        native._native.Core(model, "riapc", text.replace("end\n", "dummy_gain 1\nend\n"), None, None, None, 0.0)
    with pytest.raises(SettingsError, match=r"interpolation: the native core implements \['lm'\] only"):
        native.settings_text(ControllerSettings(interpolation="lt", core="numpy"))


def test_run_set_changes_every_scenarios_settings(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from riapc.experiments import run

    seen = {}

    def fake(scenarios, controllers, out, **kw):
        seen["settings"] = [sc.controller_settings for sc in scenarios]
        raise SystemExit(0)

    monkeypatch.setattr(run, "run_scenarios", fake)
    with pytest.raises(SystemExit):
        cli.main(["run", "nominal", "uncertain", "--engine", "library", "--set", "horizon=5", "--set",
                  "ml_input_factor=1e6", "--set", "lookahead=false", "--out", str(tmp_path)])
    assert [(s.horizon, s.ml_input_factor, s.lookahead) for s in seen["settings"]] == [(5, 1e6, False)] * 2
    for bad, needle in (("horizonn=5", "unknown controller setting; expected one of ['sample_time'"),
                        ("horizon=0", "horizon: must be an integer in [1, 10000] samples, got 0"),
                        ("horizon", "expected name=value")):
        assert cli.main(["run", "--engine", "library", "--set", bad, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1, err
