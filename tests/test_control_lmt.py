"""LT and LMT (issue 14): the tail, its cost, and the exact two-variable LP / QP against HiGHS.

The solver is checked against ``scipy.optimize.linprog(method="highs")`` on thousands of random
instances of every kind the controller can produce (feasible, infeasible, flat rows, parallel rows,
a single feasible point, many rows through one vertex); the QP against an independent O(m^2)
enumeration and SLSQP; the tail against the previous step's predictions; the cost matrices
against long explicit sums.  ``lmt_closed_loop`` is the reference integration of these functions
into a control step (how ``Controller.step`` should call them).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linprog, minimize

import numerics

from riapc.control import interpolation, lp2, riccati
from riapc.control import tail as tl

try:
    import hypothesis
    from hypothesis import given, settings, strategies as st
    from hypothesis.extra import numpy as hnp
except ImportError:  # pragma: no cover - the test extra must provide it
    hypothesis = None


# ----------------------------------------------------------------------------- references
HIGHS_TOL = 1e-7  # HiGHS's documented default primal and dual feasibility tolerance (linprog method="highs")


def highs_accuracy(res, A, b) -> float:
    """How far HiGHS's optimal value may lie from the exact optimum of min c.x, A x <= b.

    HiGHS's point is optimal for rows perturbed by at most HIGHS_TOL times their size (primal) and
    costs by HIGHS_TOL (dual); by LP sensitivity the value moves by at most sum_r |lambda_r| delta_r
    + HIGHS_TOL sum_j |x_j|.  The closed forms compared with it are exact up to rounding (far below).
    """
    size = 1.0 + np.abs(b) + np.abs(A).sum(axis=1)
    return HIGHS_TOL * (float(np.abs(res.ineqlin.marginals) @ size) + float(np.abs(res.x).sum()) + 1.0)


def highs_rows_tol(D, e) -> float:
    """The largest violation HiGHS's primal tolerance lets pass as feasible (the rows' size times it)."""
    return HIGHS_TOL * float(np.max(1.0 + np.abs(e) + np.abs(D).sum(axis=0)))


def own_rows_tol(D, e) -> np.ndarray:
    """Per row: lp2's row tolerance (RTOL times the row's size) plus the rounding of y.D - e (gamma(3))."""
    return (lp2.RTOL + numerics.gamma(3)) * (np.abs(e) + np.abs(D).sum(axis=0))


def alpha_tol(D, e, d, alpha) -> float:
    """How far lp2's minimum weight may lie from LM's closed form on the same rows (d: LM's column).

    Both end on the binding row r (the one through alpha): its ratio e_r / d_r costs a few roundings in
    each (gamma(8) of alpha and 1); lp2 widens every row by RTOL times its size only where the exact
    polygon is empty (a marginal instance, possible on another CPU), moving alpha by at most
    RTOL (|e_r| + |D_r|_1) / |d_r|.
    """
    live = d != 0.0
    if not live.any():
        return numerics.gamma(8)
    r = np.flatnonzero(live)[np.argmin(np.abs(d[live] * alpha - e[live]))]
    return numerics.gamma(8) * (1.0 + alpha) + lp2.RTOL * (abs(e[r]) + np.abs(D[:, r]).sum()) / abs(d[r])


def violation_tol(D, e, s) -> float:
    """Rounding of a least violation max_r (D_r.y - e_r) / s_r (y in the triangle): gamma(8) of the rows' size."""
    return numerics.gamma(8) * (1.0 + float(np.max((np.abs(D).sum(axis=0) + np.abs(e)) / s)))


def highs_lp(D, e, q=(1.0, 1.0)):
    """min q.y s.t. D^T y <= e, y >= 0, y1 + y2 <= 1 by HiGHS: (status, value, its accuracy)."""
    A = np.vstack([D.T, [[1.0, 1.0]]])
    b = np.concatenate([e, [1.0]])
    res = linprog(list(q), A_ub=A, b_ub=b, bounds=[(0.0, None)] * 2, method="highs")
    if res.status != 0:
        return res.status, None, None
    return res.status, res.fun, highs_accuracy(res, A, b)


def highs_least_violation(D, e, s):
    """min over the triangle of max_r (D_r.y - e_r)/s_r over the rows with D_r != 0, by HiGHS: (value, accuracy)."""
    live = np.any(D != 0.0, axis=0)
    A = np.hstack([(D[:, live] / s[live]).T, -np.ones((int(live.sum()), 1))])
    A = np.vstack([A, [[1.0, 1.0, 0.0]]])
    b = np.concatenate([e[live] / s[live], [1.0]])
    res = linprog([0.0, 0.0, 1.0], A_ub=A, b_ub=b, bounds=[(0.0, None), (0.0, None), (None, None)], method="highs")
    assert res.status == 0
    return res.fun, highs_accuracy(res, A, b)


def max_violation(D, e, s, y1, y2):
    live = np.any(D != 0.0, axis=0)
    if not live.any():
        return -np.inf
    return float(np.max((D[0, live] * y1 + D[1, live] * y2 - e[live]) / s[live]))


def enumerate_qp(D, e, M, q):
    """Independent O(m^2) reference: the minimum of q.y + y^T M y over every candidate point.

    Candidates: the origin, and on every line (rows and triangle) the 1-D minimiser clipped to the
    line's feasible segment, the segment computed against every other half-plane.
    """
    G = np.hstack([D, [[-1.0, 0.0, 1.0], [0.0, -1.0, 1.0]]])
    c = np.concatenate([e, [0.0, 0.0, 1.0]])
    tol = lp2.RTOL * (np.abs(c) + np.abs(G).sum(axis=0))  # lp2's own row tolerance: both search one widened polygon

    def f(y):
        return q @ y + y @ M @ y

    best = np.inf
    if np.all(G.T @ np.zeros(2) <= c + tol):
        best = 0.0
    for i in range(c.size):
        g = G[:, i]
        gg = g @ g
        if gg == 0.0:
            continue
        p = c[i] * g / gg
        d = np.array([-g[1], g[0]]) / np.sqrt(gg)
        a = G.T @ d
        # a_j = g_j.d, d rounded from a normalisation: |error| <= gamma(4) |g_j|_1 |d|_inf; below it, parallel
        par = numerics.gamma(4) * np.abs(G).sum(axis=0)
        sl = c + tol - G.T @ p
        if np.any((np.abs(a) <= par) & (sl < 0.0)):
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = sl / a
        hi = np.min(ratio[a > par], initial=np.inf)
        lo = np.max(ratio[a < -par], initial=-np.inf)
        if lo > hi:
            continue
        aa, bb = d @ M @ d, 2 * p @ M @ d + q @ d
        cands = [lo, hi] + ([-bb / (2 * aa)] if aa > 0 else [])
        for t in cands:
            t = min(max(t, lo), hi)
            best = min(best, f(p + t * d))
    return best


def random_instance(rng, kind):
    """(D, e, s) of one kind: general, flat, parallel, point, vertex, sparse."""
    m = int(rng.integers(1, 50))
    D = rng.normal(size=(2, m))
    e = rng.normal(size=m) + rng.uniform(0.0, 2.0)
    if kind == "flat":
        D[:, rng.random(m) < 0.3] = 0.0
        D[0, rng.random(m) < 0.2] = 0.0
        D[1, rng.random(m) < 0.2] = 0.0
    elif kind == "parallel":
        k = int(rng.integers(1, m + 1))
        src = rng.integers(0, m, size=k)
        D = np.hstack([D, D[:, src] * rng.choice([-2.0, -1.0, 0.5, 1.0, 3.0], size=k)])
        e = np.concatenate([e, np.abs(rng.normal(size=k)) + 0.5])
    elif kind in ("point", "vertex"):
        y = rng.integers(0, 9, size=2) / 16.0  # exact binary fractions inside the triangle
        normals = rng.integers(-4, 5, size=(2, 12)).astype(float)
        if kind == "point":  # three normals that positively span the plane: the feasible set is {y}
            normals[:, :3] = [[1.0, 0.0, -1.0], [0.0, 1.0, -1.0]]
        D = np.hstack([normals, D])
        e = np.concatenate([normals.T @ y, np.abs(e) + D[:, 12:].T @ y])  # the random rows pass y with slack
    elif kind == "sparse":
        e = np.abs(e)
        bad = rng.random(m) < 0.2
        e[bad] = -rng.uniform(0.0, 0.5, size=int(bad.sum()))
    s = rng.uniform(0.5, 2.0, size=e.size)
    return D, e, s


# ----------------------------------------------------------------------------- solver vs HiGHS
KINDS = ("general", "flat", "parallel", "point", "vertex", "sparse")


@pytest.mark.parametrize("kind", KINDS)
def test_lp_against_highs_random(kind):
    rng = np.random.default_rng(sum(map(ord, kind)))
    counts = {"feasible": 0, "infeasible": 0}
    for trial in range(700):
        D, e, s = random_instance(rng, kind)
        res = lp2.solve_weights(D, e, s)
        assert res.lam_lq >= 0 and res.lam_ml >= 0 and res.lam_tail >= 0
        # lam_lq = 1 - y1 - y2 (2 roundings), summed back (2 more), all in [0,1]: at most 4u = 2 ulp of 1 < 1e-15
        assert res.lam_lq + res.lam_ml + res.lam_tail == pytest.approx(1.0, abs=1e-15)
        status, value, acc = highs_lp(D, e)
        if status == 0 and res.feasible:
            counts["feasible"] += 1
            assert res.lam_ml + res.lam_tail == pytest.approx(value, abs=acc), (kind, trial)  # HiGHS's accuracy
            y = np.array([res.lam_ml, res.lam_tail])
            assert np.all(y @ D - e <= own_rows_tol(D, e))  # lp2's row tolerance + rounding
        elif status == 2 and not res.feasible:
            counts["infeasible"] += 1
            if np.any(D != 0.0):
                t = max_violation(D, e, s, res.lam_ml, res.lam_tail)
                v, acc = highs_least_violation(D, e, s)
                assert t == pytest.approx(v, abs=acc), (kind, trial)  # HiGHS's accuracy
                assert t > 0.0 or np.any((D == 0.0).all(axis=0) & (e < 0.0))
        else:  # statuses may differ only within HiGHS's feasibility tolerance (scaled by the rows)
            assert status in (0, 2), status
            assert np.any(D != 0.0)
            v, acc = highs_least_violation(D, e, np.ones_like(e))
            assert v <= highs_rows_tol(D, e) + acc, (kind, trial, status, res)
    if kind in ("point", "vertex"):
        assert counts["feasible"] > 600
    else:
        assert counts["feasible"] > 100 and counts["infeasible"] > 30, counts


def test_single_point_is_found_exactly():
    # y1 <= 0.25, y1 >= 0.25, y2 <= 0.5, y1 + y2 >= 0.75: the feasible set is {(0.25, 0.5)}.
    D = np.array([[1.0, -1.0, 0.0, -1.0], [0.0, 0.0, 1.0, -1.0]])
    e = np.array([0.25, -0.25, 0.5, -0.75])
    res = lp2.solve_weights(D, e)
    # lp2 widens row r by RTOL (|e_r| + |D_r|_1): y1 within 1.25 RTOL of 0.25, y2 within 4 RTOL of 0.5
    assert res.feasible and (res.lam_ml, res.lam_tail) == pytest.approx((0.25, 0.5), abs=4 * lp2.RTOL)
    res = lp2.solve_weights(D, e + np.array([0, 0, 0, -1e-6]))  # now empty
    assert not res.feasible and res.violation > 0


def test_flat_rows_like_lm():
    D = np.zeros((2, 3))
    assert lp2.solve_weights(D, np.array([1.0, 0.0, 2.0])).feasible
    res = lp2.solve_weights(D, np.array([1.0, -1e-300, 2.0]))
    assert not res.feasible and (res.lam_ml, res.lam_tail) == (0.0, 0.0)
    assert not interpolation.solve_alpha(D[0], np.array([1.0, -1e-300, 2.0])).feasible


def test_seidel_phase_alone_is_exact(monkeypatch):
    """With no greedy re-solve, the random-order (Seidel) rule alone gives the same optimum."""
    monkeypatch.setattr(lp2, "GREEDY_ROUNDS", 0)
    rng = np.random.default_rng(5)
    n_feasible = 0
    for _ in range(600):
        D, e, s = random_instance(rng, "general")
        res = lp2.solve_weights(D, e, s)
        status, value, acc = highs_lp(D, e)
        if status == 0 and res.feasible:
            n_feasible += 1
            assert res.lam_ml + res.lam_tail == pytest.approx(value, abs=acc)  # HiGHS's accuracy
        elif status == 2:
            assert not res.feasible
            t = max_violation(D, e, s, res.lam_ml, res.lam_tail)
            v, acc = highs_least_violation(D, e, s)
            assert t == pytest.approx(v, abs=acc)  # HiGHS's accuracy
    assert n_feasible > 100


def test_lp_with_any_linear_objective():
    rng = np.random.default_rng(11)
    for _ in range(400):
        D, e, s = random_instance(rng, "general")
        q = rng.normal(size=2)
        res = lp2.solve_weights(D, e, s, q=q)
        status, value, acc = highs_lp(D, e, q)
        if status == 0 and res.feasible:
            assert res.objective == pytest.approx(value, abs=acc)  # HiGHS's accuracy


def test_qp_against_enumeration_and_slsqp():
    rng = np.random.default_rng(3)
    checked = 0
    for trial in range(800):
        D, e, s = random_instance(rng, ("general", "parallel", "sparse")[trial % 3])
        L = rng.normal(size=(2, 2)) * rng.choice([0.0, 1.0, 10.0])
        M = L @ L.T
        if trial % 5 == 0:
            M = np.outer(L[0], L[0])  # singular
        q = np.abs(rng.normal(size=2)) * rng.choice([0.0, 1.0])
        res = lp2.solve_weights(D, e, s, M=M, q=q)
        if not res.feasible:
            # infeasible for HiGHS too, or feasible only within its tolerance (scaled by the rows)
            assert highs_lp(D, e)[0] == 2 or np.subtract(*highs_least_violation(D, e, np.ones_like(e))) <= highs_rows_tol(D, e)
            continue
        checked += 1
        ref = enumerate_qp(D, e, M, q)
        # Two exact minimisers over one polygon: they differ by the rounding of their vertex and 1-D
        # formulas (gamma(8)) times a vertex's conditioning 1/sin(angle); 1e-10 needs rows within 1e-5 rad
        # of parallel to be reached, 6 orders above what two CPUs' rounding can change.
        assert res.objective == pytest.approx(ref, rel=1e-10, abs=1e-9), trial
        if trial % 8 == 0:  # SLSQP from the solution's neighbourhood and from the centroid
            cons = [{"type": "ineq", "fun": lambda y: e - D.T @ y}, {"type": "ineq", "fun": lambda y: 1 - y.sum()}]
            f = lambda y: q @ y + y @ M @ y
            best = min(
                minimize(f, y0, method="SLSQP", bounds=[(0, 1)] * 2, constraints=cons, options={"ftol": 1e-14}).fun
                for y0 in (np.array([1 / 3, 1 / 3]), np.array([res.lam_ml, res.lam_tail]) + 0.01)
            )
            # SLSQP has no feasibility tolerance to set: its point may violate a row by ~its last step's
            # linearisation error and undercut the exact minimum by multiplier x violation; 1e-7 is
            # HiGHS's documented feasibility scale (HIGHS_TOL), 8 orders above rounding.
            assert res.objective <= best + HIGHS_TOL
    assert checked > 150


def test_qp_needs_nonnegative_q():
    with pytest.raises(lp2.RiapcError):
        lp2.solve_weights(np.ones((2, 1)), np.ones(1), M=np.eye(2), q=np.array([-1.0, 0.0]))


# ----------------------------------------------------------------------------- LM, LT and LMT agree
def puma_rows(seed=0, jump=0.2):
    """Rows of one PUMA-560 step after a position jump: D (2, m), e, s, and the pieces."""
    from riapc.control.linearize import Linearizer
    from riapc.control.settings import ControllerSettings
    from riapc.model import robots, trajectory

    rng = np.random.default_rng(seed)
    cs = ControllerSettings()
    model = robots.puma560()
    ref = trajectory.default_reference()
    k = ref.index(4.8)
    n, nc = model.nv, cs.horizon
    x = np.concatenate([rng.normal(scale=jump, size=n), rng.normal(scale=0.5, size=n)])
    A, B = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n))
    Linearizer(model, cs.sample_time).discrete(ref.q[k] + x[:n], ref.qd[k] + x[n:], ref.tau[k], A, B)
    V, W = np.diag(cs.state_weight), np.diag(cs.input_weight)
    Q = np.stack([V, cs.ml_state_factor * V])
    R = np.stack([W, cs.ml_input_factor * W])
    P = np.stack([riccati.solve_dare(A, B, Q[c], R[c]) for c in range(2)])
    K = riccati.lq_gain(np.stack([A, A]), np.stack([B, B]), P, R)
    Phi = np.stack([A, A]) - np.stack([B, B]) @ K
    z_prev = rng.normal(scale=0.1, size=(2, 2 * n))
    zt = tl.reanchor(z_prev, x, "ml")
    X, U = tl.predict(Phi, K, x, zt, nc)
    seq = tl.sequences(X, U, n)
    tau_max, dq_max = np.asarray(cs.tau_max), np.asarray(cs.dq_max)
    D, e, s = tl.lmt_rows(ref.tau[k : k + nc + 1], *seq, tau_max, dq_max)
    return dict(D=D, e=e, s=s, seq=seq, A=A, B=B, K=K, Phi=Phi, P=P, x=x, zt=zt, X=X, U=U,
                tau=ref.tau[k : k + nc + 1], tau_max=tau_max, dq_max=dq_max, V=np.asarray(cs.state_weight),
                W=np.asarray(cs.input_weight), n=n, nc=nc)


