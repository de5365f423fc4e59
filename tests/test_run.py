"""``riapc run``: files, the paper's orderings on a short span around the 4.8 s disturbance, divergence,
FMU engine (and what it refuses)."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from riapc import cli
from riapc.experiments import engines, fmus, run, scenario
from riapc.report import tables, timing
from riapc.report.atomic import write_atomic
from riapc.sim.simulate import DivergenceError

T0, T1 = 4.7, 5.3  # the first disturbance is at 4.8 s
STEPS = 600
CONTROLLERS = ("lq_robust", "iapc", "riapc")
RUN_KEYS = {
    "scenario", "controller", "max_abs_error_rad", "rms_error_rad", "saturated_steps", "position_bound_violations",
    "infeasible_steps", "rho_max", "sim_s", "wall_s", "max_error_growth_rad", "alpha_max", "engine", "diverged",
}
PAPER_PNG = ("fig2_task_space.png", "fig3_nominal_link2.png", "fig4_nominal_link3.png", "fig5_uncertain_link2.png",
             "fig6_uncertain_link3.png", "fig7_rho.png")
HAS_COSIM = importlib.util.find_spec("riapc.fmi.cosim") is not None and importlib.util.find_spec("fmpy") is not None


def _csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.reader(f))
    head, data = rows[0], np.array(rows[1:], float)
    return {h: data[:, i] for i, h in enumerate(head)} | {"_header": head}  # type: ignore[dict-item]


@pytest.fixture(scope="module")
def lib_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """Both paper scenarios, every controller, library engine, 4.7 - 5.3 s."""
    out = tmp_path_factory.mktemp("run_lib")
    scs = run.load_scenarios(["nominal", "uncertain"], T0, T1)
    doc = run.run_scenarios(scs, None, out, engine="library", progress=False)
    return out, doc


def _run(doc: dict, sc: str, c: str) -> dict:
    (r,) = [r for r in doc["runs"] if r["scenario"] == sc and r["controller"] == c]
    return r


# ------------------------------------------------------------------------------------------ files
def test_summary_json(lib_run: tuple[Path, dict]) -> None:
    out, doc = lib_run
    disk = json.loads((out / "summary.json").read_text())
    assert [(r["scenario"], r["controller"]) for r in disk["runs"]] == [
        (s, c) for s in ("nominal", "uncertain") for c in CONTROLLERS
    ]
    for r in disk["runs"]:
        assert RUN_KEYS <= set(r), RUN_KEYS - set(r)
        for key in ("max_abs_error_rad", "rms_error_rad", "max_error_growth_rad"):
            assert len(r[key]) == 6 and all(isinstance(x, float) for x in r[key])
        assert r["engine"] == "library" and r["diverged"] is False
        assert r["sim_s"] == pytest.approx(T1 - T0) and r["wall_s"] > 0
    assert not list(out.glob(".*tmp")) and not list(out.glob(".*.png"))  # no temporary files left


def test_summary_md_and_csv(lib_run: tuple[Path, dict]) -> None:
    out, doc = lib_run
    runs_md, times_md = (out / "summary.md").read_text().strip().split("\n\n")  # the runs, then where the time went
    md = runs_md.splitlines()
    assert len(md) == 2 + 6 and times_md == timing.format_timing(doc["time_s"], 6, doc["jobs"])
    assert "max \\|e\\| j2" in md[0] and "growth j3" in md[0] and "rho_max" in md[0] and "wall" in md[0]
    assert md == tables.format_summary(doc).splitlines()
    cols = tables.trace_columns(6)
    assert cols[:3] == ["time", "q1", "q2"] and cols[-4:] == ["alpha", "rho", "feasible", "saturated"]
    for s in ("nominal", "uncertain"):
        for c in CONTROLLERS:
            d = _csv(out / f"{s}_{c}.csv")
            assert d["_header"] == cols
            assert d["time"].size == STEPS
            assert d["time"][0] == pytest.approx(T0) and d["time"][-1] == pytest.approx(T1 - 0.001)
            assert set(np.unique(d["saturated"])) <= {0.0, 1.0}


def test_figures(lib_run: tuple[Path, dict]) -> None:
    out, doc = lib_run
    names = {Path(p).name for p in doc["figures"]}
    generic = {"task_space.png", "nominal_link2.png", "nominal_link3.png", "uncertain_link2.png", "uncertain_link3.png",
               "uncertain_rho.png"}
    assert generic | set(PAPER_PNG) <= names
    for name in names:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


# ------------------------------------------------------------------------------------------ orderings
def test_identical_scenario_for_every_controller(lib_run: tuple[Path, dict]) -> None:
    out, _ = lib_run
    for s in ("nominal", "uncertain"):
        d = [_csv(out / f"{s}_{c}.csv") for c in CONTROLLERS]
        for other in d[1:]:
            for key in ("time", "q_ref2", "qd_ref3"):
                assert np.array_equal(d[0][key], other[key])
            assert np.array_equal([d[0][f"q{j}"][0] for j in range(1, 7)], [other[f"q{j}"][0] for j in range(1, 7)])


def test_nominal_lq_saturates_iapc_riapc_do_not(lib_run: tuple[Path, dict]) -> None:
    _, doc = lib_run
    assert _run(doc, "nominal", "lq_robust")["saturated_steps"] > 10
    assert _run(doc, "nominal", "iapc")["saturated_steps"] == 0
    assert _run(doc, "nominal", "riapc")["saturated_steps"] == 0


def test_alpha_rises_at_the_disturbance_and_returns_to_zero(lib_run: tuple[Path, dict]) -> None:
    out, doc = lib_run
    for c in ("iapc", "riapc"):
        d = _csv(out / f"nominal_{c}.csv")
        t, a = d["time"], d["alpha"]
        assert np.all(a[t < 4.8] == 0.0)
        assert a[(t >= 4.8) & (t < 4.85)].max() > 0.3
        assert np.all(a[t > 5.1] == 0.0)
    assert _run(doc, "nominal", "lq_robust")["alpha_max"] == 0.0


def test_rho_grows_in_the_uncertain_scenario(lib_run: tuple[Path, dict]) -> None:
    """Under the payload, the robust controllers adapt rho after the disturbance; IAPC has none.

    Measured on this span (library engine, 4.7-5.3 s): rho ends near 21 N m in the uncertain
    scenario and near 7 N m in the nominal one (``riapc run``: 20.95 vs 7.37 at 5.3 s).
    """
    out, doc = lib_run
    for c in ("lq_robust", "riapc"):
        d = _csv(out / f"uncertain_{c}.csv")
        t, rho = d["time"], d["rho"]
        assert rho[t < 4.8].max() < 0.01  # before the disturbance
        assert rho[-1] > 10.0
        nominal = _csv(out / f"nominal_{c}.csv")["rho"]
        assert rho[-1] > 2.0 * nominal[-1]  # it grows further with the model error
        assert _run(doc, "uncertain", c)["rho_max"] == pytest.approx(rho.max(), rel=1e-6)
    assert _run(doc, "uncertain", "iapc")["rho_max"] == 0.0


def test_payload_alone_leaves_rho_near_zero(tmp_path: Path) -> None:
    """A finding, kept as a test: the payload alone (no disturbance) does not make rho grow.

    The surface z = D^T Q xi with the paper's Q = diag(0, I) sees velocity errors only, and the
    payload's error is mostly a static position offset (docs/reproduction.md).
    """
    unc = scenario.load("uncertain").with_span(2.0, 4.7)
    doc = run.run_scenarios([unc], ["riapc"], tmp_path, engine="library", progress=False, figures=False)
    r = _run(doc, "uncertain", "riapc")
    assert r["rho_max"] < 0.01
    assert max(r["max_abs_error_rad"]) > 0.01  # while the static error is there


# ------------------------------------------------------------------------------------------ CLI, divergence
def test_cli_path_scenario_one_scenario_figures_skipped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = (scenario.scenario_dir() / "nominal.toml").read_text()
    toml = toml.replace('name = "nominal"', 'name = "mine"').replace("t_start = 0.0", "t_start = 4.75").replace(
        "t_stop = 23.5", "t_stop = 4.9")
    path = tmp_path / "my.toml"
    path.write_text(toml)
    out = tmp_path / "res"
    code = cli.main(["run", str(path), "--controller", "iapc", "--engine", "library", "--out", str(out), "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "| mine | iapc |" in printed
    files = {p.name for p in out.iterdir()}
    assert {"summary.json", "summary.md", "mine_iapc.csv", "task_space.png", "mine_link2.png", "mine_link3.png"} <= files
    assert not files & set(PAPER_PNG)  # no paper scenario: no paper-numbered copies
    assert "mine_rho.png" not in files  # iapc does not adapt rho: no data, no figure


def test_divergence_is_marked_and_others_go_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    real = engines.LibraryEngine.run

    def fake(self, sc, name, progress=None):  # noqa: ANN001
        tr = real(self, sc, name, progress)
        if name == "lq_robust":
            raise DivergenceError("closed loop diverged at t = 4.8 s (test)", tr.truncated(40))
        return tr

    monkeypatch.setattr(engines.LibraryEngine, "run", fake)
    out = tmp_path / "res"
    code = cli.main(["run", "nominal", "--engine", "library", "--t-start", "4.75", "--t-stop", "4.85",
                     "--controller", "lq_robust", "--controller", "iapc", "--out", str(out), "--quiet",
                     "--jobs", "1"])  # in this process: the monkeypatched engine
    assert code == 1
    cap = capsys.readouterr()
    assert "diverged" in cap.err and "nominal/lq_robust" in cap.err
    assert "lq_robust (diverged)" in cap.out
    doc = json.loads((out / "summary.json").read_text())
    bad, good = doc["runs"]
    assert bad["diverged"] is True and "test" in bad["error"] and bad["rows"] == 40
    assert good["diverged"] is False and good["rows"] == 100
    assert _csv(out / "nominal_lq_robust.csv")["time"].size == 40
    assert {"fig3_nominal_link2.png", "fig4_nominal_link3.png"} <= {p.name for p in out.iterdir()}
    assert "fig5_uncertain_link2.png" not in {p.name for p in out.iterdir()}


def test_bad_arguments() -> None:
    with pytest.raises(run.RunnerError, match="engine"):
        run.run_scenarios(["nominal"], engine="matlab")
    with pytest.raises(run.RunnerError, match="controller"):
        run.run_scenarios(["nominal"], ["lqr"], engine="library")
    with pytest.raises(run.RunnerError, match="nominal"):
        run.load_scenarios(["nominal", "nominal"])


def test_atomic_write(tmp_path: Path) -> None:
    p = write_atomic(tmp_path / "a" / "x.json", "{}")
    assert p.read_text() == "{}"
    write_atomic(p, b"[1]")
    assert p.read_text() == "[1]" and [q.name for q in p.parent.iterdir()] == ["x.json"]


# ------------------------------------------------------------------------------------------ FMU engine
def test_fmu_parameters_mapping_and_refusals() -> None:
    nom = scenario.load("nominal").with_span(T0, T1)
    cp, pp, ref = fmus.fmu_parameters(nom, "riapc")
    assert ref is None and cp["reference_source"] == 0 and cp["controller"] == "riapc"
    assert cp["horizon"] == 10 and cp["tau_max"] == [75.0, 36.0, 11.0, 8.0, 8.0, 8.0]
    k = nom.reference.index(T0)
    assert np.allclose(pp["q_start"], nom.reference.q[k]) and np.allclose(pp["qd_start"], nom.reference.qd[k])
    assert pp["dist_kind"] == "sensor_offset" and pp["dist1_time"] == 4.8 and pp["dist2_time"] == 16.0
    assert pp["dist1_size"] == [0.0, 0.2, 0.2, 0.0, 0.0, 0.0] and pp["dist_duration"] == 0.5
    import dataclasses

    from riapc.model import plant as pl

    def with_dist(*ds: pl.Disturbance) -> scenario.Scenario:
        return dataclasses.replace(nom, plant_settings=dataclasses.replace(nom.plant_settings, disturbances=ds))

    z = np.zeros(6)
    three = with_dist(*[pl.Disturbance(t, "position_jump", z + 0.1) for t in (5.0, 6.0, 7.0)])
    with pytest.raises(fmus.FmuScenarioError, match="two disturbance.*--engine library"):
        fmus.fmu_parameters(three, "iapc")
    mixed = with_dist(pl.Disturbance(5.0, "position_jump", z + 0.1), pl.Disturbance(6.0, "velocity_kick", z + 0.1))
    with pytest.raises(fmus.FmuScenarioError, match="kind"):
        fmus.fmu_parameters(mixed, "iapc")
    odd = dataclasses.replace(nom, controller_settings=nom.controller_settings.replace(epsilon=2.0))
    assert fmus.fmu_parameters(odd, "riapc")[0]["epsilon"] == 2.0
    unc = scenario.load("uncertain")
    if any(unc.plant_params["payload_offset"]):
        assert fmus.fmu_parameters(unc, "riapc")[1]["payload_offset"] == unc.plant_params["payload_offset"]
        no_offset = {"payload_mass": {}, "q_start[1]": {}}  # an FMU without payload_offset[i]
        with pytest.raises(fmus.FmuScenarioError, match="payload_offset"):
            fmus.fmu_parameters(unc, "riapc", plant_vars=no_offset)


@pytest.mark.skipif(not HAS_COSIM, reason="riapc.fmi.cosim (fmpy) is not available: the FMU engine cannot run")
def test_fmu_engine_matches_library(controller_fmu: Path, plant_fmu: Path, lib_run: tuple[Path, dict],
                                    tmp_path: Path) -> None:
    lib_out, lib_doc = lib_run
    scs = run.load_scenarios(["nominal"], T0, T1)
    doc = run.run_scenarios(scs, ["lq_robust", "riapc"], tmp_path, engine="fmu", progress=False, figures=False,
                               fmus=(controller_fmu, plant_fmu))
    for r in doc["runs"]:
        assert r["engine"] == "fmu" and not r["diverged"]
        lib = _run(lib_doc, "nominal", r["controller"])
        assert r["saturated_steps"] == lib["saturated_steps"]
        a, b = _csv(tmp_path / f"nominal_{r['controller']}.csv"), _csv(lib_out / f"nominal_{r['controller']}.csv")
        assert a["_header"] == b["_header"]
        for key in ("q2", "q3", "tau2", "tau3", "alpha", "rho"):
            assert np.allclose(a[key], b[key], rtol=1e-7, atol=1e-7), key
    uncertain = run.load_scenarios(["uncertain"], T0, T1)
    if any(uncertain[0].plant_params["payload_offset"]) and "payload_offset[1]" not in fmus.fmu_variable_names(plant_fmu):
        with pytest.raises(fmus.FmuScenarioError, match="--engine library"):
            run.run_scenarios(uncertain, None, tmp_path / "u", engine="fmu", progress=False,
                                 fmus=(controller_fmu, plant_fmu))
        assert not (tmp_path / "u").exists()


def test_ordering_of_the_maximum_errors(lib_run: tuple[Path, dict]) -> None:
    """The measured ordering on joints 2 and 3 (docs/reproduction.md, claims 4-6):
    riapc <= lq_robust < iapc in both scenarios, i.e. RIAPC beats IAPC (the paper's claims 5-6) and
    IAPC does *not* beat LQ+robust (claim 4 does not reproduce)."""
    _, doc = lib_run
    for sc in ("nominal", "uncertain"):
        m = {c: np.array(_run(doc, sc, c)["max_abs_error_rad"])[[1, 2]] for c in CONTROLLERS}
        assert np.all(m["riapc"] < m["iapc"]), (sc, m)
        assert np.all(m["lq_robust"] < m["iapc"]), (sc, m)
        assert np.all(m["riapc"] <= m["lq_robust"] * 1.05), (sc, m)


@pytest.mark.fmu
def test_fmu_native_equals_fmu_python(controller_fmu: Path, plant_fmu: Path, tmp_path: Path) -> None:
    """``riapc run --fmu native``: the native FMU pair gives the pythonfmu pair's closed loop (issue 13 item 4)."""
    common = ["run", "nominal", "uncertain", "--controller", "riapc", "--t-start", "4.75", "--t-stop", "4.95",
              "--quiet", "--jobs", "1"]
    assert cli.main([*common, "--fmu", "native", "--out", str(tmp_path / "native")]) == 0
    doc = json.loads((tmp_path / "native" / "summary.json").read_text())
    assert doc["fmu"] == "native" and (tmp_path / "native" / "fmu" / "native" / "RIAPCController.fmu").is_file()
    python = run.run_scenarios(run.load_scenarios(["nominal", "uncertain"], 4.75, 4.95), ["riapc"], tmp_path / "python",
                               engine="fmu", progress=False, figures=False, fmus=(controller_fmu, plant_fmu))
    for r in python["runs"]:
        a = _csv(tmp_path / "native" / f"{r['scenario']}_riapc.csv")
        b = _csv(tmp_path / "python" / f"{r['scenario']}_riapc.csv")
        for j in range(1, 7):
            assert np.abs(a[f"q{j}"] - b[f"q{j}"]).max() <= 1e-9, (r["scenario"], j)


@pytest.mark.fmu
def test_cli_interpolation_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``riapc run --interpolation lmt``: the numpy core's LMT through the library engine and the
    pythonfmu FMUs (its controller FMU switches to the numpy core), the same loop; ``--fmu native``
    refuses it in one line (the native controller FMU implements LM only)."""
    base = ["run", "nominal", "--controller", "riapc", "--t-start", "4.78", "--t-stop", "4.84", "--quiet", "--jobs", "1"]
    assert cli.main([*base, "--interpolation", "lmt", "--engine", "library", "--out", str(tmp_path / "lmt")]) == 0
    assert cli.main([*base, "--engine", "library", "--out", str(tmp_path / "lm")]) == 0
    lmt, lm = _csv(tmp_path / "lmt" / "nominal_riapc.csv"), _csv(tmp_path / "lm" / "nominal_riapc.csv")
    assert np.isfinite(lmt["q2"]).all() and np.abs(lmt["q2"] - lm["q2"]).max() < 0.05  # same loop, another LP
    assert cli.main([*base, "--interpolation", "lmt", "--out", str(tmp_path / "fmu")]) == 0
    fmu = _csv(tmp_path / "fmu" / "nominal_riapc.csv")
    assert len(fmu["q2"]) == len(lmt["q2"])
    for j in range(1, 7):
        assert np.abs(fmu[f"q{j}"] - lmt[f"q{j}"]).max() <= 1e-9
    assert np.abs(fmu["q2"] - lm["q2"]).max() > 1e-9  # the FMU ran LMT, not LM
    capsys.readouterr()
    assert cli.main([*base, "--interpolation", "lmt", "--fmu", "native", "--out", str(tmp_path / "native")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--fmu native" in err and "lm only" in err


def test_cli_core_flag_numpy_equals_native(tmp_path: Path) -> None:
    """``riapc run --core numpy`` (library engine): the numpy reference gives the native core's loop (issue 12 item 2)."""
    base = ["run", "nominal", "--controller", "riapc", "--t-start", "4.78", "--t-stop", "4.86", "--quiet", "--jobs", "1",
            "--engine", "library"]
    assert cli.main([*base, "--core", "numpy", "--out", str(tmp_path / "numpy")]) == 0
    assert cli.main([*base, "--core", "native", "--out", str(tmp_path / "native")]) == 0
    a, b = _csv(tmp_path / "numpy" / "nominal_riapc.csv"), _csv(tmp_path / "native" / "nominal_riapc.csv")
    for j in range(1, 7):
        assert np.abs(a[f"q{j}"] - b[f"q{j}"]).max() <= 1e-9 and np.abs(a[f"tau{j}"] - b[f"tau{j}"]).max() <= 1e-7
