"""One mode followed in a parameter at fixed energy, as a value: `ParameterFamily`, its
stop (`ParameterStop`, `ParameterStopKind`) and its file.

The file is JSON lines (`io.write_records`, kind "parameter family"): a header with the
nominal model (serialized), the parameter's label, the mode, the energy and the
options, then one record per mode with its parameter value, then the last record: the
stop, the timings, the special points and the continuation's state
(`ParameterState`, what a resume needs). Each mode is a mode of the stored model with
that parameter value (`ParameterEntry.applied`).

State form (`ParameterState.to_dict`, version 1): {"version": 1, "step": the natural
step (the parameter's units), "ds", "ds_min", "ds_max": the pseudo-arclength step, its
smallest and largest (in (w, p); null before natural steps failed), "scale": log |det|
of the start's brake determinant (the test values' scale), "refusal": [value, message]
of a parameter value where the model was refused since the last orbit, or null,
"events": the special points found so far, not yet merged (`ParameterPoint.to_dict`)}.
Files written before the state was stored (no "state") read; they cannot be resumed.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from ..io.files import package_version, parse_record, read_records, stored_system, write_records
from ..model.entries import ParameterEntry
from ..model.system import MechanicalSystem
from ..orbit.mode import Mode
from .family import ModeSequence, PointKind
from .options import ContinuationOptions

__all__ = [
    "ParameterFamily",
    "ParameterPoint",
    "ParameterSequence",
    "ParameterState",
    "ParameterStop",
    "ParameterStopKind",
    "interrupted_stop",
    "load_parameter_family",
    "reached_stop",
    "refused_stop",
]

KIND = "parameter family"  # the file kind
STATE_VERSION = 1  # of the form `ParameterState.to_dict` writes


class ParameterStopKind(enum.Enum):
    """Why a continuation in a parameter ended."""

    NOT_STARTED = "not started"
    REACHED = "reached stop"
    STEP_TOO_SMALL = "step too small"  # repeated failures (a fold in the parameter, ...)
    MODEL_REFUSED = "model refused"  # analyze refused the system (M, the equilibrium)
    FOLDED_BACK = "folded back past the start"  # past a fold, p went back beyond its start
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class ParameterStop:
    """The end of a continuation in a parameter: its `kind`, a sentence for people and
    the parameter `value` of the last mode (None before the first)."""

    kind: ParameterStopKind = ParameterStopKind.NOT_STARTED
    message: str = "not started"
    value: float | None = None

    @property
    def ended(self) -> bool:
        """The continuation ended by itself (not interrupted, not still running)."""
        return self.kind not in (ParameterStopKind.NOT_STARTED, ParameterStopKind.INTERRUPTED)

    def to_dict(self) -> dict:
        return {"kind": self.kind.name, "message": self.message, "value": self.value}

    @classmethod
    def from_dict(cls, data) -> ParameterStop:
        value = data.get("value")
        kind = ParameterStopKind[data["kind"]]
        return cls(kind, str(data["message"]), None if value is None else float(value))


def reached_stop(label: str, last: float, target: float) -> ParameterStop | None:
    """REACHED where the last value `last` is the `target`, else None."""
    if last != target:
        return None
    return ParameterStop(ParameterStopKind.REACHED, f"reached {label} = {last:.6g}", last)


def interrupted_stop(label: str, value: float, kept: str) -> ParameterStop:
    """INTERRUPTED at `value`, saying what is `kept`."""
    message = f"interrupted at {label} = {value:.6g}; {kept}"
    return ParameterStop(ParameterStopKind.INTERRUPTED, message, value)


def refused_stop(label: str, refusal, last: float, what: str) -> ParameterStop:
    """MODEL_REFUSED: the model refused at a value tried since the last `what` ("orbit",
    "point") at `last`; `refusal` (value, its message)."""
    value, message = refusal
    return ParameterStop(
        ParameterStopKind.MODEL_REFUSED,
        f"the model is refused at {label} = {value:.6g}, {abs(value - last):.3g} past "
        f"the last {what} at {last:.6g}: {message}",
        last,
    )


@dataclass(frozen=True)
class ParameterPoint:
    """A special point along the parameter: its `kind` (a `PointKind`), parameter
    `value`, `index` of the nearer orbit and `data`, what located it (JSON-ready: the
    final "bracket" of values, "solves", "method", "found_by")."""

    kind: PointKind
    value: float
    index: int
    data: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"kind": self.kind.name, "value": self.value, "index": self.index, "data": self.data}

    @classmethod
    def from_dict(cls, data) -> ParameterPoint:
        kind = PointKind[data["kind"]]
        return cls(kind, float(data["value"]), int(data["index"]), dict(data.get("data", {})))


@dataclass(frozen=True)
class ParameterState:
    """What a continuation in a parameter goes on from besides its orbits (see the module
    docstring for each field): `refusal` (value, message) or None, `events` a tuple of
    `ParameterPoint`s. (The last step's failure is not kept: it is only read after the
    next failure has replaced it.)"""

    step: float
    scale: float
    ds: float | None = None
    ds_min: float | None = None
    ds_max: float | None = None
    refusal: tuple[float, str] | None = None
    events: tuple = ()

    def to_dict(self) -> dict:
        refusal = None if self.refusal is None else [self.refusal[0], self.refusal[1]]
        return {
            "version": STATE_VERSION,
            "step": self.step,
            "ds": self.ds,
            "ds_min": self.ds_min,
            "ds_max": self.ds_max,
            "scale": self.scale,
            "refusal": refusal,
            "events": [point.to_dict() for point in self.events],
        }

    @classmethod
    def from_dict(cls, data: dict) -> ParameterState:
        """From `to_dict`'s form; ValueError for an unknown version."""
        version = data.get("version")
        if version != STATE_VERSION:
            raise ValueError(f"parameter continuation state of version {version!r} is not known")
        refusal = data["refusal"]

        def optional(name):
            return None if data[name] is None else float(data[name])

        return cls(
            step=float(data["step"]),
            scale=float(data["scale"]),
            ds=optional("ds"),
            ds_min=optional("ds_min"),
            ds_max=optional("ds_max"),
            refusal=None if refusal is None else (float(refusal[0]), str(refusal[1])),
            events=tuple(ParameterPoint.from_dict(p) for p in data["events"]),
        )


