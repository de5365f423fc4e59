"""Precomputation of the "reference" table over the whole nominal reference (docs/linearization.md,
"Measured", the precomputation table): the time, the table's bytes and bytes per step of lq and riapc,
native on 1 and 2 threads and numpy, the user cache off so that every table is computed.

    python docs/study/linearization/precompute_cost.py      # ~40 s on a quiet machine
"""

from __future__ import annotations

import os

os.environ["RIAPC_NO_CACHE"] = "1"  # before riapc reads it: every table computed, none stored

from riapc.control import native  # noqa: E402
from riapc.control.factory import make_controller  # noqa: E402
from riapc.control.settings import ControllerSettings  # noqa: E402
from riapc.model import robots, trajectory  # noqa: E402


def main() -> None:
    model, ref = robots.puma560(), trajectory.default_reference()
    for core, threads in (("native", 1), ("native", 2), ("numpy", 1)):
        native._THREADS = threads  # the native core's worker count (0: one per core)
        for name in ("lq", "riapc") if core == "native" else ("riapc",):
            c = make_controller(name, model, ref, ControllerSettings(linearization="reference", core=core))
            p = c.precomputation()
            print(f"{name}, {core}: threads {p['threads']}, {p['seconds']:.2f} s, {p['steps']} rows, "
                  f"{p['bytes']} B, {p['bytes_per_step']:.0f} B/step, load {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
