"""The zero of a scalar function between two points where its signs differ: regula
falsi with the Illinois rule, the one implementation the event locators share.

It knows no mechanics. An evaluation returns a `Point`: x, the value there, and
whatever came with it (a solution, a sample of several test functions); the caller
says how the bracket's width is measured, how far an iterate keeps from the ends (so
that the bracket closes from both sides), whether to bisect where iterates stop
halving the bracket, and whether to retry at the middle where an evaluation fails.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Bracket", "Point", "regula_falsi"]


@dataclass(frozen=True)
class Point:
    """An evaluated point: `x`, the function's value `f` there and what the evaluation
    made besides (`sample`, any object, or None)."""

    x: float
    f: float
    sample: object = None


@dataclass(frozen=True)
class Bracket:
    """What `regula_falsi` ends with: `low` and `high`, the last evaluated points either
    side of the zero (low.x <= high.x; one of them is the zero where a value is exactly
    0), `weights` their values as the Illinois rule scaled them, the `evaluations` made
    (failed ones included), the `last` point evaluated (None if none was), and `failed`,
    the x where an evaluation failed (and the retry at the middle too), ending the
    search, else None."""

    low: Point
    high: Point
    weights: tuple[float, float]
    evaluations: int
    last: Point | None = None
    failed: float | None = None

    @property
    def secant(self) -> float:
        """The zero of the line through the ends at their scaled values (the next
        iterate before its gap); the middle where the scaled values are equal."""
        (x0, x1), (f0, f1) = (self.low.x, self.high.x), self.weights
        return float((x0 * f1 - x1 * f0) / (f1 - f0)) if f1 != f0 else 0.5 * (x0 + x1)


def regula_falsi(
    evaluate: Callable[[float, Point, Point], Point | None],
    a: Point,
    b: Point,
    tol: float,
    *,
    width: Callable[[Point, Point], float] | None = None,
    gap: Callable[[Point, Point], float] | None = None,
    bisect_after: int | None = None,
    retry_middle: bool = False,
    min_evaluations: int = 0,
    max_iterations: int = 60,
) -> Bracket:
    """Narrow the bracket [a, b] (values of opposite signs) around the zero until
    `width(low, high)` (default high.x - low.x) is at most `tol`, by regula falsi with
    the Illinois rule: an end kept a second time in a row, and every time after, has
    its value halved for the next secant. `evaluate(x, low, high)` gives the Point at
    x (its x may differ by rounding) or None where it cannot; the bracket's ends are
    given for it to start from. Each secant iterate keeps `gap(low, high)` (in x, at
    most half the width; default 0) from the ends; with `bisect_after` k, an iterate
    bisects where the last k iterates did not halve the bracket. With `retry_middle`
    a failed evaluation is tried again at the bracket's middle. At least
    `min_evaluations` are made, at most `max_iterations` iterates; a value exactly 0
    ends the search. Returns the `Bracket`."""
    low, high = sorted((a, b), key=lambda point: point.x)
    measure = width or (lambda lo, hi: hi.x - lo.x)
    f_low, f_high, kept, evaluations, last = low.f, high.f, 0, 0, None
    widths = [math.inf] * (bisect_after or 0) + [high.x - low.x]
    for _ in range(max_iterations):
        if (last is not None and last.f == 0) or (
            measure(low, high) <= tol and evaluations >= min_evaluations
        ):
            break
        span = high.x - low.x
        if bisect_after and span > 0.5 * widths[-bisect_after - 1]:
            x = low.x + 0.5 * span
        else:
            x = (low.x * f_high - high.x * f_low) / (f_high - f_low)
            margin = gap(low, high) if gap else 0.0
            x = min(max(x, low.x + margin), high.x - margin)
        point, spent = _evaluated(evaluate, x, low, high, retry_middle)
        evaluations += spent
        if point is None:
            return Bracket(low, high, (f_low, f_high), evaluations, last, failed=x)
        last = point
        if point.f * f_high < 0:  # the zero lies between point and high: high is kept
            low, f_low = point, point.f
            f_high, kept = (f_high / 2 if kept == 1 else f_high), 1
        else:
            high, f_high = point, point.f
            f_low, kept = (f_low / 2 if kept == -1 else f_low), -1
        widths.append(high.x - low.x)
    return Bracket(low, high, (f_low, f_high), evaluations, last)


def _evaluated(evaluate, x: float, low: Point, high: Point, retry_middle: bool):
    """(Point or None, evaluations made): `evaluate` at x, else (`retry_middle`) at the
    bracket's middle."""
    tries = (x, 0.5 * (low.x + high.x)) if retry_middle else (x,)
    for count, at in enumerate(tries, start=1):
        point = evaluate(at, low, high)
        if point is not None:
            return point, count
    return None, len(tries)
