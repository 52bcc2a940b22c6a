"""Pseudo-arclength in (w, p) for the continuation in a parameter: past folds in p.

The unknowns are z = (w, p): the fixed-energy brake equations g(w; p) = 0 at the
system with parameter value p (its equilibrium and V(qbar) re-evaluated there), closed
by the row t . (z - anchor) = 0 with t the unit tangent at the last orbit. Each Newton
step eliminates the border on the condensed Jacobian J of g in w: dw = x - dp u with
x = -J^-1 g and u = J^-1 dg/dp, dg/dp by central differences in p (each side one
analysis of the system there), dp from the border row.
"""

from __future__ import annotations

import time

import numpy as np

from ..orbit.mode import SolverStats
from ..orbit.problem import duration_box
from .parameter_events import regula_falsi

__all__ = ["arclength_solve", "fold_between", "parameter_response", "unit_tangent"]

_RELATIVE_STEP = 1e-6  # of the central differences in p, relative to max(1, |p|)


def parameter_response(parameter_problem, problem, jacobian, w, value: float, near) -> np.ndarray:
    """u = J^-1 dg/dp (n_unknowns,) at the unknowns `w` of `problem` and parameter
    `value`, on the condensed `jacobian` there: central differences of J^-1 g in p
    (`ModeProblem.newton_step`), the equilibria sought from `near` (n,). ModelError
    where the model is refused at either side."""
    h = _RELATIVE_STEP * max(1.0, abs(value))
    steps = []
    for side in (value + h, value - h):
        system, report = parameter_problem.at(side, near)
        _, step = problem.newton_step(jacobian, w, parameter_problem.nlp_params(system, report))
        steps.append(np.zeros_like(w) if step is None else step)
    return -(steps[0] - steps[1]) / (2 * h)  # newton_step gives -J^-1 g


def unit_tangent(response: np.ndarray, along: np.ndarray) -> np.ndarray:
    """The unit tangent (dw/dp, 1) / norm = (-u, 1) / norm of the branch, oriented along
    `along` (a secant over (w, p))."""
    tangent = np.r_[-response, 1.0]
    tangent /= np.linalg.norm(tangent)
    return tangent if tangent @ along >= 0 else -tangent


def arclength_solve(parameter_problem, problem, anchor, tangent, near, tol=1e-10, max_iter=12):
    """Newton on g(w; p) = 0 and tangent . (z - anchor) = 0 from z = `anchor` (over (w,
    p)); (w, p, SolverStats) or (None, None, stats) where it fails (why in the stats'
    status). ModelError where the model is refused."""
    started, z = time.perf_counter(), np.array(anchor, dtype=float)
    box = duration_box(problem, z[:-1])
    for iteration in range(max_iter + 1):
        system, report = parameter_problem.at(z[-1], near)
        P = parameter_problem.nlp_params(system, report)
        jacobian = problem.linearized(z[:-1], P)
        g, step = problem.newton_step(jacobian, z[:-1], P)
        row = tangent @ (z - anchor)
        error = max(float(np.max(np.abs(g))), abs(row))
        if error <= tol:
            stats = SolverStats(
                "converged",
                iteration,
                time.perf_counter() - started,
                error,
                "newton",
                jacobian.sign,
            )
            return z[:-1], float(z[-1]), stats
        if step is None or iteration == max_iter:
            break
        u = parameter_response(parameter_problem, problem, jacobian, z[:-1], z[-1], near)
        t_w, t_p = tangent[:-1], tangent[-1]
        dp = (-row - t_w @ step) / (t_p - t_w @ u)
        z = z + np.r_[step - dp * u, dp]
        if not box[0] < z[problem.duration_index()][0] < box[1]:
            break
    status = "singular Jacobian" if step is None else "max_iter"
    stats = SolverStats(status, iteration, time.perf_counter() - started, np.inf, "newton")
    return None, None, stats


def fold_between(parameter_problem, problem, ends, slopes, near, tol: float) -> dict:
    """The fold between two solutions `ends` (z_a, z_b over (w, p)) where dp/ds has the
    `slopes` (at a, b; of opposite signs, s along b - a): dp/ds on the hyperplanes
    normal to the chord at fractions theta of it, each one `arclength_solve`, its zero
    by `regula_falsi` in theta to `tol` / |p_b - p_a| (p is stationary there, so
    tol-close in p). {"value" (p there), "theta", "theta_bracket", "solves",
    "method"}; "method" says "not located" where a solve failed (value the larger or
    smaller end, as the slopes say)."""
    z_a, z_b = (np.asarray(z, dtype=float) for z in ends)
    chord = z_b - z_a
    normal = chord / np.linalg.norm(chord)
    solved = {}

    def slope(theta):
        w, p, _ = arclength_solve(parameter_problem, problem, z_a + theta * chord, normal, near)
        if w is None:
            return None
        system, report = parameter_problem.at(p, near)
        jacobian = problem.linearized(w, parameter_problem.nlp_params(system, report))
        response = parameter_response(parameter_problem, problem, jacobian, w, p, near)
        solved[theta] = p
        return float(unit_tangent(response, chord)[-1])

    span = max(abs(z_b[-1] - z_a[-1]), tol)
    located = regula_falsi(slope, 0.0, 1.0, slopes[0], slopes[1], min(tol / span, 1e-3))
    theta = located.pop("value")
    located["theta_bracket"] = located.pop("bracket")
    if theta not in solved and slope(theta) is None:
        located["method"] = "not located (a corrector solve failed)"
    extreme = max if slopes[0] > 0 else min
    value = solved.get(theta, extreme(z_a[-1], z_b[-1]))
    return {**located, "value": float(value), "theta": float(theta)}
