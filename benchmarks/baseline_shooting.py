"""Classic shooting for brake trajectories (as in NNMcont): the yardstick for lsm_ocp.

Per energy E (J above V(qbar)) Newton's method solves for z = (q0, T/2), q0 in R^n and
the half period T/2 > 0 (s), the n + 1 residuals r(z) = (p(T/2), V(q0) - V(qbar) - E),
where (q(t), p(t)) solves Hamilton's equations from the brake point (q0, p = 0).
The Jacobian is exact: dp(T/2)/dq0 from the variational equations S' = (df/dx) S,
S(0) = d x(0) / d q0 (only n sensitivity columns), dp(T/2)/d(T/2) = pdot(T/2) and
dV/dq0 = grad V(q0). Energy continuation starts from the linear mode and warm-starts
each solve with a secant predictor; every converged mode is then checked with
`lsm_ocp.verify_orbit`, the same independent check lsm_ocp's own modes get.

Two strengths:

* "plain": scipy's DOP853 at rtol = atol = 1e-12 on hand-written numpy right-hand
  sides (state and sensitivities together), what most users write;
* "tuned": the right-hand side and its variational equations as one CasADi Function
  built from the lsm_ocp system, integrated by CasADi's CVODES (variable-order Adams),
  at the loosest tolerance that verifies on the benchmark workloads. CVODES beats scipy's
  DOP853 on the same Function called through CasADi's buffer API (CPU seconds at equal
  tolerance 1e-12 / 1e-10: double pendulum mode 1 to 10 J 0.53 / 0.40 vs 3.14 / 1.81,
  5-link mode 1 to 40 J 3.8 / 2.3 vs 11.5 / 4.9), and its half-period map is smoother:
  on the 5-link p(T/2) jitters by 1e-12 against 1.4e-11 with DOP853, at either tolerance
  (DOP853 on the numpy field: 4.6e-13), which stalls Newton above max |r| = 1e-11.

Run `python benchmarks/baseline_shooting.py` for the self-test of the numpy models and
the double-pendulum benchmark.
"""

from __future__ import annotations

import math
import time

import casadi as cs
import numpy as np
import scipy.integrate

from lsm_ocp import analyze, library, verify_orbit

__all__ = [
    "DoublePendulumModel",
    "NLinkPendulumModel",
    "PlainShooter",
    "TunedShooter",
    "numpy_model",
    "resolve",
    "self_test",
    "trace_shooting",
]

RESIDUAL_FACTOR = 10  # Newton converged when max |r| <= this times the integrator tolerance,
FLOOR_FACTOR = 10  # or this times that once a step fails to halve max |r| (the noise floor)
MAX_NEWTON_STEPS = 12
PLAIN_TOL = 1e-12  # rtol = atol of the plain DOP853 integration (max |r| <= 1e-11)
# rtol = atol of the tuned CVODES integration: the loosest of 1e-12 ... 1e-9 with every mode
# verified (closure <= 1e-8) on the three workloads double-pendulum-s1 modes 1 and 2
# (E = 0.1 ... 10 J by 0.1) and pendulum-5-paper mode 1 (E = 1 ... 90 J by 1).
# Modes with closure > 1e-8 at 1e-12 / 1e-11 / 1e-10 / 1e-9:
#   double pendulum mode 1: 0 / 0 / 0 / 13 of 100 (worst 2.8e-10 / 2.8e-10 / 2.8e-9 / 2.1e-8)
#   double pendulum mode 2: 0 / 0 / 0 / 23 of 100 (worst 2.0e-10 / 6.5e-10 / 4.5e-9 / 2.6e-8)
#   5-link mode 1:          0 / 4 / 15 / - of 90 (worst 9.2e-9 / 5.5e-8 / 1.1e-7), failures
#                           only on unstable orbits (59-90 J, largest Floquet multiplier 7-260)
# Adams keeps nearly its step count from 1e-10 to 1e-12, so the price is small: solve time
# 0.51 s at 1e-12 vs 0.39 s at 1e-10 for double pendulum mode 1.
TUNED_TOL = 1e-12
MODEL_TOL = 1e-12  # numpy model vs CasADi model, relative to the size of each quantity


# -- numpy models ---------------------------------------------------------------------------


