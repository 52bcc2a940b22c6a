"""Stability events and folds from test functions, at every accepted point.

Each accepted mode's test functions (`stability.event_functions`: signed distances of
its lambdas = mu + 1/mu from 2, from -2 and from each other) come from the multipliers
the trace already has; their slopes along the family from one more linearisation, a
step of `SLOPE_STEP` along the family's unit tangent; the fold function is the
tangent's energy component dE/ds. A step from mode a to mode b is parametrised by the
coordinate sigma along its chord (0 at a, 1 at b); every solution on it is a corrector
solve on the plane normal to the chord, under natural and pseudo-arclength steps alike,
past folds too.

- A sign change of a test function between two solutions is an event (of the collision
  function: a Krein collision where the count of multipliers off the circle changes,
  else two real pairs meeting off it, no event). It is located by Illinois regula
  falsi in sigma to stability_locate_tol J, each iterate one corrector solve from the
  nearer end; then located again on doubled meshes (from a bracket of +-1e-3 J around
  the last location) until it moves less than that; and kept only if the variational
  integration (independent of the collocation) sees the sign change too, once per event.
- Without a sign change, two crossings may hide inside only where |g| has a minimum
  inside the step. The cubic Hermite interpolant of the values and slopes at the two
  ends (exact for cubics, its error falling as the fourth power of the length) shows
  it: where the interpolant has an inside minimum below DIP_RATIO times the smaller
  end, the step is checked there (one corrector solve, with its own values and
  slopes), which splits it; the parts are checked the same way, at most watch_checks
  solves per step. Each check lands nearer the minimum, as a Newton step on g' would,
  until the minimum is seen to stay off zero or a sign change brackets two crossings.
  Where the checks run out with a doubt left, the step is recorded as an unresolved event: a
  `SpecialPoint` of the suspected kind with data {"unresolved": True, "bracket": [E, E]},
  listed as such by `Family.summary`.
- A sign change of dE/ds is a fold, located the same way (the energy at the turn).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np

from ..errors import SolveError
from ..numerics import roots
from ..numerics.roots import Point
from ..numerics.shooting import brake_jacobian_determinant
from ..orbit.brake import BrakeKind
from ..orbit.problem import duration_box
from ..orbit.stability import (
    event_functions,
    multipliers_of_transfer,
    nontrivial,
    off_circle,
    real_lambda_count,
    watched_distances,
)
from ..orbit.verify import floquet_multipliers
from .family import PointKind, SpecialPoint, solution_between, unknowns_on
from .stepping import arclength_tangent, on_plane
from .view import Detection, Detector, Found

__all__ = ["SLOPE_STEP", "StabilityEvents", "event_counts"]

SLOPE_STEP = 1e-6  # finite-difference step of the slopes, relative to max(1, |z|)
FOLD = 3  # index of the fold function among a sample's values
KINDS = (PointKind.STABILITY_CHANGE, PointKind.PERIOD_DOUBLING, PointKind.KREIN_COLLISION)
SETTLE_BRACKET = 1e-3  # J either side of a location, searched on the next finer mesh
BRAKE_CHECK = 1e-5  # J either side of a pair through +1 where the brake determinant is read
SLOPE_RATIO = 4.0  # slopes where a distance is within this times its change of zero
DIP_RATIO = 0.25  # an inside minimum of the interpolant this far below the ends: checked


@dataclass(frozen=True)
class Sample:
    """A solution on a step: its chord coordinate `sigma`, z = (w, E), multipliers (2n,),
    `values` (4,) = the three test functions and dE/ds, `watched` the distances of
    `stability.watched_distances` (their `kinds`) and `slopes` their d / d sigma (nan
    where not computed)."""

    sigma: float
    z: np.ndarray
    multipliers: np.ndarray
    values: np.ndarray
    watched: np.ndarray
    kinds: tuple
    slopes: np.ndarray

    @property
    def energy(self) -> float:
        return float(self.z[-1])


@dataclass(frozen=True)
class Chord:
    """The straight line from z_a to z_b (both (w, E)) on one problem's mesh."""

    problem: object
    start: np.ndarray
    vector: np.ndarray

    def point(self, sigma: float) -> np.ndarray:
        return self.start + sigma * self.vector

    def sigma(self, z) -> float:
        return float((z - self.start) @ self.vector / (self.vector @ self.vector))


