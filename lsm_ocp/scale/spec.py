"""Sweep specs: the arguments of `sweep` and the outputs, from a TOML file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.specs import read_spec, spec_outputs, spec_system, spec_value

__all__ = ["read_sweep_spec"]


def read_sweep_spec(path) -> tuple[dict, dict]:
    """(keyword arguments of `sweep`, outputs) from a TOML spec.

    Keys: ``system`` (built-in name or path/to/file.py:function, relative to the spec's
    folder), ``energy_max``, optional ``modes``, ``energies``, ``max_step``, ``families``;
    tables ``[nominal]`` (parameter values set before sweeping), ``[grid]`` (label =
    [values], or label = {start, stop, num}: evenly spaced, both ends included; quote
    labels with brackets: "stiffness[2]" = [...]) and ``[output]`` with ``file`` (.nc or
    .zarr, default the spec's name with .nc) and ``figure`` (optional), paths relative to
    the spec's folder. Outputs: {"file": Path, "figure": Path or None}.
    """

    path = Path(path)
    spec = read_spec(
        path,
        "sweep",
        {"system": "system", "energy_max": "energy_max", "grid": "[grid]"},
        {
            "modes": "modes",
            "energies": "energies",
            "max_step": "max_step",
            "families": "families",
            "nominal": "[nominal]",
            "output": "[output]",
        },
    )
    system = spec_system(path, spec)
    grid = {}
    for label, values in spec_value(path, spec, "grid", dict).items():
        if isinstance(values, dict):
            if set(values) != {"start", "stop", "num"}:
                raise ValueError(
                    f"{path}: [grid] {label} = {values!r}: give a list of values or "
                    "{start = ..., stop = ..., num = ...}."
                )
            values = np.linspace(
                float(values["start"]), float(values["stop"]), int(values["num"])
            ).tolist()
        elif not isinstance(values, list):
            raise ValueError(f"{path}: [grid] {label} must be a list of numbers, got {values!r}.")
        grid[label] = values
    arguments = {
        "system": system,
        "grid": grid,
        "energy_max": float(spec_value(path, spec, "energy_max", (int, float))),
    }
    if "modes" in spec:
        arguments["modes"] = list(spec_value(path, spec, "modes", list))
    if "energies" in spec:
        arguments["energies"] = list(spec_value(path, spec, "energies", list))
    if "max_step" in spec:
        arguments["max_step"] = float(spec_value(path, spec, "max_step", (int, float)))
    if "families" in spec:
        if not isinstance(spec["families"], bool):
            raise ValueError(f"{path}: families must be true or false.")
        arguments["families"] = spec["families"]
    outputs = spec_outputs(path, spec, {"file": ".nc", "figure": None})
    return arguments, outputs
