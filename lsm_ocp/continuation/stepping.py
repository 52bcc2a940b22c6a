"""One step along a family: predictor, corrector, branch guard and step control.

Each step predicts the next solution (a cubic through the last two modes and their
tangents dw/dE, else a parabola or a secant), corrects it with Newton on the square
collocation system (chord steps on the Jacobian kept from the last mode), checks that
the step stayed on the branch, and verifies the mode independently (refining the mesh
where the closure asks), or, where the trace verifies in chunks, hands it on
provisionally (the trace verifies it with its chunk and refines it then). Steps grow
on easy corrections and halve on failure; where they fall below the smallest step the
trace switches to pseudo-arclength (a fold).
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from ..orbit.direct import modal_coordinates
from ..orbit.mode import Mode
from ..orbit.problem import duration_box
from ..orbit.refine import MAX_INTERVALS, build_mode, refine_mesh
from .family import Stop, StopKind, unknowns_on
from .stops import separatrix
from .view import TraceView

__all__ = ["FailureReason", "StepFailure", "StepResult", "Stepper", "StepperMemory"]


class FailureReason(enum.Enum):
    """Why a step was refused."""

    CORRECTOR = "corrector"  # Newton did not converge
    BRANCH_GUARD = "branch guard"  # the corrected step left the branch
    SINGULAR_INERTIA = "singular inertia"  # M singular on the orbit
    VERIFICATION = "verification"  # the orbit did not verify, the mesh refined
    CONDITION = "condition"  # a special point's defining condition was not bracketed


@dataclass(frozen=True)
class StepFailure:
    """A refused step: its `reason` and a sentence saying what happened."""

    reason: FailureReason
    detail: str

    def __str__(self) -> str:
        if self.reason is FailureReason.SINGULAR_INERTIA:
            return self.detail
        return f"{self.reason.value}: {self.detail}"


def _guard(detail: str) -> StepFailure:
    return StepFailure(FailureReason.BRANCH_GUARD, detail)


@dataclass(frozen=True)
class StepResult:
    """What `Stepper.next_mode` returns: a candidate or the trace's Stop, and the step
    (J, or arclength) and arclength mode the continuation goes on with."""

    outcome: Mode | Stop
    step: float
    arclength: bool


@dataclass(frozen=True)
class StepperMemory:
    """The stepper's own memory (a copy, for a rewind): tangents dw/dE and determinant
    signs of accepted modes by index, and the last unrefined candidate."""

    tangents: dict
    signs: dict
    unrefined: tuple | None


class Stepper:
    """The predictor-corrector of one trace, reading the trace through `view_of()` (a
    `TraceView`). `tangents` holds dw/dE of accepted modes (natural steps) by index,
    `signs` their fixed-energy determinant signs on the continuation's mesh;
    `unrefined` the last candidate as solved on that mesh, ((E, w), determinant sign),
    before any refinement."""

    def __init__(self, view_of: Callable[[], TraceView]):
        self.view_of = view_of
        self.tangents = {}
        self.signs = {}
        self.unrefined = None

    def memory(self) -> StepperMemory:
        return StepperMemory(dict(self.tangents), dict(self.signs), self.unrefined)

    def restore(self, memory: StepperMemory) -> None:
        """Back to a `memory()` taken earlier."""
        self.tangents, self.signs = dict(memory.tangents), dict(memory.signs)
        self.unrefined = memory.unrefined

    def next_mode(self) -> StepResult:
        """A corrected, verified candidate for the next mode, or the Stop of the trace
        where none can be found (step halved to the smallest, arclength tried)."""
        view = self.view_of()
        options, last = view.options, view.modes[-1]
        step, arclength, halvings = view.state.step, view.state.arclength, 0
        while True:
            result = self.attempt(step, arclength)
            if isinstance(result, Mode):
                return StepResult(result, step, arclength)
            step *= 0.5
            halvings += 1
            if halvings >= 8 and last.period > 3 * view.reference_period:
                return StepResult(separatrix(view, last), step, arclength)
            if step < options.smallest_step:
                if not arclength and len(view.modes) >= 2:
                    arclength, step = True, options.max_step * 0.1  # maybe a fold
                    continue
                if last.period > 2 * view.reference_period:
                    return StepResult(separatrix(view, last), step, arclength)
                stop = view.stopped(
                    StopKind.SOLVER_FAILURE,
                    f"repeated solver failure near E = {last.energy:.6g} J ({result})",
                )
                return StepResult(stop, step, arclength)

    def attempt(self, step: float, arclength: bool) -> Mode | StepFailure:
        """Predict, correct and check one step of size `step` (J, or arclength); a Mode
        or a StepFailure. Under pseudo-arclength the step goes along the secant of the
        last step, and where that fails along the branch's tangent at the last mode
        (`arclength_tangent`); a step that would rise past energy_max is first tried as a
        natural step to it, so that a trace that reaches energy_max ends on it exactly
        (not past it, where the orbit may no longer verify on the finest mesh)."""
        view = self.view_of()
        problem = view.problem()
        last = view.modes[-1]
        w_last = unknowns_on(problem, view.report, last)
        if len(view.modes) >= 2:
            previous = view.modes[-2]
            w_prev = unknowns_on(problem, view.report, previous)
            secant_w, secant_E = w_last - w_prev, last.energy - previous.energy
        else:
            secant_w, secant_E = _scaling_secant(problem, view.report, w_last, last.energy)
        if not arclength or (secant_E > 0 and last.energy + step >= view.energy_max):
            # under arclength too the last step lands on energy_max, where E rises
            result = self.natural_step(problem, step, w_last, secant_w, secant_E)
            if not arclength or isinstance(result, Mode):
                return result
        secant = np.r_[secant_w, secant_E]
        result = self.arclength_step(problem, step, w_last, secant, secant / np.linalg.norm(secant))
        if isinstance(result, Mode):
            return result
        tangent = arclength_tangent(view, problem, w_last, last.energy, secant)
        return self.arclength_step(problem, step, w_last, secant, tangent)

    def natural_step(self, problem, step, w_last, secant_w, secant_E) -> Mode | StepFailure:
        """The step to E + `step` (J) from the last mode, predicted by `extrapolate`, with
        every branch guard; a Mode or a StepFailure."""
        view = self.view_of()
        started = time.perf_counter()
        energy = min(view.modes[-1].energy + step, view.energy_max)
        if view.energy_max - energy < 0.05 * step:
            energy = view.energy_max
        tangents = [self.tangent_on(problem, i) for i in (len(view.modes) - 2, len(view.modes) - 1)]
        predicted_w = extrapolate(view.modes, tangents, problem, energy, w_last, secant_w, secant_E)
        box = duration_box(problem, predicted_w)
        # Newton only: a failed step is halved (IPOPT is slow to build on fine meshes and
        # cannot pass a fold either: the step control and arclength do)
        solved = problem.newton(predicted_w, view.nlp_params(problem, energy), box, reuse=True)
        w, stats = solved.unknowns, solved.stats
        view.bill("solve", time.perf_counter() - started)
        if not stats.feasible:
            return StepFailure(FailureReason.CORRECTOR, str(stats.status))
        failure = (
            branch_guard(view.options, view.report, problem, w, predicted_w, w_last)
            or tangent_guard(
                view, problem, self.tangent_on(problem, len(view.modes) - 1), w, energy, w_last
            )
            or self.sign_guard(problem, w, energy, stats, w_last)
        )
        if failure:
            return failure
        self.unrefined = (energy, w), stats.jacobian_sign
        return self.verified_candidate(problem, w, energy, stats)

    def arclength_step(self, problem, step, w_last, secant, direction) -> Mode | StepFailure:
        """The pseudo-arclength step along the unit `direction` (over (w, E)) from the
        last mode, on the hyperplane normal to it; its length is the last step's
        `secant` length scaled so that E would move by about `step` J along the secant
        (at most 10 times the last step). A Mode or a StepFailure."""
        view = self.view_of()
        last = view.modes[-1]
        started = time.perf_counter()
        scale = step / max(abs(secant[-1]), 1e-3 * step) if secant[-1] else 1.0
        start = np.r_[w_last, last.energy]
        anchor = start + min(scale, 10.0) * np.linalg.norm(secant) * direction
        predicted_w = anchor[:-1]
        P = view.nlp_params(problem, float(anchor[-1]))
        box = duration_box(problem, predicted_w)
        solved = problem.newton(predicted_w, P, box, arclength=(direction, anchor))
        w, energy, stats = solved.unknowns, solved.energy, solved.stats
        view.bill("solve", time.perf_counter() - started)
        if not stats.feasible:
            return StepFailure(FailureReason.CORRECTOR, str(stats.status))
        failure = branch_guard(
            view.options, view.report, problem, w, predicted_w, w_last
        ) or self.index_guard(problem, start, np.r_[w, energy], direction)
        if failure:
            return failure
        self.unrefined = (energy, w), stats.jacobian_sign
        return self.verified_candidate(problem, w, energy, stats)

    def verified_candidate(self, problem, w, energy, stats) -> Mode | StepFailure:
        """The Mode of a corrected solution, verified (the mesh refined where the closure
        asks), or a StepFailure where M is singular on the orbit. Where the trace
        verifies in chunks (`options.chunked`), the Mode is provisional: not verified yet
        (`verify.unverified()`), on the continuation's mesh."""
        view = self.view_of()
        chunked, checks = view.options.chunked, view.options.verify
        started = time.perf_counter()
        P = view.nlp_params(problem, energy)
        try:
            candidate = build_mode(
                view.system, view.report, problem, view.mode, w, P, stats, not chunked, checks
            )
        except ModelError as error:  # M singular on the orbit: a smaller step may stay clear
            return StepFailure(FailureReason.SINGULAR_INERTIA, str(error))
        view.bill("verify", time.perf_counter() - started)
        return candidate if chunked else self.refined(candidate)

    def refined(self, candidate: Mode) -> Mode:
        """A verified `candidate` through the refinement ladder (`refine.refine_mesh`:
        finer meshes, tighter integrators, the segment test, polish) where its closure
        exceeds the closure tolerance; else `candidate` itself."""
        view = self.view_of()
        if not candidate.verification.closure_error > view.options.verify.closure_tol:
            return candidate  # NaN: not refined
        started, checks = time.perf_counter(), view.options.verify
        finest = MAX_INTERVALS if view.adaptive else candidate.mesh.intervals
        candidate = refine_mesh(view.system, view.report, candidate, None, finest, checks)
        view.bill("verify", time.perf_counter() - started)
        return candidate

    def sign_guard(self, problem, w, energy, stats, w_last) -> StepFailure | None:
        """A failure if the fixed-energy determinant changed sign over the step and the
        step, walked again in walk_pieces pieces (each predicted along its tangent,
        corrected and checked like a step), does not end at the same unknowns `w`: a
        step over a branch point stays on its branch, one that lands on a neighbouring
        branch (whose sign differs) does not, however close the two are in period and
        modal content. The step then shrinks towards the sign change instead of
        jumping, so that large and small steps follow the same branch."""
        view = self.view_of()
        last = len(view.modes) - 1
        last_sign = self.signs.get(last)
        if last_sign is None or stats.jacobian_sign in (None, last_sign):
            return None
        tangent = self.tangent_on(problem, last)
        start = view.modes[-1].energy
        walked = walk(view, problem, w_last, start, energy, last_sign, tangent)
        if walked is not None and _same(walked, w, view.options.confirm_tol):
            return None
        return _guard("the determinant changed sign and the step walked in pieces ends apart")

    def index_guard(self, problem, start, end, normal) -> StepFailure | None:
        """Under pseudo-arclength, a failure if the branch index
        (`ModeProblem.branch_index`: sign det J times the direction of E along the
        branch) differs at the step's ends `start` and `end` (each (w, E)) and the change
        is not on one continuous branch. The index changes at a branch point, never at a
        fold; it also changes where a step leaves its branch for a neighbouring one of
        the other index (a step that cuts a sharp fold close to another branch lands on
        that one). The change is bisected over the hyperplanes between the step's ends
        (normal to `normal`) down to 1 / index_pieces of the step; on one branch the last
        bracket's solutions lie as close as its hyperplanes (at most index_gap times
        further)."""
        view = self.view_of()
        direction = end - start

        def index(z):
            return problem.branch_index(z[:-1], view.nlp_params(problem, z[-1]), direction)

        first = index(start)
        if first == index(end):
            return None
        (low, z_low), (high, z_high) = (0.0, start), (1.0, end)
        while high - low > 1.0 / view.options.index_pieces:
            middle = 0.5 * (low + high)
            seed = z_low + (middle - low) * direction
            z = on_plane(view, problem, seed, normal, start + middle * direction)
            if z is None:
                return _guard("the branch index changed and the step cannot be bisected")
            if index(z) == first:
                low, z_low = middle, z
            else:
                high, z_high = middle, z
        gap = np.linalg.norm(z_high - z_low) / np.linalg.norm((high - low) * direction)
        if gap > view.options.index_gap:
            return _guard(f"the branch index changed across a jump ({gap:.1f}x the step)")
        return None

    def adapt(self, candidate: Mode) -> float:
        """The next step, from the Newton steps the candidate took to converge: full
        steps under arclength, chord steps (contracting about 50x each on a good step)
        else."""
        view = self.view_of()
        step = view.state.step
        fast, slow = (3, 6) if view.state.arclength else (5, 10)
        iterations = candidate.solver.iterations
        if iterations <= fast:
            return min(2 * step, view.options.max_step)
        return step * 0.7 if iterations >= slow else step

    def tangent_on(self, problem, index: int) -> np.ndarray | None:
        """dw/dE of accepted mode `index` if it was kept on `problem`'s mesh, else None."""
        modes = self.view_of().modes
        if not 0 <= index < len(modes) or modes[index].mesh != problem.mesh:
            return None
        return self.tangents.get(index)

    def keep_tangent(self, index: int, problem) -> None:
        """Store dw/dE of accepted mode `index` for the predictor (natural steps only)."""
        view = self.view_of()
        mode = view.modes[index]
        natural = not view.state.arclength
        if natural and mode.mesh == problem.mesh and mode.kind == problem.kind:
            self.tangents[index] = problem.tangent(
                mode.unknowns, view.nlp_params(problem, mode.energy)
            )


