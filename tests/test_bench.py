"""`riapc bench --quick`: the document's schema and that every configuration ran (no timed assertion:
speed is what the bench reports, never what a test checks)."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
import scipy.linalg

from riapc.control import catalogue
from riapc.experiments import bench
from riapc.experiments import bench_setup as setup


@pytest.fixture(scope="module")
def doc():
    return bench.run_bench(quick=True, cosim=False, sweep=False)


@pytest.fixture(scope="module")
def expected():
    arms = setup.arm_states(quick=True)
    cfgs, skipped = setup.configurations(arms, bench.QUICK_HORIZONS)
    return {c.key for c, _ in cfgs}, {s["config"] for s in skipped}


def test_every_configuration_ran_once(doc, expected):
    keys, skipped = expected
    got = [r["key"] for r in doc["results"]]
    assert len(got) == len(set(got))
    assert set(got) == keys
    assert {s["config"] for s in doc["skipped"]} == skipped
    for r in doc["results"]:
        assert r["steps"] >= 8, r["key"]  # the smallest window (10 steps) minus its start-up step
        assert 0 < r["median_us"] <= r["p99_us"] <= r["max_us"], r["key"]
        assert r["first_step_us"] > 0 and r["build_s"] > 0
        if catalogue.get(r["controller"]).lq_gain:
            assert math.isfinite(r["gain_rel_err_max"]), r["key"]  # every controller with an LQ gain
        else:
            assert r["gain_rel_err_max"] is None, r["key"]  # none to check (nmpc_acados), not 0.0
        if r["controller"] == "qp_mpc":
            assert r["qp_solver_only"] is not None
        if r["qp_solver_only"] is not None:  # the solver's share of the step, never more than the step
            assert 0 < r["qp_solver_only"]["median_us"] <= r["median_us"]


def test_axes_cover_the_issue(doc):
    """Every controller, both cores, every QP solver and linearisation of the schema, n_c 1-40, 6/7/9 joints."""
    rows = doc["results"]
    assert doc["schema"] == bench.SCHEMA
    assert doc["axes"]["arms"] == {"puma560": 6, "panda7": 7, "panda": 9}
    assert {r["n_joints"] for r in rows} == {6, 7, 9}
    skipped = {s["config"] for s in doc["skipped"]}
    for arm in setup.ARMS:
        at = [r for r in rows if r["arm"] == arm and r["horizon"] == setup.BASE_HORIZON]
        here = {n for n in catalogue.names() if n not in setup.PEERS or arm in setup.PEERS[n].arms}
        missing = {n for n in here if any(k.split()[:3] == [arm, f"n_c={setup.BASE_HORIZON}", n] for k in skipped)}
        assert missing == {n for n in here if setup.missing_extra(n)}
        assert {r["controller"] for r in at} == here - missing
        assert {r["qp_solver"] for r in at if r["controller"] == "qp_mpc"} == set(setup.choices("qp_solver"))
        for name in here - missing:
            assert {r["core"] for r in at if r["controller"] == name} == set(catalogue.get(name).cores)
    lins = {r["linearization"] for r in rows if r["controller"] == "riapc"}
    refused = {s["config"].split()[-1] for s in doc["skipped"]}
    assert lins | refused >= set(setup.choices("linearization") or ("state",))
    puma = [r for r in rows if r["arm"] == "puma560" and r["label"].startswith("riapc native")]
    assert sorted({r["horizon"] for r in puma}) == sorted(set(bench.QUICK_HORIZONS) | {setup.BASE_HORIZON})


def test_ratios_are_of_this_run(doc):
    by_key = {r["key"]: r for r in doc["results"]}
    whats = {(x["arm"], x["what"]) for x in doc["ratios"]}
    for arm in setup.ARMS:
        assert (arm, "qp_mpc daqp / qp_mpc osqp") in whats
        assert (arm, "qp_mpc osqp / riapc native state") in whats
    for x in doc["ratios"]:
        num, den = by_key[x["numerator"]], by_key[x["denominator"]]
        top = num["qp_solver_only"]["median_us"] if "solver only" in x["what"] else num["median_us"]
        assert x["ratio"] == top / den["median_us"]
        assert num["arm"] == den["arm"] == x["arm"] and num["horizon"] == den["horizon"] == x["horizon"]


def test_document_and_figure_are_written(doc, tmp_path):
    path, png = bench.write_bench(doc, tmp_path)
    assert json.loads(path.read_text()) == json.loads(json.dumps(doc))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = bench.format_bench(doc)
    for r in doc["results"]:
        assert r["label"] in text


def test_a_choice_the_settings_refuse_is_listed_not_run(monkeypatch):
    """The axes come from the schema's choices: a choice ControllerSettings refuses is skipped with its reason."""
    real = setup.choices
    monkeypatch.setattr(setup, "choices", lambda name: real(name) + (("no_such_solver",) if name == "qp_solver" else ()))
    arms = setup.arm_states(("puma560",), quick=True)
    cfgs, skipped = setup.configurations(arms, (setup.BASE_HORIZON,), ("qp_mpc",))
    assert {c.label for c, _ in cfgs} == {f"qp_mpc {s}" for s in real("qp_solver")}
    assert [s["config"] for s in skipped] == ["puma560 n_c=10 qp_mpc no_such_solver"]
    assert "qp_solver" in skipped[0]["reason"] and "osqp" in skipped[0]["reason"]