def test_lmt_rows_are_lm_rows_and_lt_rows_bitwise():
    r = puma_rows()
    u_lq, u_ml, u_t, q_lq, q_ml, q_t = r["seq"]
    d_lm, e_lm, s_lm = interpolation.constraint_rows(r["tau"], u_lq, u_ml, q_lq, q_ml, r["tau_max"], r["dq_max"])
    d_lt, e_lt, _ = interpolation.constraint_rows(r["tau"], u_lq, u_t, q_lq, q_t, r["tau_max"], r["dq_max"])
    assert r["D"].shape == (2, 2 * (r["nc"] + 1) * r["n"] + 2 * r["nc"] * r["n"])
    np.testing.assert_array_equal(r["D"][0], d_lm)
    np.testing.assert_array_equal(r["D"][1], d_lt)
    np.testing.assert_array_equal(r["e"], e_lm)
    np.testing.assert_array_equal(r["e"], e_lt)
    np.testing.assert_array_equal(r["s"], s_lm)
    # Preallocated output gives the same numbers.
    D2, e2 = np.empty_like(r["D"]), np.empty_like(r["e"])
    tl.lmt_rows(r["tau"], *r["seq"], r["tau_max"], r["dq_max"], out=(D2, e2))
    np.testing.assert_array_equal(D2, r["D"])
    np.testing.assert_array_equal(e2, r["e"])


