"""The figures of ``riapc run`` (:func:`run_figures`), as :class:`Figure` s that a worker process can draw.

Each :class:`Figure` is one PNG (drawn by :mod:`riapc.report.plots`, Agg, closed after saving) with
the traces' columns it draws and nothing else, so it pickles small: ``riapc run`` draws each
scenario's figures (:func:`scenario_figures`) on its worker processes as soon as that scenario's runs
have ended, and the task-space figure of all runs (:func:`task_space_figure`) after the last run.
:func:`run_figures` draws them all here, one after the other: the same files, byte for byte.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from riapc.report.atomic import write_atomic
from riapc.report.plots import FigureScenario, plot_link_column, plot_rho, plot_task_space
from riapc.sim.simulate import Trace

__all__ = ["Figure", "task_space_figure", "scenario_figures", "run_figures", "LINK_JOINTS", "PAPER_FIGURES"]

#: Joints (1-based) that get a per-link figure (the paper shows links 2 and 3).
LINK_JOINTS = (2, 3)
#: Presentation only: paper-numbered copies of the figures of the scenarios named like the paper's.
#: Keys: ``("task_space", None)``, ``(scenario, joint)`` and ``(scenario, "rho")``.
PAPER_FIGURES: dict[tuple[str, Any], str] = {
    ("task_space", None): "fig2_task_space.png",
    ("nominal", 2): "fig3_nominal_link2.png",
    ("nominal", 3): "fig4_nominal_link3.png",
    ("uncertain", 2): "fig5_uncertain_link2.png",
    ("uncertain", 3): "fig6_uncertain_link3.png",
    ("uncertain", "rho"): "fig7_rho.png",
}
#: Paper scenarios whose presence triggers the Fig. 2 copy.
_PAPER_SCENARIOS = ("nominal", "uncertain")


def _copy(src: Path, dst: Path) -> Path:
    return write_atomic(dst, src.read_bytes())


@dataclasses.dataclass(frozen=True)
class Figure:
    """One figure of :func:`run_figures`, ready to draw: picklable, so that a worker process can draw it
    (``riapc run``: :mod:`riapc.experiments.batch`); its traces hold only the columns it draws."""

    draw_with: Callable[..., Path]
    """The function that draws it (module level, so it pickles by name)."""
    args: tuple[Any, ...]
    """Its arguments (the output path among them)."""
    copy: Path | None = None
    """Where the paper-numbered copy goes (:data:`PAPER_FIGURES`), if any."""

    def draw(self) -> list[Path]:
        """Draw, save and close it; the written files (the figure, then its copy)."""
        p = self.draw_with(*self.args)
        return [p] if self.copy is None else [p, _copy(p, self.copy)]


def _columns(tr: Trace, **keep: np.ndarray) -> Trace:
    """A trace of ``tr``'s time and the given columns only (the others empty): what a figure reads."""
    empty = {f.name: getattr(tr, f.name)[:0] for f in dataclasses.fields(Trace) if f.name != "meta"}
    return Trace(**{**empty, "t": tr.t, **keep})


def _runs_of(name: str, traces: Mapping[tuple[str, str], Trace]) -> dict[str, Trace]:
    return {c: tr for (s, c), tr in traces.items() if s == name and tr.t.size}


def task_space_figure(scenarios: Sequence[FigureScenario], traces: Mapping[tuple[str, str], Trace],
                      out: str | Path) -> Figure | None:
    """The ``task_space.png`` of :func:`run_figures` (every scenario with data), None without data."""
    out = Path(out)
    have = [sc for sc in scenarios if _runs_of(sc.name, traces)]
    if not have:
        return None
    slim = {k: _columns(tr, ee_pos=tr.ee_pos) for k, tr in traces.items() if tr.t.size and k[0] in {sc.name for sc in have}}
    paper = any(sc.name in _PAPER_SCENARIOS for sc in have)
    return Figure(plot_task_space, ({sc.name: (sc.reference, sc.controller_model) for sc in have}, slim, out / "task_space.png"),
                  out / PAPER_FIGURES[("task_space", None)] if paper else None)


def scenario_figures(sc: FigureScenario, traces: Mapping[tuple[str, str], Trace], out: str | Path) -> list[Figure]:
    """The figures of :func:`run_figures` of one scenario (links, rho), none without data.

    Parameters
    ----------
    sc : FigureScenario
    traces : mapping
        ``{(scenario name, controller): Trace}`` (those of other scenarios are left out).
    out : str or Path
    """
    out = Path(out)
    runs = _runs_of(sc.name, traces)
    if not runs:
        return []
    t0, t1 = min(t.t[0] for t in runs.values()), max(t.t[-1] for t in runs.values())
    times = [d.time for d in sc.disturbances if t0 <= d.time <= t1]
    n = sc.reference.n_joints
    tau_m = np.asarray(sc.controller_settings.tau_max, float)
    dq = np.asarray(sc.controller_settings.dq_max, float)

    def copy(key: tuple[str, Any]) -> Path | None:
        return out / PAPER_FIGURES[key] if key in PAPER_FIGURES else None

    figures = []
    for j in LINK_JOINTS:
        if j > n:
            continue
        c = j - 1
        slim = {name: _columns(tr, q=tr.q[:, c:j], q_ref=tr.q_ref[:, c:j], tau=tr.tau[:, c:j], tau_applied=tr.tau_applied[:, c:j],
                               alpha=tr.alpha) for name, tr in runs.items()}
        figures.append(Figure(plot_link_column, (slim, 0, j, float(tau_m[c]), float(dq[c]), out / f"{sc.name}_link{j}.png",
                                           f"{sc.name}: link {j} (input torque, tracking error, alpha)", times),
                              copy((sc.name, j))))
    adaptive = {c: _columns(tr, rho=tr.rho) for c, tr in runs.items() if np.ptp(tr.rho) > 0.0}
    if adaptive:
        figures.append(Figure(plot_rho, (adaptive, out / f"{sc.name}_rho.png", f"{sc.name}: uncertainty bound rho", times),
                              copy((sc.name, "rho"))))
    return figures


def run_figures(scenarios: Sequence[FigureScenario], traces: Mapping[tuple[str, str], Trace], out: str | Path) -> list[Path]:
    """Every figure of a ``riapc run`` into ``out``, one after the other; figures without data are skipped.

    Generic names: ``task_space.png``, ``<scenario>_link<j>.png`` (j in :data:`LINK_JOINTS`),
    ``<scenario>_rho.png`` (controllers whose rho changes); plus the paper-numbered copies of
    :data:`PAPER_FIGURES` for the scenarios named like the paper's.  The figures are
    :func:`task_space_figure` and each scenario's :func:`scenario_figures` (``riapc run`` draws
    them on its workers as the runs end).

    Parameters
    ----------
    scenarios : sequence of FigureScenario
    traces : mapping
        ``{(scenario name, controller): Trace}``.
    out : str or Path

    Returns
    -------
    list of Path
        The written files.
    """
    first = task_space_figure(scenarios, traces, out)
    figures = ([] if first is None else [first]) + [f for sc in scenarios for f in scenario_figures(sc, traces, out)]
    return [p for f in figures for p in f.draw()]
