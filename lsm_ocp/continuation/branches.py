"""Branch switching at the special points of a family, and the tree of branches.

At a simple branch point of a family of brake orbits (the fixed-energy Jacobian J_w of
the square collocation system singular, located by `events.BranchPoints`) the Jacobian
extended by the energy column, [J_w, dg/dE], has a two-dimensional null space: the
parent's tangent and the direction of the emanating branch. Both are null vectors of
square bordered matrices at the parent's solution there (re-solved with
`family.solution_between`), found by inverse iteration on the condensed fixed-energy
Jacobian (`orbit.problem.CondensedJacobian.bordered`, the mode problem's own): the new
direction is the null vector orthogonal to the secant of the two stored modes around
the point, the parent's tangent the one orthogonal to that (exact at the pitchfork of a
broken mirror symmetry, where the new direction is the antisymmetric null vector; at a
transcritical point the corrector still lands on the new branch).

Each direction (+1, -1) is started by a few points off the parent along the new
direction, each corrected by Newton on the system bordered by the hyperplane through
the predicted point normal to the direction (energy free), at brake-point offsets
doubling from START_OFFSET until the energy has moved HANDOVER x max_step from the
branch point; each is checked not to be the parent at its energy and verified. From
these first modes `continuation.trace_from_modes` traces the branch on, with the
machinery of any family. `trace_branches` does this for every branch point of a family
(and, with depth > 1, of its branches): the tree of `Family`s.

At a period doubling (a pair of multipliers through -1) the doubled family is a branch of
the same rest-to-rest problem over twice the time: the parent traversed once over its
full period T, from a brake point through the other and back (`doubled_mode`, on a mesh
of twice the intervals), is a solution of duration T, and at the period doubling its
fixed-energy Jacobian is singular (the -1 eigenvector of the monodromy, at rest at one of
the parent's brake points, is a rest-to-rest perturbation over T). Whether the doubled
orbits start near q0 or near q1 depends on that eigenvector (at rest at q0, or at q1
after T/2): both unfoldings are tried and the one with the second null vector is
switched on, by the same null vectors, bordered Newton and `trace_from_modes` as at a
branch point; the start points are checked against the doubled parent. Its two
directions are one family: the doubled orbit started from its other brake point (a time
shift by half its period swaps q0 and q1), so only direction +1 is traced and the other
is listed in `Family.unswitched`. A doubled family's `parent_info["period_multiple"]` is
2 (4 for a doubling of a doubled family, ...). Its orbits have two rest points per
period; where the doubled parent had its other two, they pass with a kinetic energy of
order offset^2, above the verification's rest threshold (1e-8 E) already at
START_OFFSET, so the start modes count two (and the rest-point stop rule holds as is).

Not switched, and listed in `Family.unswitched` with the reason: stability changes
without a brake branch point (the orbits born there are not brake orbits) and Krein
collisions.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import interrupts
from ..errors import FileError, ModelError, SolveError
from ..io.files import check_input, locked, read_document, read_records, write_document
from ..model.analysis import analyze
from ..model.system import MechanicalSystem
from ..numerics.collocation import Mesh
from ..orbit.brake import BrakeKind, brake_layout, seed
from ..orbit.mode import Mode
from ..orbit.problem import CondensedJacobian, duration_box
from ..orbit.refine import build_mode, multipliers_of
from ..orbit.stability import STABILITY_TOL, nontrivial
from ..progress import Meter
from .events import EVENT_TOL
from .family import (
    Family,
    PointKind,
    SpecialPoint,
    StopKind,
    load_family,
    solution_between,
    unknowns_on,
)
from .trace import trace_from_modes

__all__ = [
    "DISTINCT_TOL",
    "NOT_SWITCHED",
    "Directions",
    "branch_directions",
    "check_tree_folder",
    "doubled_mode",
    "doubling_directions",
    "file_name",
    "label_of",
    "load_branches",
    "nothing_to_switch",
    "start_modes",
    "switch_mesh",
    "trace_branches",
    "tree_interrupted",
    "tree_members",
    "write_index",
]

START_OFFSET = 2e-3  # rad (or m): brake-point offset of the first point off the parent
START_POINTS = 10  # at most this many start points (offsets doubling)
HANDOVER = 0.5  # the start points go on until |E - E*| >= HANDOVER * max_step
SWITCH_MAX_INTERVALS = 160  # the finest mesh the start modes are solved on
DISTINCT_TOL = 1e-6  # a start point is the parent's orbit if its brake points are this close
SWITCHED = (PointKind.BRANCH_POINT, PointKind.PERIOD_DOUBLING)
DOUBLED_TWIN = (
    "direction -1 not traced: at a period doubling the two directions are one family "
    "(the doubled orbit started from its other brake point, q0 and q1 swapped)"
)
NOT_SWITCHED = {
    PointKind.STABILITY_CHANGE: (
        "stability change without a brake branch point: not switched (the orbits born "
        "there are not brake orbits)"
    ),
    PointKind.KREIN_COLLISION: "Krein collision: not switched (no branch is born there)",
}


NOT_TRACED = "not traced: the tree was interrupted before it (the same call resumes it)"


# -- the directions at a branch point -----------------------------------------------------------


@dataclass(frozen=True)
class Directions:
    """The null space of the energy-extended Jacobian at a branch point of a family.

    problem : the `ModeProblem` it was computed on; point : z* = (w*, E*), the parent's
    solution there; parent : the parent's unit tangent in (w, E); new : the new
    branch's direction, orthogonal to it in the null space, scaled to a unit change of
    the brake points (q0, q1), its sign such that its largest q0 component is positive;
    residuals : |A v| of the unit null vectors (new, parent), A = [J_w, dg/dE] (~0 at a
    branch point; the new one is not small where the point is none on this mesh);
    secant_in_null_space : |cos| of the angle between the parent's secant and tangent;
    doubled_from : at a period doubling, the parent's brake point (0: q0, 1: q1) the
    doubled parent starts from (`doubled_mode`), None at a branch point
    """

    problem: object
    point: np.ndarray
    parent: np.ndarray
    new: np.ndarray
    residuals: tuple
    secant_in_null_space: float
    doubled_from: int | None = None

    def to_dict(self) -> dict:
        data = {
            "mesh": self.problem.mesh.to_dict(),
            "null_residuals": [float(v) for v in self.residuals],
            "secant_in_null_space": float(self.secant_in_null_space),
            "new_energy_component": float(self.new[-1]),
        }
        if self.doubled_from is not None:
            data["doubled_from"] = ["q0", "q1"][self.doubled_from]
        return data


NULL_TOL = 1e-5  # |A v| of a unit null vector at most this: a branch point on this mesh
LOCATION_TOL = 1e-6  # J: a location on a mesh this close to the final one is on the branch point


def _null_vector(jacobian: CondensedJacobian, border) -> tuple[np.ndarray, float]:
    """(v, |A v|): the unit vector with A v = 0 and border . v = 0, A = [J, dg/dE] the
    energy-extended fixed-energy Jacobian (the null vector of the square bordered
    matrix [A; border]), by inverse iteration on the condensed J."""
    if jacobian.sign == 0:
        raise SolveError("the fixed-energy Jacobian is exactly singular there.")
    v = np.random.default_rng(0).standard_normal(jacobian.point.size + 1)
    for _ in range(3):
        v = jacobian.bordered(v, border)
        v /= np.linalg.norm(v)
    if not np.all(np.isfinite(v)):
        raise SolveError("the bordered Jacobian is singular there.")
    return v, float(np.linalg.norm(jacobian.product(v)))


def _bracket(family: Family, point: SpecialPoint) -> tuple[Mode, Mode]:
    """The two consecutive modes around `point` (energy between theirs), nearest its index."""
    modes = family.modes
    candidates = [
        k
        for k in range(len(modes) - 1)
        if (modes[k].energy - point.energy) * (modes[k + 1].energy - point.energy) <= 0
    ]
    if not candidates:
        raise SolveError(f"no two stored modes bracket E = {point.energy:.6g} J.")
    k = min(candidates, key=lambda k: abs(k + 0.5 - point.index))
    return modes[k], modes[k + 1]


def _brake_part(layout, v) -> np.ndarray:
    """(dq0, dq1) of a direction v in the unknowns (linear in v; qbar = 0)."""
    return np.r_[layout.q0(v), layout.q1(v, np.zeros(layout.n))]


def branch_directions(family: Family, point: SpecialPoint, mesh=None) -> Directions:
    """The `Directions` at the branch point `point` of `family`, on `mesh` (default the
    finer of the two stored modes around it): the new direction is the null vector of
    A orthogonal to the parent's secant, the parent's tangent the null vector orthogonal
    to the new one. At a period doubling, those of the doubled problem
    (`doubling_directions`). SolveError if the parent cannot be re-solved there or A has
    no second null vector (no branch point on this mesh)."""
    if point.kind is PointKind.PERIOD_DOUBLING:
        return doubling_directions(family, point, mesh)
    return _directions(family.model(), *_bracket(family, point), point.energy, mesh)


def doubling_directions(family: Family, point: SpecialPoint, mesh=None) -> Directions:
    """The `Directions` at the period doubling `point` of `family`: those of the doubled
    problem (duration T, the parent traversed once, `doubled_mode`) on `mesh` (default
    twice the intervals of the finer stored mode around it), from whichever of the
    parent's brake points has a second null vector there. SolveError if neither has."""
    system = family.model()
    a, b = _bracket(family, point)
    errors = []
    for start in (0, 1):
        doubled = [doubled_mode(mode, start, mesh) for mode in (a, b)]
        mesh_of = max(doubled, key=lambda m: m.mesh.intervals).mesh
        try:
            found = _directions(system, *doubled, point.energy, mesh_of)
        except SolveError as error:
            errors.append(f"from q{start}: {error}")
            continue
        return replace(found, doubled_from=start)
    raise SolveError("the doubled problem is not singular there (" + "; ".join(errors) + ").")


