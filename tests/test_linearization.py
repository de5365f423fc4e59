"""``linearization = "reference"`` (issue 22 item 2): the table along the reference and the step that reads it.

Tolerances come from the mathematics (tests/numerics.py): a table row is judged by its own DARE
residual (``gain_tolerance``) through the DARE's perturbation bound; rows that the same code computes
from the same inputs are compared to the bit.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import scipy.linalg

import numerics
from riapc.control import schedule
from riapc.control.factory import make_controller, resolve_core
from riapc.control.linearize import Linearizer
from riapc.control.settings import ControllerSettings
from riapc.errors import ControllerInputError, SettingsError
from riapc.model import robots, trajectory
from riapc.model.reference import Reference
from riapc.store import cache

NUMPY = ControllerSettings(core="numpy", linearization="reference")


def _slice(ref: Reference, a: int, b: int) -> Reference:
    return Reference(h=ref.h, t=ref.t[a:b], q=ref.q[a:b], qd=ref.qd[a:b], qdd=ref.qdd[a:b], tau=ref.tau[a:b],
                     waypoints=ref.waypoints)


@pytest.fixture(scope="module")
def puma():
    return robots.puma560()


@pytest.fixture(scope="module")
def full():
    return trajectory.default_reference()


@pytest.fixture(scope="module")
def ref(full):
    """4.0-4.6 s of the pick-and-place: 600 samples, three chunks (256, 256, 88)."""
    return _slice(full, 4000, 4600)


@pytest.fixture(scope="module")
def table(puma, ref):
    return schedule.compute(puma, ref, NUMPY, 2, keep_P=True)


def test_setting_defaults_to_state_and_picks_numpy():
    assert ControllerSettings().linearization == "state"
    with pytest.raises(SettingsError, match="linearization.*'state'.*'reference'"):
        ControllerSettings(linearization="nominal")


def test_rows_are_the_linearisation_and_dare_gains_at_the_reference(puma, ref, table):
    """Row k: (A, B) = the linearisation at the reference sample, to the bit; every row's gains
    within gain_tolerance (their own relative DARE residual, LQ and ML); the LQ gain within what that
    residual allows of scipy's DARE gain (the DARE's perturbation bound)."""
    s = NUMPY
    lin = Linearizer(puma, s.sample_time, s.discretization)
    A, B = np.empty((12, 12)), np.empty((12, 6))
    Q, R = np.diag(s.state_weight), np.diag(s.input_weight)
    assert not table.flagged.any() and table.residual.max() <= s.gain_tolerance
    for k in (0, 1, 100, 255, 256, 257, 511, 512, 599):
        lin.discrete(ref.q[k], ref.qd[k], ref.tau[k], A, B)
        assert np.array_equal(A, table.A[k]) and np.array_equal(B, table.B[k])
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        # the table's gain vs QZ's: the DARE's perturbation bound at the table's own residual
        assert np.linalg.norm(table.K[k, 0] - K) <= numerics.gain_difference_bound(A, B, Q, R, table.P[k], P), k


def test_chunks_are_independent(puma, ref, table):
    """The table does not depend on who computes which chunk: a reference that starts at a chunk
    boundary gives the same rows to the bit."""
    c = schedule.CHUNK
    tail = schedule.compute(puma, _slice(ref, c, ref.n_samples), NUMPY, 2, keep_P=True)
    for name, a in tail.arrays().items():
        assert np.array_equal(a, table.arrays()[name][c:]), name


@pytest.mark.parametrize("name", ("lq", "lq_robust", "iapc", "riapc", "qp_mpc"))
def test_step_reads_row_k(puma, ref, name, cache_dir):
    """The step at any time of sample k (on or off the 1 ms grid) uses row k: the state's A, B, K
    are the row's; a time outside the reference is the usual error."""
    s = NUMPY.replace(robust_surface="riccati") if name == "lq_robust" else NUMPY
    c = make_controller(name, puma, ref, s)
    sched = c._schedule
    rng = np.random.default_rng(3)
    for k, dt in ((0, 0.0), (1, 0.0004), (300, -0.0004), (599, 0.0)):
        t = float(ref.t[k]) + dt
        _, info = c.step(t, ref.q[k] + 0.01 * rng.normal(size=6), ref.qd[k])
        st = c.get_state()
        assert np.array_equal(st.A, sched.A[k]) and np.array_equal(st.B, sched.B[k])
        assert np.array_equal(st.K, sched.K[k][: st.K.shape[0]])
        assert (info.gain_iterations, info.exact_gains, info.gain_residual) == (0, False, sched.residual[k])
        if sched.P is not None:
            assert np.array_equal(st.P[0], sched.P[k])
    with pytest.raises(ControllerInputError, match="outside the reference"):
        c.step(float(ref.t[-1]) + 0.0006, ref.q[0], ref.qd[0])


