"""Continuation of one brake orbit in a system parameter at fixed energy.

The problem (`ParameterProblem`: the nominal system, the parameter entry, the mode and
the energy), the continuation (`ParameterTrace`) and the result (`ParameterFamily`, in
parameter_family.py) are separate values. At each parameter value p the system is the
nominal one with the entry set to p; its analysis (`analyze`, the equilibrium sought
from the last one) gives qbar(p) and V(qbar(p)), so that the energy stays measured
above the equilibrium of the system at p, and the mode problem of the model (built once
per model and mesh) is solved with those NLP parameters: no rebuild.

Natural steps in p: a predictor (the first step one Newton step from the last orbit at
the new value, i.e. the tangent dw/dp; then the secant through the last two orbits),
Newton on the square fixed-energy system, the energy trace's branch guard
(`stepping.branch_guard`), and each orbit verified alone by an independent integration
(`refine.build_mode`, the mesh refined where its closure asks: the parameter values
differ from mode to mode, so the energy trace's stacked verification does not apply).
Steps double after easy corrections and halve on failure. Where they fall below the
smallest step (a fold in p, which natural steps cannot pass) the continuation goes on
by pseudo-arclength in (w, p) (`parameter_arclength`), reporting a FOLD where dp/ds
changes sign (located along the step's chord); it stops where the arclength steps
fall below their smallest too, where the model is refused at the parameter value (M
not positive definite, the equilibrium lost), or where the branch goes back past its
start.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .. import interrupts
from ..errors import ModelError
from ..model.analysis import Report, analyze
from ..model.entries import ParameterEntry
from ..model.system import MechanicalSystem
from ..numerics.shooting import brake_jacobian_determinant
from ..orbit import stability
from ..orbit.brake import BrakeKind
from ..orbit.mode import Mode
from ..orbit.problem import NlpParameters, duration_box, mode_problem
from ..orbit.refine import MAX_INTERVALS, build_mode, multipliers_of, refine_mesh
from ..orbit.verify import floquet_multipliers
from ..progress import Meter
from .family import PointKind, unknowns_on
from .options import ContinuationOptions
from .parameter_arclength import (
    arclength_solve,
    fold_between,
    parameter_response,
    unit_tangent,
)
from .parameter_events import locate_events, merged, test_values
from .parameter_family import (
    ParameterFamily,
    ParameterPoint,
    ParameterState,
    ParameterStop,
    ParameterStopKind,
    interrupted_stop,
    reached_stop,
    refused_stop,
)
from .stepping import FailureReason, StepFailure, branch_guard

__all__ = ["ParameterProblem", "ParameterTrace", "resampled", "trace_from_mode"]

REFINED_TOL = 1e-5  # rad or m: a solution resampled on a finer mesh moves its brake point less


@dataclass(frozen=True)
class ParameterProblem:
    """The fixed-energy brake problem of linear mode `mode` at `energy` (J above
    V(qbar)) of `system` as the parameter `entry` varies; `options` give the guard and
    verification tolerances."""

    system: MechanicalSystem
    entry: ParameterEntry
    mode: int
    energy: float
    options: ContinuationOptions

    def at(self, value: float, near=None) -> tuple[MechanicalSystem, Report]:
        """(the system at parameter `value`, its analysis with the equilibrium sought
        from `near` (n,)); ModelError where the model is refused there."""
        system = self.entry.applied(self.system, value)
        return system, analyze(system, equilibrium=near)

    def nlp_params(self, system: MechanicalSystem, report: Report) -> NlpParameters:
        """The NLP parameters of the problem on `system` (at some parameter value)."""
        return NlpParameters(
            self.energy, report.equilibrium_energy, report.equilibrium, system.param_vector()
        )

    def solve(self, value: float, near: _Point, problem, predicted):
        """The corrected solution at parameter `value` by Newton from the `predicted`
        unknowns of `problem` (a `ModeProblem` of the model), checked by the branch guard
        against the orbit `near`: a `_Solved`, a StepFailure, or a `_Refusal`."""
        try:
            system, report = self.at(value, near.report.equilibrium)
        except ModelError as error:
            return _Refusal(str(error))
        P = self.nlp_params(system, report)
        solved = problem.newton(predicted, P, duration_box(problem, predicted), reuse=True)
        if not solved.stats.feasible:
            return StepFailure(FailureReason.CORRECTOR, str(solved.stats.status))
        w, w_near = solved.unknowns, unknowns_on(problem, near.report, near.mode)
        failure = branch_guard(self.options, report, problem, w, predicted, w_near)
        return failure or _Solved(value, system, report, problem, w, P, solved.stats)

    def accepted(self, solved: _Solved, scale: float) -> _Point | StepFailure:
        """The orbit of a `solved` solution, verified independently (the mesh refined
        where the closure asks), with its multipliers and test values (the determinant
        scaled by exp(-`scale`))."""
        checks = self.options.verify
        system, report = solved.system, solved.report
        try:
            mode = build_mode(
                system,
                report,
                solved.problem,
                self.mode,
                solved.w,
                solved.P,
                solved.stats,
                True,
                checks,
            )
        except ModelError as error:  # M singular on the orbit
            return StepFailure(FailureReason.SINGULAR_INERTIA, str(error))
        if mode.verification.closure_error > checks.closure_tol:
            mode = refine_mesh(system, report, mode, None, MAX_INTERVALS, checks)
        if not mode.verified:
            closure = mode.verification.closure_error
            return StepFailure(FailureReason.VERIFICATION, f"not verified (closure {closure:.1e})")
        path = {"method": "parameter", "parameter": self.entry.label}
        return self.point(solved.value, replace(mode, path=path), report, scale)

    def point(self, value: float, mode: Mode, report: Report, scale: float) -> _Point:
        """The accepted `_Point` of a verified `mode` at `value`, with its multipliers
        and test values."""
        mode = replace(mode, multipliers=multipliers_of(mode.system, report, mode))
        problem = mode_problem(self.system, mode.mesh, mode.kind)
        P = self.nlp_params(mode.system, report)
        tests = test_values(mode.multipliers, problem.jacobian_sign(mode.unknowns, P), scale)
        return _Point(value, mode, report, tests)

    def tests_at(self, value: float, a: _Point, b: _Point, scale: float, mesh=None):
        """The test values at `value` between the orbits `a` and `b`: the corrector from
        their chord on b's mesh; on a finer `mesh`, from that solution resampled (next to
        a branch point a chord's prediction can lead Newton onto the other branch, the
        coarse solution does not). None where a solve fails."""
        problem = mode_problem(self.system, b.mode.mesh, b.mode.kind)
        w_a, w_b = (unknowns_on(problem, p.report, p.mode) for p in (a, b))
        predicted = w_a + (value - a.value) / (b.value - a.value) * (w_b - w_a)
        solved = self.solve(value, a, problem, predicted)
        if isinstance(solved, _Solved) and mesh is not None and mesh != b.mode.mesh:
            solved = _refined(solved, self.mode, mode_problem(self.system, mesh, b.mode.kind))
            problem = None if solved is None else solved.problem
        if not isinstance(solved, _Solved):
            return None
        w, P = solved.w, solved.P
        multipliers = stability.multipliers_of_transfer(problem.half_period_transfer(w, P))
        return test_values(multipliers, problem.jacobian_sign(w, P), scale)

    def confirmed(self, a: _Point, b: _Point, slot: int) -> bool:
        """Does an integration independent of the collocation see test value `slot`
        change sign between the orbits `a` and `b`: the CVODES shooting determinant
        (slot 3), or the event function of the CVODES monodromy?"""
        values = []
        for point in (a, b):
            mode = point.mode
            params = mode.system.param_vector()
            if slot == 3:
                quarter = mode.kind is BrakeKind.QUARTER
                half = mode.period / 2
                values.append(
                    brake_jacobian_determinant(mode.system, mode.q0, half, params, quarter)
                )
            else:
                multipliers = floquet_multipliers(mode.system, mode.q0, mode.period, params)
                values.append(stability.event_functions(multipliers)[slot])
        return bool(values[0] * values[1] < 0)


def resampled(solved: _Solved, mode: int, problem) -> np.ndarray:
    """The unknowns of `solved` (a solution of linear mode `mode`) on the mesh of the mode
    problem `problem` (`unknowns_on` of its unverified Mode)."""
    s = solved
    mode_value = build_mode(s.system, s.report, s.problem, mode, s.w, s.P, s.stats, False)
    return unknowns_on(problem, s.report, mode_value)


def _refined(solved: _Solved, mode: int, fine) -> _Solved | None:
    """The solution `solved` (of linear mode `mode`) corrected on the finer mode problem
    `fine` from its resampling: the same orbit (its brake point within REFINED_TOL), or
    None. No branch guard: the coarse solution fixed the branch, and next to a branch
    point the guard's step is the resampling's, too small to measure against."""
    s = solved
    seed = resampled(s, mode, fine)
    found = fine.newton(seed, s.P, duration_box(fine, seed))
    if not found.stats.feasible:
        return None
    moved = np.max(np.abs(fine.layout.q0(found.unknowns) - s.problem.layout.q0(s.w)))
    if moved > REFINED_TOL:
        return None
    return replace(s, problem=fine, w=found.unknowns, stats=found.stats)


def event_checks(problem: ParameterProblem, a: _Point, b: _Point, scale: float):
    """(fine, confirm) of `parameter_events.locate_events` for the step from `a` to `b`:
    the test values on b's mesh of twice the intervals (None beyond
    locate_max_intervals) and the independent confirmation."""
    mesh = b.mode.mesh.with_intervals(2 * b.mode.mesh.intervals)
    allowed = mesh.intervals <= problem.options.locate_max_intervals

    def fine(value):
        return problem.tests_at(value, a, b, scale, mesh) if allowed else None

    return fine, lambda slot: problem.confirmed(a, b, slot)


@dataclass(frozen=True)
class _Solved:
    """A corrected solution: parameter `value`, the system and its report there, the
    mode `problem`, unknowns `w`, NLP parameters `P` and the solver's `stats`."""

    value: float
    system: MechanicalSystem
    report: Report
    problem: object
    w: np.ndarray
    P: NlpParameters
    stats: object


