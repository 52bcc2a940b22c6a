"""A special point of an energy family followed in a system parameter, as a value:
`SpecialCurve` and its file.

The file is JSON lines (`io.write_records`, kind "special curve"): a header with the
nominal model (serialized), the parameter's label, the point's kind and its family's
mode, the tolerances and options, then one record per curve point (its parameter value,
the verified orbit at the point and how its defining condition was held), then the
stop. Each orbit is a mode of the stored model with that parameter value
(`ParameterEntry.applied`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..io.files import package_version, write_records
from ..model.entries import ParameterEntry
from ..model.system import MechanicalSystem
from .family import PointKind
from .options import ContinuationOptions
from .parameter_family import ParameterSequence, ParameterStop

__all__ = ["SpecialCurve", "load_special_curve"]

KIND = "special curve"  # the file kind


@dataclass
class SpecialCurve(ParameterSequence):
    """A special point (`kind`: branch point, stability change, period doubling or Krein
    collision) of family `mode` followed as the parameter `entry` goes from
    `start_value` towards `stop_value`: at each parameter value the energy (J above
    V(qbar) there) where the point's defining condition holds, and the orbit there.

    modes : the verified orbit at each curve point (a Mode of `system` with the
        parameter at that value, with its multipliers); values : the parameter values
    conditions : one dict per point saying how its condition was held: "bracket" [E_lo,
        E_hi] (J), at most `energy_tol` wide, across which the test function changes
        sign on the orbit's mesh ("test": its values there); "settled": the sign change
        is also inside [E - settle, E + settle] on the mesh of twice the intervals;
        "confirmed": an integration independent of the collocation (the shooting
        determinant, or the CVODES monodromy) changes sign across [E - check, E + check]
    family_point : the family's `SpecialPoint` (as a dict) the curve starts from
    stop : a `ParameterStop`; options : the `ContinuationOptions` of guards and checks
    """

    system: MechanicalSystem
    system_info: dict
    entry: ParameterEntry
    kind: PointKind
    mode: int
    family_point: dict
    start_value: float
    stop_value: float
    max_step: float
    energy_tol: float
    options: ContinuationOptions = field(default_factory=ContinuationOptions)
    modes: list = field(default_factory=list)
    values: list = field(default_factory=list)
    conditions: list = field(default_factory=list)
    stop: ParameterStop = field(default_factory=ParameterStop)
    timings: dict = field(default_factory=dict)
    package_version: str = field(default_factory=package_version)

    @property
    def energies(self) -> np.ndarray:
        """(N,) the energy (J above V(qbar) at that parameter value) of each point."""
        return np.array([m.energy for m in self.modes], dtype=float)

    @property
    def periods(self) -> np.ndarray:
        """(N,) the period T (s) of the orbit at each point."""
        return np.array([m.period for m in self.modes], dtype=float)

    @property
    def multipliers(self) -> np.ndarray:
        """(N, 2n) complex Floquet multipliers of the orbit at each point."""
        rows = [m.multipliers for m in self.modes]
        return np.array(rows, dtype=complex).reshape(len(self), 2 * self.system.n)

    @property
    def all_confirmed(self) -> bool:
        """Every point's sign change is seen by the independent integration and settled
        on the finer mesh."""
        return all(c["confirmed"] and c["settled"] for c in self.conditions)

    def summary(self) -> str:
        """A few lines for people: the point, the span, the stop, the checks."""
        values, energies = self.parameter_values, self.energies
        span = (
            f"{self.parameter} = {values[0]:.6g} .. {values[-1]:.6g}, "
            f"E = {energies[0]:.8g} .. {energies[-1]:.8g} J"
            if len(self)
            else "none"
        )
        widths = [c["bracket"][1] - c["bracket"][0] for c in self.conditions]
        return "\n".join(
            [
                f"{self.system_info['name']} family {self.mode}: {self.kind.value} followed "
                f"in {self.parameter}, {len(self)} points, {span} (asked "
                f"{self.stop_value:g})",
                f"  stop: {self.stop.message}",
                f"  worst closure {np.max(self.closures) if len(self) else float('nan'):.2e}, "
                f"all verified: {self.all_verified}; widest energy bracket "
                f"{max(widths, default=float('nan')):.1e} J; settled and confirmed "
                f"independently: {self.all_confirmed}",
            ]
        )

    # -- files --------------------------------------------------------------------------

    def header(self) -> dict:
        """The fields fixed when the curve starts, with the nominal model."""
        return {
            "system": self.system_info,
            "model": self.system.serialize(),
            "parameter": self.entry.to_dict(),
            "kind": self.kind.name,
            "mode": self.mode,
            "family_point": self.family_point,
            "start_value": self.start_value,
            "stop_value": self.stop_value,
            "max_step": self.max_step,
            "energy_tol": self.energy_tol,
            "options": self.options.to_dict(),
            "package_version": self.package_version,
        }

    def save(self, path, overwrite: bool = False) -> None:
        """Write the curve (its model, every point's orbit, value and condition, the stop)
        as one file, atomically; a file holding modes is replaced only with
        `overwrite=True`."""
        records = [
            {"mode": mode.to_dict(), "value": value, "condition": condition}
            for value, mode, condition in zip(self.values, self.modes, self.conditions, strict=True)
        ]
        records.append({"stop": self.stop.to_dict(), "timings": self.timings})
        write_records(path, KIND, self.header(), records, overwrite=overwrite)

    @classmethod
    def load(cls, path, system: MechanicalSystem | None = None) -> SpecialCurve:
        """Read a file written by `save`; its orbits are of the model stored in it
        (`system`, if given, must be that model)."""
        return cls.read(path, KIND, system, _curve_of, _read_record)


def _curve_of(cls, header, system) -> SpecialCurve:
    """The SpecialCurve (no points yet) of a file's header."""
    return cls(
        system=system,
        system_info=dict(header["system"]),
        entry=ParameterEntry.from_dict(header["parameter"]),
        kind=PointKind[header["kind"]],
        mode=int(header["mode"]),
        family_point=dict(header["family_point"]),
        start_value=float(header["start_value"]),
        stop_value=float(header["stop_value"]),
        max_step=float(header["max_step"]),
        energy_tol=float(header["energy_tol"]),
        options=ContinuationOptions.from_dict(header["options"]),
        package_version=str(header.get("package_version", "unknown")),
    )


def _read_record(curve: SpecialCurve, record: dict) -> None:
    """Add a file record to `curve`: a point at its parameter value, or the stop."""
    if "mode" in record:
        curve.add_mode(record)
        curve.conditions.append(dict(record["condition"]))
        return
    curve.stop = ParameterStop.from_dict(record["stop"])
    curve.timings = dict(record.get("timings") or {})


def load_special_curve(path, system: MechanicalSystem | None = None) -> SpecialCurve:
    """Read a file written by `SpecialCurve.save`; see `SpecialCurve.load`."""
    return SpecialCurve.load(path, system)
