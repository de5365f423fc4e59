"""Sweep grid axes over any scalar setting or plant key, crossed with the random samples, keyed by the
variant label, resumable (issue 19, item 4)."""

from __future__ import annotations

import pytest

from riapc.errors import SweepError
from riapc.experiments import sweep

pytest.importorskip("distributed")


def _doc(axes: dict, controllers=("lq", "riapc"), samples: int = 2) -> dict:
    return {"sweep": {"name": "ax", "scenario": "uncertain", "controllers": list(controllers), "samples": samples,
                      "seed": 5, "t_start": 4.78, "t_stop": 4.83},
            "distributions": {"payload_mass": {"kind": "uniform", "low": 0.0, "high": 1.0}},
            "axes": axes}


def test_axes_make_labelled_variants() -> None:
    spec = sweep.from_dict(_doc({"horizon": [5, 20], "mass_scale": [0.9, 1.1]}))
    assert spec.labels[:4] == ("lq+horizon=5+mass_scale=0.9", "lq+horizon=5+mass_scale=1.1",
                               "lq+horizon=20+mass_scale=0.9", "lq+horizon=20+mass_scale=1.1")
    v = spec.variant("riapc+horizon=20+mass_scale=1.1")
    assert (v.controller, v.overrides, v.plant) == ("riapc", (("horizon", 20),), (("mass_scale", 1.1),))
    assert sweep.from_dict(_doc({})).labels == ("lq", "riapc")  # no axes: today's keys


@pytest.mark.parametrize("axes, needle", [
    ({"horizonn": [5]}, "unknown axis; expected a scalar controller setting"),
    ({"tau_max": [[1, 2, 3, 4, 5, 6]]}, "unknown axis"),
    ({"horizon": []}, "non-empty list"),
    ({"horizon": [0]}, "horizon: must be an integer in [1, 10000]"),
    ({"interpolation": ["lm", "lqt"]}, "interpolation: expected one of"),
    ({"mass_scale": ["a"]}, "finite numbers"),
    ({"horizon": [5, 5]}, "repeated values"),
])
def test_bad_axes_are_refused(axes: dict, needle: str) -> None:
    with pytest.raises(SweepError) as exc:
        sweep.from_dict(_doc(axes), "t.toml")
    assert needle in str(exc.value) and str(exc.value).startswith("t.toml: "), str(exc.value)


def test_sample_parameters_are_common_random_numbers() -> None:
    from riapc.experiments.sweep.driver import _sample

    spec = sweep.from_dict(_doc({"mass_scale": [0.9, 1.1]}))
    from riapc.experiments.sweep.spec import base_scenario

    base = base_scenario(spec)
    a, b = (_sample(spec, 1, base, spec.variant(f"lq+mass_scale={m}")) for m in (0.9, 1.1))
    assert a["payload_mass"] == b["payload_mass"]  # the other keys are drawn alike at every grid point
    assert set(a["mass_scale"]) == {0.9} and set(b["mass_scale"]) == {1.1}


@pytest.mark.dask
def test_an_axes_sweep_runs_keyed_by_label_and_resumes(tmp_path) -> None:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        spec = sweep.from_dict(_doc({"ml_input_factor": [1e2, 1e6]}, controllers=("iapc",)))
        first = sweep.run_sweep(spec, tmp_path, client=client, figures=False)
        assert first["complete"] and first["tasks_total"] == 4
        rows = sweep.read_results(tmp_path / sweep.DB_NAME)
        assert sorted({r["controller"] for r in rows}) == ["iapc+ml_input_factor=100", "iapc+ml_input_factor=1e+06"]
        assert {r["controller"]: r["settings"] for r in rows}["iapc+ml_input_factor=100"].count('"ml_input_factor": 100.0') == 1
        more = sweep.from_dict(_doc({"ml_input_factor": [1e2, 1e4, 1e6]}, controllers=("iapc",)))
        again = sweep.run_sweep(more, tmp_path, client=client, figures=False)
        assert again["new_rows"] == 2 and again["complete"]  # only the new grid value ran
        errs = {lab: s["max_error_p50_rad"] for lab, s in again["per_controller"].items()}
        assert len(set(errs.values())) == 3  # three ML gains, three loops
