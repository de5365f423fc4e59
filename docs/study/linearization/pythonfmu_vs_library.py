"""The pythonfmu controller FMU with ``linearization = "reference"`` against the library engine
(docs/linearization.md, "The FMUs"): the nominal scenario from 4.7 to 4.9 s, riapc; prints the
largest torque difference FMU vs library (0: to the bit) and "state" vs "reference" [N m].

    python docs/study/linearization/pythonfmu_vs_library.py   # builds the pair into a temporary folder
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from riapc.experiments import fmus
from riapc.experiments import scenario as scen
from riapc.experiments.engines import FmuEngine, LibraryEngine


def main() -> None:
    base = scen.load("nominal")
    ref_settings = base.controller_settings.replace(linearization="reference")
    sc = dataclasses.replace(base, t_start=4.7, t_stop=4.9, controller_settings=ref_settings)
    with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as dist:
        pair = fmus.ensure_fmus(Path(out), dist=Path(dist))
        lib = LibraryEngine().run(sc, "riapc")
        eng = FmuEngine(pair)
        try:
            fmu = eng.run(sc, "riapc")
        finally:
            eng.close()
    state = LibraryEngine().run(dataclasses.replace(sc, controller_settings=base.controller_settings), "riapc")
    print(f"max |tau_FMU - tau_library| (reference): {np.abs(fmu.tau - lib.tau).max():.3g} N m")
    print(f"max |tau_state - tau_reference| (library): {np.abs(state.tau - lib.tau).max():.3g} N m")


if __name__ == "__main__":
    main()
