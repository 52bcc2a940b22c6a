"""Special points of a family, found along the trace by event detectors.

Every detector has the same small interface (`Detector`): `before_accept(trace,
candidate)` sees a verified candidate before it joins the family, `accepted(trace,
mode, sign)` sees it after (with the sign of its fixed-energy Jacobian's determinant on
the continuation's mesh), and `finish(trace, stop)` decides what only the end of the
trace shows. A detector records a point with `trace.add_point`. Whatever a detector must
remember across a resume lives in `trace.family.state`. A new event is one new class
here, listed in `detectors`.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from .errors import SolveError
from .family import PointKind, Stop, StopKind, solution_between
from .mode import Mode
from .shooting import brake_jacobian_determinant
from .stability import multipliers_of_transfer, nontrivial
from .verify import floquet_multipliers

if TYPE_CHECKING:
    from .continuation import Trace

__all__ = [
    "BranchPoints",
    "Detector",
    "EquilibriumCrossings",
    "Folds",
    "StabilityEvents",
    "detectors",
]

LOCATE_TOL = 1e-7  # J, bracket width when locating branch points and crossings
LOCATE_MAX_INTERVALS = 80  # finest mesh a location is refined to (cost grows as N per solve)


class Detector:
    """The interface of an event detector (each hook does nothing by default)."""

    def before_accept(self, trace: Trace, candidate: Mode) -> None:
        """`candidate` is verified and will be accepted; `trace.family.modes[-1]` is the
        mode before it, `trace.mesh` still the continuation's mesh."""

    def accepted(self, trace: Trace, mode: Mode, sign: int) -> None:
        """`mode` (now `trace.family.modes[-1]`) was accepted; `sign` of its Jacobian."""

    def finish(self, trace: Trace, stop: Stop) -> None:
        """The trace ends with `stop`."""


def detectors(trace: Trace) -> tuple[Detector, ...]:
    """The detectors of a trace: branch points, folds and stability events always, modes
    through the equilibrium on 2-DoF systems without the Rosenberg symmetry (the branch
    points come first: a stability change is one without a branch point)."""
    found = [BranchPoints(), Folds(), StabilityEvents()]
    if not trace.report.rosenberg_predicted and trace.system.n == 2:
        found.append(EquilibriumCrossings())
    return tuple(found)


def duration_box(problem, w, low=0.8, high=1.25) -> tuple[float, float]:
    """Bounds (s) on the duration of the unknowns `w` for a Newton solve near them."""
    predicted = w[problem.duration_index()][0]
    return (low * predicted, high * predicted)


# -- branch points ------------------------------------------------------------------------


