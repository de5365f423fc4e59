"""A batch of (scenario, controller) runs through the experiment engine (:mod:`riapc.experiments.engines`),
in this process or on ``jobs`` worker processes (``riapc run --jobs N``), and the work that follows
them (the figures of a scenario whose runs have ended).

Worker processes (:class:`Workers`) are a :mod:`multiprocessing` pool with the ``spawn`` start
method: each worker is a fresh interpreter (nothing inherited: no FMU library, BLAS or tqdm thread
state of the parent; the same on every OS), keeps one engine for all its runs (the FMU engine: one
pair of FMU instances, ``fmi2Reset`` between runs, as in a serial batch; made at its first run, so
the pool can start before the FMUs are there), and ignores SIGINT: Ctrl-C reaches the parent, which
terminates the pool.  A scenario travels to its worker pickled (pinocchio models pickle exactly), so
a run gives the same numbers as in this process; the built-in references the parent computed
travel with it (:func:`riapc.model.trajectory.prime_defaults`: no IK solved again).

The parent hands out one task per idle worker: first the follow-up jobs that ended runs asked for
(:data:`Job`, e.g. a figure), then the next run; so a worker left without a run draws the figures
of the runs already done while the other still runs, and the last figures are shared out.

Why a pool and not Dask (the sweep's executor): a batch has a handful of long runs, known in
advance, whose traces (megabytes) must come back to this process for the CSVs; a pool of two
processes starts in well under a second, needs no scheduler, and ``terminate()`` stops every worker
at once.  Both run the same engine function, :func:`riapc.experiments.engines.run_one`.
"""

from __future__ import annotations

import collections
import dataclasses
import multiprocessing as mp
import queue as queue_mod
import signal
from multiprocessing.util import Finalize
from pathlib import Path
from typing import Any, Callable, Sequence

from riapc.experiments.engines import Engine, Outcome, make_engine, run_one
from riapc.experiments.scenario import Scenario
from riapc.model import trajectory

__all__ = ["EngineSpec", "Job", "Workers", "run_batch"]

#: How often the parent passes on progress while it waits for a task to end [s].
POLL_S = 0.1

#: Work that follows a run: ``(function, args, done)``; ``function(*args)`` runs on a worker (both
#: picklable) or, in a serial batch, here; ``done(value)`` is called in this process with its value.
Job = tuple[Callable[..., Any], tuple[Any, ...], Callable[[Any], None]]


@dataclasses.dataclass(frozen=True)
class EngineSpec:
    """How to build the engine (in this process or in a worker)."""

    name: str
    """``"library"`` or ``"fmu"``."""
    fmus: tuple[str, str] | None = None
    """The FMU files of the ``"fmu"`` engine."""

    def make(self) -> Engine:
        """A new engine."""
        return make_engine(self.name, None if self.fmus is None else (Path(self.fmus[0]), Path(self.fmus[1])))


class Workers:
    """``count`` worker processes (spawned now), for one :func:`run_batch`.

    A caller may start them before its own setup; ``riapc run`` does not: started while it computes
    the references, their imports competed with it for the cores and the job was no faster
    (measured, docs/cache.md).

    :func:`run_batch` closes them (joined when the batch ended, terminated on an error or Ctrl-C);
    a caller that does not get that far calls :meth:`terminate`.
    """

    def __init__(self, count: int) -> None:
        ctx = mp.get_context("spawn")
        self.count = int(count)
        self.messages = ctx.Queue()
        self.pool = ctx.Pool(processes=self.count, initializer=_init_worker, initargs=(self.messages,))

    def close(self) -> None:
        """Let the workers exit normally (their engines are closed: FMU instances freed) and wait for them."""
        self.pool.close()
        self.pool.join()
        self.messages.close()

    def terminate(self) -> None:
        """Stop every worker now."""
        self.pool.terminate()
        self.pool.join()
        self.messages.close()


def run_batch(
    items: Sequence[tuple[Scenario, str]],
    engine: EngineSpec,
    on_result: Callable[[int, Outcome], Sequence[Job] | None],
    jobs: int = 1,
    on_progress: Callable[[int, int], None] | None = None,
    workers: Workers | None = None,
    each: Callable[[int, Outcome], None] | None = None,
) -> None:
    """Run every ``(scenario, controller)`` of ``items``, and the jobs that their results ask for.

    Parameters
    ----------
    items : sequence of (Scenario, str)
    engine : EngineSpec
    on_result : callable
        ``on_result(i, outcome)`` in this process as each run ends (in the order they end); it may
        return :data:`Job` s, run before the runs not yet started.
    jobs : int
        Worker processes (>= 1); 1 (or a single item) runs everything here, one after the other.
    on_progress : callable, optional
        ``on_progress(i, done_steps)`` in this process while run ``i`` goes on.
    workers : Workers, optional
        Workers started before (then ``jobs`` is not read); closed here.
    each : callable, optional
        ``each(i, outcome)`` where run ``i`` ran, before ``on_result`` (picklable: e.g. writing the
        run's CSV on its worker, so that this process is free to hand out the next task).

    Raises
    ------
    RiapcError
        A run that could not be set up (the workers are terminated first).
    KeyboardInterrupt
        Ctrl-C: every worker is terminated, no further ``on_result``.
    """
    if workers is None and (jobs <= 1 or len(items) <= 1):
        _serial(items, engine, on_result, on_progress, each)
        return
    try:
        if workers is None:
            workers = Workers(min(int(jobs), len(items)))
        _parallel(items, engine, on_result, on_progress, workers, each)
    except BaseException:
        if workers is not None:
            workers.terminate()
        raise
    workers.close()


