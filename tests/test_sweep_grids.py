"""Sweeps over several base scenarios (a scenario axis with per-scenario distributions) and unions of
grids (``[[grid]]`` blocks with their own samples, scenarios, controllers and axes): the one-file
interpolation study (issue 19, item 4)."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from riapc.errors import SweepError
from riapc.experiments import sweep
from riapc.experiments.sweep.driver import _sample
from riapc.experiments.sweep.spec import base_scenario
from riapc.experiments.sweep.store import identity

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parent.parent
JITTER = {"kind": "uniform", "low": -0.01, "high": 0.01}
PAYLOAD = {"kind": "uniform", "low": 0.0, "high": 1.0}


def _doc(**extra) -> dict:
    doc = {"sweep": {"name": "g", "scenario": ["nominal", "uncertain"], "controllers": ["lq"], "seed": 3,
                     "t_start": 4.78, "t_stop": 4.83},
           "distributions": {"disturbance_jitter": JITTER, "uncertain": {"payload_mass": PAYLOAD}},
           "grid": [{"samples": 3},
                    {"samples": 2, "scenario": ["uncertain"], "controllers": ["lq", "lq_robust"],
                     "axes": {"horizon": [5]}}]}
    doc.update(extra)
    return doc


@pytest.fixture(scope="module")
def spec() -> sweep.SweepSpec:
    return sweep.from_dict(_doc(), "g.toml")


def test_a_union_of_grids_labels_each_scenario_and_block(spec) -> None:
    assert spec.labels == ("lq+scenario=nominal", "lq+scenario=uncertain", "lq+scenario=uncertain+horizon=5",
                           "lq_robust+scenario=uncertain+horizon=5")
    assert [spec.samples_of(lab) for lab in spec.labels] == [3, 3, 2, 2]
    assert len(spec.tasks) == 3 + 3 + 2 + 2 and spec.samples == 3
    v = spec.variant("lq_robust+scenario=uncertain+horizon=5")
    assert (v.controller, v.scenario, v.overrides) == ("lq_robust", "uncertain", (("horizon", 5),))
    assert spec.scenario_labels == ("nominal", "uncertain")
    assert "payload_mass" not in spec.for_scenario("nominal").distributions
    assert spec.for_scenario("uncertain").distributions["payload_mass"].as_dict()["high"] == 1.0
    assert spec.for_scenario("uncertain").labels == spec.labels[1:]


def test_sample_i_is_the_same_plant_in_every_block_and_as_a_sweep_of_its_own(spec) -> None:
    sub = spec.for_scenario("uncertain")
    base = base_scenario(sub)
    a, b, c = (_sample(sub, 1, base, spec.variant(lab)) for lab in spec.labels[1:])
    assert a == b == c  # the blocks' settings differ, the plant and disturbance do not
    alone = sweep.from_dict({"sweep": {"scenario": "uncertain", "controllers": ["lq"], "samples": 2, "seed": 3,
                                       "t_start": 4.78, "t_stop": 4.83},
                             "distributions": {"disturbance_jitter": JITTER, "payload_mass": PAYLOAD}})
    assert sweep.sample_parameters(alone, 1) == a  # the draws depend on (seed, i, key) only
    n = spec.for_scenario("nominal")
    assert _sample(n, 1, base_scenario(n), spec.variant(spec.labels[0]))["disturbance_time"] == a["disturbance_time"]


def test_the_identity_holds_the_scenarios_not_the_blocks(spec) -> None:
    more = _doc()
    more["grid"].append({"samples": 9, "axes": {"horizon": [7]}})
    assert identity(sweep.from_dict(more), "library") == identity(spec, "library")  # a block more resumes
    other = _doc()
    other["distributions"]["uncertain"]["payload_mass"] = {"kind": "uniform", "low": 0.0, "high": 2.0}
    assert identity(sweep.from_dict(other), "library") != identity(spec, "library")
    fewer = _doc()
    fewer["sweep"]["scenario"] = ["uncertain"]
    del fewer["distributions"]["uncertain"]
    fewer["distributions"]["payload_mass"] = PAYLOAD
    assert identity(sweep.from_dict(fewer), "library") != identity(spec, "library")


def _edit(path: str, value) -> dict:
    doc = copy.deepcopy(_doc())
    *keys, last = path.split(".")
    d = doc
    for k in keys:
        d = d[int(k)] if isinstance(d, list) else d[k]
    if value is KeyError:
        del d[last]
    else:
        d[last] = value
    return doc


@pytest.mark.parametrize("path, value, needle", [
    ("grid.1.scenario", ["nominl"], "[[grid]] 2 scenario: unknown scenario label 'nominl'; expected some of "
                                    "['nominal', 'uncertain']"),
    ("grid.0.repeat", 2, "[[grid]] 1 repeat: unknown key; expected some of ['samples', 'scenario', 'controllers', 'axes']"),
    ("grid.0.samples", 0, "[[grid]] 1 samples: expected an integer >= 1"),
    ("grid.0.samples", KeyError, "[[grid]] 1 samples: required (or [sweep] samples for every block)"),
    ("grid.1.axes", {"horizonn": [5]}, "[[grid]] 2 axes horizonn: unknown axis; expected a scalar controller setting"),
    ("grid.1.controllers", ["lqq"], "[[grid]] 2 controllers: unknown controller 'lqq'; expected some of"),
    ("grid.1.axes", {}, "[[grid]] 2: two variants are labelled 'lq+scenario=uncertain' (also in [[grid]] 1)"),
    ("grid", [], "[[grid]] must be one or more tables"),
    ("axes", {"horizon": [5]}, "[axes] and [[grid]]: use one"),
    ("distributions.unknown", {"payload_mass": PAYLOAD}, "[distributions] unknown: unknown key; expected some of "
                                                          "['payload_mass'"),
    ("distributions.uncertain", {"mass": PAYLOAD}, "[distributions.uncertain] mass: unknown key; expected some of"),
    ("sweep.scenario", ["nominal", "nominal"], "two scenarios are labelled 'nominal'"),
    ("sweep.scenario", [], "expected a scenario (shipped name or TOML path) or a non-empty list of them"),
    ("sweep.scenario", ["nominal", "nope"], "[sweep].scenario nope: scenario 'nope': unknown; shipped ones are ['nominal', 'uncertain']"),
])
def test_bad_grids_and_scenario_axes_are_refused(path: str, value, needle: str) -> None:
    with pytest.raises(SweepError) as exc:
        sweep.from_dict(_edit(path, value), "g.toml")
    msg = str(exc.value)
    assert needle in msg and msg.startswith("g.toml: ") and "\n" not in msg, msg


def test_a_block_cannot_choose_scenarios_without_a_scenario_axis() -> None:
    doc = _doc()
    doc["sweep"]["scenario"] = "uncertain"
    doc["distributions"] = {"payload_mass": PAYLOAD}
    with pytest.raises(SweepError, match=r"\[\[grid\]\] 2 scenario: the sweep has one base scenario"):
        sweep.from_dict(doc, "g.toml")
    del doc["grid"][1]["scenario"]
    spec = sweep.from_dict(doc, "g.toml")  # one scenario, two blocks: no scenario part in the labels
    assert spec.labels == ("lq", "lq+horizon=5", "lq_robust+horizon=5") and len(spec.tasks) == 3 + 2 + 2


def test_the_study_file_is_the_old_28_files_tasks() -> None:
    spec = sweep.load_sweep(ROOT / "sweeps" / "interpolation.toml")
    assert len(spec.scenario_labels) == 8 and len(spec.tasks) == 800  # 784 of issue 14 + LMT at ml 1e2 (16)
    assert {spec.samples_of(lab) for lab in spec.labels if "interpolation" not in lab} == {32}
    pulse = spec.for_scenario("puma_uncertain_pulse01").distributions
    assert pulse["disturbance_scale"].as_dict()["low"] == -2.0 and pulse["payload_mass"].as_dict()["high"] == 2.0


@pytest.mark.dask
def test_a_union_of_grids_runs_and_resumes_a_new_block(tmp_path, spec) -> None:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        first = sweep.run_sweep(spec, tmp_path, client=client, figures=False)
        assert first["complete"] and first["tasks_total"] == 10 and first["tasks_failed"] == 0
        rows = sweep.read_results(tmp_path / sweep.DB_NAME)
        by = {(r["sample"], r["controller"]): r for r in rows}
        assert by[(1, "lq+scenario=uncertain")]["payload_mass_kg"] == by[(1, "lq+scenario=uncertain+horizon=5")]["payload_mass_kg"] > 0
        assert by[(1, "lq+scenario=nominal")]["payload_mass_kg"] == 0.0  # nominal's own plant, not uncertain's payload
        assert by[(2, "lq+scenario=nominal")]["max_error_rad"] != by[(2, "lq+scenario=uncertain")]["max_error_rad"]
        more = _doc()
        more["grid"].append({"samples": 1, "scenario": ["nominal"], "axes": {"horizon": [5]}})
        again = sweep.run_sweep(sweep.from_dict(more), tmp_path, client=client, figures=False)
        assert again["new_rows"] == 1 and again["complete"] and again["tasks_total"] == 11
