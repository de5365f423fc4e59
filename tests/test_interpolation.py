"""The closed-form alpha against scipy's HiGHS LP on random instances."""

import numpy as np
import pytest
from scipy.optimize import linprog

import numerics

from riapc.control.interpolation import constraint_rows, solve_alpha

HIGHS_TOL = 1e-7  # HiGHS's documented default primal and dual feasibility tolerance (linprog method="highs")


def highs_accuracy(lp, A, b) -> float:
    """How far HiGHS's optimal value may lie from the exact optimum of min c.x, A x <= b, bounds.

    HiGHS's point is optimal for rows perturbed by at most HIGHS_TOL times their size (primal) and
    costs by HIGHS_TOL (dual); by LP sensitivity the value moves by at most sum_r |lambda_r| delta_r
    + HIGHS_TOL (|x| + the bounds' multipliers).  The closed form is exact up to rounding (far below).
    """
    size = 1.0 + np.abs(b) + np.abs(A).sum(axis=1)
    bounds = np.abs(lp.lower.marginals).sum() + np.abs(lp.upper.marginals).sum()
    return HIGHS_TOL * (float(np.abs(lp.ineqlin.marginals) @ size) + float(np.abs(lp.x).sum()) + 2 * bounds + 1.0)


def test_exact_small_cases():
    # alpha >= 0.25 (row -4a <= -1), alpha <= 0.5
    r = solve_alpha(np.array([-4.0, 2.0]), np.array([-1.0, 1.0]))
    assert r.alpha == 0.25 and r.feasible
    r = solve_alpha(np.array([1.0]), np.array([5.0]))
    assert r.alpha == 0.0 and r.feasible
    r = solve_alpha(np.array([0.0]), np.array([-1.0]))  # a flat violated row
    assert not r.feasible


def test_against_linprog_1000_instances():
    rng = np.random.default_rng(42)
    infeasible = feasible = 0
    for trial in range(1200):
        m = int(rng.integers(1, 40))
        d = rng.normal(size=m)
        d[rng.random(m) < 0.15] = 0.0  # rows with zero coefficient included
        e = rng.normal(size=m) + rng.uniform(0, 2.0)
        res = solve_alpha(d, e)
        lp = linprog(c=[1.0], A_ub=d[:, None], b_ub=e, bounds=[(0.0, 1.0)], method="highs")
        if lp.status == 0:
            feasible += 1
            assert res.feasible, trial
            # min alpha: the value is alpha itself, so HiGHS's value accuracy bounds the difference
            assert res.alpha == pytest.approx(lp.x[0], abs=highs_accuracy(lp, d[:, None], e)), trial
        else:
            infeasible += 1
            assert lp.status == 2 and not res.feasible, trial
            assert 0.0 <= res.alpha <= 1.0
    assert feasible > 300 and infeasible > 100


def test_fallback_minimises_largest_normalised_violation():
    rng = np.random.default_rng(7)
    for _ in range(200):
        m = 12
        d = rng.normal(size=m)
        e = rng.normal(size=m) - 1.0
        s = rng.uniform(0.5, 2.0, size=m)
        res = solve_alpha(d, e, s)
        if res.feasible:
            continue
        grid = np.linspace(0, 1, 20001)
        f = np.max((d[:, None] * grid - e[:, None]) / s[:, None], axis=0)
        # the grid's minimum is >= the true one; both sides' rounding: gamma(3) of (|d| + |e|) / s per row
        assert res.violation <= f.min() + 2 * numerics.gamma(3) * np.max((np.abs(d) + np.abs(e)) / s)
        assert res.violation > 0


def test_constraint_rows_signs():
    # One joint, j = 0 only for torque; one position row at j = 1.
    tau_n = np.array([[10.0]]); u_lq = np.array([[-30.0]]); u_ml = np.array([[-5.0]])
    q_lq = np.array([[0.2]]); q_ml = np.array([[0.1]])
    d, e, s = constraint_rows(tau_n, u_lq, u_ml, q_lq, q_ml, np.array([36.0]), np.array([0.4]))
    # tau(alpha) = 10 + 30 - 25 alpha must be <= 36  ->  alpha >= 4/25
    r = solve_alpha(d, e, s)
    assert r.feasible and r.alpha == pytest.approx(4 / 25, rel=numerics.gamma(4))  # a ratio of two rounded sums
    tau = tau_n[0, 0] - ((1 - r.alpha) * u_lq[0, 0] + r.alpha * u_ml[0, 0])
    assert tau == pytest.approx(36.0, rel=0, abs=numerics.gamma(4) * 45.0)  # 4 roundings of terms below 45 Nm
