"""`trace_parameter`: one mode at fixed energy followed as a system parameter varies.

It checks the request, takes its start (by default `solve_mode` on the nominal system:
the member of the family at that energy) and runs the continuation of
`continuation.parameter`. It sits beside `solve_mode`, which it uses; the continuation
itself sits in the continuation layer.
"""

from __future__ import annotations

import contextlib
import math
import numbers

from . import interrupts
from .checks import check_mode, positive
from .continuation.options import MAX_STEPS, ContinuationOptions
from .continuation.parameter import ParameterProblem, trace_from_mode
from .continuation.parameter_family import ParameterFamily
from .io.files import check_output, check_writable, locked
from .model.entries import parameter_entry
from .model.system import MechanicalSystem
from .numerics.calls import blas_single_threaded
from .orbit.mode import Mode
from .solve import solve_mode

__all__ = ["checked_parameter", "trace_parameter"]


def trace_parameter(
    system,
    mode: int,
    energy: float,
    parameter: str,
    stop: float,
    start: Mode | None = None,
    max_step: float | None = None,
    options: ContinuationOptions | None = None,
    locate_tol: float = 1e-6,
    progress=True,
    checkpoint=None,
    overwrite: bool = False,
) -> ParameterFamily:
    """Follow the brake orbit of linear mode `mode` at `energy` (J above the equilibrium,
    re-evaluated at every parameter value) as `parameter` goes from its value in `system`
    to `stop`, above or below it.

    parameter : a name of `system.params` ("stiffness"; a vector parameter whose entries
        are equal moves them together) or one entry "stiffness[2]" (from 1), as the
        atlas's grid keys
    stop : the parameter value to reach (not the start value)
    start : a verified Mode of `system` (its parameter values) at `energy`; by default
        `solve_mode(system, mode, energy)`, the member of family `mode`
    max_step : the largest step in the parameter (its units); default |stop - start| / 10
    options : `ContinuationOptions` (branch guard tolerances, verification)
    locate_tol : special points are located to this width in the parameter (its units)
    progress : a progress line on stderr (and that of the default start's trace)
    checkpoint : a path the family is rewritten to (atomically) after every orbit and
        at the end, locked against other writers meanwhile; checked before any work, a
        file there that holds modes replaced only with `overwrite=True` (no resume yet)

    Returns a `ParameterFamily`: `parameter_values` (N,), `modes` (each verified, a mode
    of `system` with the parameter at that value), `multipliers`, `stable`,
    `special_points` (`ParameterPoint`: branch points, folds, stability changes, period
    doublings, Krein collisions, from sign changes between consecutive orbits), `stop`.
    Folds in the parameter are passed by pseudo-arclength in (w, p).
    ValueError or TypeError naming the argument for a bad request.
    """
    mode, energy, entry, stop, max_step = _checked(system, mode, energy, parameter, stop, max_step)
    locate_tol = positive("locate_tol", locate_tol)
    options = options or ContinuationOptions()
    if checkpoint is not None:
        check_writable(check_output(checkpoint, "checkpoint"), overwrite)
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        if start is None:
            start = solve_mode(system, mode, energy, options=options, progress=progress)
        _check_start(start, system, mode, energy)
        problem = ParameterProblem(system, entry, mode, energy, options)
        with interrupts.deferred(), blas_single_threaded():
            return trace_from_mode(problem, start, stop, max_step, locate_tol, progress, checkpoint)


def _checked(system, mode, energy, parameter, stop, max_step):
    """(mode, energy, ParameterEntry, stop, max_step) of a request, each checked;
    TypeError or ValueError naming the argument."""
    if not isinstance(system, MechanicalSystem):
        raise TypeError(f"system must be a lsm_ocp.MechanicalSystem, got {type(system).__name__}.")
    mode = check_mode(mode, system)
    energy = positive("energy", energy, "J above the equilibrium")
    return (mode, energy, *checked_parameter(system, parameter, stop, max_step))


def checked_parameter(system, parameter, stop, max_step):
    """(ParameterEntry, stop, max_step) of a continuation of `parameter` of `system` to
    `stop` (max_step default a tenth of the way); ValueError naming the argument."""
    entry = parameter_entry(system, parameter, "parameter")
    first = entry.value_in(system)
    stop = _checked_stop(stop, entry.label, first)
    max_step = abs(stop - first) / 10 if max_step is None else positive("max_step", max_step)
    if abs(stop - first) / max_step > MAX_STEPS:
        raise ValueError(
            f"max_step = {max_step:g} takes more than {MAX_STEPS} steps from {first:g} to "
            f"{stop:g} (MAX_STEPS): give max_step >= {abs(stop - first) / MAX_STEPS:.3g}."
        )
    return entry, stop, max_step


def _checked_stop(stop, label: str, first: float) -> float:
    """`stop` as a float; ValueError unless it is a finite number other than `first`."""
    if isinstance(stop, bool) or not isinstance(stop, numbers.Real) or not math.isfinite(stop):
        raise ValueError(
            f"stop must be a finite number (the value of {label} to reach), got {stop!r}."
        )
    if float(stop) == first:
        raise ValueError(
            f"stop = {stop:g} is the start value of {label}: nothing to vary. Give the value "
            f"of {label} to reach, above or below {first:g}."
        )
    return float(stop)


def _check_start(start, system, mode: int, energy: float) -> None:
    """ValueError naming `start` unless it is a verified Mode of `system`'s parameter
    values, of `mode`, at `energy`."""
    if not isinstance(start, Mode):
        raise TypeError(f"start must be a lsm_ocp.Mode, got {type(start).__name__}.")
    problems = []
    if start.mode != mode:
        problems.append(f"it is of mode {start.mode}, not {mode}")
    if abs(start.energy - energy) > 1e-9 * energy:
        problems.append(f"its energy is {start.energy:g} J, not {energy:g} J")
    if start.params.shape != system.param_vector().shape or any(
        start.params != system.param_vector()
    ):
        problems.append("its parameter values are not the system's")
    if not start.verified:
        problems.append("it is not verified")
    if problems:
        raise ValueError("start cannot begin this continuation: " + "; ".join(problems) + ".")