def event_counts(multipliers) -> dict:
    """{kind: how many multipliers off the unit circle through that kind} (`off_circle`)."""
    return dict(zip(KINDS, off_circle(multipliers), strict=True))


class StabilityEvents(Detector):
    """Stability changes (a pair through +1 the brake determinant does not see: orbits
    that are not brake orbits bifurcate there), period doublings (-1), Krein collisions
    (a complex quadruplet leaving or joining the circle) and folds, from the test
    functions at every accepted point (module docstring). Each event's `data` holds the
    counts off the circle before and after (trace order), its step's indices, the solves
    spent locating it, and (`finish`) its `excursion`, the largest |mu| - 1 of the
    multipliers it concerns over the stretch off the circle, and `marginal`, whether
    that is below marginal_tol (such an event may come and go with the mesh). A
    stability change that is a branch point's pair at +1 is dropped (`finish`)."""

    def __init__(self):
        self.spent = 0  # corrector solves spent locating in the current step
        self.samples: dict = {}  # the Sample of an accepted mode, by `_key`
        self.integrated: dict = {}  # variational multipliers of a solution, by its z

    def accepted(self, view, mode, sign):
        modes = view.modes
        if len(modes) < 2 or mode.multipliers is None or modes[-2].multipliers is None:
            return Detection()
        left = modes[-2]
        if left.kind != mode.kind or mode.kind is BrakeKind.THROUGH_EQUILIBRIUM:
            return Detection()
        mesh = left.mesh if left.mesh.intervals >= mode.mesh.intervals else mode.mesh
        problem = view.problem(mesh, mode.kind)
        try:
            chord, samples = _step_samples(view, problem, left, mode, self.samples)
        except SolveError:
            return Detection()
        samples, doubtful = _checked(view, chord, samples)
        found = self._events(view, chord, samples, (left, mode))
        return Detection.of([*found, *doubtful_points(view, doubtful, (left, mode))])

    def _events(self, view, chord, samples, between) -> list[Found]:
        """The located events and folds across consecutive `samples` (one step: its
        location budget starts here)."""
        found, self.spent = [], 0
        index = len(view.modes) - 1
        for low, high in itertools.pairwise(samples):
            for slot, kind in _changes(low, high):
                located = self._locate(view, chord, low, high, slot, kind, between)
                if located is None:
                    continue
                energy, data, ends = located
                data["step"] = [index - 1, index]
                if kind is PointKind.STABILITY_CHANGE and _brake_determinant_changes(
                    view, chord, ends, energy
                ):
                    kind, data["found_by"] = PointKind.BRANCH_POINT, "test function"
                    data["method"] += "; the shooting determinant changes sign across it"
                found.append(Found(kind, energy, data, between))
        return found

    def _locate(self, view, chord, low, high, slot, kind, between):
        """(energy, data, ends) of the event of `kind` (test function `slot`) between two
        samples, `ends` the two samples on the chord that bracket it; at the bracket,
        marked not located (`ends` None), once the step's locations have spent more
        than locate_budget corrector solves, or where a solve failed; None if the
        variational integration does not confirm it."""
        bracket = [low.energy, high.energy]
        counts = [event_counts(s.multipliers).get(kind) for s in (low, high)]
        if self.spent > view.options.locate_budget:
            method = "not located (the step's location budget is spent)"
            return (
                0.5 * sum(bracket),
                {"method": method, "bracket": bracket, "counts": counts},
                None,
            )
        try:
            return _located(view, chord, (low, high), slot, kind, counts, between, self)
        except SolveError as error:
            data = {"method": f"not located ({error})", "bracket": bracket, "counts": counts}
            return 0.5 * sum(bracket), data, None

    def finish(self, view, stop):
        """Each event's `excursion` and `marginal`; the stability changes at branch
        points dropped, and a branch point found by its pair through +1 where the brake
        determinant found it too, and a pair through +1 at a fold (the fold's own: at a
        turn of the energy a pair passes +1, and the brake determinant changes sign)."""
        modes, options = view.modes, view.options
        points = [_with_excursion(point, modes, options) for point in view.special_points]
        return tuple(
            p
            for p in points
            if not _at_branch_point(modes, points, p, options)
            and not _found_twice(modes, points, p, options)
            and not _at_fold(points, p, options)
        )


