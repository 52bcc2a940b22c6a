import numpy as np
import pytest
from independent import dop853_shooting_determinant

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
    ("name", "mode", "energy_max", "max_step", "energy"),
    [("double-pendulum-s1", 1, 10.0, 0.1, 7.0), ("pendulum-5-paper", 2, 3.0, 0.5, 3.0)],
)
def test_brake_jacobian_determinant_matches_the_variational_equations(
    traced, name, mode, energy_max, max_step, energy
):
    """The central-difference determinant against the one from the exact sensitivities
    S' = (df/dx) S integrated with the state by scipy's DOP853 (independent of lsm_ocp's
    CVODES flows), at a member of a traced family (shared by the session, `traced`)."""
    family = traced(name, mode, energy_max, max_step=max_step)
    found, system = family.mode_at(energy), family.system
    reference = dop853_shooting_determinant(system, found.q0, found.period / 2)
    value = brake_jacobian_determinant(system, found.q0, found.period / 2, system.param_vector())
    assert abs(value - reference) <= 1e-6 * abs(reference)