@pytest.mark.parametrize("seed", range(40))
def test_lmt_with_tail_weight_zero_is_lm(seed):
    r = puma_rows(seed, jump=0.1 + 0.02 * seed)
    D, e, s = r["D"], r["e"], r["s"]
    lm = interpolation.solve_alpha(D[0], e, s)
    lt = interpolation.solve_alpha(D[1], e, s)
    lmt = lp2.solve_weights(D, e, s)
    # Forcing lambda_tail = 0 (the row lambda_tail <= 0) leaves LM's LP: the same alpha.
    Dz = np.hstack([D, [[0.0], [1.0]]])
    ez, sz = np.append(e, 0.0), np.append(s, 1.0)
    if lm.feasible:
        for M in (None, np.array([[2.0, 0.3], [0.3, 1.0]])):
            z = lp2.solve_weights(Dz, ez, sz, M=M)
            assert z.feasible and z.lam_tail == 0.0
            assert z.lam_ml == pytest.approx(lm.alpha, abs=alpha_tol(Dz, ez, Dz[0], lm.alpha))
        # LMT is feasible whenever LM or LT is, and never further from LQ.
        assert lmt.feasible and lmt.lam_ml + lmt.lam_tail <= lm.alpha + alpha_tol(D, e, D[0], lm.alpha)
    if lt.feasible:
        assert lmt.feasible and lmt.lam_ml + lmt.lam_tail <= lt.alpha + alpha_tol(D, e, D[1], lt.alpha)
    if not lmt.feasible:  # the triangle contains both segments: never a larger least violation
        assert not lm.feasible and not lt.feasible
        vt = violation_tol(D, e, s)
        assert lmt.violation <= lm.violation + vt and lmt.violation <= lt.violation + vt