# -- samples -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Local:
    """What a solution z = (w, E) shows alone (the chord's orientation aside): its
    multipliers, the three test functions, the watched distances, its unit tangent (or
    None) and the watched distances' derivatives per unit length along it (or None)."""

    multipliers: np.ndarray
    values: np.ndarray
    watched: np.ndarray
    tangent: np.ndarray | None
    per_length: np.ndarray | None

    @property
    def kinds(self) -> tuple:
        """The event kind of each watched distance (`stability.watched_distances`)."""
        real = real_lambda_count(self.multipliers)
        return (
            (PointKind.STABILITY_CHANGE,) * real
            + (PointKind.PERIOD_DOUBLING,) * real
            + (PointKind.KREIN_COLLISION,) * (self.watched.size - 2 * real)
        )


def _local(view, problem, z, slopes=True, tangent=True, known=(None, None)) -> Local:
    """The `Local` of the solution z on `problem`'s mesh; `known` = (multipliers, dw/dE)
    where the trace has them (an accepted mode's own, on its own mesh), else None each;
    the tangent with `tangent` or `slopes`, the derivatives with `slopes`
    (`_with_slopes`)."""
    w, energy = z[:-1], z[-1]
    multipliers, response = known
    if multipliers is None:
        P = view.nlp_params(problem, energy)
        multipliers = multipliers_of_transfer(problem.half_period_transfer(w, P, keep=True))
    values = np.asarray(event_functions(multipliers), dtype=float)
    local = Local(multipliers, values, watched_distances(multipliers), None, None)
    if not (slopes or tangent):
        return local
    if response is None:
        unit = arclength_tangent(view, problem, w, energy, np.r_[np.zeros(w.size), 1.0])
    else:
        unit = np.r_[response, 1.0] / np.linalg.norm(np.r_[response, 1.0])
    local = replace(local, tangent=unit)
    return _with_slopes(view, problem, z, local) if slopes else local


def _with_slopes(view, problem, z, local: Local) -> Local:
    """`local` (with its tangent) with the watched distances' derivatives per unit length
    along the tangent, by one linearisation at z + h t (h = SLOPE_STEP max(1, |z|))."""
    if local.per_length is not None:
        return local
    h = SLOPE_STEP * max(1.0, float(np.linalg.norm(z)))
    moved = z + h * local.tangent
    shifted = multipliers_of_transfer(
        problem.half_period_transfer(moved[:-1], view.nlp_params(problem, moved[-1]))
    )
    moved_watched = watched_distances(shifted)
    if moved_watched.size != local.watched.size:  # an event within h: no slopes
        return local
    return replace(local, per_length=(moved_watched - local.watched) / h)


def _near_zero(first: Local, second: Local, options) -> bool:
    """Could a watched distance reach zero inside the step between two solutions? Only
    where it is, at an end, within SLOPE_RATIO times its change across the step (plus
    event_tol^2) of zero: a smooth distance whose values at both ends are far from
    zero compared with its change between them does not dip to zero in between, and its
    slopes are then not computed."""
    if first.watched.size != second.watched.size:
        return True
    change = np.abs(second.watched - first.watched)
    nearest = np.minimum(np.abs(first.watched), np.abs(second.watched))
    return bool(np.any(nearest < SLOPE_RATIO * change + options.event_tol**2))


