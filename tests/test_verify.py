"""verify_orbit and floquet_multipliers on orbits known in closed form.

Every expected number comes from an analytic formula: the normal modes of a linear
system (scipy.linalg.eigh of K and M), and the period of the simple pendulum from the
complete elliptic integral of the first kind.
"""

import casadi as cs
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import scipy.special

import lsm_ocp
from lsm_ocp import VerifyOptions, verify_orbit, verify_orbits
from lsm_ocp.orbit.verify import CLOSURE_TOL, Verification, floquet_multipliers, segment_check

# -- a linear system: constant M, quadratic V about an equilibrium away from the origin

INERTIA = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 1.5]])  # kg m^2
STIFFNESS = np.array([[3.0, -1.0, 0.0], [-1.0, 2.5, -0.5], [0.0, -0.5, 4.0]])  # N m / rad
QBAR = np.array([0.3, -0.2, 0.1])  # rad
ENERGY = 0.7  # J above the equilibrium


@pytest.fixture(scope="module")
def linear():
    """The system, its angular frequencies omega (rad/s, ascending) and mode shapes."""
    q = cs.SX.sym("q", 3)
    d = q - QBAR
    V = 0.5 * cs.dot(d, cs.mtimes(cs.DM(STIFFNESS), d))
    system = lsm_ocp.MechanicalSystem(q, cs.SX(cs.DM(INERTIA)), V, name="linear-3")
    omega_squared, shapes = scipy.linalg.eigh(STIFFNESS, INERTIA)
    return system, np.sqrt(omega_squared), shapes


def normal_mode(shapes, k):
    """Amplitude a and brake point qbar + a phi_k of mode k at ENERGY: E = a^2/2 phi K phi."""
    phi = shapes[:, k]
    amplitude = np.sqrt(2 * ENERGY / (phi @ STIFFNESS @ phi))
    return amplitude, QBAR + amplitude * phi


def exact_state(shapes, omega, k, t):
    """x(t) = (q, p) of q(t) = qbar + a phi_k cos(omega_k t), p = M qdot."""
    amplitude, _ = normal_mode(shapes, k)
    phi = shapes[:, k]
    q = QBAR + amplitude * phi * np.cos(omega[k] * t)
    p = -amplitude * omega[k] * (INERTIA @ phi) * np.sin(omega[k] * t)
    return q, p


@pytest.mark.parametrize("method", ["cvodes", "dop853"])
@pytest.mark.parametrize("k", [0, 1, 2])
def test_normal_mode_of_a_linear_system_at_its_exact_period(linear, k, method):
    system, omega, shapes = linear
    _, q0 = normal_mode(shapes, k)
    result = verify_orbit(system, q0, 2 * np.pi / omega[k], QBAR, method=method)
    assert result.passed
    assert result.closure_error <= 1e-9
    assert result.rest_points == 2
    assert result.energy_drift <= 1e-8
    # the orbit passes through qbar at T/4: min V - V(qbar) = 0
    assert abs(result.potential_gap) <= 1e-10
    assert result.equilibrium_error <= 1e-9  # q(T/4) = qbar
    assert result.symmetry_error <= 1e-9  # q(T/2) = 2 qbar - q0
    assert (result.method, result.rtol, result.atol) == (method, 1e-12, 1e-12)


def test_wrong_period_of_a_linear_system_matches_the_closed_form(linear):
    """At 1.1 T the state has not come back; each measure equals its closed form."""
    system, omega, shapes = linear
    k = 1
    _, q0 = normal_mode(shapes, k)
    period = 1.1 * 2 * np.pi / omega[k]
    result = verify_orbit(system, q0, period, QBAR)
    q, p = exact_state(shapes, omega, k, period)
    expected_closure = np.linalg.norm(np.r_[q - q0, p])
    assert expected_closure > 0.1  # the case under test: far from closing
    assert result.closure_error == pytest.approx(expected_closure, rel=1e-7)
    assert not result.passed
    # p = 0 at t = 0, T/2 and T, all inside [0, 1.1 T)
    assert result.rest_points == 3
    q_quarter, _ = exact_state(shapes, omega, k, period / 4)
    assert result.equilibrium_error == pytest.approx(np.linalg.norm(q_quarter - QBAR), rel=1e-7)
    q_half, _ = exact_state(shapes, omega, k, period / 2)
    assert result.symmetry_error == pytest.approx(
        np.linalg.norm(q_half - (2 * QBAR - q0)), rel=1e-6
    )
    assert result.energy_drift <= 1e-8  # the energy is conserved whatever the period


