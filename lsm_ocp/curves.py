"""`trace_special_point`: a special point of an energy family followed as a system
parameter varies (a two-parameter curve in (parameter, energy)).

It checks the request, takes the family's point and the orbits either side of it, and
runs the continuation of `continuation.curve_trace`.
"""

from __future__ import annotations

import contextlib
import numbers

import numpy as np

from . import interrupts
from .checks import positive
from .continuation.curve_trace import CONDITION_SLOTS, CurveProblem, CurveTrace
from .continuation.family import Family, SpecialPoint, solution_between, unknowns_on
from .continuation.options import ContinuationOptions
from .continuation.parameter import ParameterProblem
from .continuation.special_curve import SpecialCurve
from .io.files import check_output, check_writable, locked
from .model.analysis import analyze
from .numerics.calls import blas_single_threaded
from .progress import Meter
from .vary import checked_parameter

__all__ = ["trace_special_point"]


def trace_special_point(
    family: Family,
    point,
    parameter: str,
    stop: float,
    max_step: float | None = None,
    options: ContinuationOptions | None = None,
    energy_tol: float | None = None,
    progress=True,
    checkpoint=None,
    overwrite: bool = False,
) -> SpecialCurve:
    """Follow special point `point` of `family` (an energy family of its model) as
    `parameter` goes from its value in the family's system to `stop`.

    point : the K-th of `family.special_points` (an int counted from 1, as `lsm-ocp
        info` lists them), or one of them; a branch point, stability change, period
        doubling or Krein collision
    parameter, stop, max_step : as `trace_parameter` (a name of `system.params` or an
        entry "stiffness[2]"; the value to reach; the largest step, default a tenth of
        the way)
    options : `ContinuationOptions` (branch guard, verification, stability_locate_tol:
        the settle width, locate_max_intervals: the finest mesh a point is settled on)
    energy_tol : J, the width of each point's final energy bracket (default
        options.locate_tol)
    checkpoint : a path the curve is rewritten to (atomically) after every point,
        locked against other writers meanwhile; a file there that holds points is
        replaced only with `overwrite=True`

    Returns a `SpecialCurve`: `parameter_values` (N,), `energies` (N,), `modes` (the
    verified orbit at each point) and `conditions` (each point's final bracket, its
    settling on a finer mesh and its independent confirmation). SIGINT or SIGTERM ends
    it after the current point (stop INTERRUPTED), the points kept. TypeError or
    ValueError naming the argument for a bad request.
    """
    special = _checked_point(family, point)
    entry, stop, max_step = checked_parameter(family.system, parameter, stop, max_step)
    options = options or family.options
    energy_tol = positive("energy_tol", energy_tol or options.locate_tol, "J")
    if checkpoint is not None:
        check_writable(check_output(checkpoint, "checkpoint"), overwrite)
    base = ParameterProblem(family.system, entry, family.mode, special.energy, options)
    curve = CurveProblem(base, special.kind, energy_tol)
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        start = _start(family, special)
        with interrupts.deferred(), blas_single_threaded():
            trace = CurveTrace(curve, start, stop, max_step, Meter(progress is True))
            result = trace.run(checkpoint)
        if checkpoint is not None:
            result.save(checkpoint, overwrite=True)
    return result


def _checked_point(family, point) -> SpecialPoint:
    """The family's SpecialPoint named by `point`; TypeError or ValueError saying what
    to give."""
    if not isinstance(family, Family):
        raise TypeError(f"family must be a lsm_ocp.Family, got {type(family).__name__}.")
    if family.system is None:
        raise ValueError("family has no stored model (a file of an old version): trace it again.")
    points = family.special_points
    listing = ", ".join(
        f"{k} {p.kind.value} at {p.energy:.8g} J" for k, p in enumerate(points, start=1)
    )
    if isinstance(point, SpecialPoint):
        if point not in points:
            raise ValueError(f"point is not one of the family's special points ({listing}).")
        special = point
    elif isinstance(point, numbers.Integral) and not isinstance(point, bool):
        if not 1 <= point <= len(points):
            raise ValueError(
                f"point = {point}: the family has {len(points)} special points, counted from "
                f"1 ({listing or 'none'})."
            )
        special = points[int(point) - 1]
    else:
        raise TypeError(f"point must be an int K (from 1) or a SpecialPoint, got {point!r}.")
    if special.kind not in CONDITION_SLOTS:
        kinds = ", ".join(kind.value for kind in CONDITION_SLOTS)
        raise ValueError(
            f"point {special.kind.value} at {special.energy:.8g} J cannot be followed in a "
            f"parameter: give a {kinds}."
        )
    return special


def _start(family: Family, special: SpecialPoint) -> dict:
    """The family's orbits around `special`: {"mode" the nearest member, "problem" and
    "seed" (unknowns) of the solution at the point's energy between the members either
    side of it, "energy", "point" (the SpecialPoint as a dict)}."""
    modes = family.modes
    index = min(max(special.index, 1), len(modes) - 1)
    pairs = [(modes[i - 1], modes[i]) for i in (index, index + 1) if i < len(modes)]
    a, b = next(
        (
            pair
            for pair in pairs
            if (pair[0].energy - special.energy) * (pair[1].energy - special.energy) <= 0
        ),
        pairs[0],
    )
    problem, w, _, _ = solution_between(family.system, a, b, special.energy)
    report = analyze(family.system)
    ends = [np.r_[unknowns_on(problem, report, m), m.energy] for m in (a, b)]
    chord = ends[1] - ends[0]
    return {
        "mode": modes[special.index],
        "problem": problem,
        "seed": w,
        "direction": chord / np.linalg.norm(chord),
        "energy": special.energy,
        "point": special.to_dict(),
    }
