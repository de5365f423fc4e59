"""Issue 15 item 1: ``riapc run --jobs N`` runs its (scenario, controller) runs on worker processes through
the experiment engine; files and numbers are those of a serial run; Ctrl-C stops every worker and
writes no summary; the summary records the total wall time and the real-time factor."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from riapc import cli
from riapc.experiments import run
from riapc.report import timing

ROOT = Path(__file__).resolve().parent.parent
SPAN = (4.75, 4.95)
TIMING = {"wall_s", "wall_s_total", "realtime_factor", "jobs", "out", "files", "figures",
          "step_us_median", "step_us_p99", "step_us_max", "time_s"}


def _strip(doc: object) -> object:
    if isinstance(doc, dict):
        return {k: _strip(v) for k, v in doc.items() if k not in TIMING}
    if isinstance(doc, list):
        return [_strip(v) for v in doc]
    return doc


def _same_outputs(a: Path, b: Path) -> None:
    names = sorted(p.name for p in a.iterdir() if p.is_file())
    assert names == sorted(p.name for p in b.iterdir() if p.is_file())
    for name in names:
        x, y = (a / name), (b / name)
        if name == "summary.json":
            assert _strip(json.loads(x.read_text())) == _strip(json.loads(y.read_text()))
        elif name == "summary.md":  # the runs' table (its last column is the wall time), not the timing table after it
            assert [r.rsplit("|", 2)[0] for r in x.read_text().split("\n\n")[0].splitlines()] == \
                   [r.rsplit("|", 2)[0] for r in y.read_text().split("\n\n")[0].splitlines()]
        else:
            assert x.read_bytes() == y.read_bytes(), name


def test_parallel_run_equals_serial_run(tmp_path: Path) -> None:
    scs = run.load_scenarios(["nominal", "uncertain"], *SPAN)
    one = run.run_scenarios(scs, None, tmp_path / "one", engine="library", progress=False, jobs=1)
    two = run.run_scenarios(scs, None, tmp_path / "two", engine="library", progress=True, jobs=2)
    assert (one["jobs"], two["jobs"]) == (1, 2)
    assert [(r["scenario"], r["controller"]) for r in two["runs"]] == [(r["scenario"], r["controller"]) for r in one["runs"]]
    _same_outputs(tmp_path / "one", tmp_path / "two")
    assert len(list((tmp_path / "two").glob("*.csv"))) == 6 and len(two["figures"]) == 13


def test_parallel_fmu_run_equals_serial_run(tmp_path: Path, controller_fmu: Path, plant_fmu: Path) -> None:
    scs = run.load_scenarios(["nominal"], *SPAN)
    kw = {"engine": "fmu", "progress": False, "fmus": (controller_fmu, plant_fmu), "figures": False}
    run.run_scenarios(scs, ["lq_robust", "riapc"], tmp_path / "one", jobs=1, **kw)
    run.run_scenarios(scs, ["lq_robust", "riapc"], tmp_path / "two", jobs=2, **kw)
    _same_outputs(tmp_path / "one", tmp_path / "two")


def test_cli_reports_wall_time_and_realtime_factor(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert cli.main(["run", "nominal", "--engine", "library", "--t-start", "4.75", "--t-stop", "4.85", "--out", str(out),
                     "--controller", "lq", "--controller", "lq_robust", "--jobs", "2", "--quiet"]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "summary.json").read_text())
    assert doc["jobs"] == 2 and doc["wall_s_total"] > 0
    assert doc["realtime_factor"] == pytest.approx(0.2 / doc["wall_s_total"], rel=1e-9)
    assert f"{doc['realtime_factor']:.2f} x real time" in printed and "0.2 s simulated" in printed
    # where the time went (issue 22): every phase, in the JSON, the summary.md and the last lines printed
    times = doc["time_s"]
    startup = ["startup"] if timing.process_age() is not None else []  # the process's age: Linux only
    assert list(times) == [*startup, "references", "fmus", "runs", "figures", "other", "total"]
    assert all(v >= 0.0 for v in times.values()) and times["runs"] > 0.0
    # the phases telescope to the total: each lap is exact (Sterbenz: readings within a factor 2), the sums round <= 7 eps
    assert sum(v for k, v in times.items() if k != "total") == pytest.approx(times["total"], rel=1e-12, abs=1e-12)
    assert times["total"] >= doc["wall_s_total"]  # the CLI's laps start before the scenarios are loaded
    table = timing.format_timing(times, 2, 2)
    assert printed.rstrip().endswith(table) and (out / "summary.md").read_text().rstrip().endswith(table)
    assert "| runs (2 on 2 processes) |" in table and "| total |" in table
    with pytest.raises(run.RunnerError, match="--jobs"):
        run.run_scenarios(["nominal"], engine="library", out=tmp_path / "x", jobs=0)
    assert cli.main(["run", "--jobs", "0", "--engine", "library", "--out", str(tmp_path / "y")]) == 2


def _default_sigint() -> None:
    """The child starts with SIGINT at its default, as under a terminal: a test run started in the
    background (``pytest &``, a non-interactive shell's job) inherits SIGINT ignored, and Python then
    never installs its KeyboardInterrupt handler, so the Ctrl-C below would go unheard."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _live_workers(pid: int) -> list[psutil.Process]:
    """The running children of ``pid`` that are pool workers: a short-lived child (a build
    subprocess, the multiprocessing resource tracker) may exit, or be a not-yet-reaped zombie,
    between listing the children and reading their command lines; such a child is skipped."""
    workers = []
    try:
        children = psutil.Process(pid).children()
    except psutil.NoSuchProcess:
        return workers
    for child in children:
        try:
            if "resource_tracker" not in " ".join(child.cmdline()):
                workers.append(child)
        except (psutil.NoSuchProcess, psutil.ZombieProcess, psutil.AccessDenied):
            continue
    return workers


def _still_running(process: psutil.Process) -> bool:
    """A zombie has stopped: it only waits for its (new) parent to reap it, which in a container
    whose PID 1 does not reap may never happen."""
    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_ctrl_c_stops_every_worker_and_writes_no_summary(tmp_path: Path) -> None:
    """SIGINT to the process group (what a terminal's Ctrl-C sends) in the middle of a 2-worker batch."""
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "riapc.cli", "run", "--engine", "library", "--jobs", "2",
                             "--out", str(out), "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=_default_sigint)
    children: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            workers = _live_workers(proc.pid)
            if len(workers) >= 2:
                children = psutil.Process(proc.pid).children(recursive=True)
                break
            time.sleep(0.1)
        assert len(children) >= 2, "the workers did not start"
        time.sleep(3.0)  # they are running their first runs now (23.5 s each)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert b"interrupted" in err
    gone, alive = psutil.wait_procs(children, timeout=10)
    assert not [p for p in alive if _still_running(p)], alive
    left = sorted(p.name for p in out.iterdir()) if out.exists() else []
    assert "summary.json" not in left and "summary.md" not in left and not [n for n in left if n.endswith(".tmp")], left


def test_an_interrupted_batch_leaves_no_half_written_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The workers write the CSVs and figures (issue 22); stopped by Ctrl-C mid-write (Pool.terminate:
    SIGTERM, no clean-up of their own), their temporaries are removed by the parent."""
    out = tmp_path / "out"

    def interrupted(*args: object, **kwargs: object) -> None:
        out.mkdir(parents=True, exist_ok=True)
        for name in (".nominal_lq.csv.abc123.tmp", ".nominal_link2.png.def456.tmp"):
            (out / name).write_text("half")
        (out / "mine.tmp").write_text("not riapc's")
        raise KeyboardInterrupt

    monkeypatch.setattr(run, "run_batch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run.run_scenarios(run.load_scenarios(["nominal"], *SPAN), ["lq"], out, engine="library", progress=False, jobs=2)
    assert sorted(p.name for p in out.iterdir()) == ["mine.tmp"]
