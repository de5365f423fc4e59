"""The PUMA-560 against published values, Pinocchio identities, perturbed copies, other arms."""

import numpy as np
import pinocchio as pin
import pytest

import numerics

from riapc.model import robots

QZ = np.zeros(6)
QN = np.array([0, np.pi / 4, -np.pi, 0, np.pi / 4, 0])
QS = np.array([0, 0, -np.pi / 2, 0, 0, 0])


@pytest.fixture(scope="module")
def puma():
    return robots.puma560()


def printed(*literals: str) -> tuple[np.ndarray, np.ndarray]:
    """Published values as printed: (values, half a unit of each one's last printed digit).

    A literal without a decimal point ("0") is a structural zero of the model: its tolerance is 0,
    and the caller adds the rounding of its own computation.
    """
    values = np.array([float(x) for x in literals])
    half = []
    for x in literals:
        mantissa, _, exponent = x.lower().partition("e")
        decimals = len(mantissa.partition(".")[2]) if "." in mantissa else None
        half.append(0.0 if decimals is None else 0.5 * 10.0 ** (-decimals + int(exponent or 0)))
    return values, np.array(half)


def assert_matches_printed(got: np.ndarray, literals, terms: int) -> None:
    """|got - published| <= half a unit of its last printed digit + gamma(terms) |got| (our rounding)."""
    ref, half = printed(*literals)
    bound = half + numerics.gamma(terms) * (np.abs(got) + np.abs(got).max())
    assert np.all(np.abs(got - ref) <= bound), (got - ref, bound)


# Literature values: Corke's Robotics Toolbox, mdl_puma560 (Armstrong, Khatib and Burdick 1986 as
# reconciled in Corke and Armstrong-Helouvry, ICRA 1994): p560.gravload(q), p560.inertia(q).
# Tolerance: half a unit of each value's last printed digit (printed(), below), plus our rounding.
@pytest.mark.parametrize(
    "q, g_ref",
    [
        (QZ, ["0", "37.483667", "0.248929", "0", "0", "0"]),
        (QN, ["0", "31.63988", "6.035138", "0", "0.028253", "0"]),
        (QS, ["0", "46.006938", "8.7722", "0", "0.028253", "0"]),
    ],
    ids=["qz", "qn", "qs"],
)
def test_gravity_matches_corke(puma, q, g_ref):
    g = pin.computeGeneralizedGravity(puma, puma.createData(), q)
    assert_matches_printed(g, g_ref, 36)  # RNEA over 6 links: 6 chained 6-term products each


def test_mass_matrix_diagonal_matches_corke():
    rigid = robots.puma560(motor_inertia=False)
    M = pin.crba(rigid, rigid.createData(), QN)
    assert_matches_printed(np.diag(M), ["2.875345", "2.088927", "0.360968", "1.741e-3", "6.42e-4", "4.0e-5"], 36)  # CRBA: as RNEA
    with_motors = robots.puma560()
    M = pin.crba(with_motors, with_motors.createData(), QN)
    assert_matches_printed(np.diag(M), ["3.659375", "4.413742", "0.937842", "0.192532", "0.171348", "0.194105"], 36)  # CRBA


def test_armature_is_reflected_motor_inertia(puma):
    assert np.allclose(puma.armature, robots.PUMA560_GEAR**2 * robots.PUMA560_JM)


@pytest.mark.parametrize("seed", range(3))
def test_identities(puma, seed):
    rng = np.random.default_rng(seed)
    d = puma.createData()
    q, v, a = rng.uniform(-1, 1, 6), rng.normal(size=6), rng.normal(size=6)
    g = pin.computeGeneralizedGravity(puma, d, q)
    assert np.all(np.abs(pin.rnea(puma, d, q, np.zeros(6), np.zeros(6)) - g) <= 2 * numerics.gamma(36) * np.abs(g).sum())  # two RNEA passes, each gamma(36)
    tau = pin.rnea(puma, d, q, v, a).copy()
    M = pin.crba(puma, d, q)
    M = np.triu(M) + np.triu(M, 1).T  # crba fills only the upper triangle
    # aba inverts rnea: both backward stable, so a's error is cond-scaled rounding of tau = M a + b
    bound = 2 * numerics.gamma(36) * np.linalg.norm(np.linalg.inv(M), 2) * (np.linalg.norm(M, 2) * np.linalg.norm(a) + np.linalg.norm(tau))
    assert np.linalg.norm(pin.aba(puma, d, q, v, tau) - a) <= bound
    assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0


def test_ee_frame_and_limits(puma):
    assert puma.existFrame("ee") and puma.nv == 6
    assert np.allclose(np.rad2deg(puma.upperPositionLimit), [160, 225, 45, 170, 100, 266])
    assert np.allclose(puma.effortLimit, robots.PUMA560_TAU_MAX)
    d = puma.createData()
    pin.framesForwardKinematics(puma, d, QZ)
    # Corke's p560.fkine(qz) (no base offset) is transl(0.4521, -0.15005, 0.4318): x = a2 + a3,
    # y = -d3, z = d4; with d1 = 0.67183 in the first DH row, z = d1 + d4.
    oMee = d.oMf[puma.getFrameId("ee")]
    exact = np.array([0.4521, -0.15005, 0.67183 + 0.4318])  # sums of DH lengths: exact up to rounding
    assert np.all(np.abs(oMee.translation - exact) <= numerics.gamma(18) * np.abs(exact).sum())  # 6 SE3 products, 3-term rows