class BranchPoints(Detector):
    """Sign changes of the condensed fixed-energy Jacobian's determinant, confirmed by the
    shooting determinant (independent of the mesh), located in energy on meshes refined
    until the location settles. Signs compare on one mesh: across a refinement, on the
    coarser one (the candidate as first solved there). A coarse mesh can place its sign
    change one step away from the shooting determinant's: the step before is checked
    at once, the step after when its mode arrives. Under pseudo-arclength a change next
    to a turn of E is a fold, not a branch point, which only the next mode shows: it is
    decided one mode late."""

    def before_accept(self, trace, candidate):
        state, modes = trace.family.state, trace.family.modes
        if candidate.mesh == trace.mesh:
            return
        right, sign = trace.stepper.unrefined  # the candidate on the continuation's mesh
        before = modes[-2] if len(modes) >= 2 else None
        self._check(trace, trace.problem(), before, modes[-1], candidate, right, sign)
        state["mesh"] = candidate.mesh.to_dict()
        state["signs"] = []

    def accepted(self, trace, mode, sign):
        family, state = trace.family, trace.family.state
        modes = family.modes
        if len(modes) >= 2 and state["arclength"]:
            pending, state["sign_change"] = state.get("sign_change"), None
            if state["signs"] and sign != state["signs"][-1]:
                state["sign_change"] = [len(modes) - 1, state["signs"][-1]]
            if pending is not None:
                self._decide(trace, *pending)
        elif len(modes) >= 2:
            self._look_after(trace, modes[-2], mode)
            right = (mode.energy, mode.unknowns)
            before = modes[-3] if len(modes) >= 3 else None
            self._check(trace, trace.problem(), before, modes[-2], mode, right, sign)
        state["signs"].append(sign)

    def finish(self, trace, stop):
        pending = trace.family.state.get("sign_change")
        if pending is not None and stop.kind is not StopKind.INTERRUPTED:
            self._decide(trace, *pending)  # a change between the trace's last two modes

    def _check(self, trace, problem, before, previous: Mode, mode: Mode, right, sign):
        """Locate a branch point near the accepted `previous` and `mode` if the
        determinant on `problem`'s mesh changed sign from `previous` to `right` = (energy,
        w), `mode` as solved on that mesh, and the shooting determinant did too: in this
        step, in the one `before` it, or (decided with the next mode) in the next."""
        state = trace.family.state
        if state["arclength"] or not state["signs"] or sign == state["signs"][-1]:
            return
        if _shooting_sign_changed(trace, previous, mode):
            left = (previous.energy, previous.unknowns)
            energy, data = _regula_falsi(trace, problem, left, right, state["signs"][-1])
            energy, data = _refined_branch_point(trace, previous, mode, problem.mesh, energy, data)
            trace.add_point(PointKind.BRANCH_POINT, energy, data, (previous, mode))
        elif before is not None and _shooting_sign_changed(trace, before, previous):
            self._locate_finer(trace, before, previous, problem.mesh)
        else:
            state["shooting_pending"] = mode.energy  # the shooting change may come next

    def _look_after(self, trace, previous: Mode, mode: Mode):
        """The step after a collocation sign change the shooting determinant did not
        confirm: where it changes here, the branch point is in this step."""
        state = trace.family.state
        pending, state["shooting_pending"] = state.get("shooting_pending"), None
        if pending == previous.energy and _shooting_sign_changed(trace, previous, mode):
            self._locate_finer(trace, previous, mode, previous.mesh)

    def _locate_finer(self, trace, left: Mode, right: Mode, mesh):
        """A branch point in the step from `left` to `right` where `mesh` shows none:
        located on the first finer mesh whose determinant changes sign across the step."""
        while 2 * mesh.intervals <= LOCATE_MAX_INTERVALS:
            mesh = mesh.with_intervals(2 * mesh.intervals)
            try:
                found = _sign_bracket(trace, left, right, left.energy, right.energy, mesh)
            except SolveError:
                return
            if found is not None:
                problem, ends, sign = found
                energy, data = _regula_falsi(trace, problem, ends[0], ends[1], sign)
                energy, data = _refined_branch_point(trace, left, right, mesh, energy, data)
                trace.add_point(PointKind.BRANCH_POINT, energy, data, (left, right))
                return

    def _decide(self, trace, later, left_sign):
        """The sign change between modes `later` - 1 and `later` under arclength: a fold if
        E turns at either (at the last mode of a trace, only the turn before it is known)."""
        modes = trace.family.modes
        left, right = modes[later - 1], modes[later]
        steps = np.diff([m.energy for m in modes[max(later - 2, 0) : later + 2]])
        if np.any(steps[:-1] * steps[1:] < 0) or left.mesh != right.mesh:
            return  # E turns: a fold
        if _shooting_sign_changed(trace, left, right):
            energy, data = _bisect_segment(trace, trace.problem(right.mesh), left, right, left_sign)
            trace.add_point(PointKind.BRANCH_POINT, energy, data, (left, right))


def _sign_bracket(trace, left: Mode, right: Mode, start, end, mesh):
    """(problem, ends ((E, w), twice), sign at start) on `mesh` for solutions at `start`
    and `end` (J) between the stored modes `left` and `right`, or None where the
    determinant has the same sign at both ends."""
    ends = []
    for energy in (start, end):
        problem, w, _, _ = solution_between(trace.system, left, right, energy, mesh)
        ends.append((energy, w))
    signs = [problem.jacobian_sign(w, trace.nlp_params(problem, E))[0] for E, w in ends]
    return (problem, ends, signs[0]) if signs[0] != signs[1] else None


def _shooting_sign_changed(trace, left: Mode, right: Mode) -> bool:
    determinants = [
        brake_jacobian_determinant(
            trace.system, m.q0, m.period / 2, trace.params, quarter=m.kind == "quarter"
        )
        for m in (left, right)
    ]
    return bool(np.sign(determinants[0]) * np.sign(determinants[1]) < 0)


