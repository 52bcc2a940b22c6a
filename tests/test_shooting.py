import numpy as np
import pytest
import scipy.integrate

from lsm_ocp import analyze, solve_mode, verify_orbit
from lsm_ocp.numerics.shooting import brake_jacobian_determinant, polish_brake_point


def test_polish_returns_a_perturbed_brake_point_to_the_orbit(systems):
    system = systems("double-pendulum-a")
    report = analyze(system)
    mode = solve_mode(system, 1, 3.0)
    params = system.param_vector()
    perturbed = mode.q0 + np.array([1e-6, -2e-6])
    outcome = polish_brake_point(
        system,
        perturbed,
        mode.period / 2 * (1 + 1e-6),
        mode.energy,
        report.equilibrium,
        report.equilibrium_energy,
        params,
    )
    assert outcome is not None
    q0, q1, half_period, correction = outcome
    np.testing.assert_allclose(q0, mode.q0, atol=1e-10)
    np.testing.assert_allclose(q1, mode.q1, atol=1e-10)
    assert abs(2 * half_period - mode.period) < 1e-10
    assert correction > 1e-6
    assert verify_orbit(system, q0, 2 * half_period, report.equilibrium).closure_error < 1e-9


def test_polish_of_a_quarter_period_mode(systems):
    system = systems("double-pendulum-s1")
    report = analyze(system)
    mode = solve_mode(system, 2, 2.0, rosenberg=True)
    q0, q1, half_period, _ = polish_brake_point(
        system,
        mode.q0 + 1e-6,
        mode.period / 2,
        mode.energy,
        report.equilibrium,
        report.equilibrium_energy,
        system.param_vector(),
        quarter=True,
    )
    np.testing.assert_allclose(q0, mode.q0, atol=1e-10)
    np.testing.assert_allclose(q1, -q0, atol=1e-15)
    # the collocation solve stops at max |residual| <= 1e-10: its period is good to a few 1e-10
    assert abs(2 * half_period - mode.period) < 5e-10


@pytest.mark.parametrize(
    "name, mode, energy", [("double-pendulum-s1", 1, 7.0), ("pendulum-5-paper", 2, 3.0)]
)
def test_brake_jacobian_determinant_matches_the_variational_equations(systems, name, mode, energy):
    """The central-difference determinant against the one from the exact sensitivities
    S' = (df/dx) S integrated with the state by scipy's DOP853 (independent of lsm_ocp's
    CVODES flows)."""
    system = systems(name)
    found = solve_mode(system, mode, energy)
    params = system.param_vector()
    n, half_period = system.n, found.period / 2

    def variational(t, y):
        x, S = y[: 2 * n], y[2 * n :].reshape(2 * n, n)
        J = np.array(system.f_jacobian(x, params))
        return np.r_[np.array(system.f(x, params)).ravel(), (J @ S).ravel()]

    start = np.r_[found.q0, np.zeros(n), np.vstack([np.eye(n), np.zeros((n, n))]).ravel()]
    solution = scipy.integrate.solve_ivp(
        variational, (0.0, half_period), start, method="DOP853", rtol=1e-12, atol=1e-12
    )
    assert solution.success
    x, S = solution.y[: 2 * n, -1], solution.y[2 * n :, -1].reshape(2 * n, n)
    exact = np.zeros((n + 1, n + 1))
    exact[:n, :n] = S[n:]
    exact[:n, n] = np.array(system.f(x, params)).ravel()[n:]
    exact[n, :n] = np.array(system.V_gradient(found.q0, params)).ravel()
    reference = np.linalg.det(exact)
    value = brake_jacobian_determinant(system, found.q0, half_period, params)
    assert abs(value - reference) <= 1e-6 * abs(reference)