def test_refusals(puma, ref):
    with pytest.raises(SettingsError, match="linearization: 'reference'.*built-in reference"):
        make_controller("riapc", puma, None, NUMPY)
    c = make_controller("riapc", puma, ref, NUMPY)
    with pytest.raises(ControllerInputError, match="linearization = 'state'"):
        c.step(4.0, ref.q[0], ref.qd[0], ref=(ref.q[0], ref.qd[0], ref.qdd[0]))


def test_state_default_unchanged(puma, ref):
    """'state' reads no table: the controller never builds one (the numbers are the golden traces')."""
    assert make_controller("riapc", puma, ref, ControllerSettings(core="numpy"))._schedule is None


def test_cache_hit_is_the_table_to_the_bit(puma, ref, cache_dir):
    """A hit is the computed table to the bit; a corrupt file is recomputed; a changed input misses."""
    s = NUMPY
    first = schedule.table(puma, ref, s, 2)
    files = sorted((cache_dir / schedule.KIND).glob("*.bin"))
    assert len(files) == 1
    hit = schedule.table(puma, ref, s, 2)
    c = make_controller("riapc", puma, ref, s)
    assert c.precomputation()["cached"] and c.precomputation()["bytes"] == first.nbytes
    assert make_controller("riapc", puma, ref, s.replace(linearization="state")).precomputation() is None
    for a, b in zip(first.arrays().values(), hit.arrays().values()):
        assert np.array_equal(a, b)
    raw = bytearray(files[0].read_bytes())
    raw[-3] ^= 0xFF
    files[0].write_bytes(bytes(raw))
    again = schedule.table(puma, ref, s, 2)
    for a, b in zip(first.arrays().values(), again.arrays().values()):
        assert np.array_equal(a, b)
    assert schedule.cache_key(puma, ref, s, 2, False) != schedule.cache_key(puma, ref, s.replace(ml_input_factor=1e3), 2, False)
    assert schedule.cache_key(puma, ref, s, 2, False) != schedule.cache_key(puma, _slice(ref, 1, 600), s, 2, False)
    assert schedule.cache_key(puma, ref, s, 2, False) != schedule.cache_key(puma, ref, s, 1, False)
    # a setting outside the table (the horizon) is the same table
    assert schedule.cache_key(puma, ref, s, 2, False) == schedule.cache_key(puma, ref, s.replace(horizon=20), 2, False)
    assert cache.load(schedule.KIND, schedule.cache_key(puma, ref, s, 2, False)) is not None


# ---------------------------------------------------------------- the native core's table and step
@pytest.fixture
def sda_start(monkeypatch):
    """The numpy core's exact DAREs (each chunk's first sample) by the native SDA, as tests/test_native.py
    does: the two cores then run the same arithmetic."""
    from riapc.control import native, riccati

    _native = native._native

    def sda(A, B, Q, R):
        X = _native.sda_dare(A, B, np.ascontiguousarray(np.diag(Q)), np.ascontiguousarray(np.diag(R)))
        return 0.5 * (X + X.T)

    monkeypatch.setattr(riccati, "solve_dare", sda)


def _native_table(name, puma, ref, s, monkeypatch, threads=0):
    from riapc.control import native

    monkeypatch.setenv("RIAPC_NO_CACHE", "1")
    monkeypatch.setattr(native, "_THREADS", threads)
    return native.NativeController(name, puma, ref, s.replace(core="native")).table()