def _on_chord(local: Local, chord: Chord, z) -> Sample:
    """The Sample of a solution's `Local` on `chord`: dE/ds and the slopes in sigma with
    the tangent oriented along the chord (nan where not computed)."""
    values, slopes = np.r_[local.values, np.nan], np.full(local.watched.size, np.nan)
    if local.tangent is not None:
        along = local.tangent @ chord.vector
        orientation = 1.0 if along >= 0 else -1.0
        values[FOLD] = orientation * local.tangent[-1]
        if local.per_length is not None and along != 0:
            sigma_per_length = abs(along) / (chord.vector @ chord.vector)
            slopes = orientation * local.per_length / sigma_per_length
    return Sample(chord.sigma(z), z, local.multipliers, values, local.watched, local.kinds, slopes)


def _key(mode, problem) -> tuple:
    return (problem.mesh.intervals, problem.kind, float(mode.energy), mode.unknowns.tobytes())


def _step_samples(view, problem, left, right, cache: dict):
    """(Chord, [Sample at a, Sample at b]) of the step from mode `left` to `right` on
    `problem`'s mesh (a mode from a coarser mesh is corrected onto it first); each
    mode's `Local` is computed once (`cache`; from the mode's own multipliers and dw/dE
    on its own mesh), its slopes where the step needs them (`_near_zero`)."""
    ends = [_on_mesh(view, problem, m) for m in (left, right)]
    chord = Chord(problem, ends[0], ends[1] - ends[0])
    keys = [_key(mode, problem) for mode in (left, right)]
    if len(cache) > 64:
        cache.clear()
    indices = (len(view.modes) - 2, len(view.modes) - 1)
    for mode, index, key, z in zip((left, right), indices, keys, ends, strict=True):
        if key not in cache:
            own = mode.mesh == problem.mesh and mode.kind == problem.kind
            known = (mode.multipliers, view.tangents.get(index)) if own else (None, None)
            cache[key] = _local(view, problem, z, slopes=False, known=known)
    if _near_zero(cache[keys[0]], cache[keys[1]], view.options):
        for key, z in zip(keys, ends, strict=True):
            cache[key] = _with_slopes(view, problem, z, cache[key])
    return chord, [_on_chord(cache[key], chord, z) for key, z in zip(keys, ends, strict=True)]


def _on_mesh(view, problem, mode) -> np.ndarray:
    """(w, E) of `mode` on `problem`'s mesh: its own unknowns, or resampled and corrected."""
    w = unknowns_on(problem, view.report, mode)
    if mode.mesh != problem.mesh:
        P = view.nlp_params(problem, mode.energy)
        w, stats = problem.correct(w, P, duration_box(problem, w))
        if not stats.feasible:
            raise SolveError(f"the mode at {mode.energy:.9g} J does not solve on the finer mesh")
    return np.r_[w, mode.energy]


def _sample(view, chord: Chord, z, **detail) -> Sample:
    """The Sample of the solution z on `chord` (`_local` with `detail`, `_on_chord`)."""
    return _on_chord(_local(view, chord.problem, z, **detail), chord, z)


def _solution_at(view, chord: Chord, sigma: float, near: Sample) -> np.ndarray | None:
    """The solution z = (w, E) on the plane normal to the chord at `sigma`, Newton from
    the `near` sample moved along the chord; None where Newton fails."""
    normal = chord.vector / np.linalg.norm(chord.vector)
    seed = near.z + (sigma - near.sigma) * chord.vector
    return on_plane(view, chord.problem, seed, normal, chord.point(sigma))


def _solved_at(view, chord: Chord, sigma: float, near: Sample, **detail) -> Sample | None:
    """The Sample (`_sample`, with `detail`) of `_solution_at`, or None."""
    z = _solution_at(view, chord, sigma, near)
    return None if z is None else _sample(view, chord, z, **detail)


# -- hidden crossings ----------------------------------------------------------------------