def test_tail_equal_to_ml_makes_lmt_lm():
    r = puma_rows(1)
    D = np.vstack([r["D"][0], r["D"][0]])
    lm = interpolation.solve_alpha(D[0], r["e"], r["s"])
    lmt = lp2.solve_weights(D, r["e"], r["s"])
    assert lmt.feasible == lm.feasible
    if lm.feasible:
        assert lmt.lam_ml + lmt.lam_tail == pytest.approx(lm.alpha, abs=alpha_tol(D, r["e"], D[0], lm.alpha))


# ----------------------------------------------------------------------------- the tail
def test_reanchor_components_add_up_to_the_measured_state():
    rng = np.random.default_rng(0)
    x = rng.normal(size=12)
    prev = rng.normal(size=(2, 12))
    for mode, c in (("ml", 1), ("lq", 0)):
        z = tl.reanchor(prev, x, mode)
        size = np.abs(x) + np.abs(prev).sum(axis=0)
        # z_c = fl(x - z_other); adding z_other back: two roundings of at most u * size each
        assert np.all(np.abs(z.sum(axis=0) - x) <= numerics.gamma(2) * size)
        np.testing.assert_array_equal(z[1 - c], prev[1 - c])  # the other component keeps its plan
        # + the innovation: each side is x - a - b in two roundings, gamma(2) * size apart from it
        assert np.all(np.abs((z[c] - prev[c]) - (x - prev.sum(axis=0))) <= 2 * numerics.gamma(3) * size)
        first = tl.reanchor(None, x, mode)  # no previous plan: the ML (or LQ) solution itself
        np.testing.assert_array_equal(first[c], x)
        np.testing.assert_array_equal(first[1 - c], 0.0)
        buf = prev.copy()
        np.testing.assert_array_equal(tl.reanchor(buf, x, mode, out=buf), z)
    with pytest.raises(lp2.RiapcError):
        tl.reanchor(prev, x, "alpha")


