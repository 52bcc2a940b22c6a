"""The grid of a sweep: its axes (one swept parameter entry each) and the parameter
values of a cell (a tuple of indices, one per axis)."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..model.system import MechanicalSystem

__all__ = ["Axis", "cell_params", "cell_system", "grid_axes"]


@dataclass(frozen=True)
class Axis:
    """One swept parameter entry: `label` as given ("stiffness[2]"), its dimension name
    ("stiffness_2"), the parameter `name`, the 0-based `entry` of a vector parameter
    (None: the whole parameter, every entry set to the value), and the `values`."""

    label: str
    dim: str
    name: str
    entry: int | None
    values: tuple

    def to_dict(self) -> dict:
        return {"label": self.label, "values": list(self.values)}


_LABEL = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[\s*(\d+)\s*\])?\s*$")
_RESERVED = {"mode", "energy", "coordinate", "point"}


def grid_axes(system: MechanicalSystem, grid) -> list[Axis]:
    """The axes of `grid` (a mapping label -> values) for `system`; ValueError naming
    what is wrong."""
    if not hasattr(grid, "items") or not grid:
        raise ValueError(
            "grid must be a mapping from parameter labels to values, e.g. "
            "{'stiffness': [5, 10, 15], 'rest_angle': [0, 0.5]}."
        )
    axes, taken = [], set()
    sizes = dict(zip(system.param_names, system.param_sizes, strict=True))
    for label, values in grid.items():
        match = _LABEL.match(str(label))
        if match is None or match.group(1) not in sizes:
            raise ValueError(
                f"grid key {label!r} is not a parameter of {system.name}: give one of "
                f"{list(system.param_names)}, or one entry of a vector parameter as NAME[i] "
                "(i from 1)."
            )
        name, index = match.group(1), match.group(2)
        size = sizes[name]
        if index is not None:
            entry = int(index) - 1
            if size == 1:
                raise ValueError(f"grid key {label!r}: {name} is a scalar parameter, use {name!r}.")
            if not 0 <= entry < size:
                raise ValueError(
                    f"grid key {label!r}: {name} has entries {name}[1] .. {name}[{size}]."
                )
        else:
            entry = None
        entries = set(range(size)) if entry is None else {entry}
        if any((name, e) in taken for e in entries):
            raise ValueError(f"grid key {label!r} sets an entry of {name} another key sets too.")
        taken |= {(name, e) for e in entries}
        dim = name if entry is None else f"{name}_{entry + 1}"
        if dim in _RESERVED:
            raise ValueError(f"grid key {label!r}: the dimension {dim!r} is reserved.")
        axes.append(
            Axis(
                f"{name}[{entry + 1}]" if entry is not None else name,
                dim,
                name,
                entry,
                _axis_values(label, values),
            )
        )
    return axes


def _axis_values(label, values) -> tuple:
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"grid[{label!r}] must be a list of numbers, got {values!r}.") from None
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)):
        raise ValueError(f"grid[{label!r}] must be a non-empty list of finite numbers.")
    if np.unique(array).size != array.size:
        raise ValueError(f"grid[{label!r}] has repeated values: {array.tolist()}.")
    return tuple(float(v) for v in array)


def cell_params(system: MechanicalSystem, axes, cell) -> dict:
    """The parameter values (JSON-ready) of the grid cell with indices `cell`, the
    others as in `system`."""
    values = {}
    for axis, index in zip(axes, cell, strict=True):
        value = axis.values[index]
        current = values.get(axis.name, system.params[axis.name])
        if axis.entry is None:
            values[axis.name] = [value] * np.size(current) if np.ndim(current) else value
        else:
            current = list(np.ravel(current))
            current[axis.entry] = value
            values[axis.name] = current
    return values


def cell_system(system: MechanicalSystem, params: dict) -> MechanicalSystem:
    """`system` with the parameter values `params` of a cell (`cell_params`)."""
    return system.with_params(
        **{k: (np.asarray(v, dtype=float) if isinstance(v, list) else v) for k, v in params.items()}
    )