def _refined_branch_point(trace, left: Mode, right: Mode, mesh, energy, data):
    """(energy, data) of a branch point located at `energy` on `mesh`, located again on
    meshes of twice the intervals (from a bracket of +-1e-3 J around the last location,
    else the whole step) until it moves less than STABILITY_LOCATE_TOL J; where a finer
    mesh shows no sign change, the last location stands."""
    locations = [{"mesh": mesh.intervals, "energy": energy}]
    low, high = sorted((left.energy, right.energy))
    while 2 * mesh.intervals <= LOCATE_MAX_INTERVALS:
        mesh = mesh.with_intervals(2 * mesh.intervals)
        narrow = (max(energy - 1e-3, low), min(energy + 1e-3, high))
        try:
            found = _sign_bracket(trace, left, right, *narrow, mesh)
            found = found or _sign_bracket(trace, left, right, low, high, mesh)
        except SolveError:  # not solved on the finer mesh: the last location stands
            found = None
        if found is None:
            break
        problem, ends, sign = found
        energy, _ = _regula_falsi(trace, problem, ends[0], ends[1], sign)
        locations.append({"mesh": mesh.intervals, "energy": energy})
        if abs(locations[-1]["energy"] - locations[-2]["energy"]) <= STABILITY_LOCATE_TOL:
            break
    return locations[-1]["energy"], {**data, "mesh": mesh.to_dict(), "locations": locations}


def _bisect_segment(trace, problem, left: Mode, right: Mode, left_sign):
    """Bisect the segment between two modes in (w, E) for the determinant's sign change,
    each point solved by pseudo-arclength on the hyperplane through it normal to the
    segment (robust next to a fold, where fixed-energy solves can change branch)."""
    start, end = (np.r_[m.unknowns, m.energy] for m in (left, right))
    chord = end - start
    tangent = chord / np.linalg.norm(chord)
    low, high, estimate = 0.0, 1.0, 0.5 * (left.energy + right.energy)
    while (high - low) * abs(chord[-1]) > LOCATE_TOL:
        middle = 0.5 * (low + high)
        anchor = start + middle * chord
        P = trace.nlp_params(problem, anchor[-1])
        box = duration_box(problem, anchor[:-1])
        w, energy, stats = problem.newton(anchor[:-1], P, box, arclength=(tangent, anchor))
        if not stats.feasible:
            break
        estimate = energy
        if problem.jacobian_sign(w, trace.nlp_params(problem, energy))[0] == left_sign:
            low = middle
        else:
            high = middle
    width = (high - low) * abs(chord[-1])
    return float(estimate), {"method": "bisection along the segment", "bracket_width": width}


def _regula_falsi(trace, problem, left, right, left_sign):
    """Locate the determinant's zero between two solutions (energy, w) of the branch on
    `problem`'s mesh: Illinois regula falsi on sign * |det| (scaled by the left one's),
    each iterate solved by marching from one end of the bracket. Next to the zero Newton
    fails (the Jacobian is singular there); the last estimate is returned."""
    (a, w_a), (b, w_b) = left, right
    reference = problem.jacobian_sign(w_a, trace.nlp_params(problem, a))[1]

    def march(energy, w_from, energy_from, chord):
        """Solve at `energy` from (w_from, energy_from) along `chord` in 1, else 4 steps."""
        for substeps in (1, 4):
            w, reached = w_from, energy_from
            for k in range(1, substeps + 1):
                target = energy_from + (energy - energy_from) * k / substeps
                seed = w + chord * (target - reached)
                P = trace.nlp_params(problem, target)
                w, stats = problem.newton(seed, P, duration_box(problem, seed), reuse=True)
                if not stats.feasible:
                    break
                reached = target
            else:
                return w
        return None

    def determinant(energy, ends):
        chord = (ends[1][1] - ends[0][1]) / (ends[1][0] - ends[0][0])
        for end_energy, end_w in ends:
            w = march(energy, end_w, end_energy, chord)
            if w is not None:
                sign, logdet = problem.jacobian_sign(w, trace.nlp_params(problem, energy))
                return sign * math.exp(min(logdet - reference, 700.0)), w
        return None, None

    f_a = float(left_sign)
    f_b, _ = determinant(b, [(b, w_b), (a, w_a)])
    estimate, side = 0.5 * (a + b), 0
    for _ in range(60):
        if f_b is None or abs(b - a) <= LOCATE_TOL or f_a == f_b:
            break
        estimate = b - f_b * (b - a) / (f_b - f_a)
        ends = sorted([(a, w_a), (b, w_b)], key=lambda end: abs(end[0] - estimate))
        f_c, w_c = determinant(estimate, ends)
        if f_c is None:
            break
        if np.sign(f_c) == np.sign(f_b):
            f_a = f_a / 2 if side == 1 else f_a  # Illinois: halve the kept end
            side = 1
        else:
            a, w_a, f_a = b, w_b, f_b
            side = -1
        b, w_b, f_b = estimate, w_c, f_c
    data = {
        "method": "regula falsi on the condensed determinant",
        "mesh": problem.mesh.to_dict(),
        "bracket_width": abs(b - a),
    }
    return float(estimate), data