class DoublePendulumModel:
    """(M_DP, V) of `lsm_ocp.library.double_pendulum` in numpy; q in rad, SI units.

    `potential` is "s1", "s2" or "a"; `stiffness` in N m/rad, `rest_angle` in rad.
    """

    def __init__(
        self,
        potential: str,
        stiffness: float,
        rest_angle: float,
        rotor_inertia: float = 1 / 12,
        mass: float = 0.4,
        length: float = 1.0,
        gravity: float = 9.81,
    ):
        self.n = 2
        self.potential_kind = potential
        self.stiffness = float(stiffness)
        self.rest_angle = float(rest_angle)
        self.rotor_inertia = rotor_inertia
        self.md2 = mass * length**2
        self.dmg = length * mass * gravity

    def mass_matrix(self, q):
        """M(q), (2, 2) in kg m^2."""
        c2 = math.cos(q[1])
        I, md2 = self.rotor_inertia, self.md2
        return np.array([[I + md2 * (3 + 2 * c2), md2 * (1 + c2)], [md2 * (1 + c2), I + md2]])

    def potential(self, q):
        """V(q) in J."""
        k, r = self.stiffness, self.rest_angle
        if self.potential_kind == "s2":
            return 0.5 * k * q[0] ** 2 + 0.5 * k * (q[1] - r) ** 2
        gravity = -self.dmg * (2 * math.cos(q[0]) + math.cos(q[0] + q[1]))
        return 0.5 * k * (q[1] - r) ** 2 + gravity

    def _potential_terms(self, q1, q2):
        """grad V (J/rad) and Hessian (J/rad^2) entries: g1, g2, h11, h12, h22."""
        k, r = self.stiffness, self.rest_angle
        if self.potential_kind == "s2":
            return k * q1, k * (q2 - r), k, 0.0, k
        s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
        dmg = self.dmg
        return (
            dmg * (2 * math.sin(q1) + s12),
            dmg * s12 + k * (q2 - r),
            dmg * (2 * math.cos(q1) + c12),
            dmg * c12,
            dmg * c12 + k,
        )

    def potential_gradient(self, q):
        """grad V(q), (2,) in J/rad."""
        return np.array(self._potential_terms(q[0], q[1])[:2])

    def field_and_jacobian(self, x):
        """f(x) (4,) and df/dx (4, 4) at x = (q, p), in closed form.

        `NLinkPendulumModel.field_and_jacobian` with M depending on q2 only:
        W[:, 0] = 0, W[:, 1] = (dM/dq2) v, Q = 1/2 v^T (d2M/dq2^2) v at [1, 1].
        """
        q1, q2, p1, p2 = x
        s2, c2 = math.sin(q2), math.cos(q2)
        I, md2 = self.rotor_inertia, self.md2
        m11, m12, m22 = I + md2 * (3 + 2 * c2), md2 * (1 + c2), I + md2
        det = m11 * m22 - m12 * m12
        i11, i12, i22 = m22 / det, -m12 / det, m11 / det  # M^-1
        v1, v2 = i11 * p1 + i12 * p2, i12 * p1 + i22 * p2
        w1, w2 = -md2 * s2 * (2 * v1 + v2), -md2 * s2 * v1
        b1, b2 = -(i11 * w1 + i12 * w2), -(i12 * w1 + i22 * w2)  # dv/dq2
        q22 = -md2 * c2 * v1 * (v1 + v2)
        g1, g2, h11, h12, h22 = self._potential_terms(q1, q2)
        field = np.array([v1, v2, -g1, 0.5 * (v1 * w1 + v2 * w2) - g2])
        jacobian = np.array(
            [
                [0.0, b1, i11, i12],
                [0.0, b2, i12, i22],
                [-h11, -h12, 0.0, 0.0],
                [-h12, q22 + w1 * b1 + w2 * b2 - h22, -b1, -b2],
            ]
        )
        return field, jacobian


