"""Unit tests of the numerical kernels, each against a computation that does not use it:
the condensed Newton step and the energy response against dense solves with the full
Jacobian that CasADi differentiates from the same residual, and the half-period transfer
(and the monodromy built from it) against central differences of scipy DOP853 flows of
the Hamiltonian vector field written in this file from M and V."""

import casadi as cs
import numpy as np
import pytest
import scipy.integrate

import lsm_ocp
from lsm_ocp.orbit.problem import mode_problem
from lsm_ocp.orbit.stability import monodromy

MESH = lsm_ocp.Mesh(intervals=10, degree=6)  # 4 x 71 + 1 = 285 unknowns on 2 DoF; the
# transfer is within 1e-10 of the flow's on it (6 intervals of degree 5: 5e-7)


@pytest.fixture(scope="module")
def system():
    return lsm_ocp.library.get("double-pendulum-s1")


def _solution(system, rosenberg=False):
    """(problem, w, P) at the direct solve of family 1 at 0.5 J on MESH."""
    report = lsm_ocp.analyze(system)
    mode = lsm_ocp.solve_mode(system, 1, 0.5, rosenberg=rosenberg, mesh=MESH, method="direct")
    problem = mode_problem(system, MESH, "quarter" if rosenberg else "half")
    P = problem.nlp_params(
        mode.energy, report.equilibrium_energy, report.equilibrium, system.param_vector()
    )
    return problem, np.array(mode.unknowns, dtype=float), P


@pytest.fixture(scope="module")
def half(system):
    return _solution(system)


@pytest.fixture(scope="module")
def quarter(system):
    return _solution(system, rosenberg=True)


def casadi_jacobians(problem):
    """(g, dg/dw, dg/dP) at (w, P): CasADi's own derivatives of the problem's residual
    Function (the constraints of the NLP), dense numpy."""
    w = cs.MX.sym("w", problem.residual.size1_in(0))
    P = cs.MX.sym("P", problem.residual.size1_in(1))
    g = problem.residual(w, P)
    function = cs.Function("jacobians", [w, P], [g, cs.jacobian(g, w), cs.jacobian(g, P)])

    def evaluate(w0, P0):
        return [np.array(cs.DM(out)) for out in function(w0, np.asarray(P0, dtype=float))]

    return evaluate


def perturbed(w, scale=1e-4, seed=0):
    """w moved off the solution by a random relative perturbation of `scale`."""
    rng = np.random.default_rng(seed)
    return w + scale * np.maximum(np.abs(w), 1e-2) * rng.standard_normal(w.size)


@pytest.mark.parametrize("which", ["half", "quarter"])
def test_condensed_newton_step_is_the_full_jacobian_step(which, request):
    """-J^-1 g of the condensation (`linearized`, `newton_step`) against a dense LU solve
    with CasADi's Jacobian of the same residual, off the solution (g of order 1e-4)."""
    problem, w, P = request.getfixturevalue(which)
    z = perturbed(w)
    g, J, _ = casadi_jacobians(problem)(z, P)
    assert J.shape[0] == J.shape[1] == z.size  # square at fixed energy
    expected = -np.linalg.solve(J, g.ravel())
    g_mine, step = problem.newton_step(problem.linearized(z, P), z, P)
    assert np.max(np.abs(g.ravel())) > 1e-6
    np.testing.assert_allclose(np.sort(np.abs(g_mine)), np.sort(np.abs(g.ravel())), rtol=1e-12,
                               atol=1e-14)  # fmt: skip
    assert np.linalg.norm(step - expected) <= 1e-10 * np.linalg.norm(expected)


def test_chord_step_on_a_jacobian_from_elsewhere(half):
    """A step at z on the Jacobian linearised at w (a chord step) is -J(w)^-1 g(z)."""
    problem, w, P = half
    z = perturbed(w, seed=1)
    evaluate = casadi_jacobians(problem)
    g, _, _ = evaluate(z, P)
    _, J, _ = evaluate(w, P)
    expected = -np.linalg.solve(J, g.ravel())
    _, step = problem.newton_step(problem.linearized(w, P), z, P)
    assert np.linalg.norm(step - expected) <= 1e-10 * np.linalg.norm(expected)


