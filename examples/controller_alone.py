"""The controller FMU alone under fmpy.simulate_fmu, its inputs the joint states of a recorded run.

    python examples/closed_loop.py       # records closed_loop.csv (time, q[i], qd[i], tau[i], alpha, rho)
    python examples/controller_alone.py  # replays it: the controller's torques against the recorded ones

RIAPC_DIST: the dist folder (default dist); RIAPC_RECORDING: the recording (default closed_loop.csv),
any CSV with a time column and the columns q[1..6], qd[1..6] (e.g. from a robot's log).
"""

import csv
import os

import numpy as np
from fmpy import simulate_fmu

fmu = os.path.join(os.environ.get("RIAPC_DIST", "dist"), "native", "RIAPCController.fmu")
with open(os.environ.get("RIAPC_RECORDING", "closed_loop.csv"), newline="") as f:
    header, *rows = list(csv.reader(f))
data = np.array(rows, dtype=float)
col = {name: j for j, name in enumerate(header)}
# fmpy's input signals: a structured array, one field per input variable, "time" first; the external
# reference inputs q_ref, qd_ref, qdd_ref are unused with the built-in reference (reference_source = 0): 0
inputs = [f"{b}[{i}]" for b in ("q", "qd", "q_ref", "qd_ref", "qdd_ref") for i in range(1, 7)]
signals = np.zeros(len(data), dtype=[("time", float)] + [(name, float) for name in inputs])
for name in ["time"] + inputs[:12]:
    signals[name] = data[:, col[name]]
h = float(data[1, 0] - data[0, 0])
res = simulate_fmu(fmu, start_time=data[0, 0], stop_time=data[-1, 0] + h, step_size=h, output_interval=h,
                   input=signals, start_values={"sample_time": h}, output=[f"tau[{i}]" for i in range(1, 7)] + ["alpha"])
# res row 0 holds the outputs after initialisation, row k + 1 those of the step at time[k]
tau = np.column_stack([res[f"tau[{i}]"] for i in range(1, 7)])[1:len(data) + 1]
print(f"{len(tau)} steps replayed; the controller FMU alone puts out tau[2] from {tau[:, 1].min():.3f} to {tau[:, 1].max():.3f} N m")
if "tau[1]" in col:  # a recording of a closed loop with this controller: the replay gives its torques
    recorded = data[:, [col[f"tau[{i}]"] for i in range(1, 7)]]
    print(f"max |tau_replay - tau_recorded| = {np.abs(tau - recorded).max():.3g} N m")