def _may_hide(low: Sample, high: Sample, slot: int, options) -> float | None:
    """The sigma at which to check for two zeros of watched distance `slot` hidden
    between two samples where it has one sign, or None: where the cubic Hermite
    interpolant of its values and slopes has an inside minimum (of |g|) below DIP_RATIO
    times the smaller end less event_tol^2, the minimum's sigma. (The multipliers move
    as the square root of the distances: a dip that stays within event_tol^2 of zero
    hides at most an excursion of |mu| - 1 below event_tol, a tenth of marginal_tol.)
    An interval narrower than stability_locate_tol J hides nothing that could be
    located."""
    g0, g1 = low.watched[slot], high.watched[slot]
    length = high.sigma - low.sigma
    d0, d1 = low.slopes[slot] * length, high.slopes[slot] * length
    if not np.all(np.isfinite([g0, g1, d0, d1])) or g0 * g1 <= 0:
        return None
    if abs(high.energy - low.energy) <= options.stability_locate_tol:
        return None
    side = np.sign(g0)
    g0, g1, d0, d1 = side * g0, side * g1, side * d0, side * d1
    u = np.linspace(0.0, 1.0, 65)
    hermite = (
        (2 * u**3 - 3 * u**2 + 1) * g0
        + (u**3 - 2 * u**2 + u) * d0
        + (-2 * u**3 + 3 * u**2) * g1
        + (u**3 - u**2) * d1
    )
    lowest = int(np.argmin(hermite))
    inside = 0 < lowest < u.size - 1
    dips = inside and hermite[lowest] < DIP_RATIO * min(g0, g1) - options.event_tol**2
    return low.sigma + u[lowest] * length if dips else None


def _checked(view, chord: Chord, samples: list):
    """(samples, doubtful): the step's samples with checks added where two crossings may
    hide (`_may_hide`), at most watch_checks solves; `doubtful` lists what is left
    [(low, high, slot)] when the checks run out or one fails."""
    for _ in range(view.options.watch_checks):
        doubt = _first_doubt(samples, view.options)
        if doubt is None:
            return samples, []
        i, slot, sigma = doubt
        near = min(samples[i : i + 2], key=lambda s: abs(s.sigma - sigma))
        checked = _solved_at(view, chord, sigma, near)
        if checked is None or not samples[i].sigma < checked.sigma < samples[i + 1].sigma:
            return samples, [(samples[i], samples[i + 1], slot)]
        samples = [*samples[: i + 1], checked, *samples[i + 1 :]]
    doubt = _first_doubt(samples, view.options)
    return samples, [] if doubt is None else [(samples[doubt[0]], samples[doubt[0] + 1], doubt[1])]


def _first_doubt(samples, options):
    """(index, slot, sigma) of the first interval between samples that may hide two
    crossings of a test function, or None."""
    for i, (low, high) in enumerate(itertools.pairwise(samples)):
        if low.kinds != high.kinds:
            continue  # an event between them changed the lambdas' structure
        for slot in range(low.watched.size):
            sigma = _may_hide(low, high, slot, options)
            if sigma is not None:
                return i, slot, sigma
    return None


def doubtful_points(view, doubtful, between) -> list[Found]:
    """An unresolved event of the suspected kind for each doubtful interval."""
    index = len(view.modes) - 1
    found = []
    for low, high, slot in doubtful:
        data = {
            "unresolved": True,
            "method": "unresolved: two crossings may hide between these solutions",
            "bracket": [low.energy, high.energy],
            "step": [index - 1, index],
        }
        found.append(Found(low.kinds[slot], 0.5 * (low.energy + high.energy), data, between))
    return found


# -- location --------------------------------------------------------------------------------


def _changes(low: Sample, high: Sample) -> list[tuple[int, PointKind]]:
    """(slot, kind) of every sign change between two samples: the test functions' (a
    collision only where the count off the circle changes) and the fold function's."""
    found = []
    counts = [sum(off_circle(s.multipliers)) for s in (low, high)]
    for slot, kind in enumerate(KINDS):
        if low.values[slot] * high.values[slot] < 0:
            if kind is PointKind.KREIN_COLLISION and counts[0] == counts[1]:
                continue  # two real pairs meeting off the circle
            found.append((slot, kind))
    if low.values[FOLD] * high.values[FOLD] < 0:
        found.append((FOLD, PointKind.FOLD))
    return found


