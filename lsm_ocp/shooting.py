"""Polishing a brake point by shooting, beyond the collocation's rounding floor.

On strongly unstable orbits (Floquet multipliers of 10^2 to 10^3 on the 5-link pendulum
above about 20 J) the collocation pins q0 only to ~1e-10: its residual cannot go below
rounding and the BVP amplifies that. One period of integration amplifies the same
error by the multiplier, so the closure check fails although the mesh has converged.
Newton's method on the shooting residual, started from the collocation answer and
integrated with DOP853 at its tightest tolerance, brings q0 and T to ~1e-13.

Half period: unknowns (q0, T/2), residual (p(T/2), V(q0) - V(qbar) - E).
Quarter period (Rosenberg): unknowns (q0, T/4), residual (q(T/4) - qbar, same energy).
"""

from __future__ import annotations

import casadi as cs
import numpy as np
import scipy.integrate

__all__ = ["POLISH_TOL", "polish_brake_point"]

POLISH_TOL = 3e-14  # DOP853 rtol = atol while polishing (scipy's floor is 100 eps)


def _flow_with_sensitivity(system):
    """Buffered y' = (f(x), df/dx S) with S = dx/dq0 of shape (2n, n), stacked in y."""
    key = "shooting.flow"
    if key not in system.cache:
        _, theta = system.symbols
        n = system.n
        x = cs.SX.sym("x", 2 * n)
        S = cs.SX.sym("S", 2 * n, n)
        rhs = cs.vertcat(system.f(x, theta), cs.vec(cs.mtimes(system.f_jacobian(x, theta), S)))
        function = cs.Function("flow", [cs.vertcat(x, cs.vec(S)), theta], [rhs])
        system.cache[key] = _Buffered(function)
    return system.cache[key]


class _Buffered:
    def __init__(self, function):
        self._buffer, self._trigger = function.buffer()
        self._y = np.zeros(function.size1_in(0))
        self._params = np.zeros(function.numel_in(1))
        self._out = np.zeros(function.size1_out(0))
        self._buffer.set_arg(0, memoryview(self._y))
        self._buffer.set_arg(1, memoryview(self._params))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, t, y):
        self._y[:] = y
        self._trigger()
        return self._out.copy()


def _shoot(system, flow, q0, duration, params):
    n = system.n
    y0 = np.r_[q0, np.zeros(n), np.vstack([np.eye(n), np.zeros((n, n))]).ravel(order="F")]
    solution = scipy.integrate.solve_ivp(
        flow, (0.0, duration), y0, method="DOP853", rtol=POLISH_TOL, atol=POLISH_TOL
    )
    y = solution.y[:, -1]
    return y[: 2 * n], y[2 * n :].reshape(2 * n, n, order="F"), solution.status == 0


def polish_brake_point(
    system, q0, half_period, energy, qbar, Vbar, params, quarter=False, iterations=5
):
    """Newton by shooting from (q0, T/2); returns (q0, q1, T/2, correction) or None.

    `half_period` is T/2; with `quarter` the residual is q(T/4) = qbar instead of
    p(T/2) = 0 (and q1 = 2 qbar - q0). `correction` is the largest change in (q0, T/2).
    The best iterate (smallest residual) is returned.
    """
    n = system.n
    flow = _flow_with_sensitivity(system)
    flow._params[:] = params
    rows = slice(0, n) if quarter else slice(n, 2 * n)
    q0 = np.asarray(q0, dtype=float).copy()
    duration = half_period / 2 if quarter else half_period
    start, best = np.r_[q0, duration], None
    for _ in range(iterations):
        x, S, ok = _shoot(system, flow, q0, duration, params)
        if not ok:
            break
        residual = np.r_[
            x[rows] - (qbar if quarter else 0.0),
            float(system.V(q0, params)) - Vbar - energy,
        ]
        size = float(np.max(np.abs(residual)))
        if best is not None and size >= best[0]:
            break
        q1 = 2 * qbar - q0 if quarter else x[:n].copy()
        best = (size, q0.copy(), q1, duration)
        jacobian = np.zeros((n + 1, n + 1))
        jacobian[:n, :n] = S[rows]
        jacobian[:n, n] = np.array(system.f(x, params)).ravel()[rows]
        jacobian[n, :n] = np.array(system.V_gradient(q0, params)).ravel()
        step = np.linalg.solve(jacobian, -residual)
        q0, duration = q0 + step[:n], duration + step[n]
    if best is None:
        return None
    _, q0, q1, duration = best
    correction = float(np.max(np.abs(np.r_[q0, duration] - start)))
    return q0, q1, (2 * duration if quarter else duration), correction