@pytest.mark.parametrize("name", ("lq_robust", "riapc"))
def test_native_table_matches_numpy(puma, ref, name, monkeypatch, sda_start):
    """Row by row: (A, B) to the bit (the same library computes the same derivatives); the LQ gains
    within what both tables' own DARE residuals allow (the perturbation bound); both within
    gain_tolerance."""
    s = NUMPY.replace(robust_surface="riccati")
    g = 2 if name == "riapc" else 1
    num = schedule.compute(puma, ref, s, g, keep_P=True)
    nat = _native_table(name, puma, ref, s, monkeypatch)
    assert np.array_equal(nat["A"], num.A) and np.array_equal(nat["B"], num.B)
    assert nat["K"].shape == num.K.shape and nat["bytes"] == sum(v.nbytes for v in num.arrays().values()) - 7 * 600
    assert nat["residual"].max() <= s.gain_tolerance and not nat["flagged"].any()
    Q, R = np.diag(s.state_weight), np.diag(s.input_weight)
    for k in range(0, 600, 37):
        A, B = num.A[k], num.B[k]
        # the two tables' LQ gains: the DARE's perturbation bound at their own residuals
        bound = numerics.gain_difference_bound(A, B, Q, R, num.P[k], nat["P"][k])
        assert np.linalg.norm(nat["K"][k, 0] - num.K[k, 0]) <= bound, k


def test_native_table_does_not_depend_on_threads(puma, ref, monkeypatch):
    tables = [_native_table("riapc", puma, ref, NUMPY, monkeypatch, threads) for threads in (1, 2, 3)]
    assert [t["threads"] for t in tables] == [1, 2, 3]
    for t in tables[1:]:
        for name in ("A", "B", "K", "residual", "flagged"):
            assert np.array_equal(t[name], tables[0][name]), name


def test_chunk_has_one_source():
    """The numpy table's chunk is the C++ Schedule::kChunk (riapc._native.SCHEDULE_CHUNK), whose
    value the fallback 256 is: the chunk boundaries are part of the table's definition."""
    from riapc.control import native

    assert schedule.CHUNK == native._native.SCHEDULE_CHUNK == 256


def test_native_table_info_is_the_tables_summary(puma, ref, monkeypatch):
    """table_info() (what precomputation() reads, without copying the table) says what table() says."""
    from riapc.control import native

    monkeypatch.setenv("RIAPC_NO_CACHE", "1")
    c = native.NativeController("riapc", puma, ref, NUMPY.replace(core="native"))
    info, t = c._core.table_info(), c.table()
    assert info == {"seconds": t["seconds"], "threads": t["threads"], "bytes": t["bytes"], "steps": len(t["residual"])}
    assert c.precomputation()["steps"] == 600 and c.precomputation()["bytes"] == t["bytes"]
    assert native.NativeController("riapc", puma, ref, NUMPY.replace(core="native", linearization="state"))._core.table_info() is None


@pytest.mark.parametrize("name", ("lq", "lq_robust", "iapc", "riapc"))
def test_native_closed_loop_agrees_with_numpy(puma, full, name, sda_start):
    """4.5-5.1 s through the 0.2 rad jump at 4.8 s, both cores on "reference": within what a gamma(2n)
    rounding per step grows to (the perturbed numpy run, tests/numerics.py)."""
    from riapc.control.native import NativeController
    from riapc.control.perturbation import Controller
    from riapc.model import plant as pl
    from riapc.sim.simulate import simulate

    r = _slice(full, 4500, 5100)
    s = ControllerSettings(linearization="reference")

    def plant():
        d = (pl.Disturbance(4.8, "position_jump", np.array([0, 0.2, 0.2, 0, 0, 0.0]), 0.0),)
        p = pl.Plant(puma, pl.PlantSettings(tau_max=np.array(robots.PUMA560_TAU_MAX), disturbances=d), r.q[0], r.qd[0])
        p.t = 4.5
        return p

    cn = Controller(name, puma, r, s.replace(core="numpy"))
    cc = NativeController(name, puma, r, s.replace(core="native"))
    cp = numerics.PerturbedInputs(Controller(name, puma, r, s.replace(core="numpy")), numerics.gamma(12))
    tn, tc, tp = (simulate(c, plant(), r, 4.5, 5.09) for c in (cn, cc, cp))
    for what in ("q", "qd", "tau", "alpha", "rho"):
        numerics.assert_within_rounding(what, getattr(tc, what), getattr(tn, what), getattr(tp, what), 6)
    if name in ("iapc", "riapc"):
        assert tn.alpha.max() > 0.1  # the LP was active


