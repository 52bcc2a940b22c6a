"""Special points of a family, found along the trace by event detectors.

Every detector has the same small interface (`Detector`): `before_accept(view,
candidate)` sees a verified candidate before it joins the family, `accepted(view, mode,
sign)` sees it after (with the sign of its fixed-energy Jacobian's determinant on the
continuation's mesh), and `finish(view, stop)` decides what only the end of the trace
shows. Each hook reads a `TraceView` and returns a `Detection`: the points found and
the changes to the detector's own fields of the `ContinuationState` (what it must
remember across a resume); `finish` returns the family's special points revised, or
None. A new event is one new class here, listed in `detectors`. Tolerances and
thresholds are the trace's `ContinuationOptions`.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from ..errors import SolveError
from ..numerics.shooting import brake_jacobian_determinant
from ..orbit.brake import BrakeKind
from ..orbit.mode import Mode
from ..orbit.problem import duration_box
from ..orbit.stability import multipliers_of_transfer, nontrivial
from ..orbit.verify import floquet_multipliers
from .family import PointKind, SpecialPoint, Stop, solution_between
from .options import ContinuationOptions
from .view import Detection, Found, TraceView

__all__ = [
    "EVENT_TOL",
    "BranchPoints",
    "Detector",
    "EquilibriumCrossings",
    "Folds",
    "StabilityEvents",
    "detectors",
]

EVENT_TOL = ContinuationOptions.event_tol  # the default |mu| - 1 off the unit circle


class Detector:
    """The interface of an event detector (each hook finds nothing by default)."""

    def before_accept(self, view: TraceView, candidate: Mode) -> Detection:
        """`candidate` is verified and will be accepted; `view.modes[-1]` is the mode
        before it, `view.mesh` still the continuation's mesh."""
        return Detection()

    def accepted(self, view: TraceView, mode: Mode, sign: int) -> Detection:
        """`mode` (now `view.modes[-1]`) was accepted; `sign` of its Jacobian."""
        return Detection()

    def finish(self, view: TraceView, stop: Stop) -> tuple[SpecialPoint, ...] | None:
        """The trace ends with `stop`: the family's special points revised, or None."""
        return None


