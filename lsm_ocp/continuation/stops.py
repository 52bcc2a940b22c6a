"""When a trace ends: stop rules, one function each.

A rule takes a view of the trace (`view.TraceView`) and a mode and returns a `Stop` or
None.
`BEFORE_STEP` rules look at the last accepted mode before a step is tried;
`ON_CANDIDATE` rules look at a corrected, verified candidate before it is accepted. A
new stop rule is one function added to one of the two tuples.
"""

from __future__ import annotations

import numpy as np

from ..orbit.mode import Mode
from ..orbit.refine import MAX_INTERVALS
from ..orbit.verify import floquet_multipliers
from .family import Stop, StopKind
from .view import TraceView

__all__ = [
    "BEFORE_STEP",
    "ON_CANDIDATE",
    "first_stop",
    "period_multiple",
    "reference_period",
    "separatrix",
]


def period_multiple(family) -> int:
    """2 for a family born at a period doubling (`branches.trace_branches`), whose orbits
    are born at twice the period, 4 below that, ...; 1 for the others."""
    return int(family.parent_info.get("period_multiple", 1))


def reference_period(family) -> float:
    """The period (s) the separatrix rules compare with (`TraceView.reference_period`):
    the linear period times the `period_multiple`."""
    return family.linear_period * period_multiple(family)


def separatrix(view: TraceView, mode: Mode) -> Stop:
    """The stop of a family whose period grows without bound."""
    ratio = mode.period / view.linear_period
    multiple = view.period_multiple
    doubled = f" ({multiple} x on this period-multiplied family)" if multiple > 1 else ""
    return view.stopped(
        StopKind.SEPARATRIX,
        f"period growing without bound: T = {mode.period:.4g} s is {ratio:.1f} x the "
        f"linear period{doubled} at E = {mode.energy:.6g} J (a separatrix: the family ends "
        "at an orbit of infinite period)",
    )


def reached(view: TraceView, last: Mode) -> Stop | None:
    if last.energy >= view.energy_max * (1 - 1e-12):
        return view.stopped(StopKind.REACHED, f"reached energy_max = {view.energy_max:g} J")
    return None


def folded_back(view: TraceView, last: Mode) -> Stop | None:
    if view.state.arclength and last.energy < view.modes[0].energy:
        return view.stopped(StopKind.FOLDED_BACK, "the family folded back below its first energy")
    return None


def beyond_separatrix(view: TraceView, last: Mode) -> Stop | None:
    if last.period > view.options.separatrix_ratio * view.reference_period:
        return separatrix(view, last)
    return None


def rest_points_changed(view: TraceView, candidate: Mode) -> Stop | None:
    rests = candidate.verification.rest_points
    if rests != 2:
        return view.stopped(
            StopKind.REST_POINTS,
            f"brake points no longer 2: {rests} rest points per period at "
            f"E = {candidate.energy:.6g} J",
        )
    return None


def unverified_near_separatrix(view: TraceView, candidate: Mode) -> Stop | None:
    if not candidate.verified and candidate.period > 3 * view.reference_period:
        return separatrix(view, candidate)
    return None


def unverified(view: TraceView, candidate: Mode) -> Stop | None:
    """The closure failed, and the segment test where it was run."""
    if candidate.verified:
        return None
    check = candidate.verification
    largest = check.max_multiplier
    if largest is None:
        multipliers = floquet_multipliers(view.system, candidate.q0, candidate.period, view.params)
        largest = float(np.max(np.abs(multipliers)))
    segments = ""
    if check.decided_by == "segments":
        polish = (
            "its multiple-shooting polish failed"
            if check.polished_defect is None
            else f"polished defect {check.polished_defect:.1e}, distance to the "
            f"polished orbit {check.polish_distance:.1e}"
        )
        segments = (
            f"; the segment test on {check.segments} segments fails too (defect "
            f"{check.segment_defect:.1e}, {polish}, tolerance {view.options.verify.segment_tol:g})"
        )
    return view.stopped(
        StopKind.VERIFICATION,
        f"verification failed at E = {candidate.energy:.6g} J: closure "
        f"{check.closure_error:.1e} even on {candidate.mesh.intervals} intervals (max "
        f"{MAX_INTERVALS}) and with {check.method} at rtol {check.rtol:g}{segments}; the "
        f"orbit's largest Floquet multiplier is {largest:.3g}, which amplifies integration "
        "errors by that factor over one period",
    )


BEFORE_STEP = (reached, folded_back, beyond_separatrix)
ON_CANDIDATE = (rest_points_changed, unverified_near_separatrix, unverified)


def first_stop(rules, view: TraceView, mode: Mode) -> Stop | None:
    """The Stop of the first of `rules` that ends the trace at `mode`, or None."""
    return next((stop for rule in rules if (stop := rule(view, mode)) is not None), None)
