"""The direct solve of one brake trajectory: the mode problem seeded from the linear mode
or a guess, solved (`solve_and_check`), guarded, refined (`refine.refine_mesh`), and its
membership of the family decided (`with_membership`).

The guards against known traps of a direct solve (each reported in `Mode.problems`, or
raised):
* *zero or negative duration*: T/2 = 0 with any q0 on the energy level satisfies all
  constraints, T/2 < 0 gives the mirrored orbit; the duration is boxed in
  [0.5, 1.9] x the predicted one and a solution on the box edge is rejected;
* *orbit traversed several times*: the box stays below 2x the prediction, and an
  interior near-zero of |p| on the collocation grid is reported;
* *another mode or branch*: the brake point's modal content is compared with the
  guess (dominant linear mode, cosine similarity);
* *sliding to the equilibrium*: the energy equation keeps q0 off qbar; the two-phase
  problem boxes the energy in [0.5, 1.5] E;
* *failed solve*: Newton on the square system runs first and IPOPT (with the box)
  where Newton fails; a constraint violation above 1e-9 raises `SolveError`; the
  solver's status is reported, not trusted.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import scipy.optimize

from ..errors import SolveError
from ..model.analysis import analyze
from ..numerics.calls import blas_single_threaded
from .brake import BrakeKind
from .mode import Mode
from .problem import DEFAULT_MESH, duration_box, mode_problem
from .refine import build_mode, multipliers_of, refine_mesh

__all__ = [
    "NEAR_LINEAR",
    "interior_rests",
    "linear_motion",
    "modal_coordinates",
    "mode_through_equilibrium",
    "solve_and_check",
    "solve_direct",
    "with_membership",
]

NEAR_LINEAR = 0.01  # |T / T_linear - 1| within which a cold solve is taken as on its family


def solve_direct(
    system,
    mode,
    energy,
    rosenberg=False,
    mesh=None,
    guess=None,
    solver_options=None,
    verify_options=None,
) -> Mode:
    """The cold solve of `mode` (1..n) at `energy` (J above qbar) from the linear mode, or
    from `guess` (a Mode), on `mesh` (None: `Mesh()` refined while the closure exceeds
    closure_tol), with its multipliers and `on_family` (see `with_membership`); the quarter
    period problem where `rosenberg` (Rosenberg manifolds predicted); verified by
    `verify_options` (`VerifyOptions`, default the defaults)."""
    report = analyze(system)
    adaptive, mesh = mesh is None, mesh or DEFAULT_MESH
    with blas_single_threaded():  # many small blocks: see `calls.blas_single_threaded`
        kind = BrakeKind.QUARTER if rosenberg else BrakeKind.HALF
        problem = mode_problem(system, mesh, kind, solver_options)
        state, period = _seed_motion(system, report, mode, energy, guess)
        w0 = problem.seed(state, period, report.equilibrium, energy)
        bounds = duration_box(problem, w0, 0.5, 1.9)
        result = solve_and_check(
            system, report, problem, mode, energy, w0, bounds, guess, verify_options=verify_options
        )
        path = {"method": "direct", "guess_energy": None if guess is None else guess.energy}
        result = replace(result, path=path)
        if adaptive:
            result = refine_mesh(
                system, report, result, solver_options, verify_options=verify_options
            )
        result = replace(result, multipliers=multipliers_of(system, report, result))
    return with_membership(report, result, guess)


def mode_through_equilibrium(
    system, base: Mode, guess=None, solver_options=None, verify_options=None
) -> Mode:
    """The isolated mode through qbar near `base.energy`, on `base`'s mesh (two-phase
    problem, energy free), or `base` with `rosenberg_found` False where there is none;
    verified by `verify_options` (`VerifyOptions`, default the defaults)."""
    report = analyze(system)
    with blas_single_threaded():
        solving = (solver_options, verify_options)
        found = _solve_through_equilibrium(system, report, base, base.mesh, *solving)
        result = replace(found, on_family=base.on_family, path={**base.path, "then": "two-phase"})
        result = replace(result, multipliers=multipliers_of(system, report, result))
    return with_membership(report, result, guess)


def with_membership(report, result: Mode, guess: Mode | None) -> Mode:
    """`result` with `on_family` set: from a guess, the guess's membership where the
    guards passed; cold, only near the linear limit (period within NEAR_LINEAR of the
    linear one and the brake point dominated by the linear mode). A warning where the
    membership is not established."""
    if guess is not None:
        on_family = bool(guess.on_family) and not result.problems
    else:
        linear = report.linear_periods[result.mode - 1]
        near = abs(result.period / linear - 1) <= NEAR_LINEAR
        on_family = near and not result.problems
    if not on_family:
        warnings.warn(
            f"{result.system.name} mode {result.mode} at E = {result.energy:g} J: the orbit "
            "found is not established as a member of this Eigenmanifold (a direct solve far "
            "from the linear limit can land on another family); use method='auto' (by "
            "continuation) or trace_family.",
            stacklevel=3,
        )
    return replace(result, on_family=on_family)


def solve_and_check(
    system,
    report,
    problem,
    mode,
    energy,
    w0,
    bounds,
    guess=None,
    energy_bounds=None,
    verify_options=None,
):
    """Solve (Newton on the square problems, IPOPT where it fails and for the two-phase
    one), build the Mode, run the guards and the verification (by `verify_options`)."""
    params = system.param_vector()
    P = problem.nlp_params(energy, report.equilibrium_energy, report.equilibrium, params)
    if problem.kind is BrakeKind.THROUGH_EQUILIBRIUM:
        w, stats = problem.solve(w0, P, bounds, energy_bounds)
    else:
        w, stats = problem.correct(w0, P, bounds)
    if not stats.feasible:
        raise SolveError(
            f"{system.name} mode {mode}: no brake trajectory found at E = {energy:g} J "
            f"({stats.method}: {stats.status}, {stats.iterations} iterations, constraint violation "
            f"{stats.constraint_violation:.1e}). The energy may be beyond what this family "
            "reaches (a separatrix or a fold), or the guess too far: try a smaller energy, a "
            "guess from a neighbouring energy, or trace_family to see how far the family goes."
        )
    result = build_mode(system, report, problem, mode, w, P, stats, verify_options=verify_options)
    result.problems += _guard_problems(report, problem, result, w, bounds, guess)
    return result


def linear_motion(system, report, mode, energy):
    """(state(t) -> (q, p), period) of the linear mode, its amplitude set by the energy.

    The amplitude a solves V(qbar + a v) - V(qbar) = E along the mode shape v where that
    has a root below 3 times the linear estimate sqrt(2 E) / w, else the linear estimate.
    """
    qbar, params = report.equilibrium, system.param_vector()
    shape, omega = report.mode_shapes[:, mode - 1], report.omega[mode - 1]
    Vbar = report.equilibrium_energy
    linear = math.sqrt(2 * energy) / omega

    def rise(a):
        return float(system.V(qbar + a * shape, params)) - Vbar - energy

    amplitude = linear
    if rise(3 * linear) > 0:
        amplitude = scipy.optimize.brentq(rise, 0.0, 3 * linear, xtol=1e-14)
    M = np.array(system.M(qbar, params))

    def state(t):
        t = np.asarray(t, dtype=float)[:, None]
        q = qbar + amplitude * np.cos(omega * t) * shape
        p = -amplitude * omega * np.sin(omega * t) * (M @ shape)
        return q, p

    return state, 2 * np.pi / omega


def _seed_motion(system, report, mode, energy, guess):
    if guess is None:
        return linear_motion(system, report, mode, energy)
    if not isinstance(guess, Mode):
        raise ValueError(f"guess must be a Mode, got {type(guess).__name__}.")
    return guess.collocation_sample, guess.period


def modal_coordinates(report, q):
    """Coefficients of q - qbar in the M(qbar)-normalised mode shapes, (n,)."""
    return np.linalg.solve(report.mode_shapes, np.asarray(q) - report.equilibrium)


def interior_rests(mode: Mode, tol=1e-6) -> int:
    """Near-zeros of the kinetic energy strictly inside (0, T/2) on the collocation grid."""
    t, _q, p = mode.t, mode.q, mode.p
    speed = np.sum(p**2, axis=1)
    scale = np.max(speed)
    inner = speed[1:-1]
    minima = (inner <= speed[:-2]) & (inner <= speed[2:]) & (inner < tol * scale)
    edge = max(2, len(t) // 50)
    minima[: edge - 1] = False
    minima[-(edge - 1) :] = False
    return int(np.sum(minima))


def _guard_problems(report, problem, result, w, bounds, guess):
    problems = []
    durations = w[problem.duration_index()]
    if np.any(np.isclose(durations, bounds[0], rtol=1e-6)) or np.any(
        np.isclose(durations, bounds[1], rtol=1e-6)
    ):
        problems.append(
            f"the duration reached its box [{bounds[0]:.4g}, {bounds[1]:.4g}] s: a spurious "
            "solution (zero or multiple traversal); try a guess closer to the expected period"
        )
    extra = interior_rests(result)
    if extra:
        problems.append(
            f"|p| nearly vanishes {extra} time(s) inside the half period: the orbit found "
            f"is traversed {extra + 1} times or is not a brake trajectory of this family"
        )
    found = modal_coordinates(report, result.q0)
    if guess is None:
        dominant = int(np.argmax(np.abs(found))) + 1
        if dominant != result.mode:
            problems.append(
                f"the brake point is dominated by linear mode {dominant}, not {result.mode}: "
                "the solve may have landed on another family; trace the family from low energy"
            )
    else:
        expected = modal_coordinates(report, guess.q0)
        similarity = abs(found @ expected) / (np.linalg.norm(found) * np.linalg.norm(expected))
        if similarity < 0.9:
            problems.append(
                f"the brake point's modal content differs from the guess (cosine {similarity:.3f})"
                ": possibly another branch"
            )
    return problems


def _solve_through_equilibrium(system, report, base, mesh, solver_options, verify_options):
    """Isolated mode through qbar near `base.energy` (two-phase problem, energy free)."""
    problem = mode_problem(system, mesh, BrakeKind.THROUGH_EQUILIBRIUM, solver_options)
    w0 = problem.seed(base.collocation_sample, base.period, report.equilibrium, base.energy)
    _grids, durations, _ = problem.unpack(w0)
    total = float(np.sum(durations))
    bounds = (0.02 * total, 0.98 * total)
    energy_bounds = (0.5 * base.energy, 1.5 * base.energy)
    try:
        result = solve_and_check(
            system,
            report,
            problem,
            base.mode,
            base.energy,
            w0,
            bounds,
            base,
            energy_bounds,
            verify_options,
        )
    except SolveError:
        problems = [*base.problems, "no mode through the equilibrium found near this energy"]
        return replace(base, rosenberg_found=False, problems=problems)
    miss = float(np.linalg.norm(result.segments[0][1][: system.n, -1] - report.equilibrium))
    on_edge = np.isclose(result.energy, energy_bounds, rtol=1e-6).any()
    result.rosenberg_found = bool(miss <= 1e-8 and not on_edge and result.verified)
    if not result.rosenberg_found:
        found = (
            f"no mode through the equilibrium found near this energy (closest approach "
            f"{miss:.2e}{', energy at the edge of its box' if on_edge else ''}); for n > 2 such "
            "modes are generically absent"
        )
        return replace(base, rosenberg_found=False, problems=[*base.problems, found])
    return result
