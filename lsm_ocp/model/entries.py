"""One parameter entry of a system, named by a label: "stiffness" (a scalar parameter, or
every entry of a vector one) or "stiffness[2]" (the second entry, counted from 1); and a
straight path through several entries at once (`ParameterPath`, the design's homotopy).

The atlas's axes (`scale.grid`) and the continuation in a parameter
(`continuation.parameter`) read and set parameters through them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .system import MechanicalSystem

__all__ = ["ParameterEntry", "ParameterPath", "parameter_entry"]

_LABEL = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[\s*(\d+)\s*\])?\s*$")


@dataclass(frozen=True)
class ParameterEntry:
    """A parameter `name` of a system and the 0-based `entry` of a vector parameter
    (None: the whole parameter, every entry set to one value)."""

    name: str
    entry: int | None = None

    @property
    def label(self) -> str:
        """ "stiffness", or "stiffness[2]" for entry 1 (counted from 1)."""
        return self.name if self.entry is None else f"{self.name}[{self.entry + 1}]"

    @property
    def dim(self) -> str:
        """A name without brackets: "stiffness", or "stiffness_2"."""
        return self.name if self.entry is None else f"{self.name}_{self.entry + 1}"

    def set(self, current, value: float):
        """The parameter's new value (float, or a list for a vector parameter) with this
        entry of `current` (its present value) set to `value`."""
        if self.entry is None:
            return [value] * np.size(current) if np.ndim(current) else value
        current = list(np.ravel(current))
        current[self.entry] = value
        return current

    def value_in(self, system: MechanicalSystem) -> float:
        """This entry's value in `system`; ValueError for a whole vector parameter whose
        entries differ (one entry is to be named then)."""
        values = np.ravel(system.params[self.name])
        if self.entry is not None:
            return float(values[self.entry])
        if np.ptp(values) > 0:
            raise ValueError(
                f"{self.name} of {system.name} has entries of different values "
                f"{values.tolist()}: name one of them as {self.name}[i] (i from 1)."
            )
        return float(values[0])

    def applied(self, system: MechanicalSystem, value: float) -> MechanicalSystem:
        """`system` with this entry set to `value` (`MechanicalSystem.with_params`)."""
        new = self.set(system.params[self.name], float(value))
        return system.with_params(**{self.name: np.asarray(new, dtype=float)})

    def to_dict(self) -> dict:
        """The file form: {"name", "entry" (0-based, or null)}."""
        return {"name": self.name, "entry": self.entry}

    @classmethod
    def from_dict(cls, data) -> ParameterEntry:
        entry = data["entry"]
        return cls(str(data["name"]), None if entry is None else int(entry))


@dataclass(frozen=True, eq=False)
class ParameterPath:
    """The straight homotopy theta(t) = start + t (end - start), t in [0, 1] (unitless),
    through the entries `index` (m,) of the stacked parameter vector
    (`MechanicalSystem.param_vector`); the other entries keep their values in the system
    it is applied to. It stands where a `ParameterEntry` does in the continuation in a
    parameter (`label`, `applied`, `value_in`), with t as the parameter. `labels` (m,)
    name the entries ("stiffness[2]")."""

    index: np.ndarray
    start: np.ndarray
    end: np.ndarray
    labels: tuple[str, ...]

    label = "t"  # the continuation's parameter: the fraction of the way from start to end
    dim = "t"

    def __post_init__(self):
        for name in ("index", "start", "end"):
            object.__setattr__(self, name, np.array(getattr(self, name), dtype=float).ravel())
        object.__setattr__(self, "index", self.index.astype(int))
        if not self.index.size == self.start.size == self.end.size == len(self.labels):
            raise ValueError(
                "ParameterPath: index, start, end and labels must have one entry per moved "
                f"parameter entry, got {self.index.size}, {self.start.size}, "
                f"{self.end.size}, {len(self.labels)}."
            )
        if np.array_equal(self.start, self.end):
            raise ValueError("ParameterPath: start and end are equal, the path has no length.")

    def entries_at(self, t: float) -> np.ndarray:
        """(m,) the moved entries at t: exactly `start` at 0 and `end` at 1."""
        return (1.0 - float(t)) * self.start + float(t) * self.end

    def applied(self, system: MechanicalSystem, t: float) -> MechanicalSystem:
        """`system` with the path's entries at t (`MechanicalSystem.with_params`)."""
        theta = system.param_vector()
        theta[self.index] = self.entries_at(t)
        return system.with_params(**system.params_from_vector(theta))

    def value_in(self, system: MechanicalSystem) -> float:
        """The t of `system`'s entries; ValueError where they are off the path."""
        values = system.param_vector()[self.index]
        direction = self.end - self.start
        t = float(np.dot(values - self.start, direction) / np.dot(direction, direction))
        miss = np.abs(values - self.entries_at(t))
        if np.any(miss > 1e-12 * np.maximum(1.0, np.abs(values))):
            moved = dict(zip(self.labels, values.tolist(), strict=True))
            raise ValueError(
                f"{system.name}'s parameters {moved} are not on the path from the start "
                "to the end values."
            )
        return t


def parameter_entry(system: MechanicalSystem, label, what: str) -> ParameterEntry:
    """The `ParameterEntry` of `label` for `system`; ValueError naming `what` (e.g.
    "grid key 'k'", "parameter") where the label is not a parameter or entry of it."""
    sizes = dict(zip(system.param_names, system.param_sizes, strict=True))
    match = _LABEL.match(str(label))
    if match is None or match.group(1) not in sizes:
        raise ValueError(
            f"{what} {label!r} is not a parameter of {system.name}: give one of "
            f"{list(system.param_names)}, or one entry of a vector parameter as NAME[i] "
            "(i from 1)."
        )
    name, index = match.group(1), match.group(2)
    size = sizes[name]
    if index is None:
        return ParameterEntry(name)
    entry = int(index) - 1
    if size == 1:
        raise ValueError(f"{what} {label!r}: {name} is a scalar parameter, use {name!r}.")
    if not 0 <= entry < size:
        raise ValueError(f"{what} {label!r}: {name} has entries {name}[1] .. {name}[{size}].")
    return ParameterEntry(name, entry)