def doubled_mode(mode: Mode, start: int = 0, mesh=None) -> Mode:
    """`mode` (of period T) traversed once over its whole period, as a brake trajectory of
    period 2T (half kind: rest to rest in time T) starting at its brake point q0 (`start`
    0) or q1 (`start` 1) and ending there: the unknowns sampled from its collocation
    polynomial (`Mode.collocation_sample`, the second half by time reversal) on `mesh`
    (default twice the intervals of `mode.mesh`, the same density in time). A seed for
    the doubled problem, not re-solved: its verification is the parent's over T, its
    multipliers None."""
    mesh = mesh or mode.mesh.with_intervals(2 * mode.mesh.intervals)
    shift = start * mode.period / 2

    def state(times):
        return mode.collocation_sample(np.asarray(times, dtype=float) + shift)

    layout = brake_layout(mode.n, mesh, BrakeKind.HALF)
    w = seed(layout, state, 2 * mode.period, mode.equilibrium)
    rest = np.array(mode.q1 if start else mode.q0, dtype=float)
    return replace(
        mode,
        q0=rest,
        q1=rest.copy(),
        period=2 * mode.period,
        kind=BrakeKind.HALF,
        mesh=mesh,
        unknowns=w,
        multipliers=None,
        anchors=None,
        path={"method": "doubled", "start": ["q0", "q1"][start]},
    )


