"""A parameter sweep over the native pair: the control horizon n_c of the LP (11) at 1, 5 and 20 samples.

    python examples/sweep_horizon.py   # -> sweep_horizon.csv: one row per horizon

Each run: the whole pick-and-place with RIAPC, a torque pulse of 60 and 30 N m on joints 2 and 3 for
50 ms at 4.8 s, and a tight position bound x~max = 0.05 rad on joints 1-3: the arm is pushed towards the
bound, which the LP (11) sees coming only within its horizon, so alpha_sum (the sum of alpha over the
steps) differs per horizon (without the tight bound the LP binds at its first step and the horizon does
not matter). Measured (`python examples/sweep_horizon.py`, 0-23.5 s): sum of alpha 18682, 123, 112 for
n_c = 1, 5, 20 (n_c = 1: the LP infeasible in 18668 steps). The pair is reset (fmi2Reset) between runs. RIAPC_DIST: the dist folder (default dist);
RIAPC_EXAMPLE_STOP: the stop time [s].
"""

import csv
import os

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

DIST, H, N = os.path.join(os.environ.get("RIAPC_DIST", "dist"), "native"), 1e-3, 6
fmu, var = {}, {}
for model in ("RIAPCController", "PUMA560Plant"):
    md = read_model_description(os.path.join(DIST, model + ".fmu"))
    fmu[model] = FMU2Slave(guid=md.guid, unzipDirectory=extract(os.path.join(DIST, model + ".fmu")),
                           modelIdentifier=model, instanceName=model)
    fmu[model].instantiate()
    var[model] = {v.name: v for v in md.modelVariables}
(ctrl, plant), (cv, pv) = fmu.values(), var.values()
stop = float(os.environ.get("RIAPC_EXAMPLE_STOP", md.defaultExperiment.stopTime))
refs = lambda v, *bases: [v[f"{b}[{i}]"].valueReference for b in bases for i in range(1, N + 1)]  # noqa: E731


def set_item(f, v, item):
    """An FMI Enumeration parameter: set by its item's value."""
    f.setInteger([v.valueReference], [next(int(i.value) for i in v.declaredType.items if i.name == item)])


def run(horizon):
    """One closed loop (as riapc's master): (infeasible steps, saturated steps, sum of alpha, max |tau[2]| [N m])."""
    for f in (ctrl, plant):
        f.reset(), f.setupExperiment(startTime=0.0, stopTime=stop), f.enterInitializationMode()
    ctrl.setInteger([cv["horizon"].valueReference], [horizon])
    ctrl.setReal(refs(cv, "dq_max")[:3], [0.05] * 3)
    set_item(plant, pv["dist_kind"], "torque_pulse")
    plant.setReal([pv[n].valueReference for n in ("dist1_size[2]", "dist1_size[3]", "dist_duration")], [60.0, 30.0, 0.05])
    ctrl.exitInitializationMode(), plant.exitInitializationMode()
    out = [0, 0, 0.0, 0.0]
    for k in range(round(stop / H)):
        ctrl.setReal(refs(cv, "q", "qd"), plant.getReal(refs(pv, "q", "qd")))
        ctrl.doStep(k * H, H)
        tau = ctrl.getReal(refs(cv, "tau"))
        plant.setReal(refs(pv, "tau"), tau)
        plant.doStep(k * H, H)
        out[0] += not ctrl.getBoolean([cv["feasible"].valueReference])[0]
        out[1] += plant.getBoolean([pv["saturated"].valueReference])[0]
        out[2:] = out[2] + ctrl.getReal([cv["alpha"].valueReference])[0], max(out[3], abs(tau[1]))
    return out


rows = [[n_c, *run(n_c)] for n_c in (1, 5, 20)]
with open("sweep_horizon.csv", "w", newline="") as f:
    csv.writer(f).writerows([["horizon", "infeasible_steps", "saturated_steps", "alpha_sum", "tau2_max_Nm"]] + rows)
for n_c, infeasible, saturated, alpha, tau in rows:
    print(f"horizon {n_c:2d}: {infeasible} infeasible, {saturated} saturated steps, sum of alpha {alpha:.2f}, max |tau[2]| {tau:.2f} N m")
[(f.terminate(), f.freeInstance()) for f in (ctrl, plant)]
