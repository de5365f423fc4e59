"""riapc.experiments.verify: python-control check of the gains, spectral radii and margins along the reference.

Measured values quoted in comments come from the runs of these tests (PUMA-560 default reference,
paper settings, Euler discretisation, h = 1 ms) and from docs/verify.md.
"""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from riapc.model import robots, trajectory
from riapc.experiments import verify
from riapc.control.controllers import Controller
from riapc.control.linearize import Linearizer
from riapc.control.settings import ControllerSettings


@pytest.fixture(scope="module")
def model() -> pin.Model:
    return robots.puma560()


@pytest.fixture(scope="module")
def reference() -> trajectory.Reference:
    return trajectory.default_reference("puma560")


@pytest.fixture(scope="module")
def settings() -> ControllerSettings:
    return ControllerSettings()


@pytest.fixture(scope="module")
def plant(model: pin.Model) -> pin.Model:
    return robots.perturbed(model, payload_mass=2.0, mass_scale=1.1, length_scale=1.02)


@pytest.fixture(scope="module")
def result(model, reference, settings, plant) -> verify.VerifyResult:
    # 11 points over the whole 23.5 s (every 2.35 s); the controller is stepped at all 23 501 samples.
    return verify.verify(model, reference, settings, plant, stride=2350, progress=False)


def _matrices(model, reference, settings, k):
    n = model.nv
    A, B = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n))
    Linearizer(model, settings.sample_time, settings.discretization).discrete(
        reference.q[k], reference.qd[k], reference.tau[k], A, B)
    return A, B


def _radius(A, B, K):
    return float(np.max(np.abs(np.linalg.eigvals(A - B @ K))))


class _Scaled:
    """A controller whose reported gains are scaled by ``c`` (a wrong / destabilising gain)."""

    def __init__(self, inner, c):
        self.inner, self.c = inner, c

    def step(self, t, q, qd):
        return self.inner.step(t, q, qd)

    @property
    def gains(self):
        K_lq, K_ml = self.inner.gains
        return self.c * K_lq, self.c * K_ml


# ------------------------------------------------------------------------------------------ nominal
def test_nominal_gains_match_dlqr(result):
    s = result.summary
    assert s["points"] == result.points == 11
    # verify's own pass criterion (GAIN_TOLERANCE, the product's threshold, far above the DARE
    # perturbation bound of the ML problem at these points: tests/numerics.py, test_native.py)
    assert s["gain_rel_err_max"]["lq"] <= verify.GAIN_TOLERANCE
    assert s["gain_rel_err_max"]["ml"] <= verify.GAIN_TOLERANCE
    # the same scipy DARE (python-control without slycot) but for riapc's symmetrisation 0.5 (P + P^T): K moves
    # by at most QZ's asymmetry, i.e. its forward error on the LQ problem (its DARE bound is 1.2e-7 relative, the
    # residual's rounding included; the asymmetry is its antisymmetric part, a rounding-level 1e-13 when cond G ~ 4)
    assert np.all(result.gain_rel_err["lq_exact"] <= 1e-12)
    # solver-free optimality by control.dlyap, judged by the same criterion
    assert np.max(result.gain_rel_err["lq_stationarity"]) <= verify.GAIN_TOLERANCE
    assert np.max(result.gain_rel_err["ml_stationarity"]) <= verify.GAIN_TOLERANCE


def test_nominal_spectral_radii_below_one(result):
    r = result.summary["spectral_radius_max"]
    # Measured: lq 0.998002, ml 0.999836, interpolated 0.999836 (worst a = 1: the ML end).
    for key in ("lq", "ml", "interpolated"):
        assert r[key] < 1.0, key
    assert r["interpolated"] >= max(r["lq"], r["ml"]) - 1e-12
    assert result.radius_alpha.shape == (11, 11)
    np.testing.assert_allclose(result.radius_alpha[:, 0], result.radius["lq"])
    np.testing.assert_allclose(result.radius_alpha[:, -1], result.radius["ml"])


