"""The closed loop with fmpy's FMU classes: the native controller and plant FMUs, one 1 ms step at a time.

    riapc build                    # or: python build_fmu.py  -> dist/native/*.fmu
    python examples/closed_loop.py # -> closed_loop.csv, closed_loop.png

RIAPC_DIST: the dist folder (default dist); RIAPC_EXAMPLE_STOP: the stop time [s] (default: the
FMUs' DefaultExperiment, the whole 23.5 s pick-and-place).
"""

import csv
import os
import shutil

import matplotlib
import matplotlib.pyplot as plt
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

matplotlib.use("Agg")
DIST, H, N = os.path.join(os.environ.get("RIAPC_DIST", "dist"), "native"), 1e-3, 6


def load(model):
    """Extract and instantiate one FMU: (FMU2Slave, {name: value reference}, model description)."""
    path = os.path.join(DIST, model + ".fmu")
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=model, instanceName=model)
    fmu.instantiate()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}, md


(ctrl, cvr, md), (plant, pvr, _) = load("RIAPCController"), load("PUMA560Plant")
stop = float(os.environ.get("RIAPC_EXAMPLE_STOP", md.defaultExperiment.stopTime))
for fmu in (ctrl, plant):
    fmu.setupExperiment(startTime=0.0, stopTime=stop)
    fmu.enterInitializationMode()
plant.setReal([pvr["dist1_size[2]"], pvr["dist1_size[3]"]], [0.05, -0.05])  # a position jump at 4.8 s
for fmu in (ctrl, plant):
    fmu.exitInitializationMode()
refs = lambda vr, *bases: [vr[f"{b}[{i}]"] for b in bases for i in range(1, N + 1)]  # noqa: E731
rows = []
for k in range(round(stop / H)):  # one period as riapc's master: plant state -> controller -> torque -> plant
    x = plant.getReal(refs(pvr, "q", "qd"))
    ctrl.setReal(refs(cvr, "q", "qd"), x)
    ctrl.doStep(k * H, H)
    u = ctrl.getReal(refs(cvr, "tau") + [cvr["alpha"], cvr["rho"]])
    plant.setReal(refs(pvr, "tau"), u[:N])
    plant.doStep(k * H, H)
    rows.append([k * H] + x + u)
for fmu in (ctrl, plant):
    fmu.terminate(), fmu.freeInstance(), shutil.rmtree(fmu.unzipDirectory, ignore_errors=True)

with open("closed_loop.csv", "w", newline="") as f:  # time, q[1..6], qd[1..6], tau[1..6], alpha, rho
    csv.writer(f).writerows([["time"] + [f"{b}[{i}]" for b in ("q", "qd", "tau") for i in range(1, N + 1)] + ["alpha", "rho"]] + rows)
fig, ax = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
for j in (2, 3):
    ax[0].plot([r[0] for r in rows], [r[j] for r in rows], label=f"q[{j}]")
    ax[1].plot([r[0] for r in rows], [r[2 * N + j] for r in rows], label=f"tau[{j}]")
ax[0].set_ylabel("rad"), ax[1].set_ylabel("N m"), ax[1].set_xlabel("time [s]"), ax[0].legend(), ax[1].legend()
fig.savefig("closed_loop.png", dpi=100)
print(f"{len(rows)} steps to {stop} s: closed_loop.csv, closed_loop.png; max |tau[2]| = {max(abs(r[2 * N + 2]) for r in rows):.3f} N m")
