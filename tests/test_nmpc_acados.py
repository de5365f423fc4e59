"""nmpc_acados (the acados NMPC peer, issue 23): its dynamics, closed loop, warm start, cache and errors.

Every test that needs acados or CasADi skips without the extra ``peers`` (``pip install ".[peers]"``;
CI installs ".[test]" only); the missing-extra error and the import-freedom of riapc run always.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from riapc.control import acados_build
from riapc.store import cache
from riapc.control.controllers import make_controller
from riapc.control.settings import ControllerSettings
from riapc.errors import MissingExtraError, SettingsError
from riapc.model import plant as pl
from riapc.model import robots, trajectory
from riapc.sim.simulate import simulate

EXTRA_REASON = 'the extra "peers" is not installed (pip install ".[peers]")'


def _need(module: str):
    return pytest.importorskip(module, reason=EXTRA_REASON)


def _two_link() -> pin.Model:
    """A small arm (a revolute and a prismatic joint) whose solver compiles in seconds."""
    m = pin.Model()
    j1 = m.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "j1")
    m.appendBodyToJoint(j1, pin.Inertia.FromBox(2.0, 0.1, 0.1, 0.5), pin.SE3(np.eye(3), np.array([0.25, 0, 0])))
    j2 = m.addJoint(j1, pin.JointModelPX(), pin.SE3(np.eye(3), np.array([0.5, 0, 0])), "j2")
    m.appendBodyToJoint(j2, pin.Inertia.FromBox(1.0, 0.1, 0.1, 0.3), pin.SE3.Identity())
    return m


def _rest(model: pin.Model, samples: int = 40) -> trajectory.Reference:
    """A reference resting at the neutral pose (h = 1 ms): the two-link tests' built-in reference."""
    q = np.tile(pin.neutral(model), (samples, 1))
    z = np.zeros_like(q)
    return trajectory.Reference(h=0.001, t=0.001 * np.arange(samples), q=q, qd=z, qdd=z,
                                tau=trajectory.nominal_torques(model, q, z, z), waypoints=np.empty((0, 3)))


# ------------------------------------------------------------------ always (with or without the extra)
def test_importing_riapc_and_the_catalogue_imports_neither_acados_nor_casadi() -> None:
    code = ("import sys, riapc, riapc.cli; from riapc.control import catalogue, factory; catalogue.names(); "
            "factory.resolve_core('nmpc_acados', __import__('riapc.control.settings', fromlist=['x']).ControllerSettings()); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'acados', 'casadi'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_a_missing_extra_is_one_line_naming_it(monkeypatch: pytest.MonkeyPatch) -> None:
    real = acados_build.importlib.import_module

    def no_acados(name: str, *a):
        if name.split(".")[0] in ("acados", "casadi"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real(name, *a)

    monkeypatch.setattr(acados_build, "_ENV", None)
    monkeypatch.setattr(acados_build.importlib, "import_module", no_acados)
    with pytest.raises(MissingExtraError, match=r'pip install "riapc\[peers\]"') as err:
        make_controller("nmpc_acados", robots.puma560(), trajectory.default_reference())
    assert "\n" not in str(err.value) and isinstance(err.value, SettingsError)


def test_no_reference_is_refused_before_any_work() -> None:
    """Its OCP tracks the reference's samples: built without one it could never step."""
    before = acados_build.BUILD_COUNT
    with pytest.raises(SettingsError, match=r"^controller nmpc_acados: needs a reference") as err:
        make_controller("nmpc_acados", _two_link(), None, ControllerSettings.generic(2, tau_max=20.0, horizon=3))
    assert "\n" not in str(err.value) and acados_build.BUILD_COUNT == before


def test_not_in_the_fmu() -> None:
    from riapc.control import catalogue

    assert "nmpc_acados" not in catalogue.fmu_names()
    assert catalogue.get("nmpc_acados").cores == ("numpy",) and catalogue.get("nmpc_acados").extra == "peers"


# ------------------------------------------------------------------ dynamics (CasADi only)
@pytest.mark.parametrize("arm", ["puma560", "ur5", "panda"])
def test_symbolic_dynamics_equal_pinocchio_aba(arm: str) -> None:
    """60 seeded random states: |a_casadi - a_pin| <= 1e-10 (|a| + 1).

    Both evaluate the same recursion in float64, in another order: the difference is rounding,
    ~ n eps cond(M) (|a| + |M^-1 b|) (the +1 is the scale of |M^-1 b| in rad/s^2 where a ~ 0).  With
    cond(M) <= 1e4 (asserted: the Panda's 0.1 kg fingers give the largest) and n <= 9 that is
    <= 2e-11, inside the issue's 1e-10.
    """
    ca = _need("casadi")
    from riapc.control import casadi_dynamics

    model = robots.load(arm)
    data = model.createData()
    x, u, xdot = casadi_dynamics.forward_dynamics(model)
    f = ca.Function("f", [x, u], [xdot])
    rng = np.random.default_rng(23)
    n = model.nv
    lo = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -np.pi)
    hi = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, np.pi)
    for _ in range(60):
        q, v, tau = rng.uniform(lo, hi), rng.uniform(-2.0, 2.0, n), rng.uniform(-30.0, 30.0, n)
        a = pin.aba(model, data, q, v, tau)
        assert np.linalg.cond(pin.crba(model, data, q)) <= 1e4
        out = np.asarray(f(np.concatenate([q, v]), tau)).ravel()
        assert np.array_equal(out[:n], v)
        assert np.max(np.abs(out[n:] - a) / (np.abs(a) + 1.0)) <= 1e-10