def test_margins_positive_finite(result):
    s = result.summary
    # Measured: min |GM| 7.68 dB (joint 2, a downward margin: g = 0.41), min PM 70.87 deg (joint 2).
    assert np.isfinite(s["gain_margin_min_db"]) and s["gain_margin_min_db"] > 3.0
    assert np.isfinite(s["phase_margin_min_deg"]) and s["phase_margin_min_deg"] > 45.0
    assert result.gain_margin_db.shape == result.phase_margin_deg.shape == (11, 6)
    assert np.all(np.isfinite(result.gain_margin_db)) and np.all(np.isfinite(result.phase_margin_deg))


# ------------------------------------------------------------------------------------------ uncertain
def test_uncertain_plant(result):
    r = result.summary["spectral_radius_max"]
    # Measured with payload 2 kg, mass x1.1, lengths x1.02: LQ 0.998808 -- robustly stable.
    assert r["uncertain_lq"] < 1.0
    # The pure ML gain (a = 1) is NOT: radius up to 1.0000963 (a slow real mode, growth ~0.096 1/s)
    # at 10 of these 11 points (45 of 48 at stride 500); every a <= 0.9 of the grid is stable
    # (worst 0.99965).  verify flags exactly that.
    u = result.uncertain_radius_alpha
    assert np.all(u[:, :-1] < 1.0)
    assert np.max(u[:, -1]) > 1.00005 and np.mean(u[:, -1] > 1.0) > 0.5
    assert r["uncertain_interpolated"] > 1.0
    assert any("uncertain_interpolated" in f for f in result.failures())
    assert not any(f.startswith("spectral radius lq") or "uncertain_lq" in f for f in result.failures())


def test_no_plant_means_nominal(model, reference, settings):
    res = verify.verify(model, reference, settings, None, stride=400, t_end=2.5, progress=False)
    np.testing.assert_allclose(res.radius["uncertain_lq"], res.radius["lq"], rtol=1e-12)
    assert res.passed, res.failures()


# ------------------------------------------------------------------------------------------ it can fail
def test_wrong_gain_is_flagged(model, reference, settings):
    other = settings.replace(input_weight=tuple(2.0 * np.asarray(settings.input_weight)))
    wrong = Controller("iapc", model, reference, other)
    res = verify.verify(model, reference, settings, None, stride=1000, t_end=3.0, controller=wrong, progress=False)
    # Measured (W doubled): lq 0.222, ml 0.0062 (the ML gain, W' = 1e4 W, is less sensitive to W);
    # the dlyap stationarity test sees it too: lq 0.32, ml 0.0082.
    assert res.summary["gain_rel_err_max"]["lq"] > 1e-1
    assert res.summary["gain_rel_err_max"]["ml"] > 1e-3
    assert np.all(res.gain_rel_err["lq_stationarity"] > 1e-1)
    assert np.all(res.gain_rel_err["ml_stationarity"] > 1e-3)
    assert not res.passed
    assert "FAIL" in verify.format_table(res)


def test_destabilising_gain_is_flagged(model, reference, settings):
    inner = Controller("iapc", model, reference, settings)
    # x300 is beyond the LQ loop's upward margin at the Nyquist frequency (44.9 dB = x176, joint 1).
    res = verify.verify(model, reference, settings, None, stride=1000, t_end=2.0,
                        controller=_Scaled(inner, 300.0), progress=False)
    assert res.summary["spectral_radius_max"]["lq"] > 1.0
    assert res.summary["spectral_radius_max"]["interpolated"] > 1.0
    assert any("spectral radius lq" in f for f in res.failures())
    assert np.all(np.isinf(res.gain_rel_err["lq_stationarity"]))


def test_spectral_radius_direct(model, reference, settings):
    A, B = _matrices(model, reference, settings, 5000)
    K, _ = verify.dlqr_gains(A, B, settings)
    h = settings.sample_time
    assert verify.spectral_radius(A, B, K, h) == pytest.approx(_radius(A, B, K), abs=1e-12)
    assert verify.spectral_radius(A, B, K, h) < 1.0
    assert verify.spectral_radius(A, B, 0.0 * K, h) > 1.0  # the open loop (gravity) is unstable
    assert verify.spectral_radius(A, B, 300.0 * K, h) > 1.0
    with pytest.raises(verify.VerifyError, match="K"):
        verify.spectral_radius(A, B, K.T, h)


