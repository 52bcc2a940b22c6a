"""The grid of a sweep: its axes (one swept parameter entry each) and the parameter
values of a cell (a tuple of indices, one per axis)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.entries import ParameterEntry, parameter_entry
from ..model.system import MechanicalSystem

__all__ = [
    "MAX_AXIS_VALUES",
    "MAX_CELLS",
    "Axis",
    "cell_params",
    "cell_system",
    "check_grid_size",
    "grid_axes",
    "grid_differences",
]

MAX_AXIS_VALUES = 10_000
"""Most values one axis of a sweep grid may have."""

MAX_CELLS = 100_000
"""Most cells (the product of the axes' numbers of values) a sweep grid may have: each
cell is a task per mode, and the atlas holds arrays of cells x modes x energies (x
coordinates) in memory. Split a larger sweep into several, each with its own file."""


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
        found = parameter_entry(system, label, "grid key")
        name, entry = found.name, found.entry
        entries = set(range(sizes[name])) if entry is None else {entry}
        if any((name, e) in taken for e in entries):
            raise ValueError(f"grid key {label!r} sets an entry of {name} another key sets too.")
        taken |= {(name, e) for e in entries}
        if found.dim in _RESERVED:
            raise ValueError(f"grid key {label!r}: the dimension {found.dim!r} is reserved.")
        axes.append(Axis(found.label, found.dim, name, entry, _axis_values(label, values)))
    check_grid_size({axis.label: len(axis.values) for axis in axes})
    return axes


def check_grid_size(sizes: dict) -> None:
    """ValueError unless each axis (label -> its number of values) has at most
    MAX_AXIS_VALUES values and the grid at most MAX_CELLS cells."""
    for label, size in sizes.items():
        if size > MAX_AXIS_VALUES:
            raise ValueError(
                f"grid[{label!r}] has {size} values, more than the {MAX_AXIS_VALUES} an axis "
                "may have (lsm_ocp.scale.grid.MAX_AXIS_VALUES): sweep a coarser grid."
            )
    cells = math.prod(sizes.values())
    if cells > MAX_CELLS:
        product = " x ".join(f"{size} ({label})" for label, size in sizes.items())
        raise ValueError(
            f"the grid has {product} = {cells} cells, more than the {MAX_CELLS} a sweep may "
            "have (lsm_ocp.scale.grid.MAX_CELLS): sweep a coarser grid, or split it into "
            "several sweeps, each with its own file."
        )


def grid_differences(stored: list, asked: list) -> list[str]:
    """What differs between two grids given as `Axis.to_dict` lists (a file's and the
    one asked for): the axes, or per axis the values, in words."""
    labels = [g["label"] for g in stored], [g["label"] for g in asked]
    if labels[0] != labels[1]:
        return [f"grid axes {', '.join(labels[0])} in the file, {', '.join(labels[1])} asked"]
    differences = []
    for file_axis, asked_axis in zip(stored, asked, strict=True):
        file_values, asked_values = file_axis["values"], asked_axis["values"]
        if file_values == asked_values:
            continue
        only_file = [v for v in file_values if v not in asked_values]
        only_asked = [v for v in asked_values if v not in file_values]
        which = [
            f"{_listed(values)} only {where}"
            for values, where in ((only_file, "in the file"), (only_asked, "asked"))
            if values
        ] or ["the same values in another order"]
        differences.append(
            f"grid {file_axis['label']}: {len(file_values)} values in the file, "
            f"{len(asked_values)} asked ({'; '.join(which)})"
        )
    return differences


def _listed(values, shown: int = 6) -> str:
    text = ", ".join(f"{v:.12g}" for v in values[:shown])
    return text + (f", ... ({len(values)} in all)" if len(values) > shown else "")


def _axis_values(label, values) -> tuple:
    """The values of one axis as floats; ValueError unless they are numbers (not
    strings nor bools), finite, distinct and at least one."""
    try:
        array = np.asarray(values)
    except ValueError:  # a ragged list
        array = np.asarray([None])
    if array.size and array.dtype.kind not in "iuf":
        raise ValueError(f"grid[{label!r}] must be a list of numbers, got {values!r}.")
    array = array.astype(float)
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
        current = values.get(axis.name, system.params[axis.name])
        values[axis.name] = ParameterEntry(axis.name, axis.entry).set(current, axis.values[index])
    return values


def cell_system(system: MechanicalSystem, params: dict) -> MechanicalSystem:
    """`system` with the parameter values `params` of a cell (`cell_params`)."""
    return system.with_params(
        **{k: (np.asarray(v, dtype=float) if isinstance(v, list) else v) for k, v in params.items()}
    )
