"""Figures (matplotlib, Agg backend, imported lazily so that importing riapc stays light)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:  # pragma: no cover
    from riapc.trajectory import Reference

__all__ = ["plot_reference"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def ee_path(reference: "Reference", model: pin.Model, frame: str = "ee", stride: int = 1) -> np.ndarray:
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


def plot_reference(reference: "Reference", model: pin.Model, path: str | Path, frame: str = "ee") -> Path:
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
    plt = _pyplot()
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
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
