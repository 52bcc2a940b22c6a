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

import time
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ModelError
from ..orbit.direct import modal_coordinates
from ..orbit.mode import Mode
from ..orbit.refine import MAX_INTERVALS, build_mode, refine_mesh
from ..orbit.verify import CLOSURE_TOL
from .events import duration_box
from .family import Stop, StopKind, unknowns_on
from .stops import reference_period, separatrix

if TYPE_CHECKING:
    from .trace import Trace

__all__ = ["Stepper"]

PERIOD_TOL = 0.05  # branch guard: |T/2 / predicted - 1|
SIMILARITY_TOL = 0.99  # branch guard: modal-content cosine with the predictor
CONFIRM_TOL = 1e-7  # branch guard: the step walked in pieces reaches the same unknowns
WALK_PIECES = 8  # branch guard: pieces of a step whose determinant changes sign
WALK_DEPTH = 2  # branch guard: levels of pieces of pieces (the finest: a step / 512)
TANGENT_TOL = 0.5  # branch guard: cosine of the secant with the tangents at both ends
INDEX_PIECES = 64  # branch guard: an index change is bisected to this fraction of its step
INDEX_GAP = 4.0  # branch guard: largest jump |dz| / |d anchor| across an index change


class Stepper:
    """The predictor-corrector of one trace. `tangents` holds dw/dE of accepted modes
    (natural steps) by index, `signs` their fixed-energy determinant signs on the
    continuation's mesh; `unrefined` the last candidate as solved on that mesh,
    ((E, w), determinant sign), before any refinement."""

    def __init__(self, trace: Trace):
        self.trace = trace
        self.tangents = {}
        self.signs = {}
        self.unrefined = None

    def next_mode(self) -> Mode | Stop:
        """A corrected, verified candidate for the next mode, or the Stop of the trace
        where none can be found (step halved to the smallest, arclength tried)."""
        trace = self.trace
        family, state = trace.family, trace.family.state
        last = family.modes[-1]
        halvings = 0
        while True:
            result = self.attempt(state["step"])
            if isinstance(result, Mode):
                return result
            state["step"] *= 0.5
            halvings += 1
            if halvings >= 8 and last.period > 3 * reference_period(family):
                return separatrix(trace, last)
            if state["step"] < trace.min_step:
                if not state["arclength"] and len(family.modes) >= 2:
                    state["arclength"] = True  # maybe a fold: try pseudo-arclength
                    state["step"] = trace.max_step * 0.1
                    continue
                if last.period > 2 * reference_period(family):
                    return separatrix(trace, last)
                return trace.stopped(
                    StopKind.SOLVER_FAILURE,
                    f"repeated solver failure near E = {last.energy:.6g} J ({result})",
                )

    def attempt(self, step: float) -> Mode | str:
        """Predict, correct and check one step of size `step` (J, or arclength); a Mode
        or a failure text. Under pseudo-arclength the step goes along the secant of the
        last step, and where that fails along the branch's tangent at the last mode
        (`arclength_tangent`); a step that would rise past energy_max is first tried as a
        natural step to it (pendulum-5 family 1 at max_step 0.5 overshot to 100.455 J,
        where 256 intervals no longer verify)."""
        trace = self.trace
        family, state = trace.family, trace.family.state
        problem = trace.problem()
        last = family.modes[-1]
        w_last = unknowns_on(problem, trace.report, last)
        if len(family.modes) >= 2:
            previous = family.modes[-2]
            w_prev = unknowns_on(problem, trace.report, previous)
            secant_w, secant_E = w_last - w_prev, last.energy - previous.energy
        else:
            secant_w, secant_E = _scaling_secant(problem, trace.report, w_last, last.energy)
        if not state["arclength"] or (secant_E > 0 and last.energy + step >= family.energy_max):
            # under arclength too the last step lands on energy_max, where E rises
            result = self.natural_step(problem, step, w_last, secant_w, secant_E)
            if not state["arclength"] or isinstance(result, Mode):
                return result
        secant = np.r_[secant_w, secant_E]
        result = self.arclength_step(problem, step, w_last, secant, secant / np.linalg.norm(secant))
        if isinstance(result, Mode):
            return result
        tangent = self.arclength_tangent(problem, w_last, last.energy, secant)
        return self.arclength_step(problem, step, w_last, secant, tangent)

    def natural_step(self, problem, step, w_last, secant_w, secant_E) -> Mode | str:
        """The step to E + `step` (J) from the last mode, predicted by `extrapolate`, with
        every branch guard; a Mode or a failure text."""
        trace = self.trace
        family = trace.family
        started = time.perf_counter()
        energy = min(family.modes[-1].energy + step, family.energy_max)
        if family.energy_max - energy < 0.05 * step:
            energy = family.energy_max
        predicted_w = self.extrapolate(problem, energy, w_last, secant_w, secant_E)
        box = duration_box(problem, predicted_w)
        # Newton only: a failed step is halved (IPOPT, slow to build on fine meshes, was
        # tried here and cost a minute on the 5-link pendulum before a fold it can't pass)
        solved = problem.newton(predicted_w, trace.nlp_params(problem, energy), box, reuse=True)
        w, stats = solved.unknowns, solved.stats
        trace.timings["solve"] += time.perf_counter() - started
        if not stats.feasible:
            return f"corrector: {stats.status}"
        failure = (
            self.branch_guard(problem, w, predicted_w, w_last)
            or self.tangent_guard(problem, w, energy, w_last)
            or self.sign_guard(problem, w, energy, stats, w_last)
        )
        if failure:
            return failure
        self.unrefined = (energy, w), stats.jacobian_sign
        return self.verified_candidate(problem, w, energy, stats)

    def arclength_step(self, problem, step, w_last, secant, direction) -> Mode | str:
        """The pseudo-arclength step along the unit `direction` (over (w, E)) from the
        last mode, on the hyperplane normal to it; its length is the last step's
        `secant` length scaled so that E would move by about `step` J along the secant
        (at most 10 times the last step). A Mode or a failure text."""
        trace = self.trace
        last = trace.family.modes[-1]
        started = time.perf_counter()
        scale = step / max(abs(secant[-1]), 1e-3 * step) if secant[-1] else 1.0
        start = np.r_[w_last, last.energy]
        anchor = start + min(scale, 10.0) * np.linalg.norm(secant) * direction
        predicted_w = anchor[:-1]
        P = trace.nlp_params(problem, float(anchor[-1]))
        box = duration_box(problem, predicted_w)
        solved = problem.newton(predicted_w, P, box, arclength=(direction, anchor))
        w, energy, stats = solved.unknowns, solved.energy, solved.stats
        trace.timings["solve"] += time.perf_counter() - started
        if not stats.feasible:
            return f"corrector: {stats.status}"
        failure = self.branch_guard(problem, w, predicted_w, w_last) or self.index_guard(
            problem, start, np.r_[w, energy], direction
        )
        if failure:
            return failure
        self.unrefined = (energy, w), stats.jacobian_sign
        return self.verified_candidate(problem, w, energy, stats)

    def verified_candidate(self, problem, w, energy, stats) -> Mode | str:
        """The Mode of a corrected solution, verified (the mesh refined where the closure
        asks), or a failure text where M is singular on the orbit. Where the trace
        verifies in chunks (`trace.chunked`), the Mode is provisional: not verified yet
        (`verify.unverified()`), on the continuation's mesh."""
        trace = self.trace
        started = time.perf_counter()
        P = trace.nlp_params(problem, energy)
        try:
            candidate = build_mode(
                trace.system,
                trace.report,
                problem,
                trace.family.mode,
                w,
                P,
                stats,
                verify=not trace.chunked,
            )
        except ModelError as error:  # M singular on the orbit: a smaller step may stay clear
            return str(error)
        trace.timings["verify"] += time.perf_counter() - started
        return candidate if trace.chunked else self.refined(candidate)

    def refined(self, candidate: Mode) -> Mode:
        """A verified `candidate` through the refinement ladder (`refine.refine_mesh`:
        finer meshes, tighter integrators, the segment test, polish) where its closure
        exceeds CLOSURE_TOL; else `candidate` itself."""
        trace = self.trace
        if not candidate.verification.closure_error > CLOSURE_TOL:  # NaN: not refined
            return candidate
        started = time.perf_counter()
        finest = MAX_INTERVALS if trace.adaptive else candidate.mesh.intervals
        candidate = refine_mesh(trace.system, trace.report, candidate, max_intervals=finest)
        trace.timings["verify"] += time.perf_counter() - started
        return candidate

    def extrapolate(self, problem, energy, w_last, secant_w, secant_E) -> np.ndarray:
        """Predicted unknowns at `energy`: the cubic through the last two modes and their
        tangents dw/dE when both are known on this mesh; else the parabola through the
        last three modes when they share the mesh and lie on one side of E; else the
        secant. (The cubic leaves a residual about 100x below the parabola's.)"""
        modes = self.trace.family.modes
        last, count = modes[-1], len(modes)
        if count >= 2 and all(
            self.tangent_on(problem, i) is not None for i in (count - 2, count - 1)
        ):
            before = modes[-2]
            span = last.energy - before.energy
            s = (energy - before.energy) / span
            weights = (
                2 * s**3 - 3 * s**2 + 1,
                s**3 - 2 * s**2 + s,
                3 * s**2 - 2 * s**3,
                s**3 - s**2,
            )
            return (
                weights[0] * before.unknowns
                + weights[1] * span * self.tangents[count - 2]
                + weights[2] * last.unknowns
                + weights[3] * span * self.tangents[count - 1]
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

    def branch_guard(self, problem, w, predicted, w_last) -> str | None:
        """A failure text if the corrected step jumped off the branch, else None."""
        report = self.trace.report
        span = problem.duration_index()
        ratio = w[span][0] / predicted[span][0]
        if abs(ratio - 1) > PERIOD_TOL:
            return f"branch guard: T/2 moved {100 * (ratio - 1):+.1f}% from the prediction"
        q0, expected_q0, last_q0 = (_brake_point(problem, v) for v in (w, predicted, w_last))
        found, expected = modal_coordinates(report, q0), modal_coordinates(report, expected_q0)
        cosine = found @ expected / (np.linalg.norm(found) * np.linalg.norm(expected))
        if cosine < SIMILARITY_TOL:
            return f"branch guard: modal content cosine {cosine:.4f} with the prediction"
        correction = np.linalg.norm(q0 - expected_q0)
        stride = np.linalg.norm(expected_q0 - last_q0)
        if correction > max(stride, 1e-9):
            return "branch guard: the correction exceeded the step"
        return None

    def tangent_guard(self, problem, w, energy, w_last) -> str | None:
        """A failure text if the step's secant is not along the branch's tangents dw/dE
        at both ends (cosine below TANGENT_TOL): a step that lands on a neighbouring branch
        of almost the same period (pendulum-5 family 2 near 2.6 J: 6e-7 apart in period,
        0.06 rad in the brake point) goes across the tangents, not along them."""
        family = self.trace.family
        before = self.tangent_on(problem, len(family.modes) - 1)
        if before is None:
            return None
        after = problem.tangent(w, self.trace.nlp_params(problem, energy))
        cosines = _crossing(w - w_last, before, after)
        if cosines:
            return f"branch guard: the step crosses the tangents (cosines {cosines})"
        return None

    def sign_guard(self, problem, w, energy, stats, w_last) -> str | None:
        """A failure text if the fixed-energy determinant changed sign over the step and
        the step, walked again in WALK_PIECES pieces (each predicted along its tangent,
        corrected and checked like a step), does not end at the same unknowns `w`: a
        step over a branch point stays on its branch, one that lands on a neighbouring
        branch (whose sign differs) does not, however close the two are in period and
        modal content (pendulum-5 family 2 near 2.51 J). The step then shrinks towards
        the sign change instead of jumping."""
        family = self.trace.family
        last_sign = self.signs.get(len(family.modes) - 1)
        if last_sign is None or stats.jacobian_sign in (None, last_sign):
            return None
        tangent = self.tangent_on(problem, len(family.modes) - 1)
        walked = self.walk(problem, w_last, family.modes[-1].energy, energy, last_sign, tangent)
        if walked is not None and _same(walked, w):
            return None
        return "branch guard: the determinant changed sign and the step walked in pieces ends apart"

    def index_guard(self, problem, start, end, normal) -> str | None:
        """Under pseudo-arclength, a failure text if the branch index
        (`ModeProblem.branch_index`: sign det J times the direction of E along the
        branch) differs at the step's ends `start` and `end` (each (w, E)) and the change
        is not on one continuous branch. The index changes at a branch point, never at a
        fold; it also changes where a step leaves its branch for a neighbouring one of
        the other index (pendulum-5 family 1 near 29 J: the return branch turns at a
        sharp fold 0.06 rad from family 1 itself, and a step of 1 J cut the turn onto
        family 1). The change is bisected over the hyperplanes between the step's ends
        (normal to `normal`) down to 1 / INDEX_PIECES of the step; on one branch the last
        bracket's solutions lie as close as its hyperplanes (at most INDEX_GAP times
        further)."""
        direction = end - start

        def index(z):
            P = self.trace.nlp_params(problem, z[-1])
            return problem.branch_index(z[:-1], P, direction)

        first = index(start)
        if first == index(end):
            return None
        (low, z_low), (high, z_high) = (0.0, start), (1.0, end)
        while high - low > 1.0 / INDEX_PIECES:
            middle = 0.5 * (low + high)
            seed = z_low + (middle - low) * direction
            z = self.on_plane(problem, seed, normal, start + middle * direction)
            if z is None:
                return "branch guard: the branch index changed and the step cannot be bisected"
            if index(z) == first:
                low, z_low = middle, z
            else:
                high, z_high = middle, z
        gap = np.linalg.norm(z_high - z_low) / np.linalg.norm((high - low) * direction)
        if gap > INDEX_GAP:
            return f"branch guard: the branch index changed across a jump ({gap:.1f}x the step)"
        return None

    def on_plane(self, problem, seed, normal, anchor) -> np.ndarray | None:
        """The solution (w, E) on the hyperplane through `anchor` normal to `normal`,
        Newton from `seed` (both (w, E)), or None where Newton fails."""
        P = self.trace.nlp_params(problem, anchor[-1])
        solved = problem.newton(
            seed[:-1], P, duration_box(problem, seed[:-1]), arclength=(normal, anchor)
        )
        return np.r_[solved.unknowns, solved.energy] if solved.stats.feasible else None

    def arclength_tangent(self, problem, w, energy, secant) -> np.ndarray:
        """The unit tangent (dw/dE, 1) / norm of the branch at the solution (w, E), the
        null vector of [J, dg/dE], oriented along the `secant` of the last step. Past a
        sharp turn the secant points off the branch to first order (pendulum-5 family 1
        at its fold at 30.923 J: every step along it, however short, corrected 0.5-0.7
        of its length away from its predictor). Next to a branch point, where the null
        space is two-dimensional, it is ill-conditioned and the secant is the better
        guess (pendulum-5-paper family 1 at 36.04 J turned back along itself on it)."""
        response = problem.tangent(w, self.trace.nlp_params(problem, energy))
        tangent = np.r_[response, 1.0]
        tangent /= np.linalg.norm(tangent)
        return tangent if tangent @ secant >= 0 else -tangent

    def walk(self, problem, w, start, end, sign, tangent=None, depth: int = WALK_DEPTH):
        """The unknowns at `end` (J) reached from `w` (determinant sign `sign`) at `start`
        in WALK_PIECES tangent steps, or None where Newton fails or a piece's secant
        crosses the tangents. A piece across which the sign changes is walked again in
        pieces (`depth` levels) and must end at the same unknowns: on the branch the
        change stays, in every piece down to the finest; a jump to another branch does
        not, at some level. `tangent`: dw/dE at the start, if known."""
        nlp_params = self.trace.nlp_params
        if tangent is None:
            tangent = problem.tangent(w, nlp_params(problem, start))
        for energy in np.linspace(start, end, WALK_PIECES + 1)[1:]:
            predicted = w + tangent * (energy - start)
            P = nlp_params(problem, energy)
            solved = problem.newton(predicted, P, duration_box(problem, predicted))
            corrected, stats = solved.unknowns, solved.stats
            if not stats.feasible or self.branch_guard(problem, corrected, predicted, w):
                return None
            if depth and stats.jacobian_sign not in (None, sign):
                again = self.walk(problem, w, start, energy, sign, tangent, depth - 1)
                if again is None or not _same(again, corrected):
                    return None
            following = problem.tangent(corrected, P)
            if _crossing(corrected - w, tangent, following):
                return None
            w, tangent, start, sign = corrected, following, energy, stats.jacobian_sign
        return w

    def adapt(self, candidate: Mode) -> None:
        """Step control from the Newton steps the candidate took to converge: full steps
        under arclength, chord steps (contracting about 50x each on a good step) else."""
        trace, state = self.trace, self.trace.family.state
        fast, slow = (3, 6) if state["arclength"] else (5, 10)
        iterations = candidate.solver.iterations
        if iterations <= fast:
            state["step"] = min(2 * state["step"], trace.max_step)
        elif iterations >= slow:
            state["step"] *= 0.7

    def tangent_on(self, problem, index: int) -> np.ndarray | None:
        """dw/dE of accepted mode `index` if it was kept on `problem`'s mesh, else None."""
        if self.trace.family.modes[index].mesh != problem.mesh:
            return None
        return self.tangents.get(index)

    def keep_tangent(self, index: int, problem) -> None:
        """Store dw/dE of accepted mode `index` for the predictor (natural steps only)."""
        trace = self.trace
        mode = trace.family.modes[index]
        natural = not trace.family.state["arclength"]
        if natural and mode.mesh == problem.mesh and mode.kind == problem.kind:
            self.tangents[index] = problem.tangent(
                mode.unknowns, trace.nlp_params(problem, mode.energy)
            )


def _same(a, b) -> bool:
    """Two unknown vectors equal to CONFIRM_TOL relative to their scale."""
    return float(np.max(np.abs(a - b))) <= CONFIRM_TOL * max(1.0, float(np.max(np.abs(b))))


def _crossing(secant, *tangents) -> str:
    """The cosines of `secant` with `tangents` as text if one is below TANGENT_TOL (the
    step goes across the branch's direction, not along it), else ""."""
    cosines = [secant @ t / (np.linalg.norm(secant) * np.linalg.norm(t)) for t in tangents]
    return ", ".join(f"{c:.3f}" for c in cosines) if min(cosines) < TANGENT_TOL else ""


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