def detectors(report, n: int) -> tuple[Detector, ...]:
    """The detectors of a trace of a system with `n` degrees of freedom and analysis
    `report`: branch points, folds and stability events always, modes through the
    equilibrium on 2-DoF systems without the Rosenberg symmetry (the branch points come
    first: a stability change is one without a branch point)."""
    found = [BranchPoints(), Folds(), StabilityEvents()]
    if not report.rosenberg_predicted and n == 2:
        found.append(EquilibriumCrossings())
    return tuple(found)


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
    change checks up to three steps with four modes' determinants, not six (each 2n + 1
    integrations)."""

    def __init__(self):
        self.determinants: dict = {}  # shooting determinant per mode (`_shooting_determinant`)

    def before_accept(self, view, candidate):
        """A candidate refined past the continuation's mesh: its step is checked on that
        mesh (the candidate as first solved there, `view.unrefined`), and the sign
        history starts again (the trace moves to the candidate's mesh)."""
        if candidate.mesh == view.mesh:
            return Detection()
        right, sign = view.unrefined
        modes = view.modes
        before = modes[-2] if len(modes) >= 2 else None
        points, changes = self._check(
            view, view.problem(), before, modes[-1], candidate, right, sign
        )
        return Detection.of(points, **changes, signs=())

    def accepted(self, view, mode, sign):
        state, modes = view.state, view.modes
        points, changes = [], {}
        if len(modes) >= 2 and state.arclength:
            pending, changes["arclength_pending"] = state.arclength_pending, None
            if pending is not None and _shooting_sign_changed(
                view, modes[pending[0]], mode, self.determinants
            ):
                points.append(self._on_segment(view, *pending))  # the shooting change came late
            if state.signs and sign != state.signs[-1]:
                found, decided = self._decide(view, len(modes) - 1, state.signs[-1])
                points += found
                changes.update(decided)
        elif len(modes) >= 2:
            points, changes = self._look_after(view, modes[-2], mode)
            right = (mode.energy, mode.unknowns)
            before = modes[-3] if len(modes) >= 3 else None
            found, checked = self._check(view, view.problem(), before, modes[-2], mode, right, sign)
            points += found
            changes.update(checked)
        return Detection.of(points, **changes, signs=(*state.signs, sign))

    def _check(self, view, problem, before, previous: Mode, mode: Mode, right, sign):
        """([Found], changes): a branch point near the accepted `previous` and `mode` if
        the determinant on `problem`'s mesh changed sign from `previous` to `right` =
        (energy, w), `mode` as solved on that mesh, and the shooting determinant did too:
        in this step, in the one `before` it, or (decided with the next mode) in the next."""
        state = view.state
        if state.arclength or not state.signs or sign == state.signs[-1]:
            return [], {}
        if _shooting_sign_changed(view, previous, mode, self.determinants):
            left = (previous.energy, previous.unknowns)
            energy, data = _regula_falsi(view, problem, left, right, state.signs[-1])
            energy, data = _refined_branch_point(view, previous, mode, problem.mesh, energy, data)
            return [Found(PointKind.BRANCH_POINT, energy, data, (previous, mode))], {}
        if before is not None and _shooting_sign_changed(view, before, previous, self.determinants):
            return self._locate_finer(view, before, previous, problem.mesh), {}
        return [], {"shooting_pending": mode.energy}  # the shooting change may come next

    def _look_after(self, view, previous: Mode, mode: Mode):
        """([Found], changes) of the step after a collocation sign change the shooting
        determinant did not confirm: where it changes here, the branch point is in this
        step."""
        pending = view.state.shooting_pending
        points = []
        if pending == previous.energy and _shooting_sign_changed(
            view, previous, mode, self.determinants
        ):
            points = self._locate_finer(view, previous, mode, previous.mesh)
        return points, {"shooting_pending": None}

    def _locate_finer(self, view, left: Mode, right: Mode, mesh) -> list[Found]:
        """A branch point in the step from `left` to `right` where `mesh` shows none:
        located on the first finer mesh whose determinant changes sign across the step."""
        while 2 * mesh.intervals <= view.options.locate_max_intervals:
            mesh = mesh.with_intervals(2 * mesh.intervals)
            try:
                found = _sign_bracket(view, left, right, left.energy, right.energy, mesh)
            except SolveError:
                return []
            if found is not None:
                problem, ends, sign = found
                energy, data = _regula_falsi(view, problem, ends[0], ends[1], sign)
                energy, data = _refined_branch_point(view, left, right, mesh, energy, data)
                return [Found(PointKind.BRANCH_POINT, energy, data, (left, right))]
        return []

    def _decide(self, view, later, left_sign):
        """([Found], changes) of the sign change between modes `later` - 1 and `later`
        under arclength: a fold where the branch index (`ModeProblem.branch_index`, the
        sign of the bordered determinant) keeps its sign; a branch point where it changes
        too and the shooting determinant changes in this step, the one before or
        (decided with the next mode) the one after: steps near a branch point can be
        shorter than the mesh's error in its location, so the shooting change may fall
        one step away. The index decides, not E turning next to the change: at a
        trace's last mode the turn is not known yet, and a fold there is still a fold."""
        modes = view.modes
        left, right = modes[later - 1], modes[later]
        if left.mesh != right.mesh:
            return [], {}
        problem = view.problem(right.mesh)
        direction = np.r_[right.unknowns - left.unknowns, right.energy - left.energy]
        indices = {
            problem.branch_index(m.unknowns, view.nlp_params(problem, m.energy), direction)
            for m in (left, right)
        }
        if len(indices) == 1:
            return [], {}  # a fold
        earlier = modes[later - 2] if later >= 2 else None
        if _shooting_sign_changed(view, left, right, self.determinants) or (
            earlier is not None and _shooting_sign_changed(view, earlier, left, self.determinants)
        ):
            return [self._on_segment(view, later, left_sign)], {}
        return [], {"arclength_pending": (later, left_sign)}  # decided with the next step

    def _on_segment(self, view, later, left_sign) -> Found:
        """The branch point where the determinant changes sign between modes `later` - 1
        and `later`, bisected along their segment."""
        left, right = view.modes[later - 1], view.modes[later]
        problem = view.problem(right.mesh)
        energy, data = _bisect_segment(view, problem, left, right, left_sign)
        return Found(PointKind.BRANCH_POINT, energy, data, (left, right))


def _sign_bracket(view, left: Mode, right: Mode, start, end, mesh):
    """(problem, ends ((E, w), twice), sign at start) on `mesh` for solutions at `start`
    and `end` (J) between the stored modes `left` and `right`, or None where the
    determinant has the same sign at both ends."""
    ends = []
    for energy in (start, end):
        problem, w, _, _ = solution_between(view.system, left, right, energy, mesh)
        ends.append((energy, w))
    signs = [problem.jacobian_sign(w, view.nlp_params(problem, E))[0] for E, w in ends]
    return (problem, ends, signs[0]) if signs[0] != signs[1] else None


def _shooting_sign_changed(view, left: Mode, right: Mode, determinants: dict) -> bool:
    """Does the shooting determinant (`brake_jacobian_determinant`) change sign from
    `left` to `right`? `determinants`: a cache of it per mode, filled here."""
    values = [_shooting_determinant(view, m, determinants) for m in (left, right)]
    return bool(np.sign(values[0]) * np.sign(values[1]) < 0)


def _shooting_determinant(view, mode: Mode, cache: dict) -> float:
    """The shooting determinant of `mode` at the trace's parameters, from `cache` (keyed by
    the orbit: kind, period, q0 and the parameters) or integrated and stored there."""
    params = np.asarray(view.params, dtype=float)
    key = (mode.kind, float(mode.period), np.asarray(mode.q0, float).tobytes(), params.tobytes())
    if key not in cache:
        cache[key] = brake_jacobian_determinant(
            view.system, mode.q0, mode.period / 2, params, quarter=mode.kind == BrakeKind.QUARTER
        )
    return cache[key]


def _refined_branch_point(view, left: Mode, right: Mode, mesh, energy, data):
    """(energy, data) of a branch point located at `energy` on `mesh`, located again on
    meshes of twice the intervals (from a bracket of +-1e-3 J around the last location,
    else the whole step) until it moves less than stability_locate_tol J; where a finer
    mesh shows no sign change, the last location stands."""
    locations = [{"mesh": mesh.intervals, "energy": energy}]
    low, high = sorted((left.energy, right.energy))
    while 2 * mesh.intervals <= view.options.locate_max_intervals:
        mesh = mesh.with_intervals(2 * mesh.intervals)
        narrow = (max(energy - 1e-3, low), min(energy + 1e-3, high))
        try:
            found = _sign_bracket(view, left, right, *narrow, mesh)
            found = found or _sign_bracket(view, left, right, low, high, mesh)
        except SolveError:  # not solved on the finer mesh: the last location stands
            found = None
        if found is None:
            break
        problem, ends, sign = found
        energy, _ = _regula_falsi(view, problem, ends[0], ends[1], sign)
        locations.append({"mesh": mesh.intervals, "energy": energy})
        if (
            abs(locations[-1]["energy"] - locations[-2]["energy"])
            <= view.options.stability_locate_tol
        ):
            break
    return locations[-1]["energy"], {**data, "mesh": mesh.to_dict(), "locations": locations}


def _bisect_segment(view, problem, left: Mode, right: Mode, left_sign):
    """Bisect the segment between two modes in (w, E) for the determinant's sign change,
    each point solved by pseudo-arclength on the hyperplane through it normal to the
    segment (robust next to a fold, where fixed-energy solves can change branch)."""
    start, end = (np.r_[m.unknowns, m.energy] for m in (left, right))
    chord = end - start
    tangent = chord / np.linalg.norm(chord)
    low, high, estimate = 0.0, 1.0, 0.5 * (left.energy + right.energy)
    while (high - low) * abs(chord[-1]) > view.options.locate_tol:
        middle = 0.5 * (low + high)
        anchor = start + middle * chord
        P = view.nlp_params(problem, anchor[-1])
        box = duration_box(problem, anchor[:-1])
        solved = problem.newton(anchor[:-1], P, box, arclength=(tangent, anchor))
        w, energy, stats = solved.unknowns, solved.energy, solved.stats
        if not stats.feasible:
            break
        estimate = energy
        if problem.jacobian_sign(w, view.nlp_params(problem, energy))[0] == left_sign:
            low = middle
        else:
            high = middle
    width = (high - low) * abs(chord[-1])
    return float(estimate), {"method": "bisection along the segment", "bracket_width": width}


def _regula_falsi(view, problem, left, right, left_sign):
    """Locate the determinant's zero between two solutions (energy, w) of the branch on
    `problem`'s mesh: Illinois regula falsi on sign * |det| (scaled by the left one's),
    each iterate solved by marching from one end of the bracket. Next to the zero Newton
    fails (the Jacobian is singular there); the last estimate is returned."""
    (a, w_a), (b, w_b) = left, right
    reference = problem.jacobian_sign(w_a, view.nlp_params(problem, a))[1]

    def march(energy, w_from, energy_from, chord):
        """Solve at `energy` from (w_from, energy_from) along `chord` in 1, else 4 steps."""
        for substeps in (1, 4):
            w, reached = w_from, energy_from
            for k in range(1, substeps + 1):
                target = energy_from + (energy - energy_from) * k / substeps
                seed = w + chord * (target - reached)
                P = view.nlp_params(problem, target)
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
                sign, logdet = problem.jacobian_sign(w, view.nlp_params(problem, energy))
                return sign * math.exp(min(logdet - reference, 700.0)), w
        return None, None

    f_a = float(left_sign)
    f_b, _ = determinant(b, [(b, w_b), (a, w_a)])
    estimate, side = 0.5 * (a + b), 0
    for _ in range(60):
        if f_b is None or abs(b - a) <= view.options.locate_tol or f_a == f_b:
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

    def before_accept(self, view, candidate):
        modes = view.modes
        if not view.state.arclength or len(modes) < 2:
            return Detection()
        before = modes[-1].energy - modes[-2].energy
        after = candidate.energy - modes[-1].energy
        if before * after >= 0:
            return Detection()
        energy = _fold_energy(modes[-2], modes[-1], candidate)
        data = {"method": "parabola through three modes"}
        return Detection.of([Found(PointKind.FOLD, energy, data, tuple(modes[-2:]))])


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

    def accepted(self, view, mode, sign):
        sides = view.state.sides
        side = _equilibrium_side(mode, view.report.equilibrium)
        points = []
        if sides and side * sides[-1] < 0:
            points = self._locate(view, view.modes[-2], mode)
        return Detection.of(points, sides=(*sides, side))

    def _locate(self, view, left: Mode, right: Mode) -> list[Found]:
        problem = view.problem(left.mesh, BrakeKind.THROUGH_EQUILIBRIUM)
        closer = left.verification.potential_gap < right.verification.potential_gap
        seed_from = left if closer else right
        w0 = problem.seed(
            seed_from.collocation_sample,
            seed_from.period,
            view.report.equilibrium,
            seed_from.energy,
        )
        _, durations, _ = problem.unpack(w0)
        total = float(np.sum(durations))
        low, high = sorted((left.energy, right.energy))
        margin = high - low
        P = view.nlp_params(problem, seed_from.energy)
        w, stats = problem.solve(w0, P, (0.02 * total, 0.98 * total), (low - margin, high + margin))
        if not stats.feasible:
            return []
        grids, _, energy = problem.unpack(w)
        miss = np.linalg.norm(grids[0][: view.system.n, -1] - view.report.equilibrium)
        if miss <= 1e-8 and low - margin < energy < high + margin:
            data = {"method": "two-phase problem, energy free", "miss": float(miss)}
            return [Found(PointKind.EQUILIBRIUM_CROSSING, float(energy), data, (left, right))]
        return []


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


def stability_signature(multipliers, event_tol: float = EVENT_TOL) -> dict:
    """How many nontrivial multipliers of each event's kind (`_of_kind`) lie off the unit
    circle, |mu| > 1 + event_tol."""
    return {
        kind: int(np.sum(np.abs(mu) > 1.0 + event_tol))
        for kind, mu in _of_kind(multipliers).items()
    }


def excursion(multipliers, kind: PointKind, count: int) -> float:
    """How far off the unit circle the `count`-th largest multiplier of `kind` is: |mu| - 1
    (0 if there are fewer), the one that takes `count` multipliers of `kind` off it."""
    modulus = np.sort(np.abs(_of_kind(multipliers)[kind]))[::-1]
    return float(max(modulus[count - 1] - 1.0, 0.0)) if modulus.size >= count else 0.0


class StabilityEvents(Detector):
    """Changes of the Floquet multipliers between consecutive modes: a pair through +1
    that the brake determinant did not see (STABILITY_CHANGE: orbits that are not brake
    orbits bifurcate there), a pair through -1 (PERIOD_DOUBLING), a complex quadruplet
    leaving or joining the unit circle (KREIN_COLLISION, n >= 3). A step whose ends have
    a multiplier within near_critical of +-1 or of another pair is sampled at substeps
    energies, so that an excursion off the circle and back within one step is seen. Each
    change is located by bisection in energy to stability_locate_tol, on meshes doubled
    until the location moves less than that, and kept only if the variational
    integration (independent of the collocation) sees the change between the samples
    where it was seen. Locating costs solves on fine meshes: once the time spent exceeds
    locate_budget plus the trace's own solve and verify time, further events are
    recorded at their bracket, marked as not located. Each event's `data` says how far
    off the circle the multiplier it concerns gets (`excursion`, the largest |mu| - 1
    over the stretch off it) and whether that is `marginal` (below marginal_tol = marginal_ratio
    x event_tol: an excursion that barely crosses the event threshold is seen or not
    depending on the samples). A stability change that is a branch point's pair at +1
    (`_at_branch_point`) is dropped."""

    def __init__(self):
        self.spent = 0.0  # s spent locating in this run

    def accepted(self, view, mode, sign):
        modes = view.modes
        if len(modes) < 2 or mode.multipliers is None or modes[-2].multipliers is None:
            return Detection()
        if view.state.arclength:
            return Detection()  # near a fold E is no coordinate along the family: not located
        left, tol = modes[-2], view.options.event_tol
        samples = _samples(view, left, mode)
        found = []
        for start, end, kind, counts in _changes(samples, tol):
            low, high = sorted((start, end))
            if _recorded_within([*view.special_points, *found], kind, low, high, view.options):
                continue  # one event of a kind per bracket
            located = self._locate(view, left, mode, start, end, kind)
            if located is not None:
                energy, data = located
                data["counts"] = counts  # of `kind` off the circle before, after (trace order)
                data["excursion"] = max(excursion(mu, kind, max(counts)) for _, mu in samples)
                data["step"] = [len(modes) - 2, len(modes) - 1]  # indices of its step's ends
                found.append(Found(kind, energy, data, (left, mode)))
        return Detection.of(found)

    def _locate(self, view, left: Mode, right: Mode, start, end, kind):
        """(energy, data) of a change seen in [start, end] (J), located if the budget
        allows (marked not located at its bracket if not, or if the location fails);
        None if the independent integration does not confirm it."""
        bracket = {"bracket": [start, end]}
        spendable = view.options.locate_budget + view.timings["solve"] + view.timings["verify"]
        if self.spent > spendable:
            return 0.5 * (start + end), {
                "method": "not located (the trace's location budget is spent)",
                **bracket,
            }
        started = time.perf_counter()
        try:
            return _locate_stability_change(view, left, right, start, end, kind)
        except (SolveError, ValueError) as error:  # seen between two modes, not resolved
            return 0.5 * (start + end), {"method": f"not located ({error})", **bracket}
        finally:
            self.spent += time.perf_counter() - started

    def finish(self, view, stop):
        """Each event's `excursion` (|mu| - 1 of the multiplier it concerns, the largest
        over its step's samples and the modes beyond it while the count off the circle
        stays) and `marginal` (excursion below marginal_tol: such an event comes and goes
        with the mesh and the step); then the stability changes at branch points dropped."""
        modes, options = view.modes, view.options
        points = [_with_excursion(point, modes, options) for point in view.special_points]
        return tuple(p for p in points if not _at_branch_point(modes, points, p, options))


def _with_excursion(point: SpecialPoint, modes, options) -> SpecialPoint:
    """A stability event with its `excursion` over the modes beyond its step while the
    count off the circle stays, and `marginal`; any other point as it is."""
    if "counts" not in point.data:
        return point
    data = dict(point.data)
    (before, after), (left, right) = data["counts"], data["step"]
    side, count, index = (1, after, right) if after > before else (-1, before, left)
    while 0 <= index < len(modes) and modes[index].multipliers is not None:
        multipliers = modes[index].multipliers
        if stability_signature(multipliers, options.event_tol)[point.kind] < count:
            break
        data["excursion"] = max(data["excursion"], excursion(multipliers, point.kind, count))
        index += side
    data["marginal"] = data["excursion"] < options.marginal_tol
    return SpecialPoint(point.kind, point.energy, point.index, data)


def _finer_mesh(left: Mode, right: Mode):
    """The mesh of the two modes with more intervals (the step's, for its samples)."""
    return left.mesh if left.mesh.intervals >= right.mesh.intervals else right.mesh


def _samples(view, left: Mode, right: Mode) -> list:
    """[(E, multipliers)] along the step from `left` to `right`: its two ends, and in a
    watched step (one end near a collision) `substeps` samples refined around the
    closest approaches."""
    samples = [(left.energy, left.multipliers), (right.energy, right.multipliers)]
    near = view.options.near_critical
    if (
        min(_critical_distance(left.multipliers, near), _critical_distance(right.multipliers, near))
        >= near
    ):
        return samples
    mesh = _finer_mesh(left, right)
    inner = np.linspace(left.energy, right.energy, view.options.substeps + 1)[1:-1]
    return _closest_approaches(
        view, left, right, mesh, _sampled(view, left, right, mesh, samples, inner)
    )


def _changes(samples, event_tol: float) -> list[tuple[float, float, PointKind, list[int]]]:
    """(start, end, kind, [count before, count after]) of every change of the
    multipliers' signature between consecutive `samples` [(E, multipliers)]."""
    found = []
    for (a, mu_a), (b, mu_b) in itertools.pairwise(samples):
        before = stability_signature(mu_a, event_tol)
        after = stability_signature(mu_b, event_tol)
        found += [
            (a, b, kind, [before[kind], after[kind]])
            for kind in before
            if before[kind] != after[kind]
        ]
    return found


def _sampled(view, left: Mode, right: Mode, mesh, samples, energies) -> list:
    """`samples` [(E, multipliers)] with the solutions between `left` and `right` at
    `energies` (J) added (those that do not solve left out), sorted along the step."""
    samples = list(samples)
    for energy in energies:
        try:
            problem, w, P, _ = solution_between(view.system, left, right, energy, mesh)
        except SolveError:
            continue
        samples.append((energy, multipliers_of_transfer(problem.half_period_transfer(w, P))))
    return sorted(
        samples, key=lambda sample: (sample[0] - left.energy) / (right.energy - left.energy)
    )


def _closest_approaches(view, left: Mode, right: Mode, mesh, samples) -> list:
    """`samples` refined `refine_levels` times around every local minimum of the
    distance to a collision (`_critical_distance`) below `near_critical`: both
    neighbouring intervals whose ends have the same stability signature are bisected, so
    that an excursion off the circle (and back) much narrower than the sampling is seen
    whatever the step."""
    options = view.options
    near, tol = options.near_critical, options.event_tol
    for _ in range(options.refine_levels):
        distance = [_critical_distance(mu, near) for _, mu in samples]
        middles = set()
        for i in range(len(samples)):
            lower = distance[i] <= min(
                distance[max(i - 1, 0)], distance[min(i + 1, len(samples) - 1)]
            )
            if not (lower and distance[i] < near):
                continue
            for j in (i - 1, i):
                if 0 <= j < len(samples) - 1 and stability_signature(
                    samples[j][1], tol
                ) == stability_signature(samples[j + 1][1], tol):
                    middles.add(0.5 * (samples[j][0] + samples[j + 1][0]))
        if not middles:
            break
        samples = _sampled(view, left, right, mesh, samples, sorted(middles))
    return samples


def _critical_distance(multipliers, near_critical: float) -> float:
    """The distance of the nontrivial multipliers from +1, from -1 and, among those within
    `near_critical` of the unit circle, from the multipliers of other pairs: where it
    vanishes, stability can change. (Multipliers far off the circle take no part in a
    collision on it: the reciprocals of a strongly unstable orbit's multipliers, all
    near 0, would otherwise keep every step watched.)"""
    mu = nontrivial(multipliers)
    if not mu.size:
        return math.inf
    closest = float(min(np.min(np.abs(mu - 1.0)), np.min(np.abs(mu + 1.0))))
    mu = mu[np.abs(np.abs(mu) - 1.0) < near_critical]
    distances = np.abs(mu[:, None] - mu[None, :])
    others = ~np.isclose(mu[:, None], np.conj(mu)[None, :]) & ~np.eye(mu.size, dtype=bool)
    return min(closest, float(np.min(distances[others]))) if np.any(others) else closest


def _recorded_within(points, kind, low: float, high: float, options) -> bool:
    """A point of `kind` among `points` within [low, high] J (to locate_tol)."""
    tol = options.locate_tol
    return any(point.kind is kind and low - tol <= point.energy <= high + tol for point in points)


def _at_branch_point(modes, points, point, options) -> bool:
    """A STABILITY_CHANGE that is a branch point's own pair at +1: a branch point among
    `points` within coincide_tol J of it, or within one step of it on the side where the
    pair is on the circle (the pair needs some way from +1 before |mu| exceeds 1 +
    event_tol), or on either side if the change is marginal (rounding splits the double
    +1 of a branch point, so its pair can show a small |mu| - 1 on either side). A
    clear change with the branch point on its other side, further than coincide_tol, is
    one of its own: the pair that leaves at a branch point and comes back later on is a
    stability change where it comes back."""
    if point.kind is not PointKind.STABILITY_CHANGE or "counts" not in point.data:
        return False
    (before, after), (left, right) = point.data["counts"], point.data["step"]
    ends = [modes[i].energy for i in (left, right)]
    towards = np.sign(ends[1] - ends[0]) * (-1 if after > before else 1)  # the on side, in E
    reach = abs(ends[1] - ends[0]) + options.locate_tol
    branch_points = [p.energy for p in points if p.kind is PointKind.BRANCH_POINT]
    return any(
        abs(energy - point.energy) <= options.coincide_tol
        or (
            abs(energy - point.energy) <= reach
            and (point.data["marginal"] or (energy - point.energy) * towards >= 0)
        )
        for energy in branch_points
    )


def _locate_stability_change(view, left: Mode, right: Mode, start, end, kind):
    """(energy, data) of the change of `kind` in [start, end] (J) between two modes, or
    None if the independent integration does not confirm it. On each finer mesh the
    search starts from a bracket of +-1e-3 J around the last location ([start, end] if
    the change is not inside it)."""
    mesh = _finer_mesh(left, right)
    ends = _bisect_stability(view, left, right, start, end, kind, mesh)
    locations = [{"mesh": mesh.intervals, "energy": 0.5 * (ends[0][0] + ends[1][0])}]
    while 2 * mesh.intervals <= view.options.locate_max_intervals:
        mesh, estimate = mesh.with_intervals(2 * mesh.intervals), locations[-1]["energy"]
        low, high = sorted((start, end))
        narrow = (max(estimate - 1e-3, low), min(estimate + 1e-3, high))
        try:
            ends = _bisect_stability(view, left, right, *narrow, kind, mesh)
        except ValueError:  # not inside the narrow bracket on this mesh: the whole bracket
            ends = _bisect_stability(view, left, right, start, end, kind, mesh)
        locations.append({"mesh": mesh.intervals, "energy": 0.5 * (ends[0][0] + ends[1][0])})
        if (
            abs(locations[-1]["energy"] - locations[-2]["energy"])
            <= view.options.stability_locate_tol
        ):
            break
    confirmed = _independent_counts(view, left, right, (start, end), kind)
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


def _independent_counts(view, left: Mode, right: Mode, energies, kind) -> list[int]:
    """How many multipliers of `kind` the variational integration (independent of the
    collocation) puts off the unit circle at `energies` (J) between `left` and `right`.
    Taken where the change was seen, not at the located bracket: there the pair is
    within 2 event_tol of a double multiplier, whose computed value is sensitive to the
    integration's error, and the two sides may not be told apart (a real event would be
    dropped, on one of two mirror-image families and not the other)."""
    mesh = _finer_mesh(left, right)
    counts = []
    for energy in energies:
        stored = [m for m in (left, right) if m.energy == energy]
        if stored:
            q0, period = stored[0].q0, stored[0].period
        else:
            problem, w, _, _ = solution_between(view.system, left, right, energy, mesh)
            q0, period = problem.layout.q0(w), problem.layout.period(w)
        multipliers = floquet_multipliers(view.system, q0, period, view.params)
        counts.append(stability_signature(multipliers, view.options.event_tol)[kind])
    return counts


def _bisect_stability(view, left: Mode, right: Mode, start, end, kind, mesh):
    """The ends ((E, multipliers, q0, T), twice) of a bracket narrower than
    stability_locate_tol J, on `mesh` and between the stored modes `left` and `right`,
    across which the count of multipliers of `kind` off the unit circle changes, searched
    in [start, end] (J); ValueError if the count is the same at both ends. Each midpoint
    is solved by Newton from the average of the bracket's ends."""
    problem = None
    ends = []
    for energy in (start, end):
        problem, w, _, _ = solution_between(view.system, left, right, energy, mesh)
        ends.append((energy, w))
    (a, w_a), (b, w_b) = ends

    def signature(energy, w):
        P = view.nlp_params(problem, energy)
        multipliers = multipliers_of_transfer(problem.half_period_transfer(w, P))
        return stability_signature(multipliers, view.options.event_tol)[kind], multipliers

    (count, mu_a), (other, mu_b) = signature(a, w_a), signature(b, w_b)
    if other == count:
        raise ValueError("no change of the multipliers inside the bracket")
    while abs(b - a) > view.options.stability_locate_tol:
        middle, seed = 0.5 * (a + b), 0.5 * (w_a + w_b)
        P = view.nlp_params(problem, middle)  # chord steps on the last midpoint's Jacobian
        solved = problem.newton(seed, P, duration_box(problem, seed), reuse=True)
        w, stats = solved.unknowns, solved.stats
        if not stats.feasible:  # the average is too far: solve between the stored modes
            _, w, _, _ = solution_between(view.system, left, right, middle, mesh)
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
