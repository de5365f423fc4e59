"""``riapc build`` / ``python build_fmu.py``: every FMU riapc ships, into one dist folder.

* ``DIST/RIAPCController.fmu``, ``DIST/PUMA560Plant.fmu`` (pythonfmu, :mod:`riapc.fmi.fmubuild`)
  and ``DIST/closed_loop.ssp`` (:mod:`riapc.fmi.ssp`);
* ``DIST/native/RIAPCController.fmu``, ``DIST/native/PUMA560Plant.fmu`` (no Python needed,
  :mod:`riapc.fmi.native_build`; ``--platform linux64 win64`` adds ``binaries/win64``,
  :mod:`riapc.fmi.cross_build`) and ``DIST/native/closed_loop.ssp``;
* with ``--fmi-version 3`` instead, or ``both`` besides: ``DIST/native-fmi3/RIAPCController.fmu``,
  ``DIST/native-fmi3/PUMA560Plant.fmu`` (FMI 3.0, the same binaries; docs/fmi3.md).  pythonfmu
  builds FMI 2.0 only, and SSP 1.0 connects scalars, so neither has an FMI 3.0 twin.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from riapc.fmi import cross_build, interfaces, native_build
from riapc.fmi.fmubuild import build, fmu_src_dir
from riapc.fmi.ssp import build_ssp

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """``build_fmu.py [-d DIST] [--platform linux64 win64] [--fmi-version 2|3|both]``: build the pythonfmu and the native FMUs and their SSPs.

    Returns
    -------
    int
        Process exit code (0 on success).
    """
    parser = argparse.ArgumentParser(prog="build_fmu.py", description=main.__doc__)
    parser.add_argument("-d", "--dist", type=Path, default=Path("dist"), help="output folder (default: dist)")
    native_build.add_platform_argument(parser)
    native_build.add_fmi_version_argument(parser)
    args = parser.parse_args(argv)
    versions = native_build.fmi_versions(args.fmi_version)
    # the cross build first: no mingw-w64 is a one-line error before anything is written
    win64 = None
    if "win64" in args.platform:
        cross_build.mingw_cxx()
        print(f"win64: cross-compiling the native FMU binaries in {cross_build.default_build_dir()} (minutes the first time)", flush=True)
        win64 = cross_build.win64_binaries()
    stop = interfaces.default_stop_time()
    if 2 in versions:
        src = fmu_src_dir()
        plant = build(src / "puma560_plant.py", args.dist)
        print(f"built {plant}")
        controller = build(src / "riapc_controller.py", args.dist)
        print(f"built {controller}")
        print(f"built {build_ssp(plant, controller, args.dist / 'closed_loop.ssp', stop_time=stop)}")
        n_controller, n_plant = native_build.build_all(args.dist, platforms=args.platform, win64_dir=win64)
        print(f"built {n_plant}")
        print(f"built {n_controller}")
        print(f"built {build_ssp(n_plant, n_controller, n_plant.parent / 'closed_loop.ssp', stop_time=stop)}")
    if 3 in versions:
        for fmu in reversed(native_build.build_all(args.dist, platforms=args.platform, win64_dir=win64, fmi_version=3)):
            print(f"built {fmu}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
