"""Continuation of a special point of an energy family in a system parameter.

At each parameter value p the point is the solution (w, E) of the augmented system

    F(w; E, p) = 0   the fixed-energy brake equations (the energy trace's corrector)
    g(w; E, p) = 0   the point's defining condition, a test function of the orbit:

BRANCH_POINT: the fixed-energy brake determinant (its sign times |det| scaled by the
start's); STABILITY_CHANGE: the signed distance of the lambdas (mu + 1/mu) from 2, a
multiplier pair at +1; PERIOD_DOUBLING: from -2, a pair at -1; KREIN_COLLISION: the
signed smallest squared distance of two lambdas (`stability.event_functions`).

The system is solved with w eliminated on planes normal to a chord in (w, E) along the
family (the bordered corrector, from the nearest solution found at that p, through the
branch guard; next to a branch point the fixed-energy Newton does not converge, the
bordered one does): each plane's solution gives (w, E) and g; g is bracketed by a
secant search from the solutions -+ `half` J about the predicted energy (steps 1.5
times the secant's, so that it overshoots the zero) and the bracket is closed by
regula falsi (Illinois) until it is at most `energy_tol` J wide in energy. The orbit at
the located energy is verified by an independent integration
(`ParameterProblem.accepted`). Two checks follow, recorded with the point:
the sign change is found again within +-`stability_locate_tol` J on the mesh of twice
the intervals ("settled"; where it is not, it is located again on that mesh, and so on
up to locate_max_intervals: the point is the finest location, while the next point is
sought on the mesh of the first, where the plane solves converge best), and an
integration independent of the collocation (the shooting determinant for a branch
point, the CVODES monodromy otherwise) changes sign between the orbits `CHECK` J either
side ("confirmed"); a point that is not confirmed is not accepted. The orbits either
side are solved on chords re-aimed along their own secant until their energies are
where they were asked; a secant that turns the chord by more than acos(PAIR_COSINE)
joins two branches, and the point is not accepted either.

Steps in p are natural: the predictor is the secant through the last two points in
(w, E) (the first step starts from the first point); a step doubles after a location
of at most EASY solves and halves on failure. The curve stops where the step falls below
`min_step_ratio` of the largest (a turn of the curve in p, or two points meeting), where
the model is refused, at the target, or on an interrupt.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from .. import interrupts
from ..errors import ModelError
from ..model.analysis import analyze
from ..numerics.shooting import brake_jacobian_determinant
from ..orbit.brake import BrakeKind
from ..orbit.problem import duration_box, mode_problem
from ..orbit.stability import event_functions, multipliers_of_transfer
from ..orbit.verify import floquet_multipliers
from .family import PointKind, unknowns_on
from .parameter import ParameterProblem, _Point, _Refusal, _Solved, resampled
from .parameter_events import regula_falsi
from .parameter_family import (
    ParameterStop,
    ParameterStopKind,
    interrupted_stop,
    reached_stop,
    refused_stop,
)
from .special_curve import SpecialCurve
from .stepping import FailureReason, StepFailure, branch_guard

__all__ = ["CONDITION_SLOTS", "CurveProblem", "CurveTrace"]

# the test function of each kind: its slot in `event_functions`, or DETERMINANT
DETERMINANT = -1
CONDITION_SLOTS = {
    PointKind.BRANCH_POINT: DETERMINANT,
    PointKind.STABILITY_CHANGE: 0,
    PointKind.PERIOD_DOUBLING: 1,
    PointKind.KREIN_COLLISION: 2,
}
SEARCH_WIDTH = 1e-4  # J either side of a predicted point where the search starts, at least
CHECK = 1e-5  # J either side of a located point where the independent integration reads g
OVERSHOOT = 1.5  # the bracket search's steps, in secant steps
MAX_SEARCH = 12  # solves of the bracket search at one parameter value
FIRST_STEP = 0.02  # of max_step: the first step, from a zero-order prediction
LINEAR_LIMIT = 1e-3  # of the first point's energy: below it the point is at E -> 0
PAIR_TRIES = 4  # chords tried for a pair of solutions either side of a point
PAIR_TOL = 0.25  # of the width asked: how far a pair's energies may be from it
PAIR_COSINE = 0.9  # a pair's secant against the chord's direction: below, another branch
EASY = 10  # solves of a location after which the step in p may double


@dataclass(frozen=True)
class _Trial:
    """A solution on a chord: its `sigma` along the chord, `energy` (J), the `solved`
    solution and the condition's value `g` there."""

    sigma: float
    energy: float
    solved: _Solved
    g: float

    @property
    def z(self) -> np.ndarray:
        """(w, E) of the solution."""
        return np.r_[self.solved.w, self.energy]