class NLinkPendulumModel:
    """`lsm_ocp.library.n_link_pendulum` in numpy: relative joint angles q (rad), SI units.

    With absolute angles phi = T q (T lower-triangular ones) and absolute angular
    velocities w = T v, the kinetic energy is 1/2 w^T A(phi) w with
    A_ab = C_ab cos(phi_a - phi_b), C_ab = m l^2 (n - max(a, b)) (0-based), so every
    derivative of M = T^T A T is a derivative in phi pulled back by T.
    `stiffness`, `rest_angle`: (n,) per joint, N m/rad and rad.
    """

    def __init__(self, stiffness, rest_angle, mass=0.4, length=1.0, gravity=9.81):
        self.stiffness = np.asarray(stiffness, dtype=float).copy()
        self.rest_angle = np.asarray(rest_angle, dtype=float).copy()
        self.n = n = self.stiffness.size
        index = np.arange(n)
        self.to_absolute = np.tril(np.ones((n, n)))
        self.coupling = mass * length**2 * (n - np.maximum.outer(index, index))
        self.weights = mass * gravity * length * (n - index)  # V_g = -sum weights cos(phi)

    def mass_matrix(self, q):
        """M(q), (n, n) in kg m^2."""
        phi = np.cumsum(q)
        A = self.coupling * np.cos(phi[:, None] - phi[None, :])
        return self.to_absolute.T @ A @ self.to_absolute

    def potential(self, q):
        """V(q) in J."""
        springs = 0.5 * np.dot(self.stiffness, (q - self.rest_angle) ** 2)
        return springs - np.dot(self.weights, np.cos(np.cumsum(q)))

    def potential_gradient(self, q):
        """grad V(q), (n,) in J/rad."""
        gravity = self.to_absolute.T @ (self.weights * np.sin(np.cumsum(q)))
        return self.stiffness * (q - self.rest_angle) + gravity

    def field_and_jacobian(self, x):
        """Hamilton's vector field f(x) (2n,) and df/dx (2n, 2n) at x = (q, p).

        With v = M^-1 p, W[:, j] = M_,j v and Q = 1/2 v^T M_,ij v:
        f = (v, 1/2 W^T v - grad V), df/dx = [[B, M^-1], [Q + W^T B - hess V, -B^T]],
        B = -M^-1 W = dv/dq.
        """
        n, T = self.n, self.to_absolute
        q, p = x[:n], x[n:]
        phi = np.cumsum(q)
        difference = phi[:, None] - phi[None, :]
        A = self.coupling * np.cos(difference)
        inverse = np.linalg.inv(T.T @ A @ T)
        v = inverse @ p
        w = np.cumsum(v)
        sines = self.coupling * np.sin(difference)  # antisymmetric
        # U[:, k] = (dA/dphi_k) w; G: second phi-derivatives of 1/2 w^T A w off the diagonal
        U = sines * w - np.diag(sines @ w)
        G = A * np.outer(w, w)
        W = T.T @ U @ T
        Q = T.T @ (G - np.diag(G.sum(axis=1))) @ T
        grad = self.stiffness * (q - self.rest_angle) + T.T @ (self.weights * np.sin(phi))
        hess = np.diag(self.stiffness) + T.T @ ((self.weights * np.cos(phi))[:, None] * T)
        B = -inverse @ W
        field = np.concatenate((v, 0.5 * (v @ W) - grad))
        jacobian = np.empty((2 * n, 2 * n))
        jacobian[:n, :n] = B
        jacobian[:n, n:] = inverse
        jacobian[n:, :n] = Q + W.T @ B - hess
        jacobian[n:, n:] = -B.T
        return field, jacobian


def _model_mismatch(model, system, points, seed):
    """Largest relative difference of f, df/dx, M, V and grad V, numpy vs CasADi.

    At `points` random states q in [-pi, pi]^n, p in [-3, 3]^n.
    """
    rng = np.random.default_rng(seed)
    params = system.param_vector()

    def relative(value, reference):
        reference = np.asarray(reference, dtype=float)
        return np.max(np.abs(value - reference)) / max(1.0, np.max(np.abs(reference)))

    worst = 0.0
    for _ in range(points):
        x = np.concatenate((rng.uniform(-np.pi, np.pi, model.n), rng.uniform(-3, 3, model.n)))
        q = x[: model.n]
        field, jacobian = model.field_and_jacobian(x)
        worst = max(
            worst,
            relative(field, system.f(x, params).full().ravel()),
            relative(jacobian, system.f_jacobian(x, params).full()),
            relative(model.mass_matrix(q), system.M(q, params).full()),
            relative(model.potential(q), float(system.V(q, params))),
            relative(model.potential_gradient(q), system.V_gradient(q, params).full().ravel()),
        )
    return float(worst)


