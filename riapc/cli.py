"""The ``riapc`` command: robots, reference, build, run, bench, verify, sweep.

Every subcommand turns a user error (:class:`riapc.errors.RiapcError`: bad scenario, unknown name,
impossible setting) or a file error into one line on stderr and exit status 2; anything else is a
bug and keeps its traceback.

Each subcommand imports its module when it runs, not at the top of this file: ``riapc robots``
should not pay for python-control (~1.2 s), Dask (~0.4 s), matplotlib (~0.4 s) or fmpy.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from riapc.control import catalogue, schema
from riapc.errors import RiapcError
from riapc.report.atomic import unusable_dir

__all__ = ["main"]


def _progress_printer(quiet: bool):
    if quiet:
        return None
    return lambda line: print(line, file=sys.stderr, flush=True)


def _cmd_robots(args: argparse.Namespace) -> int:
    from riapc.model import robots

    for name in robots.available():
        model = robots.load(name)
        print(f"{name:<10} {model.nv} joints  ({model.name})")
    print("...or any URDF file: riapc.model.robots.load('path/to/arm.urdf')")
    return 0


def _cmd_reference(args: argparse.Namespace) -> int:
    from riapc.model import robots, trajectory

    model = robots.puma560()
    ref = trajectory.default_reference()
    print(trajectory.summary(ref, model, robots.PUMA560_TAU_MAX))
    if args.plot:
        from riapc.report import plots

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        path = plots.plot_reference(ref, model, out / "reference.png")
        print(f"wrote {path}")
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    from riapc.fmi import build_all

    return build_all.main((["--dist", args.out] if args.out else []) + ["--platform", *args.platform]
                          + ["--fmi-version", args.fmi_version])


def _cmd_bench(args: argparse.Namespace) -> int:
    from riapc.experiments import bench

    horizons = tuple(args.horizon) if args.horizon else None  # bench.HORIZONS, or QUICK_HORIZONS with --quick
    extra = {"controllers": tuple(args.controller)} if args.controller else {}
    if args.arm:
        extra["arms"] = tuple(args.arm)
    doc = bench.run_bench(quick=args.quick, horizons=horizons, progress=_progress_printer(args.quiet),
                          cosim=not args.no_cosim, sweep=not args.no_sweep, **extra)
    json_path, png = bench.write_bench(doc, Path(args.out))
    print(bench.format_bench(doc))
    print(f"wrote {json_path} and {png}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    if args.list_settings:  # the settings schema (riapc.control.schema): names, types, ranges, units, defaults
        from riapc.control import schema

        print(schema.format_table())
        return 0
    from riapc.experiments import run

    return run.main(args)


def _cmd_verify(args: argparse.Namespace) -> int:
    from riapc.experiments import scenario as scen
    from riapc.experiments import verify

    sc = scen.load(args.scenario)
    result = verify.verify(sc.controller_model, sc.reference, sc.controller_settings,
                           plant_model=sc.plant_model, stride=args.stride)
    verify.write(result, Path(args.out))
    print(verify.format_table(result))
    print(f"wrote {Path(args.out) / 'verify.json'}")
    return 0 if result.passed else 1


def _cmd_sweep(args: argparse.Namespace) -> int:
    from riapc.experiments import sweep

    return sweep.main(args)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="riapc", description="IAPC/RIAPC controllers for constrained manipulators, as FMUs.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("robots", help="list the available arms")
    s.set_defaults(func=_cmd_robots)

    s = sub.add_parser("reference", help="summarise (and plot) the built-in pick-and-place reference")
    s.add_argument("--plot", action="store_true", help="write reference.png")
    s.add_argument("--out", default="results", help="output folder (default ./results)")
    s.set_defaults(func=_cmd_reference)

    s = sub.add_parser("build", help="build dist/{RIAPCController,PUMA560Plant}.fmu, dist/closed_loop.ssp and the same under dist/native/")
    s.add_argument("--out", default=None, help="output folder (default ./dist)")
    s.add_argument("--platform", nargs="+", choices=("linux64", "win64"), default=["linux64"], metavar="PLATFORM",
                   help="binaries of the native FMUs: linux64 (default) and/or win64 (cross-compiled with mingw-w64, docs/native_fmu.md)")
    s.add_argument("--fmi-version", choices=("2", "3", "both"), default="2",
                   help="2 (default): the FMI 2.0 FMUs above; 3: the native FMI 3.0 FMUs in dist/native-fmi3/ only; both (docs/fmi3.md)")
    s.set_defaults(func=_cmd_build)

    s = sub.add_parser("run", help="the paper's section 6 through the FMUs (results into ./results)")
    s.add_argument("scenario", nargs="*", help="scenario names (scenarios/*.toml) or TOML paths; default: nominal uncertain")
    s.add_argument("--controller", action="append", metavar="NAME",  # checked by riapc run: one line naming the valid ones
                   help="controller (repeatable); default: the scenario's (" + " ".join(catalogue.default_names())
                        + "); one of: " + "; ".join(f"{e.name}: {e.description}" for e in catalogue.CATALOGUE.values()))
    s.add_argument("--out", default="results", help="output folder (default ./results)")
    s.add_argument("--engine", choices=("fmu", "library"), default="fmu", help="through the FMUs (default) or the library")
    s.add_argument("--fmu", choices=("python", "native"), default="python",
                   help="which FMUs the fmu engine runs: the pythonfmu pair (default) or the native pair (no Python inside)")
    s.add_argument("--fmi-version", choices=("2", "3"), default="2",
                   help="FMI version of the FMUs: 2 (default) or 3 (with --fmu native: the FMI 3.0 pair, docs/fmi3.md)")
    s.add_argument("--core", choices=schema.of("core").choices, default=None,
                   help="controller core of the library engine: auto (the default: native wherever it implements "
                        "the settings, else numpy), native (compiled) or numpy (the reference)")
    s.add_argument("--interpolation", choices=schema.of("interpolation").choices, default=None,
                   help="IAPC/RIAPC interpolation; lt, lmt, lmt_qp run on the numpy core (library engine or the "
                        "pythonfmu FMUs; not --fmu native); default: the scenario's")
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a controller setting of every scenario (repeatable; vectors as comma-separated numbers), "
                        "e.g. --set horizon=5 --set interpolation=lmt; see --list-settings")
    s.add_argument("--t-start", type=float, default=None, help="start of the span [s] (default: the scenario's)")
    s.add_argument("--t-stop", type=float, default=None, help="end of the span [s] (default: the scenario's)")
    s.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="runs at a time, on worker processes (default: the number of cores; 1: one after the other)")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.add_argument("--list-settings", action="store_true",
                   help="print every controller setting (type, range, unit, default, description) and exit")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("bench", help="per-step cost of every controller (bench.json, bench.png)")
    s.add_argument("--quick", action="store_true", help="100 steps per arm and horizons 1, 10, 40 (every configuration still runs)")
    s.add_argument("--horizon", type=int, action="append", help="horizon to measure (repeatable)")
    s.add_argument("--controller", action="append", choices=catalogue.names(),
                   help="only this controller (repeatable; default: every controller)")
    s.add_argument("--arm", action="append", help="only this arm: puma560, panda7, panda (repeatable; default: every arm)")
    s.add_argument("--no-cosim", action="store_true", help="skip the co-simulation overhead rows")
    s.add_argument("--no-sweep", action="store_true", help="skip the Dask sweep throughput rows")
    s.add_argument("--out", default="results", help="output folder (default ./results)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_bench)

    s = sub.add_parser("verify", help="python-control verification of gains and linearised stability")
    s.add_argument("scenario", nargs="?", default="uncertain", help="scenario name or TOML path (default uncertain)")
    s.add_argument("--stride", type=int, default=100, help="check every this many samples (default 100 = 0.1 s)")
    s.add_argument("--out", default="results", help="output folder (default ./results)")
    s.set_defaults(func=_cmd_verify)

    s = sub.add_parser("sweep", help="Monte Carlo robustness campaign on Dask")
    s.add_argument("file", help="sweep TOML file")
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    s.add_argument("--engine", choices=("library", "fmu"), default="library")
    s.add_argument("--out", default="results/sweep")
    s.add_argument("--retry-errors", action="store_true", help="recompute rows that ended in an error (resume skips them by default)")
    s.set_defaults(func=_cmd_sweep)
    return p


def _output_dir(args: argparse.Namespace) -> str | None:
    """The folder the command will write into (None: it writes nothing)."""
    if (args.command == "reference" and not args.plot) or getattr(args, "list_settings", False):
        return None
    return getattr(args, "out", None)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``riapc`` console script."""
    args = _parser().parse_args(argv)
    out = _output_dir(args)
    why = None if out is None else unusable_dir(out)
    if why is not None:  # before any work
        print(f"riapc {args.command}: error: --out {out}: {why}", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("riapc."):
            print(f"riapc {args.command}: not available in this version ({exc.name} is missing)", file=sys.stderr)
            return 2
        raise
    except (RiapcError, OSError) as exc:  # bad input or an unusable file; anything else is our bug
        print(f"riapc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"riapc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
