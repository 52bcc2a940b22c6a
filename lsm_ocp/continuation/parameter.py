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
Steps double after easy corrections, halve on failure, and the continuation stops where
they fall below the smallest step (a fold in p, which natural steps cannot pass) or
where the model is refused at the parameter value (M not positive definite, the
equilibrium lost).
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
from ..orbit.mode import Mode
from ..orbit.problem import NlpParameters, duration_box, mode_problem
from ..orbit.refine import MAX_INTERVALS, build_mode, multipliers_of, refine_mesh
from ..progress import Meter
from .family import unknowns_on
from .options import ContinuationOptions
from .parameter_family import ParameterFamily, ParameterStop, ParameterStopKind
from .stepping import FailureReason, StepFailure, branch_guard

__all__ = ["ParameterProblem", "ParameterTrace", "trace_from_mode"]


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


@dataclass(frozen=True)
class _Point:
    """An accepted orbit: its parameter `value`, verified `mode` and the `report` there."""

    value: float
    mode: Mode
    report: Report


@dataclass(frozen=True)
class _Refusal:
    """A parameter value where the model is refused (`analyze`'s ModelError)."""

    message: str


def trace_from_mode(
    problem: ParameterProblem, start: Mode, stop: float, max_step: float, progress=True
) -> ParameterFamily:
    """Follow `start` (a verified Mode of `problem.system` at `problem.energy`) in the
    parameter from its value in the system to `stop`, steps at most `max_step` (the
    parameter's units). SIGINT or SIGTERM ends it after the current step (stop kind
    INTERRUPTED), the modes kept."""
    return ParameterTrace(problem, start, stop, max_step, Meter(progress is True)).run()