def extrapolate(modes, tangents, problem, energy, w_last, secant_w, secant_E) -> np.ndarray:
    """Predicted unknowns at `energy`: the cubic through the last two `modes` and their
    `tangents` dw/dE (both known on this mesh); else the parabola through the last three
    modes when they share the mesh and lie on one side of E; else the secant. (The cubic
    leaves a residual about 100x below the parabola's.)"""
    last, count = modes[-1], len(modes)
    if count >= 2 and all(t is not None for t in tangents):
        before = modes[-2]
        span = last.energy - before.energy
        s = (energy - before.energy) / span
        weights = (2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, 3 * s**2 - 2 * s**3, s**3 - s**2)
        return (
            weights[0] * before.unknowns
            + weights[1] * span * tangents[0]
            + weights[2] * last.unknowns
            + weights[3] * span * tangents[1]
        )
    if count >= 3 and all(m.mesh == problem.mesh for m in modes[-3:]):
        energies = np.array([m.energy for m in modes[-3:]])
        if np.all(np.diff(energies) > 0):
            weights = [
                np.prod(
                    [
                        (energy - energies[j]) / (energies[i] - energies[j])
                        for j in range(3)
                        if j != i
                    ]
                )
                for i in range(3)
            ]
            return sum(c * m.unknowns for c, m in zip(weights, modes[-3:], strict=True))
    return w_last + secant_w * ((energy - last.energy) / secant_E)


