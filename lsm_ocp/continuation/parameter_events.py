"""Special points along a continuation in a parameter, from values read at every orbit.

Each accepted orbit has its test values (`test_values`): the three signed distances of
its multipliers' lambdas (`stability.event_functions`: a pair through +1, through -1,
a Krein collision) and the fixed-energy brake determinant, signed and scaled. A sign
change of one of them between two consecutive orbits is located by regula falsi
(Illinois) in the parameter, each iterate one corrector solve, to `tol` in the
parameter: a determinant sign change is a BRANCH_POINT (natural steps do not pass
folds, where it changes sign too), a pair through +1 without one a STABILITY_CHANGE,
through -1 a PERIOD_DOUBLING, a collision a KREIN_COLLISION. Each location is checked
on the mesh of twice the intervals (settled, or located again there) and by an
integration independent of the collocation at the step's two orbits (the CVODES
shooting determinant, or the CVODES monodromy; data["confirmed"]), as energy events
are. Two crossings inside one step leave the signs alike and are not seen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..numerics import roots
from ..numerics.roots import Point
from ..orbit import stability
from .family import PointKind
from .parameter_family import ParameterPoint

__all__ = ["locate_events", "merged", "regula_falsi", "settled_location", "test_values"]

_KINDS = (PointKind.STABILITY_CHANGE, PointKind.PERIOD_DOUBLING, PointKind.KREIN_COLLISION)
_DETERMINANT = 3  # the slot of the determinant among the test values


def test_values(multipliers, determinant: tuple[int, float], scale: float) -> np.ndarray:
    """(4,) the test values of an orbit: `event_functions` of its (2n,) `multipliers`,
    then its determinant (sign, log |det|) as sign * exp(log |det| - `scale`)."""
    sign, log_determinant = determinant
    functions = np.asarray(stability.event_functions(multipliers), dtype=float)
    return np.r_[functions, sign * np.exp(log_determinant - scale)]


def locate_events(
    ends, values, solve: Callable, index: int, tol: float, label: str, checks=None
) -> list[ParameterPoint]:
    """The special points between two consecutive orbits at parameter values `ends`
    (p_a, p_b) with test values `values` ((4,), (4,)); `solve(p)` gives the test
    values at p (None where the corrector fails). `index` is that of the orbit at p_b.
    `checks`: (fine, confirm) with fine(p) the test values on a mesh of twice the
    intervals (None where that cannot be solved or is finer than allowed) and
    confirm(slot) whether an integration independent of the collocation sees the sign
    change of `slot` between the two orbits (`settled_location`, data["confirmed"])."""
    (a, b), (fa, fb) = ends, values
    changed = [slot for slot in range(4) if np.sign(fa[slot]) != np.sign(fb[slot])]
    points = []
    for slot in changed:
        if slot == 0 and _DETERMINANT in changed:
            continue  # a pair through +1 with the brake determinant: the branch point
        kind = PointKind.BRANCH_POINT if slot == _DETERMINANT else _KINDS[slot]
        located = regula_falsi(lambda p, s=slot: _slot(solve(p), s), a, b, fa[slot], fb[slot], tol)
        if checks is not None and located["method"] == "regula falsi":
            fine, confirm = checks
            located.update(settled_location(fine, slot, ends, located, tol))
            located["confirmed"] = bool(confirm(slot))
        nearer = index - 1 if abs(located["value"] - a) <= abs(located["value"] - b) else index
        data = {key: v for key, v in located.items() if key != "value"}
        data["found_by"] = "determinant" if slot == _DETERMINANT else "test function"
        data["parameter"], data["interval"] = label, index
        points.append(ParameterPoint(kind, located["value"], nearer, data))
    return sorted(points, key=lambda point: abs(point.value - a))


def settled_location(fine: Callable, slot: int, ends, located: dict, tol: float) -> dict:
    """The location `located` (regula falsi's: "value", "bracket") of `slot`'s sign
    change between `ends` checked on the finer mesh of `fine`: {"settled": True} where
    the change lies inside the same bracket there (at most tol wide, its ends where the
    coarse corrector converged; an end where the finer one does not, at the branch point
    itself, moved tol / 2 outwards: "settled_within" the width used); else located again
    there over the whole step ("value" the finer location, "locations" both, "settled"
    whether they agree to tol); {"settled": False} where the step's ends cannot be
    solved there."""
    low, high = located["bracket"]
    inner = [_slot(fine(low), slot), _slot(fine(high), slot)]
    if None in inner:  # an end at the branch point itself: just outside it instead
        low, high = (
            (low - 0.5 * tol if inner[0] is None else low),
            (high + 0.5 * tol if inner[1] is None else high),
        )
        inner = [_slot(fine(low), slot), _slot(fine(high), slot)]
    if None not in inner and np.sign(inner[0]) != np.sign(inner[1]):
        return {"settled": True, "settled_within": high - low}
    outer = [_slot(fine(p), slot) for p in ends]
    if None in outer or np.sign(outer[0]) == np.sign(outer[1]):
        return {"settled": False}
    value = located["value"]
    again = regula_falsi(lambda p: _slot(fine(p), slot), *ends, *outer, tol)
    return {
        "value": again["value"],
        "locations": [value, again["value"]],
        "settled": abs(again["value"] - value) <= tol,
    }


def _slot(values, slot: int):
    return None if values is None else float(values[slot])


def regula_falsi(function, a, b, fa, fb, tol) -> dict:
    """The zero of `function` (None where it cannot be evaluated) between `a` and `b`
    (signs of fa, fb differ) by `roots.regula_falsi`, iterates kept tol / 2 from the
    ends so that the bracket closes: {"value" (the last secant), "bracket" (sorted),
    "solves", "method" "regula falsi"}; "method" "not located" where an iterate's solve
    fails, "value" then the middle of the bracket before it."""

    def evaluate(x, *_):
        value = function(x)
        return None if value is None else Point(x, value)

    found = roots.regula_falsi(evaluate, Point(a, fa), Point(b, fb), tol, gap=lambda *_: tol / 2)
    bracket = [float(found.low.x), float(found.high.x)]
    if found.failed is not None:
        method, value = "not located (a corrector solve failed)", 0.5 * sum(bracket)
    else:
        method, value = "regula falsi", found.secant
    return {"value": value, "bracket": bracket, "solves": found.evaluations, "method": method}


def merged(points: list[ParameterPoint]) -> list[ParameterPoint]:
    """`points` with each stability change in the step of a branch point or next to it
    taken as that branch point's pair through +1 (its value in the branch point's
    data["pair_through_one"]): at a branch point the nontrivial pair meets the trivial
    one at +1, where the multipliers are accurate to about eps^(1/4) only, so that the
    pair's own sign change may be located a step away from the determinant's."""
    branch = [p for p in points if p.kind is PointKind.BRANCH_POINT]
    kept, pairs = [], {id(p): [] for p in branch}
    for point in points:
        near = [
            b
            for b in branch
            if point.kind is PointKind.STABILITY_CHANGE
            and abs(b.data["interval"] - point.data["interval"]) <= 1
        ]
        if near:
            pairs[id(near[0])].append(point.value)
        else:
            kept.append(point)
    return [
        replace(p, data={**p.data, "pair_through_one": pairs[id(p)]}) if id(p) in pairs else p
        for p in kept
    ]
