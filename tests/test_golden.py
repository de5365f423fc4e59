"""Golden closed-loop traces: the whole chain (reference, linearisation, gains, LP, robust term,
plant) must reproduce a stored run.  Regenerate with ``python tests/make_golden.py`` only when a
change of behaviour is intended, and say so in the commit."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_golden  # noqa: E402


@pytest.mark.parametrize("name", make_golden.CONTROLLERS)
def test_matches_golden_trace(name):
    gold = np.load(make_golden.HERE / f"nominal_{name}.npz")
    tr = make_golden.trace(name)
    assert np.array_equal(tr.t, gold["t"])
    # Tolerances: the run is deterministic on one machine (bit-identical); across BLAS builds the
    # DARE/Newton path may differ in the last bits, amplified by the loop to well below these.
    assert np.allclose(tr.q, gold["q"], rtol=0, atol=1e-9)
    assert np.allclose(tr.tau, gold["tau"], rtol=0, atol=1e-6)
    assert np.allclose(tr.alpha, gold["alpha"], rtol=0, atol=1e-7)
    assert np.allclose(tr.rho, gold["rho"], rtol=0, atol=1e-6)
    if name != "lq_robust":
        assert gold["alpha"].max() > 0.3  # the trace exercises the interpolation
    if name != "iapc":
        assert gold["rho"].max() > 1.0  # and the adaptation