def _regula_falsi(view, chord: Chord, low: Sample, high: Sample, slot: int, events):
    """(low, high): the two samples bracketing the sign change of `slot` once their
    energies are stability_locate_tol J apart (a fold: after one iterate at least), by
    `roots.regula_falsi` in sigma, each iterate one corrector solve from the nearer end
    (where it fails, one at the bracket's middle: next to a branch point the family's
    Jacobian is nearly singular), a bisection where three iterates did not halve the
    bracket (a test function with a kink, where its nearest lambdas change). An iterate
    keeps half the tolerance (or 1e-3 of the bracket) from the ends: once the secant
    lands next to the zero, the next iterate steps over it and closes the bracket,
    instead of creeping up on it from one side. The solves are added to `events.spent`;
    SolveError where both solves of an iterate fail."""
    tol = view.options.stability_locate_tol

    def evaluate(sigma, low, high):
        near = low if sigma - low.x < high.x - sigma else high
        sample = _solved_at(view, chord, sigma, near.sample, slopes=False, tangent=slot == FOLD)
        return None if sample is None else Point(sample.sigma, sample.values[slot], sample)

    def energy_width(low, high):
        return abs(high.sample.energy - low.sample.energy)

    def gap(low, high):
        width = high.x - low.x
        per_joule = width / max(energy_width(low, high), tol)
        return min(max(0.5 * tol * per_joule, 1e-3 * width), 0.5 * width)

    ends = (Point(s.sigma, s.values[slot], s) for s in (low, high))
    found = roots.regula_falsi(
        evaluate,
        *ends,
        tol,
        width=energy_width,
        gap=gap,
        bisect_after=3,
        retry_middle=True,
        min_evaluations=int(slot == FOLD),
    )
    events.spent += found.evaluations
    if found.failed is not None:
        raise SolveError(
            f"corrector solves at sigma = {found.failed:.6g} and the bracket's middle failed"
        )
    return found.low.sample, found.high.sample


def _estimate(low: Sample, high: Sample, slot: int) -> float:
    """The energy (J) where the linear interpolant of `slot` between two samples is zero
    (of a fold: the larger or smaller energy of the two, where E turns)."""
    if slot == FOLD:
        turn = max if low.values[FOLD] > 0 else min  # E rises into a maximum
        return turn(low.energy, high.energy)
    f_low, f_high = low.values[slot], high.values[slot]
    weight = f_low / (f_low - f_high)
    return float(low.energy + weight * (high.energy - low.energy))


def _located(view, chord, ends, slot, kind, counts, between, events):
    """(energy, data, bracket) of a sign change between the two samples `ends`, `bracket`
    its final two samples on the chord: located on the chord's mesh, settled on finer
    meshes (not for folds), confirmed by the variational integration (`events.integrated`:
    the orbits integrated so far); None if that does not see it. The corrector solves
    are added to `events.spent` (and data["solves"])."""
    low, high = ends
    start = events.spent
    left, right = _regula_falsi(view, chord, low, high, slot, events)
    energy = _estimate(left, right, slot)
    locations = [{"mesh": chord.problem.mesh.intervals, "energy": energy}]
    data = {"method": "regula falsi on the test function", "counts": counts}
    if slot == FOLD:
        data.update(method="regula falsi on dE/ds", locations=locations)
        return energy, {**data, "solves": events.spent - start}, (left, right)
    if not _confirmed(view, chord, ends, slot, events.integrated):
        return None
    _settled(view, chord, between, slot, locations, events)
    largest = [float(np.max(np.abs(s.multipliers))) for s in (left, right)]
    count = max(counts)
    reach = max(excursion(s.multipliers, kind, count) for s in (low, high, left, right))
    return (
        locations[-1]["energy"],
        {
            **data,
            "locations": locations,
            "bracket": [left.energy, right.energy],
            "largest_multipliers": largest,
            "solves": events.spent - start,
            "excursion": reach,
            "confirmed_by": "variational integration (CVODES) at "
            f"E = {low.energy:.9g} and {high.energy:.9g} J",
        },
        (left, right),
    )