def branch_guard(options, report, problem, w, predicted, w_last) -> StepFailure | None:
    """A failure if the corrected step jumped off the branch (its period, its modal
    content in `report`'s linear modes, or a correction larger than the step), else None;
    the tolerances are `options`' (`ContinuationOptions`)."""
    span = problem.duration_index()
    ratio = w[span][0] / predicted[span][0]
    if abs(ratio - 1) > options.period_tol:
        return _guard(f"T/2 moved {100 * (ratio - 1):+.1f}% from the prediction")
    q0, expected_q0, last_q0 = (_brake_point(problem, v) for v in (w, predicted, w_last))
    found = modal_coordinates(report, q0)
    expected = modal_coordinates(report, expected_q0)
    cosine = found @ expected / (np.linalg.norm(found) * np.linalg.norm(expected))
    if cosine < options.similarity_tol:
        return _guard(f"modal content cosine {cosine:.4f} with the prediction")
    correction = np.linalg.norm(q0 - expected_q0)
    stride = np.linalg.norm(expected_q0 - last_q0)
    if correction > max(stride, 1e-9):
        return _guard("the correction exceeded the step")
    return None


def tangent_guard(view: TraceView, problem, before, w, energy, w_last) -> StepFailure | None:
    """A failure if the step's secant is not along the branch's tangents dw/dE at both
    ends (`before` at the last mode, None if unknown; cosine below tangent_tol): a step
    that lands on a neighbouring branch, however close the two are in period, goes
    across the tangents, not along them."""
    if before is None:
        return None
    after = problem.tangent(w, view.nlp_params(problem, energy))
    cosines = _crossing(w - w_last, view.options.tangent_tol, before, after)
    if cosines:
        return _guard(f"the step crosses the tangents (cosines {cosines})")
    return None


