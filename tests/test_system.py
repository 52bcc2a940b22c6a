import casadi as cs
import numpy as np
import pytest

from lsm_ocp import MechanicalSystem


def pendulum_parts():
    q = cs.SX.sym("q", 2)
    M = cs.SX(np.diag([1.0, 2.0]))
    V = q[0] ** 2 + 2 * q[1] ** 2
    return q, M, V


def test_functions_and_hamiltonian_vector_field():
    q = cs.SX.sym("q", 2)
    k = cs.SX.sym("k")
    M = cs.vertcat(cs.horzcat(2 + cs.cos(q[1]), 0.3), cs.horzcat(0.3, 1.0))
    V = 0.5 * k * cs.sumsqr(q) + cs.sin(q[0]) * q[1]
    system = MechanicalSystem(q, M, V, params={"k": (k, 3.0)}, name="toy")
    rng = np.random.default_rng(1)
    x = rng.normal(size=4)
    params = system.param_vector()

    # xdot = (dH/dp, -dH/dq) by central differences of H
    def H(z):
        return float(system.H(z[:2], z[2:], params))

    eps = 1e-6
    grad = np.array([(H(x + eps * e) - H(x - eps * e)) / (2 * eps) for e in np.eye(4)])
    xdot = np.array(system.f(x, params)).ravel()
    np.testing.assert_allclose(xdot, np.r_[grad[2:], -grad[:2]], rtol=1e-7, atol=1e-8)
    # the Jacobian of f against differences of f
    J = np.array(system.f_jacobian(x, params))
    J_fd = np.column_stack(
        [
            (
                np.array(system.f(x + eps * e, params)) - np.array(system.f(x - eps * e, params))
            ).ravel()
            / (2 * eps)
            for e in np.eye(4)
        ]
    )
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-7)
    assert system.n == 2 and system.param_names == ("k",)
    assert system.with_params(k=5.0).param_vector()[0] == 5.0
    assert system.param_vector()[0] == 3.0


def test_non_square_M_is_rejected():
    q, _, V = pendulum_parts()
    with pytest.raises(ValueError, match="2 x 2"):
        MechanicalSystem(q, cs.SX.ones(2, 3), V)


def test_asymmetric_M_is_rejected():
    q, _, V = pendulum_parts()
    M = cs.vertcat(cs.horzcat(1.0, q[0]), cs.horzcat(0.0, 1.0))
    with pytest.raises(ValueError, match="not symmetric"):
        MechanicalSystem(q, M, V)


def test_free_symbol_is_rejected():
    q, M, V = pendulum_parts()
    stray = cs.SX.sym("c")
    with pytest.raises(ValueError, match=r"\['c'\]"):
        MechanicalSystem(q, M, V + stray * q[0])


def test_non_scalar_potential_and_bad_q_are_rejected():
    q, M, _ = pendulum_parts()
    with pytest.raises(ValueError, match="scalar"):
        MechanicalSystem(q, M, q)
    with pytest.raises(ValueError, match="pure CasADi SX symbols"):
        MechanicalSystem(2 * q, M, q[0] ** 2)


def test_non_finite_parameter_default_is_rejected():
    q, M, V = pendulum_parts()
    k = cs.SX.sym("k")
    with pytest.raises(ValueError, match="NaN or infinite"):
        MechanicalSystem(q, M, V * k, params={"k": (k, float("nan"))})


def test_unknown_parameter_in_with_params():
    q, M, V = pendulum_parts()
    system = MechanicalSystem(q, M, V)
    with pytest.raises(ValueError, match="no parameter"):
        system.with_params(mass=1.0)