def numpy_model(system):
    """The numpy model of a lsm_ocp double pendulum or n-link pendulum, checked against it.

    Raises ValueError for other systems, or if the numpy model disagrees with the
    system's CasADi field (e.g. built with other masses or lengths than the defaults).
    """
    params = system.params
    name = system.name
    model = None
    if name.startswith("double-pendulum-") and system.n == 2:
        potential = name.removeprefix("double-pendulum-")
        if potential in ("s1", "s2", "a"):
            model = DoublePendulumModel(potential, params["stiffness"], params["rest_angle"])
    elif name.startswith("pendulum-") and {"stiffness", "rest_angle"} <= params.keys():
        stiffness = np.broadcast_to(params["stiffness"], (system.n,))
        rest_angle = np.broadcast_to(params["rest_angle"], (system.n,))
        model = NLinkPendulumModel(stiffness, rest_angle)
    if model is None:
        raise ValueError(
            f"no numpy model for system {name!r}: the plain shooting baseline knows "
            "'double-pendulum-s1|s2|a' and n-link pendulums 'pendulum-*'."
        )
    mismatch = _model_mismatch(model, system, points=3, seed=1)
    if not mismatch <= 1e3 * MODEL_TOL:
        raise ValueError(
            f"the numpy model of {name!r} disagrees with its CasADi model by {mismatch:.1e} "
            "(relative); was it built with non-default mass, length, inertia or gravity?"
        )
    return model


def self_test(points: int = 200, seed: int = 0) -> dict[str, float]:
    """Check the numpy models against the CasADi ones at random states.

    Returns system (name and parameters) -> largest relative difference of f, df/dx,
    M, V and grad V; raises RuntimeError if any exceeds MODEL_TOL.
    """
    rng = np.random.default_rng(seed)
    systems = [library.get(name) for name in library.names() if "pendulum" in name]
    systems += [library.n_link_pendulum(n, stiffness=rng.uniform(0, 30, n)) for n in (1, 3, 7)]
    variants = [
        system.with_params(
            stiffness=rng.uniform(0, 30, np.shape(system.params["stiffness"])),
            rest_angle=rng.uniform(-1, 1, np.shape(system.params["rest_angle"])),
        )
        for system in systems
    ]
    errors = {}
    for system in systems + variants:
        label = f"{system.name} {system.describe()['params']}"
        errors[label] = _model_mismatch(numpy_model(system), system, points, seed)
    bad = {k: v for k, v in errors.items() if not v <= MODEL_TOL}
    if bad:
        raise RuntimeError(f"numpy models disagree with CasADi: {bad}")
    return errors


# -- half-period maps ---------------------------------------------------------------------


def _initial_state(q0, order):
    """(x, S) at t = 0 stacked: x = (q0, 0) and S = d x / d q0 = [I; 0] raveled in `order`."""
    n = q0.size
    return np.concatenate((q0, np.zeros(n), np.eye(2 * n, n).ravel(order=order)))


class PlainShooter:
    """Half-period map on numpy right-hand sides, scipy DOP853 at rtol = atol = `tol`."""

    def __init__(self, system, tol=PLAIN_TOL):
        self.model = numpy_model(system)
        self.tol = tol
        self.residual_tol = RESIDUAL_FACTOR * tol
        n = self.model.n

        def variational_field(t, y):
            """y' for y = (x, S) with S (2n, n) raveled row by row."""
            field, jacobian = self.model.field_and_jacobian(y[: 2 * n])
            y_dot = np.empty_like(y)
            y_dot[: 2 * n] = field
            np.matmul(jacobian, y[2 * n :].reshape(2 * n, n), out=y_dot[2 * n :].reshape(2 * n, n))
            return y_dot

        self._variational_field = variational_field

    def half_period_map(self, q0, half_period):
        """x(T/2) (2n,) and d x(T/2) / d q0 (2n, n) from (q0, 0); None if integration fails."""
        n = self.model.n
        solution = scipy.integrate.solve_ivp(
            self._variational_field,
            (0.0, half_period),
            _initial_state(q0, "C"),
            method="DOP853",
            rtol=self.tol,
            atol=self.tol,
        )
        if solution.status != 0:
            return None
        end = solution.y[:, -1]
        return end[: 2 * n], end[2 * n :].reshape(2 * n, n)

    def newton_terms(self, q0, x_end):
        """V(q0) (J), grad V(q0) (n,) and f(x_end) (2n,)."""
        field, _ = self.model.field_and_jacobian(x_end)
        return self.model.potential(q0), self.model.potential_gradient(q0), field