def _directions(system, a: Mode, b: Mode, energy: float, mesh) -> Directions:
    """`branch_directions` between the consecutive members `a` and `b` at `energy`."""
    problem, w, P, _ = solution_between(system, a, b, energy, mesh)
    report = analyze(system)
    z = np.r_[w, energy]
    jacobian = problem.linearized(w, P)
    w_a, w_b = unknowns_on(problem, report, a), unknowns_on(problem, report, b)
    secant = np.r_[w_b - w_a, b.energy - a.energy]
    secant /= np.linalg.norm(secant)
    new, new_residual = _null_vector(jacobian, secant)
    if new_residual > NULL_TOL:
        raise SolveError(
            f"no second null vector at E = {energy:.6g} J on {problem.mesh.intervals} "
            f"intervals (|A v| = {new_residual:.1e}): not a branch point there."
        )
    parent, parent_residual = _null_vector(jacobian, new)
    new = new / np.linalg.norm(_brake_part(problem.layout, new[:-1]))
    q0 = problem.layout.q0(new[:-1])
    if q0[np.argmax(np.abs(q0))] < 0:
        new = -new
    along = abs(float(parent @ secant))
    return Directions(problem, z, parent, new, (new_residual, parent_residual), along)


# -- the first modes of a branch ---------------------------------------------------------------