# -- folds ---------------------------------------------------------------------------------


class Folds(Detector):
    """Turns of the energy along the family (under pseudo-arclength), at the vertex of the
    parabola through the three modes around the turn."""

    def before_accept(self, trace, candidate):
        modes = trace.family.modes
        if not trace.family.state["arclength"] or len(modes) < 2:
            return
        before = modes[-1].energy - modes[-2].energy
        after = candidate.energy - modes[-1].energy
        if before * after < 0:
            trace.add_point(
                PointKind.FOLD,
                _fold_energy(modes[-2], modes[-1], candidate),
                {"method": "parabola through three modes"},
            )


def _fold_energy(a: Mode, b: Mode, c: Mode) -> float:
    """Extremal energy of the parabola through three modes (parametrised by their order)."""
    E = np.array([a.energy, b.energy, c.energy])
    coefficients = np.polyfit([0.0, 1.0, 2.0], E, 2)
    if coefficients[0] == 0:
        return float(E[1])
    vertex = -coefficients[1] / (2 * coefficients[0])
    return float(np.polyval(coefficients, np.clip(vertex, 0.0, 2.0)))


# -- modes through the equilibrium -----------------------------------------------------------


class EquilibriumCrossings(Detector):
    """On 2-DoF systems without the Rosenberg symmetry: sign changes of the side on which
    qbar lies of the configuration path mark an isolated mode through qbar, refined by
    the two-phase problem with the energy free."""

    def accepted(self, trace, mode, sign):
        state = trace.family.state
        side = _equilibrium_side(mode, trace.report.equilibrium)
        if state["sides"] and side * state["sides"][-1] < 0:
            self._locate(trace, trace.family.modes[-2], mode)
        state["sides"].append(side)

    def _locate(self, trace, left: Mode, right: Mode):
        problem = trace.problem(left.mesh, "through_equilibrium")
        closer = left.verification.potential_gap < right.verification.potential_gap
        seed_from = left if closer else right
        w0 = problem.seed(
            seed_from.collocation_sample,
            seed_from.period,
            trace.report.equilibrium,
            seed_from.energy,
        )
        _, durations, _ = problem.unpack(w0)
        total = float(np.sum(durations))
        low, high = sorted((left.energy, right.energy))
        margin = high - low
        P = trace.nlp_params(problem, seed_from.energy)
        w, stats = problem.solve(w0, P, (0.02 * total, 0.98 * total), (low - margin, high + margin))
        if not stats.feasible:
            return
        grids, _, energy = problem.unpack(w)
        miss = np.linalg.norm(grids[0][: trace.system.n, -1] - trace.report.equilibrium)
        if miss <= 1e-8 and low - margin < energy < high + margin:
            data = {"method": "two-phase problem, energy free", "miss": float(miss)}
            trace.add_point(PointKind.EQUILIBRIUM_CROSSING, float(energy), data)


