"""Issue 22 item 1: ``riapc run`` draws its figures on the workers as :class:`riapc.report.figures.Figure` s,
each holding only the trace columns it draws; they must write the files that the plotting functions
write from the whole traces, byte for byte, also after a trip through pickle (to a worker)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from riapc.experiments import engines, run
from riapc.report import figures, plots

SPAN = (4.75, 4.95)  # around the first disturbance (4.8 s): alpha and rho move


@pytest.fixture(scope="module")
def runs() -> tuple[list, dict]:
    scs = run.load_scenarios(["nominal", "uncertain"], *SPAN)
    eng = engines.LibraryEngine()
    traces = {(sc.name, c): engines.run_one(eng, sc, c).trace for sc in scs for c in sc.controllers}
    return scs, traces


def test_figures_equal_the_plots_of_the_whole_traces(runs: tuple[list, dict], tmp_path: Path) -> None:
    scs, traces = runs
    written = figures.run_figures(scs, traces, tmp_path / "jobs")
    names = [p.name for p in written]
    assert names[:2] == ["task_space.png", "fig2_task_space.png"] and len(names) == 13, names
    whole = tmp_path / "whole"
    expected = [plots.plot_task_space({sc.name: (sc.reference, sc.controller_model) for sc in scs}, traces,
                                      whole / "task_space.png")]
    for sc in scs:
        mine = {c: tr for (s, c), tr in traces.items() if s == sc.name}
        times = [d.time for d in sc.disturbances if SPAN[0] <= d.time <= SPAN[1]]
        assert times == [4.8]
        s = sc.controller_settings
        for j in figures.LINK_JOINTS:
            expected.append(plots.plot_link(mine, j, s.tau_max, s.dq_max, whole / f"{sc.name}_link{j}.png",
                                            title=f"{sc.name}: link {j} (input torque, tracking error, alpha)",
                                            disturbance_times=times))
        adaptive = {c: tr for c, tr in mine.items() if np.ptp(tr.rho) > 0.0}
        assert adaptive  # riapc adapts rho at the disturbance
        expected.append(plots.plot_rho(adaptive, whole / f"{sc.name}_rho.png",
                                       title=f"{sc.name}: uncertainty bound rho", disturbance_times=times))
    assert sorted(p.name for p in expected) == sorted(n for n in names if not n.startswith("fig"))
    for p in expected:
        assert (tmp_path / "jobs" / p.name).read_bytes() == p.read_bytes(), p.name


def test_a_figure_pickles_small_and_draws_the_same(runs: tuple[list, dict], tmp_path: Path) -> None:
    scs, traces = runs
    sc = scs[1]
    here = figures.scenario_figures(sc, traces, tmp_path / "here")
    there = [pickle.loads(pickle.dumps(f)) for f in figures.scenario_figures(sc, traces, tmp_path / "there")]
    assert [f.draw_with for f in there] == [plots.plot_link_column, plots.plot_link_column, plots.plot_rho]
    whole = len(pickle.dumps({k: tr for k, tr in traces.items() if k[0] == sc.name}))
    for a, b in zip(here, there):
        assert len(pickle.dumps(b)) < whole / 3  # one joint's columns of 6 (or rho alone), not the traces
        pa, pb = a.draw(), b.draw()
        assert [p.name for p in pa] == [p.name for p in pb] and all(x.read_bytes() == y.read_bytes() for x, y in zip(pa, pb))
    assert figures.scenario_figures(sc, {}, tmp_path) == [] and figures.task_space_figure(scs, {}, tmp_path) is None