@dataclass(frozen=True)
class _Point:
    """An accepted orbit: its parameter `value`, verified `mode`, the `report` there
    and its `tests` (`parameter_events.test_values`)."""

    value: float
    mode: Mode
    report: Report
    tests: np.ndarray


@dataclass(frozen=True)
class _Refusal:
    """A parameter value where the model is refused (`analyze`'s ModelError)."""

    message: str


def _secant(problem, before: _Point, last: _Point):
    """(w of `last`, the length of the secant from `before`, the secant) over (w, p)
    on `problem`'s mesh."""
    w_last = unknowns_on(problem, last.report, last.mode)
    w_before = unknowns_on(problem, before.report, before.mode)
    secant = np.r_[w_last - w_before, last.value - before.value]
    return w_last, float(np.linalg.norm(secant)), secant


def _tangent(parameter_problem, problem, point: _Point, w, along) -> np.ndarray:
    """The unit tangent over (w, p) at the orbit `point` (unknowns `w` of `problem`),
    oriented along `along`."""
    P = parameter_problem.nlp_params(point.mode.system, point.report)
    jacobian = problem.linearized(w, P)
    near = point.report.equilibrium
    response = parameter_response(parameter_problem, problem, jacobian, w, point.value, near)
    return unit_tangent(response, along)


