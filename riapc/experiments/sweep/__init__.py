"""``riapc sweep``: Monte Carlo robustness campaigns (payload, parameter errors, disturbances) on Dask.

The modules, in the order of a sweep:

:mod:`~riapc.experiments.sweep.spec`
    the sweep file (TOML) -> :class:`SweepSpec` (format in that module's docstring), with
    :mod:`~riapc.experiments.sweep.distributions` (``[distributions]``, per base scenario too) and
    :mod:`~riapc.experiments.sweep.grids` (``[axes]`` or ``[[grid]]`` blocks -> labelled variants);
:mod:`~riapc.experiments.sweep.sampling`
    sample ``i`` -> the true plant's deviations -> the sample's scenario (reproducible from
    ``(seed, i)`` only);
:mod:`~riapc.experiments.sweep.worker`
    one (sample, controller) task on a Dask worker, through the experiment engine
    (:mod:`riapc.experiments.engines`);
:mod:`~riapc.experiments.sweep.store`
    the SQLite results database (one commit per row; resume);
:mod:`~riapc.experiments.sweep.outputs`
    ``results.csv``, ``sweep_summary.json`` and the figures, from the database;
:mod:`~riapc.experiments.sweep.cluster`, :mod:`~riapc.experiments.sweep.driver`
    the Dask client and :func:`run_sweep` / :func:`main` (the CLI);
:mod:`~riapc.experiments.sweep.bench`
    sweep throughput.

Nothing here is scenario-specific: the physics comes from the scenario file, the deviations from
the sweep file.  This package's public API is what it exports here.
"""

from riapc.experiments.sweep.bench import bench_sweep
from riapc.experiments.sweep.driver import main, run_sweep
from riapc.experiments.sweep.outputs import summarize
from riapc.experiments.sweep.sampling import apply_sample, sample_parameters
from riapc.experiments.sweep.spec import KEYS, Distribution, SweepError, SweepSpec, from_dict, load_sweep
from riapc.experiments.sweep.store import DB_NAME, STATUSES, read_results
from riapc.experiments.sweep.worker import run_task, worker_cache

__all__ = [
    "SweepError",
    "Distribution",
    "SweepSpec",
    "KEYS",
    "DB_NAME",
    "STATUSES",
    "load_sweep",
    "from_dict",
    "sample_parameters",
    "apply_sample",
    "run_task",
    "worker_cache",
    "run_sweep",
    "summarize",
    "read_results",
    "bench_sweep",
    "main",
]