def test_an_unsupported_joint_is_a_clear_error() -> None:
    _need("casadi")
    from riapc.control import casadi_dynamics

    m = pin.Model()
    m.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(SettingsError, match=r"^model: joint 'ball' is a JointModelSpherical; .*revolute and prismatic"):
        casadi_dynamics.joint_axes(m)


# ------------------------------------------------------------------ the solver (acados)
@pytest.fixture(scope="module")
def puma():
    _need("acados")
    _need("casadi")
    model, ref = robots.puma560(), trajectory.default_reference()
    return model, ref, make_controller("nmpc_acados", model, ref, ControllerSettings())


def _jump_run(controller, model, ref):
    jump = (pl.Disturbance(4.8, "position_jump", np.array([0, 0.2, 0.2, 0, 0, 0.0])),)
    k = ref.index(4.75)
    p = pl.Plant(model, pl.PlantSettings(tau_max=robots.PUMA560_TAU_MAX, disturbances=jump), ref.q[k], ref.qd[k])
    p.t = 4.75
    return simulate(controller, p, ref, 4.75, 5.05)


def test_closed_loop_tracks_and_recovers_from_a_jump(puma) -> None:
    """0.3 s of the nominal PUMA-560 around a 0.2 rad jump of joints 2-3: hard torque bound, every
    solve successful, and the jump recovered at least as far as RIAPC's own run recovers it (NMPC
    minimises cost (1) on the nonlinear model; RIAPC blends towards the slower mean-level gain)."""
    model, ref, c = puma
    c.reset()
    tr = _jump_run(c, model, ref)
    assert tr.saturated.sum() == 0 and tr.feasible.all()
    assert np.all(np.abs(tr.tau) <= np.array(robots.PUMA560_TAU_MAX))  # clipped to tau_M: not saturated
    riapc = _jump_run(make_controller("riapc", model, ref, ControllerSettings()), model, ref)
    assert np.abs(tr.error[-1]).max() <= np.abs(riapc.error[-1]).max()  # measured 0.144 against 0.169 rad
    assert np.abs(tr.error[-1]).max() < 0.8 * 0.2


def test_warm_start_is_the_previous_solution_shifted(puma) -> None:
    model, ref, c = puma
    c.reset()
    k = ref.index(3.0)
    c.step(3.0, ref.q[k] + 0.01, ref.qd[k])
    X1, U1 = c._X.copy(), c._U.copy()
    c.step(3.001, ref.q[k + 1] + 0.01, ref.qd[k + 1])
    assert np.array_equal(c._Xg[1:-1], X1[2:]) and np.array_equal(c._Xg[-1], X1[-1])
    assert np.array_equal(c._Ug[:-1], U1[1:]) and np.array_equal(c._Ug[-1], U1[-1])
    N, n = c.N, c.n
    X2, U2 = c._X.copy(), c._U.copy()
    c.step(3.004, ref.q[k + 4] + 0.01, ref.qd[k + 4])  # 3 samples later: shifted by 3 nodes
    assert np.array_equal(c._Xg[1:N - 2], X2[4:]) and np.all(c._Xg[N - 2:] == X2[-1])
    assert np.array_equal(c._Ug[:N - 3], U2[3:]) and np.all(c._Ug[N - 3:] == U2[-1])
    X3 = c._X.copy()
    c.step(3.004, ref.q[k + 4] + 0.01, ref.qd[k + 4])  # the same sample again: no shift
    assert np.array_equal(c._Xg[1:], X3[1:])
    for t in (3.002, 3.004 + 0.001 * N):  # back in time, or a horizon or more ahead: from the reference
        j = ref.index(t)
        c.step(t, ref.q[j] + 0.01, ref.qd[j])
        assert np.array_equal(c._Xg[1:, :n], ref.q[j + 1:j + N + 1]) and np.array_equal(c._Ug, ref.tau[j:j + N])
    c.reset()
    assert c._X is None and c._U is None