def _folded_back(first: float, value: float, target: float, entry) -> ParameterStop | None:
    """FOLDED_BACK where the branch went back past the start value `first` (to `value`,
    away from `target`), else None."""
    if (value - first) * (target - first) >= 0:
        return None
    return ParameterStop(
        ParameterStopKind.FOLDED_BACK,
        f"the branch folded back past the start {entry.label} = {first:g} (at {value:.6g})",
        value,
    )


def _fold(parameter_problem, problem, a: _Point, b: _Point, slopes, tol, index) -> ParameterPoint:
    """The FOLD between the orbits `a` and `b` (unknowns of `problem`), where dp/ds has
    `slopes` of opposite signs: located along the chord (`fold_between`) to `tol` in p.
    data["branch_point_in_step"]: the brake determinant has one sign at a and b, so that
    besides the fold it vanishes in the step again (not located)."""
    ends = [np.r_[unknowns_on(problem, p.report, p.mode), p.value] for p in (a, b)]
    near = a.report.equilibrium
    data = fold_between(parameter_problem, problem, ends, slopes, near, tol)
    value = data.pop("value")
    data.update(found_by="dp/ds", interval=index, between=[float(a.value), float(b.value)])
    data["branch_point_in_step"] = bool(np.sign(a.tests[3]) == np.sign(b.tests[3]))
    return ParameterPoint(PointKind.FOLD, value, index, data)


