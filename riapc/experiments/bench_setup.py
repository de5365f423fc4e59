"""What `riapc bench` measures: the arms, their recorded states and the configurations.

Kept apart from the timing loop (:mod:`riapc.experiments.bench`) so that a test can list every
configuration a run must report.  Every axis comes from a table riapc already has:

* controllers, their cores and the settings they read: :mod:`riapc.control.catalogue`;
* the linearisation of riapc (``linearization``, issue 22) and the QP solver of qp_mpc
  (``qp_solver``): the choices of their settings in the schema (:mod:`riapc.control.schema`), so a
  new choice is benchmarked the moment it exists; a (core, choice) pair the settings refuse (e.g.
  a choice the native core does not implement) is listed under ``skipped`` with the refusal;
* the optimisation peers from an optional extra (:data:`PEERS`: nmpc_acados, issue 23) on part of
  the axes only; without their extra every one of their configurations is listed under ``skipped``
  with the ``pip install`` that brings it, and the bench runs the rest;
* the arms: the PUMA-560 (6 joints, the paper's settings and the pick-and-place reference), the
  Panda with its fingers locked (7 joints) and the Panda (9 joints: 7 arm joints and 2 fingers),
  both with :meth:`ControllerSettings.generic` and their URDF effort limits.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from typing import Any

import numpy as np
import pinocchio as pin

from riapc.control import catalogue, schedule, schema
from riapc.control.factory import make_controller
from riapc.control.settings import ControllerSettings
from riapc.errors import SettingsError
from riapc.model import plant as pl
from riapc.model import robots, trajectory
from riapc.sim.simulate import simulate

__all__ = ["ARMS", "HORIZONS", "QUICK_HORIZONS", "BASE_HORIZON", "PEERS", "Peer", "Arm", "Config", "arm_states",
           "configurations", "choices", "crop", "missing_extra"]

#: Control horizons n_c of the cost-against-horizon axis (PUMA-560) [samples].
HORIZONS = (1, 2, 5, 10, 20, 40)
#: The same axis in ``--quick`` mode.
QUICK_HORIZONS = (1, 10, 40)
#: The horizon of the peers and of the cost-against-joints axis (the paper's n_c = 10).
BASE_HORIZON = 10
#: Arms of the cost-against-joints axis: name -> number of joints.
ARMS = {"puma560": 6, "panda7": 7, "panda": 9}


@dataclasses.dataclass(frozen=True)
class Peer:
    """A controller the bench measures on part of its axes (its optional extra, if any, is its
    catalogue entry's: :func:`missing_extra`).

    Attributes
    ----------
    horizons : tuple of int
        The n_c it is measured at (those of the run's horizons) [samples].
    arms : tuple of str
        Keys of :data:`ARMS` it is measured on.
    """

    horizons: tuple[int, ...]
    arms: tuple[str, ...]


#: Controllers measured on part of the axes.  nmpc_acados (issue 23): generated C code per horizon,
#: compiled on first use (minutes for a sweep over every n_c and arm), so the n_c of the issue on
#: the paper's arm only.  A name the catalogue does not have is ignored.
PEERS: dict[str, Peer] = {
    "nmpc_acados": Peer((5, 10, 20), ("puma560",)),
}


def missing_extra(name: str) -> str | None:
    """Why controller ``name`` cannot run here (``'pip install "riapc[peers]" (no module casadi)'``),
    or None when it can (no extra in its catalogue entry, or every module of its extra imports)."""
    entry = catalogue.get(name)
    if entry.extra is None:
        return None
    for mod in entry.extra_modules:
        try:
            found = importlib.util.find_spec(mod) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            return f"{entry.install} (no module {mod})"
    return None


@dataclasses.dataclass(frozen=True)
class Arm:
    """One arm of the bench with the closed-loop states every configuration is stepped on.

    Attributes
    ----------
    name : str
        Key of :data:`ARMS`.
    model : pinocchio.Model
    reference : riapc.model.reference.Reference
    settings : ControllerSettings
        The base settings (PUMA-560: the paper's; Panda: ``generic``).
    t, q, qd : ndarray
        (N,), (N, n), (N, n): the recorded measurements [s, rad, rad/s].
    jump_index : int
        First step at or after the position jump.
    jump_time : float
        [s].
    jump_size : float
        Largest joint jump [rad].
    """

    name: str
    model: pin.Model
    reference: Any
    settings: ControllerSettings
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    jump_index: int
    jump_time: float
    jump_size: float

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.model.nv


@dataclasses.dataclass(frozen=True)
class Config:
    """One measured configuration: a controller with its settings on one arm.

    ``label`` names its line in the figure (controller, core and the variant: the linearisation of
    riapc, the QP solver of qp_mpc, a non-default interpolation).
    """

    arm: str
    controller: str
    core: str
    horizon: int
    changes: tuple[tuple[str, Any], ...]

    @property
    def label(self) -> str:
        """``"riapc native state"``, ``"qp_mpc daqp"``, ``"lq numpy"``..."""
        d = dict(self.changes)
        parts = [self.controller]
        if self.controller not in catalogue.CATALOGUE or len(catalogue.get(self.controller).cores) > 1:
            parts.append(self.core)
        parts += [str(d[k]) for k in ("linearization", "qp_solver") if k in d]
        if d.get("interpolation", "lm") != "lm":
            parts.append(str(d["interpolation"]))
        return " ".join(parts)

    @property
    def key(self) -> str:
        """``"<arm> n_c=<horizon> <label>"`` (unique in a run)."""
        return f"{self.arm} n_c={self.horizon} {self.label}"


def choices(name: str) -> tuple[str, ...]:
    """The choices of setting ``name`` in the schema (empty when the setting does not exist)."""
    try:
        c = schema.of(name).choices
    except SettingsError:
        return ()
    return tuple(c or ())


def _panda(locked_fingers: bool) -> pin.Model:
    model = robots.load("panda")
    if not locked_fingers:
        return model
    q0 = 0.5 * (model.lowerPositionLimit + model.upperPositionLimit)
    fingers = [model.getJointId(n) for n in model.names if "finger" in n]
    reduced = pin.buildReducedModel(model, fingers, q0)
    reduced.name = "panda7"
    # Pinocchio 3.x gives the frame of a locked joint itself as its parent frame: restore the URDF's
    # parent (the native core reads frames in tree order and refuses a forward reference).
    for i, f in enumerate(reduced.frames):
        if f.parentFrame >= i:
            parent = model.frames[model.frames[model.getFrameId(f.name)].parentFrame].name
            f.parentFrame = reduced.getFrameId(parent)
    return reduced


def crop(ref: Any, t0: float, t1: float) -> Any:
    """The samples of ``ref`` from the last table chunk boundary at or before ``t0`` to ``t1`` [s] as a
    Reference of their own (the same values).

    Starting at a multiple of :data:`riapc.control.schedule.CHUNK` keeps the chunks of a
    ``linearization = "reference"`` table where the full reference's are: its rows equal the full
    table's to the bit (same chunks, same arithmetic); any other start would move every boundary.
    """
    k0, k1 = (ref.index(t0) // schedule.CHUNK) * schedule.CHUNK, ref.index(t1) + 1
    return type(ref)(ref.h, ref.t[k0:k1], ref.q[k0:k1], ref.qd[k0:k1], ref.qdd[k0:k1], ref.tau[k0:k1], ref.waypoints)


def _puma(quick: bool) -> Arm:
    """The paper's arm and reference; states of a RIAPC closed loop through a 0.2 rad jump (4.8 s).

    The controllers get the pick-and-place reference cropped (:func:`crop`) to the recorded span plus
    0.1 s each side (the look-ahead of n_c = 40 is 0.04 s), its start moved back to a table chunk
    boundary (4.352 s): the same samples, and a ``linearization = "reference"`` table whose rows are
    the full table's (the same steps), of 1,949 rows instead of 23,501 (68 MB) per controller.
    """
    model = robots.puma560()
    t0, t1 = (4.75, 4.85) if quick else (4.7, 6.2)
    ref = crop(trajectory.default_reference(), t0 - 0.1, t1 + 0.1)
    return _record("puma560", model, ref, ControllerSettings(), robots.PUMA560_TAU_MAX, t0, t1, 4.8,
                   np.array([0, 0.2, 0.2, 0, 0, 0.0]))


def _generic(name: str, model: pin.Model, quick: bool) -> Arm:
    """A Panda: mid-range pose, arm joints on a 0.3 rad sine of period 2 s, a 0.02 rad jump of joints 2-3.

    The jump is ten times smaller than the PUMA-560's: from 0.05 rad on, the warm Newton step of the
    gain update meets an unstable closed loop on the Panda (generic settings).  Before issue 22's fix
    every later update then stayed flagged with the held gains (0 Newton steps), a cheaper step than
    the controller's normal one; now that update restarts from the exact DARE and the later ones are
    warm again (:mod:`riapc.control.gains`), but the jump stays at 0.02 rad, the size of the recorded
    bench runs.
    """
    n, h = model.nv, 0.001
    span = 0.15 if quick else 1.55
    t = np.arange(int(round((span + 0.1) / h))) * h
    mid = 0.5 * (model.lowerPositionLimit + model.upperPositionLimit)
    arm = np.array(["finger" not in model.names[j + 1] for j in range(n)], float)
    w = 2 * np.pi / 2.0
    q = mid + 0.3 * arm * np.sin(w * t)[:, None]
    qd = 0.3 * arm * w * np.cos(w * t)[:, None]
    qdd = -0.3 * arm * w**2 * np.sin(w * t)[:, None]
    ref = trajectory.Reference.from_joint_samples(model, h, q, qd, qdd)
    tau_max = np.asarray(model.effortLimit, float)
    jump = np.zeros(n)
    jump[1:3] = 0.02
    t1 = 0.1 if quick else 1.5
    return _record(name, model, ref, ControllerSettings.generic(n, tau_max=tau_max), tau_max, 0.0, t1, 0.05, jump)


def _record(name: str, model: pin.Model, ref: Any, settings: ControllerSettings, tau_max: np.ndarray, t0: float,
            t1: float, t_jump: float, jump: np.ndarray) -> Arm:
    k = ref.index(t0)
    dist = pl.Disturbance(t_jump, "position_jump", jump)
    p = pl.Plant(model, pl.PlantSettings(tau_max=tuple(tau_max), disturbances=(dist,)), ref.q[k], ref.qd[k])
    p.t = t0
    tr = simulate(make_controller("riapc", model, ref, settings), p, ref, t0, t1)
    j = int(np.searchsorted(tr.t, t_jump - 1e-9))
    return Arm(name, model, ref, settings, np.asarray(tr.t, float), np.ascontiguousarray(tr.q),
               np.ascontiguousarray(tr.qd), j, t_jump, float(np.abs(jump).max()))


def arm_states(names: tuple[str, ...] = tuple(ARMS), quick: bool = False) -> dict[str, Arm]:
    """The bench's arms with their recorded states (see :class:`Arm`)."""
    out = {}
    for name in names:
        if name == "puma560":
            out[name] = _puma(quick)
        elif name in ("panda", "panda7"):
            out[name] = _generic(name, _panda(name == "panda7"), quick)
        else:
            raise SettingsError(f"arm: unknown bench arm {name!r}; expected one of {list(ARMS)}")
    return out


def _variants(name: str) -> list[dict[str, Any]]:
    """Settings changes of every measured variant of controller ``name`` (core x linearisation x solver)."""
    entry = catalogue.get(name)
    lins = choices("linearization") if name == "riapc" else ()
    solvers = choices("qp_solver") if "qp_solver" in entry.settings else ()
    out = []
    for core in entry.cores:
        for lin in lins or (None,):
            for solver in solvers or (None,):
                ch: dict[str, Any] = {"core": core}
                if lin is not None:
                    ch["linearization"] = lin
                if solver is not None:
                    ch["qp_solver"] = solver
                out.append(ch)
    return out


def configurations(arms: dict[str, Arm], horizons: tuple[int, ...], controllers: tuple[str, ...] | None = None
                   ) -> tuple[list[tuple[Config, ControllerSettings]], list[dict[str, str]]]:
    """Every configuration of a run, and the (variant, reason) pairs the settings refused.

    On every arm: every variant of every controller at n_c = :data:`BASE_HORIZON` (the peers and
    the cost against joints).  On the PUMA-560: also every variant of each controller that reads
    ``horizon`` at every other n_c of ``horizons`` (the cost against n_c), and riapc with the LMT
    interpolation (numpy) at the base horizon.  A controller of :data:`PEERS` only on its arms and
    at its horizons (those of ``horizons`` and the base horizon); without its extra, each of those
    configurations is skipped with the ``pip install`` to run (:func:`missing_extra`).
    """
    controllers = catalogue.names() if controllers is None else tuple(controllers)
    out: list[tuple[Config, ControllerSettings]] = []
    skipped: list[dict[str, str]] = []

    missing = {name: missing_extra(name) for name in controllers}

    def add(arm: Arm, name: str, nc: int, ch: dict[str, Any]) -> None:
        cfg = Config(arm.name, name, ch["core"], nc, tuple(sorted(ch.items())))
        peer = PEERS.get(name)
        if peer is not None and (arm.name not in peer.arms or nc not in peer.horizons):
            return
        if missing[name] is not None:
            skipped.append({"config": cfg.key, "reason": missing[name]})
            return
        try:
            settings = arm.settings.replace(horizon=nc, **ch)
        except SettingsError as exc:
            skipped.append({"config": cfg.key, "reason": str(exc)})
            return
        out.append((cfg, settings))

    for arm in arms.values():
        for nc in ([BASE_HORIZON] if arm.name != "puma560" else sorted(set(horizons) | {BASE_HORIZON})):
            for name in controllers:
                if nc != BASE_HORIZON and "horizon" not in catalogue.get(name).settings:
                    continue
                if nc not in horizons and nc != BASE_HORIZON:
                    continue
                for ch in _variants(name):
                    add(arm, name, nc, ch)
        if arm.name == "puma560" and "riapc" in controllers and "lmt" in choices("interpolation"):
            add(arm, "riapc", BASE_HORIZON, {"core": "numpy", "interpolation": "lmt"})
    return out, skipped
