"""Checks of the options users pass (API and CLI alike): lsm_ocp's own TypeError or
ValueError naming the option and the value, before anything reaches CasADi.

A *kind* (`check_kind`, and the TOML spec readers) says what a value must be: `bool`
(true or false), `int` (a whole number, not a float nor a bool), `float` (a number: an
int or a float, not a bool), `str`, `dict` (a table), `[kind]` (a list, tuple or 1-D
array whose every entry is of that kind), or a tuple of kinds (any one of them).
"""

from __future__ import annotations

import math
import numbers
import signal

import numpy as np

from .numerics.collocation import Mesh

__all__ = [
    "MAX_SAMPLES",
    "check_count",
    "check_kind",
    "check_mesh",
    "check_mode",
    "positive",
    "signal_name",
]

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


_KIND_NAMES = {  # kind -> (one, several)
    bool: ("a bool (true or false)", "bools (true or false)"),
    int: ("an int (a whole number)", "ints (whole numbers)"),
    float: ("a number", "numbers"),
    str: ("a str", "strs"),
    dict: ("a table", "tables"),
}


def _entries(value):
    """The entries of a list, tuple or 1-D array (None for anything else)."""
    if isinstance(value, np.ndarray):
        return value.tolist() if value.ndim == 1 else None
    return list(value) if isinstance(value, (list, tuple)) else None


def _fits(value, kind) -> bool:
    if isinstance(kind, tuple):
        return any(_fits(value, option) for option in kind)
    if isinstance(kind, list):
        entries = _entries(value)
        return entries is not None and all(_fits(entry, kind[0]) for entry in entries)
    if kind is bool:
        return isinstance(value, (bool, np.bool_))
    if isinstance(value, (bool, np.bool_)):
        return False
    number = {float: numbers.Real, int: numbers.Integral}.get(kind, kind)
    return isinstance(value, number)


def _kind_text(kind, plural: bool = False) -> str:
    """How a message names `kind` ("a list of numbers")."""
    if isinstance(kind, tuple):
        return " or ".join(_kind_text(option, plural) for option in kind)
    if isinstance(kind, list):
        return f"{'lists' if plural else 'a list'} of {_kind_text(kind[0], True)}"
    return _KIND_NAMES[kind][plural]


def _converted(value, kind):
    if isinstance(kind, tuple):
        kind = next(option for option in kind if _fits(value, option))
    if isinstance(kind, list):
        return [_converted(entry, kind[0]) for entry in _entries(value)]
    return {float: float, int: int, bool: bool}.get(kind, lambda v: v)(value)


def check_kind(name: str, value, kind):
    """`value` if it is of `kind` (see the module), its entries as Python values (a list
    for a list kind, floats for float); TypeError naming `name` and the kind otherwise."""
    if not _fits(value, kind):
        raise TypeError(
            f"{name} must be {_kind_text(kind)}, got {value!r} ({type(value).__name__})."
        )
    return _converted(value, kind)
