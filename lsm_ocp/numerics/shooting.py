"""Polishing a brake point by shooting, beyond the collocation's rounding floor.

On strongly unstable orbits (largest Floquet multiplier |mu| >> 1) the collocation pins
q0 only to about rounding times the BVP's condition: its residual cannot go below
rounding and the BVP amplifies that. One period of integration amplifies the same
error by |mu|, so the closure check can fail although the mesh has converged.
Newton's method on the shooting residual, started from the collocation answer and
integrated with CVODES (Adams) at 1e-13 together with the sensitivities to q0, brings
q0 and T to about the integrator's tolerance.

Half period: unknowns (q0, T/2), residual (p(T/2), V(q0) - V(qbar) - E).
Quarter period (Rosenberg): unknowns (q0, T/4), residual (q(T/4) - qbar, same energy).

Where one shot over T/2 is itself too ill-conditioned (multipliers of 1e5 and more),
`polish_segments` is the multiple-shooting form: m segment states and the duration as
unknowns, the same end and energy conditions plus continuity between segments.
"""

from __future__ import annotations

import casadi as cs
import numpy as np
import scipy.integrate

from .calls import BufferedFunction, adams_flow, buffered, variational_flow

__all__ = ["POLISH_TOL", "brake_jacobian_determinant", "polish_brake_point", "polish_segments"]

POLISH_TOL = {"cvodes": 1e-13, "dop853": 3e-14}  # rtol = atol (scipy's floor is 100 eps)


def _flow_with_sensitivity(system, method, tol=None):
    """y' = (f(x), df/dx S) with S = dx/dq0 of shape (2n, n): a buffered CVODES integrator
    over the scaled time [0, 1] (duration as a parameter), or the buffered right-hand
    side for scipy's DOP853."""
    tol = POLISH_TOL[method] if tol is None else tol

    def build():
        _, theta = system.symbols
        n = system.n
        x, S, duration = cs.SX.sym("x", 2 * n), cs.SX.sym("S", 2 * n, n), cs.SX.sym("T")
        y = cs.vertcat(x, cs.vec(S))
        rhs = cs.vertcat(system.f(x, theta), cs.vec(cs.mtimes(system.f_jacobian(x, theta), S)))
        if method == "cvodes":
            return adams_flow("shooting", y, rhs, duration, theta, tol)
        return BufferedFunction(cs.Function("flow", [y, theta], [rhs]))

    return system.cached(__name__, ("flow", method, tol), build)


def _shoot(system, q0, duration, params, method, tol=None):
    """(x(duration), S(duration), ok) from (q0, 0) with S(0) = d x0 / d q0."""
    n = system.n
    tol = POLISH_TOL[method] if tol is None else tol
    flow = _flow_with_sensitivity(system, method, tol)
    y0 = np.r_[q0, np.zeros(n), np.vstack([np.eye(n), np.zeros((n, n))]).ravel(order="F")]
    if method == "cvodes":
        try:
            y = flow(x0=y0, p=np.r_[duration, params])[0]
        except RuntimeError:
            return None, None, False
    else:
        solution = scipy.integrate.solve_ivp(
            lambda t, state: flow(state, params),
            (0.0, duration),
            y0,
            method="DOP853",
            rtol=tol,
            atol=tol,
        )
        y = solution.y[:, -1]
        if solution.status != 0:
            return None, None, False
    return y[: 2 * n], y[2 * n :].reshape(2 * n, n, order="F"), True


def polish_brake_point(
    system,
    q0,
    half_period,
    energy,
    qbar,
    Vbar,
    params,
    quarter=False,
    iterations=5,
    method="cvodes",
):
    """Newton by shooting from (q0, T/2); returns (q0, q1, T/2, correction) or None.

    `half_period` is T/2; with `quarter` the residual is q(T/4) = qbar instead of
    p(T/2) = 0 (and q1 = 2 qbar - q0). `correction` is the largest change in (q0, T/2).
    The best iterate (smallest residual) is returned. `method`: "cvodes" (Adams, compiled
    right-hand side) or "dop853" (scipy, tighter but slower).
    """
    n = system.n
    rows = _brake_rows(n, quarter)
    q0 = np.asarray(q0, dtype=float).copy()
    duration = half_period / 2 if quarter else half_period
    start, best = np.r_[q0, duration], None
    for _ in range(iterations):
        x, S, ok = _shoot(system, q0, duration, params, method)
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
        step = np.linalg.solve(_brake_jacobian(system, q0, x, S, params, rows), -residual)
        q0, duration = q0 + step[:n], duration + step[n]
    if best is None:
        return None
    _, q0, q1, duration = best
    correction = float(np.max(np.abs(np.r_[q0, duration] - start)))
    return q0, q1, (2 * duration if quarter else duration), correction