class ParameterSequence(ModeSequence):
    """Verified modes indexed by a system parameter (`entry`, `values`, on the nominal
    `system`): what a family in a parameter and a special-point curve share, their
    file's mode records and reading included."""

    @property
    def parameter(self) -> str:
        """The parameter's label ("stiffness", "stiffness[2]")."""
        return self.entry.label

    @property
    def parameter_values(self) -> np.ndarray:
        """(N,) the parameter value of each mode."""
        return np.array(self.values, dtype=float)

    def add_mode(self, record: dict) -> None:
        """Add a file record's mode, a mode of the nominal model at the record's value."""
        value = float(record["value"])
        self.modes.append(Mode.from_dict(record["mode"], self.entry.applied(self.system, value)))
        self.values.append(value)

    @classmethod
    def read(cls, path, kind: str, system, of_header, read_record):
        """The value of a file of `kind` written by a subclass's `save`: `of_header(cls,
        header, system)` makes it, `read_record(value, record)` adds each record; its
        modes are of the model stored in the file (`system`, if given, must be it)."""
        header, records = read_records(path, kind)
        system = stored_system(path, header.get("model"), system)
        value = parse_record(path, "the header", lambda: of_header(cls, header, system))
        for number, record in enumerate(records, start=2):
            parse_record(path, f"line {number}", lambda r=record: read_record(value, r))
        return value


