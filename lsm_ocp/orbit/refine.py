"""From a solution of the mode problem to a verified `Mode`: the refinement ladder.

`build_mode` makes the Mode of an NLP solution (M(q) checked along the orbit, the joint
limits, the independent verification); `refine_mesh` climbs the ladder while that
verification fails (finer meshes, tighter integrators, the segment test, single
shooting), `polish_by_shooting` being its shooting rungs; `multipliers_of` gives the
Floquet multipliers of the Mode from the same problem. Every verification and rung
decides by the `VerifyOptions` given (`verify_options`, default the defaults).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import ModelError
from ..numerics.calls import BufferedFunction
from ..numerics.shooting import polish_brake_point
from . import stability
from .brake import BrakeKind
from .mode import Mode, decode
from .problem import duration_box, mode_problem
from .verify import (
    ESCALATION,
    VerifyOptions,
    floquet_multipliers,
    segment_check,
    unverified,
    verify_orbit,
)

__all__ = [
    "MAX_INTERVALS",
    "build_mode",
    "check_inertia",
    "limit_problems",
    "multipliers_of",
    "polish_by_shooting",
    "refine_mesh",
]

MAX_INTERVALS = 256  # the finest mesh of the ladder (intervals per half period)


def build_mode(
    system, report, problem, mode, w, P, stats, verify: bool = True, verify_options=None
) -> Mode:
    """The `Mode` value of an NLP solution `w` at the NLP parameters `P` (`NlpParameters`
    or its vector), with its independent verification by `verify_options` (with `verify`
    False, `verify.unverified()`: a trace verifies its candidates in chunks)."""
    grids, _durations, free_energy = problem.unpack(w)
    n, parameters = system.n, problem.parameters(P)
    energy = parameters.energy if free_energy is None else free_energy
    qbar = report.equilibrium
    q0, period = problem.layout.q0(w), problem.layout.period(w)
    params = parameters.params
    check_inertia(system, np.hstack([X[:n] for X in grids]).T, params, mode, energy)
    verification = (
        verify_orbit(system, q0, period, qbar, params, options=verify_options)
        if verify
        else unverified()
    )
    decoded = decode(
        problem.layout,
        w,
        system=system,
        mode=mode,
        energy=energy,
        equilibrium=qbar,
        params=params,
        solver=stats,
        verification=verification,
    )
    return replace(decoded, problems=limit_problems(system, decoded.q0, decoded.q1))


def limit_problems(system, q0, q1) -> list[str]:
    """Where the brake points leave the coordinates' limits (`MechanicalSystem.limits`,
    e.g. a URDF's joint limits): the orbit reaches at least that far."""
    problems = []
    for name, point in (("q0", q0), ("q1", q1)):
        low, high = system.limits[:, 0], system.limits[:, 1]
        outside = np.flatnonzero((point < low) | (point > high))
        if outside.size:
            joints = ", ".join(
                f"{system.coordinates[i]} = {point[i]:.4g} (limits {low[i]:.4g} .. {high[i]:.4g})"
                for i in outside
            )
            problems.append(f"brake point {name} leaves the joint limits: {joints}")
    return problems


def check_inertia(system, configurations, params, mode: int, energy: float) -> None:
    """ModelError unless M(q) is positive definite at every row of `configurations`
    ((K, n), on an orbit): where it is singular the equations of motion break down."""
    count, n = len(configurations), system.n

    def build():
        return BufferedFunction(system.M.map("M", "serial", count, [1], []))

    stacked = np.asarray(system.cached(__name__, ("M_map", count), build)(configurations.T, params))
    matrices = np.transpose(stacked.reshape(n, count, n), (1, 0, 2))  # (K, n, n)
    smallest = np.linalg.eigvalsh(0.5 * (matrices + np.transpose(matrices, (0, 2, 1))))[:, 0]
    worst = int(np.argmin(smallest))
    if not smallest[worst] > 0:
        point = "(" + ", ".join(f"{v:.10g}" for v in configurations[worst]) + ")"
        raise ModelError(
            f"{system.name}: M(q) is singular or not positive definite on the orbit of "
            f"mode {mode} at E = {energy:.6g} J, at q = {point} "
            f"(smallest eigenvalue {smallest[worst]:.3g}): the equations of motion break "
            "down there. Check M, or stay at lower energies."
        )