DETERMINANT_STEP = 1e-4  # rad: central differences good to ~1e-8 at CVODES 1e-12


def brake_jacobian_determinant(system, q0, half_period, params, quarter=False) -> float:
    """det d(residual) / d(q0, T/2) of the shooting residual at a brake point.

    Zero where a nontrivial Floquet multiplier passes +1 with a time-reversible
    eigenvector (a branch point) or where E folds; an independent check of the
    collocation determinant's sign changes. d x(T/2) / d q0 by central differences
    (step DETERMINANT_STEP) of the CVODES flow of the state alone at 1e-12: 2n + 1
    integrations of 2n states, where the variational equations would integrate
    2n (n + 1) states and take seconds to build for n = 12.
    """
    n = system.n
    duration = half_period / 2 if quarter else half_period

    def build():
        _, theta = system.symbols
        x, T = cs.SX.sym("x", 2 * n), cs.SX.sym("T")
        return adams_flow("brake_map", x, system.f(x, theta), T, theta, 1e-12)

    flow = system.cached(__name__, ("state_flow", 1e-12), build)
    q0 = np.asarray(q0, dtype=float)
    x0, p = np.concatenate([q0, np.zeros(n)]), np.concatenate([[duration], params])
    rows = _brake_rows(n, quarter)
    try:
        end = flow(x0=x0, p=p)[0]
        columns = []
        for step in DETERMINANT_STEP * np.eye(2 * n)[:n]:  # the q0 directions
            forward, backward = flow(x0=x0 + step, p=p)[0], flow(x0=x0 - step, p=p)[0]
            columns.append((forward - backward)[rows] / (2 * DETERMINANT_STEP))
    except RuntimeError:  # CVODES gave up
        return float("nan")
    sensitivity = np.zeros((2 * n, n))
    sensitivity[rows] = np.array(columns).T
    return float(np.linalg.det(_brake_jacobian(system, q0, end, sensitivity, params, rows)))


def _brake_rows(n, quarter) -> slice:
    """The rows of the state (2n,) a brake condition zeroes: q (quarter: q(T/4) = qbar)
    or p (half: p(T/2) = 0)."""
    return slice(0, n) if quarter else slice(n, 2 * n)


def _brake_jacobian(system, q0, end, sensitivity, params, rows) -> np.ndarray:
    """d(x(T/2)[rows], V(q0)) / d(q0, T/2), (n + 1, n + 1), from the end state x(T/2) and
    S = d x(T/2) / d q0 (2n, n; only its `rows` are read) of a shot from (q0, 0)."""
    n = system.n
    jacobian = np.zeros((n + 1, n + 1))
    jacobian[:n, :n] = sensitivity[rows]
    jacobian[:n, n] = buffered(system, "f", system.f)(end, params)[rows]
    jacobian[n, :n] = np.array(system.V_gradient(q0, params)).ravel()
    return jacobian


# -- multiple shooting -------------------------------------------------------------------


