"""``riapc run``: every controller of each scenario on the identical scenario, summary, CSVs, figures.

A scenario (:mod:`riapc.experiments.scenario`) is loaded and validated once; every controller of the
run then uses that same object (controller model, reference, settings, plant, disturbances, span).
Each run goes through the experiment engine (:mod:`riapc.experiments.engines`): ``"fmu"`` (the
default of the CLI) or ``"library"``.

Outputs in ``out`` (every file written atomically: temporary file + :func:`os.replace`):
``summary.json``, ``summary.md``, one ``<scenario>_<variant>.csv`` per run (the variant's label:
the controller's name, or a ``[[variant]]`` table's label, :mod:`riapc.experiments.variants`), and the figures of
:func:`riapc.report.figures.run_figures`.  A run that diverges keeps its partial trace, is marked
``"diverged": true`` and the others go on; :func:`main` then exits with status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from riapc.control import catalogue, schema
from riapc.errors import FmuScenarioError, RunnerError
from riapc.experiments import scenario as scen
from riapc.experiments.batch import EngineSpec, Job, run_batch
from riapc.experiments.engines import ENGINES, Outcome, steps_of
from riapc.experiments.fmus import ensure_fmus, fmi_version_of, fmu_kind, fmu_parameters, fmu_variable_names
from riapc.experiments.provenance import provenance, run_provenance
from riapc.experiments.variants import Variant, of_controllers
from riapc.report import figures as figs
from riapc.report.atomic import unusable_dir, write_atomic
from riapc.report.progress import RunsProgress
from riapc.report.tables import format_summary, json_safe, trace_table
from riapc.report.timing import Laps, format_timing

__all__ = ["RunnerError", "FmuScenarioError", "DEFAULT_SCENARIOS", "load_scenarios", "run_scenarios", "run_record",
           "default_jobs", "main"]

#: Scenarios run when none is named.
DEFAULT_SCENARIOS = ("nominal", "uncertain")


def load_scenarios(names: Sequence[str | Path] | None = None, t_start: float | None = None,
                   t_stop: float | None = None) -> list[scen.Scenario]:
    """Load and validate every scenario (nothing is run or written here).

    Parameters
    ----------
    names : sequence of str or Path, optional
        Shipped names or TOML paths; default :data:`DEFAULT_SCENARIOS`.
    t_start, t_stop : float, optional
        Override the span of every scenario [s].

    Returns
    -------
    list of Scenario

    Raises
    ------
    ScenarioError
        A malformed file or impossible span (one line naming the file and the key).
    RunnerError
        Two scenarios with the same name (their output files would collide).
    """
    out = []
    for name in (names or DEFAULT_SCENARIOS):
        sc = scen.load(name)
        if t_start is not None or t_stop is not None:
            sc = sc.with_span(t_start, t_stop)
        out.append(sc)
    seen: dict[str, Any] = {}
    for sc in out:
        if sc.name in seen:
            raise RunnerError(f"scenario: two scenarios are named {sc.name!r} ({seen[sc.name]} and {sc.path}); "
                              "their output files would collide")
        seen[sc.name] = sc.path
    return out


def _variant_list(sc: scen.Scenario, controllers: Sequence[str] | None) -> tuple[Variant, ...]:
    """The variants to run on ``sc``: the named controllers (``--controller``), else the scenario's."""
    if controllers:
        return of_controllers(catalogue.check_names(controllers, "controller", RunnerError))
    return sc.variants or of_controllers(sc.controllers)


def run_record(sc: scen.Scenario, controller: str, outcome: Outcome, engine: str,
               fmu: str | None = None, variant: str | None = None) -> dict[str, Any]:
    """One run of ``summary.json``: ``scenario, controller, variant`` (the label, default the
    controller's name: :mod:`riapc.experiments.variants`), the metrics of
    :func:`riapc.sim.metrics.run_metrics` (NaN without rows), ``diverged``, ``error``,
    ``t_start``, ``t_stop``, ``rows``, and how it was made (:func:`riapc.experiments.provenance.run_provenance`):
    ``engine``, ``fmu`` (the FMU kind, None for the library engine), ``core``, ``interpolation``,
    ``settings``."""
    rec: dict[str, Any] = {"scenario": sc.name, "controller": controller, "variant": variant or controller}
    if outcome.metrics is not None:
        rec.update(outcome.metrics)
    else:
        n = sc.reference.n_joints
        rec.update({k: [float("nan")] * n for k in ("max_abs_error_rad", "rms_error_rad", "max_error_growth_rad")})
        rec.update(saturated_steps=0, position_bound_violations=0, infeasible_steps=0, alpha_max=float("nan"),
                   rho_max=float("nan"), sim_s=0.0, wall_s=outcome.wall_s)
    rec.update(diverged=outcome.diverged, error=outcome.error, t_start=sc.t_start, t_stop=sc.t_stop,
               rows=int(outcome.trace.t.size))
    rec.update(run_provenance(controller, sc.controller_settings, engine, fmu))
    return rec