def test_shifted_lm_plan_is_the_previous_prediction():
    """No innovation, fixed model: the tail's torques are the previous plan's, shifted by one sample.

    Its last element (j = n_c) is the previous plan's j = n_c + 1, the two component laws closing it:
    -(1-alpha) K_LQ Phi_LQ^(n_c+1) x - alpha K_ML Phi_ML^(n_c+1) x.
    """
    r = puma_rows(2)
    Phi, K, x, nc, n = r["Phi"], r["K"], r["x"], r["nc"], r["n"]
    alpha = 0.37
    X, U = tl.predict(Phi, K, x, tl.reanchor(None, x), nc)
    u_prev = (1 - alpha) * U[:, 0, :, 0] + alpha * U[:, 1, :, 0]
    x_pred = (1 - alpha) * X[1, 0, :, 0] + alpha * X[1, 1, :, 0]  # x^(k|k-1)
    z = tl.advance(X[1], (1 - alpha, alpha, 0.0))
    terms = np.abs((1 - alpha) * X[1, 0, :, 0]) + np.abs(alpha * X[1, 1, :, 0])
    # the same two products, summed in another order: gamma(3) of the terms each
    assert np.all(np.abs(z.sum(axis=0) - x_pred) <= 2 * numerics.gamma(3) * terms)
    zt = tl.reanchor(z, x_pred, "ml")  # the measured state is the prediction: e = 0
    # e = x_pred - z_a - z_b is the rounding of that sum; z_b moves by it (and one more rounding)
    assert np.all(np.abs(zt - z) <= 3 * numerics.gamma(3) * terms)
    X2, U2 = tl.predict(Phi, K, x_pred, zt, nc)
    u_tail = tl.sequences(X2, U2, n)[2]
    # The same chain of j <= nc + 1 products with Phi (2n terms each) and one with K: its rounding is
    # bounded by gamma(2n (nc + 2) + n) times |K| |Phi|^j |x| (running error bound of a product chain).
    g = numerics.gamma(2 * n * (nc + 2) + n)
    chain = [np.abs(K[c]) @ np.linalg.matrix_power(np.abs(Phi[c]), j) @ np.abs(x) for c in (0, 1) for j in range(nc + 2)]
    bound = g * np.max(chain) * 4  # four such chains meet in each difference (two per side)
    assert np.abs(u_tail[:-1] - u_prev[1:]).max() <= bound
    Pl, Pm = np.linalg.matrix_power(Phi[0], nc + 1), np.linalg.matrix_power(Phi[1], nc + 1)
    last = (1 - alpha) * K[0] @ Pl @ x + alpha * K[1] @ Pm @ x
    assert np.abs(u_tail[-1] - last).max() <= bound
    # A single gain on the summed predicted state is *not* the shifted plan (a structural gap, not rounding):
    mix = ((1 - alpha) * K[0] + alpha * K[1]) @ (Pl * (1 - alpha) + Pm * alpha) @ x
    assert np.abs(mix - last).max() > 1e6 * bound


def test_tail_keeps_the_previous_plans_feasibility():
    """Recursive feasibility (fixed model, no innovation, tau_N shifted with the plan, rows checked
    one sample beyond the horizon at k-1): the pure tail satisfies every row at k, so LT is feasible
    where LM is not."""
    found = 0
    for seed in range(100):
        r = puma_rows(seed, jump=0.15)
        Phi, K, x, nc, n = r["Phi"], r["K"], r["x"], r["nc"], r["n"]
        # Plan at k-1 with one more sample of predictions (the row the tail inherits unchecked).
        X, U = tl.predict(Phi, K, x, tl.reanchor(None, x), nc + 1)
        seq = tl.sequences(X, U, n)
        tau_long = np.vstack([r["tau"], r["tau"][-1:]])
        D, e, s = tl.lmt_rows(tau_long, *seq, r["tau_max"], r["dq_max"])
        lm = interpolation.solve_alpha(D[0], e, s)
        if not lm.feasible or lm.alpha == 0.0:
            continue
        lam = (1 - lm.alpha, lm.alpha, 0.0)
        x_next = lam[0] * X[1, 0, :, 0] + lam[1] * X[1, 1, :, 0]
        zt = tl.reanchor(tl.advance(X[1], lam), x_next, "ml")
        X2, U2 = tl.predict(Phi, K, x_next, zt, nc)
        D2, e2, s2 = tl.lmt_rows(tau_long[1:], *tl.sequences(X2, U2, n), r["tau_max"], r["dq_max"])
        # lambda_tail = 1: <= 0 exactly (the plan is shifted); what is left is the rounding of the two
        # predictions' product chains (as above) in each row, relative to the row's terms
        rows_size = (np.abs(D2).sum(axis=0) + np.abs(e2)) / s2
        viol_tail = np.max((D2[1] - e2) / s2 - 4 * numerics.gamma(2 * n * (nc + 3) + n) * rows_size)
        assert viol_tail <= 0.0, seed
        assert interpolation.solve_alpha(D2[1], e2, s2).feasible
        assert lp2.solve_weights(D2, e2, s2).feasible
        found += 1
    assert found >= 10


def test_advance_is_the_plan_one_sample_ahead():
    r = puma_rows(3)
    Phi, x, zt, X = r["Phi"], r["x"], r["zt"], r["X"]
    lam = (0.2, 0.3, 0.5)
    xa = lam[0] * x + lam[2] * zt[0]
    xb = lam[1] * x + lam[2] * zt[1]
    z = tl.advance(X[1], lam)
    # Phi (l x + l_T z) against l Phi x + l_T Phi z: 2n-term products and 3 more roundings, both sides
    g = 2 * numerics.gamma(2 * x.size + 3)
    assert np.all(np.abs(z[0] - Phi[0] @ xa) <= g * np.abs(Phi[0]) @ (np.abs(lam[0] * x) + np.abs(lam[2] * zt[0])))
    assert np.all(np.abs(z[1] - Phi[1] @ xb) <= g * np.abs(Phi[1]) @ (np.abs(lam[1] * x) + np.abs(lam[2] * zt[1])))


# ----------------------------------------------------------------------------- the cost (1)
def small_system(rng, nx=4, nu=2):
    A = 0.97 * np.eye(nx) + 0.02 * rng.normal(size=(nx, nx))  # open-loop stable: replaying inputs stays accurate
    B = 0.1 * rng.normal(size=(nx, nu))
    V = rng.uniform(0.5, 2.0, size=nx)
    W = rng.uniform(0.5, 2.0, size=nu)
    P = riccati.solve_dare(A, B, np.diag(V), np.diag(W))
    Pm = riccati.solve_dare(A, B, 0.1 * np.diag(V), 100.0 * np.diag(W))
    K = np.stack([riccati.lq_gain(A, B, P, np.diag(W)), riccati.lq_gain(A, B, Pm, 100.0 * np.diag(W))])
    Phi = np.stack([A - B @ K[0], A - B @ K[1]])
    return A, B, V, W, P, K, Phi