def _confirmed(view, chord: Chord, ends, slot: int, integrated: dict) -> bool:
    """Does the variational integration (independent of the collocation) see the sign
    change of `slot` between the orbits of the two samples `ends`? Each orbit is
    integrated once (`integrated`, by z: events in one step share its ends)."""
    layout = chord.problem.layout
    values = []
    if len(integrated) > 64:
        integrated.clear()
    for sample in ends:
        key, w = sample.z.tobytes(), sample.z[:-1]
        if key not in integrated:
            q0, period = layout.q0(w), layout.period(w)
            integrated[key] = floquet_multipliers(view.system, q0, period, view.params)
        values.append(event_functions(integrated[key])[slot])
    return bool(values[0] * values[1] < 0)


def _settled(view, chord: Chord, between, slot: int, locations: list, events) -> None:
    """Locate the sign change of `slot` again on meshes of twice the intervals, from
    solutions at +-SETTLE_BRACKET J around the last location (the whole step if the
    change is not inside), until it moves less than stability_locate_tol J; appends
    to `locations`, adds the corrector solves to `events.spent`. Where a finer mesh
    does not solve or shows no change, the last location stands."""
    mesh = chord.problem.mesh
    low, high = sorted(m.energy for m in between)
    while 2 * mesh.intervals <= view.options.locate_max_intervals:
        mesh = mesh.with_intervals(2 * mesh.intervals)
        energy = locations[-1]["energy"]
        narrow = (max(energy - SETTLE_BRACKET, low), min(energy + SETTLE_BRACKET, high))
        try:
            ends = _fine_bracket(view, between, mesh, narrow, slot)
            ends = ends or _fine_bracket(view, between, mesh, (low, high), slot)
        except SolveError:
            break
        if ends is None:
            break
        fine, start, end = ends
        events.spent += 2  # the bracket's two solutions
        left, right = _regula_falsi(view, fine, start, end, slot, events)
        locations.append({"mesh": mesh.intervals, "energy": _estimate(left, right, slot)})
        if abs(locations[-1]["energy"] - energy) <= view.options.stability_locate_tol:
            break


def _fine_bracket(view, between, mesh, energies, slot):
    """(Chord, Sample, Sample) of the solutions at the two `energies` (J) between the
    modes `between` on `mesh`, or None where `slot` has one sign at both."""
    problem = view.problem(mesh, between[0].kind)
    ends = []
    for energy in energies:
        _, w, _, _ = solution_between(view.system, *between, energy, mesh)
        ends.append(np.r_[w, energy])
    fine = Chord(problem, ends[0], ends[1] - ends[0])
    samples = [_sample(view, fine, z, slopes=False, tangent=False) for z in ends]
    return (fine, *samples) if samples[0].values[slot] * samples[1].values[slot] < 0 else None


# -- excursions and branch points --------------------------------------------------------------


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


def excursion(multipliers, kind: PointKind, count: int) -> float:
    """How far off the unit circle the `count`-th largest multiplier of `kind` is: |mu| - 1
    (0 if there are fewer), the one that takes `count` multipliers of `kind` off it."""
    modulus = np.sort(np.abs(_of_kind(multipliers)[kind]))[::-1]
    return float(max(modulus[count - 1] - 1.0, 0.0)) if modulus.size >= count else 0.0


def _with_excursion(point, modes, options):
    """A stability event with its `excursion` extended over the modes beyond its step
    while the count off the circle stays, and `marginal`; any other point as it is."""
    data = point.data
    if point.kind not in KINDS or "counts" not in data or "excursion" not in data:
        return point
    data = dict(data)
    (before, after), (left, right) = data["counts"], data["step"]
    side, count, index = (1, after, right) if after > before else (-1, before, left)
    while 0 <= index < len(modes) and modes[index].multipliers is not None:
        multipliers = modes[index].multipliers
        if event_counts(multipliers)[point.kind] < count:
            break
        data["excursion"] = max(data["excursion"], excursion(multipliers, point.kind, count))
        index += side
    data["marginal"] = data["excursion"] < options.marginal_tol
    return SpecialPoint(point.kind, point.energy, point.index, data)