def default_jobs() -> int:
    """Worker processes of ``riapc run`` by default: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def run_scenarios(
    scenarios: Sequence[scen.Scenario | str | Path] | None = None,
    controllers: Sequence[str] | None = None,
    out: str | Path = "results",
    engine: str = "fmu",
    progress: bool = True,
    figures: bool = True,
    fmus: tuple[str | Path, str | Path] | None = None,
    jobs: int = 1,
    fmu: str = "python",
    laps: Laps | None = None,
    fmi_version: int = 2,
) -> dict[str, Any]:
    """Run every controller on each scenario and write the results into ``out``.

    Parameters
    ----------
    scenarios : sequence of Scenario, name or path, optional
        Default :data:`DEFAULT_SCENARIOS`; names and paths are loaded (all of them before anything
        is run or written).
    controllers : sequence of str, optional
        Controllers for every scenario; default each scenario's ``controllers``.
    out : str or Path
        Output folder (created).
    engine : {"fmu", "library"}
    progress : bool
        Progress display on stderr (:class:`riapc.report.progress.RunsProgress`).
    figures : bool
        Write the PNG figures (:func:`riapc.report.figures.run_figures`).
    fmus : (controller_fmu, plant_fmu), optional
        The FMUs of the ``"fmu"`` engine; default :func:`riapc.experiments.fmus.ensure_fmus` ``(out)``.
    fmu : {"python", "native"}
        Which FMUs the ``"fmu"`` engine co-simulates when ``fmus`` is not given: the pythonfmu pair
        (the design card's, default) or the native pair (C++, no Python inside; docs/native_fmu.md).
    fmi_version : {2, 3}
        With ``fmu="native"``: the FMI 2.0 pair (default) or the FMI 3.0 pair of the same binaries
        (docs/fmi3.md); given ``fmus``, their own version.
    jobs : int
        Runs at a time, on worker processes (:func:`riapc.experiments.batch.run_batch`); 1 runs
        them one after the other in this process.  The files and numbers do not depend on it.
    laps : Laps, optional
        The caller's lap timer (:class:`riapc.report.timing.Laps`, started before it loaded the
        scenarios); default one started here.

    Returns
    -------
    dict
        The summary document ``{"engine", "fmu", "fmi_version", "provenance", "out", "runs": [...], "files",
        "figures", "jobs", "wall_s_total", "realtime_factor", "time_s"}``: ``fmu`` is the FMU kind ("python" or
        "native", None for the library engine), ``fmi_version`` theirs (2 or 3), ``provenance`` the run-independent part of how
        the results were made (:func:`riapc.experiments.provenance.provenance`: riapc's version
        and git commit, the platform, the package versions); each run is a :func:`run_record` (in the order
        scenario by scenario, controller by controller, whatever order they ended in);
        ``wall_s_total`` [s] is the wall time of this call, ``realtime_factor`` the simulated
        seconds of every run over it; ``time_s`` where the wall time went [s] (:meth:`riapc.report.timing.Laps.seconds`:
        ``references``, ``fmus``, ``runs``, ``figures``, ``other``, ``total``, the last from the start
        of ``laps``).  CSVs are written as the runs end, the summary once at the
        end (a batch interrupted by Ctrl-C writes none).

    Raises
    ------
    ScenarioError, RunnerError, FmuScenarioError
        Before anything is run or written (also for an ``out`` that cannot be written).
    """
    wall = time.perf_counter()
    laps = laps if laps is not None else Laps()
    if engine not in ENGINES:
        raise RunnerError(f"engine: expected one of {ENGINES}, got {engine!r}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise RunnerError(f"--jobs: expected an integer >= 1, got {jobs!r}")
    if fmi_version != 2 and (engine, fmu, fmus) != ("fmu", "native", None):
        raise RunnerError(f"--fmi-version {fmi_version}: only the native FMUs are FMI 3.0; use --engine fmu --fmu native")
    loaded = [s if isinstance(s, scen.Scenario) else scen.load(s) for s in (scenarios or DEFAULT_SCENARIOS)]
    laps.mark("references")
    names = [s.name for s in loaded]
    if len(set(names)) != len(names):
        raise RunnerError(f"scenarios: repeated scenario names {names}; their output files would collide")
    runs = [(sc, v) for sc in loaded for v in _variant_list(sc, controllers)]
    items = [(dataclasses.replace(sc, controller_settings=v.settings(sc.controller_settings)) if v.overrides else sc,
              v.controller) for sc, v in runs]  # each variant's settings (validated again)
    tags = [v.label for _, v in runs]
    out = Path(out)
    why = unusable_dir(out)
    if why is not None:
        raise RunnerError(f"--out: {why}")
    spec = EngineSpec(engine)
    kind = version = None
    if engine == "fmu":
        for sc, c in items:  # refuse what the FMUs cannot express before running (or building) anything
            fmu_parameters(sc, c)
        c_fmu, p_fmu = fmus if fmus is not None else ensure_fmus(out, kind=fmu, fmi_version=fmi_version)
        kind = fmu if fmus is None else fmu_kind(c_fmu)
        version = fmi_version_of(c_fmu)
        spec = EngineSpec(engine, (str(c_fmu), str(p_fmu)))
        variables = (fmu_variable_names(c_fmu), fmu_variable_names(p_fmu))
        for sc, c in items:
            fmu_parameters(sc, c, *variables)
    laps.mark("fmus")
    out.mkdir(parents=True, exist_ok=True)
    labels = [f"{sc.name}/{tag}" for (sc, _), tag in zip(items, tags)]
    display = RunsProgress(labels, [steps_of(sc) for sc, _ in items], enabled=progress)
    done: dict[int, Outcome] = {}
    left = {sc.name: sum(1 for s, _ in items if s.name == sc.name) for sc in loaded}  # runs not ended, per scenario
    drawn: dict[tuple[int, int], list[Path]] = {}  # (scenario's place, -1 task space), figure's place -> files

    def figure_jobs(i: int) -> list[Job]:
        """The figures that run ``i`` completes: its scenario's once all its runs ended, the task space after the last."""
        name = items[i][0].name
        left[name] -= 1
        # in the runs' order, not their completion order: the figures draw the runs in this order
        traces = {(s.name, tags[k]): r.trace for k, r in sorted(done.items()) for s in (items[k][0],)}
        ready = [(k, figs.scenario_figures(sc, {key: tr for key, tr in traces.items() if key[0] == name}, out))
                 for k, sc in enumerate(loaded) if sc.name == name and not left[name]]
        if len(done) == len(items):
            first = figs.task_space_figure(loaded, traces, out)
            ready.append((-1, [] if first is None else [first]))
        return [(figs.Figure.draw, (f,), lambda files, key=(k, j): drawn.__setitem__(key, files))
                for k, fs in ready for j, f in enumerate(fs)]

    def finished(i: int, res: Outcome) -> list[Job]:
        done[i] = res  # its CSV is written (by _TraceCsv, where it ran)
        display.finish(i, res.status)
        if res.diverged:
            print(f"riapc run: {labels[i]} diverged: {res.error} (partial trace kept)", file=sys.stderr)
        if len(done) == len(items):
            laps.mark("runs")  # the figures drawn until now were drawn by idle workers during the runs
        return figure_jobs(i) if figures else []

    try:
        run_batch(items, spec, finished, jobs=jobs, on_progress=display.update if progress else None,
                  each=_TraceCsv(tuple(out / f"{sc.name}_{tag}.csv" for (sc, _), tag in zip(items, tags))))
    except BaseException:  # Ctrl-C, a run that could not be set up: the workers were stopped, maybe mid-write
        for pattern in (".*.csv.*.tmp", ".*.png.*.tmp"):  # riapc.store.atomic's temporaries of the CSVs and figures
            for tmp in out.glob(pattern):
                tmp.unlink(missing_ok=True)
        raise
    finally:
        display.close()
    doc: dict[str, Any] = {"engine": engine, "fmu": kind, "fmi_version": version, "provenance": provenance(), "out": str(out), "runs": [],
                           "files": [], "figures": []}
    for i, (sc, name) in enumerate(items):
        doc["runs"].append(run_record(sc, name, done[i], engine, kind, tags[i]))
        doc["files"].append(str(out / f"{sc.name}_{tags[i]}.csv"))
    doc["figures"] = [str(p) for key in sorted(drawn) for p in drawn[key]]  # the order of figures.run_figures
    laps.mark("figures")
    total = time.perf_counter() - wall
    sim = sum(r["sim_s"] for r in doc["runs"])
    doc.update(jobs=min(jobs, len(items)), wall_s_total=total, realtime_factor=sim / total if total > 0 else None,
               time_s=laps.seconds())
    write_atomic(out / "summary.md", format_summary(doc) + "\n\n" + format_timing(doc["time_s"], len(items), doc["jobs"]) + "\n")
    write_atomic(out / "summary.json", json.dumps(json_safe(doc), indent=2))
    return doc