def test_reference_precomputation_is_reported(doc):
    """Time and memory of the "reference" table: per configuration, and cold / cached on each core."""
    if "reference" not in setup.choices("linearization"):
        pytest.skip("no linearization = reference in this settings schema")
    for r in doc["results"]:
        p = r["precomputation"]
        if r["linearization"] == "reference":
            rows = doc["states"][r["arm"]]["steps"]
            assert p["steps"] >= rows and p["bytes"] == p["steps"] * p["bytes_per_step"] > 0, r["key"]
        else:
            assert p is None, r["key"]
    pre = doc["reference_precomputation"]
    assert {(p["core"], p["reference"]) for p in pre} == {(c, "bench window") for c in catalogue.get("riapc").cores}
    for p in pre:
        assert p["cold"]["cached"] is False and p["cached"]["cached"] is True
        assert p["cold"]["steps"] == p["cached"]["steps"] == p["samples"]
        assert p["cold"]["bytes"] == p["cached"]["bytes"] > 0


def test_crop_keeps_the_table_chunks():
    """A cropped reference starts at a chunk boundary, so its "reference" table's rows are the full
    table's: tolerance 0 (the same chunks through the same arithmetic)."""
    import numpy as np

    from riapc.control import schedule
    from riapc.control.settings import ControllerSettings
    from riapc.model import robots, trajectory

    full, puma = trajectory.default_reference(), robots.puma560()
    s = ControllerSettings(core="numpy", linearization="reference")
    head = setup.crop(full, 0.0, 0.6)  # rows 0-600 of the full table: its chunks 0, 1 and the start of 2
    part = setup.crop(full, 0.4, 0.6)  # starts at 0.256 s, the boundary of chunk 1
    assert part.t[0] == full.t[schedule.CHUNK] and part.t[-1] == head.t[-1]
    a, b = schedule.compute(puma, head, s, 2), schedule.compute(puma, part, s, 2)
    for name in ("A", "B", "K", "residual", "flagged"):
        assert np.array_equal(getattr(a, name)[schedule.CHUNK:], getattr(b, name)), name


def _qp_mpc_from_an_extra(monkeypatch, horizons, modules):
    """qp_mpc as a peer of the PUMA-560 at ``horizons`` whose catalogue entry needs the extra "peers"
    of ``modules`` (standing in for nmpc_acados)."""
    entry = dataclasses.replace(catalogue.get("qp_mpc"), extra="peers", extra_modules=modules)
    monkeypatch.setitem(catalogue.CATALOGUE, "qp_mpc", entry)
    monkeypatch.setitem(setup.PEERS, "qp_mpc", setup.Peer(horizons, ("puma560",)))