def _distance_to_parent(family: Family, mode: Mode, doubled: bool = False) -> float:
    """Smallest distance of `mode`'s brake points (q0, q1) from the parent's at the same
    energy, in either order (an orbit starts at either brake point); with `doubled`, from
    the doubled parent's (q0, q0) and (q1, q1) (`doubled_mode`: the parent traversed
    once, rest to rest at one brake point); inf where the parent has no member there."""
    try:
        parents = family.modes_at(mode.energy)
    except (ValueError, SolveError):
        return float("inf")
    mine = np.r_[mode.q0, mode.q1]
    if doubled:
        pairs = [np.r_[q, q] for p in parents for q in (p.q0, p.q1)]
    else:
        pairs = [np.r_[p.q0, p.q1] for p in parents] + [np.r_[p.q1, p.q0] for p in parents]
    return min(np.linalg.norm(mine - pair) for pair in pairs)


def switch_mesh(family: Family, point: SpecialPoint) -> Mesh:
    """The mesh to switch on at `point`: the finer of the parent's modes around it, or
    the coarsest mesh on which the point was located within LOCATION_TOL of its energy
    (`point.data["locations"]`, by `events.BranchPoints` and `events.StabilityEvents`)
    if that is finer: on a coarser mesh the collocation's branch point lies elsewhere.
    At a period doubling, twice its intervals (the doubled problem spans the period)."""
    mesh = max(_bracket(family, point), key=lambda m: m.mesh.intervals).mesh
    located = [
        int(location["mesh"])
        for location in point.data.get("locations", [])
        if abs(float(location["energy"]) - point.energy) <= LOCATION_TOL
    ]
    if located:
        mesh = mesh.with_intervals(max(min(located), mesh.intervals))
    if point.kind is PointKind.PERIOD_DOUBLING:
        mesh = mesh.with_intervals(2 * mesh.intervals)
    return mesh


def start_modes(family: Family, point: SpecialPoint, sign: int, max_step: float, mesh=None):
    """(modes, data, timings) of the first modes of the branch leaving `family` at the
    branch point or period doubling `point` in direction `sign` (+1 or -1), on `mesh`
    (default `switch_mesh`, doubled until every start mode verifies); SolveError (saying
    why) where no start mode is found off the parent (off the doubled parent at a period
    doubling)."""
    mesh = mesh or switch_mesh(family, point)
    while True:
        modes, data, timings = _start_modes_on(family, point, sign, max_step, mesh)
        if all(m.verified for m in modes):
            return modes, data, timings
        if 2 * mesh.intervals > SWITCH_MAX_INTERVALS:
            bad = ", ".join(f"{m.energy:.6g}" for m in modes if not m.verified)
            raise SolveError(
                f"start modes at E = {bad} J do not verify on {mesh.intervals} intervals."
            )
        mesh = mesh.with_intervals(2 * mesh.intervals)