def stein_rel_error(Phi: np.ndarray, terms: int) -> float:
    """Relative accuracy of a plan cost: the Stein solution S's rounding amplified by its conditioning
    1 / sep (sep: the smallest singular value of I - kron(F^T, F^T), F = blockdiag(Phi_LQ, Phi_ML)),
    plus the rounding of an explicit ``terms``-term sum of the same cost."""
    F = scipy.linalg.block_diag(Phi[0], Phi[1])
    sep = float(np.linalg.svd(np.eye(F.size) - np.kron(F.T, F.T), compute_uv=False)[-1])
    return numerics.gamma(4 * terms) + numerics.gamma(8 * Phi.shape[1]) / sep


def cost_1_of_plan(A, B, V, W, K, Phi, za, zb, steps):
    """The paper's cost (1), sum_j x_{j+1}^T V x_{j+1} + u_j^T W u_j, of a decomposition plan, summed
    explicitly; each step also checks that the plan is a trajectory of the model, x+ = A x + B u."""
    J = 0.0
    for _ in range(steps):
        x = za + zb
        u = -(K[0] @ za + K[1] @ zb)
        za, zb = Phi[0] @ za, Phi[1] @ zb
        x_next = za + zb
        # Phi = A - B K was rounded once, and each side is a chain of (nx + nu)-term products
        size = np.abs(A) @ (np.abs(za) + np.abs(zb)) + np.abs(B) @ (np.abs(K[0]) @ np.abs(za) + np.abs(K[1]) @ np.abs(zb))
        assert np.all(np.abs(x_next - (A @ x + B @ u)) <= 4 * numerics.gamma(A.shape[0] + B.shape[1] + 2) * size)
        J += x_next @ (V * x_next) + u @ (W * u)
    return J


def test_plan_cost_is_the_cost_of_the_combined_plan():
    rng = np.random.default_rng(4)
    for _ in range(5):
        A, B, V, W, P, K, Phi = small_system(rng)
        S, iters = tl.plan_cost(Phi, K, V, W)
        x = rng.normal(size=4)
        zt = tl.reanchor(rng.normal(size=(2, 4)), x, "ml")
        H = tl.plan_gram(P, S, x, zt)
        rho = max(np.abs(np.linalg.eigvals(Phi[1])).max(), np.abs(np.linalg.eigvals(Phi[0])).max())
        steps = int(np.log(1e-18) / np.log(rho)) + 50  # a geometric tail: rho^steps < 1e-18, far below rel=1e-9
        lam = rng.dirichlet(np.ones(3))
        J = cost_1_of_plan(A, B, V, W, K, Phi, lam[0] * x + lam[2] * zt[0], lam[1] * x + lam[2] * zt[1], steps)
        # (1) = the cost summed from j = 0 minus x0^T V x0, a constant every plan from x shares.
        rel = stein_rel_error(Phi, steps)
        scale = np.abs(lam) @ np.abs(H) @ np.abs(lam) + x @ (V * x)  # what the difference is relative to
        assert abs(lam @ H @ lam - x @ (V * x) - J) <= rel * scale
        M, g = tl.weights_hessian(H)
        y = lam[1:]
        # an identity of 9-term sums of H's entries: gamma(12) of the terms' size
        assert abs(H[0, 0] + 2 * g @ y + y @ M @ y - lam @ H @ lam) <= numerics.gamma(12) * 4 * scale
        # LQ minimises (1): no linear term, M positive semi-definite, up to S_aa's distance from the DARE
        # solution P (each judged by its own DARE residual) and the Stein solution's accuracy.
        dP = numerics.solution_difference_bound(A, B, np.diag(V), np.diag(W), P, S[0]) / np.linalg.norm(P)
        assert np.abs(g).max() <= (dP + rel) * np.abs(H).max() * 4
        assert np.linalg.eigvalsh(M).min() >= -(rel * 4 + numerics.gamma(8)) * np.abs(M).max()


def test_plan_cost_blocks_against_explicit_sums():
    rng = np.random.default_rng(8)
    A, B, V, W, P, K, Phi = small_system(rng)
    S, _ = tl.plan_cost(Phi, K, V, W)
    ref, size = np.zeros((2, 4, 4)), np.zeros((2, 4, 4))
    Fa, Fb = np.eye(4), np.eye(4)
    for j in range(20000):
        t = Fa.T @ (np.diag(V) + K[0].T * W @ K[1]) @ Fb, Fb.T @ (np.diag(V) + K[1].T * W @ K[1]) @ Fb
        ref += t
        size += np.abs(t)
        Fa, Fb = Phi[0] @ Fa, Phi[1] @ Fb
        if np.abs(Fb).max() < 1e-18:  # truncation: Phi_ML^j below 1e-18 of Phi_ML^0 = I; a geometric tail far below rtol
            break
    # the Stein solution's accuracy and the explicit sum's rounding, relative to the terms summed
    assert np.all(np.abs(S - ref) <= stein_rel_error(Phi, j + 1) * (size + np.abs(S)))
    # S_aa = P_LQ: the LQ closed loop's own cost is the DARE solution.
    Saa, Fa = np.zeros((4, 4)), np.eye(4)
    for _ in range(5000):
        Saa += Fa.T @ (np.diag(V) + K[0].T * W @ K[0]) @ Fa
        Fa = Phi[0] @ Fa
    # two computed DARE solutions (K = K(P)), each judged by its own residual
    assert np.linalg.norm(Saa - P) <= numerics.solution_difference_bound(A, B, np.diag(V), np.diag(W), P, Saa)
    with pytest.raises(lp2.RiapcError):
        tl.plan_cost(np.stack([np.eye(4) * 1.01, Phi[1]]), K, V, W)


