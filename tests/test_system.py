import casadi as cs
import numpy as np
import pytest

from lsm_ocp import MechanicalSystem
from lsm_ocp.errors import ModelError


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


# -- models given as MX or as casadi.Function ------------------------------------------------


def toy_numbers(q, k):
    """M(q) and V(q) of the toy model, written out in numpy (the independent reference)."""
    M = np.array([[2 + np.cos(q[1]), 0.3], [0.3, 1.0]])
    V = 0.5 * k * (q[0] ** 2 + q[1] ** 2) + np.sin(q[0]) * q[1]
    return M, V


def toy_expressions(sym):
    q, k = sym("q", 2), sym("k")
    M = cs.vertcat(cs.horzcat(2 + cs.cos(q[1]), 0.3), cs.horzcat(0.3, 1.0))
    V = 0.5 * k * cs.sumsqr(q) + cs.sin(q[0]) * q[1]
    return q, k, M, V


def assert_is_the_toy(system, k=3.0):
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = rng.uniform(-2, 2, 2)
        M, V = toy_numbers(q, k)
        np.testing.assert_allclose(np.array(system.M(q, [k])), M, rtol=0, atol=1e-15)
        assert float(system.V(q, [k])) == pytest.approx(V, abs=1e-15)
        # the derived Functions work on the expanded model: dV/dq by hand
        gradient = [k * q[0] + np.cos(q[0]) * q[1], k * q[1] + np.sin(q[0])]
        np.testing.assert_allclose(
            np.array(system.V_gradient(q, [k])).ravel(), gradient, atol=1e-14
        )
    assert system.q.is_valid_input() and isinstance(system.q, cs.SX)


def test_an_mx_model_is_expanded_to_sx():
    q, k, M, V = toy_expressions(cs.MX.sym)
    system = MechanicalSystem(q, M, V, params={"k": (k, 3.0)})
    assert_is_the_toy(system)
    # the same model as the one built in SX: the same fingerprint
    q_sx, k_sx, M_sx, V_sx = toy_expressions(cs.SX.sym)
    reference = MechanicalSystem(q_sx, M_sx, V_sx, params={"k": (k_sx, 3.0)})
    assert system.fingerprint == reference.fingerprint
    assert MechanicalSystem.deserialize(system.serialize()).differences(reference) == []


def test_functions_for_M_and_V_are_called_and_expanded():
    q_mx, k_mx, M, V = toy_expressions(cs.MX.sym)
    M_function = cs.Function("M", [q_mx], [M])  # an MXFunction of q
    V_function = cs.Function("V", [q_mx, k_mx], [V], ["q", "k"], ["V"])  # of q and k
    q, k = cs.SX.sym("q", 2), cs.SX.sym("k")
    system = MechanicalSystem(q, M_function, V_function, params={"k": (k, 3.0)})
    assert_is_the_toy(system)


def test_function_parameters_are_matched_by_name():
    q, a, b = cs.MX.sym("q", 1), cs.MX.sym("a"), cs.MX.sym("b")
    V_function = cs.Function(
        "V", [q, b, a], [a * q[0] ** 2 + b * q[0] ** 4], ["q", "b", "a"], ["V"]
    )
    q_sx, a_sx, b_sx = cs.SX.sym("q", 1), cs.SX.sym("a"), cs.SX.sym("b")
    system = MechanicalSystem(
        q_sx, cs.SX(1), V_function, params={"a": (a_sx, 2.0), "b": (b_sx, 0.5)}
    )
    # V(0.5) = a 0.25 + b 0.0625 with a = 2, b = 0.5 (not swapped)
    assert float(system.V([0.5], system.param_vector())) == pytest.approx(0.53125, abs=1e-15)


def test_an_mx_solve_cannot_be_expanded_and_the_error_says_how():
    q = cs.MX.sym("q", 2)
    A = cs.vertcat(cs.horzcat(2 + cs.cos(q[0]), 0.1), cs.horzcat(0.1, 1.0))
    with pytest.raises(ModelError, match=r"V is a CasADi MX expression that cannot be expanded"):
        MechanicalSystem(q, A, cs.dot(q, cs.solve(A, q)))
    with pytest.raises(ModelError, match=r"symbolicqr"):
        MechanicalSystem(q, A, cs.dot(q, cs.solve(A, q)))
    # the way the message gives works: the same potential, q^T A^-1 q
    system = MechanicalSystem(q, A, cs.dot(q, cs.solve(A, q, "symbolicqr", {})))
    x = np.array([0.4, -0.7])
    A_value = np.array([[2 + np.cos(0.4), 0.1], [0.1, 1.0]])
    assert float(system.V(x, [])) == pytest.approx(x @ np.linalg.solve(A_value, x), abs=1e-14)


def test_mixed_mx_and_sx_and_a_callback_without_derivatives():
    q = cs.SX.sym("q", 1)
    with pytest.raises(ModelError, match="mixes CasADi MX and SX"):
        MechanicalSystem(q, cs.SX(1), cs.MX.sym("x") ** 2)

    class Quartic(cs.Callback):
        def __init__(self):
            cs.Callback.__init__(self)
            self.construct("quartic", {})

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def eval(self, arg):
            return [arg[0] ** 4]

    quartic = Quartic()
    with pytest.raises(ModelError, match=r"derivatives of M or V cannot be built.*quartic"):
        MechanicalSystem(q, cs.SX(1), quartic(q[0]) + q[0] ** 2)


def test_a_function_of_the_wrong_inputs_is_refused():
    q = cs.SX.sym("q", 2)
    x, y, z = (cs.SX.sym(name) for name in "xyz")
    with pytest.raises(ModelError, match=r"inputs \['i0', 'i1', 'i2'\]"):
        MechanicalSystem(q, cs.SX.eye(2), cs.Function("V", [x, y, z], [x + y + z]))


# -- units and drawn points ------------------------------------------------------------------


def test_units_and_points_travel_with_the_model_but_not_its_fingerprint():
    q, M, V = pendulum_parts()
    points = cs.vertcat(cs.horzcat(0, cs.sin(q[0])), cs.horzcat(0, 0), cs.horzcat(0, -cs.cos(q[0])))
    plain = MechanicalSystem(q, M, V)
    drawn = MechanicalSystem(q, M, V, units=["rad", "m"], points=points)
    assert plain.units == ("rad", "rad") and drawn.units == ("rad", "m")
    assert not plain.has_points and drawn.has_points
    assert plain.fingerprint == drawn.fingerprint
    back = MechanicalSystem.deserialize(drawn.serialize())
    assert back.units == ("rad", "m")
    configuration = np.array([0.3, -0.2])
    expected = [[0, np.sin(0.3)], [0, 0], [0, -np.cos(0.3)]]
    np.testing.assert_allclose(back.points(configuration), expected, atol=1e-15)
    many = back.points(np.array([[0.3, 0.0], [-1.0, 0.0]]))
    assert many.shape == (2, 3, 2)
    np.testing.assert_allclose(many[1, :, 1], [np.sin(-1.0), 0, -np.cos(-1.0)], atol=1e-15)
    with pytest.raises(ValueError, match="carries no kinematics"):
        plain.points(configuration)
    with pytest.raises(ValueError, match="3 x K"):
        MechanicalSystem(q, M, V, points=q)
    with pytest.raises(ValueError, match="units must be"):
        MechanicalSystem(q, M, V, units=["rad"])
