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

from ..errors import SolveError
from ..numerics.shooting import brake_jacobian_determinant
from ..orbit.mode import Mode
from ..orbit.stability import multipliers_of_transfer, nontrivial
from ..orbit.verify import floquet_multipliers
from .family import PointKind, Stop, solution_between

if TYPE_CHECKING:
    from .trace import Trace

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
    at once, the step after when its mode arrives. Under pseudo-arclength a change is a
    branch point only where the branch index changes too (else it is a fold). Each
    mode's shooting determinant is integrated once per run (`determinants`): a rejected
    change checks up to three steps, four modes, where computing each step's two ends
    afresh integrated six (2n + 1 integrations each)."""

    def __init__(self):
        self.determinants: dict = {}  # shooting determinant per mode (`_shooting_determinant`)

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
            pending, state["arclength_pending"] = state.get("arclength_pending"), None
            if pending is not None and _shooting_sign_changed(
                trace, modes[pending[0]], mode, self.determinants
            ):
                self._add_on_segment(trace, *pending)  # the shooting change came one step late
            if state["signs"] and sign != state["signs"][-1]:
                self._decide(trace, len(modes) - 1, state["signs"][-1])
        elif len(modes) >= 2:
            self._look_after(trace, modes[-2], mode)
            right = (mode.energy, mode.unknowns)
            before = modes[-3] if len(modes) >= 3 else None
            self._check(trace, trace.problem(), before, modes[-2], mode, right, sign)
        state["signs"].append(sign)

    def _check(self, trace, problem, before, previous: Mode, mode: Mode, right, sign):
        """Locate a branch point near the accepted `previous` and `mode` if the
        determinant on `problem`'s mesh changed sign from `previous` to `right` = (energy,
        w), `mode` as solved on that mesh, and the shooting determinant did too: in this
        step, in the one `before` it, or (decided with the next mode) in the next."""
        state = trace.family.state
        if state["arclength"] or not state["signs"] or sign == state["signs"][-1]:
            return
        if _shooting_sign_changed(trace, previous, mode, self.determinants):
            left = (previous.energy, previous.unknowns)
            energy, data = _regula_falsi(trace, problem, left, right, state["signs"][-1])
            energy, data = _refined_branch_point(trace, previous, mode, problem.mesh, energy, data)
            trace.add_point(PointKind.BRANCH_POINT, energy, data, (previous, mode))
        elif before is not None and _shooting_sign_changed(
            trace, before, previous, self.determinants
        ):
            self._locate_finer(trace, before, previous, problem.mesh)
        else:
            state["shooting_pending"] = mode.energy  # the shooting change may come next

    def _look_after(self, trace, previous: Mode, mode: Mode):
        """The step after a collocation sign change the shooting determinant did not
        confirm: where it changes here, the branch point is in this step."""
        state = trace.family.state
        pending, state["shooting_pending"] = state.get("shooting_pending"), None
        if pending == previous.energy and _shooting_sign_changed(
            trace, previous, mode, self.determinants
        ):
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
        """The sign change between modes `later` - 1 and `later` under arclength: a fold
        where the branch index (`ModeProblem.branch_index`, the sign of the bordered
        determinant) keeps its sign; a branch point where it changes too and the shooting
        determinant changes in this step, the one before or (decided with the next mode)
        the one after, since steps near a branch point can be shorter than the mesh's
        error in its location (pendulum-5-paper family 1 at 36.042 J: 2e-5 J). E turning
        next to the change told the two apart before, but at a trace's last mode the turn
        is not known yet (pendulum-5 family 1 to 46 J reported its fold at 46.14 J as a
        branch point)."""
        modes = trace.family.modes
        left, right = modes[later - 1], modes[later]
        if left.mesh != right.mesh:
            return
        problem = trace.problem(right.mesh)
        direction = np.r_[right.unknowns - left.unknowns, right.energy - left.energy]
        indices = {
            problem.branch_index(m.unknowns, trace.nlp_params(problem, m.energy), direction)
            for m in (left, right)
        }
        if len(indices) == 1:
            return  # a fold
        earlier = modes[later - 2] if later >= 2 else None
        if _shooting_sign_changed(trace, left, right, self.determinants) or (
            earlier is not None and _shooting_sign_changed(trace, earlier, left, self.determinants)
        ):
            self._add_on_segment(trace, later, left_sign)
        else:  # the shooting change may come in the next step
            trace.family.state["arclength_pending"] = [later, left_sign]

    def _add_on_segment(self, trace, later, left_sign):
        """The branch point where the determinant changes sign between modes `later` - 1
        and `later`, bisected along their segment."""
        left, right = trace.family.modes[later - 1], trace.family.modes[later]
        problem = trace.problem(right.mesh)
        energy, data = _bisect_segment(trace, problem, left, right, left_sign)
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


def _shooting_sign_changed(trace, left: Mode, right: Mode, determinants: dict) -> bool:
    """Does the shooting determinant (`brake_jacobian_determinant`) change sign from
    `left` to `right`? `determinants`: a cache of it per mode, filled here."""
    values = [_shooting_determinant(trace, m, determinants) for m in (left, right)]
    return bool(np.sign(values[0]) * np.sign(values[1]) < 0)


def _shooting_determinant(trace, mode: Mode, cache: dict) -> float:
    """The shooting determinant of `mode` at the trace's parameters, from `cache` (keyed by
    the orbit: kind, period, q0 and the parameters) or integrated and stored there."""
    params = np.asarray(trace.params, dtype=float)
    key = (mode.kind, float(mode.period), np.asarray(mode.q0, float).tobytes(), params.tobytes())
    if key not in cache:
        cache[key] = brake_jacobian_determinant(
            trace.system, mode.q0, mode.period / 2, params, quarter=mode.kind == "quarter"
        )
    return cache[key]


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
        solved = problem.newton(anchor[:-1], P, box, arclength=(tangent, anchor))
        w, energy, stats = solved.unknowns, solved.energy, solved.stats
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
                solved = problem.newton(seed, P, duration_box(problem, seed), reuse=True)
                w, stats = solved.unknowns, solved.stats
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


MARGINAL_TOL = 10 * EVENT_TOL  # an event whose multipliers never get further off the
# circle than this is marginal: found or not depending on where the samples fall


def _of_kind(multipliers) -> dict:
    """The nontrivial multipliers by the event they take part in: real positive (a pair
    through +1), real negative (through -1), complex (a quadruplet)."""
    mu = nontrivial(multipliers)
    real = np.abs(mu.imag) <= 1e-9 * np.abs(mu)
    return {
        PointKind.STABILITY_CHANGE: mu[real & (mu.real > 0)],
        PointKind.PERIOD_DOUBLING: mu[real & (mu.real < 0)],
        PointKind.KREIN_COLLISION: mu[~real],
    }


def stability_signature(multipliers) -> dict:
    """How many nontrivial multipliers of each event's kind (`_of_kind`) lie off the unit
    circle, |mu| > 1 + EVENT_TOL."""
    return {
        kind: int(np.sum(np.abs(mu) > 1.0 + EVENT_TOL))
        for kind, mu in _of_kind(multipliers).items()
    }


def excursion(multipliers, kind: PointKind, count: int) -> float:
    """How far off the unit circle the `count`-th largest multiplier of `kind` is: |mu| - 1
    (0 if there are fewer), the one that takes `count` multipliers of `kind` off it."""
    modulus = np.sort(np.abs(_of_kind(multipliers)[kind]))[::-1]
    return float(max(modulus[count - 1] - 1.0, 0.0)) if modulus.size >= count else 0.0


NEAR_CRITICAL = 0.1  # a multiplier this close to +-1 or to another pair: watch the step
SUBSTEPS = 8  # samples of a watched step
REFINE_LEVELS = 5  # bisections around the closest approach to a collision in a watched step
COINCIDE_TOL = 1e-5  # J: a stability change this close to a branch point is its pair at +1
LOCATE_BUDGET = 10.0  # s of stability-event location per trace, beyond its solve + verify


class StabilityEvents(Detector):
    """Changes of the Floquet multipliers between consecutive modes: a pair through +1
    that the brake determinant did not see (STABILITY_CHANGE: orbits that are not brake
    orbits bifurcate there), a pair through -1 (PERIOD_DOUBLING), a complex quadruplet
    leaving or joining the unit circle (KREIN_COLLISION, n >= 3). A step whose ends have
    a multiplier within NEAR_CRITICAL of +-1 or of another pair is sampled at SUBSTEPS
    energies, so that an excursion off the circle and back within one step is seen. Each
    change is located by bisection in energy to STABILITY_LOCATE_TOL, on meshes doubled
    until the location moves less than that, and kept only if the variational
    integration (independent of the collocation) sees the change between the samples
    where it was seen. Locating costs solves on fine meshes: once the time spent exceeds
    LOCATE_BUDGET plus the trace's own solve and verify time, further events are
    recorded at their bracket, marked as not located. Each event's `data` says how far
    off the circle the multiplier it concerns gets (`excursion`, the largest |mu| - 1
    over the stretch off it) and whether that is `marginal` (below MARGINAL_TOL = 10
    EVENT_TOL: an excursion that barely crosses the event threshold is seen or not
    depending on the samples). A stability change that is a branch point's pair at +1
    (`_at_branch_point`) is dropped."""

    def __init__(self):
        self.spent = 0.0  # s spent locating in this run

    def accepted(self, trace, mode, sign):
        modes = trace.family.modes
        if len(modes) < 2 or mode.multipliers is None or modes[-2].multipliers is None:
            return
        if trace.family.state["arclength"]:
            return  # near a fold E is no coordinate along the family: not located there
        left = modes[-2]
        samples = _samples(trace, left, mode)
        for start, end, kind, counts in _changes(samples):
            low, high = sorted((start, end))
            if _recorded_within(trace, kind, low, high):
                continue  # one event of a kind per bracket
            located = self._locate(trace, left, mode, start, end, kind)
            if located is not None:
                energy, data = located
                data["counts"] = counts  # of `kind` off the circle before, after (trace order)
                data["excursion"] = max(excursion(mu, kind, max(counts)) for _, mu in samples)
                data["step"] = [len(modes) - 2, len(modes) - 1]  # indices of its step's ends
                trace.add_point(kind, energy, data, (left, mode))

    def _locate(self, trace, left: Mode, right: Mode, start, end, kind):
        """(energy, data) of a change seen in [start, end] (J), located if the budget
        allows (marked not located at its bracket if not, or if the location fails);
        None if the independent integration does not confirm it."""
        bracket = {"bracket": [start, end]}
        if self.spent > LOCATE_BUDGET + trace.timings["solve"] + trace.timings["verify"]:
            return 0.5 * (start + end), {
                "method": "not located (the trace's location budget is spent)",
                **bracket,
            }
        started = time.perf_counter()
        try:
            return _locate_stability_change(trace, left, right, start, end, kind)
        except (SolveError, ValueError) as error:  # seen between two modes, not resolved
            return 0.5 * (start + end), {"method": f"not located ({error})", **bracket}
        finally:
            self.spent += time.perf_counter() - started

    def finish(self, trace, stop):
        """Each event's `excursion` (|mu| - 1 of the multiplier it concerns, the largest
        over its step's samples and the modes beyond it while the count off the circle
        stays) and `marginal` (excursion below MARGINAL_TOL: such an event comes and goes
        with the mesh and the step); then the stability changes at branch points dropped."""
        family = trace.family
        modes = family.modes
        for point in family.special_points:
            data = point.data
            if "counts" not in data:
                continue
            (before, after), (left, right) = data["counts"], data["step"]
            side, count, index = (1, after, right) if after > before else (-1, before, left)
            while 0 <= index < len(modes) and modes[index].multipliers is not None:
                if stability_signature(modes[index].multipliers)[point.kind] < count:
                    break
                data["excursion"] = max(
                    data["excursion"], excursion(modes[index].multipliers, point.kind, count)
                )
                index += side
            data["marginal"] = data["excursion"] < MARGINAL_TOL
        family.special_points = [
            p for p in family.special_points if not _at_branch_point(family, p)
        ]


def _finer_mesh(left: Mode, right: Mode):
    """The mesh of the two modes with more intervals (the step's, for its samples)."""
    return left.mesh if left.mesh.intervals >= right.mesh.intervals else right.mesh


def _samples(trace, left: Mode, right: Mode) -> list:
    """[(E, multipliers)] along the step from `left` to `right`: its two ends, and in a
    watched step (one end near a collision) SUBSTEPS samples refined around the closest
    approaches."""
    samples = [(left.energy, left.multipliers), (right.energy, right.multipliers)]
    if not (_near_critical(left.multipliers) or _near_critical(right.multipliers)):
        return samples
    mesh = _finer_mesh(left, right)
    inner = np.linspace(left.energy, right.energy, SUBSTEPS + 1)[1:-1]
    return _closest_approaches(
        trace, left, right, mesh, _sampled(trace, left, right, mesh, samples, inner)
    )


def _changes(samples) -> list[tuple[float, float, PointKind, list[int]]]:
    """(start, end, kind, [count before, count after]) of every change of the
    multipliers' signature between consecutive `samples` [(E, multipliers)]."""
    found = []
    for (a, mu_a), (b, mu_b) in itertools.pairwise(samples):
        before, after = stability_signature(mu_a), stability_signature(mu_b)
        found += [
            (a, b, kind, [before[kind], after[kind]])
            for kind in before
            if before[kind] != after[kind]
        ]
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
    """The distance of the nontrivial multipliers from +1, from -1 and, among those within
    NEAR_CRITICAL of the unit circle, from the multipliers of other pairs: where it
    vanishes, stability can change. (Multipliers far off the circle take no part in a
    collision on it: the reciprocals of a strongly unstable orbit's multipliers, all
    near 0, would otherwise keep every step watched.)"""
    mu = nontrivial(multipliers)
    if not mu.size:
        return math.inf
    closest = float(min(np.min(np.abs(mu - 1.0)), np.min(np.abs(mu + 1.0))))
    mu = mu[np.abs(np.abs(mu) - 1.0) < NEAR_CRITICAL]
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


def _at_branch_point(family, point) -> bool:
    """A STABILITY_CHANGE that is a branch point's own pair at +1: the branch point within
    COINCIDE_TOL J of it, or within one step of it on the side where the pair is on the
    circle (the pair needs some way from +1 before |mu| exceeds 1 + EVENT_TOL), or on
    either side if the change is marginal (a pair at +1 is split by rounding:
    double-pendulum-s1's at 7.758 J shows |mu| - 1 of 1.3e-4 from 5e-4 J before it). A
    clear change with the branch point on its other side, further than COINCIDE_TOL, is
    one of its own (pendulum-5-paper family 2: off the circle from the branch point at
    1.9834 J, back on at 2.0296 J)."""
    if point.kind is not PointKind.STABILITY_CHANGE or "counts" not in point.data:
        return False
    (before, after), (left, right) = point.data["counts"], point.data["step"]
    ends = [family.modes[i].energy for i in (left, right)]
    towards = np.sign(ends[1] - ends[0]) * (-1 if after > before else 1)  # the on side, in E
    reach = abs(ends[1] - ends[0]) + LOCATE_TOL
    return any(
        abs(energy - point.energy) <= COINCIDE_TOL
        or (
            abs(energy - point.energy) <= reach
            and (point.data["marginal"] or (energy - point.energy) * towards >= 0)
        )
        for energy in family.branch_points
    )


def _locate_stability_change(trace, left: Mode, right: Mode, start, end, kind):
    """(energy, data) of the change of `kind` in [start, end] (J) between two modes, or
    None if the independent integration does not confirm it. On each finer mesh the
    search starts from a bracket of +-1e-3 J around the last location ([start, end] if
    the change is not inside it)."""
    mesh = _finer_mesh(left, right)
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
    confirmed = _independent_counts(trace, left, right, (start, end), kind)
    if confirmed[0] == confirmed[1]:
        return None
    data = {
        "method": "bisection on the multipliers, mesh doubled until the location settles",
        "locations": locations,
        "bracket": [ends[0][0], ends[1][0]],
        "largest_multipliers": [float(np.max(np.abs(nontrivial(e[1])))) for e in ends],
        "confirmed_by": f"variational integration (CVODES) at E = {start:.9g} and {end:.9g} J",
    }
    return locations[-1]["energy"], data


def _independent_counts(trace, left: Mode, right: Mode, energies, kind) -> list[int]:
    """How many multipliers of `kind` the variational integration (independent of the
    collocation) puts off the unit circle at `energies` (J) between `left` and `right`.
    Taken where the change was seen, not at the located bracket: there the pair is
    within 2 EVENT_TOL of a double multiplier, whose computed value is sensitive to the
    integration's error, and the two sides may not be told apart (pendulum-5 family 1's
    branch 1+ lost its period doubling at 7.675 J so, while its mirror image kept it)."""
    mesh = _finer_mesh(left, right)
    counts = []
    for energy in energies:
        stored = [m for m in (left, right) if m.energy == energy]
        if stored:
            q0, period = stored[0].q0, stored[0].period
        else:
            problem, w, _, _ = solution_between(trace.system, left, right, energy, mesh)
            q0, period = problem.layout.q0(w), problem.layout.period(w)
        multipliers = floquet_multipliers(trace.system, q0, period, trace.params)
        counts.append(stability_signature(multipliers)[kind])
    return counts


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
        solved = problem.newton(seed, P, duration_box(problem, seed), reuse=True)
        w, stats = solved.unknowns, solved.stats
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