def test_shifted_plan_costs_one_stage_less():
    """J(tail) = J(plan) - stage: the identity behind the cost decrease of the QP objective."""
    rng = np.random.default_rng(9)
    A, B, V, W, P, K, Phi = small_system(rng)
    S, _ = tl.plan_cost(Phi, K, V, W)
    x = rng.normal(size=4)
    zt = tl.reanchor(rng.normal(size=(2, 4)), x, "ml")
    lam = (0.5, 0.2, 0.3)
    X, U = tl.predict(Phi, K, x, zt, 1)
    u0 = lam[0] * U[0, 0, :, 0] + lam[1] * U[0, 1, :, 0] + lam[2] * U[0, :, :, 1].sum(axis=0)
    x1 = A @ x + B @ (-u0)
    z1 = tl.advance(X[1], lam)
    xa, xb = lam[0] * x + lam[2] * zt[0], lam[1] * x + lam[2] * zt[1]
    size = np.abs(A) @ (np.abs(xa) + np.abs(xb)) + np.abs(B) @ (np.abs(K[0]) @ np.abs(xa) + np.abs(K[1]) @ np.abs(xb))
    # as in cost_1_of_plan: Phi = A - B K rounded once, (nx + nu)-term products and the weighted sums
    assert np.all(np.abs(z1.sum(axis=0) - x1) <= 4 * numerics.gamma(A.shape[0] + B.shape[1] + 4) * size)
    H = tl.plan_gram(P, S, x, zt)
    H1 = tl.plan_gram(P, S, x1, z1)  # the pure tail at k+1 is lambda = (0, 0, 1)
    J_plan = np.asarray(lam) @ H @ np.asarray(lam) - x @ (V * x)
    J_tail = H1[2, 2] - x1 @ (V * x1)
    stage = x1 @ (V * x1) + u0 @ (W * u0)
    scale = np.abs(lam) @ np.abs(H) @ np.abs(lam) + abs(H1[2, 2]) + x @ (V * x) + 2 * x1 @ (V * x1) + u0 @ (W * u0)
    assert abs(J_tail - (J_plan - stage)) <= stein_rel_error(Phi, 1) * scale  # S's accuracy, both grams


# ----------------------------------------------------------------------------- a closed loop
def lmt_closed_loop(interpolation_mode="lmt", objective="lp", t0=4.75, t1=5.0, jump=0.2, reanchor="ml", record=None):
    """PUMA-560, nominal plant, a position jump of joints 2 and 3 at 4.8 s: the reference integration.

    Per step: linearise, gains (warm Newton-Kleinman), tail = reanchor(previous, x~), one batched
    prediction of LQ, ML and tail, the rows, the weights, the torque, then advance() for the next step.
    ``record``: a list that receives each step's inputs of the LM/LMT part (for ``docs/interpolation.md``'s timing).
    """
    from riapc.control.linearize import Linearizer
    from riapc.control.settings import ControllerSettings
    from riapc.model import robots, trajectory
    from riapc.model.plant import Disturbance, Plant, PlantSettings

    cs = ControllerSettings()
    model = robots.puma560()
    ref = trajectory.default_reference()
    n, nc, h = model.nv, cs.horizon, cs.sample_time
    V, W = np.asarray(cs.state_weight), np.asarray(cs.input_weight)
    Q = np.stack([np.diag(V), cs.ml_state_factor * np.diag(V)])
    R = np.stack([np.diag(W), cs.ml_input_factor * np.diag(W)])
    tau_max, dq_max = np.asarray(cs.tau_max) * (1 - 1e-9), np.asarray(cs.dq_max) * (1 - 1e-9)
    lin = Linearizer(model, h)
    k0 = ref.index(t0)
    dist = (Disturbance(4.8, "position_jump", np.array([0.0, jump, jump, 0.0, 0.0, 0.0])),)
    plant = Plant(model, PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=dist), ref.q[k0], ref.qd[k0])
    plant.t = t0
    A, B = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n))
    X, U = np.empty((nc + 1, 2, 2 * n, 2)), np.empty((nc + 1, 2, n, 2))
    D, e = np.empty((2, 4 * nc * n + 2 * n)), np.empty(4 * nc * n + 2 * n)
    s = np.concatenate([np.tile(tau_max, 2 * (nc + 1)), np.tile(dq_max, 2 * nc)])
    tail, P, iters = None, None, 0  # ControllerState: the (2, 2n) tail and whether it exists
    log = {"lam": [], "feasible": [], "saturated": [], "tau": [], "err": []}
    for step in range(int(round((t1 - t0) / h))):
        t = t0 + step * h
        i = ref.index(t)
        q, qd = plant.measure()
        x = np.concatenate([q - ref.q[i], qd - ref.qd[i]])
        lin.discrete(q, qd, ref.tau[i], A, B)
        Ag, Bg = np.stack([A, A]), np.stack([B, B])
        if P is None:
            P = np.stack([riccati.solve_dare(A, B, Q[c], R[c]) for c in range(2)])
            K = riccati.lq_gain(Ag, Bg, P, R)
        else:
            P, K, _, _ = riccati.newton_step(Ag, Bg, Q, R, P)
        Phi = Ag - Bg @ K
        if record is not None:
            record.append(dict(Phi=Phi.copy(), K=K.copy(), x=x.copy(), tail=None if tail is None else tail.copy(),
                               tau=ref.tau[i : i + nc + 1].copy(), P=P.copy(), V=V, W=W, s=s, tau_max=tau_max,
                               dq_max=dq_max, n=n, nc=nc))
        z_tail = tl.reanchor(tail, x, reanchor)
        tl.predict(Phi, K, x, z_tail, nc, out=(X, U))
        seq = tl.sequences(X, U, n)
        tl.lmt_rows(ref.tau[i : i + nc + 1], *seq, tau_max, dq_max, out=(D, e))
        if interpolation_mode == "lm":
            res = interpolation.solve_alpha(D[0], e, s)
            lam, feasible = (1 - res.alpha, res.alpha, 0.0), res.feasible
        elif interpolation_mode == "lt":
            res = interpolation.solve_alpha(D[1], e, s)
            lam, feasible = (1 - res.alpha, 0.0, res.alpha), res.feasible
        else:
            M = None
            if objective == "qp":
                S, iters = tl.plan_cost(Phi, K, V, W, min_iter=max(iters - 1, 0))
                M, _ = tl.weights_hessian(tl.plan_gram(P[0], S, x, z_tail))
            res = lp2.solve_weights(D, e, s, M=M)
            lam, feasible = (res.lam_lq, res.lam_ml, res.lam_tail), res.feasible
        u0 = lam[0] * seq[0][0] + lam[1] * seq[1][0] + lam[2] * seq[2][0]
        tau = ref.tau[i] - u0
        tail = tl.advance(X[1], lam, out=tail)
        plant.step(tau, h)
        log["lam"].append(lam)
        log["feasible"].append(feasible)
        log["saturated"].append(plant.saturated)
        log["tau"].append(tau)
        log["err"].append(plant.state.q - ref.q[i])
    return {k: np.array(v) for k, v in log.items()}