def test_energy_response_is_the_full_jacobian_solve(half):
    """`energy_response` = -J^-1 dg/dE, with dg/dE the energy column of CasADi's dg/dP,
    at a point off the solution and at the solution, where it is dw/dE along the family."""
    problem, w, P = half
    evaluate = casadi_jacobians(problem)
    for z in (perturbed(w, seed=2), w):
        _, J, dP = evaluate(z, P)
        expected = -np.linalg.solve(J, dP[:, 0])
        response = problem.linearized(z, P).energy_response
        assert np.linalg.norm(response - expected) <= 1e-10 * np.linalg.norm(expected)


def test_arclength_step_is_the_bordered_full_jacobian_step(half):
    """Under pseudo-arclength the step solves [J, dg/dE; tangent] (dz) = -(g, border)."""
    problem, w, P = half
    rng = np.random.default_rng(3)
    z = np.r_[perturbed(w, seed=4), P.energy + 1e-3]
    tangent = rng.standard_normal(z.size)
    anchor = z + 1e-4 * rng.standard_normal(z.size)
    at = P.with_energy(z[-1])
    g, J, dP = casadi_jacobians(problem)(z[:-1], at)
    bordered = np.block([[J, dP[:, :1]], [tangent[None, :]]])
    right = np.r_[g.ravel(), tangent @ (z - anchor)]
    expected = -np.linalg.solve(bordered, right)
    jacobian = problem.linearized(z[:-1], at)
    _, step = problem.newton_step(jacobian, z, P, arclength=(tangent, anchor))
    assert np.linalg.norm(step - expected) <= 1e-10 * np.linalg.norm(expected)


def hamiltonian_field(system):
    """xdot = (dH/dp, -dH/dq) of H = 1/2 p^T M(q)^-1 p + V(q), differentiated by CasADi
    here from the system's M and V only, as a numpy function of (t, x)."""
    q, theta = system.symbols
    p = cs.SX.sym("p", system.n)
    H = 0.5 * cs.dot(p, cs.solve(system.M(q, theta), p)) + system.V(q, theta)
    field = cs.Function("field", [q, p, theta], [cs.vertcat(cs.gradient(H, p), -cs.gradient(H, q))])
    params, n = system.param_vector(), system.n
    return lambda t, x: np.array(field(x[:n], x[n:], params)).ravel()


def fd_transfer(system, x0, duration, step=1e-5):
    """d x(duration) / d x(0) by central differences of DOP853 flows at rtol = atol =
    1e-13 (within about 2e-8 of the variational equations' here; at 1e-12, 1e-7)."""
    field = hamiltonian_field(system)

    def flow(x):
        solution = scipy.integrate.solve_ivp(
            field, (0.0, duration), x, method="DOP853", rtol=1e-13, atol=1e-13
        )
        assert solution.success
        return solution.y[:, -1]

    columns = [(flow(x0 + step * e) - flow(x0 - step * e)) / (2 * step) for e in np.eye(x0.size)]
    return np.array(columns).T


@pytest.mark.parametrize("which", ["half", "quarter"])
def test_half_period_transfer_is_the_flow_derivative(which, request, system):
    """`half_period_transfer` (half: the product of the condensed blocks; quarter: by the
    reversing symmetry from T/4) against finite differences over T/2 from the brake point,
    and the monodromy R A^-1 R A built from it against finite differences over T."""
    problem, w, P = request.getfixturevalue(which)
    (X,), (duration,), _ = problem.unpack(w)
    x0, half_period = X[:, 0], duration * (2 if which == "quarter" else 1)
    A = problem.half_period_transfer(w, P)
    expected = fd_transfer(system, x0, half_period)
    assert np.max(np.abs(A - expected)) <= 1e-6 * np.max(np.abs(expected))
    full = fd_transfer(system, x0, 2 * half_period)
    assert np.max(np.abs(monodromy(A) - full)) <= 1e-6 * np.max(np.abs(full))
