"""Figures (matplotlib, Agg backend).

matplotlib is imported on first use, in :func:`pyplot` only (it costs ~0.4 s, and most commands
draw nothing); every figure of riapc is saved through :func:`save_png` (atomic).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

import numpy as np
import pinocchio as pin

from riapc.control import catalogue
from riapc.control.settings import ControllerSettings
from riapc.model.plant import Disturbance
from riapc.model.trajectory import Reference
from riapc.report.atomic import atomic_file
from riapc.sim.simulate import Trace

__all__ = [
    "plot_reference", "ee_path", "plot_task_space", "plot_link", "plot_link_column", "plot_rho", "pyplot", "save_png", "FigureScenario",
    "envelope",
]

#: Buckets per pixel of the figure's width that :func:`envelope` keeps the extremes of.
ENVELOPE_PER_PIXEL = 2


class FigureScenario(Protocol):
    """What :func:`riapc.report.figures.run_figures` reads of a scenario (:class:`riapc.experiments.scenario.Scenario` has it)."""

    name: str
    reference: Reference
    controller_model: pin.Model
    controller_settings: ControllerSettings

    @property
    def disturbances(self) -> Sequence[Disturbance]: ...



def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (imported here, on first use: see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def ee_path(reference: Reference, model: pin.Model, frame: str = "ee", stride: int = 1) -> np.ndarray:
    """World positions of ``frame`` along the reference.

    Returns
    -------
    p : (ceil(N / stride), 3) ndarray [m]
    """
    data = model.createData()
    fid = model.getFrameId(frame)
    out = []
    for q in reference.q[::stride]:
        pin.framesForwardKinematics(model, data, q)
        out.append(data.oMf[fid].translation.copy())
    return np.array(out)


def plot_reference(reference: Reference, model: pin.Model, path: str | Path, frame: str = "ee") -> Path:
    """Write a PNG: the 3-D task-space path (waypoints marked) and the joint trajectories (Fig. 2).

    Parameters
    ----------
    reference : Reference
    model : pinocchio.Model
        The model the reference was built for (FK of ``frame``).
    path : str or Path
        Output PNG file (parent folders are created).
    frame : str
        Tool frame name.

    Returns
    -------
    Path
        The written file.
    """
    plt = pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stride = max(1, reference.n_samples // 2000)
    p = ee_path(reference, model, frame, stride)
    t = reference.t
    fig = plt.figure(figsize=(13, 8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], "b-", lw=1.5, label="ee path")
    w = reference.waypoints
    if w.size:
        ax.scatter(w[:, 0], w[:, 1], w[:, 2], c="r", s=40, label="waypoints")
        for i, pt in enumerate(w):
            ax.text(pt[0], pt[1], pt[2], f" P{i + 1}")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("Reference in task space")
    ax.legend(loc="upper left")
    n = reference.n_joints
    for j, (arr, label) in enumerate(
        ((np.rad2deg(reference.q), "q [deg]"), (reference.qd, "qd [rad/s]"), (reference.tau, "tau_N [N m]"))
    ):
        a2 = fig.add_subplot(3, 2, 2 * (j + 1))
        for i in range(n):
            a2.plot(t, arr[:, i], lw=1.0, label=f"j{i + 1}")
        a2.set_ylabel(label)
        a2.grid(True, alpha=0.3)
        if j == 0:
            a2.legend(ncol=min(n, 6), fontsize=7, loc="best")
        if j == 2:
            a2.set_xlabel("t [s]")
    fig.tight_layout()
    return save_png(fig, path)


def envelope(x: np.ndarray, y: np.ndarray, buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """The samples of the line ``(x, y)`` that can show at a resolution of ``buckets`` columns (M4).

    The samples are cut into ``buckets`` runs of equal length (equal sample counts, so equal spans
    of ``x`` only when ``x`` is uniformly spaced, as riapc's traces are: ``t0 + h * arange(N)``); of
    each run, its first and last sample and those of its minimum and maximum are kept, in their
    order.  A line drawn through them passes through the same extremes in every run as the whole
    line, so at ``buckets`` at least the pixel columns of the axes it looks the same (Jugel et al.,
    "M4: a visualization-oriented time series data aggregation", VLDB 2014), while the drawing, and
    matplotlib's ``loc="best"`` legend placement that tests every vertex, get a few thousand
    vertices instead of tens of thousands.  A line with a non-finite value (matplotlib breaks it
    there), short enough, or whose ``x`` is not uniformly spaced (a sample farther than half a
    run's span from where uniform spacing puts it: the runs would not be the columns) is returned
    as it is.

    Parameters
    ----------
    x, y : (N,) ndarray
        The line (``x`` uniformly spaced and increasing, e.g. time [s]; else it is returned whole).
    buckets : int
        Columns of the resolution (e.g. twice the figure's width in pixels).

    Returns
    -------
    x, y : (M,) ndarray
        ``M <= 4 buckets`` samples of the line (the line itself when ``N <= 4 buckets``).
    """
    n = int(y.shape[0])
    m = -(-n // max(1, int(buckets)))  # samples per run
    if m <= 4 or not np.isfinite(y).all():
        return x, y
    span = float(x[-1] - x[0])
    if not span > 0.0 or np.abs(x - np.linspace(x[0], x[-1], n)).max() > 0.5 * span * m / n:  # half a run
        return x, y
    runs = -(-n // m)
    pad = np.empty(runs * m)
    pad[:n] = y
    pad[n:] = y[-1]  # the last run repeats its last sample: its extremes are unchanged
    blocks = pad.reshape(runs, m)
    base = np.arange(runs) * m
    keep = np.concatenate((base, base + blocks.argmin(axis=1), base + blocks.argmax(axis=1),
                           np.minimum(base + m - 1, n - 1), [n - 1]))
    keep = np.unique(np.minimum(keep, n - 1))
    return x[keep], y[keep]


def _line(fig: Any, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`envelope` at :data:`ENVELOPE_PER_PIXEL` buckets per pixel of ``fig``'s width."""
    return envelope(x, y, int(ENVELOPE_PER_PIXEL * fig.get_figwidth() * fig.dpi))


def save_png(fig: Any, path: str | Path, dpi: int = 100) -> Path:
    """Save ``fig`` as PNG through a temporary file + ``os.replace`` (never a half-written file), then close it."""
    plt = pyplot()
    path = Path(path)
    try:
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return path


def _style(name: str) -> dict[str, Any]:
    """Line style of a controller's curves: its catalogue entry's (others get matplotlib's cycle)."""
    entry = catalogue.CATALOGUE.get(name)
    if entry is None or entry.color is None:
        return {}
    return {"color": entry.color, "ls": entry.linestyle}


def plot_task_space(
    references: Mapping[str, tuple[Reference, pin.Model]],
    traces: Mapping[tuple[str, str], Trace],
    path: str | Path,
    frame: str = "ee",
) -> Path:
    """3-D task-space reference and the actual end-effector paths of every run (Fig. 2).

    Parameters
    ----------
    references : mapping
        ``{scenario: (reference, controller_model)}``; one 3-D panel per scenario, the reference
        path drawn from the controller model's forward kinematics over the run's span.
    traces : mapping
        ``{(scenario, controller): Trace}`` (``ee_pos`` (N, 3) [m] of the true robot).
    path : str or Path
        Output PNG.
    frame : str
        Tool frame of the reference path.

    Returns
    -------
    Path
    """
    plt = pyplot()
    names = list(references)
    fig = plt.figure(figsize=(6.5 * len(names), 6.5))
    for i, sname in enumerate(names):
        ref, model = references[sname]
        runs = {c: tr for (s, c), tr in traces.items() if s == sname and tr.t.size}
        ax = fig.add_subplot(1, len(names), i + 1, projection="3d")
        if runs:
            t0 = min(float(tr.t[0]) for tr in runs.values())
            t1 = max(float(tr.t[-1]) for tr in runs.values())
        else:
            t0, t1 = float(ref.t[0]), float(ref.t[-1])
        k0, k1 = ref.index(t0), ref.index(t1) + 1
        stride = max(1, (k1 - k0) // 2000)
        sub = ref.q[k0:k1:stride]
        data = model.createData()
        fid = model.getFrameId(frame)
        pts = []
        for q in sub:
            pin.framesForwardKinematics(model, data, q)
            pts.append(data.oMf[fid].translation.copy())
        p = np.array(pts).reshape(-1, 3)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "k-", lw=2.5, alpha=0.35, label="reference")
        w = ref.waypoints
        if w.size:
            ax.scatter(w[:, 0], w[:, 1], w[:, 2], c="k", s=25, marker="o", label="waypoints")
        for cname, tr in runs.items():
            st = max(1, tr.t.size // 3000)
            e = tr.ee_pos[::st]
            ax.plot(e[:, 0], e[:, 1], e[:, 2], lw=1.0, label=cname, **_style(cname))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"{sname}: end-effector path, {t0:.2f} - {t1:.2f} s")
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)


def plot_link(
    traces: Mapping[str, Trace],
    joint: int,
    tau_max: Sequence[float],
    dq_max: Sequence[float] | None,
    path: str | Path,
    title: str = "",
    disturbance_times: Sequence[float] = (),
) -> Path:
    """Input torque, tracking error and alpha of one joint, the controllers overlaid (Figs. 3-6).

    Parameters
    ----------
    traces : mapping
        ``{controller: Trace}`` of one scenario.
    joint : int
        1-based joint number.
    tau_max : (n,) sequence [N m]
        Actuator bounds tau_M (dashed lines at +-tau_M[joint]).
    dq_max : (n,) sequence [rad], optional
        Position-deviation bound (dotted lines in the error panel).
    path : str or Path
        Output PNG.
    title : str
        Figure title.
    disturbance_times : sequence of float
        Marked with vertical lines [s].

    Returns
    -------
    Path

    Notes
    -----
    The torque panel shows the torque the actuator applied (``tau_applied``, solid) and the
    command (``tau``, thin, where it differs: saturation); its axis is limited to 1.6 tau_M so that
    a large clipped command does not hide the bound.
    """
    j = int(joint) - 1
    return plot_link_column(traces, j, int(joint), float(tau_max[j]), None if dq_max is None else float(dq_max[j]), path,
                      title, disturbance_times)


def plot_link_column(traces: Mapping[str, Trace], j: int, joint: int, tm: float, d: float | None, path: str | Path,
                     title: str, disturbance_times: Sequence[float]) -> Path:
    """:func:`plot_link` drawn from column ``j`` (0-based) of the traces, labelled joint ``joint``, with the
    bounds ``tm`` [N m] and ``d`` [rad] (None: no bound lines): :mod:`riapc.report.figures` hands it one column per trace."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True)
    a_tau, a_err, a_alpha = axes
    big = 0.0
    for cname, tr in traces.items():
        if not tr.t.size:
            continue
        st = _style(cname)
        a_tau.plot(*_line(fig, tr.t, tr.tau_applied[:, j]), lw=1.2, label=f"{cname} (applied)", **st)
        if np.any(np.abs(tr.tau[:, j] - tr.tau_applied[:, j]) > 1e-9):
            a_tau.plot(*_line(fig, tr.t, tr.tau[:, j]), lw=0.6, alpha=0.5, color=st.get("color"), ls=":", label=f"{cname} (command)")
        big = max(big, float(np.nanmax(np.abs(tr.tau[:, j]))))
        a_err.plot(*_line(fig, tr.t, tr.error[:, j]), lw=1.2, label=cname, **st)
        a_alpha.plot(*_line(fig, tr.t, tr.alpha), lw=1.2, label=cname, **st)
    for a in (a_tau, a_err, a_alpha):
        for td in disturbance_times:
            a.axvline(td, color="k", lw=0.6, alpha=0.3)
        a.grid(True, alpha=0.3)
    a_tau.axhline(tm, color="k", ls="--", lw=1.0, label="+-tau_M")
    a_tau.axhline(-tm, color="k", ls="--", lw=1.0)
    lim = min(max(big, tm) * 1.1, 1.6 * tm)
    a_tau.set_ylim(-lim, lim)
    a_tau.set_ylabel(f"torque joint {joint} [N m]")
    a_tau.legend(fontsize=7, ncol=3, loc="best")
    if d is not None:
        a_err.axhline(d, color="k", ls=":", lw=1.0, label="+-dq_max")
        a_err.axhline(-d, color="k", ls=":", lw=1.0)
    a_err.set_ylabel(f"error q_ref - q, joint {joint} [rad]")
    a_err.legend(fontsize=7, ncol=4, loc="best")
    a_alpha.set_ylabel("alpha [-]")
    a_alpha.set_ylim(-0.05, 1.05)
    a_alpha.set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path)


def plot_rho(traces: Mapping[str, Trace], path: str | Path, title: str = "",
             disturbance_times: Sequence[float] = ()) -> Path:
    """The uncertainty bound rho of the controllers that adapt it (Fig. 7).

    Parameters
    ----------
    traces : mapping
        ``{controller: Trace}`` (only those with a non-constant rho are meaningful).
    path : str or Path
    title : str
    disturbance_times : sequence of float
        Marked with vertical lines [s].

    Returns
    -------
    Path
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(11, 4.5))
    for cname, tr in traces.items():
        ax.plot(*_line(fig, tr.t, tr.rho), lw=1.3, label=cname, **_style(cname))
    for td in disturbance_times:
        ax.axvline(td, color="k", lw=0.6, alpha=0.3)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("rho [N m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return save_png(fig, path)