@pytest.mark.parametrize("mode, objective", [("lt", "lp"), ("lmt", "lp"), ("lmt", "qp")])
def test_closed_loop_through_a_jump(mode, objective):
    out = lmt_closed_loop(mode, objective)
    assert out["feasible"].all()
    assert not out["saturated"].any()
    assert np.all(np.abs(out["tau"]) <= np.asarray((75.0, 36.0, 11.0, 8.0, 8.0, 8.0)))
    np.testing.assert_allclose(out["lam"].sum(axis=1), 1.0, atol=1e-15)  # 1 - y1 - y2 summed back: 4u = 2 ulp of 1
    assert out["lam"][:, 1:].max() > 0.5  # the constraints were active
    assert np.abs(out["err"][-1, 1:3]).max() < 0.2  # converging after the 0.2 rad jump


# ----------------------------------------------------------------------------- property tests
if hypothesis is not None:
    # Magnitudes in [1e-6, 10] or exactly 0: HiGHS, the reference, drops matrix entries below 1e-9.
    floats = st.one_of(st.just(0.0), st.floats(1e-6, 10.0), st.floats(-10.0, -1e-6))

    @st.composite
    def instances(draw):
        m = draw(st.integers(1, 25))
        D = draw(hnp.arrays(float, (2, m), elements=floats))
        e = draw(hnp.arrays(float, (m,), elements=floats))
        dup = draw(st.integers(0, m))
        if dup:  # parallel copies of the first rows, with other right-hand sides
            D = np.hstack([D, -D[:, :dup]])
            e = np.concatenate([e, draw(hnp.arrays(float, (dup,), elements=floats))])
        return D, e, np.ones_like(e)

    @pytest.mark.fuzz
    @settings(max_examples=400, deadline=None)
    @given(instances())
    def test_fuzz_lp_matches_highs(inst):
        D, e, s = inst
        res = lp2.solve_weights(D, e, s)
        y = np.array([res.lam_ml, res.lam_tail])
        # (1 - y1) - y2 against 1 - (y1 + y2), terms in [0,1]: 2 roundings each, at most 2 ulp of 1 < 1e-15
        assert y.min() >= 0.0 and y.sum() <= 1.0 and res.lam_lq == pytest.approx(1.0 - y.sum(), abs=1e-15)
        status, value, acc = highs_lp(D, e)
        if res.feasible:
            assert np.all(y @ D - e <= own_rows_tol(D, e))  # lp2's row tolerance + rounding
            assert status == 0
            assert y.sum() == pytest.approx(value, abs=acc)  # HiGHS's accuracy
        elif np.any((D == 0.0).all(axis=0) & (e < 0.0)):  # a flat row with e < 0 (HiGHS may round it to 0)
            assert status == 2 or np.all(np.abs(e[(D == 0.0).all(axis=0) & (e < 0.0)]) <= HIGHS_TOL)  # its tolerance
        else:
            v, acc = highs_least_violation(D, e, s)
            assert status == 2 or v - acc <= highs_rows_tol(D, e)  # feasible for HiGHS only within its tolerance
            assert max_violation(D, e, s, *y) <= v + acc  # HiGHS's accuracy

    @pytest.mark.fuzz
    @settings(max_examples=300, deadline=None)
    @given(instances(), hnp.arrays(float, (2, 2), elements=st.floats(-3, 3)), st.booleans())
    def test_fuzz_qp_never_worse_than_lm_or_lt(inst, L, with_q):
        D, e, s = inst
        M = L @ L.T
        q = np.abs(L[:, 0]) if with_q else np.zeros(2)
        res = lp2.solve_weights(D, e, s, M=M, q=q)
        f = lambda y1, y2: q[0] * y1 + q[1] * y2 + np.array([y1, y2]) @ M @ np.array([y1, y2])
        # the reported objective is f at the returned point: rounding of f's 6 terms (y in the triangle)
        f_size = np.abs(q).sum() + np.abs(M).sum()
        assert res.objective == pytest.approx(f(res.lam_ml, res.lam_tail), abs=2 * numerics.gamma(6) * f_size)
        for col, pick in ((0, lambda a: (a, 0.0)), (1, lambda a: (0.0, a))):
            one = interpolation.solve_alpha(D[col], e, s)
            if one.feasible:  # the LM (or LT) point is a candidate: the QP is feasible and no worse
                assert res.feasible
                # no worse, up to alpha's own tolerance times f's slope on the segment (|q| + 2 |M|)
                slack = alpha_tol(D, e, D[col], one.alpha) * (np.abs(q).max() + 2 * np.abs(M).sum())
                assert res.objective <= f(*pick(one.alpha)) + slack + 2 * numerics.gamma(6) * f_size
else:  # pragma: no cover

    @pytest.mark.fuzz
    def test_fuzz_requires_hypothesis():
        pytest.fail("hypothesis is not installed: the test extra must list it")