def on_plane(view: TraceView, problem, seed, normal, anchor) -> np.ndarray | None:
    """The solution (w, E) on the hyperplane through `anchor` normal to `normal`,
    Newton from `seed` (both (w, E)) on a Jacobian linearised there (the problem's kept
    one may be another mode's, far along the family, whose first steps can lead Newton
    astray next to a branch point), or None where Newton fails."""
    P = view.nlp_params(problem, anchor[-1])
    box = duration_box(problem, seed[:-1])
    solved = problem.newton(seed[:-1], P, box, arclength=(normal, anchor))
    return np.r_[solved.unknowns, solved.energy] if solved.stats.feasible else None


def arclength_tangent(view: TraceView, problem, w, energy, secant) -> np.ndarray:
    """The unit tangent (dw/dE, 1) / norm of the branch at the solution (w, E), the
    null vector of [J, dg/dE], oriented along the `secant` of the last step. Past a
    sharp turn the secant points off the branch to first order (every step along it,
    however short, corrects half its length or more away from its predictor):
    the tangent is the fallback there. Next to a branch point, where the null space is
    two-dimensional, the tangent is ill-conditioned (it may point back along the
    branch) and the secant is tried first."""
    response = problem.tangent(w, view.nlp_params(problem, energy))
    tangent = np.r_[response, 1.0]
    tangent /= np.linalg.norm(tangent)
    return tangent if tangent @ secant >= 0 else -tangent