def _variational_function(system):
    """CasADi Function (y, params) -> y' for y = (x, vec(S)), x' = f(x), S' = (df/dx) S.

    Built from the system's M(q) and V(q) with the structure of Hamilton's equations
    (see `NLinkPendulumModel.field_and_jacobian`): M^-1 appears once and is not
    differentiated, which takes a third of the instructions of system.f_jacobian(x) @ S
    (5-link pendulum: 2653 instead of 8251).
    """
    n = system.n
    q, p, velocity = cs.SX.sym("q", n), cs.SX.sym("p", n), cs.SX.sym("v", n)
    sensitivities = cs.SX.sym("S", 2 * n, n)
    params = cs.SX.sym("params", system.n_params)
    M, V = system.M(q, params), system.V(q, params)
    momentum_of_velocity = cs.mtimes(M, velocity)
    inverse = cs.inv(M)
    v = cs.mtimes(inverse, p)
    W = cs.substitute(cs.jacobian(momentum_of_velocity, q), velocity, v)
    Q = cs.substitute(cs.hessian(0.5 * cs.dot(velocity, momentum_of_velocity), q)[0], velocity, v)
    hess_V, grad_V = cs.hessian(V, q)
    B = -cs.mtimes(inverse, W)
    field = cs.vertcat(v, 0.5 * cs.mtimes(W.T, v) - grad_V)
    jacobian = cs.vertcat(cs.horzcat(B, inverse), cs.horzcat(Q + cs.mtimes(W.T, B) - hess_V, -B.T))
    y = cs.vertcat(q, p, cs.vec(sensitivities))
    y_dot = cs.vertcat(field, cs.vec(cs.mtimes(jacobian, sensitivities)))
    return cs.Function(
        "variational", [y, params], [y_dot], ["y", "params"], ["y_dot"], {"cse": True}
    )


def _newton_terms_function(system):
    """CasADi Function ((q0, x_end), params) -> (V(q0), grad V(q0), f(x_end)), (1 + 3n,)."""
    n = system.n
    q0, x_end = cs.SX.sym("q0", n), cs.SX.sym("x_end", 2 * n)
    params = cs.SX.sym("params", system.n_params)
    out = cs.vertcat(system.V(q0, params), system.V_gradient(q0, params), system.f(x_end, params))
    return cs.Function("newton_terms", [cs.vertcat(q0, x_end), params], [out])


class _BufferedFunction:
    """y -> F(y, params) through CasADi's buffer interface (about a microsecond per call)."""

    def __init__(self, function, params):
        self._buffer, self._trigger = function.buffer()
        self._y = np.zeros(function.size1_in(0))
        self._params = np.asarray(params, dtype=float).copy()
        self._out = np.zeros(function.size1_out(0))
        self._buffer.set_arg(0, memoryview(self._y))
        self._buffer.set_arg(1, memoryview(self._params))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, y):
        self._y[:] = y
        self._trigger()
        return self._out.copy()