def _start_modes_on(family: Family, point: SpecialPoint, sign: int, max_step: float, mesh):
    """`start_modes` on one mesh (the modes verified or not). Leading start modes so
    near the branch point that the pair split off the double +1 there is off the unit
    circle for `Mode.stable` but not for the stability events (`_ambiguous`) are
    dropped, so that the branch's trace does not report a stability change at its
    start where the pair reaches the events' threshold."""
    system = family.model()
    report = analyze(system)
    timings = {"solve": 0.0, "verify": 0.0, "locate": 0.0}
    started = time.perf_counter()
    directions = branch_directions(family, point, mesh)
    timings["locate"] += time.perf_counter() - started
    modes, offsets = [], []
    for k in range(START_POINTS):
        offset = START_OFFSET * 2**k
        try:
            mode, distance = _start_point(family, report, directions, sign, offset, timings)
        except SolveError:
            if len(modes) >= 2:
                break
            raise
        if len(modes) >= 2 and abs(mode.energy - modes[-1].energy) > max_step:
            break  # a step larger than the trace's: the trace goes on from the last one
        modes.append(mode)
        offsets.append({"offset": offset, "energy": mode.energy, "from_parent": distance})
        if not mode.verified:  # this mesh is too coarse: `start_modes` tries a finer one
            return modes, {}, timings
        if len(modes) >= 2 and abs(mode.energy - point.energy) >= HANDOVER * max_step:
            break
    first = 0
    while first < len(modes) - 2 and _ambiguous(multipliers_of(system, report, modes[first])):
        first += 1
    data = {
        **directions.to_dict(),
        "direction": sign,
        "start_points": offsets[first:],
        "dropped_near_the_point": len(offsets[:first]),
    }
    return modes[first:], data, timings


def _ambiguous(multipliers) -> bool:
    """A real positive nontrivial multiplier with 1 + STABILITY_TOL < |mu| <= 1 +
    EVENT_TOL: unstable for `Mode.stable`, not yet for the stability events."""
    mu = nontrivial(multipliers)
    real = mu[(mu.real > 0) & (np.abs(mu.imag) <= 1e-9 * np.abs(mu))]
    return bool(np.any((np.abs(real) > 1 + STABILITY_TOL) & (np.abs(real) <= 1 + EVENT_TOL)))


def _start_point(family, report, directions: Directions, sign, offset, timings):
    """(Mode, distance from the parent) of the point at brake-point `offset` off the
    parent along direction `sign`; SolveError where the corrector fails, the result is
    the parent's orbit (the doubled parent's at a period doubling) or M(q) is singular on
    it."""
    system, problem = family.model(), directions.problem
    direction = sign * directions.new
    anchor = directions.point + offset * direction
    P = problem.nlp_params(
        anchor[-1], report.equilibrium_energy, report.equilibrium, system.param_vector()
    )
    started = time.perf_counter()
    box = duration_box(problem, anchor[:-1])
    solved = problem.newton(anchor[:-1], P, box, max_iter=15, arclength=(direction, anchor))
    timings["solve"] += time.perf_counter() - started
    stats = replace(solved.stats, method="newton (bordered, branch switching)")
    if not stats.feasible:
        raise SolveError(
            f"the corrector failed at a brake-point offset of {offset:g} ({stats.status})."
        )
    started = time.perf_counter()
    try:
        at_energy = P.with_energy(solved.energy)
        mode = build_mode(
            system,
            report,
            problem,
            family.mode,
            solved.unknowns,
            at_energy,
            stats,
            verify_options=family.options.verify,
        )
    except ModelError as error:
        raise SolveError(str(error)) from None
    doubled = directions.doubled_from is not None
    distance = float(_distance_to_parent(family, mode, doubled))
    timings["verify"] += time.perf_counter() - started
    if distance <= DISTINCT_TOL:
        whose = "doubled parent's" if doubled else "parent's"
        raise SolveError(
            f"the start point at offset {offset:g} is the {whose} orbit (brake points "
            f"{distance:.1e} apart)."
        )
    return mode, distance