def _equilibrium_side(mode: Mode, qbar) -> float:
    """Signed distance of qbar from the configuration path (n = 2): which side it lies on."""
    times = np.linspace(0.0, mode.period / 2, 801)
    q, _ = mode.collocation_sample(times)
    index = int(np.argmin(np.linalg.norm(q - qbar, axis=1)))
    index = min(max(index, 1), len(times) - 2)
    tangent = q[index + 1] - q[index - 1]
    offset = qbar - q[index]
    return float(tangent[0] * offset[1] - tangent[1] * offset[0])


# -- stability events ----------------------------------------------------------------------

STABILITY_LOCATE_TOL = 1e-6  # J, bracket width of a located stability event


EVENT_TOL = 1e-4  # |mu| > 1 + EVENT_TOL: off the circle for events (above the rounding
# with which a pair at a double +1 or -1 splits; the event moves by ~EVENT_TOL^2 in E)


def stability_signature(multipliers) -> dict:
    """How many nontrivial multipliers lie off the unit circle (|mu| > 1 + EVENT_TOL) and
    where: real positive (a pair left through +1), real negative (through -1), complex
    (a quadruplet, after a Krein collision)."""
    off = [mu for mu in nontrivial(multipliers) if abs(mu) > 1.0 + EVENT_TOL]
    real = [mu for mu in off if abs(mu.imag) <= 1e-9 * abs(mu)]
    return {
        PointKind.STABILITY_CHANGE: sum(mu.real > 0 for mu in real),
        PointKind.PERIOD_DOUBLING: sum(mu.real < 0 for mu in real),
        PointKind.KREIN_COLLISION: len(off) - len(real),
    }


NEAR_CRITICAL = 0.1  # a multiplier this close to +-1 or to another pair: watch the step
SUBSTEPS = 8  # samples of a watched step
REFINE_LEVELS = 5  # bisections around the closest approach to a collision in a watched step
LOCATE_BUDGET = 10.0  # s of stability-event location per trace, beyond its solve + verify
WATCH_MAX_INTERVALS = 20  # steps on finer meshes (strongly unstable orbits) are not sampled


class StabilityEvents(Detector):
    """Changes of the Floquet multipliers between consecutive modes: a pair through +1
    that the brake determinant did not see (STABILITY_CHANGE: orbits that are not brake
    orbits bifurcate there), a pair through -1 (PERIOD_DOUBLING), a complex quadruplet
    leaving or joining the unit circle (KREIN_COLLISION, n >= 3). A step whose ends have
    a multiplier within NEAR_CRITICAL of +-1 or of another pair is sampled at SUBSTEPS
    energies, so that an excursion off the circle and back within one step is seen. Each
    change is located by bisection in energy to STABILITY_LOCATE_TOL, on meshes doubled
    until the location moves less than that, and kept only if the variational
    integration (independent of the collocation) sees the change across the final
    bracket. Locating costs solves on fine meshes: once the time spent exceeds
    LOCATE_BUDGET plus the trace's own solve and verify time, further events are
    recorded at their bracket, marked as not located."""

    def __init__(self):
        self.spent = 0.0  # s spent locating in this run

    def accepted(self, trace, mode, sign):
        modes = trace.family.modes
        if len(modes) < 2 or mode.multipliers is None or modes[-2].multipliers is None:
            return
        if trace.family.state["arclength"]:
            return  # near a fold E is no coordinate along the family: not located there
        left = modes[-2]
        step = sorted((left.energy, mode.energy))
        for start, end, kind in _changes(trace, left, mode):
            low, high = sorted((start, end))
            if kind is PointKind.STABILITY_CHANGE and _branch_point_within(trace, *step):
                continue  # a pair at +1 in a step where the determinant changes sign: a branch
                # point (its multipliers leave the circle just beside it, within the step)
            if _recorded_within(trace, kind, low, high):
                continue  # one event of a kind per bracket
            if self.spent > LOCATE_BUDGET + trace.timings["solve"] + trace.timings["verify"]:
                data = {
                    "method": "not located (the trace's location budget is spent)",
                    "bracket": [start, end],
                }
                trace.add_point(kind, 0.5 * (start + end), data, (left, mode))
                continue
            started = time.perf_counter()
            try:
                located = _locate_stability_change(trace, left, mode, start, end, kind)
            except (SolveError, ValueError) as error:  # seen between two modes, not resolved
                data = {"method": f"not located ({error})", "bracket": [start, end]}
                located = (0.5 * (start + end), data)
            self.spent += time.perf_counter() - started
            if located is not None:
                trace.add_point(kind, *located, (left, mode))