def test_a_failed_solve_is_an_infeasible_step(puma, monkeypatch: pytest.MonkeyPatch) -> None:
    """Status != 0: feasible=False, the solver's u_0 clipped to tau_M, the next step from the reference."""
    model, ref, c = puma
    c.reset()
    real = c._io.solve
    monkeypatch.setattr(c._io, "solve", lambda: (real(), 4)[1])  # ACADOS_QP_FAILURE
    k = ref.index(3.0)
    tau, info = c.step(3.0, ref.q[k] + 0.3, ref.qd[k])
    assert not info.feasible and c.last_status == 4 and c._X is None
    assert np.all(np.abs(tau) <= np.array(robots.PUMA560_TAU_MAX))
    monkeypatch.undo()
    tau, info = c.step(3.001, ref.q[k + 1], ref.qd[k + 1])
    assert info.feasible and c.last_status == 0


def test_a_slack_is_reported_as_a_violation(puma) -> None:
    """A deviation beyond x~max that the torque bound cannot undo within the horizon plans a slack > 0."""
    model, ref, c = puma
    c.reset()
    k = ref.index(3.0)
    _, info = c.step(3.0, ref.q[k], ref.qd[k])
    assert info.violation == 0.0
    c.reset()
    _, info = c.step(3.0, ref.q[k] + np.array([0, 0, 0, 0.5, 0, 0]), ref.qd[k])  # 5 x~max on joint 4
    assert info.violation > 0.0