@dataclass(frozen=True)
class CurveProblem:
    """The defining condition of a point of `kind` of mode `base.mode`'s family, at any
    energy and value of the parameter `base.entry` (`base.energy` unused);
    `energy_tol`: J, the width of each point's final bracket."""

    base: ParameterProblem
    kind: PointKind
    energy_tol: float

    def condition(self, solved: _Solved, scale: float) -> float:
        """g of a `solved` orbit (the determinant scaled by exp(-`scale`))."""
        problem, w, P = solved.problem, solved.w, solved.P
        slot = CONDITION_SLOTS[self.kind]
        if slot == DETERMINANT:
            sign, log_determinant = problem.jacobian_sign(w, P)
            return float(sign * math.exp(log_determinant - scale))
        transfer = problem.half_period_transfer(w, P)
        return float(event_functions(multipliers_of_transfer(transfer))[slot])

    def independent(self, solved: _Solved) -> float:
        """g of a `solved` orbit from an integration independent of the collocation (the
        shooting determinant, or the CVODES monodromy's test function)."""
        layout, system = solved.problem.layout, solved.system
        q0, period = layout.q0(solved.w), layout.period(solved.w)
        params = system.param_vector()
        if CONDITION_SLOTS[self.kind] == DETERMINANT:
            quarter = solved.problem.kind is BrakeKind.QUARTER
            return brake_jacobian_determinant(system, q0, period / 2, params, quarter=quarter)
        multipliers = floquet_multipliers(system, q0, period, params)
        return float(event_functions(multipliers)[CONDITION_SLOTS[self.kind]])


