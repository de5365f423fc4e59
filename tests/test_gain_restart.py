"""A warm Newton step that meets an unstable closed loop restarts from the exact DARE (issue 22).

The case of issue 22's bench: the Panda (7 joints, fingers locked; generic settings) on a sine
reference with a 0.05 rad position jump of joints 2-3.  The held ML gain does not stabilise the
linearisation after the jump (spectral radius of A - B K0 about 1.0005), so the warm Newton step
fails.  Before the restart the held gains were kept, were the next update's start again, and every
later update of the run failed the same way (flagged, 0 Newton steps) on both cores.
"""

from __future__ import annotations

import numpy as np
import pytest

from riapc.control.factory import make_controller
from riapc.control.settings import ControllerSettings
from riapc.experiments.bench_setup import _panda
from riapc.model import plant as pl
from riapc.model import trajectory

H = 0.001  # [s]
T_JUMP = 0.05  # [s]
JUMP = 0.05  # [rad], joints 2-3: the smallest jump of the report that failed
SPAN = 0.12  # [s]


@pytest.fixture(scope="module")
def panda_case():
    model = _panda(locked_fingers=True)
    n = model.nv
    t = np.arange(int(round((SPAN + 0.05) / H))) * H
    mid = 0.5 * (model.lowerPositionLimit + model.upperPositionLimit)
    w = 2 * np.pi / 2.0  # the bench's 0.3 rad sine of period 2 s on every arm joint
    one = np.ones(n)
    s, c = np.sin(w * t)[:, None], np.cos(w * t)[:, None]
    ref = trajectory.Reference.from_joint_samples(model, H, mid + 0.3 * one * s, 0.3 * w * one * c,
                                                  -0.3 * w**2 * one * s)
    return model, ref, np.asarray(model.effortLimit, float)


def _run(model, ref, tau_max, core):
    n = model.nv
    jump = np.zeros(n)
    jump[1:3] = JUMP
    dist = pl.Disturbance(T_JUMP, "position_jump", jump)
    p = pl.Plant(model, pl.PlantSettings(tau_max=tuple(tau_max), disturbances=(dist,)), ref.q[0], ref.qd[0])
    c = make_controller("riapc", model, ref, ControllerSettings.generic(n, tau_max=tau_max).replace(core=core))
    infos = []
    for _ in range(int(round(SPAN / H))):
        q, qd = p.measure()
        tau, info = c.step(p.t, q, qd)
        infos.append((p.t, info))
        p.step(tau, H)
    return c, infos


@pytest.mark.parametrize("core", ["numpy", "native"])
def test_panda_jump_gain_updates_recover(panda_case, core):
    model, ref, tau_max = panda_case
    c, infos = _run(model, ref, tau_max, core)
    tol = c.settings.gain_tolerance
    before = [i for t, i in infos if t < T_JUMP - 0.5 * H]
    after = [i for t, i in infos if t > T_JUMP - 0.5 * H]
    assert not any(i.gain_flagged for i in before)
    # the first step after the jump: the warm step failed and the exact restart took over
    restarts = [j for j, i in enumerate(after) if i.exact_gains]
    assert restarts in ([0], [1])  # once, at the first measurement after the jump
    assert c.get_state().exact_solves == 2 and not after[restarts[0]].gain_flagged
    # every update after it: warm Newton steps again, within the tolerance, never flagged
    later = after[restarts[0] + 1:]
    assert len(later) > 50
    assert all(i.gain_iterations >= 1 and not i.gain_flagged and i.gain_residual <= tol for i in later)
    assert c.get_state().flagged_updates == 0