def test_the_generated_solver_is_cached_and_reused(cache_dir, tmp_path) -> None:
    """Generation + compile once per key; a second build here or in another process only loads it."""
    _need("acados")
    _need("casadi")
    model = _two_link()
    s = ControllerSettings.generic(2, tau_max=20.0, horizon=3)
    before = acados_build.BUILD_COUNT
    c1 = make_controller("nmpc_acados", model, _rest(model), s)
    assert c1.build_info["generated"] and acados_build.BUILD_COUNT == before + 1
    folder = c1.build_info["folder"]
    assert folder.startswith(str(cache_dir))
    c2 = make_controller("nmpc_acados", model, _rest(model), s)
    assert not c2.build_info["generated"] and acados_build.BUILD_COUNT == before + 1 and c2.build_info["folder"] == folder
    urdf_free = ("import numpy as np, pinocchio as pin, sys; sys.path.insert(0, %r); from test_nmpc_acados import _two_link, _rest; "
                 "from riapc.control.controllers import make_controller; from riapc.control.settings import ControllerSettings; "
                 "from riapc.control import acados_build as ab; "
                 "c = make_controller('nmpc_acados', _two_link(), _rest(_two_link()), ControllerSettings.generic(2, tau_max=20.0, horizon=3)); "
                 "print(c.build_info['generated'], ab.BUILD_COUNT, c.build_info['folder'])") % str(
                     __import__("pathlib").Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", urdf_free], capture_output=True, text=True, check=True).stdout.split()
    assert out[-3:] == ["False", "0", folder]
    c3 = make_controller("nmpc_acados", model, _rest(model), s.replace(horizon=4))  # another key
    assert c3.build_info["generated"] and c3.build_info["folder"] != folder


@pytest.mark.parametrize("cached", [True, False])
def test_a_failed_build_is_one_line_and_leaves_no_folder(cached: bool, cache_dir, tmp_path, monkeypatch) -> None:
    """No make on PATH: one SettingsError line naming it; no temporary folder or half entry is left."""
    _need("acados")
    _need("casadi")
    import os
    import tempfile

    (tmp_path / "bin").mkdir()
    (tmp_path / "tmp").mkdir()
    monkeypatch.setenv("PATH", str(tmp_path / "bin"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    if not cached:
        monkeypatch.setenv("RIAPC_NO_CACHE", "1")
    model = _two_link()
    before = dict(os.environ)
    with pytest.raises(SettingsError, match=r"^controller nmpc_acados: .*\bmake\b") as err:
        make_controller("nmpc_acados", model, _rest(model), ControllerSettings.generic(2, tau_max=20.0, horizon=5))
    assert "\n" not in str(err.value) and dict(os.environ) == before
    assert list((tmp_path / "tmp").iterdir()) == []
    entries = (cache_dir / "acados").iterdir() if (cache_dir / "acados").exists() else ()
    assert [p.name for p in entries if not p.name.endswith(".lock")] == []


def test_the_environment_is_the_users_after_a_build_and_a_load(cache_dir, monkeypatch) -> None:
    """ACADOS_SOURCE_DIR, TERA_PATH, LD_LIBRARY_PATH are set only while the solver is generated."""
    _need("acados")
    _need("casadi")
    import os

    monkeypatch.setenv("ACADOS_SOURCE_DIR", "/nonexistent/a-users-acados")  # a user's own: kept, not used
    monkeypatch.setenv("LD_LIBRARY_PATH", "/nonexistent/lib")
    monkeypatch.delenv("TERA_PATH", raising=False)
    monkeypatch.delenv("ACADOS_PYTHON_INTERFACE_PATH", raising=False)
    model, s = _two_link(), ControllerSettings.generic(2, tau_max=20.0, horizon=3)
    before = dict(os.environ)
    c1 = make_controller("nmpc_acados", model, _rest(model), s)
    assert c1.build_info["generated"] and dict(os.environ) == before
    c2 = make_controller("nmpc_acados", model, _rest(model), s)
    assert not c2.build_info["generated"] and dict(os.environ) == before


def test_the_key_has_the_ocp_code_and_the_imported_casadi(monkeypatch) -> None:
    """The cache key hashes acados_build.py (the OCP's layout) and CasADi's version is the imported module's."""
    _need("acados")
    ca = _need("casadi")
    env = acados_build.require()
    assert env["versions"]["casadi"] == ca.__version__
    seen = []
    real = acados_build.cache.source_digest
    monkeypatch.setattr(acados_build.cache, "source_digest", lambda folder, names: (seen.append(names), real(folder, names))[1])
    spec = acados_build.OcpSpec(_two_link(), 3, 0.001, np.ones(4), np.ones(2), np.full(2, 20.0), 1.0, 1.0)
    acados_build.solver_key(spec, env)
    assert seen and {"casadi_dynamics.py", "acados_build.py"} <= set(seen[0])


def test_with_the_cache_off_a_build_generates_into_a_temporary_folder(monkeypatch) -> None:
    _need("acados")
    _need("casadi")
    monkeypatch.setenv("RIAPC_NO_CACHE", "1")
    c = make_controller("nmpc_acados", _two_link(), _rest(_two_link()), ControllerSettings.generic(2, tau_max=20.0, horizon=3))
    info = c.build_info
    assert info["generated"] and info["temporary"]
    assert not __import__("os").path.exists(info["folder"])  # removed once loaded; the solver still runs
    assert c._io.solve() in (0, 2, 3, 4)  # the library is mapped: a call returns a status, never a crash


def test_two_processes_building_at_once_generate_once(cache_dir) -> None:
    """Two builders of one key started together: the per-key lock lets one generate, the other loads."""
    _need("acados")
    _need("casadi")
    code = ("import sys; sys.path.insert(0, %r); from test_nmpc_acados import _two_link, _rest; "
            "from riapc.control.controllers import make_controller; from riapc.control.settings import ControllerSettings; "
            "c = make_controller('nmpc_acados', _two_link(), _rest(_two_link()), ControllerSettings.generic(2, tau_max=20.0, horizon=2)); "
            "print(c.build_info['generated'])") % str(__import__("pathlib").Path(__file__).parent)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for _ in range(2)]
    outs = sorted(p.communicate()[0].split()[-1] for p in procs)
    assert [p.returncode for p in procs] == [0, 0] and outs == ["False", "True"]


def test_old_solvers_are_pruned_past_the_newest_kept(tmp_path) -> None:
    """Past the KEEP newest, an entry unused for MAX_AGE_S goes (with its lock file); a recent one stays."""
    import os

    now = __import__("time").time()
    names = [f"{i:064x}" for i in range(acados_build.KEEP + 3)]
    for i, name in enumerate(names):  # names[0] the newest
        (tmp_path / name).mkdir()
        (tmp_path / f".{name}.lock").touch()
        # names[KEEP]: past the KEEP newest but used lately (kept); the two after it: old (deleted)
        age = 10.0 * i if i <= acados_build.KEEP else acados_build.MAX_AGE_S + 10.0 * i
        os.utime(tmp_path / name, (now - age, now - age))
    cache.prune_entries(tmp_path, acados_build.KEEP, acados_build.MAX_AGE_S)  # what a build runs after it
    left = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert left == sorted(names[: acados_build.KEEP + 1])
    assert not (tmp_path / f".{names[-1]}.lock").exists() and (tmp_path / f".{names[0]}.lock").exists()


def test_no_lq_gain_to_report(cache_dir) -> None:
    """The NMPC has no (A, B, K) in its step: riapc bench reports no gain error for it."""
    _need("acados")
    _need("casadi")
    from riapc.experiments import bench

    c = make_controller("nmpc_acados", _two_link(), _rest(_two_link()), ControllerSettings.generic(2, tau_max=20.0, horizon=3))
    assert c.gains is None and c.model_matrices is None and not bench._has_gains("nmpc_acados", c)