def trace_from_mode(
    problem: ParameterProblem,
    start: Mode,
    stop: float,
    max_step: float,
    locate_tol: float = 1e-6,
    progress=True,
    checkpoint=None,
    saved: ParameterFamily | None = None,
) -> ParameterFamily:
    """Follow `start` (a verified Mode of `problem.system` at `problem.energy`) in the
    parameter from its value in the system to `stop`, steps at most `max_step`, special
    points located to `locate_tol` (both in the parameter's units). SIGINT or SIGTERM
    ends it after the current step (stop kind INTERRUPTED), the modes kept. With a
    `checkpoint` path the family is rewritten there (atomically) after every orbit and
    at the end (the caller checks and locks the path). With `saved`, a family of this
    continuation that has not ended and holds its state (the caller checks that it is
    the same request), it goes on from there instead of `start`: the modes and special
    points are those of the uninterrupted run."""
    points, state = (
        _started(problem, start, max_step) if saved is None else _resumed(problem, saved)
    )
    timings = None if saved is None else saved.timings
    meter = Meter(progress is True)
    trace = ParameterTrace(problem, points, state, stop, max_step, locate_tol, meter, timings)
    family = trace.run(checkpoint)
    if checkpoint is not None:
        family.save(checkpoint, overwrite=True)
    return family


def _started(problem: ParameterProblem, start: Mode, max_step: float):
    """([the `_Point` of `start`], the `ParameterState` of a continuation from it: the
    step `max_step`, the test values scaled by its brake determinant)."""
    report = analyze(problem.system)
    value = problem.entry.value_in(problem.system)
    path = {"method": "parameter", "parameter": problem.entry.label, "from": "start"}
    P = problem.nlp_params(problem.system, report)
    brake = mode_problem(problem.system, start.mesh, start.kind)
    scale = brake.jacobian_sign(start.unknowns, P)[1]  # log |det| at the start
    point = problem.point(value, replace(start, path=path), report, scale)
    return [point], ParameterState(step=max_step, scale=scale)


def _resumed(problem: ParameterProblem, saved: ParameterFamily):
    """(the `_Point`s of `saved`'s modes, its `ParameterState`): each orbit's analysis
    with the equilibrium sought from the one before, as the continuation found it, its
    multipliers and test values recomputed (the same as the saved ones)."""
    points = []
    for value, mode in zip(saved.values, saved.modes, strict=True):
        near = points[-1].report.equilibrium if points else None
        system, report = problem.at(value, near)
        points.append(problem.point(value, replace(mode, system=system), report, saved.state.scale))
    return points, saved.state


def _keep_jacobian_at(parameter_problem: ParameterProblem, problem, point: _Point) -> None:
    """Keep `problem`'s Jacobian at the orbit `point` for the first chord steps of the
    next corrector (`ModeProblem.newton(reuse=True)`), whatever was solved since (the
    special points' location, a refused step): each step then depends on the orbits
    and the state only, and a resumed continuation steps as the uninterrupted one."""
    P = parameter_problem.nlp_params(point.mode.system, point.report)
    problem.tangent(unknowns_on(problem, point.report, point.mode), P)