class ParameterTrace:
    """One continuation in a parameter: its accepted `points`, the `step` it goes on
    with and the last failure; `run` steps until a stop."""

    def __init__(self, problem: ParameterProblem, start: Mode, stop, max_step, meter: Meter):
        self.problem, self.target, self.max_step, self.meter = problem, float(stop), max_step, meter
        self.min_step = problem.options.min_step_ratio * max_step
        report = analyze(problem.system)
        multipliers = multipliers_of(problem.system, report, start)
        path = {"method": "parameter", "parameter": problem.entry.label, "from": "start"}
        value = problem.entry.value_in(problem.system)
        self.points = [_Point(value, replace(start, multipliers=multipliers, path=path), report)]
        self.step, self.failure = max_step, None
        self.timings = {"solve": 0.0, "verify": 0.0}

    def run(self) -> ParameterFamily:
        """Step until `stop` is reached, the step is too small, or an interrupt."""
        started = time.perf_counter()
        stop = None
        while stop is None:
            stop = self._interrupted() or self._reached() or self.advance()
            self.meter.running(
                f"{self.problem.entry.label} = {self.points[-1].value:.6g}, "
                f"{len(self.points)} modes"
            )
        self.meter.close()
        self.timings["total"] = time.perf_counter() - started
        return self._family(stop)

    def _reached(self) -> ParameterStop | None:
        last = self.points[-1].value
        if last != self.target:
            return None
        label = self.problem.entry.label
        return ParameterStop(ParameterStopKind.REACHED, f"reached {label} = {last:.6g}", last)

    def _interrupted(self) -> ParameterStop | None:
        if not interrupts.requested():
            return None
        value = self.points[-1].value
        message = f"interrupted at {self.problem.entry.label} = {value:.6g}; the modes are kept"
        return ParameterStop(ParameterStopKind.INTERRUPTED, message, value)

    def advance(self) -> ParameterStop | None:
        """One step towards the target: accepted (the step doubles after a correction of
        at most 5 chord steps and shrinks after 10 or more, as in energy), or halved; the
        Stop where it falls below the smallest step."""
        last = self.points[-1].value
        remaining = self.target - last
        size = min(self.step, abs(remaining))
        if abs(remaining) - size < 0.05 * size:
            size = abs(remaining)  # land on the target rather than just short of it
        value = self.target if size == abs(remaining) else last + np.sign(remaining) * size
        outcome = self.attempt(value)
        if isinstance(outcome, _Point):
            self.points.append(outcome)
            iterations = outcome.mode.solver.iterations
            grown = 2 * size if iterations <= 5 else 0.7 * size if iterations >= 10 else size
            self.step = min(grown, self.max_step)
            return None
        self.failure, self.step = outcome, 0.5 * size
        return self._too_small(last) if self.step < self.min_step else None

    def _too_small(self, last: float) -> ParameterStop:
        """The Stop after the step fell below the smallest step at `last`."""
        label, failure = self.problem.entry.label, self.failure
        if isinstance(failure, _Refusal):
            return ParameterStop(
                ParameterStopKind.MODEL_REFUSED,
                f"the model is refused just past {label} = {last:.6g}: {failure.message}",
                last,
            )
        return ParameterStop(
            ParameterStopKind.STEP_TOO_SMALL,
            f"the step in {label} fell below {self.min_step:.3g} at {label} = {last:.6g} "
            f"({failure}); natural steps cannot pass a fold in {label}",
            last,
        )

    def attempt(self, value: float) -> _Point | StepFailure | _Refusal:
        """The verified orbit at parameter `value`, or why there is none."""
        last = self.points[-1]
        try:
            system, report = self.problem.at(value, last.report.equilibrium)
        except ModelError as error:
            return _Refusal(str(error))
        started = time.perf_counter()
        problem = mode_problem(self.problem.system, last.mode.mesh, last.mode.kind)
        P = self.problem.nlp_params(system, report)
        w_last = unknowns_on(problem, last.report, last.mode)
        predicted = self.predict(problem, value, w_last, P)
        solved = problem.newton(predicted, P, duration_box(problem, predicted), reuse=True)
        self.timings["solve"] += time.perf_counter() - started
        if not solved.stats.feasible:
            return StepFailure(FailureReason.CORRECTOR, str(solved.stats.status))
        w = solved.unknowns
        failure = branch_guard(self.problem.options, report, problem, w, predicted, w_last)
        return failure or self.verified(value, system, report, problem, w, P, solved.stats)

    def predict(self, problem, value: float, w_last, P) -> np.ndarray:
        """The predicted unknowns at `value`: the secant through the last two orbits
        (on `problem`'s mesh), or from the first orbit one Newton step at `value` (its
        tangent dw/dp times the step, to first order)."""
        if len(self.points) >= 2:
            before, last = self.points[-2], self.points[-1]
            w_before = unknowns_on(problem, before.report, before.mode)
            fraction = (value - last.value) / (last.value - before.value)
            return w_last + fraction * (w_last - w_before)
        _, step = problem.newton_step(problem.linearized(w_last, P), w_last, P)
        return w_last if step is None else w_last + step

    def verified(self, value, system, report, problem, w, P, stats) -> _Point | StepFailure:
        """The accepted point of a corrected solution `w`: verified independently (the
        mesh refined where the closure asks), with its multipliers."""
        started = time.perf_counter()
        checks = self.problem.options.verify
        try:
            mode = build_mode(system, report, problem, self.problem.mode, w, P, stats, True, checks)
        except ModelError as error:  # M singular on the orbit
            return StepFailure(FailureReason.SINGULAR_INERTIA, str(error))
        if mode.verification.closure_error > checks.closure_tol:
            mode = refine_mesh(system, report, mode, None, MAX_INTERVALS, checks)
        self.timings["verify"] += time.perf_counter() - started
        if not mode.verified:
            closure = mode.verification.closure_error
            return StepFailure(FailureReason.VERIFICATION, f"not verified (closure {closure:.1e})")
        multipliers = multipliers_of(system, report, mode)
        path = {"method": "parameter", "parameter": self.problem.entry.label}
        return _Point(value, replace(mode, multipliers=multipliers, path=path), report)

    def _family(self, stop: ParameterStop) -> ParameterFamily:
        """The result: every accepted point, the stop."""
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
            options=problem.options,
            modes=[point.mode for point in self.points],
            values=[point.value for point in self.points],
            stop=stop,
            timings=dict(self.timings),
        )
