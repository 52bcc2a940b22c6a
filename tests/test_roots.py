"""The one regula falsi (`numerics.roots`) against roots known from outside it: scipy's
brentq on the same function, and analytic ones."""

import itertools
import math

import pytest
import scipy.optimize

from lsm_ocp.continuation.parameter_events import regula_falsi as parameter_regula_falsi
from lsm_ocp.numerics.roots import Point, regula_falsi


def plain(function):
    """`evaluate` of a function of x alone, its sample the number of the evaluation."""
    calls = []

    def evaluate(x, low, high):
        assert low.x < x < high.x or x in (low.x, high.x)
        calls.append(x)
        return Point(x, function(x), len(calls))

    return evaluate


def ends(function, a, b):
    return Point(a, function(a)), Point(b, function(b))


def test_the_root_of_wallis_cubic_is_brentq_s():
    """x^3 - 2x - 5 on [2, 3] (Wallis): the bracket closes around brentq's root."""

    def cubic(x):
        return x**3 - 2 * x - 5

    root = scipy.optimize.brentq(cubic, 2.0, 3.0, xtol=1e-15)
    found = regula_falsi(plain(cubic), *ends(cubic, 3.0, 2.0), 1e-12)
    assert found.low.x <= root <= found.high.x and found.high.x - found.low.x <= 1e-12
    assert found.secant == pytest.approx(root, abs=1e-12) and found.failed is None
    assert found.last.sample == found.evaluations <= 12  # the samples come back with their points


def test_the_illinois_rule_closes_the_bracket_of_a_strongly_convex_function():
    """exp(20 x) - 2 on [0, 1] (root ln 2 / 20): plain regula falsi keeps the end at 1
    forever and creeps up on the root from the left; with the Illinois rule that end's
    value is halved until the secant steps over the root, and both ends close in."""

    root, tol = math.log(2) / 20, 1e-10
    found = regula_falsi(plain(convex), *ends(convex, 0.0, 1.0), tol)
    assert found.low.x <= root <= found.high.x and found.high.x - found.low.x <= tol
    assert found.high.x < 1.0 and found.evaluations <= 40
    low, high, evaluations = 0.0, 1.0, 0  # plain regula falsi, for comparison
    while high - low > tol and evaluations < 1000:
        x = (low * convex(high) - high * convex(low)) / (convex(high) - convex(low))
        low, high = (x, high) if convex(x) < 0 else (low, x)
        evaluations += 1
    assert high == 1.0 and evaluations == 1000  # the far end never moves


def test_a_failed_evaluation_ends_the_search_or_is_retried_at_the_middle():
    """x - 0.3, its evaluations failing on (0.25, 0.35): the search ends at the first
    iterate there (the bracket before it kept); with retry_middle each failed iterate is
    followed by the bracket's middle, until that fails too."""
    calls = []

    def evaluate(x, low, high):
        calls.append((x, low.x, high.x))
        return None if 0.25 < x < 0.35 else Point(x, x - 0.3)

    a, b = Point(0.0, -0.3), Point(1.0, 0.7)
    failed = regula_falsi(evaluate, a, b, 1e-9)
    assert failed.failed == pytest.approx(0.3) and (failed.low, failed.high) == (a, b)
    assert failed.evaluations == 1 and failed.last is None
    calls.clear()
    retried = regula_falsi(evaluate, Point(-1.0, -1.3), b, 1e-9, retry_middle=True)
    assert retried.evaluations == len(calls) > 4 and retried.failed == pytest.approx(0.3)
    retries = [(c, n) for c, n in itertools.pairwise(calls) if 0.25 < c[0] < 0.35]
    assert len(retries) >= 2
    for (_, low, high), following in retries:
        assert following == (0.5 * (low + high), low, high)
    assert 0.25 <= retried.low.x <= 0.3 <= retried.high.x <= 0.375


def convex(x):
    return math.exp(20 * x) - 2


def test_the_gap_bisection_and_exact_zero_rules():
    """Iterates keep the gap from the ends; with bisect_after 3 the iterate after three
    that did not halve the bracket is its middle; a value exactly 0 ends the search with
    that point an end."""
    tol, seen = 1e-9, []

    def evaluate(x, low, high):
        seen.append((x, low.x, high.x))
        return Point(x, convex(x))

    gapped = regula_falsi(evaluate, *ends(convex, 0.0, 1.0), tol, gap=lambda *_: tol / 2)
    assert all(low + tol / 2 <= x <= high - tol / 2 for x, low, high in seen)
    assert gapped.high.x - gapped.low.x <= tol
    seen.clear()
    bisected = regula_falsi(evaluate, *ends(convex, 0.0, 1.0), tol, bisect_after=3)
    x, low, high = seen[3]  # the first three iterates creep up from 0: 1 is kept
    assert high == 1.0 and x == 0.5 * (low + high) and bisected.high.x - bisected.low.x <= tol

    def linear(x):
        return x - 0.5

    zero = regula_falsi(plain(linear), *ends(linear, 0.0, 1.0), 1e-12)
    assert zero.evaluations == 1 and zero.high.x == zero.secant == 0.5


def test_the_parameter_events_form_is_a_dict():
    """`parameter_events.regula_falsi`: {"value", "bracket" (sorted), "solves",
    "method"}, from either end first, and "not located" where an iterate fails."""
    root = scipy.optimize.brentq(lambda p: math.tan(p) - 0.7, 0.0, 1.2, xtol=1e-15)
    for a, b in ((0.0, 1.2), (1.2, 0.0)):
        found = parameter_regula_falsi(
            lambda p: math.tan(p) - 0.7, a, b, math.tan(a) - 0.7, math.tan(b) - 0.7, 1e-9
        )
        assert found["method"] == "regula falsi" and found["value"] == pytest.approx(root, abs=1e-9)
        low, high = found["bracket"]
        assert low <= root <= high and high - low <= 1e-9 and found["solves"] > 0
    failed = parameter_regula_falsi(lambda p: None, 0.0, 1.2, -0.7, 1.87, 1e-9)
    assert failed["method"].startswith("not located") and failed["bracket"] == [0.0, 1.2]
    assert failed["value"] == 0.6 and failed["solves"] == 1