def refine_mesh(
    system,
    report,
    result: Mode,
    solver_options=None,
    max_intervals=MAX_INTERVALS,
    verify_options: VerifyOptions | None = None,
):
    """Make `result` verify when its independent closure exceeds closure_tol.

    First re-solve on meshes with twice the intervals while that divides the closure by
    at least 2 (the error was the discretisation's); a finer mesh that does not help is
    dropped. Then check with CVODES at tighter tolerances (the first rungs of
    `verify.ESCALATION`): on unstable orbits the check's own error is amplified by the
    Floquet multipliers. Where the closure still fails, the segment test decides
    (`polish_by_shooting(..., segments=True)`: K segments from the collocation, polished by multiple
    shooting; well conditioned however unstable the orbit); where it fails, the mesh is
    refined again (twice the intervals, at most `max_intervals`) while that brings the
    collocation closer to the polished orbit. Only where the segment test fails on the
    finest mesh too: polish the brake point by single shooting and run the whole ladder
    of integrators (the Verification then keeps the segment figures, and the closure
    decides). `verify_options` (`VerifyOptions`, default the defaults) set the
    tolerances, the segment count and every verification's integrator tolerance.
    """
    if result.kind is BrakeKind.THROUGH_EQUILIBRIUM:
        return result
    options = verify_options or VerifyOptions()
    ladder = (solver_options, max_intervals, options)
    result = _refined(system, report, result, *ladder)
    for method, tol in ESCALATION[1:]:  # maybe the check was short: tighter CVODES is cheap
        if method != "cvodes" or result.verification.closure_error <= options.closure_tol:
            break
        check = verify_orbit(
            system,
            result.q0,
            result.period,
            report.equilibrium,
            result.params,
            tol,
            tol,
            method,
            options,
        )
        result = replace(result, verification=check)
    if result.verification.closure_error <= options.closure_tol:
        return result
    return _verified_by_shooting(system, report, result, *ladder)


def _resolved(system, report, result: Mode, intervals, solver_options, options) -> Mode | None:
    """`result` re-solved on its mesh with `intervals` intervals (verified by `options`),
    or None."""
    problem = mode_problem(
        system, result.mesh.with_intervals(intervals), result.kind, solver_options
    )
    w0 = problem.seed(result.collocation_sample, result.period, report.equilibrium, result.energy)
    P = problem.nlp_params(
        result.energy, report.equilibrium_energy, report.equilibrium, system.param_vector()
    )
    w, stats = problem.correct(w0, P, duration_box(problem, w0, 0.9, 1.1))
    if not stats.feasible:
        return None
    finer = build_mode(system, report, problem, result.mode, w, P, stats, verify_options=options)
    finer.problems = list(result.problems)
    return finer


def _refined(system, report, result: Mode, solver_options, max_intervals, options) -> Mode:
    """`result` re-solved on meshes with twice the intervals while that divides the
    closure by at least 2; a finer mesh that does not help is dropped."""
    while (
        result.verification.closure_error > options.closure_tol
        and 2 * result.mesh.intervals <= max_intervals
    ):
        intervals = 2 * result.mesh.intervals
        finer = _resolved(system, report, result, intervals, solver_options, options)
        if finer is None:
            break
        ratio = finer.verification.closure_error / result.verification.closure_error
        if ratio >= 1.0:
            break  # no better on the finer mesh: keep the coarse one
        result = finer
        if ratio > 0.5:
            break  # better, but not by the discretisation's factor: stop refining
    return result


def _verified_by_shooting(
    system, report, result: Mode, solver_options, max_intervals, options
) -> Mode:
    """The shooting rungs of `refine_mesh`: the segment test, on finer meshes while they
    bring the collocation closer to the polished orbit, then single shooting."""
    by_segments = polish_by_shooting(system, report, result, True, options)
    # the closure cannot tell the discretisation's error here; the polish distance can
    while not by_segments.verified and result.mesh.intervals < max_intervals:
        intervals = min(2 * result.mesh.intervals, max_intervals)
        finer = _resolved(system, report, result, intervals, solver_options, options)
        if finer is None:
            break
        if finer.verification.closure_error <= options.closure_tol:
            return finer
        again = polish_by_shooting(system, report, finer, True, options)
        distance = again.verification.polish_distance
        before = by_segments.verification.polish_distance
        if distance is None or (before is not None and distance >= before):
            break  # no closer on the finer mesh: keep the coarse one
        result, by_segments = finer, again
    if by_segments.verified:
        return by_segments
    return _by_single_shooting(system, report, result, by_segments, options)