class _Chord:
    """The solutions at one parameter value on the planes normal to a chord in (w, E)
    (the bordered corrector: well posed next to a branch point, where the fixed-energy
    one is not), each seeded from the nearest found so far; `failure` the last reason
    one was not found."""

    def __init__(self, curve: CurveProblem, at: tuple, problem, origin, direction, near, scale):
        """`at`: (value, system, report) of the parameter value; origin, direction: (w, E)
        of the chord's origin and its unit direction; near: the last accepted `_Point`."""
        self.curve, (self.value, self.system, self.report) = curve, at
        self.problem, self.origin, self.direction = problem, origin, direction
        self.w_near = unknowns_on(problem, near.report, near.mode)
        self.scale, self.trials, self.failure = scale, [], None

    def sigma_of(self, energy: float) -> float:
        """The chord coordinate at which the chord reaches `energy` (J)."""
        return (energy - self.origin[-1]) / self.direction[-1]

    def at(self, sigma: float) -> _Trial | None:
        """The solution on the plane at `sigma`, or None (the failure kept)."""
        anchor = self.origin + sigma * self.direction
        seed = anchor
        if self.trials:
            nearest = min(self.trials, key=lambda t: abs(t.sigma - sigma))
            seed = nearest.z + (sigma - nearest.sigma) * self.direction
        base, problem = self.curve.base, self.problem
        P = base.nlp_params(self.system, self.report).with_energy(float(seed[-1]))
        box = duration_box(problem, seed[:-1])
        solved = problem.newton(seed[:-1], P, box, arclength=(self.direction, anchor))
        if not solved.stats.feasible:
            self.failure = StepFailure(FailureReason.CORRECTOR, str(solved.stats.status))
            return None
        w, energy = solved.unknowns, solved.energy
        guard = branch_guard(base.options, self.report, problem, w, seed[:-1], self.w_near)
        if guard is not None:
            self.failure = guard
            return None
        at = _Solved(
            self.value, self.system, self.report, problem, w, P.with_energy(energy), solved.stats
        )
        trial = _Trial(float(sigma), float(energy), at, self.curve.condition(at, self.scale))
        self.trials.append(trial)
        return trial

    def bracket(self, energy: float, half: float) -> tuple[_Trial, _Trial] | None:
        """Two trials whose g differ in sign: at `energy` -+ `half` (J: solutions away
        from the point, where Newton converges from far), then by a secant search
        from the nearer; None where none is found."""
        previous, current = (self.at(self.sigma_of(energy + side * half)) for side in (-1, 1))
        if previous is not None and current is not None and abs(previous.g) < abs(current.g):
            previous, current = current, previous
        for _ in range(MAX_SEARCH):
            if previous is None or current is None:
                return None
            if current.g == 0 or np.sign(current.g) != np.sign(previous.g):
                return previous, current
            last = current.sigma - previous.sigma
            slope = (current.g - previous.g) / last
            secant = -OVERSHOOT * current.g / slope if slope != 0 else 2 * last
            limit = 8 * abs(last)
            previous, current = current, self.towards(current, np.clip(secant, -limit, limit))
        return None

    def towards(self, trial: _Trial, shift: float) -> _Trial | None:
        """The trial at `trial.sigma` + `shift`, else at half that shift, and a quarter
        (far from the solutions found, Newton may not converge); None if none is found."""
        for fraction in (1.0, 0.5, 0.25):
            found = self.at(trial.sigma + fraction * shift)
            if found is not None:
                return found
        return None

    def located(self, energy: float, half: float) -> tuple[_Trial, dict] | StepFailure:
        """(the trial at the zero of g, how it was located) near `energy` (J; first
        bracket `energy` -+ `half` J), or why not."""
        ends = self.bracket(energy, half)
        if ends is None:
            return self.failure or StepFailure(
                FailureReason.CONDITION,
                f"g keeps one sign over {len(self.trials)} solves near E = {energy:.8g} J",
            )
        low, high = ends

        def g(sigma):
            trial = self.at(sigma)
            return None if trial is None else trial.g

        tol, energy_tol = self.curve.energy_tol / abs(self.direction[-1]), self.curve.energy_tol
        for _ in range(4):  # closed in sigma; again, tighter, until it is closed in E too
            found = regula_falsi(g, low.sigma, high.sigma, low.g, high.g, tol)
            if found["method"] != "regula falsi":
                return self.failure or StepFailure(FailureReason.CORRECTOR, found["method"])
            low, high = (next(t for t in self.trials if t.sigma == s) for s in found["bracket"])
            width = abs(high.energy - low.energy)
            if width <= energy_tol:
                break
            tol *= 0.5 * energy_tol / width
        else:  # neighbouring planes' solutions apart in energy: two branches
            return StepFailure(
                FailureReason.CONDITION,
                f"the bracket stays {width:.1e} J wide in energy (its ends on two branches)",
            )
        trial = self.at(found["value"])
        ends = (low, high)
        inside = trial is not None and min(t.energy for t in ends) <= trial.energy <= max(
            t.energy for t in ends
        )
        if not inside:  # the chord's interpolation left the bracket: its better end
            trial = min(ends, key=lambda t: abs(t.g))
        data = {
            "bracket": sorted(t.energy for t in ends),
            "test": [t.g for t in sorted(ends, key=lambda t: t.energy)],
            "mesh": self.problem.mesh.intervals,
        }
        return trial, {**data, "solves": len(self.trials), "g": trial.g}

    def along(self, origin, direction) -> _Chord:
        """A chord at the same parameter value and mesh through `origin` along the unit
        `direction` ((w, E) both), with this one's trials as seeds (their sigma the
        projection of their (w, E) on it)."""
        chord = copy.copy(self)
        chord.origin, chord.direction, chord.failure = origin, direction, None
        chord.trials = [replace(t, sigma=float((t.z - origin) @ direction)) for t in self.trials]
        return chord

    def pair(self, centre, energy: float, width: float) -> tuple[_Trial, _Trial] | None:
        """The solutions `width` J below and above `energy` (J; `centre`: (w, E) there),
        on chords through `centre`: first this one's direction, then the secant of the
        last pair found (the solutions lie on the curve), until their energies are within
        PAIR_TOL of those asked (the chord's E component, from another parameter value
        or mesh, can be far off); None where a solve fails."""
        chord = self.along(centre, self.direction)
        for _ in range(PAIR_TRIES):
            ends = [chord.at(side * width / abs(chord.direction[-1])) for side in (-1, 1)]
            if None in ends:
                self.failure = chord.failure
                return None
            self.trials += [
                replace(t, sigma=float((t.z - self.origin) @ self.direction)) for t in ends
            ]
            low, high = sorted(ends, key=lambda t: t.energy)
            misses = (abs(low.energy - energy + width), abs(high.energy - energy - width))
            aim = _unit(high.z - low.z)
            if aim @ chord.direction < PAIR_COSINE:
                self.failure = StepFailure(
                    FailureReason.CONDITION,
                    f"the orbits {width:g} J either side of E = {energy:.9g} J turn the chord "
                    f"by {np.degrees(np.arccos(np.clip(aim @ chord.direction, -1, 1))):.0f} "
                    "degrees: one of them is on another branch",
                )
                return None
            if max(misses) <= PAIR_TOL * width:
                break
            chord = chord.along(centre, aim)
        return low, high


