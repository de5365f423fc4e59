"""A parameter sweep over the native pair: the control horizon n_c of the LP (11) at 5, 10 and 20 samples.

    python examples/sweep_horizon.py   # -> sweep_horizon.csv: one row per horizon

Each run: the whole pick-and-place with RIAPC, the paper's disturbance read as a 0.2 rad sensor offset
of joints 2 and 3 for 0.5 s at 4.8 s. The FMUs are instantiated once and reset (fmi2Reset) between runs.
Here the three rows come out equal: on this scenario the horizon does not change the run (nor does it in
the library loop). RIAPC_DIST: the dist folder (default dist); RIAPC_EXAMPLE_STOP: the stop time [s].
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


def set_choice(f, v, item):
    """A parameter with a fixed set of values: an FMI Enumeration (its item's value) or a String."""
    if v.type == "Enumeration":
        return f.setInteger([v.valueReference], [next(int(i.value) for i in v.declaredType.items if i.name == item)])
    f.setString([v.valueReference], [item])


def run(horizon):
    """One closed loop (as riapc's master): (infeasible steps, saturated steps, max alpha, max |tau[2]| [N m])."""
    for f in (ctrl, plant):
        f.reset(), f.setupExperiment(startTime=0.0, stopTime=stop), f.enterInitializationMode()
    ctrl.setInteger([cv["horizon"].valueReference], [horizon])
    set_choice(plant, pv["dist_kind"], "sensor_offset")
    plant.setReal([pv[n].valueReference for n in ("dist1_size[2]", "dist1_size[3]", "dist_duration")], [0.2, 0.2, 0.5])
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
        out[2:] = max(out[2], ctrl.getReal([cv["alpha"].valueReference])[0]), max(out[3], abs(tau[1]))
    return out


rows = [[n_c, *run(n_c)] for n_c in (5, 10, 20)]
with open("sweep_horizon.csv", "w", newline="") as f:
    csv.writer(f).writerows([["horizon", "infeasible_steps", "saturated_steps", "alpha_max", "tau2_max_Nm"]] + rows)
for n_c, infeasible, saturated, alpha, tau in rows:
    print(f"horizon {n_c:2d}: {infeasible} infeasible, {saturated} saturated steps, max alpha {alpha:.3f}, max |tau[2]| {tau:.2f} N m")
[(f.terminate(), f.freeInstance()) for f in (ctrl, plant)]