def _too_small(problem: ParameterProblem, refusal, failure, arclength: bool, last: float):
    """The Stop after the steps fell below their smallest at `last` (the `failure` last,
    natural steps or, with `arclength`, both kinds): MODEL_REFUSED where the model was
    refused at a value tried since the last orbit (`refusal`: (value, _Refusal); the
    nearer ones failing, if they did, next to the boundary), else STEP_TOO_SMALL."""
    label = problem.entry.label
    if refusal is not None:
        value, refused = refusal
        return refused_stop(label, (value, refused.message), last, "orbit")
    how = "natural and pseudo-arclength steps" if arclength else "the step"
    return ParameterStop(
        ParameterStopKind.STEP_TOO_SMALL,
        f"{how} in {label} fell below {problem.options.min_step_ratio:g} of their "
        f"largest at {label} = {last:.6g} "
        f"({failure})",
        last,
    )


class ParameterTrace:
    """One continuation in a parameter: its accepted `points`, special `events`, the
    `step` it goes on with (and the arclength steps `ds`, `ds_min`, `ds_max` once
    natural steps failed), a refusal since the last orbit and the last failure; `run`
    steps until a stop. `state()` is what a resume needs besides the points."""

    def __init__(self, problem, points, state, stop, max_step, locate_tol, meter, timings=None):
        """`points`: the `_Point`s so far (the start first), `state` a `ParameterState`;
        `stop`, `max_step`, `locate_tol` in the parameter's units; `timings` (s) spent
        before (a resume's)."""
        self.problem, self.points, self.meter = problem, list(points), meter
        self.target, self.max_step, self.locate_tol = float(stop), max_step, locate_tol
        self.min_step = problem.options.min_step_ratio * self.max_step
        self.step, self.scale, self.events = state.step, state.scale, list(state.events)
        self.ds, self.ds_min, self.ds_max = state.ds, state.ds_min, state.ds_max
        refusal = state.refusal  # (value, _Refusal) of a refusal since the last orbit
        self.refusal = None if refusal is None else (refusal[0], _Refusal(refusal[1]))
        self.failure = None
        self.timings = {"solve": 0.0, "verify": 0.0, "locate": 0.0, **(timings or {})}

    def state(self) -> ParameterState:
        """The continuation's state now (`ParameterState`)."""
        refusal = None if self.refusal is None else (self.refusal[0], self.refusal[1].message)
        steps = {"ds": self.ds, "ds_min": self.ds_min, "ds_max": self.ds_max}
        return ParameterState(
            self.step, self.scale, **steps, refusal=refusal, events=tuple(self.events)
        )

    def run(self, checkpoint=None) -> ParameterFamily:
        """Step until `stop` is reached, the step is too small, or an interrupt; the
        family so far rewritten to `checkpoint` (if given) after every orbit."""
        started, shown = time.perf_counter(), (0, True)
        before, stop = self.timings.get("total", 0.0), None  # seconds of the runs before
        while stop is None:
            count = len(self.points)
            stop = self._interrupted() or self._reached() or self.advance()
            self.timings["total"] = before + time.perf_counter() - started
            if len(self.points) > count and checkpoint is not None:
                running = ParameterStop(message="running (the continuation had not ended)")
                self._family(running).save(checkpoint, overwrite=True)
            if len(self.points) > count or (stop is not None and not shown[1]):
                shown = self._report(shown[0], stop is not None)
        self.meter.close()
        return self._family(stop)

    def _report(self, tenths: int, final: bool) -> tuple[int, bool]:
        """The progress line after an accepted orbit: rewritten on a terminal, else
        written every tenth of the way and at the end; (the tenths reached, whether
        this line was written)."""
        first, last = self.points[0].value, self.points[-1].value
        reached = int(10 * abs(last - first) / abs(self.target - first))
        label = self.problem.entry.label
        text = f"{label} = {last:.6g} ({first:g} .. {self.target:g}), {len(self.points)} modes"
        due = final or reached > tenths or last == self.target
        self.meter.running(f"{text}, step {self.step:.3g}", due=due)
        return max(reached, tenths), due

    def _reached(self) -> ParameterStop | None:
        return reached_stop(self.problem.entry.label, self.points[-1].value, self.target)

    def _interrupted(self) -> ParameterStop | None:
        if not interrupts.requested():
            return None
        label, value = self.problem.entry.label, self.points[-1].value
        return interrupted_stop(label, value, "the modes are kept (resume it)")

    def advance(self) -> ParameterStop | None:
        """One step towards the target: accepted (the step doubles after a correction of
        at most 5 chord steps and shrinks after 10 or more, as in energy; the special
        points since the last orbit located), or halved; where it falls below the
        smallest step, pseudo-arclength from then on (a fold), or the Stop."""
        if self.ds is not None:
            return self.arclength_advance()
        last = self.points[-1].value
        remaining = self.target - last
        size = min(self.step, abs(remaining))
        if abs(remaining) - size < 0.05 * size:
            size = abs(remaining)  # land on the target rather than just short of it
        value = self.target if size == abs(remaining) else last + np.sign(remaining) * size
        outcome = self.attempt(value)
        if not isinstance(outcome, _Point):
            self.failure, self.step = outcome, 0.5 * size
            if isinstance(outcome, _Refusal):
                self.refusal = (value, outcome)
            if self.step >= self.min_step:
                return None
            if self.refusal is None and len(self.points) >= 2:
                mode = self.points[-1].mode  # maybe a fold: arclength, steps of the secant
                brake = mode_problem(self.problem.system, mode.mesh, mode.kind)
                self.ds = _secant(brake, *self.points[-2:])[1]
                first = _secant(brake, *self.points[:2])  # the (w, p) length of max_step
                self.ds_max = first[1] * self.max_step / abs(first[2][-1])
                self.ds_min = self.problem.options.min_step_ratio * self.ds
                return None
            return _too_small(self.problem, self.refusal, self.failure, False, last)
        self.points.append(outcome)
        self.refusal = None
        iterations = outcome.mode.solver.iterations
        grown = 2 * size if iterations <= 5 else 0.7 * size if iterations >= 10 else size
        self.step = min(grown, self.max_step)
        self._locate(*self.points[-2:])
        return None

    def attempt(self, value: float) -> _Point | StepFailure | _Refusal:
        """The verified orbit at parameter `value`, or why there is none."""
        last = self.points[-1]
        started = time.perf_counter()
        problem = mode_problem(self.problem.system, last.mode.mesh, last.mode.kind)
        _keep_jacobian_at(self.problem, problem, last)
        predicted = self.predict(problem, value, unknowns_on(problem, last.report, last.mode))
        solved = self.problem.solve(value, last, problem, predicted)
        self.timings["solve"] += time.perf_counter() - started
        if not isinstance(solved, _Solved):
            return solved
        started = time.perf_counter()
        point = self.problem.accepted(solved, self.scale)
        self.timings["verify"] += time.perf_counter() - started
        return point

    def predict(self, problem, value: float, w_last) -> np.ndarray:
        """The predicted unknowns at `value`: the secant through the last two orbits
        (on `problem`'s mesh), or from the first orbit one Newton step at `value` (its
        tangent dw/dp times the step, to first order; the start's equilibrium)."""
        if len(self.points) >= 2:
            before, last = self.points[-2], self.points[-1]
            w_before = unknowns_on(problem, before.report, before.mode)
            fraction = (value - last.value) / (last.value - before.value)
            return w_last + fraction * (w_last - w_before)
        try:
            system, report = self.problem.at(value, self.points[0].report.equilibrium)
        except ModelError:
            return w_last  # refused there: the corrector says so
        P = self.problem.nlp_params(system, report)
        _, step = problem.newton_step(problem.linearized(w_last, P), w_last, P)
        return w_last if step is None else w_last + step

    def arclength_advance(self) -> ParameterStop | None:
        """One pseudo-arclength step of length ds in (w, p) along the tangent at the last
        orbit: accepted (a FOLD recorded where dp/ds changes sign over it, else its
        special points located; the target landed on by a natural step where the step
        passes it), ds doubled after at most 3 Newton steps; or ds halved, the Stop
        where it falls below 1e-6 of its first value, or where p goes back past the
        start (FOLDED_BACK)."""
        before, last = self.points[-2:]
        problem = mode_problem(self.problem.system, last.mode.mesh, last.mode.kind)
        _keep_jacobian_at(self.problem, problem, last)
        w_last, _, secant = _secant(problem, before, last)
        try:
            tangent = _tangent(self.problem, problem, last, w_last, secant)
            anchor = np.r_[w_last, last.value] + self.ds * tangent
            near = last.report.equilibrium
            w, value, stats = arclength_solve(self.problem, problem, anchor, tangent, near)
        except ModelError as error:
            return self._arclength_failed(_Refusal(str(error)), last.value, anchor[-1])
        if w is None:
            failure = StepFailure(FailureReason.CORRECTOR, str(stats.status))
            return self._arclength_failed(failure, last.value, anchor[-1])
        point = self._arclength_point(problem, last, w_last, anchor[:-1], w, value, stats)
        if not isinstance(point, _Point):
            return self._arclength_failed(point, last.value, value)
        self.points.append(point)
        self.refusal = None
        growth = 2.0 if stats.iterations <= 3 else 0.7 if stats.iterations >= 6 else 1.0
        self.ds = min(self.ds * growth, self.ds_max)
        w_new = unknowns_on(problem, point.report, point.mode)
        step = np.r_[w_new - w_last, point.value - last.value]
        slopes = (tangent[-1], _tangent(self.problem, problem, point, w_new, step)[-1])
        if slopes[0] * slopes[1] < 0:  # p turns: a fold (the determinant changes sign too)
            index, tol = len(self.points) - 1, self.locate_tol
            self.events.append(_fold(self.problem, problem, last, point, slopes, tol, index))
        else:
            self._locate(last, point)
        return _folded_back(self.points[0].value, point.value, self.target, self.problem.entry)

    def _arclength_point(self, problem, last, w_last, predicted, w, value, stats):
        """The accepted orbit of an arclength solution (w, value), through the branch
        guard; where the step passed the target, the orbit at the target instead (a
        natural step from the chord). A _Point, StepFailure or _Refusal."""
        if (value - self.target) * (last.value - self.target) <= 0:
            fraction = (self.target - last.value) / (value - last.value)
            chord = w_last + fraction * (w - w_last)
            solved = self.problem.solve(self.target, last, problem, chord)
        else:
            try:
                system, report = self.problem.at(value, last.report.equilibrium)
            except ModelError as error:
                return _Refusal(str(error))
            P = self.problem.nlp_params(system, report)
            failure = branch_guard(self.problem.options, report, problem, w, predicted, w_last)
            solved = failure or _Solved(value, system, report, problem, w, P, stats)
        return self.problem.accepted(solved, self.scale) if isinstance(solved, _Solved) else solved

    def _arclength_failed(self, failure, last: float, value: float) -> ParameterStop | None:
        """A failed arclength step (tried towards parameter `value`): ds halved, the
        Stop where it falls below ds_min."""
        self.failure, self.ds = failure, 0.5 * self.ds
        if isinstance(failure, _Refusal):
            self.refusal = (float(value), failure)
        if self.ds >= self.ds_min:
            return None
        return _too_small(self.problem, self.refusal, failure, True, last)

    def _locate(self, a: _Point, b: _Point) -> None:
        """The special points between the last two orbits into `events`."""
        started = time.perf_counter()
        found = locate_events(
            (a.value, b.value),
            (a.tests, b.tests),
            lambda value: self.problem.tests_at(value, a, b, self.scale),
            len(self.points) - 1,
            self.locate_tol,
            self.problem.entry.label,
            event_checks(self.problem, a, b, self.scale),
        )
        self.events += found
        self.timings["locate"] += time.perf_counter() - started

    def _family(self, stop: ParameterStop) -> ParameterFamily:
        """The result: every accepted point, the special points, the stop."""
        problem = self.problem
        return ParameterFamily(
            system=problem.system,
            system_info=problem.system.describe(),
            entry=problem.entry,
            mode=problem.mode,
            energy=problem.energy,
            start_value=self.points[0].value,
            stop_value=self.target,
            max_step=self.max_step,
            locate_tol=self.locate_tol,
            options=problem.options,
            modes=[point.mode for point in self.points],
            values=[point.value for point in self.points],
            special_points=merged(self.events),
            stop=stop,
            timings=dict(self.timings),
            state=self.state(),
        )
