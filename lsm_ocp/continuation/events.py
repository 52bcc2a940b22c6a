"""Special points of a family, found along the trace by event detectors.

Every detector has the same small interface (`Detector`): `before_accept(view,
candidate)` sees a verified candidate before it joins the family, `accepted(view, mode,
sign)` sees it after (with the sign of its fixed-energy Jacobian's determinant on the
continuation's mesh), and `finish(view, stop)` decides what only the end of the trace
shows. Each hook reads a `TraceView` and returns a `Detection`: the points found and
the changes to the detector's own fields of the `ContinuationState` (what it must
remember across a resume); `finish` returns the family's special points revised, or
None. A new event is one new class here or beside it (`watch`: stability events and
folds from test functions), listed in `detectors`. Tolerances and thresholds are the
trace's `ContinuationOptions`.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import SolveError
from ..numerics import roots
from ..numerics.roots import Point
from ..numerics.shooting import brake_jacobian_determinant
from ..orbit.brake import BrakeKind
from ..orbit.mode import Mode
from ..orbit.problem import duration_box
from .family import PointKind, solution_between
from .options import ContinuationOptions
from .view import Detection, Detector, Found
from .watch import StabilityEvents

__all__ = [
    "EVENT_TOL",
    "BranchPoints",
    "Detector",
    "EquilibriumCrossings",
    "StabilityEvents",
    "detectors",
]

EVENT_TOL = ContinuationOptions.event_tol  # the default |mu| - 1 off the unit circle


def detectors(report, n: int) -> tuple[Detector, ...]:
    """The detectors of a trace of a system with `n` degrees of freedom and analysis
    `report`: branch points, and stability events and folds (`watch`) always, modes
    through the equilibrium on 2-DoF systems without the Rosenberg symmetry (the branch points come
    first: a stability change is one without a branch point)."""
    found = [BranchPoints(), StabilityEvents()]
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
        energy, spent = _regula_falsi(view, problem, ends[0], ends[1], sign)
        data = {**data, "solves": data.get("solves", 0) + spent["solves"] + 2}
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
    `problem`'s mesh: `roots.regula_falsi` in energy to locate_tol J on sign * |det|
    (scaled by the left one's), each iterate solved by marching from the nearer end of
    the bracket, else from the other. Next to the zero Newton fails (the Jacobian is
    singular there): the iterate it failed at is returned."""
    (a, w_a), (b, w_b) = left, right
    reference = problem.jacobian_sign(w_a, view.nlp_params(problem, a))[1]
    solves = [0]  # corrector solves spent

    def march(energy, w_from, energy_from, chord):
        """Solve at `energy` from (w_from, energy_from) along `chord` in 1, else 4 steps."""
        for substeps in (1, 4):
            w, reached = w_from, energy_from
            for k in range(1, substeps + 1):
                target = energy_from + (energy - energy_from) * k / substeps
                seed = w + chord * (target - reached)
                P = view.nlp_params(problem, target)
                solved = problem.newton(seed, P, duration_box(problem, seed), reuse=True)
                solves[0] += 1
                w, stats = solved.unknowns, solved.stats
                if not stats.feasible:
                    break
                reached = target
            else:
                return w
        return None

    def determinant(energy, low, high):
        """The Point at `energy` (its value sign * |det| / |det at a|, its sample w)."""
        chord = (high.sample - low.sample) / (high.x - low.x)
        for end in sorted((low, high), key=lambda end: abs(end.x - energy)):
            w = march(energy, end.sample, end.x, chord)
            if w is not None:
                sign, logdet = problem.jacobian_sign(w, view.nlp_params(problem, energy))
                return Point(energy, sign * math.exp(min(logdet - reference, 700.0)), w)
        return None

    start = Point(a, float(left_sign), w_a)
    end = determinant(b, Point(b, math.nan, w_b), start)  # marched from b itself first
    estimate, width = 0.5 * (a + b), abs(b - a)
    if end is not None:
        found = roots.regula_falsi(determinant, start, end, view.options.locate_tol)
        if found.failed is not None:
            estimate = found.failed
        elif found.last is not None:
            estimate = found.last.x
        width = found.high.x - found.low.x
    data = dict(method="regula falsi on the condensed determinant", mesh=problem.mesh.to_dict())
    return float(estimate), {**data, "bracket_width": width, "solves": solves[0]}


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