def test_native_cache_hit_and_refusals(puma, ref, cache_dir):
    from riapc.control.native import NativeController

    s = NUMPY.replace(core="native")
    first = NativeController("riapc", puma, ref, s)
    t1 = first.table()
    assert t1["seconds"] > 0 and len(list((cache_dir / schedule.KIND).glob("*.bin"))) == 1
    second = NativeController("riapc", puma, ref, s)
    t2 = second.table()
    assert t2["seconds"] == 0.0  # given from the cache, not computed
    assert (first.precomputation()["cached"], second.precomputation()["cached"]) == (False, True)
    assert first.precomputation()["bytes"] == t1["bytes"] and first.precomputation()["steps"] == 600
    for name in ("A", "B", "K", "residual", "flagged"):
        assert np.array_equal(t1[name], t2[name])
    q, qd = ref.q[10] + 0.01, ref.qd[10]
    for c in (first, second):
        c.reset()
    assert np.array_equal(first.step(4.01, q, qd)[0], second.step(4.01, q, qd)[0])
    with pytest.raises(SettingsError, match="linearization: 'reference'.*built-in reference"):
        NativeController("riapc", puma, None, s)
    with pytest.raises(ControllerInputError, match="linearization = 'state'"):
        first.step(4.0, ref.q[0], ref.qd[0], ref=(ref.q[0], ref.qd[0], ref.qdd[0]))


# ---------------------------------------------------------------- the native controller FMU
def test_fmu_closed_loop_agrees_with_the_library(native, puma):
    """The nominal scenario 4.7-5.3 s (the 4.8 s disturbance) with "reference", through the native FMU
    pair (fmpy master; the table computed at fmi2ExitInitializationMode from resources/reference.txt)
    and through the library engine: within what a gamma(2n) rounding per step grows to (the FMU core
    is another build of the same arithmetic; tests/numerics.py)."""
    import dataclasses

    from riapc.control.native import NativeController
    from riapc.experiments import scenario as scen
    from riapc.experiments.engines import FmuEngine, LibraryEngine
    from riapc.model.plant import Plant
    from riapc.sim.simulate import simulate

    base = scen.load("nominal")
    sc = dataclasses.replace(base, t_start=4.7, t_stop=5.3,
                             controller_settings=base.controller_settings.replace(linearization="reference"))
    lib = LibraryEngine().run(sc, "riapc")
    eng = FmuEngine(native)
    try:
        fmu = eng.run(sc, "riapc")
    finally:
        eng.close()
    q0, v0 = sc.start_state()
    plant = Plant(sc.plant_model, sc.plant_settings, q0, v0)
    plant.t = sc.t_start
    ctrl = NativeController("riapc", sc.controller_model, sc.reference, sc.controller_settings.replace(core="native"))
    pert = simulate(numerics.PerturbedInputs(ctrl, numerics.gamma(12)), plant, sc.reference, sc.t_start, sc.t_stop)
    assert len(fmu.t) == len(lib.t) == 600
    bound = {what: numerics.assert_within_rounding(what, getattr(fmu, what), getattr(lib, what), getattr(pert, what), 6)
             for what in ("q", "tau")}
    assert np.abs(lib.tau[150:] - lib.tau[:1]).max() > 1.0  # the disturbance fired
    # the FMU did read the parameter: "state" is another controller, well outside that bound
    state = LibraryEngine().run(dataclasses.replace(sc, controller_settings=base.controller_settings), "riapc")
    assert np.abs(state.tau - fmu.tau).max() > 10 * bound["tau"]