def polish_segments(
    system,
    starts,
    duration,
    energy,
    qbar,
    Vbar,
    params,
    quarter=False,
    iterations=8,
    tol=POLISH_TOL["cvodes"],
):
    """Multiple-shooting Newton on m segments of [0, T/2] (or [0, T/4] with `quarter`);
    returns (starts, end, duration, residual) or None.

    `starts` (2n, m): the states at t_k = k h, h = duration / m, k = 0..m-1, on the
    orbit (e.g. from the collocation); `duration` is T/2 (T/4 with `quarter`). Unknowns:
    q0 (p0 = 0 is kept), the states x_1..x_{m-1} and the duration; residual: the
    continuity defects phi_h(x_k) - x_{k+1} (k < m - 1), the brake condition
    p(T/2) = 0 at the end of the last segment (q(T/4) = qbar with `quarter`), and the
    energy V(q0) - Vbar - E. Square: n + 2n (m - 1) + 1 equations and unknowns. Each
    segment is integrated independently by CVODES (Adams) at rtol = atol = `tol` with
    its state sensitivity (the variational equations on the explicit vector field), so
    the Jacobian's blocks grow only by the amplification within one segment, however
    unstable the orbit. Returns the best iterate (smallest max |residual|): the polished
    starts (2n, m), the state at the end of the last segment (2n,), the duration and
    that residual.
    """
    n = system.n
    X = np.array(starts, dtype=float, copy=True)
    m = X.shape[1]
    X[n:, 0] = 0.0
    flow = variational_flow(system, tol)
    brake = (qbar, energy, Vbar, quarter)
    best = None
    for _ in range(iterations):
        ends = _shoot_segments(flow, X, duration / m, params)
        if ends is None:
            break
        residual, jacobian = _segment_equations(system, X, ends, brake, params)
        error = float(np.max(np.abs(residual)))
        if best is not None and error >= best[3]:
            break
        best = (X.copy(), ends[-1][0].copy(), float(duration), error)
        try:
            step = np.linalg.solve(jacobian, -residual)
        except np.linalg.LinAlgError:
            break
        X[:n, 0] += step[:n]
        X[:, 1:] += step[n:-1].reshape(m - 1, 2 * n).T
        duration += step[-1]
    return best


def _shoot_segments(flow, X, h, params):
    """[(x(h), Phi(h))] of each segment started from a column of X (2n, m) with Phi(0) = I,
    by the variational `flow` over h (s): m pairs ((2n,), (2n, 2n)); None if CVODES gave
    up or an end is not finite."""
    nx = X.shape[0]
    try:
        ends = []
        for k in range(X.shape[1]):
            y = flow(x0=np.r_[X[:, k], np.eye(nx).ravel()], p=np.r_[h, params])[0]
            ends.append((y[:nx], y[nx:].reshape(nx, nx, order="F")))
    except RuntimeError:  # CVODES gave up
        return None
    if not all(np.all(np.isfinite(end)) for end, _ in ends):
        return None
    return ends


def _segment_equations(system, X, ends, brake, params):
    """Residual (N,) and Jacobian (N, N), N = n + 2n (m - 1) + 1, of `polish_segments` at
    the segment starts X (2n, m) from their `ends`; brake: (qbar (n,), energy E (J),
    V(qbar) (J), quarter). Columns: q0, x_1..x_{m-1}, the duration."""
    n, nx, m = system.n, 2 * system.n, X.shape[1]
    qbar, energy, Vbar, quarter = brake
    rows = _brake_rows(n, quarter)
    target = np.asarray(qbar, dtype=float) if quarter else np.zeros(n)
    field = buffered(system, "f", system.f)
    size = n + nx * (m - 1) + 1
    residual, jacobian = np.zeros(size), np.zeros((size, size))
    for k, (end, Phi) in enumerate(ends):
        block = Phi[:, :n] if k == 0 else Phi  # derivative in the segment's own start
        column = 0 if k == 0 else n + nx * (k - 1)
        width = block.shape[1]
        slope = field(end, params) / m  # d end / d duration
        if k < m - 1:
            span = slice(nx * k, nx * (k + 1))
            residual[span] = end - X[:, k + 1]
            jacobian[span, column : column + width] = block
            jacobian[span, n + nx * k : n + nx * (k + 1)] = -np.eye(nx)
            jacobian[span, -1] = slope
        else:
            span = slice(nx * k, nx * k + n)
            residual[span] = end[rows] - target
            jacobian[span, column : column + width] = block[rows]
            jacobian[span, -1] = slope[rows]
    residual[-1] = float(system.V(X[:n, 0], params)) - Vbar - energy
    jacobian[-1, :n] = np.array(system.V_gradient(X[:n, 0], params)).ravel()
    return residual, jacobian
