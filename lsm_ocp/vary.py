"""`trace_parameter`: one mode at fixed energy followed as a system parameter varies.

It checks the request (and, for a resume, that the file holds the same one), takes its
start (by default `solve_mode` on the nominal system: the member of the family at that
energy) and runs the continuation of `continuation.parameter`. It sits beside
`solve_mode`, which it uses; the continuation itself sits in the continuation layer.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import warnings
from pathlib import Path

import numpy as np

from . import interrupts
from .checks import check_mode, positive
from .continuation.options import MAX_STEPS, ContinuationOptions
from .continuation.parameter import ParameterProblem, trace_from_mode
from .continuation.parameter_family import ParameterFamily, load_parameter_family
from .errors import FileError
from .io.files import (
    another_run,
    check_output,
    check_writable,
    locked,
    nothing_to_resume,
    same_file,
)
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
    resume=None,
    overwrite: bool = False,
) -> ParameterFamily:
    """Follow the brake orbit of linear mode `mode` at `energy` (J above the equilibrium,
    re-evaluated at every parameter value) as `parameter` goes from its value in `system`
    to `stop`, above or below it.

    parameter : a name of `system.params` ("stiffness"; a vector parameter's equal entries
        move together) or one entry "stiffness[2]" (from 1), as the atlas's grid keys
    stop : the parameter value to reach (not the start value)
    start : a verified Mode of `system` (its parameter values) at `energy`; by default
        `solve_mode(system, mode, energy)`, the member of family `mode`
    max_step : the largest step in the parameter (its units); default |stop - start| / 10
    options : `ContinuationOptions` (branch guard tolerances, verification)
    locate_tol : special points are located to this width in the parameter (its units)
    progress : a progress line on stderr (and that of the default start's trace)
    checkpoint : a path the family is rewritten to (atomically) after every orbit and
        at the end, locked against other writers meanwhile; checked before any work, a
        file there that holds modes replaced only with `overwrite=True` (or if `resume`)
    resume : a file of this continuation to go on with (an interrupted or killed run's
        checkpoint; may be `checkpoint` itself): the same model, parameter, mode, energy,
        stop, max_step and options (None: the file's) and locate_tol, else FileError
        naming what differs; the result is the uninterrupted run's. A file whose
        continuation ended is returned as it is (a warning says so); a missing file, or
        one without the continuation's state (written before it was stored), is refused.

    Returns a `ParameterFamily`: `parameter_values` (N,), `modes` (each verified, a mode
    of `system` with the parameter at that value), `multipliers`, `stable`, `stop` and
    `special_points` (`ParameterPoint`: branch points, folds (passed by pseudo-arclength
    in (w, p)), stability changes, period doublings, Krein collisions). ValueError or
    TypeError naming the argument for a bad request.
    """
    asked_step = max_step  # None: the default, or on resume the file's
    mode, energy, entry, stop, max_step = _checked(system, mode, energy, parameter, stop, max_step)
    locate_tol = positive("locate_tol", locate_tol)
    if checkpoint is not None and not same_file(checkpoint, resume):
        check_writable(check_output(checkpoint, "checkpoint"), overwrite)
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        saved, asked = None, (entry, mode, energy, stop, asked_step, locate_tol, options)
        if resume is not None:
            saved = _resumable(resume, system, asked, start)
            if saved.stop.ended:
                return _ended(saved, resume, checkpoint)
            max_step = saved.max_step
        problem, start = _problem(system, entry, mode, energy, options, start, saved, progress)
        run = (stop, max_step, locate_tol, progress, checkpoint)
        with interrupts.deferred(), blas_single_threaded():
            return trace_from_mode(problem, start, *run, saved=saved)


def _problem(system, entry, mode, energy, options, start, saved, progress):
    """(the `ParameterProblem`, its checked start): with the `saved` family's options and
    first mode on resume, else with `options` (None: the defaults) from `start` (None:
    `solve_mode`, the member of family `mode` at `energy`)."""
    if saved is not None:
        options, start = saved.options, saved.modes[0]
    options = options or ContinuationOptions()
    if start is None:
        start = solve_mode(system, mode, energy, options=options, progress=progress)
    _check_start(start, system, mode, energy)
    return ParameterProblem(system, entry, mode, energy, options), start


def _resumable(path, system, request, start) -> ParameterFamily:
    """The family in the file `path` to go on with: the `request` (entry, mode, energy,
    stop, max_step or None, locate_tol, options or None; None for the file's) and the
    `start` (if given) those it was traced with; FileError naming what differs (the
    model is checked as the file is read), or where the file is missing or holds no
    state to go on from (written before the state was stored)."""
    if not Path(path).exists():  # a folder there is refused by the reader
        raise nothing_to_resume(path)
    saved = load_parameter_family(path, system)
    entry, mode, energy, stop, max_step, locate_tol, options = request
    asked = [
        ("parameter", entry.label, saved.parameter),
        ("mode", mode, saved.mode),
        ("energy", energy, saved.energy),
        ("stop", stop, saved.stop_value),
        ("max_step", saved.max_step if max_step is None else max_step, saved.max_step),
        ("locate_tol", locate_tol, saved.locate_tol),
    ]
    differences = [item for item in asked if item[1] != item[2]]
    differences += saved.options.differences(options or saved.options)
    first = saved.modes[0] if saved.modes else None
    if start is not None and not (first and np.array_equal(start.unknowns, first.unknowns)):
        differences.append("the start given is not the file's first mode")
    if differences:
        remedy = "Resume with the file's request, or start a new file."
        raise another_run(path, "run", differences, remedy)
    if not saved.stop.ended and (saved.state is None or first is None):
        raise FileError(
            f"cannot resume {path}: it holds no state of the continuation to go on from "
            "(written by an lsm_ocp before resume of continuations in a parameter); read "
            "it with load_parameter_family, or start a new file (overwrite=True, CLI --force)."
        )
    return saved


def _ended(saved: ParameterFamily, path, checkpoint) -> ParameterFamily:
    """A resumed family whose continuation had ended, as it is (written to another
    `checkpoint`), with a warning saying so."""
    warnings.warn(
        f"{path}: its continuation had ended ({saved.stop.message}); nothing to resume, "
        "the family is the file's",
        stacklevel=3,
    )
    if checkpoint is not None and not same_file(checkpoint, path):
        saved.save(checkpoint, overwrite=True)
    return saved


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