# ------------------------------------------------------------------------------------------ margin definition
@pytest.mark.parametrize("k", [0, 14000])
def test_margins_are_where_the_loop_reaches_the_unit_circle(model, reference, settings, k):
    """The definition, checked by eigenvalues: K_i -> g K_i and K_i -> e^{-j phi} K_i."""
    A, B = _matrices(model, reference, settings, k)
    K, _ = verify.dlqr_gains(A, B, settings)
    gm, pm = verify.loop_margins(A, B, K, settings.sample_time)
    assert np.all(np.isfinite(gm)) and np.all(np.isfinite(pm))

    def radius(i, c):
        Kc = K.astype(complex)
        Kc[i] *= c
        return _radius(A, B, Kc)

    for i in range(model.nv):
        g = 10.0 ** (gm[i] / 20.0)
        toward, away = (1 - 1e-3, 1 + 1e-3) if g > 1 else (1 + 1e-3, 1 - 1e-3)
        assert radius(i, g * toward) < 1.0 < radius(i, g * away), (i, gm[i])
        phi = np.deg2rad(pm[i])
        assert radius(i, np.exp(-1j * (phi - 1e-3))) < 1.0 < radius(i, np.exp(-1j * (phi + 1e-3))), (i, pm[i])


def test_lmt_radii_python_control_vs_tail_closed_loop(model, reference, settings, plant):
    """The LT/LMT loop with the tail (issue 14 item 4): python-control's closed loop of the dynamic law
    has riapc's tail.closed_loop radii; LM's weights give LM's interpolated radius, the pure tail
    max(rho(A - B K_ML), rho(Phi_LQ))."""
    from riapc.experiments.verify.checks import interpolated_radii, lmt_radii, lmt_weights
    from riapc.control import riccati

    w = lmt_weights(6)
    assert w.shape == (21, 3) and np.allclose(w.sum(axis=1), 1.0) and w.min() >= 0.0
    k = reference.index(4.8)
    lin = Linearizer(model, settings.sample_time)
    A, B = np.zeros((12, 12)), np.zeros((12, 6))
    lin.discrete(reference.q[k], reference.qd[k], reference.tau[k], A, B)
    V, W = np.diag(settings.state_weight), np.diag(settings.input_weight)
    K_lq = riccati.lq_gain(A, B, riccati.solve_dare(A, B, V, W), W)
    Wm = settings.ml_input_factor * W
    K_ml = riccati.lq_gain(A, B, riccati.solve_dare(A, B, settings.ml_state_factor * V, Wm), Wm)
    radii, mismatch = lmt_radii(A, B, K_lq, K_ml, settings.sample_time, w)
    assert mismatch <= 1e-10 and radii.max() < 1.0
    lm_rows = np.flatnonzero(w[:, 2] == 0.0)  # lambda_T = 0: LM's segment
    lm = interpolated_radii(A, B, K_lq, K_ml, settings.sample_time, w[lm_rows, 1])
    np.testing.assert_allclose(radii[lm_rows], lm, rtol=0, atol=1e-10)
    pure = int(np.flatnonzero(w[:, 2] == 1.0)[0])
    rho = lambda M: np.abs(np.linalg.eigvals(M)).max()
    assert radii[pure] == pytest.approx(max(rho(A - B @ K_ml), rho(A - B @ K_lq)), abs=1e-10)


# ------------------------------------------------------------------------------------------ output
def test_write_json_and_pngs(result, tmp_path):
    paths = verify.write(result, tmp_path / "out")
    data = json.loads(paths["json"].read_text())
    assert set(data) == {"points", "gain_rel_err_max", "spectral_radius_max", "gain_margin_min_db",
                         "phase_margin_min_deg", "lmt_radius_mismatch"}
    assert isinstance(data["points"], int) and data["points"] == 11
    assert set(data["gain_rel_err_max"]) == {"lq", "ml"}
    assert set(data["spectral_radius_max"]) == {"lq", "ml", "interpolated", "uncertain_lq",
                                                "uncertain_interpolated", "lmt", "uncertain_lmt"}
    assert data["lmt_radius_mismatch"] <= 1e-8
    for v in list(data["gain_rel_err_max"].values()) + list(data["spectral_radius_max"].values()):
        assert isinstance(v, float)
    assert isinstance(data["gain_margin_min_db"], float) and isinstance(data["phase_margin_min_deg"], float)
    for key in ("radius_png", "margins_png"):
        png = paths[key].read_bytes()
        assert len(png) > 1000 and png[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list((tmp_path / "out").glob(".*tmp"))  # no temp files left behind


def test_format_table(result):
    text = verify.format_table(result)
    assert "11 points" in text
    assert "spectral radius uncertain_lq" in text and "phase margin" in text
    assert text.count("PASS") >= 10 and "FAIL" in text  # the uncertain ML end, see above


def test_progress_callback(model, reference, settings):
    calls = []
    verify.verify(model, reference, settings, stride=50, t_end=0.1, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 3), (2, 3), (3, 3)]