def _by_single_shooting(system, report, result: Mode, by_segments: Mode, options) -> Mode:
    """`result` polished by single shooting and checked by the whole ladder of
    integrators; where that fails too, the segment figures with the best closure."""
    result = polish_by_shooting(system, report, result, verify_options=options)
    if result.verification.closure_error > options.closure_tol:
        check = verify_orbit(
            system,
            result.q0,
            result.period,
            report.equilibrium,
            result.params,
            method="auto",
            options=options,
        )
        result = replace(result, verification=check)
    if result.verified:
        return result
    closure = result.verification  # failed both: the segment figures, the best closure
    return replace(
        result,
        verification=replace(
            by_segments.verification,
            closure_error=closure.closure_error,
            method=closure.method,
            rtol=closure.rtol,
            atol=closure.atol,
        ),
    )


def polish_by_shooting(
    system, report, result: Mode, segments: bool = False, verify_options=None
) -> Mode:
    """`result` with q0, q1 and T from Newton by shooting, re-verified.

    By single shooting (default): verified by the full-period closure, by CVODES first,
    then, if the closure still fails, by DOP853 at its tightest tolerance (slower, and on
    orbits with multipliers of 1e3-1e4 the difference between verifying and not).
    `result` itself if the polish fails or verifies worse.

    With `segments`: the segment test (`verify.segment_check` on `result.collocation_sample`, K from
    the largest Floquet multiplier, polished by multiple shooting); the Verification is
    the segment test's (decided_by "segments", with `result`'s full-period closure), and
    q0, q1, T are the polished ones where the polish converged.

    Either way the collocation trajectory (`unknowns`, hence `sample`) is kept, and the
    verification is by `verify_options` (`VerifyOptions`, default the defaults).
    """
    options = verify_options or VerifyOptions()
    if segments:
        return _polish_by_segments(system, report, result, options)
    return _polish_by_single_shooting(system, report, result, options)


def _polish_by_segments(system, report, result: Mode, options) -> Mode:
    """`polish_by_shooting` with `segments`: the segment test's verdict and polish."""
    check = segment_check(
        system,
        result.collocation_sample,
        result.period,
        report.equilibrium,
        result.energy,
        result.params,
        kind=result.kind,
        closure=result.verification,
        options=options,
    )
    if check.polished is None:
        return replace(result, verification=check.verification)
    correction = float(
        np.max(np.abs(np.r_[check.q0 - result.q0, (check.period - result.period) / 2]))
    )
    return replace(
        result,
        q0=check.q0,
        q1=check.q1,
        period=check.period,
        verification=check.verification,
        polish_change=correction,
        anchors=check.polished,
    )


def _polish_by_single_shooting(system, report, result: Mode, options) -> Mode:
    """`polish_by_shooting` by single shooting: CVODES, then DOP853 where the closure
    still fails; the better verified of `result` and the polished orbits."""
    best = result
    for method in ("cvodes", "dop853"):
        outcome = polish_brake_point(
            system,
            best.q0,
            best.period / 2,
            best.energy,
            report.equilibrium,
            report.equilibrium_energy,
            best.params,
            quarter=best.kind is BrakeKind.QUARTER,
            method=method,
        )
        if outcome is not None:
            q0, q1, half_period, _ = outcome
            verification = verify_orbit(
                system,
                q0,
                2 * half_period,
                report.equilibrium,
                best.params,
                method="auto",
                options=options,
            )
            if verification.closure_error < best.verification.closure_error:
                correction = float(
                    np.max(np.abs(np.r_[q0 - result.q0, half_period - result.period / 2]))
                )
                best = replace(
                    best,
                    q0=q0,
                    q1=q1,
                    period=2 * half_period,
                    verification=verification,
                    polish_change=correction,
                )
        if best.verification.closure_error <= options.closure_tol:
            break
    return best


def multipliers_of(system, report, mode: Mode) -> np.ndarray:
    """(2n,) complex Floquet multipliers of `mode`: from the collocation's own half-period
    transfer matrix (`stability`), or, for the two-phase kind, by integrating the
    variational equations."""
    if mode.kind is BrakeKind.THROUGH_EQUILIBRIUM:
        return stability.ordered(floquet_multipliers(system, mode.q0, mode.period, mode.params))
    problem = mode_problem(system, mode.mesh, mode.kind)
    P = problem.nlp_params(mode.energy, report.equilibrium_energy, report.equilibrium, mode.params)
    transfer = problem.half_period_transfer(mode.unknowns, P, keep=True)  # for its tangent
    return stability.multipliers_of_transfer(transfer)
