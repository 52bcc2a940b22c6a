"""Checks of the options users pass (API and CLI alike): lsm_ocp's own TypeError or
ValueError naming the option and the value, before anything reaches CasADi."""

from __future__ import annotations

import math
import numbers
import signal

from .numerics.collocation import Mesh

__all__ = ["MAX_SAMPLES", "check_count", "check_mesh", "check_mode", "positive", "signal_name"]

MAX_SAMPLES = 1_000_000
"""The most samples of one orbit evaluated in one call (`Mode.sample`, a trajectory
export): (samples, n) arrays of q, qdot and p, and a CSV of about 40 MB per million rows
and coordinate; a finer sampling than this is never needed to draw or follow a period."""


def positive(name: str, value, unit: str = "") -> float:
    """`value` as a float > 0 and finite; TypeError for a non-number, ValueError else."""
    if value is None:
        raise ValueError(f"{name} is required: a positive number{f' of {unit}' if unit else ''}.")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number{f' of {unit}' if unit else ''}, got {value!r}.")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(
            f"{name} must be a positive, finite number{f' of {unit}' if unit else ''}, "
            f"got {value!r}."
        )
    return value


def check_count(name: str, value, least: int, most: int) -> int:
    """`value` (an integer, or a float of integral value) as an int in [least, most];
    TypeError for a non-integer, ValueError else
    (naming `name` and the bound)."""
    integral = isinstance(value, numbers.Real) and float(value).is_integer()
    if isinstance(value, bool) or not integral:
        raise TypeError(f"{name} must be an integer from {least} to {most}, got {value!r}.")
    if not least <= value <= most:
        raise ValueError(
            f"{name} must be an integer from {least} to {most}, got {value!r}"
            + (" (the bound keeps memory and time within reach)." if value > most else ".")
        )
    return int(value)


def check_mode(mode, system) -> int:
    """A linear mode number 1..n of `system`."""
    if isinstance(mode, bool) or not isinstance(mode, numbers.Integral):
        if not (isinstance(mode, numbers.Real) and float(mode).is_integer()):
            raise TypeError(f"mode must be an integer from 1 to {system.n}, got {mode!r}.")
    if not 1 <= mode <= system.n:
        raise ValueError(
            f"mode must be an integer from 1 to {system.n} for {system.name}, got {mode!r}."
        )
    return int(mode)


def check_mesh(mesh) -> Mesh:
    if not isinstance(mesh, Mesh):
        raise TypeError(
            f"mesh must be a lsm_ocp.Mesh (e.g. Mesh(intervals=20, degree=6)), got {mesh!r}."
        )
    return mesh


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name