def test_a_peer_runs_on_its_axes_only_and_without_its_extra_is_skipped(monkeypatch):
    """A controller of PEERS (qp_mpc standing in for nmpc_acados) runs only on its arms at its
    horizons; with a module of its extra missing, each of those configurations is listed under
    ``skipped`` with the ``pip install`` that brings it, and the others still run."""
    arms = setup.arm_states(("puma560", "panda7"), quick=True)
    solvers = set(setup.choices("qp_solver"))
    _qp_mpc_from_an_extra(monkeypatch, (5, 10, 20), ("numpy",))
    cfgs, skipped = setup.configurations(arms, bench.HORIZONS, ("qp_mpc", "riapc"))
    qp = {(c.arm, c.horizon) for c, _ in cfgs if c.controller == "qp_mpc"}
    assert qp == {("puma560", h) for h in (5, 10, 20)} and not skipped
    assert {c.label for c, _ in cfgs if c.controller == "qp_mpc"} == {f"qp_mpc {s}" for s in solvers}
    riapc = [c for c, _ in cfgs if c.controller == "riapc"]

    _qp_mpc_from_an_extra(monkeypatch, (5, 10, 20), ("numpy", "riapc_no_such_module"))
    assert setup.missing_extra("qp_mpc") == 'pip install "riapc[peers]" (no module riapc_no_such_module)'
    cfgs, skipped = setup.configurations(arms, bench.HORIZONS, ("qp_mpc", "riapc"))
    assert [c for c, _ in cfgs] == riapc
    assert {s["config"] for s in skipped} == {f"puma560 n_c={h} qp_mpc {s}" for h in (5, 10, 20) for s in solvers}
    assert {s["reason"] for s in skipped} == {setup.missing_extra("qp_mpc")}


def test_without_an_extra_the_bench_says_what_to_install(monkeypatch):
    """The document and the terminal table list a peer without its extra as skipped, with the
    ``pip install`` line (nmpc_acados without ``riapc[peers]``; qp_mpc standing in)."""
    _qp_mpc_from_an_extra(monkeypatch, (10,), ("riapc_no_such_module",))
    doc = bench.run_bench(quick=True, cosim=False, sweep=False, arms=("puma560",), controllers=("riapc", "qp_mpc"),
                          horizons=(10,))
    assert {r["controller"] for r in doc["results"]} == {"riapc"}
    assert {s["config"] for s in doc["skipped"]} == {f"puma560 n_c=10 qp_mpc {s}" for s in setup.choices("qp_solver")}
    assert 'pip install "riapc[peers]"' in bench.format_bench(doc)
    assert not any("qp_mpc" in x["what"] for x in doc["ratios"])


def test_cli_bench_arm_and_controller_are_checked(tmp_path, capsys):
    """`riapc bench --arm/--controller`: an unknown name is one line naming the valid ones (exit 2)."""
    from riapc import cli

    out = str(tmp_path / "b")
    assert cli.main(["bench", "--arm", "nope", "--no-cosim", "--no-sweep", "--quiet", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "unknown bench arm 'nope'" in err and "puma560" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exc:
        cli.main(["bench", "--controller", "nope", "--out", out])
    assert exc.value.code == 2 and "qp_mpc" in capsys.readouterr().err


def test_gain_error_keeps_a_nan_and_skips_a_controller_without_an_lq_gain(monkeypatch):
    """A NaN gain is reported, not swallowed by max(0.0, nan) == 0.0; a controller whose catalogue
    entry has no LQ gain (nmpc_acados) gets None, whatever zeroed matrices it carries."""
    import types

    import numpy as np

    eye = np.eye(2)
    monkeypatch.setattr(bench, "lq_ml_weights", lambda s: types.SimpleNamespace(V=eye, W=eye, V_ml=eye, W_ml=eye))
    good = types.SimpleNamespace(model_matrices=(eye, eye), gains=(None, None))
    P = scipy.linalg.solve_discrete_are(eye, eye, eye, eye)
    good.gains = (np.linalg.solve(eye + P, P), None)
    assert bench._gain_error(good, None) <= 8 * np.finfo(float).eps  # the reference's own formula: rounding only
    nan = np.full((2, 2), np.nan)
    for gains in ((nan, None), (nan, good.gains[0]), (good.gains[0], nan)):  # a finite ML gain after it hides nothing
        assert math.isnan(bench._gain_error(types.SimpleNamespace(model_matrices=(eye, eye), gains=gains), None))
    zeroed = types.SimpleNamespace(model_matrices=(0 * eye, 0 * eye), gains=(0 * eye, None))
    assert not bench._has_gains("nmpc_acados", zeroed)
    assert bench._has_gains("lq", good)


def test_the_extras_of_the_catalogue_are_riapcs():
    """Every extra a catalogue entry names is one of pyproject.toml's optional dependency groups, and
    the missing-extra messages name it (the catalogue is the one place it is written)."""
    import tomllib
    from pathlib import Path

    groups = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    named = [e for e in catalogue.CATALOGUE.values() if e.extra is not None]
    assert named  # nmpc_acados
    for e in named:
        assert e.extra in groups and e.extra_modules, e.name
        assert e.install == f'pip install "riapc[{e.extra}]"'
    from riapc.control import acados_build

    assert acados_build.EXTRA == catalogue.get("nmpc_acados").install
