"""riapc sweep: small campaigns on Dask, reproducibility, resume, failing tasks, malformed files.

Kept short (2 cores): spans of 0.1-0.15 s around the 4.8 s disturbance, the fast LQ controllers
except in the CLI test, and one LocalCluster (2 worker processes, ~1 s to start) shared by the
module's tests.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from riapc.experiments import sweep

pytest.importorskip("distributed")

SPAN = (4.75, 4.9)


def _doc(**over):
    doc = {"sweep": {"name": "t", "scenario": "uncertain", "controllers": ["lq_robust", "lq"], "samples": 3,
                     "seed": 11, "t_start": SPAN[0], "t_stop": SPAN[1]},
           "distributions": {"payload_mass": {"kind": "uniform", "low": 0.0, "high": 1.0},
                             "mass_scale": {"kind": "normal", "mean": 1.05, "std": 0.03},
                             "disturbance_jitter": {"kind": "normal", "mean": 0.0, "std": 0.01}}}
    for key, value in over.items():
        table, _, name = key.partition("__")
        if value is None:
            doc[table].pop(name, None)
        else:
            doc[table][name] = value
    return doc


def _toml(path: Path, doc: dict) -> Path:
    lines = []
    for table, body in doc.items():
        lines.append(f"[{table}]")
        for k, v in body.items():
            if isinstance(v, dict):
                inner = ", ".join(f"{a} = {json.dumps(b)}" for a, b in v.items())
                lines.append(f"{k} = {{{inner}}}")
            else:
                lines.append(f"{k} = {json.dumps(v)}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


_KEEP = lambda row: {k: v for k, v in row.items() if k not in ("wall_s", "worker")}  # noqa: E731


@pytest.mark.dask
def test_cli_small_sweep(tmp_path, capsys):
    """3 samples x 2 controllers on 2 worker processes through `riapc sweep`: every output."""
    from riapc import cli

    doc = _doc(sweep__controllers=["lq_robust", "riapc"])
    f = _toml(tmp_path / "small.toml", doc)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(f), "--workers", "2", "--out", str(out)]) == 0
    rows = sweep.read_results(out / "results.sqlite")
    assert [(r["sample"], r["controller"]) for r in rows] == [(i, c) for i in range(3) for c in ("lq_robust", "riapc")]
    assert all(r["status"] == "ok" and r["error"] is None for r in rows)
    assert all(0.0 < r["max_error_rad"] < 0.4 and r["sim_s"] == pytest.approx(0.15) for r in rows)
    assert len({r["worker"] for r in rows}) >= 1
    summary = json.loads((out / "sweep_summary.json").read_text())
    assert summary["engine"] == "dask" and summary["samples"] == 3
    assert summary["tasks_done"] == 6 and summary["tasks_failed"] == 0
    for c in ("lq_robust", "riapc"):
        s = summary["per_controller"][c]
        assert s["max_error_p50_rad"] <= s["max_error_p95_rad"]
        assert 0.0 <= s["saturation_rate"] <= 1.0 and 0.0 <= s["bound_violation_rate"] <= 1.0
    csv = (out / "results.csv").read_text().splitlines()
    assert len(csv) == 7 and csv[0].startswith("sample,controller,status")
    assert (out / "max_error.png").stat().st_size > 0 and (out / "error_vs_payload.png").stat().st_size > 0
    shown = capsys.readouterr()
    assert "6/6 tasks" in shown.out
    err = shown.err.splitlines()  # not a terminal: plain progress lines (issue 18 item 5)
    assert "\r" not in shown.err and "\x1b" not in shown.err
    assert "sweep t: start (6 task)" in err and any(s.startswith("sweep t: done (6/6 task) in ") for s in err), err


def test_samples_reproducible_from_seed_and_index():
    spec = sweep.from_dict(_doc(), "t")
    a, b = sweep.sample_parameters(spec, 5), sweep.sample_parameters(spec, 5)
    assert a == b
    assert sweep.sample_parameters(spec, 6) != a
    # The draw is numpy's default_rng(SeedSequence([seed, index, key])): nothing else.
    rng = np.random.default_rng(np.random.SeedSequence([11, 5, sweep.KEYS.index("payload_mass")]))
    assert a["payload_mass"] == rng.uniform(0.0, 1.0, 1)[0]
    # Other distributions and the number of samples do not move a key's draws.
    more = sweep.from_dict(_doc(sweep__samples=50, distributions__length_scale={"kind": "uniform", "low": 1.0, "high": 1.1}), "t")
    c = sweep.sample_parameters(more, 5)
    assert c["payload_mass"] == a["payload_mass"] and c["mass_scale"] == a["mass_scale"]
    assert a["length_scale"] == [1.02] * 6 and c["length_scale"] != a["length_scale"]  # absent: the scenario's
    assert len(set(a["mass_scale"])) == 6 and a["inertia_scale"] == a["mass_scale"]  # per link; inertia follows
    assert a["disturbance_time"][0] != 4.8 and a["initial_offset"] == [0.0] * 6


def test_same_sample_twice_identical_metrics():
    spec = sweep.from_dict(_doc(), "t")
    task = {"sample": 1, "controller": "lq_robust", "engine": "library", "scenario_text": spec.scenario_text,
            "scenario_label": spec.scenario_label, "scenario_hash": "test", "t_start": spec.t_start,
            "t_stop": spec.t_stop, "params": sweep.sample_parameters(spec, 1), "fmus": None}
    r1, r2 = sweep.run_task(task), sweep.run_task(task)  # the second one re-uses the reset controller
    assert r1["status"] == r2["status"] == "ok"
    timing = ("wall_s", "step_us_median", "step_us_p99", "step_us_max")  # measured, not computed
    assert r1["metrics"] == {**r2["metrics"], **{k: r1["metrics"][k] for k in timing}}


def test_resume_same_table_finished_rows_kept(tmp_path, client):
    spec = sweep.from_dict(_doc(sweep__samples=4), "t")
    ref = sweep.run_sweep(spec, tmp_path / "a", client=client, figures=False)
    assert ref["tasks_done"] == 8 and not ref["interrupted"]
    full = sweep.read_results(tmp_path / "a" / "results.sqlite")

    out = tmp_path / "b"
    seen = []

    def ctrl_c(row):
        seen.append(row)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, out, client=client, on_result=ctrl_c, figures=False)
    first = sweep.read_results(out / "results.sqlite")
    assert len(first) == 3  # committed as they came; the summary was still written
    assert json.loads((out / "sweep_summary.json").read_text())["tasks_done"] == 3
    part = sweep.run_sweep(spec, out, client=client, stop_after=2, figures=False)
    assert part["interrupted"] and part["new_rows"] == 2 and part["tasks_done"] == 5
    last = sweep.run_sweep(spec, out, client=client, figures=False)
    assert last["new_rows"] == 3 and last["tasks_done"] == 8 and not last["interrupted"]
    rows = sweep.read_results(out / "results.sqlite")
    assert [_KEEP(r) for r in rows] == [_KEEP(r) for r in full]
    by_key = {(r["sample"], r["controller"]): r for r in rows}
    for r in first:  # not recomputed: same wall time, same worker
        assert by_key[(r["sample"], r["controller"])] == r
    assert sweep.run_sweep(spec, out, client=client, figures=False)["new_rows"] == 0
    # Another sweep into the same folder is refused.
    other = sweep.from_dict(_doc(sweep__seed=12), "t")
    with pytest.raises(sweep.SweepError, match="out: .*another sweep"):
        sweep.run_sweep(other, out, client=client)


def test_failing_task_recorded_and_sweep_goes_on(tmp_path, client):
    doc = _doc(sweep__samples=4, sweep__controllers=["lq_robust"], sweep__seed=1,
               distributions__mass_scale={"kind": "uniform", "low": -0.6, "high": 1.4, "per_link": False})
    spec = sweep.from_dict(doc, "t")
    scales = [sweep.sample_parameters(spec, i)["mass_scale"][0] for i in range(4)]
    assert any(s <= 0 for s in scales) and any(s > 0 for s in scales)
    summary = sweep.run_sweep(spec, tmp_path, client=client, figures=False)
    rows = sweep.read_results(tmp_path / "results.sqlite")
    assert len(rows) == 4
    for r, s in zip(rows, scales):
        if s <= 0:
            assert r["status"] == "error" and "mass_scale" in r["error"] and r["max_error_rad"] is None
            assert r["mass_scale_j1"] == s  # the sampled parameters are kept with the error
        else:
            assert r["status"] == "ok" and r["error"] is None
    assert summary["tasks_failed"] == sum(s <= 0 for s in scales)
    assert summary["per_controller"]["lq_robust"]["errors"] == summary["tasks_failed"]
    assert summary["per_controller"]["lq_robust"]["runs"] == 4 - summary["tasks_failed"]


@pytest.mark.parametrize("over, key", [
    ({"sweep__samples": None}, "[sweep] samples"),
    ({"sweep__samples": 0}, "[sweep] samples"),
    ({"sweep__seed": -1}, "[sweep] seed"),
    ({"sweep__sample": 3}, "[sweep] sample"),
    ({"sweep__scenario": None}, "[sweep] scenario"),
    ({"sweep__scenario": "nope"}, "[sweep].scenario"),
    ({"sweep__controllers": ["pid"]}, "[sweep] controllers"),
    ({"sweep__t_stop": 99.0}, "t_start/t_stop"),
    ({"distributions__payload": {"kind": "fixed", "value": 1.0}}, "[distributions] payload"),
    ({"distributions__payload_mass": {"low": 0.0, "high": 1.0}}, "payload_mass.kind"),
    ({"distributions__payload_mass": {"kind": "uniform", "low": 2.0, "high": 1.0}}, "payload_mass.high"),
    ({"distributions__payload_mass": {"kind": "uniform", "low": 0.0}}, "payload_mass.high"),
    ({"distributions__payload_mass": {"kind": "fixed", "value": 1.0, "per_link": True}}, "payload_mass.per_link"),
    ({"distributions__mass_scale": {"kind": "normal", "mean": 1.0, "std": -0.1}}, "mass_scale.std"),
    ({"distributions__mass_scale": {"kind": "normal", "mean": "1", "std": 0.1}}, "mass_scale.mean"),
    ({"distributions__mass_scale": 1.1}, "mass_scale"),
])
def test_malformed_sweep_names_the_key(over, key):
    with pytest.raises(sweep.SweepError) as exc:
        sweep.from_dict(_doc(**over), "bad.toml")
    msg = str(exc.value)
    assert key in msg and msg.startswith("bad.toml") and "\n" not in msg
    assert isinstance(exc.value, ValueError)


def test_cli_malformed_file_one_line_exit_2(tmp_path, capsys):
    from riapc import cli

    f = _toml(tmp_path / "bad.toml", _doc(distributions__initial_offset={"kind": "normal", "mean": 0.0}))
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "initial_offset.std" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()
    assert cli.main(["sweep", str(tmp_path / "missing.toml")]) == 2


def test_shipped_sweep_file_loads():
    spec = sweep.load_sweep(Path(__file__).resolve().parent.parent / "sweeps" / "payload.toml")
    assert spec.samples >= 10 and set(spec.distributions) == set(sweep.KEYS)
    p = sweep.sample_parameters(spec, 0)
    assert 0.0 <= p["payload_mass"] <= 1.0 and len(p["disturbance_scale"]) == 2


def test_fmu_engine_matches_library_and_reuses_instances(tmp_path, client, controller_fmu, plant_fmu):
    """--engine fmu: one CoSimulation per worker thread, reset between samples; same numbers as the library."""
    doc = _doc(sweep__samples=2, sweep__controllers=["lq_robust"],
               distributions__mass_scale={"kind": "normal", "mean": 1.05, "std": 0.03, "per_link": False},
               distributions__initial_offset={"kind": "normal", "mean": 0.0, "std": 0.002})
    spec = sweep.from_dict(doc, "t")
    fmus = (controller_fmu, plant_fmu)
    sweep.run_sweep(spec, tmp_path / "fmu", client=client, engine="fmu", fmus=fmus, figures=False)
    sweep.run_sweep(spec, tmp_path / "lib", client=client, engine="library", figures=False)
    a = sweep.read_results(tmp_path / "fmu" / "results.sqlite")
    b = sweep.read_results(tmp_path / "lib" / "results.sqlite")
    assert [r["status"] for r in a] == ["ok", "ok"]
    for ra, rb in zip(a, b):
        assert ra["max_error_rad"] == pytest.approx(rb["max_error_rad"], rel=1e-9, abs=1e-12)
        assert ra["saturated_steps"] == rb["saturated_steps"]
    # In this process: two samples, one pair of FMU instances.
    base = {"controller": "lq_robust", "engine": "fmu", "scenario_text": spec.scenario_text,
            "scenario_label": spec.scenario_label, "scenario_hash": "fmu-test", "t_start": spec.t_start,
            "t_stop": spec.t_stop, "fmus": (str(controller_fmu), str(plant_fmu))}
    for i in range(2):
        assert sweep.run_task({**base, "sample": i, "params": sweep.sample_parameters(spec, i)})["status"] == "ok"
    assert sum(1 for k in sweep.worker_cache() if k[0] == "fmu") == 1
    # Per-link scales cannot go through the plant FMU: refused before anything runs.
    with pytest.raises(sweep.SweepError, match=r"\[distributions\] mass_scale"):
        sweep.run_sweep(sweep.from_dict(_doc(), "t"), tmp_path / "x", client=client, engine="fmu", fmus=fmus)
    assert not (tmp_path / "x").exists()


def test_bad_workers_refused_before_anything(tmp_path):
    with pytest.raises(sweep.SweepError, match="--workers"):
        sweep.run_sweep(sweep.from_dict(_doc(), "t"), tmp_path / "o", workers=0)
    assert not (tmp_path / "o").exists()


def _old_database(path: Path, spec, engine: str = "library") -> None:
    """A results database as riapc wrote it before the provenance columns (issue 18 item 4), with one row."""
    import sqlite3

    from riapc.experiments.sweep import store

    base = sweep.spec.base_scenario(spec)
    old = store.columns(base.controller_model.nv, len(base.disturbances))[:-len(store.PROVENANCE_COLUMNS)]
    db = sqlite3.connect(str(path))
    db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
    db.execute("INSERT INTO meta VALUES ('identity', ?)", (store.identity(spec, engine),))
    db.execute(f"CREATE TABLE results ({', '.join(f'{c!r} {t}' for c, t in old)}, PRIMARY KEY (sample, controller))")
    db.execute("INSERT INTO results (sample, controller, status, wall_s, worker) VALUES (0, 'lq', 'ok', 1.5, 'old')")
    db.commit()
    db.close()


def test_rows_say_how_they_were_made_and_old_databases_resume(tmp_path, client):
    """Each row: engine, fmu, core, interpolation, settings (JSON) and the id of its worker's provenance;
    a database from before these columns resumes (migrated; its rows kept, NULL there)."""
    import importlib.metadata

    from riapc.control.settings import ControllerSettings

    spec = sweep.from_dict(_doc(sweep__samples=2, sweep__controllers=["lq"]), "t")
    out = tmp_path / "old"
    out.mkdir()
    _old_database(out / "results.sqlite", spec)
    with pytest.raises(sweep.SweepError):  # a layout that is not an older riapc's is still refused
        bad = tmp_path / "bad"
        bad.mkdir()
        import sqlite3

        db = sqlite3.connect(str(bad / "results.sqlite"))
        db.execute("CREATE TABLE results (sample INTEGER, colour TEXT)")
        db.commit()
        db.close()
        sweep.run_sweep(spec, bad, client=client, figures=False)
    res = sweep.run_sweep(spec, out, client=client, figures=False)
    assert res["new_rows"] == 1 and res["tasks_done"] == 2
    old, new = sweep.read_results(out / "results.sqlite")
    assert (old["sample"], old["worker"], old["engine"], old["provenance"]) == (0, "old", None, None)
    assert (new["engine"], new["fmu"], new["core"], new["interpolation"]) == ("library", None, "native", "lm")
    assert json.loads(new["settings"]) == json.loads(json.dumps(ControllerSettings().to_dict()))
    docs = sweep.store.read_provenance(out / "results.sqlite")
    prov = docs[new["provenance"]]
    assert prov["riapc"]["version"] == importlib.metadata.version("riapc")
    assert prov["packages"]["numpy"] == np.__version__ and prov["platform"]["machine"]
    assert json.loads((out / "sweep_summary.json").read_text())["provenance"] == docs
    assert sweep.run_sweep(spec, out, client=client, figures=False)["new_rows"] == 0  # migrated once, resumes
