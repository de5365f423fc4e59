"""Variants: label + controller + setting overrides, in scenario files and riapc run; results keyed by
the label (issue 19, item 4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from riapc import cli
from riapc.errors import ScenarioError
from riapc.experiments import scenario as scen

BASE = '[scenario]\nname = "v"\nt_start = 4.78\nt_stop = 4.83\n'
TWO = BASE + '''controllers = ["iapc"]
[[variant]]
label = "iapc_h5"
controller = "iapc"
overrides = {horizon = 5, ml_input_factor = 100.0}
[[variant]]
label = "riapc_lmt"
controller = "riapc"
overrides = {interpolation = "lmt", ml_input_factor = 1e6}
'''


def test_scenario_variants_parse() -> None:
    sc = scen.from_text(TWO)
    assert [(v.label, v.controller, v.overrides) for v in sc.variants] == [
        ("iapc", "iapc", ()), ("iapc_h5", "iapc", (("horizon", 5), ("ml_input_factor", 100.0))),
        ("riapc_lmt", "riapc", (("interpolation", "lmt"), ("ml_input_factor", 1e6)))]
    assert sc.controllers == ("iapc", "iapc", "riapc")
    assert sc.variants[1].settings(sc.controller_settings).horizon == 5
    only = scen.from_text(BASE + '[[variant]]\ncontroller = "lq"\n')  # no controllers = [...]: the variants only
    assert [v.label for v in only.variants] == ["lq"]
    assert [v.label for v in scen.from_text(BASE).variants] == ["lq_robust", "iapc", "riapc"]  # the default


@pytest.mark.parametrize("table, needle", [
    ('controller = "pid"', "unknown controller 'pid'; expected one of ['lq'"),
    ('controller = "iapc"\noverrides = {horizonn = 5}', "overrides.horizonn: unknown controller setting; expected one of"),
    ('controller = "iapc"\noverrides = {horizon = 0}', "overrides: horizon: must be an integer in [1, 10000]"),
    ('controller = "iapc"\nlabel = "a b"', "label: 'a b' must be"),
    ('controller = "iapc"\nhorizon = 5', "horizon: unknown key"),
    ('controller = "lq_robust"', "two variants are labelled 'lq_robust'"),
])
def test_bad_variants_are_one_line_errors(table: str, needle: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        scen.from_text(BASE + f'controllers = ["lq_robust"]\n[[variant]]\n{table}\n')
    assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


def test_run_keys_results_by_variant_label(tmp_path: Path) -> None:
    path = tmp_path / "v.toml"
    path.write_text(TWO + '[[disturbance]]\ntime = 4.8\nkind = "position_jump"\nsize = [0, 0.35, 0.35, 0, 0, 0]\n')
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--engine", "library", "--quiet", "--jobs", "1", "--out", str(out)]) == 0
    doc = json.loads((out / "summary.json").read_text())
    assert [(r["variant"], r["controller"], r["core"], r["settings"]["horizon"]) for r in doc["runs"]] == [
        ("iapc", "iapc", "native", 10), ("iapc_h5", "iapc", "native", 5), ("riapc_lmt", "riapc", "numpy", 10)]
    assert doc["runs"][2]["settings"]["ml_input_factor"] == 1e6
    files = sorted(p.name for p in out.glob("*.csv"))
    assert files == ["v_iapc.csv", "v_iapc_h5.csv", "v_riapc_lmt.csv"]
    a, b = (np.genfromtxt(out / f, delimiter=",", names=True) for f in ("v_iapc.csv", "v_iapc_h5.csv"))
    assert a.size == b.size and not np.array_equal(a["tau2"], b["tau2"])  # another ML gain, another loop
    md = (out / "summary.md").read_text()
    assert "| v | iapc_h5 |" in md and "| v | riapc_lmt |" in md
