"""Helpers shared by test modules: the variational equations integrated by scipy,
independent locations of events (by the variational equations, not the collocation) and
the example-robot-data URDFs (skipped when absent)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from lsm_ocp.model.urdf import example_robot_urdf
from lsm_ocp.numerics.calls import buffered
from lsm_ocp.numerics.shooting import brake_jacobian_determinant
from lsm_ocp.orbit.verify import floquet_multipliers


def dop853_transfer(system, x0, duration):
    """(x(duration) (2n,), Phi(duration) (2n, 2n)): the state from `x0` = (q, p) and its
    transfer d x(duration) / d x0 by the variational equations x' = f(x), Phi' = df/dx Phi,
    integrated by scipy's DOP853 at rtol = atol = 1e-12 (no collocation, no CVODES; the
    system's f and df/dx called through their CasADi buffers, `calls.buffered`)."""
    params, nx = system.param_vector(), 2 * system.n
    field = buffered(system, "f", system.f)
    jacobian = buffered(system, "f_jacobian", system.f_jacobian)

    def rhs(_, y):
        x, Phi = y[:nx], y[nx:].reshape(nx, nx)
        return np.r_[field(x, params), (jacobian(x, params) @ Phi).ravel()]

    start = np.r_[x0, np.eye(nx).ravel()]
    end = solve_ivp(rhs, (0.0, duration), start, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    return end[:nx], end[nx:].reshape(nx, nx)


def dop853_shooting_determinant(system, q0, half_period):
    """det d(p(T/2), V(q0)) / d(q0, T/2) of the orbit from rest at `q0`, from the
    variational equations (`dop853_transfer`), not the library's shooting."""
    params, n = system.param_vector(), system.n
    x, Phi = dop853_transfer(system, np.r_[q0, np.zeros(n)], half_period)
    J = np.zeros((n + 1, n + 1))
    J[:n, :n] = Phi[n:, :n]
    J[:n, n] = np.array(system.f(x, params)).ravel()[n:]
    J[n, :n] = np.array(system.V_gradient(q0, params)).ravel()
    return np.linalg.det(J)


def dop853_brake_orbit(system, q0, half_period, energy, qbar, tol=1e-12):
    """(q0 (n,), q1 (n,), T/2) of the brake orbit at `energy` J above V(`qbar`) of
    `system` (its parameter values) near the guess (`q0`, `half_period`): Newton on
    (q0, T/2) for p(T/2) = 0 and V(q0) - V(qbar) = energy, each residual and Jacobian
    from the variational equations by scipy's DOP853 (`dop853_transfer`), to `tol`."""
    params, n = system.param_vector(), system.n
    Vbar = float(system.V(qbar, params))
    z = np.r_[np.asarray(q0, dtype=float), half_period]
    for _ in range(20):
        x, Phi = dop853_transfer(system, np.r_[z[:n], np.zeros(n)], z[n])
        g = np.r_[x[n:], float(system.V(z[:n], params)) - Vbar - energy]
        if np.max(np.abs(g)) <= tol:
            return z[:n], x[:n], z[n]
        J = np.zeros((n + 1, n + 1))
        J[:n, :n] = Phi[n:, :n]
        J[:n, n] = np.array(system.f(x, params)).ravel()[n:]
        J[n, :n] = np.array(system.V_gradient(z[:n], params)).ravel()
        z = z - np.linalg.solve(J, g)
    raise AssertionError(f"the shooting Newton did not converge (residual {np.max(np.abs(g)):.1e})")


def minus_one_crossing(family, near, width=0.02):
    """The energy (J) within `width` of `near` where a multiplier pair of `family`'s
    orbits (`Family.mode_at`) passes -1, located by brentq to 1e-9 J on mu + 1/mu + 2
    of the multiplier closest to -1 (linear in E through the crossing, and stationary in
    mu at -1, so blind to the square-root splitting of the pair there). The multipliers
    are the eigenvalues of a monodromy of the variational equations by CVODES
    (`verify.floquet_multipliers`), not of the collocation's transfer."""

    def excess(energy):
        mode = family.mode_at(energy)
        multipliers = floquet_multipliers(family.system, mode.q0, mode.period)
        mu = multipliers[np.argmin(np.abs(multipliers + 1.0))]
        return float((mu + 1.0 / mu).real) + 2.0

    return brentq(excess, near - width, near + width, xtol=1e-9)


def shooting_branch_point(family, near, width=0.02):
    """The energy (J) within `width` of `near` where the shooting Jacobian
    d(p(T/2), V(q0)) / d(q0, T/2) of `family`'s orbits (`Family.mode_at`) is singular,
    by brentq to 1e-9 J on its determinant (`shooting.brake_jacobian_determinant`: CVODES
    flows, no collocation)."""
    params = family.system.param_vector()

    def determinant(energy):
        mode = family.mode_at(energy)
        return brake_jacobian_determinant(family.system, mode.q0, mode.period / 2, params)

    return brentq(determinant, near - width, near + width, xtol=1e-9)


def example_robot(relative: str):
    """A URDF of the example-robot-data wheel, or skip the test when it is absent."""
    path = example_robot_urdf(relative)
    if path is None:
        pytest.skip(f"{relative} of the example-robot-data wheel is not installed")
    return path