def test_fmu_refuses_reference_with_external_inputs(native):
    """reference_source = 1 with linearization = reference: fmi2ExitInitializationMode is fmi2Error with a
    one-line message naming the setting; the instance stays usable (corrected, it initialises)."""
    import ctypes  # noqa: F401  (FmuInstance.raw takes ctypes arguments)

    from riapc.fmi.calls import FmuInstance

    with FmuInstance(native[0], "c") as c:
        c.fmu.setupExperiment(startTime=0.0)
        c.fmu.enterInitializationMode()
        c.set("reference_source", 1)
        c.set("linearization", 2)  # "reference" (enumeration items: state = 1, reference = 2)
        assert int(c.raw("fmi2ExitInitializationMode")(c.fmu.component)) == 3  # fmi2Error
        msg = c.messages[-1][1]
        assert "linearization: 'reference'" in msg and "\n" not in msg.strip(), msg
        c.set("reference_source", 0)
        assert int(c.raw("fmi2ExitInitializationMode")(c.fmu.component)) == 0, c.messages[-1][1]


def test_c_host_runs_reference_like_the_fmpy_master(native, tmp_path):
    """The plain C host (env -i, no Python) steps the native pair with c:linearization=reference: the same
    bits as the fmpy master (same binaries, same calls), and its per-step report line (no timing asserted)."""
    import subprocess
    import zipfile

    from native_loops import c_host, host_args, run_master, span_params

    cp, pp = span_params("nominal", "riapc", 4.7)
    cp["linearization"] = "reference"
    dirs = []
    for fmu, name in zip(native, ("c", "p")):
        zipfile.ZipFile(fmu).extractall(tmp_path / name)
        dirs.append(str(tmp_path / name))
    exe = c_host("fmi2_host", tmp_path)
    csv = tmp_path / "loop.csv"
    proc = subprocess.run(["env", "-i", str(exe), *dirs, "4.7", "5.0", "0.001", str(csv), *host_args(cp, pp),
                           "c:linearization=reference"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    words = proc.stdout.split()
    vals = dict(zip(words[::2], words[1::2]))
    assert vals["libpython"] == "no" and float(vals["init_s"]) > 0 and float(vals["controller_median_us"]) > 0
    rows = np.loadtxt(csv, delimiter=",")
    ref = run_master(*native, cp, pp, 4.7, 5.0)
    assert np.array_equal(rows[:, 7:], ref.tau) and np.array_equal(rows[:, 1:7], ref.q)
    state = run_master(*native, {**cp, "linearization": "state"}, pp, 4.7, 5.0)
    assert not np.array_equal(state.tau, ref.tau)  # the parameter reached the controller


def test_cache_keeps_the_most_recent_tables(puma, ref, cache_dir, monkeypatch):
    """Only schedule.MAX_KEPT tables stay: the one just written and the most recently used others,
    whatever the clocks say (the mtimes are set here: the older tables lie in the future, a skew)."""
    monkeypatch.setattr(schedule, "MAX_KEPT", 2)
    short = _slice(ref, 0, 20)
    factors = (1e3, 1e4, 1e5)
    paths = [cache.path_of(schedule.KIND, schedule.cache_key(puma, short, NUMPY.replace(ml_input_factor=f), 2, False))
             for f in factors]
    future = time.time() + 3600.0
    for i, f in enumerate(factors):
        schedule.table(puma, short, NUMPY.replace(ml_input_factor=f), 2)
        if i < 2:
            os.utime(paths[i], (future + i, future + i))  # 1e3 older than 1e4, both newer than 1e5's write
    kept = set((cache_dir / schedule.KIND).glob("*.bin"))
    assert kept == {paths[1], paths[2]}  # the new table stays, 1e3 (the least recently used) goes
    assert cache.load(schedule.KIND, schedule.cache_key(puma, short, NUMPY.replace(ml_input_factor=1e5), 2, False)) is not None