def matched(computed, expected):
    """The computed values reordered to pair with the expected ones (closest overall)."""
    distance = np.abs(np.asarray(expected)[:, None] - np.asarray(computed)[None, :])
    rows, columns = scipy.optimize.linear_sum_assignment(distance)
    return np.asarray(computed)[columns[np.argsort(rows)]]


@pytest.mark.parametrize("k", [0, 1, 2])
def test_floquet_multipliers_of_a_normal_mode_of_a_linear_system(linear, k):
    """Monodromy exp(A T) of a linear system: multipliers exp(+-i omega_j T) for every j,
    so a pair at exactly 1 for the mode itself (T = 2 pi / omega_k)."""
    system, omega, shapes = linear
    _, q0 = normal_mode(shapes, k)
    period = 2 * np.pi / omega[k]
    multipliers = floquet_multipliers(system, q0, period)
    assert multipliers.shape == (6,)
    np.testing.assert_allclose(np.abs(multipliers), 1.0, atol=1e-9)
    expected = np.r_[np.exp(1j * omega * period), np.exp(-1j * omega * period)]
    np.testing.assert_allclose(matched(multipliers, expected), expected, atol=1e-8)
    assert np.sum(np.abs(multipliers - 1) <= 1e-8) == 2  # only the mode's own pair at 1


def test_floquet_multipliers_of_a_linear_system_at_any_time(linear):
    """The same closed form at a time that is no period of any mode."""
    system, omega, _ = linear
    period = 1.234
    multipliers = floquet_multipliers(system, QBAR + np.array([0.1, 0.0, -0.05]), period)
    expected = np.r_[np.exp(1j * omega * period), np.exp(-1j * omega * period)]
    np.testing.assert_allclose(matched(multipliers, expected), expected, atol=1e-8)
    assert np.min(np.abs(multipliers - 1)) > 0.1  # none at 1 here


# -- the simple pendulum: M = m l^2, V = m g l (1 - cos q) --------------------------------

MASS, LENGTH, GRAVITY = 0.4, 1.3, 9.81  # kg, m, m/s^2


@pytest.fixture(scope="module")
def pendulum():
    q = cs.SX.sym("q", 1)
    m, l, g = cs.SX.sym("mass"), cs.SX.sym("length"), cs.SX.sym("gravity")
    return lsm_ocp.MechanicalSystem(
        q,
        m * l**2,
        m * g * l * (1 - cs.cos(q[0])),
        params={"mass": (m, MASS), "length": (l, LENGTH), "gravity": (g, GRAVITY)},
        name="simple-pendulum",
        periodic=True,
    )


def pendulum_period(amplitude, length=LENGTH, gravity=GRAVITY):
    """T = 4 sqrt(l/g) K(k), k = sin(q0/2); scipy's ellipk takes m = k^2."""
    return 4 * np.sqrt(length / gravity) * scipy.special.ellipk(np.sin(amplitude / 2) ** 2)


@pytest.mark.parametrize("method", ["cvodes", "dop853", "auto"])
@pytest.mark.parametrize("amplitude", [0.3, 2.0, 3.0])
def test_pendulum_at_its_elliptic_integral_period(pendulum, amplitude, method):
    period = pendulum_period(amplitude)
    result = verify_orbit(pendulum, [amplitude], period, [0.0], method=method)
    assert result.passed
    assert result.closure_error <= 1e-8
    assert result.rest_points == 2
    assert result.energy_drift <= 1e-8
    assert 0.0 <= result.potential_gap <= 1e-10  # through q = 0, where V = 0 is its minimum
    assert result.symmetry_error <= 1e-8  # q(T/2) = -q0
    assert result.equilibrium_error <= 1e-8  # q(T/4) = 0


@pytest.mark.parametrize("amplitude", [0.3, 2.0, 3.0])
def test_pendulum_slightly_off_its_period_fails(pendulum, amplitude):
    """At T (1 + 1e-4) the pendulum has swung on from rest at q0 for dt = 1e-4 T: p(dt) =
    -m g l sin(q0) dt to first order (the second-order term vanishes as qdot(0) = 0)."""
    period = pendulum_period(amplitude)
    result = verify_orbit(pendulum, [amplitude], period * (1 + 1e-4), [0.0])
    assert not result.passed
    expected = MASS * GRAVITY * LENGTH * np.sin(amplitude) * period * 1e-4
    assert result.closure_error == pytest.approx(expected, rel=1e-5)