# -- the tree ----------------------------------------------------------------------------------


def trace_branches(
    family: Family,
    depth: int = 1,
    energy_max: float | None = None,
    max_step: float | None = None,
    progress=True,
    folder=None,
    root_file=None,
    options=None,
) -> Family:
    """Switch at every branch point of `family` and trace each emanating branch, both
    directions, as a family of its own (`continuation.trace_from_modes`: step control,
    branch guard, verification of every mode, special points, stability); at every
    period doubling, the doubled family (twice the period, one direction: the other is
    the same orbits started from their other brake point).

    family : a traced Family (with its model); depth : levels of the tree (2: the
    branches' branch points are switched too); energy_max, max_step : of the branches
    (default the family's); progress : True prints each trace's progress and a line per
    branch to stderr, a callable receives the Family of each trace as it goes; folder :
    where each branch is checkpointed as a family file (`branch-1p.jsonl`: switch 1,
    direction +) and resumed from when it is there, with an `index.json` of the tree;
    root_file : the file of `family`, named in the index (`load_branches` reads it).
    options : the branches' `ContinuationOptions` (default: the defaults)

    Returns a copy of `family` whose `branches` are the branch Families (one per
    direction of each switch), each with its `parent`, `origin` (the SpecialPoint of the
    parent it came from), `parent_info` (the parent's name, the direction, the label in
    the tree: "1+", "1+/2-", ...) and its own `branches` below it; special points not
    switched, and switches that found no branch, are in `unswitched` with the reason.
    SIGINT or SIGTERM stops the branch being traced (stop kind INTERRUPTED) and no
    further switch is made: with a folder, the same call later resumes the tree, equal to
    the uninterrupted one (also after a kill). The folder is locked while the tree is
    traced; one that holds another family's tree is refused (`check_tree_folder`).
    """
    if not isinstance(family, Family):
        raise TypeError(f"family must be a lsm_ocp.Family, got {type(family).__name__}.")
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
        raise ValueError(f"depth must be a positive integer, got {depth!r}.")
    energy_max = float(energy_max or family.energy_max)
    max_step = float(max_step or family.max_step)
    folder = None if folder is None else Path(folder)
    options = (energy_max, max_step, progress, folder, root_file, options)
    with contextlib.nullcontext() if folder is None else locked(folder / INDEX):
        if folder is not None:  # locked: a second writer of the folder is refused at once
            check_tree_folder(folder, family)
        with interrupts.deferred():  # SIGINT, SIGTERM: the branch being traced stops, no more
            root = _tree(family, depth, options)
            if folder is not None:
                write_index(root, folder, root_file)
    return root


def tree_members(root: Family) -> list[Family]:
    """`root` and every branch below it (`Family.branches`), depth first."""
    return [root, *(member for branch in root.branches for member in tree_members(branch))]


def nothing_to_switch(root: Family, energy_max: float) -> str | None:
    """Why the tree of `root` has no branch where `root` has no point to switch at (a
    branch point or a period doubling) below `energy_max` (J); None where it has one."""
    if root.branches or any(
        point.kind in SWITCHED and point.energy < energy_max for point in root.special_points
    ):
        return None
    reach = min(energy_max, float(root.energies.max())) if len(root) else 0.0
    return (
        f"{root.name} has no branch point nor period doubling up to {reach:.4g} J: nothing "
        "to switch onto"
    )


def tree_interrupted(root: Family) -> bool:
    """Whether the tree below `root` was cut by SIGINT or SIGTERM: a branch stopped
    INTERRUPTED, or a switch not traced because of the request (NOT_TRACED)."""
    members = tree_members(root)
    cut = any(reason.endswith(NOT_TRACED) for m in members for _, reason in m.unswitched)
    return cut or any(m.stop.kind is StopKind.INTERRUPTED for m in members[1:])