def _changes(trace, left: Mode, right: Mode) -> list[tuple[float, float, PointKind]]:
    """(start, end, kind) of every change of the multipliers' signature in the step from
    `left` to `right`: between the two modes, or between samples of a watched step."""
    coarse = max(left.mesh.intervals, right.mesh.intervals) <= WATCH_MAX_INTERVALS
    watched = coarse and (_near_critical(left.multipliers) or _near_critical(right.multipliers))
    samples = [(left.energy, left.multipliers), (right.energy, right.multipliers)]
    if watched:
        mesh = left.mesh if left.mesh.intervals >= right.mesh.intervals else right.mesh
        inner = np.linspace(left.energy, right.energy, SUBSTEPS + 1)[1:-1]
        samples = _closest_approaches(trace, left, right, mesh, _sampled(
            trace, left, right, mesh, samples, inner))  # fmt: skip
    found = []
    for (a, mu_a), (b, mu_b) in itertools.pairwise(samples):
        before, after = stability_signature(mu_a), stability_signature(mu_b)
        found += [(a, b, kind) for kind in before if before[kind] != after[kind]]
    return found


def _sampled(trace, left: Mode, right: Mode, mesh, samples, energies) -> list:
    """`samples` [(E, multipliers)] with the solutions between `left` and `right` at
    `energies` (J) added (those that do not solve left out), sorted along the step."""
    samples = list(samples)
    for energy in energies:
        try:
            problem, w, P, _ = solution_between(trace.system, left, right, energy, mesh)
        except SolveError:
            continue
        samples.append((energy, multipliers_of_transfer(problem.half_period_transfer(w, P))))
    return sorted(
        samples, key=lambda sample: (sample[0] - left.energy) / (right.energy - left.energy)
    )


def _closest_approaches(trace, left: Mode, right: Mode, mesh, samples) -> list:
    """`samples` refined REFINE_LEVELS times around every local minimum of the distance
    to a collision (`_critical_distance`) below NEAR_CRITICAL: both neighbouring
    intervals whose ends have the same stability signature are bisected, so that an
    excursion off the circle much narrower than the sampling (pendulum-5 family 3: a
    Krein pair off the circle over 0.008 J, in steps of 0.39 J) is seen."""
    for _ in range(REFINE_LEVELS):
        distance = [_critical_distance(mu) for _, mu in samples]
        middles = set()
        for i in range(len(samples)):
            lower = distance[i] <= min(
                distance[max(i - 1, 0)], distance[min(i + 1, len(samples) - 1)]
            )
            if not (lower and distance[i] < NEAR_CRITICAL):
                continue
            for j in (i - 1, i):
                if 0 <= j < len(samples) - 1 and stability_signature(
                    samples[j][1]
                ) == stability_signature(samples[j + 1][1]):
                    middles.add(0.5 * (samples[j][0] + samples[j + 1][0]))
        if not middles:
            break
        samples = _sampled(trace, left, right, mesh, samples, sorted(middles))
    return samples


def _critical_distance(multipliers) -> float:
    """The distance of the nontrivial multipliers from +1, from -1 and from the
    multipliers of other pairs: where it vanishes, stability can change."""
    mu = nontrivial(multipliers)
    if not mu.size:
        return math.inf
    closest = float(min(np.min(np.abs(mu - 1.0)), np.min(np.abs(mu + 1.0))))
    distances = np.abs(mu[:, None] - mu[None, :])
    others = ~np.isclose(mu[:, None], np.conj(mu)[None, :]) & ~np.eye(mu.size, dtype=bool)
    return min(closest, float(np.min(distances[others]))) if np.any(others) else closest


def _near_critical(multipliers) -> bool:
    """A nontrivial multiplier within NEAR_CRITICAL of +1, of -1, or of a multiplier of
    another pair (where a collision can come and go within one step)."""
    return _critical_distance(multipliers) < NEAR_CRITICAL


def _recorded_within(trace, kind, low: float, high: float) -> bool:
    return any(
        point.kind is kind and low - LOCATE_TOL <= point.energy <= high + LOCATE_TOL
        for point in trace.family.special_points
    )


