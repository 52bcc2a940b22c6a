"""Sweep specs: the arguments of `sweep` and the outputs, from a TOML file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..continuation.options import too_many_steps
from ..errors import FileError
from ..io.specs import read_spec, spec_entries, spec_outputs, spec_system, spec_table
from .grid import MAX_AXIS_VALUES, check_grid_size, grid_axes

__all__ = ["read_sweep_spec"]

_SCHEMA = {
    "system": str,
    "energy_max": float,
    "grid": dict,
    "modes": [int],
    "energies": [float],
    "max_step": float,
    "families": bool,
    "nominal": dict,
    "output": dict,
}
_SPACED = {"start": float, "stop": float, "num": int}  # a grid axis of evenly spaced values


def read_sweep_spec(path) -> tuple[dict, dict]:
    """(keyword arguments of `sweep`, outputs) from a TOML spec.

    Keys: ``system`` (built-in name or path/to/file.py:function, relative to the spec's
    folder), ``energy_max``, optional ``modes``, ``energies``, ``max_step``, ``families``;
    tables ``[nominal]`` (parameter values set before sweeping), ``[grid]`` (label =
    [values], or label = {start, stop, num}: evenly spaced, both ends included; quote
    labels with brackets: "stiffness[2]" = [...]) and ``[output]`` with ``file`` (.nc or
    .zarr, default the spec's name with .nc) and ``figure`` (optional), paths relative to
    the spec's folder. Outputs: {"file": Path, "figure": Path or None}. Every value is
    type-checked and the grid's size bounded (`grid.MAX_AXIS_VALUES`, `grid.MAX_CELLS`)
    before anything is allocated: FileError naming the file and the key.
    """
    path = Path(path)
    spec = read_spec(
        path, _SCHEMA, {"system": "system", "energy_max": "energy_max", "grid": "[grid]"}
    )
    _check_steps(path, spec)
    system = spec_system(path, spec)
    arguments = {"system": system, "grid": _spec_grid(path, system, spec["grid"])}
    arguments |= {
        key: spec[key]
        for key in ("energy_max", "modes", "energies", "max_step", "families")
        if key in spec
    }
    outputs = spec_outputs(path, spec, {"file": ".nc", "figure": None})
    return arguments, outputs


def _check_steps(path, spec) -> None:
    """FileError naming the spec's max_step where reaching energy_max takes more steps
    of it than a trace may take (`continuation.options.MAX_STEPS`)."""
    if spec.get("max_step", 0) > 0:
        problem = too_many_steps(spec["max_step"], spec["energy_max"])
        if problem:
            raise FileError(f"{path}: {problem} (the spec's max_step), or a lower energy_max.")


def _spec_grid(path, system, table: dict) -> dict:
    """{label: list of values} of the spec's [grid], checked (labels, values, size)."""
    axes = spec_entries(path, table, ([float], dict), "[grid]")
    for label, values in axes.items():
        if isinstance(values, dict):
            axes[label] = spec_table(path, values, _SPACED, f"[grid] {label}", tuple(_SPACED))
            num = axes[label]["num"]
            if not 1 <= num <= MAX_AXIS_VALUES:
                raise FileError(
                    f"{path}: [grid] {label} num = {num}: give from 1 to {MAX_AXIS_VALUES} "
                    "values (lsm_ocp.scale.grid.MAX_AXIS_VALUES)."
                )
    try:
        check_grid_size({k: v["num"] if isinstance(v, dict) else len(v) for k, v in axes.items()})
        grid = {
            label: np.linspace(v["start"], v["stop"], v["num"]).tolist()
            if isinstance(v, dict)
            else v
            for label, v in axes.items()
        }
        grid_axes(system, grid)
    except ValueError as error:
        raise FileError(f"{path}: [grid]: {error}") from None
    return grid
