"""The closed-loop SSP in OSP libcosim (libcosimpy): its own C++ master runs dist/native/closed_loop.ssp.

    python examples/ssp_libcosim.py    # -> ssp_libcosim.csv: time, q[1..6] of the plant

libcosim's SSP loader reads the wiring (plant.q, plant.qd -> controller; controller.tau -> plant) and
steps both FMUs in parallel at 1 ms (Jacobi: the plant gets the torque of the previous step). A
parameter is set before the start, here a 0.05 rad position jump of joints 2 and 3 at 4.8 s.
RIAPC_DIST: the dist folder (default dist); RIAPC_EXAMPLE_STOP: the stop time [s] (default 23.5 s).
"""

import csv
import os

from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

H_NS = 1_000_000  # the step, 1 ms in nanoseconds (libcosim's time unit)
ssp = os.path.join(os.environ.get("RIAPC_DIST", "dist"), "native", "closed_loop.ssp")
stop = float(os.environ.get("RIAPC_EXAMPLE_STOP", 23.5))
log_output_level(CosimLogLevel.WARNING)
execution = CosimExecution.from_ssp_file(ssp, step_size=H_NS)
plant = execution.slave_index_from_instance_name("plant")
vr = {v.name.decode(): v.reference for v in execution.slave_variables(plant)}
for name, value in (("dist1_size[2]", 0.05), ("dist1_size[3]", -0.05)):
    execution.real_initial_value(plant, vr[name], value)
observer = CosimObserver.create_last_value()  # the last values of every variable, read after each step
execution.add_observer(observer)
q = [vr[f"q[{i}]"] for i in range(1, 7)]
rows = []
for k in range(round(stop * 1e9 / H_NS)):
    execution.step(1)
    rows.append([(k + 1) * H_NS * 1e-9] + observer.last_real_values(plant, q))
with open("ssp_libcosim.csv", "w", newline="") as f:
    csv.writer(f).writerows([["time"] + [f"q[{i}]" for i in range(1, 7)]] + rows)
print(f"{len(rows)} steps to {rows[-1][0]:.3f} s in libcosim: q[2] from {min(r[2] for r in rows):.4f} to {max(r[2] for r in rows):.4f} rad")