def _branch_point_within(trace, low: float, high: float) -> bool:
    return any(
        point.kind is PointKind.BRANCH_POINT
        and low - LOCATE_TOL <= point.energy <= high + LOCATE_TOL
        for point in trace.family.special_points
    )


def _locate_stability_change(trace, left: Mode, right: Mode, start, end, kind):
    """(energy, data) of the change of `kind` in [start, end] (J) between two modes, or
    None if the independent integration does not confirm it. On each finer mesh the
    search starts from a bracket of +-1e-3 J around the last location ([start, end] if
    the change is not inside it)."""
    mesh = left.mesh if left.mesh.intervals >= right.mesh.intervals else right.mesh
    ends = _bisect_stability(trace, left, right, start, end, kind, mesh)
    locations = [{"mesh": mesh.intervals, "energy": 0.5 * (ends[0][0] + ends[1][0])}]
    while 2 * mesh.intervals <= LOCATE_MAX_INTERVALS:
        mesh, estimate = mesh.with_intervals(2 * mesh.intervals), locations[-1]["energy"]
        low, high = sorted((start, end))
        narrow = (max(estimate - 1e-3, low), min(estimate + 1e-3, high))
        try:
            ends = _bisect_stability(trace, left, right, *narrow, kind, mesh)
        except ValueError:  # not inside the narrow bracket on this mesh: the whole bracket
            ends = _bisect_stability(trace, left, right, start, end, kind, mesh)
        locations.append({"mesh": mesh.intervals, "energy": 0.5 * (ends[0][0] + ends[1][0])})
        if abs(locations[-1]["energy"] - locations[-2]["energy"]) <= STABILITY_LOCATE_TOL:
            break
    confirmed = [
        stability_signature(floquet_multipliers(trace.system, q0, period, trace.params))[kind]
        for _, _, q0, period in ends
    ]
    if confirmed[0] == confirmed[1]:
        return None
    data = {
        "method": "bisection on the multipliers, mesh doubled until the location settles",
        "locations": locations,
        "bracket": [ends[0][0], ends[1][0]],
        "largest_multipliers": [float(np.max(np.abs(nontrivial(e[1])))) for e in ends],
        "confirmed_by": "variational integration (CVODES)",
    }
    return locations[-1]["energy"], data


def _bisect_stability(trace, left: Mode, right: Mode, start, end, kind, mesh):
    """The ends ((E, multipliers, q0, T), twice) of a bracket narrower than
    STABILITY_LOCATE_TOL J, on `mesh` and between the stored modes `left` and `right`,
    across which the count of multipliers of `kind` off the unit circle changes, searched
    in [start, end] (J); ValueError if the count is the same at both ends. Each midpoint
    is solved by Newton from the average of the bracket's ends."""
    problem = None
    ends = []
    for energy in (start, end):
        problem, w, _, _ = solution_between(trace.system, left, right, energy, mesh)
        ends.append((energy, w))
    (a, w_a), (b, w_b) = ends

    def signature(energy, w):
        P = trace.nlp_params(problem, energy)
        multipliers = multipliers_of_transfer(problem.half_period_transfer(w, P))
        return stability_signature(multipliers)[kind], multipliers

    (count, mu_a), (other, mu_b) = signature(a, w_a), signature(b, w_b)
    if other == count:
        raise ValueError("no change of the multipliers inside the bracket")
    while abs(b - a) > STABILITY_LOCATE_TOL:
        middle, seed = 0.5 * (a + b), 0.5 * (w_a + w_b)
        P = trace.nlp_params(problem, middle)  # chord steps on the last midpoint's Jacobian
        w, stats = problem.newton(seed, P, duration_box(problem, seed), reuse=True)
        if not stats.feasible:  # the average is too far: solve between the stored modes
            _, w, _, _ = solution_between(trace.system, left, right, middle, mesh)
        here, multipliers = signature(middle, w)
        if here == count:
            a, w_a, mu_a = middle, w, multipliers
        else:
            b, w_b, mu_b = middle, w, multipliers
    layout = problem.layout
    return (
        (a, mu_a, layout.q0(w_a), layout.period(w_a)),
        (b, mu_b, layout.q0(w_b), layout.period(w_b)),
    )
