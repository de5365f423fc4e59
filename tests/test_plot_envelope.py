"""Issue 22 item 1: the figures draw each long line through its M4 envelope (:func:`riapc.report.plots.envelope`):
per run of samples its first, last, minimum and maximum, in their order, so that the line keeps every
extreme at the figure's resolution while matplotlib (and its ``loc="best"`` legend) gets a few
thousand vertices instead of 23,500."""

from __future__ import annotations

import numpy as np
import pytest

from riapc.report.plots import envelope


@pytest.mark.parametrize("n, buckets", [(23_501, 2200), (10_000, 7), (1_003, 250), (999, 3)])
def test_the_envelope_keeps_each_runs_first_last_and_extremes_in_order(n: int, buckets: int) -> None:
    rng = np.random.default_rng(n)
    x = 0.001 * np.arange(n)
    y = np.cumsum(rng.standard_normal(n))
    xe, ye = envelope(x, y, buckets)
    m = -(-n // buckets)
    keep = np.flatnonzero(np.isin(x, xe))
    assert np.array_equal(xe, x[keep]) and np.array_equal(ye, y[keep])  # samples of the line, in order, unchanged
    assert xe.size <= 4 * (-(-n // m)) + 1 < n
    assert keep[0] == 0 and keep[-1] == n - 1
    for start in range(0, n, m):  # every run's extremes are kept, so the drawn range of each run is the line's
        run = y[start:start + m]
        inside = ye[(keep >= start) & (keep < start + m)]
        assert inside.min() == run.min() and inside.max() == run.max()
    assert ye.min() == y.min() and ye.max() == y.max()


def test_a_short_or_non_finite_line_is_drawn_as_it_is() -> None:
    x = np.arange(100.0)
    y = np.sin(x)
    assert envelope(x, y, 50)[1] is y  # 2 samples per run: nothing to leave out
    y2 = y.copy()
    y2[40] = np.nan  # matplotlib breaks the line at a NaN: the envelope would draw across it
    assert envelope(x, y2, 5)[1] is y2


def test_x_not_uniformly_spaced_is_drawn_as_it_is() -> None:
    """Runs are cut by sample count: only for uniformly spaced x are they equal spans of x (the columns).
    riapc's traces are: ``t0 + h * arange(N)`` (riapc/sim/simulate.py), whose rounding (~N eps |t|) is
    far below the half a run (0.5 * span / buckets) that the check allows."""
    n, buckets = 10_000, 100
    y = np.cumsum(np.random.default_rng(1).standard_normal(n))
    trace_t = 4.75 + 0.001 * np.arange(n)
    assert envelope(trace_t, y, buckets)[1].size < n  # riapc's time axis: reduced
    dense_then_sparse = np.concatenate((np.linspace(0.0, 1.0, n // 2, endpoint=False), np.linspace(1.0, 100.0, n // 2)))
    for x in (np.arange(n) ** 2.0, dense_then_sparse):
        xe, ye = envelope(x, y, buckets)
        assert xe is x and ye is y  # equal counts would be unequal spans: a run's extremes in the wrong column
    jitter = trace_t + 0.4 * (trace_t[-1] - trace_t[0]) / buckets * np.sin(np.arange(n))  # within half a run
    assert envelope(np.sort(jitter), y, buckets)[1].size < n