class TunedShooter:
    """Half-period map: CVODES (variable-order Adams) on the CasADi variational equations.

    Time is scaled to [0, 1] with T/2 a parameter, so one integrator serves every T/2.
    """

    def __init__(self, system, tol=TUNED_TOL):
        n = system.n
        self.n = n
        self.residual_tol = RESIDUAL_FACTOR * tol
        params = system.param_vector()
        variational = _variational_function(system)
        y = cs.SX.sym("y", variational.size1_in(0))
        half_period = cs.SX.sym("half_period")
        param_symbol = cs.SX.sym("params", system.n_params)
        dae = {
            "x": y,
            "p": cs.vertcat(half_period, param_symbol),
            "ode": half_period * variational(y, param_symbol),
        }
        options = {
            "abstol": tol,
            "reltol": tol,
            "linear_multistep_method": "adams",
            "max_num_steps": 100_000,
        }
        self._flow = cs.integrator("half_period_flow", "cvodes", dae, 0.0, 1.0, options)
        self._flow_params = np.concatenate(([np.nan], params))
        self._newton_terms = _BufferedFunction(_newton_terms_function(system), params)

    def half_period_map(self, q0, half_period):
        """x(T/2) (2n,) and d x(T/2) / d q0 (2n, n) from (q0, 0); None if integration fails."""
        n = self.n
        self._flow_params[0] = half_period
        try:
            end = self._flow(x0=_initial_state(q0, "F"), p=self._flow_params)["xf"]
        except RuntimeError:  # CVODES gave up (too much work, step size underflow)
            return None
        end = np.array(end).ravel()
        return end[: 2 * n], end[2 * n :].reshape(n, 2 * n).T

    def newton_terms(self, q0, x_end):
        """V(q0) (J), grad V(q0) (n,) and f(x_end) (2n,)."""
        n = self.n
        out = self._newton_terms(np.concatenate((q0, x_end)))
        return out[0], out[1 : n + 1], out[n + 1 :]


# -- Newton and continuation --------------------------------------------------------------


def _newton(shooter, q0, half_period, energy, reference_potential):
    """Solve r(q0, T/2) = 0 from a guess; (q0, T/2, steps, integrations) or None.

    Converged when max |r| <= shooter.residual_tol; or, when a step no longer halves
    max |r| (the integration error of the map is reached, which grows with the energy),
    when max |r| <= FLOOR_FACTOR * shooter.residual_tol.
    """
    n = q0.size
    q0 = q0.copy()
    previous = np.inf
    for step in range(MAX_NEWTON_STEPS + 1):
        flow = shooter.half_period_map(q0, half_period)
        if flow is None:
            return None
        x_end, sensitivity = flow
        potential, gradient, field = shooter.newton_terms(q0, x_end)
        residual = np.concatenate((x_end[n:], [potential - reference_potential - energy]))
        size = np.max(np.abs(residual))
        if not np.isfinite(size):
            return None
        stalled = size > previous / 2
        if size <= shooter.residual_tol or (
            stalled and size <= FLOOR_FACTOR * shooter.residual_tol
        ):
            return q0, half_period, step, step + 1
        previous = size
        jacobian = np.zeros((n + 1, n + 1))
        jacobian[:n, :n] = sensitivity[n:]  # dp(T/2)/dq0
        jacobian[:n, n] = field[n:]  # dp(T/2)/d(T/2) = pdot(T/2)
        jacobian[n, :n] = gradient
        try:
            update = np.linalg.solve(jacobian, -residual)
        except np.linalg.LinAlgError:
            return None
        q0 += update[:n]
        half_period += update[n]
        if not half_period > 0:
            return None
    return None


def _predict(solutions, energy, qbar, linear_guess):
    """Guess (q0, T/2) at `energy` from the converged (energy, q0, T/2), newest last.

    Secant through the last two solutions in the amplitude s = sqrt(E) (q0 - qbar grows
    like s near the equilibrium); from one solution, its q0 - qbar scaled by s / s_prev.
    """
    if not solutions:
        return linear_guess
    energy_1, q0_1, half_1 = solutions[-1]
    s, s_1 = np.sqrt(energy), np.sqrt(energy_1)
    if len(solutions) == 1:
        return qbar + (q0_1 - qbar) * (s / s_1), half_1
    energy_0, q0_0, half_0 = solutions[-2]
    weight = (s - s_1) / (s_1 - np.sqrt(energy_0))
    return q0_1 + weight * (q0_1 - q0_0), half_1 + weight * (half_1 - half_0)


SHOOTERS = {"plain": PlainShooter, "tuned": TunedShooter}
TIGHTER = (1e-13, 1e-14)  # integrator tolerances of `resolve`, tried in turn


def resolve(system, strength, energy, q0, half_period, tol, shooters):
    """(q0, T/2) re-solved by Newton from a solution with the integrator at `tol` (for
    modes that do not verify at the default tolerance), or None; `shooters` caches the
    shooters built, by (strength, tol)."""
    key = (strength, tol)
    if key not in shooters:
        shooters[key] = SHOOTERS[strength](system, tol)
    report = analyze(system)
    result = _newton(shooters[key], q0, half_period, energy, report.equilibrium_energy)
    return None if result is None else result[:2]