def test_perturbed_copy_leaves_original(puma):
    g0 = pin.computeGeneralizedGravity(puma, puma.createData(), QZ).copy()
    p = robots.perturbed(puma, mass_scale=1.2, length_scale=1.05, payload_mass=2.0, payload_offset=(0, 0, 0.1))
    assert np.allclose(pin.computeGeneralizedGravity(puma, puma.createData(), QZ), g0)  # untouched
    gp = pin.computeGeneralizedGravity(p, p.createData(), QZ)
    assert gp[1] > 1.2 * g0[1]  # heavier, longer, with a payload
    assert p.nv == 6 and sum(i.mass for i in p.inertias) == pytest.approx(1.2 * sum(robots.PUMA560_MASS) + 2.0)


def test_payload_gravity_is_exact(puma):
    """A 1 kg point payload at the wrist adds m g times its horizontal lever at qz."""
    p = robots.perturbed(puma, payload_mass=1.0)
    dg = pin.computeGeneralizedGravity(p, p.createData(), QZ) - pin.computeGeneralizedGravity(puma, puma.createData(), QZ)
    # a difference of two RNEA gravity vectors: each within gamma(36) |g| (6 chained 6-term products)
    tol = numerics.gamma(36) * (np.abs(pin.computeGeneralizedGravity(puma, puma.createData(), QZ)) * 2 + np.abs(dg)) + 9.81 * numerics.EPS
    assert dg[1] == pytest.approx(9.81 * 0.4521, rel=0, abs=tol[1])  # lever a2 + a3 about joint 2
    assert dg[2] == pytest.approx(9.81 * 0.0203, rel=0, abs=tol[2])  # lever a3 about joint 3


def test_per_link_scales(puma):
    scale = np.ones(6)
    scale[2] = 2.0
    p = robots.perturbed(puma, mass_scale=scale)
    assert p.inertias[3].mass == pytest.approx(2 * puma.inertias[3].mass)
    assert p.inertias[2].mass == pytest.approx(puma.inertias[2].mass)


@pytest.mark.parametrize("kwargs, word", [
    ({"mass_scale": -1.0}, "mass_scale"), ({"length_scale": [1, 1]}, "length_scale"),
    ({"payload_mass": -0.1}, "payload_mass"), ({"payload_offset": (0, 0)}, "payload_offset"),
    ({"payload_mass": 1.0, "payload_frame": "nope"}, "payload_frame"),
])
def test_perturbed_errors_name_the_argument(puma, kwargs, word):
    with pytest.raises(robots.RobotError, match=word):
        robots.perturbed(puma, **kwargs)


def test_friction_opposes_motion():
    f = robots.PUMA560_FRICTION
    v = np.array([1.0, -1.0, 0.0, 1e-3, -1e-3, 2.0])
    tau_f = robots.friction_torque(f, v)
    assert np.all(np.sign(tau_f[v != 0]) == np.sign(v[v != 0])) and tau_f[2] == 0.0
    assert tau_f[0] == pytest.approx(62.6111**2 * 1.48e-3 + 62.6111 * 0.395)


@pytest.mark.parametrize("name, n", [("puma560", 6), ("ur5", 6), ("panda", 9)])
def test_load_by_name(name, n):
    m = robots.load(name)
    assert m.nv == n and m.existFrame("ee")
    assert name in robots.available()


def test_load_any_urdf(tmp_path):
    urdf = robots.example_robot_data_dir() / "ur_description/urdf/ur5_robot.urdf"
    assert urdf.is_file()  # located through the installed package, no hard-coded path
    m = robots.load(str(urdf))
    assert m.nv == 6 and m.existFrame("ee")


@pytest.mark.parametrize("bad, word", [("nosuchrobot", "unknown"), ("/no/such/file.urdf", "does not exist")])
def test_load_errors(bad, word):
    with pytest.raises(robots.RobotError, match=word):
        robots.load(bad)


def test_bad_urdf_is_a_clear_error(tmp_path):
    f = tmp_path / "broken.urdf"
    f.write_text("<robot name='x'><link name=")
    with pytest.raises(robots.RobotError, match="cannot read URDF"):
        robots.load(str(f))


def test_shared_model_is_one_read_only_instance():
    a, b = robots.shared("puma560"), robots.shared("puma560")
    assert a is b and a.nv == 6
    p = robots.perturbed(a, mass_scale=2.0)  # perturbed copies, the shared model is untouched
    assert p is not a and a.inertias[2].mass == pytest.approx(robots.PUMA560_MASS[1])
