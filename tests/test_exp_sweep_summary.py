"""Issue 11 item 8: a sweep's summary and CSV describe exactly the current sweep file's tasks (recomputed
from the database, with how many are done), also while it runs and after it was killed; an
unreachable scheduler creates nothing; an absurd ``samples`` gets one line."""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from riapc import cli
from riapc.experiments import sweep
from riapc.experiments.sweep import cluster, driver

pytest.importorskip("distributed")

CONTROLLERS = ["lq_robust", "lq"]


def _doc(samples: int) -> dict:
    return {"sweep": {"name": "t", "scenario": "uncertain", "controllers": CONTROLLERS, "samples": samples, "seed": 3,
                      "t_start": 4.75, "t_stop": 4.85},
            "distributions": {"payload_mass": {"kind": "uniform", "low": 0.0, "high": 1.0}}}


def _toml(path: Path, samples: int, t_stop: float = 4.85) -> Path:
    path.write_text(f'[sweep]\nname = "t"\nscenario = "uncertain"\ncontrollers = {json.dumps(CONTROLLERS)}\n'
                    f"samples = {samples}\nseed = 3\nt_start = 4.75\nt_stop = {t_stop}\n"
                    '[distributions]\npayload_mass = {kind = "uniform", low = 0.0, high = 1.0}\n')
    return path


def _summary(out: Path) -> dict:
    return json.loads((out / "sweep_summary.json").read_text())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    lc = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    c = Client(lc)
    yield c
    c.close()
    lc.close()


def test_fewer_samples_in_the_same_folder_summarise_only_those(tmp_path: Path, client) -> None:
    out = tmp_path / "out"
    big = sweep.run_sweep(sweep.from_dict(_doc(4), "t"), out, client=client, figures=False)
    assert (big["tasks_total"], big["tasks_done"], big["complete"]) == (8, 8, True)
    small = sweep.run_sweep(sweep.from_dict(_doc(2), "t"), out, client=client, figures=False)
    assert small["new_rows"] == 0
    assert (small["tasks_total"], small["tasks_done"], small["complete"], small["database_rows"]) == (4, 4, True, 8)
    rows = [r for r in sweep.read_results(out / "results.sqlite") if r["sample"] < 2]
    for c in CONTROLLERS:
        e = [r["max_error_rad"] for r in rows if r["controller"] == c]
        assert small["per_controller"][c]["runs"] == 2
        assert small["per_controller"][c]["max_error_p50_rad"] == float(np.percentile(e, 50))
    csv = (out / "results.csv").read_text().splitlines()
    assert len(csv) == 1 + 4 and all(line.split(",")[0] in ("0", "1") for line in csv[1:])
    assert _summary(out)["tasks_total"] == 4 and _summary(out)["database_rows"] == 8


def test_summary_on_disk_while_running_is_the_current_file(tmp_path: Path, client,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """Before the first task and after every row (OUTPUT_EVERY_S = 0 here) the summary on disk says how
    many of *this* file's tasks are done: what a killed sweep leaves behind."""
    out = tmp_path / "out"
    sweep.run_sweep(sweep.from_dict(_doc(2), "t"), out, client=client, figures=False)
    assert _summary(out)["complete"] is True
    seen = []

    def look(row: dict) -> None:
        seen.append(_summary(out))

    grown = sweep.from_dict(_doc(4), "t")
    monkeypatch.setattr(driver, "OUTPUT_EVERY_S", 0.0)
    final = sweep.run_sweep(grown, out, client=client, figures=False, on_result=look)
    assert [s["tasks_done"] for s in seen] == [5, 6, 7, 8]
    assert all(s["tasks_total"] == 8 for s in seen) and [s["complete"] for s in seen] == [False] * 3 + [True]
    assert final["complete"] and final["tasks_done"] == 8


def test_summary_written_before_the_first_task(tmp_path: Path, client) -> None:
    out = tmp_path / "out"
    sweep.run_sweep(sweep.from_dict(_doc(1), "t"), out, client=client, figures=False)
    seen = []
    sweep.run_sweep(sweep.from_dict(_doc(3), "t"), out, client=client, figures=False,
                    on_result=lambda row: seen.append(_summary(out)))
    assert seen[0]["tasks_total"] == 6 and seen[0]["tasks_done"] == 2 and seen[0]["complete"] is False


def test_killed_sweep_leaves_a_summary_of_its_own_tasks(tmp_path: Path) -> None:
    """SIGKILL to `riapc sweep` (and its LocalCluster) mid-run, after an earlier smaller run into the same
    folder: the summary on disk is of the new file's tasks and not complete."""
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    small = _toml(tmp_path / "small.toml", 1, t_stop=4.9)
    assert subprocess.run([sys.executable, "-m", "riapc.cli", "sweep", str(small), "--workers", "1", "--out", str(out)],
                          env=env, capture_output=True, timeout=900).returncode == 0  # a hang guard, not a speed check
    assert _summary(out)["complete"] is True and _summary(out)["tasks_total"] == 2
    big = _toml(tmp_path / "big.toml", 40, t_stop=4.9)  # same identity: the first sample is resumed
    proc = subprocess.Popen([sys.executable, "-m", "riapc.cli", "sweep", str(big), "--workers", "1", "--out", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 600  # a hang guard (a loaded 2-core CI machine starts Dask slowly)
        while time.monotonic() < deadline:
            with sqlite3.connect(out / "results.sqlite") as db:
                if db.execute("SELECT COUNT(*) FROM results").fetchone()[0] >= 4:
                    break
            time.sleep(0.2)
        else:
            pytest.fail("the sweep made no progress")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    s = _summary(out)
    assert s["tasks_total"] == 80 and s["complete"] is False and 2 <= s["tasks_done"] < 80


def test_unreachable_scheduler_creates_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cluster, "SCHEDULER_TIMEOUT_S", 1.0)
    f = _toml(tmp_path / "s.toml", 2)
    out = tmp_path / "out"
    code = cli.main(["sweep", str(f), "--scheduler", f"tcp://127.0.0.1:{_free_port()}", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--scheduler" in err, err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("samples", ["1000000000000", "1e12", "100001"])
def test_absurd_samples_one_line(samples: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "s.toml"
    f.write_text(_toml(tmp_path / "base.toml", 2).read_text().replace("samples = 2", f"samples = {samples}"))
    t0 = time.perf_counter()
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "samples" in err and time.perf_counter() - t0 < 5.0, err
    assert not (tmp_path / "out").exists()