@dataclasses.dataclass(frozen=True)
class _TraceCsv:
    """Writes run ``i``'s trace (:func:`riapc.report.tables.trace_table`) to ``paths[i]``, on the worker that ran it."""

    paths: tuple[Path, ...]

    def __call__(self, i: int, outcome: Outcome) -> None:
        write_atomic(self.paths[i], trace_table(outcome.trace))


def main(args: argparse.Namespace) -> int:
    """``riapc run``: see :func:`run_scenarios`; returns the exit status (1 when a run diverged).

    ``args``: ``scenario`` (list), ``controller`` (list or None), ``out``, ``engine``,
    ``t_start``, ``t_stop``, ``quiet``, ``jobs`` (None: :func:`default_jobs`), ``set`` (list of
    ``name=value``: controller settings of every scenario, parsed by :func:`riapc.control.schema.parse`).
    """
    laps = Laps(startup=True)  # where the time went: the start of the process, the imports, the scenarios' references
    jobs = getattr(args, "jobs", None)
    jobs = default_jobs() if jobs is None else jobs
    fmu = getattr(args, "fmu", "python")
    scenarios = load_scenarios(args.scenario or None, getattr(args, "t_start", None), getattr(args, "t_stop", None))
    changes = {}
    if getattr(args, "interpolation", None):  # core = "auto" (the default) runs the tail on the numpy core
        changes["interpolation"] = args.interpolation
    if getattr(args, "core", None):
        changes["core"] = args.core
    for item in getattr(args, "set", None) or ():  # --set name=value, parsed by the settings schema
        name, sep, text = item.partition("=")
        if not sep:
            raise RunnerError(f"--set {item!r}: expected name=value, e.g. --set horizon=5 (riapc run --list-settings)")
        changes[name.strip()] = schema.parse(name.strip(), text)
    if changes:
        scenarios = [dataclasses.replace(sc, controller_settings=sc.controller_settings.replace(**changes))
                     for sc in scenarios]
    if args.engine == "fmu" and fmu == "native":
        for sc in scenarios:
            for v in _variant_list(sc, args.controller):
                interp = v.settings(sc.controller_settings).interpolation
                if interp != "lm":
                    raise FmuScenarioError(f"--fmu native: interpolation = {interp!r}: the native controller FMU "
                                           "implements lm only; use --fmu python or --engine library "
                                           f"(scenario {sc.name!r}, variant {v.label!r})")
    doc = run_scenarios(scenarios, args.controller, Path(args.out), engine=args.engine, progress=not args.quiet,
                        jobs=jobs, fmu=fmu, laps=laps, fmi_version=int(getattr(args, "fmi_version", 2)))
    print(format_summary(doc))
    out = Path(args.out)
    print(f"wrote {out / 'summary.json'}, {out / 'summary.md'}, {len(doc['files'])} CSV and {len(doc['figures'])} PNG files into {out}")
    sim = sum(r["sim_s"] for r in doc["runs"])
    print(f"{len(doc['runs'])} runs, {sim:.1f} s simulated in {doc['wall_s_total']:.1f} s wall on {doc['jobs']} "
          f"process(es): {doc['realtime_factor']:.2f} x real time")
    print(format_timing(doc["time_s"], len(doc["runs"]), doc["jobs"]))
    bad = [f"{r['scenario']}/{r['variant']}" for r in doc["runs"] if r.get("diverged")]
    if bad:
        print(f"riapc run: {len(bad)} run(s) diverged: {', '.join(bad)}; their partial traces are in {out} "
              "and marked \"diverged\" in summary.json", file=sys.stderr)
        return 1
    return 0