# ------------------------------------------------------------------------------------------ arguments
def test_bad_arguments(model, reference, settings):
    with pytest.raises(verify.VerifyError, match="stride"):
        verify.verify(model, reference, settings, stride=0)
    with pytest.raises(verify.VerifyError, match="alpha_grid"):
        verify.verify(model, reference, settings, alpha_grid=1)
    with pytest.raises(verify.VerifyError, match="t_end"):
        verify.verify(model, reference, settings, t_end=float("nan"))
    with pytest.raises(TypeError, match="settings"):
        verify.verify(model, reference, {"sample_time": 0.001})
    with pytest.raises(TypeError, match="controller_model"):
        verify.verify("puma560", reference, settings)
    with pytest.raises(verify.VerifyError, match="reference"):
        verify.verify(model, reference, settings.replace(sample_time=0.002))
    with pytest.raises(TypeError, match="result"):
        verify.write({"points": 1}, "/nonexistent")
    assert issubclass(verify.VerifyError, ValueError)


# ------------------------------------------------------------------------------------------ not 6 joints
def _planar(n: int) -> pin.Model:
    m = pin.Model()
    parent = 0
    for j in range(n):
        place = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.0 if j == 0 else 0.4]))
        parent = m.addJoint(parent, pin.JointModelRY(), place, f"j{j + 1}")
        m.appendBodyToJoint(parent, pin.Inertia(2.0, np.array([0.0, 0.0, 0.2]), np.diag([0.03, 0.03, 0.002])), pin.SE3.Identity())
    m.addFrame(pin.Frame("ee", parent, 0, pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.4])), pin.FrameType.OP_FRAME))
    m.armature = np.full(n, 0.05)
    return m


def test_two_joint_arm():
    m = _planar(2)
    h = 0.001
    t = np.arange(0.0, 0.5, h)
    q = np.stack([0.3 + 0.2 * np.sin(2 * t), -0.4 + 0.1 * np.cos(3 * t)], axis=1)
    qd = np.stack([0.4 * np.cos(2 * t), -0.3 * np.sin(3 * t)], axis=1)
    qdd = np.stack([-0.8 * np.sin(2 * t), -0.9 * np.cos(3 * t)], axis=1)
    ref = trajectory.Reference.from_joint_samples(m, h, q, qd, qdd)
    s = ControllerSettings.generic(2, tau_max=50.0)
    res = verify.verify(m, ref, s, robots.perturbed(m, payload_mass=0.5), stride=100, alpha_grid=5, progress=False)
    assert res.points == 5
    assert res.gain_margin_db.shape == (5, 2)
    assert res.summary["gain_rel_err_max"]["lq"] <= 1e-6
    assert res.summary["spectral_radius_max"]["lq"] < 1.0


def test_shipped_uncertain_scenario_every_radius_below_one():
    """`riapc verify uncertain` on the shipped scenario (0.25 kg payload, masses x1.1, lengths x1.02):
    every spectral radius < 1 and the gains within 1e-6 of control.dlqr.  Measured with
    `riapc verify uncertain --stride 200`: uncertain_interpolated 0.999850, ml 0.999836,
    gain errors 5.4e-10 (lq), 4.8e-8 (ml)."""
    from riapc.experiments import scenario

    sc = scenario.load("uncertain")
    res = verify.verify(sc.controller_model, sc.reference, sc.controller_settings, sc.plant_model,
                        stride=400, alpha_grid=6, progress=False)
    radii = res.summary["spectral_radius_max"]
    assert all(v < 1.0 for v in radii.values()), radii
    assert res.summary["gain_rel_err_max"]["lq"] < 1e-6 and res.summary["gain_rel_err_max"]["ml"] < 1e-6
    assert res.passed