@dataclass
class ParameterFamily(ParameterSequence):
    """The brake orbits of linear mode `mode` at `energy` (J above V(qbar), re-evaluated
    at each parameter value) as the parameter `entry` goes from `start_value` towards
    `stop_value` (a value).

    system : the nominal MechanicalSystem (the start's); each mode's `system` is it with
        the parameter at that mode's value. modes : verified Modes in continuation
        order, each with its Floquet multipliers; values : their parameter values.
    special_points : `ParameterPoint`s in continuation order (branch points, folds,
    stability changes, period doublings, Krein collisions), each located to `locate_tol` in the
    parameter (its units). stop : a `ParameterStop`; max_step : the largest parameter
    step (the parameter's units); options : the `ContinuationOptions` of the
    tolerances and verification; state : the `ParameterState` a resume goes on from
    (None in files written before it was stored).
    """

    system: MechanicalSystem
    system_info: dict
    entry: ParameterEntry
    mode: int
    energy: float
    start_value: float
    stop_value: float
    max_step: float
    locate_tol: float = 1e-6
    options: ContinuationOptions = field(default_factory=ContinuationOptions)
    modes: list = field(default_factory=list)
    values: list = field(default_factory=list)
    special_points: list = field(default_factory=list)
    stop: ParameterStop = field(default_factory=ParameterStop)
    timings: dict = field(default_factory=dict)
    state: ParameterState | None = None
    package_version: str = field(default_factory=package_version)

    def values_of(self, kind: PointKind) -> list[float]:
        """The parameter values of the special points of `kind`, in continuation order."""
        return [point.value for point in self.special_points if point.kind is kind]

    @property
    def periods(self) -> np.ndarray:
        """(N,) periods T, s."""
        return np.array([m.period for m in self.modes])

    @property
    def brake_points(self) -> np.ndarray:
        """(N, 2, n): q0 and q1 of each mode."""
        n = self.system.n
        return np.array([[m.q0, m.q1] for m in self.modes]).reshape(len(self), 2, n)

    @property
    def equilibria(self) -> np.ndarray:
        """(N, n): the equilibrium qbar at each parameter value."""
        return np.array([m.equilibrium for m in self.modes]).reshape(len(self), self.system.n)

    @property
    def multipliers(self) -> np.ndarray:
        """(N, 2n) complex Floquet multipliers of every mode."""
        rows = [m.multipliers for m in self.modes]
        return np.array(rows, dtype=complex).reshape(len(self), 2 * self.system.n)

    @property
    def stable(self) -> np.ndarray:
        """(N,) bool: every mode's multipliers on the unit circle (`Mode.stable`)."""
        return np.array([bool(m.stable) for m in self.modes], dtype=bool)

    def summary(self) -> str:
        """A few lines for people: the span, the stop, verification, periods, special points."""
        values = self.parameter_values
        span = f"{values[0]:.6g} .. {values[-1]:.6g}" if len(self) else "none"
        points = [f"{p.kind.value} at {p.value:.8g}" for p in self.special_points]
        return "\n".join(
            [
                f"{self.system_info['name']} mode {self.mode} at E = {self.energy:g} J: "
                f"{len(self)} modes, {self.parameter} = {span} (asked {self.stop_value:g})",
                f"  stop: {self.stop.message}",
                f"  worst closure {np.max(self.closures) if len(self) else float('nan'):.2e}, "
                f"all verified: {self.all_verified}",
                f"  period {self.periods[0] if len(self) else float('nan'):.6g} s -> "
                f"{self.periods[-1] if len(self) else float('nan'):.6g} s",
                "  special points: " + (", ".join(points) or "none"),
            ]
        )

    # -- files --------------------------------------------------------------------------

    def header(self) -> dict:
        """The fields fixed when the continuation starts, with the nominal model."""
        return {
            "system": self.system_info,
            "model": self.system.serialize(),
            "parameter": self.entry.to_dict(),
            "mode": self.mode,
            "energy": self.energy,
            "start_value": self.start_value,
            "stop_value": self.stop_value,
            "max_step": self.max_step,
            "locate_tol": self.locate_tol,
            "options": self.options.to_dict(),
            "package_version": self.package_version,
        }

    def save(self, path, overwrite: bool = False) -> None:
        """Write the family (its model, every mode with its parameter value and
        verification, the stop) as one file, atomically; a file holding modes is
        replaced only with `overwrite=True`."""
        records = [
            {"mode": mode.to_dict(), "value": value}  # "mode" first: check_writable counts it
            for value, mode in zip(self.values, self.modes, strict=True)
        ]
        points = [point.to_dict() for point in self.special_points]
        state = None if self.state is None else self.state.to_dict()
        last = {"stop": self.stop.to_dict(), "timings": self.timings, "special_points": points}
        records.append({**last, "state": state})
        write_records(path, KIND, self.header(), records, overwrite=overwrite)

    @classmethod
    def load(cls, path, system: MechanicalSystem | None = None) -> ParameterFamily:
        """Read a file written by `save`; its modes are of the model stored in it
        (`system`, if given, must be that model)."""
        return cls.read(path, KIND, system, _family_of, _read_record)


def _family_of(cls, header, system) -> ParameterFamily:
    """The ParameterFamily (no modes yet) of a file's header."""
    return cls(
        system=system,
        system_info=dict(header["system"]),
        entry=ParameterEntry.from_dict(header["parameter"]),
        mode=int(header["mode"]),
        energy=float(header["energy"]),
        start_value=float(header["start_value"]),
        stop_value=float(header["stop_value"]),
        max_step=float(header["max_step"]),
        locate_tol=float(header["locate_tol"]),
        options=ContinuationOptions.from_dict(header["options"]),
        package_version=str(header.get("package_version", "unknown")),
    )


def _read_record(family: ParameterFamily, record: dict) -> None:
    """Add a file record to `family`: a mode at its parameter value, or the stop."""
    if "mode" in record:
        family.add_mode(record)
        return
    family.stop = ParameterStop.from_dict(record["stop"])
    family.timings = dict(record.get("timings") or {})
    family.special_points = [ParameterPoint.from_dict(p) for p in record["special_points"]]
    state = record.get("state")  # absent in files written before it was stored
    family.state = None if state is None else ParameterState.from_dict(state)


def load_parameter_family(path, system: MechanicalSystem | None = None) -> ParameterFamily:
    """Read a file written by `ParameterFamily.save`; see `ParameterFamily.load`."""
    return ParameterFamily.load(path, system)