def walk(view: TraceView, problem, w, start, end, sign, tangent=None, depth: int | None = None):
    """The unknowns at `end` (J) reached from `w` (determinant sign `sign`) at `start`
    in walk_pieces tangent steps, or None where Newton fails or a piece's secant
    crosses the tangents. A piece across which the sign changes is walked again in
    pieces (`depth` levels, default walk_depth) and must end at the same unknowns: on
    the branch the change stays, in every piece down to the finest; a jump to another
    branch does not, at some level. `tangent`: dw/dE at the start, if known."""
    options = view.options
    depth = options.walk_depth if depth is None else depth
    if tangent is None:
        tangent = problem.tangent(w, view.nlp_params(problem, start))
    for energy in np.linspace(start, end, options.walk_pieces + 1)[1:]:
        predicted = w + tangent * (energy - start)
        P = view.nlp_params(problem, energy)
        solved = problem.newton(predicted, P, duration_box(problem, predicted))
        corrected, stats = solved.unknowns, solved.stats
        if not stats.feasible or branch_guard(
            options, view.report, problem, corrected, predicted, w
        ):
            return None
        if depth and stats.jacobian_sign not in (None, sign):
            again = walk(view, problem, w, start, energy, sign, tangent, depth - 1)
            if again is None or not _same(again, corrected, options.confirm_tol):
                return None
        following = problem.tangent(corrected, P)
        if _crossing(corrected - w, options.tangent_tol, tangent, following):
            return None
        w, tangent, start, sign = corrected, following, energy, stats.jacobian_sign
    return w


def _same(a, b, tol: float) -> bool:
    """Two unknown vectors equal to `tol` relative to their scale."""
    return float(np.max(np.abs(a - b))) <= tol * max(1.0, float(np.max(np.abs(b))))


def _crossing(secant, tol: float, *tangents) -> str:
    """The cosines of `secant` with `tangents` as text if one is below `tol` (the step
    goes across the branch's direction, not along it), else ""."""
    cosines = [secant @ t / (np.linalg.norm(secant) * np.linalg.norm(t)) for t in tangents]
    return ", ".join(f"{c:.3f}" for c in cosines) if min(cosines) < tol else ""


def _brake_point(problem, w) -> np.ndarray:
    """q0 (n,) of the unknowns `w`."""
    grids, _, _ = problem.unpack(w)
    return grids[0][: problem.n, 0]


def _scaling_secant(problem, report, w, energy):
    """d(unknowns)/dE near the linear limit: amplitudes scale as sqrt(E), T/2 stays."""
    (X,), _durations, _ = problem.unpack(w)
    n = report.n
    offset = np.r_[report.equilibrium, np.zeros(n)][:, None]
    derivative = (X - offset) / (2 * energy)
    return problem.pack([derivative], [0.0]), 1.0