def test_pendulum_parameters_are_taken_from_params(pendulum):
    """A shorter pendulum given through `params`: its own period closes, the default's not."""
    length = 0.8
    params = [MASS, length, GRAVITY]
    period = pendulum_period(2.0, length=length)
    assert verify_orbit(pendulum, [2.0], period, [0.0], params=params).closure_error <= 1e-8
    assert not verify_orbit(pendulum, [2.0], pendulum_period(2.0), [0.0], params=params).passed
    assert not verify_orbit(pendulum, [2.0], period, [0.0]).passed  # default length 1.3 m


def test_floquet_multipliers_of_the_pendulum(pendulum):
    """One degree of freedom: both multipliers are 1 (time shift and energy), a Jordan
    block as the period depends on the energy, so their sum (the trace of the monodromy
    matrix) is 2 and their product (its determinant, symplectic) is 1."""
    multipliers = floquet_multipliers(pendulum, [2.0], pendulum_period(2.0))
    assert multipliers.shape == (2,)
    assert abs(np.sum(multipliers) - 2) <= 1e-7
    assert abs(np.prod(multipliers) - 1) <= 1e-8
    np.testing.assert_allclose(multipliers, 1.0, atol=1e-3)  # a Jordan block splits by sqrt(tol)


def test_unknown_method_is_refused(pendulum):
    with pytest.raises(ValueError, match="method must be one of"):
        verify_orbit(pendulum, [1.0], pendulum_period(1.0), [0.0], method="rk4")


# -- the tolerances in force (`VerifyOptions`) --------------------------------------------


def _verification(**fields):
    """A Verification that passes or fails only by its closure or polished figures."""
    base = dict(
        closure_error=1e-7,
        energy_drift=0.0,
        rest_points=2,
        potential_gap=0.0,
        symmetry_error=0.0,
        equilibrium_error=0.0,
        method="cvodes",
        rtol=1e-12,
        atol=1e-12,
    )
    return Verification(**{**base, **fields})


def test_passed_follows_the_tolerances_the_verification_records():
    loose = VerifyOptions(closure_tol=1e-6, segment_tol=1e-6)
    assert _verification(closure_tol=loose.closure_tol).passed
    assert not _verification().passed  # the defaults: closure_tol 1e-8
    assert _verification().closure_tol == CLOSURE_TOL
    by_segments = dict(
        closure_error=1.0, polished_defect=1e-7, polish_distance=1e-7, decided_by="segments"
    )
    assert _verification(**by_segments, segment_tol=loose.segment_tol).passed
    assert not _verification(**by_segments).passed  # segment_tol 1e-8
    record = _verification(closure_tol=1e-6).to_dict()
    assert record["closure_tol"] == 1e-6 and record["passed"]
    assert Verification.from_dict(record) == _verification(closure_tol=1e-6)


def test_verify_orbit_and_verify_orbits_record_the_options_in_force(pendulum):
    period = pendulum_period(0.3)
    options = VerifyOptions(closure_tol=1e-6, segment_tol=1e-7)
    alone = verify_orbit(pendulum, [0.3], period, [0.0], options=options)
    assert (alone.closure_tol, alone.segment_tol) == (1e-6, 1e-7) and alone.passed
    assert verify_orbit(pendulum, [0.3], period, [0.0]).closure_tol == CLOSURE_TOL
    together = verify_orbits(
        pendulum, [[0.3], [0.4]], [period, pendulum_period(0.4)], [0.0], options=options
    )
    assert all(check.closure_tol == 1e-6 and check.segment_tol == 1e-7 for check in together)


def test_segment_growth_sets_the_number_of_segments():
    system = lsm_ocp.library.get("double-pendulum-s1")
    mode = lsm_ocp.solve_mode(system, 1, 0.5)
    report = lsm_ocp.analyze(system)
    arguments = (system, mode.collocation_sample, mode.period, report.equilibrium)
    default = segment_check(*arguments, multiplier=1000.0)
    options = VerifyOptions(segment_growth=2.0, segment_tol=1e-7)
    slower = segment_check(*arguments, multiplier=1000.0, options=options)
    assert default.verification.segments == 4  # 1000^(1/4) <= 10
    assert slower.verification.segments == 16  # 1000^(1/16) <= 2 < 1000^(1/8)
    assert slower.verification.segment_tol == 1e-7 and slower.verification.passed


def test_solve_mode_verifies_by_the_options_given_however_it_solves():
    system = lsm_ocp.library.get("double-pendulum-s1")
    options = lsm_ocp.ContinuationOptions(verify=VerifyOptions(closure_tol=1e-6))
    for method in ("direct", "continuation"):
        mode = lsm_ocp.solve_mode(system, 1, 0.5, method=method, options=options)
        assert mode.verification.closure_tol == 1e-6 and mode.verified, method