class CurveTrace:
    """One special point followed in the parameter: its accepted `points` (`_Point`s,
    each the verified orbit at the point), their `conditions`, the `step`, the mesh
    (`problem`) and chord `direction` ((w, E), unit) the next point is sought on; `run`
    steps until a stop."""

    def __init__(self, curve: CurveProblem, start: dict, stop: float, max_step: float, meter):
        """`start`: the family around its point: "mode" (the nearest verified member),
        "problem", "seed" (unknowns at the point's energy), "direction" (the unit chord
        in (w, E) between the members either side), "energy" (J), "point" (a dict)."""
        self.curve, self.target, self.max_step, self.meter = curve, float(stop), max_step, meter
        base = curve.base
        self.min_step = base.options.min_step_ratio * max_step
        self.first_value = base.entry.value_in(base.system)
        report = analyze(base.system)
        self.problem, self.direction = start["problem"], start["direction"]
        P = base.nlp_params(base.system, report)
        self.scale = self.problem.jacobian_sign(start["seed"], P)[1]
        self.start = start
        self.near = base.point(self.first_value, start["mode"], report, self.scale)
        self.points, self.conditions, self.failure = [], [], None
        self.step, self.refusal, self.shown = FIRST_STEP * max_step, None, -1
        self.timings = {"locate": 0.0, "verify": 0.0, "check": 0.0}

    def run(self, checkpoint=None) -> SpecialCurve:
        """Locate the point at the start value, then step until a stop; the curve so far
        rewritten to `checkpoint` (if given) after every point."""
        started = time.perf_counter()
        stop = self.first()
        while stop is None:
            count = len(self.points)
            stop = self._interrupted() or self._reached() or self.advance()
            if len(self.points) > count:
                self._show()
                if checkpoint is not None:
                    running = ParameterStop(message="running (the curve had not ended)")
                    self.result(running).save(checkpoint, overwrite=True)
        self.meter.close()
        self.timings["total"] = time.perf_counter() - started
        return self.result(stop)

    def first(self) -> ParameterStop | None:
        """The point at the start value (the family's, located again), or the Stop."""
        origin = np.r_[self.start["seed"], self.start["energy"]]
        outcome = self.locate(self.first_value, origin, SEARCH_WIDTH)
        if isinstance(outcome, _Point):
            self.points.append(outcome)
            self._show()
            return None
        return ParameterStop(
            ParameterStopKind.STEP_TOO_SMALL,
            f"the {self.curve.kind.value} is not found again at the start "
            f"{self.curve.base.entry.label} = {self.first_value:g}: {outcome}",
        )

    def _show(self) -> None:
        """The progress line: rewritten on a terminal, else written each tenth of the way."""
        last = self.points[-1]
        tenths = int(10 * abs(last.value - self.first_value) / abs(self.target - self.first_value))
        self.meter.running(
            f"{self.curve.base.entry.label} = {last.value:.6g} "
            f"({self.first_value:g} .. {self.target:g}), E = {last.mode.energy:.8g} J, "
            f"{len(self.points)} points, step {self.step:.3g}",
            due=tenths > self.shown or last.value == self.target,
        )
        self.shown = max(self.shown, tenths)

    def _reached(self) -> ParameterStop | None:
        return reached_stop(self.curve.base.entry.label, self.points[-1].value, self.target)

    def _interrupted(self) -> ParameterStop | None:
        if not interrupts.requested():
            return None
        label, value = self.curve.base.entry.label, self.points[-1].value
        return interrupted_stop(label, value, "the points are kept")

    def advance(self) -> ParameterStop | None:
        """One natural step towards the target: the point there accepted (the step
        doubled after an easy location), or the step halved; the Stop where it falls
        below the smallest."""
        last = self.points[-1]
        remaining = self.target - last.value
        size = min(self.step, abs(remaining))
        if abs(remaining) - size < 0.05 * size:
            size = abs(remaining)  # land on the target rather than just short of it
        value = self.target if size == abs(remaining) else last.value + np.sign(remaining) * size
        origin = self.predicted(value)
        half = max(SEARCH_WIDTH, 0.05 * abs(origin[-1] - last.mode.energy))
        outcome = self.locate(value, origin, half)
        if isinstance(outcome, _Point):
            self.points.append(outcome)
            self.refusal = None
            easy = self.conditions[-1]["solves"] <= EASY
            self.step = min(2 * size if easy else size, self.max_step)
            return None
        self.failure, self.step = outcome, 0.5 * size
        if isinstance(outcome, _Refusal):
            self.refusal = (value, outcome)
        return None if self.step >= self.min_step else self._too_small(last.value)

    def predicted(self, value: float) -> np.ndarray:
        """(w, E) predicted at `value` on the current mesh: the secant through the last
        two points, or the last point's (the first step is short: FIRST_STEP)."""
        last = self.points[-1]
        z_last = np.r_[unknowns_on(self.problem, last.report, last.mode), last.mode.energy]
        if len(self.points) < 2:
            return z_last
        before = self.points[-2]
        z_before = np.r_[unknowns_on(self.problem, before.report, before.mode), before.mode.energy]
        return z_last + (value - last.value) / (last.value - before.value) * (z_last - z_before)

    def _too_small(self, last: float) -> ParameterStop:
        label = self.curve.base.entry.label
        if self.refusal is not None:
            value, refused = self.refusal
            return refused_stop(label, (value, refused.message), last, "point")
        energy, first = self.points[-1].mode.energy, self.points[0].mode.energy
        why = (
            f"the point reaches the linear limit there (E = {energy:.3g} J): a resonance of "
            "the linear frequencies"
            if energy < LINEAR_LIMIT * first
            else f"the curve may turn in {label} there, or the point end"
        )
        return ParameterStop(
            ParameterStopKind.STEP_TOO_SMALL,
            f"the step in {label} fell below {self.curve.base.options.min_step_ratio:g} of "
            f"its largest at {label} = {last:.6g} ({why}): {self.failure}",
            last,
        )

    def locate(self, value, origin, half) -> _Point | StepFailure | _Refusal:
        """The verified orbit at the point at parameter `value`, located on the chord
        from `origin` ((w, E) predicted) along `direction` (the search from -+ `half`
        J), settled and confirmed (its record into `conditions`); or why not."""
        near = self.points[-1] if self.points else self.near
        started = time.perf_counter()
        try:
            system, report = self.curve.base.at(value, near.report.equilibrium)
        except ModelError as error:
            return _Refusal(str(error))
        at = (value, system, report)
        chord = _Chord(self.curve, at, self.problem, origin, self.direction, near, self.scale)
        found = chord.located(origin[-1], half)
        pair = (
            None
            if isinstance(found, StepFailure)
            else chord.pair(found[0].z, found[0].energy, CHECK)
        )
        if pair is None:
            return found if isinstance(found, StepFailure) else chord.failure
        coarse = (chord.problem, _unit(pair[1].z - pair[0].z))  # where the next is sought
        trial, data, pair = self._settled(at, near, found, pair)
        if "unchecked" in data:
            return StepFailure(
                FailureReason.CONDITION,
                f"the location is not checked on the finer mesh: {data['unchecked']}",
            )
        self.timings["locate"] += time.perf_counter() - started
        started = time.perf_counter()
        point = replace(self.curve.base, energy=trial.energy).accepted(trial.solved, self.scale)
        self.timings["verify"] += time.perf_counter() - started
        if not isinstance(point, _Point):
            return point
        started = time.perf_counter()
        independent = [self.curve.independent(t.solved) for t in pair]
        data["confirmed"] = bool(independent[0] * independent[1] < 0)
        data["independent"] = {"energies": [t.energy for t in pair], "test": independent}
        self.timings["check"] += time.perf_counter() - started
        if not data["confirmed"]:
            return StepFailure(
                FailureReason.CONDITION,
                "the independent integration sees no sign change between the orbits at "
                f"{pair[0].energy:.9g} and {pair[1].energy:.9g} J",
            )
        self.problem, self.direction = coarse
        self.conditions.append(data)
        path = {"method": "special curve", "parameter": self.curve.base.entry.label}
        return replace(point, mode=replace(point.mode, path={**path, "kind": self.curve.kind.name}))

    def _settled(self, at, near, found, pair):
        """(trial, data, pair) of the location `found` = (trial, data) checked on meshes
        of twice the intervals: settled where the sign change lies within
        +-stability_locate_tol J there, else located again on that mesh (up to
        locate_max_intervals); `pair`: the solutions CHECK J either side on the mesh of
        the final location."""
        options = self.curve.base.options
        width = options.stability_locate_tol
        trial, data = found
        data = {**data, "settled": False, "locations": [[data["mesh"], trial.energy]]}
        while 2 * trial.solved.problem.mesh.intervals <= options.locate_max_intervals:
            chord = _finer(self.curve, self.scale, at, near, trial, pair)
            outer = chord.pair(chord.origin, trial.energy, CHECK)  # seeds of the inner pair
            ends = None if outer is None else chord.pair(chord.origin, trial.energy, width)
            if ends is None:
                data["unchecked"] = str(chord.failure)
                break
            if np.sign(ends[0].g) != np.sign(ends[1].g):
                data.update(
                    settled=True, settled_within=width, settled_on=chord.problem.mesh.intervals
                )
                break
            again = chord.located(trial.energy, 2 * width)
            fine_pair = (
                None
                if isinstance(again, StepFailure)
                else chord.pair(again[0].z, again[0].energy, CHECK)
            )
            if fine_pair is None:
                break  # the coarser location stands, not settled
            (trial, more), pair = again, fine_pair
            data = {**data, **more, "solves": data["solves"] + more["solves"]}
            data["locations"].append([more["mesh"], trial.energy])
        return trial, data, pair

    def result(self, stop: ParameterStop) -> SpecialCurve:
        base = self.curve.base
        return SpecialCurve(
            system=base.system,
            system_info=base.system.describe(),
            entry=base.entry,
            kind=self.curve.kind,
            mode=base.mode,
            family_point=self.start["point"],
            start_value=self.first_value,
            stop_value=self.target,
            max_step=self.max_step,
            energy_tol=self.curve.energy_tol,
            options=base.options,
            modes=[p.mode for p in self.points],
            values=[p.value for p in self.points],
            conditions=list(self.conditions),
            stop=stop,
            timings=dict(self.timings),
        )


def _finer(curve: CurveProblem, scale, at, near, trial: _Trial, pair) -> _Chord:
    """The chord through `trial` along `pair` resampled on the mesh of twice the
    intervals (`scale`: the determinant's, `at`, `near`: as `_Chord`'s)."""
    coarse = trial.solved.problem
    fine = mode_problem(
        curve.base.system, coarse.mesh.with_intervals(2 * coarse.mesh.intervals), coarse.kind
    )
    z = [np.r_[resampled(t.solved, curve.base.mode, fine), t.energy] for t in (trial, *pair)]
    return _Chord(curve, at, fine, z[0], _unit(z[2] - z[1]), near, scale)


def _unit(vector) -> np.ndarray:
    return vector / np.linalg.norm(vector)