def label_of(family: Family) -> str:
    """The family's place in its tree: "" for a family from the linear limit, "1+" for
    direction + of its first switch, "1+/2-" below that, ..."""
    return str(family.parent_info.get("label", ""))


def _tree(family: Family, depth: int, options) -> Family:
    """A copy of `family` with its branches to `depth` levels."""
    energy_max = options[0]
    family = replace(family, branches=[], unswitched=[])
    number = 0
    for point in family.special_points:
        if point.kind in NOT_SWITCHED:
            family.unswitched.append((point, NOT_SWITCHED[point.kind]))
            continue
        if point.kind not in SWITCHED:
            continue
        if point.energy >= energy_max:
            family.unswitched.append((point, f"beyond energy_max = {energy_max:g} J"))
            continue
        number += 1
        doubling = point.kind is PointKind.PERIOD_DOUBLING
        for sign in (1,) if doubling else (1, -1):
            if interrupts.requested():  # SIGINT or SIGTERM: the tree so far (resume it)
                family.unswitched.append((point, f"direction {sign:+d} {NOT_TRACED}"))
                return family
            try:
                child = _branch(family, point, number, sign, options)
            except SolveError as error:
                family.unswitched.append((point, f"direction {sign:+d} not switched: {error}"))
                continue
            if depth > 1 and child.stop.kind is not StopKind.INTERRUPTED:
                child = _tree(child, depth - 1, options)
            child.parent = family
            family.branches.append(child)
            if doubling:
                family.unswitched.append((point, DOUBLED_TWIN))
    return family


def _branch(parent: Family, point, number: int, sign: int, options) -> Family:
    """The Family of the branch leaving `parent` at its `number`-th switched `point` in
    direction `sign`, checkpointed in the folder (and resumed from there) if one is given."""
    energy_max, max_step, progress, folder, root_file, continuation = options
    system = parent.model()
    above = label_of(parent)
    label = f"{above}{'/' if above else ''}{number}{'+' if sign > 0 else '-'}"
    path = None if folder is None else folder / file_name(label)
    parent_info = {"name": parent.name, "direction": sign, "label": label}
    multiple = int(parent.parent_info.get("period_multiple", 1))
    if point.kind is PointKind.PERIOD_DOUBLING:
        parent_info["period_multiple"] = 2 * multiple
    elif multiple > 1:
        parent_info["period_multiple"] = multiple
    parent_file = file_name(above) if above else root_file and Path(root_file).name
    if parent_file:
        parent_info["file"] = str(parent_file)
    modes, timings = [], None
    if path is None or not _holds_modes(path, system):
        modes, data, timings = start_modes(parent, point, sign, max_step)
        parent_info["switch"] = data
    elif path is not None:
        parent_info = load_family(path, system).parent_info
    branch = trace_from_modes(
        system,
        modes,
        energy_max,
        max_step,
        origin=point,
        parent_info=parent_info,
        checkpoint=path,
        resume=path,
        progress=progress,
        timings=timings,
        options=continuation,
    )
    energies = branch.energies
    span = f"{energies.min():.6g} .. {energies.max():.6g} J" if len(branch) else "none"
    Meter(progress is True).stage(
        f"branch {label} ({branch.name}): {len(branch)} modes, E = {span}, all "
        f"verified: {branch.all_verified}; {branch.stop_reason}"
    )
    return branch


def file_name(label: str) -> str:
    """The file of the branch `label` in a tree's folder: "1+/2-" -> branch-1p-2m.jsonl."""
    return "branch-" + label.replace("+", "p").replace("-", "m").replace("/", "-") + ".jsonl"


def _holds_modes(path: Path, system) -> bool:
    if not path.is_file():
        return False
    try:
        return bool(load_family(path, system).modes)
    except FileError:
        return False


