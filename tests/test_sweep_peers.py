"""Issue 23 item 4: a peer with generated code (nmpc_acados) runs in a sweep on Dask workers like any
controller, and a worker reuses what another one generated: the second task, on the other worker
process, finds the solver in the user cache and generates nothing.

``riapc`` with ``linearization = "reference"`` (its table: computed once, kept in the same user cache)
stands in for the mechanism without the ``peers`` extra; the nmpc_acados case is skipped without it.
Its solver (the nominal scenario's PUMA-560, N = 10) is the one of tests/test_nmpc_acados.py's
``puma`` fixture, same model and settings, so that case uses the test session's user cache
(tests/conftest.py): compiled once per session (minutes), not again in an empty cache here.  What
it proves is unchanged: the second worker process finds what is on disk and writes nothing.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from riapc.control import catalogue
from riapc.experiments import sweep
from riapc.experiments.sweep.spec import base_scenario
from riapc.store import cache

pytest.importorskip("distributed")

#: case -> (controller, settings overrides, the cache kind of what it generates, whether it runs in
#: an empty cache of its own (else the session's, which may already hold it)); the modules of its
#: extra, if any, are its catalogue entry's
CASES = {
    "riapc reference table": ("riapc", (("linearization", "reference"),), "linearization", True),
    "nmpc_acados generated solver": ("nmpc_acados", (), "acados", False),
}


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``root``: (inode, size).  A regenerated entry is written anew and renamed into
    place (riapc.store.atomic), so its files get new inodes; a cache hit may renew a file's times but
    keeps its inode."""
    return {str(p.relative_to(root)): (p.stat().st_ino, p.stat().st_size) for p in sorted(root.rglob("*")) if p.is_file()}


def _task(spec: sweep.SweepSpec, sample: int, controller: str, overrides: tuple) -> dict:
    base = base_scenario(spec)
    return {"sample": sample, "controller": controller, "overrides": list(overrides), "engine": "library",
            "scenario_text": spec.scenario_text, "scenario_label": spec.scenario_label, "scenario_hash": "peers",
            "t_start": spec.t_start, "t_stop": spec.t_stop, "params": sweep.sample_parameters(spec, sample, base),
            "fmus": None}


@pytest.mark.dask
@pytest.mark.parametrize("case", list(CASES))
def test_second_worker_reuses_what_the_first_generated(case, tmp_path, monkeypatch):
    controller, overrides, kind, own_cache = CASES[case]
    if controller not in catalogue.names():
        pytest.skip(f"no {controller} in this catalogue")
    entry = catalogue.get(controller)
    for mod in entry.extra_modules:
        pytest.importorskip(mod, reason=f"{controller} needs the {entry.extra} extra: {entry.install}")
    from distributed import Client, LocalCluster

    monkeypatch.delenv(cache.ENV_OFF, raising=False)
    root = tmp_path / "cache" if own_cache else cache.cache_dir()
    monkeypatch.setenv(cache.ENV_DIR, str(root))  # the worker processes inherit it
    f = tmp_path / "peers.toml"
    f.write_text(f'[sweep]\nname = "peers"\nscenario = "nominal"\ncontrollers = ["{controller}"]\nsamples = 2\n'
                 'seed = 3\nt_start = 4.7\nt_stop = 4.75\n'
                 '[distributions]\npayload_mass = {kind = "uniform", low = 0.0, high = 0.5}\n')
    spec = sweep.load_sweep(f)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        client.wait_for_workers(2)
        a, b = sorted(client.scheduler_info()["workers"])
        pids = client.run(os.getpid)
        assert pids[a] != pids[b] != os.getpid()  # two processes: nothing shared but the disk
        first = client.submit(sweep.run_task, _task(spec, 0, controller, overrides), workers=[a], pure=False).result()
        assert first["status"] == "ok", first["error"]
        made = _snapshot(root)
        assert any(k.split(os.sep)[0] == kind for k in made), f"after the first task no {kind} entry: {list(made)}"
        second = client.submit(sweep.run_task, _task(spec, 1, controller, overrides), workers=[b], pure=False).result()
        assert second["status"] == "ok", second["error"]
        assert first["worker"] == a and second["worker"] == b
        assert _snapshot(root) == made  # the same files, none written again: nothing regenerated
