"""Golden closed-loop traces: the whole chain (reference, linearisation, gains, LP, robust term,
plant) must reproduce a stored run.  Regenerate with ``python tests/make_golden.py`` only when a
change of behaviour is intended, and say so in the commit."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_golden  # noqa: E402
import numerics  # noqa: E402


def _spread_runs(name, monkeypatch):
    """The golden run redone as another machine may do it: (a) every measurement perturbed by gamma(2n)
    relative (its rounding per step), (b) the one exact DARE by the native SDA instead of scipy's QZ
    (another kernel's QZ answer is another solution within the DARE's perturbation bound)."""
    from riapc import _native
    from riapc.control import riccati

    runs = [make_golden.trace(name, wrap=lambda c: numerics.PerturbedInputs(c, numerics.gamma(12)))]
    with monkeypatch.context() as m:
        m.setattr(riccati, "solve_dare", lambda A, B, Q, R: (lambda X: 0.5 * (X + X.T))(
            _native.sda_dare(A, B, np.ascontiguousarray(np.diag(Q)), np.ascontiguousarray(np.diag(R)))))
        runs.append(make_golden.trace(name))
    return runs


@pytest.mark.parametrize("name", make_golden.CONTROLLERS)
def test_matches_golden_trace(name, monkeypatch):
    gold = np.load(make_golden.HERE / f"nominal_{name}.npz")
    tr = make_golden.trace(name)
    assert np.array_equal(tr.t, gold["t"])
    # Tolerances: bit-identical on the machine that wrote the file; elsewhere within 2n times what
    # rounding per step and another valid first DARE grow to along this very run (tests/numerics.py)
    others = _spread_runs(name, monkeypatch)
    for key in ("q", "tau", "alpha", "rho"):
        worst = max(others, key=lambda o: numerics.rounding_spread(getattr(o, key), getattr(tr, key)))
        numerics.assert_within_rounding(key, gold[key], getattr(tr, key), getattr(worst, key), 6)
    if name != "lq_robust":
        assert gold["alpha"].max() > 0.3  # the trace exercises the interpolation
    if name != "iapc":
        assert gold["rho"].max() > 1.0  # and the adaptation