# -- the tree's folder ------------------------------------------------------------------------

INDEX = "index.json"


def check_tree_folder(folder, root: Family) -> None:
    """FileError if `folder` holds the tree of another family than `root` (another name
    or model in its index.json, or branch files of another parent), which tracing
    `root`'s tree there would mix with it and whose index it would rewrite."""
    folder = Path(folder)
    holders = []
    if (folder / INDEX).is_file():
        data = read_document(folder / INDEX, "branches")
        holders.append((folder / INDEX, data.get("root"), data.get("root_model")))
    for path in sorted(folder.glob("branch-*.jsonl")):
        header, _ = read_records(path, "family")
        holders.append((path, (header.get("parent") or {}).get("name"), header.get("model")))
    for path, name, model in holders:
        other = _other_tree(root, str(name), model)
        if other:
            raise FileError(
                f"{folder} holds another family's branch tree ({path.name}: {other}); this "
                f"tree is of {root.name}. Choose another folder for it (CLI --out), or delete "
                "that folder to trace it there."
            )


def _other_tree(root: Family, name: str, model) -> str:
    """What makes the tree of `name` (the root's name, or a branch's parent's) and
    `model` another family's than `root`'s ("" if none)."""
    if name != root.name and not name.startswith(f"{root.name} > "):
        return name.split(" > ")[0] if root.origin is None else name
    if model is not None and root.system is not None:
        differences = MechanicalSystem.deserialize(model).differences(root.system)
        if differences:
            return f"{name} of another model ({'; '.join(differences)})"
    return ""


def write_index(root: Family, folder, root_file=None) -> None:
    """Write `folder`/index.json: every branch of the tree below `root` (label, file,
    parent's label, origin, span, stop) and the special points not switched."""
    rows, skipped = [], []
    for member in tree_members(root):
        label = label_of(member)
        for point, reason in member.unswitched:
            skipped.append({"family": label, "point": point.to_dict(), "reason": reason})
        if member is root:
            continue
        energies = member.energies
        rows.append(
            {
                "label": label,
                "file": file_name(label),
                "parent": label_of(member.parent),
                "name": member.name,
                "origin": member.origin.to_dict(),
                "direction": member.parent_info.get("direction"),
                "modes": len(member),
                "energies": [float(energies.min()), float(energies.max())] if len(member) else None,
                "all_verified": member.all_verified,
                "stop": member.stop.to_dict(),
            }
        )
    data = {
        "root": root.name,
        "root_label": label_of(root),
        "root_file": None if root_file is None else Path(root_file).name,
        "root_model": None if root.system is None else root.system.serialize(),
        "branches": rows,
        "not_switched": skipped,
    }
    write_document(Path(folder) / INDEX, "branches", data, overwrite=True)


def load_branches(folder, root: Family | None = None) -> Family:
    """The tree of a folder written by `trace_branches(..., folder=...)`: `root` (default
    the family file the index names, beside the folder) with its branches read from
    their files (each branch's `parent` set, its `unswitched` as recorded)."""
    folder = check_input(folder, "a branch tree's folder (lsm-ocp branches --out)", "folder")
    tree = "the index of a branch tree (a folder written by lsm-ocp branches --out)"
    data = read_document(check_input(folder / INDEX, tree), "branches")
    if root is None:
        if not data.get("root_file"):
            raise FileError(f"{folder / INDEX} names no root file: pass root=...")
        root = load_family(folder.parent / data["root_file"])
    root = replace(root, branches=[], unswitched=[])
    members = {data.get("root_label", ""): root}
    for row in data["branches"]:
        branch = load_family(folder / row["file"], root.system)
        parent = members[row["parent"]]
        branch.parent = parent
        parent.branches.append(branch)
        members[row["label"]] = branch
    for row in data["not_switched"]:
        point = SpecialPoint.from_dict(row["point"])
        members.get(row["family"], root).unswitched.append((point, row["reason"]))
    return root