def _serial(items: Sequence[tuple[Scenario, str]], engine: EngineSpec,
            on_result: Callable[[int, Outcome], Sequence[Job] | None],
            on_progress: Callable[[int, int], None] | None, each: Callable[[int, Outcome], None] | None) -> None:
    eng = engine.make()
    try:
        for i, (sc, name) in enumerate(items):
            progress = None if on_progress is None else (lambda done, total, i=i: on_progress(i, done))
            outcome = run_one(eng, sc, name, progress)
            if each is not None:
                each(i, outcome)
            for fn, args, done in on_result(i, outcome) or ():
                done(fn(*args))
    finally:
        eng.close()


def _parallel(items: Sequence[tuple[Scenario, str]], engine: EngineSpec,
              on_result: Callable[[int, Outcome], Sequence[Job] | None],
              on_progress: Callable[[int, int], None] | None, workers: Workers,
              each: Callable[[int, Outcome], None] | None) -> None:
    defaults = trajectory.computed_defaults()  # pickled with each scenario: a shared reference goes once
    report = on_progress is not None
    runs = collections.deque(range(len(items)))
    follow: collections.deque[Job] = collections.deque()
    ended: queue_mod.Queue[tuple[int, bool, Any]] = queue_mod.Queue()  # (task, ok, value) from the pool's thread
    tasks: dict[int, tuple[int | None, Callable[[Any], None] | None]] = {}  # task -> (run index, or the job's done)
    count = 0

    def submit(fn: Callable[..., Any], args: tuple[Any, ...], what: tuple[int | None, Callable[[Any], None] | None]) -> None:
        nonlocal count
        task, count = count, count + 1
        tasks[task] = what
        workers.pool.apply_async(fn, args, callback=lambda v: ended.put((task, True, v)),
                                 error_callback=lambda e: ended.put((task, False, e)))

    while runs or follow or tasks:
        while len(tasks) < workers.count and (follow or runs):
            if follow:  # what ended runs asked for comes before the runs not yet started
                fn, args, done = follow.popleft()
                submit(_call, (fn, args), (None, done))
            else:
                i = runs.popleft()
                submit(_work, (i, *items[i], engine, defaults, report, each), (i, None))
        try:
            task, ok, value = ended.get(timeout=POLL_S)
        except queue_mod.Empty:
            _drain(workers.messages, on_progress)
            continue
        if not ok:
            raise value  # a worker's exception, here
        i, done = tasks.pop(task)
        _drain(workers.messages, on_progress)
        if done is not None:
            done(value)
        else:
            follow.extend(on_result(i, value) or ())  # type: ignore[arg-type]


def _drain(messages: Any, on_progress: Callable[[int, int], None] | None) -> None:
    """Pass on the progress messages that are there."""
    if on_progress is None:
        return
    try:
        while True:
            i, done = messages.get_nowait()
            on_progress(i, done)
    except queue_mod.Empty:
        pass


# ------------------------------------------------------------------ worker side
_WORKER: dict[str, Any] = {}


def _init_worker(messages: Any) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _WORKER.update(messages=messages)


def _engine(spec: EngineSpec) -> Engine:
    """This worker's engine for ``spec`` (made at its first run; kept for the next)."""
    if _WORKER.get("spec") != spec:
        if "engine" in _WORKER:
            _WORKER.pop("engine").close()
        eng = spec.make()
        _WORKER.update(spec=spec, engine=eng)
        Finalize(eng, eng.close, exitpriority=10)  # closed when the worker exits normally
    return _WORKER["engine"]


def _work(i: int, sc: Scenario, name: str, spec: EngineSpec, defaults: dict[Any, Any], report: bool,
          each: Callable[[int, Outcome], None] | None) -> Outcome:
    trajectory.prime_defaults(defaults)  # the parent's built-in references: no IK solved again
    messages = _WORKER["messages"]
    progress = (lambda done, total: messages.put((i, done))) if report else None
    outcome = run_one(_engine(spec), sc, name, progress)
    if each is not None:
        each(i, outcome)
    return outcome


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(*args)
