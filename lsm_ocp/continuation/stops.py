"""When a trace ends: stop rules, one function each.

A rule takes the trace (`continuation.Trace`) and a mode and returns a `Stop` or None.
`BEFORE_STEP` rules look at the last accepted mode before a step is tried;
`ON_CANDIDATE` rules look at a corrected, verified candidate before it is accepted. A
new stop rule is one function added to one of the two tuples.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..orbit.mode import Mode
from ..orbit.refine import MAX_INTERVALS
from ..orbit.verify import SEGMENT_TOL, floquet_multipliers
from .family import Stop, StopKind

if TYPE_CHECKING:
    from .trace import Trace

__all__ = ["BEFORE_STEP", "ON_CANDIDATE", "SEPARATRIX_RATIO", "reference_period", "separatrix"]

SEPARATRIX_RATIO = 10.0  # period / linear period beyond which the family is near a separatrix


def reference_period(family) -> float:
    """The period (s) the separatrix rules compare with: the linear period, times the
    `period_multiple` of a period-doubled family (`branches.trace_branches`: 2 for the
    family born at a period doubling, whose orbits are born at twice the period)."""
    return family.linear_period * int(family.parent_info.get("period_multiple", 1))


def separatrix(trace: Trace, mode: Mode) -> Stop:
    """The stop of a family whose period grows without bound."""
    family = trace.family
    ratio = mode.period / family.linear_period
    multiple = round(reference_period(family) / family.linear_period)
    doubled = f" ({multiple} x on this period-multiplied family)" if multiple > 1 else ""
    return trace.stopped(
        StopKind.SEPARATRIX,
        f"period growing without bound: T = {mode.period:.4g} s is {ratio:.1f} x the "
        f"linear period{doubled} at E = {mode.energy:.6g} J (a separatrix: the family ends "
        "at an orbit of infinite period)",
    )


def reached(trace: Trace, last: Mode) -> Stop | None:
    family = trace.family
    if last.energy >= family.energy_max * (1 - 1e-12):
        return trace.stopped(StopKind.REACHED, f"reached energy_max = {family.energy_max:g} J")
    return None


def folded_back(trace: Trace, last: Mode) -> Stop | None:
    family = trace.family
    if family.state["arclength"] and last.energy < family.modes[0].energy:
        return trace.stopped(StopKind.FOLDED_BACK, "the family folded back below its first energy")
    return None


def beyond_separatrix(trace: Trace, last: Mode) -> Stop | None:
    if last.period > SEPARATRIX_RATIO * reference_period(trace.family):
        return separatrix(trace, last)
    return None


def rest_points_changed(trace: Trace, candidate: Mode) -> Stop | None:
    rests = candidate.verification.rest_points
    if rests != 2:
        return trace.stopped(
            StopKind.REST_POINTS,
            f"brake points no longer 2: {rests} rest points per period at "
            f"E = {candidate.energy:.6g} J",
        )
    return None


def unverified_near_separatrix(trace: Trace, candidate: Mode) -> Stop | None:
    if not candidate.verified and candidate.period > 3 * reference_period(trace.family):
        return separatrix(trace, candidate)
    return None


def unverified(trace: Trace, candidate: Mode) -> Stop | None:
    """The closure failed, and the segment test where it was run."""
    if candidate.verified:
        return None
    check = candidate.verification
    largest = check.max_multiplier
    if largest is None:
        multipliers = floquet_multipliers(
            trace.system, candidate.q0, candidate.period, trace.params
        )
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
            f"{check.segment_defect:.1e}, {polish}, tolerance {SEGMENT_TOL:g})"
        )
    return trace.stopped(
        StopKind.VERIFICATION,
        f"verification failed at E = {candidate.energy:.6g} J: closure "
        f"{check.closure_error:.1e} even on {candidate.mesh.intervals} intervals (max "
        f"{MAX_INTERVALS}) and with {check.method} at rtol {check.rtol:g}{segments}; the "
        f"orbit's largest Floquet multiplier is {largest:.3g}, which amplifies integration "
        "errors by that factor over one period",
    )


BEFORE_STEP = (reached, folded_back, beyond_separatrix)
ON_CANDIDATE = (rest_points_changed, unverified_near_separatrix, unverified)