def trace_shooting(system, mode: int, energies, strength: str = "plain", verify: bool = True):
    """Continue brake trajectories of `mode` (1-based) over increasing `energies` (J) by shooting.

    Stops at the first energy where Newton fails. Returns a dict: "energies" (converged,
    J), "q0" (list of (n,) brake points, rad), "half_periods" (s), "solve_seconds",
    "verify_seconds", "wall_seconds", "cpu_seconds" (process time of the whole call, robust
    to other load on the machine), "modes" (number converged), "worst_closure"
    (largest verify_orbit closure error, NaN unless verified), "closures" (one per mode),
    "newton_iterations" (Newton updates in total), "integrations" (half-period maps
    evaluated) and "failed_energy" (J, None if all converged).
    """
    start, cpu_start = time.perf_counter(), time.process_time()
    if strength not in SHOOTERS:
        raise ValueError(f"strength must be one of {list(SHOOTERS)}, got {strength!r}.")
    energies = [float(e) for e in energies]
    if any(e <= 0 for e in energies) or np.any(np.diff(energies) <= 0):
        raise ValueError("energies must be positive and increasing.")
    if not 1 <= mode <= system.n:
        raise ValueError(f"mode must be in 1..{system.n}, got {mode}.")
    report = analyze(system)
    shooter = SHOOTERS[strength](system)
    qbar = report.equilibrium
    omega = report.omega[mode - 1]
    shape = report.mode_shapes[:, mode - 1]
    reference_potential = report.equilibrium_energy
    solutions, steps, integrations, failed_energy = [], 0, 0, None
    solve_start = time.perf_counter()
    for energy in energies:
        linear_guess = (qbar + np.sqrt(2 * energy) / omega * shape, np.pi / omega)
        q0, half_period = _predict(solutions, energy, qbar, linear_guess)
        result = _newton(shooter, q0, half_period, energy, reference_potential)
        if result is None:
            failed_energy = energy
            break
        q0, half_period, newton_steps, maps = result
        solutions.append((energy, q0, half_period))
        steps += newton_steps
        integrations += maps
    solve_seconds = time.perf_counter() - solve_start
    verify_start = time.perf_counter()
    closures = []
    if verify:
        params = system.param_vector()
        closures = [
            verify_orbit(system, q0, 2 * half_period, qbar, params).closure_error
            for _, q0, half_period in solutions
        ]
    verify_seconds = time.perf_counter() - verify_start
    return {
        "energies": [e for e, _, _ in solutions],
        "q0": [q0 for _, q0, _ in solutions],
        "half_periods": [h for _, _, h in solutions],
        "solve_seconds": solve_seconds,
        "verify_seconds": verify_seconds,
        "wall_seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu_start,
        "modes": len(solutions),
        "worst_closure": float(np.max(closures)) if closures else float("nan"),
        "closures": closures,
        "newton_iterations": steps,
        "integrations": integrations,
        "failed_energy": failed_energy,
    }


def _main():
    errors = self_test()
    print(f"numpy models vs CasADi: worst relative difference {max(errors.values()):.1e}")
    print(f"over {len(errors)} systems x 200 random states (f, df/dx, M, V, grad V)\n")
    energies = [round(0.1 * k, 10) for k in range(1, 101)]
    print("double-pendulum-s1, mode 1, E = 0.1 ... 10 J in steps of 0.1 J")
    print("strength  modes  wall s  cpu s  solve s  verify s  modes/s  Newton  worst closure")
    for strength in ("plain", "tuned"):
        system = library.get("double-pendulum-s1")  # fresh: no cached analysis or verifier
        result = trace_shooting(system, 1, energies, strength)
        modes, wall = result["modes"], result["wall_seconds"]
        print(
            f"{strength:8s}  {modes:5d}  {wall:6.2f}  {result['cpu_seconds']:5.2f}"
            f"  {result['solve_seconds']:7.2f}  {result['verify_seconds']:8.2f}"
            f"  {modes / wall:7.1f}  {result['newton_iterations']:6d}"
            f"  {result['worst_closure']:13.1e}"
        )


if __name__ == "__main__":
    _main()