def _brake_determinant_changes(view, chord: Chord, ends, energy: float) -> bool:
    """Does the shooting determinant (`brake_jacobian_determinant`, CVODES flows: no
    collocation) change sign across a pair through +1 located at `energy` (J)? Read at
    the orbits BRAKE_CHECK J either side, solved on the chord (one corrector solve each,
    from the location's bracket `ends`, or False where it is not located). Then it is a
    branch point of brake orbits."""
    if ends is None:
        return False
    left, right = ends
    per_sigma = (right.energy - left.energy) / (right.sigma - left.sigma)  # dE / dsigma
    if not np.isfinite(per_sigma) or per_sigma == 0:
        return False
    layout, quarter = chord.problem.layout, chord.problem.kind is BrakeKind.QUARTER
    values = []
    for side in (-1, 1):
        sigma = left.sigma + (energy + side * BRAKE_CHECK - left.energy) / per_sigma
        z = _solution_at(
            view,
            chord,
            sigma,
            left if abs(sigma - left.sigma) < abs(sigma - right.sigma) else right,
        )
        if z is None:
            return False
        w = z[:-1]
        values.append(
            brake_jacobian_determinant(
                view.system, layout.q0(w), layout.period(w) / 2, view.params, quarter=quarter
            )
        )
    return bool(values[0] * values[1] < 0)


def _at_fold(points, point, options) -> bool:
    """A pair through +1 (a STABILITY_CHANGE, or a branch point the test function found)
    within coincide_tol J of a fold among `points`."""
    by_pair = point.kind is PointKind.STABILITY_CHANGE or "found_by" in point.data
    return by_pair and any(
        p.kind is PointKind.FOLD and abs(p.energy - point.energy) <= options.coincide_tol
        for p in points
    )


def _found_twice(modes, points, point, options) -> bool:
    """A branch point the test function found (`data["found_by"]`) where the brake
    determinant's detector found one too: within its step, or coincide_tol J."""
    if point.kind is not PointKind.BRANCH_POINT or "found_by" not in point.data:
        return False
    ends = sorted(modes[i].energy for i in point.data["step"])
    return any(
        p.kind is PointKind.BRANCH_POINT
        and "found_by" not in p.data
        and ends[0] - options.coincide_tol <= p.energy <= ends[1] + options.coincide_tol
        for p in points
    )


def _at_branch_point(modes, points, point, options) -> bool:
    """A STABILITY_CHANGE that is a branch point's own pair at +1: a branch point among
    `points` within coincide_tol J of it or of its bracket (a change not located has its
    step's energies as bracket: a branch point in that step owns it), or within one step
    of it on the side where the pair is on the circle, or on either side if the change is
    marginal (next to a branch point the pair can leave the circle by a hair and come
    back at it, on one mesh and not another). A clear change with the branch point on
    its other side, further than coincide_tol, is one of its own: the pair that leaves
    at a branch point and comes back later on is a stability change where it comes
    back."""
    if point.kind is not PointKind.STABILITY_CHANGE or "counts" not in point.data:
        return False
    (before, after), (left, right) = point.data["counts"], point.data["step"]
    ends = [modes[i].energy for i in (left, right)]
    towards = np.sign(ends[1] - ends[0]) * (-1 if after > before else 1)  # the on side, in E
    reach = abs(ends[1] - ends[0]) + options.locate_tol
    marginal = point.data.get("marginal", False)
    low, high = sorted(point.data.get("bracket", (point.energy, point.energy)))
    return any(
        abs(p.energy - point.energy) <= options.coincide_tol
        or low - options.coincide_tol <= p.energy <= high + options.coincide_tol
        or (
            abs(p.energy - point.energy) <= reach
            and (marginal or (p.energy - point.energy) * towards >= 0)
        )
        for p in points
        if p.kind is PointKind.BRANCH_POINT
    )
