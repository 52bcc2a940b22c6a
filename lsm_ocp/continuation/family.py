"""The traced family of one linear mode (an Eigenmanifold) as a value, and its file.

A family file is JSON lines (`io.write_records`): a header with the fields fixed when the
trace starts (the serialized model and the `ContinuationOptions` among them), then one
record per accepted mode and an "update" record with what changed (special points,
stop, timings, the `ContinuationState` in its versioned form). Each save ends with an
update: it is the save's commit, and modes not followed by one are not read. Files
written before the options and the versioned state existed read with the default
options (and the file's max_step) and their state dict.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import FileError, SolveError
from ..io.files import package_version, parse_record, read_records, stored_system, write_records
from ..model.analysis import analyze
from ..model.system import MechanicalSystem
from ..orbit.mode import Mode
from ..orbit.problem import DEFAULT_MESH, duration_box, mode_problem
from ..orbit.refine import build_mode, multipliers_of, refine_mesh
from .options import ContinuationOptions
from .state import ContinuationState

__all__ = [
    "Family",
    "PointKind",
    "SpecialPoint",
    "Stop",
    "StopKind",
    "load_family",
    "mode_between",
    "solution_between",
    "unknowns_on",
]


class StopKind(enum.Enum):
    """Why a trace ended."""

    NOT_STARTED = "not started"
    REACHED = "reached energy_max"
    SOLVER_FAILURE = "repeated solver failure"
    SEPARATRIX = "separatrix"
    REST_POINTS = "rest points no longer 2"
    VERIFICATION = "verification failed"
    FOLDED_BACK = "folded back below the first energy"
    START_FAILED = "could not start"
    JOINT_LIMITS = "leaves the joint limits"  # the equilibrium or the first mode does
    INTERRUPTED = "interrupted"
    FALLS = "falls below its branch point"  # a branch traced from its start modes only
    UNKNOWN = "unknown"  # a file written before stops had kinds


@dataclass(frozen=True)
class Stop:
    """The end of a trace: its `kind`, a sentence for people, and the energy (J) of the
    last mode (None before the first)."""

    kind: StopKind = StopKind.NOT_STARTED
    message: str = "not started"
    energy: float | None = None

    def to_dict(self) -> dict:
        return {"kind": self.kind.name, "message": self.message, "energy": self.energy}

    @classmethod
    def from_dict(cls, data) -> Stop:
        energy = data.get("energy")
        return cls(StopKind[data["kind"]], str(data["message"]), energy and float(energy))


class PointKind(enum.Enum):
    """What happens at a special point of a family."""

    BRANCH_POINT = "branch point"  # the fixed-energy brake Jacobian is singular
    FOLD = "fold"  # the energy turns along the family
    EQUILIBRIUM_CROSSING = "equilibrium crossing"  # a mode passes through qbar
    STABILITY_CHANGE = "stability change"  # a pair through +1, no brake-determinant change
    PERIOD_DOUBLING = "period doubling"  # a pair through -1
    KREIN_COLLISION = "Krein collision"  # a complex quadruplet leaves the unit circle


@dataclass(frozen=True)
class SpecialPoint:
    """A special point of a family: its `kind`, `energy` (J above qbar), `index` of the
    nearest mode in trace order, and `data`, what located it (JSON-ready)."""

    kind: PointKind
    energy: float
    index: int
    data: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "kind": self.kind.name,
            "energy": self.energy,
            "index": self.index,
            "data": self.data,
        }

    @classmethod
    def from_dict(cls, data) -> SpecialPoint:
        return cls(
            PointKind[data["kind"]],
            float(data["energy"]),
            int(data["index"]),
            dict(data.get("data", {})),
        )


class ModeSequence:
    """What a family of verified modes (`modes`, a list of `Mode`) says of them all,
    whatever parameter indexes it: energy (`Family`) or a system parameter."""

    modes: list

    @property
    def closures(self) -> np.ndarray:
        """(N,) the independent closure error of each mode."""
        return np.array([m.verification.closure_error for m in self.modes])

    @property
    def all_verified(self) -> bool:
        return all(m.verified for m in self.modes)

    def __len__(self) -> int:
        return len(self.modes)


@dataclass
class Family(ModeSequence):
    """A traced family of brake trajectories of one linear mode (a value).

    system : the MechanicalSystem (after loading, the model stored in the file; None
        only for files written before models were stored); system_info : its
        `describe()` record (name, description, parameter values)
    modes : ordered Modes (increasing arclength from the linear limit)
    special_points : `SpecialPoint`s in trace order; `folds`, `branch_points`,
        `equilibrium_crossings` are their energies (J) by kind: where E turns, where the
        fixed-energy brake Jacobian is singular (confirmed by shooting), where a mode
        passes through qbar
    stop : a `Stop` (kind, message, energy); stop_reason : its message
    mesh, adaptive : the mesh the trace started on and whether it was refined as needed
    timings : seconds spent per activity; state : the `ContinuationState` a resume
        goes on from (None before the trace starts); options : the
        `ContinuationOptions` it was traced with (max_step resolved)
    origin : for a branch switched at a special point of another family (`branches.
        trace_branches`), that `SpecialPoint` (of the parent); None for a family from
        the linear limit. parent_info : the parent named in the file ("name", "file" if
        known, "direction" +1 or -1 of the switch); parent : the parent `Family` itself
        (not in the file; None after loading); branches : the `Family`s switched off
        this one, one per direction of each switch (not in the file: a tree's folder
        holds them); unswitched : (SpecialPoint, reason) of special points not switched
    """

    system: MechanicalSystem | None
    system_info: dict
    mode: int
    rosenberg: bool
    energy_max: float
    equilibrium: np.ndarray
    linear_period: float
    mesh: dict
    adaptive: bool
    modes: list = field(default_factory=list)
    special_points: list = field(default_factory=list)
    stop: Stop = field(default_factory=Stop)
    timings: dict = field(default_factory=dict)
    state: ContinuationState | None = None
    options: ContinuationOptions = field(default_factory=ContinuationOptions)
    package_version: str = field(default_factory=package_version)
    origin: SpecialPoint | None = None
    parent_info: dict = field(default_factory=dict)
    parent: Family | None = field(default=None, repr=False, compare=False)
    branches: list = field(default_factory=list, repr=False, compare=False)
    unswitched: list = field(default_factory=list, repr=False, compare=False)

    # -- arrays -------------------------------------------------------------------------

    @property
    def max_step(self) -> float:
        """The largest energy step (J) of the trace."""
        return self.options.max_step

    @property
    def stop_reason(self) -> str:
        return self.stop.message

    @property
    def name(self) -> str:
        """For people and legends: "double-pendulum-s1 family 1", and for a branch its
        parent's name, the kind and energy of its origin and the direction, e.g.
        "double-pendulum-s1 family 1 > branch point 7.758 J +"."""
        if self.origin is None:
            return f"{self.system_info['name']} family {self.mode}"
        parent = self.parent.name if self.parent is not None else self.parent_info.get("name")
        sign = "+" if self.parent_info.get("direction", 1) > 0 else "-"
        return f"{parent} > {self.origin.kind.value} {self.origin.energy:.4g} J {sign}"

    def energies_of(self, kind: PointKind) -> list[float]:
        """Energies (J) of the special points of `kind`, in trace order."""
        return [point.energy for point in self.special_points if point.kind is kind]

    @property
    def branch_points(self) -> list[float]:
        return self.energies_of(PointKind.BRANCH_POINT)

    @property
    def folds(self) -> list[float]:
        return self.energies_of(PointKind.FOLD)

    @property
    def equilibrium_crossings(self) -> list[float]:
        return self.energies_of(PointKind.EQUILIBRIUM_CROSSING)

    @property
    def energies(self) -> np.ndarray:
        """(N,) energies above the equilibrium, J."""
        return np.array([m.energy for m in self.modes])

    @property
    def periods(self) -> np.ndarray:
        """(N,) periods T, s."""
        return np.array([m.period for m in self.modes])

    @property
    def frequencies(self) -> np.ndarray:
        """(N,) angular frequencies 2 pi / T, rad/s."""
        return 2 * np.pi / self.periods

    @property
    def brake_points(self) -> np.ndarray:
        """(N, 2, n): the generator's two branches, [:, 0] the q0 side and [:, 1] the q1 side."""
        if not self.modes:
            return np.zeros((0, 2, self.equilibrium.size))
        return np.array([[m.q0, m.q1] for m in self.modes])

    @property
    def potential_gaps(self) -> np.ndarray:
        """(N,) min over each orbit of V - V(qbar), J (independent integration)."""
        return np.array([m.verification.potential_gap for m in self.modes])

    # -- re-solving ---------------------------------------------------------------------

    def model(self, system: MechanicalSystem | None = None) -> MechanicalSystem:
        """The family's system; a `system` given must be that model (FileError saying
        what differs). For a file without a stored model, `system` is required."""
        if self.system is None:
            if system is None:
                raise FileError(
                    f"this family of {self.system_info['name']} carries no model (a file "
                    "written before format version 2): pass system=..."
                )
            return system
        if system is not None and system is not self.system:
            differences = self.system.differences(system)
            if differences:
                raise FileError(
                    f"the family is of {self.system.name}, and the system given is not that "
                    "model: " + "; ".join(differences) + "."
                )
        return self.system

    def modes_at(self, energy: float, system: MechanicalSystem | None = None) -> list[Mode]:
        """Every member of the family at `energy` (J), in trace order (several on a folded
        family): each re-solved between the two stored modes that bracket it."""
        return _members_at(self, _energy(energy), system)

    def mode_at(self, energy: float, system: MechanicalSystem | None = None) -> Mode:
        """The member of the family at `energy` (J) inside the traced range, re-solved
        between the two stored modes that bracket it; on a folded family the first in
        trace order (`modes_at` gives all)."""
        return self.modes_at(energy, system)[0]

    @property
    def multipliers(self) -> np.ndarray:
        """(N, 2n) complex Floquet multipliers of every mode (NaN where unknown)."""
        size = 2 * self.equilibrium.size
        rows = [
            m.multipliers if m.multipliers is not None else np.full(size, np.nan)
            for m in self.modes
        ]
        return np.array(rows, dtype=complex).reshape(len(self), size)

    @property
    def stable(self) -> np.ndarray:
        """(N,) bool: every mode's multipliers on the unit circle (`Mode.stable`)."""
        return np.array([bool(m.stable) for m in self.modes], dtype=bool)

    # -- files --------------------------------------------------------------------------

    _HEADER = ("mode", "rosenberg", "energy_max", "max_step", "linear_period", "mesh", "adaptive")

    def header(self) -> dict:
        """The fields fixed when a trace starts (first line of the file), with the model."""
        return {
            "system": self.system_info,
            "model": None if self.system is None else self.system.serialize(),
            **{name: getattr(self, name) for name in self._HEADER},
            "equilibrium": self.equilibrium.tolist(),
            "package_version": self.package_version,
            "origin": None if self.origin is None else self.origin.to_dict(),
            "parent": self.parent_info,
            "options": self.options.to_dict(),
        }

    def update(self) -> dict:
        """The fields that change as the trace goes on."""
        return {
            "timings": self.timings,
            "state": None if self.state is None else self.state.to_dict(),
            "special_points": [point.to_dict() for point in self.special_points],
            "stop": self.stop.to_dict(),
        }

    def to_dict(self) -> dict:
        """JSON-ready data: header, update fields and every mode."""
        return {**self.header(), **self.update(), "modes": [m.to_dict() for m in self.modes]}

    @classmethod
    def from_records(cls, header, records, path="family", system=None) -> Family:
        """The family of a file's (header, records); `system` as in `stored_system`. A
        mode is saved only with the update record after it (a save writes both at once):
        modes after the last update, left by a write cut short, are not read."""
        system = stored_system(path, header.get("model"), system)
        family = parse_record(path, "the header", lambda: _family_of(cls, header, system))
        for number, record in enumerate(_committed(records), start=2):
            parse_record(path, f"line {number}", lambda r=record: _read_record(family, r))
        return family

    def records(self, start=0) -> list:
        """File records: the modes from index `start`, then the current update."""
        return [{"mode": m.to_dict()} for m in self.modes[start:]] + [{"update": self.update()}]

    def save(self, path, overwrite: bool = False) -> None:
        """Write the family (its model, mesh, version, every mode with its verification)
        as one file, atomically; a file holding modes is replaced only with
        `overwrite=True`."""
        write_records(path, "family", self.header(), self.records(), overwrite=overwrite)

    @classmethod
    def load(cls, path, system: MechanicalSystem | None = None) -> Family:
        """Read a family file; its modes are of the model stored in it (`system`, if
        given, must be that model)."""
        return cls.from_records(*read_records(path, "family"), path=path, system=system)

    def summary(self) -> str:
        """A few lines for people: span, stop, verification, period, special points, time."""
        return _summary(self)


def _family_of(cls, header, system) -> Family:
    """The Family (no modes yet) of a file's header."""
    max_step = float(header["max_step"])
    options = header.get("options")  # absent before options were stored: the defaults
    options = ContinuationOptions.from_dict(options) if options else ContinuationOptions()
    return cls(
        system=system,
        system_info=dict(header["system"]),
        mode=int(header["mode"]),
        rosenberg=bool(header["rosenberg"]),
        energy_max=float(header["energy_max"]),
        linear_period=float(header["linear_period"]),
        mesh=dict(header.get("mesh") or DEFAULT_MESH.to_dict()),  # before it was stored
        adaptive=bool(header.get("adaptive", True)),
        equilibrium=np.array(header["equilibrium"], dtype=float),
        package_version=str(header.get("package_version", "unknown")),
        origin=SpecialPoint.from_dict(header["origin"]) if header.get("origin") else None,
        parent_info=dict(header.get("parent") or {}),
        options=replace(options, max_step=max_step).resolved(float(header["energy_max"])),
    )


def _committed(records: list) -> list:
    """The records up to the last update (the saves that were written whole)."""
    updates = [k for k, record in enumerate(records) if "update" in record]
    return records[: updates[-1] + 1] if updates else []


def _read_record(family: Family, record: dict) -> None:
    """Add a file record to `family`: a mode, or an update."""
    if "mode" in record:
        family.modes.append(Mode.from_dict(record["mode"], family.system))
        return
    update = record["update"]
    family.timings = update["timings"]
    state = update["state"]
    chunk = family.options.chunk_start
    family.state = ContinuationState.from_dict(state, chunk) if state else None
    if "stop" in update:
        family.stop = Stop.from_dict(update["stop"])
        family.special_points = [SpecialPoint.from_dict(p) for p in update["special_points"]]
    else:  # files of lsm_ocp 0.1: energies by kind, stop reasons as text
        family.stop = Stop(StopKind.UNKNOWN, str(update["stop_reason"]))
        family.special_points = _points_of_energies(family.energies, update)


def load_family(path, system: MechanicalSystem | None = None) -> Family:
    """Read a family written by `Family.save` (or a checkpoint); see `Family.load`."""
    return Family.load(path, system)


def unknowns_on(problem, report, mode: Mode) -> np.ndarray:
    """A mode's NLP unknowns on `problem`'s mesh (resampled when the mesh differs)."""
    if mode.mesh == problem.mesh and mode.kind == problem.kind:
        return mode.unknowns
    return problem.seed(mode.collocation_sample, mode.period, report.equilibrium, mode.energy)


def solution_between(system, a: Mode, b: Mode, energy: float, mesh=None):
    """(problem, w, P) of the solution at `energy` between the consecutive family members
    `a` and `b` on `mesh` (default the finer of theirs): Newton from their interpolation,
    else marching from `a` in four steps. SolveError if it cannot be found."""
    report = analyze(system)
    mesh = mesh or (a.mesh if a.mesh.intervals >= b.mesh.intervals else b.mesh)
    problem = mode_problem(system, mesh, a.kind)
    params = system.param_vector()

    def P(E):
        return problem.nlp_params(E, report.equilibrium_energy, report.equilibrium, params)

    def corrected(w0, E):
        return problem.correct(w0, P(E), duration_box(problem, w0))

    w, stats = corrected(_interpolated(problem, report, a, b, energy), energy)
    if not stats.feasible:  # march from a along the chord to b
        w_a, w_b = unknowns_on(problem, report, a), unknowns_on(problem, report, b)
        w = w_a
        for fraction in np.linspace(0.25, 1.0, 4):
            E = a.energy + fraction * (energy - a.energy)
            w, stats = corrected(w + (w_b - w_a) * (E - a.energy) / (b.energy - a.energy) / 4, E)
            if not stats.feasible:
                break
    if not stats.feasible:
        raise SolveError(
            f"re-solving mode {a.mode} at E = {energy} J between the stored modes at "
            f"{a.energy:.6g} and {b.energy:.6g} J failed ({stats.status})."
        )
    return problem, w, P(energy), stats


def mode_between(
    system, mode_number: int, a: Mode, b: Mode, energy: float, verify_options=None
) -> Mode:
    """The Mode at `energy` between the consecutive family members `a` and `b`
    (`solution_between`), verified (the mesh refined where the closure asks), with its
    multipliers; `on_family` False if its period leaves the bracket of a's and b's."""
    report = analyze(system)
    problem, w, P, stats = solution_between(system, a, b, energy)
    found = build_mode(
        system, report, problem, mode_number, w, P, stats, verify_options=verify_options
    )
    if found.verification.closure_error > found.verification.closure_tol:
        found = refine_mesh(system, report, found, verify_options=verify_options)
    low, high = sorted((a.period, b.period))
    inside = low * (1 - 1e-3) <= found.period <= high * (1 + 1e-3)
    path = {"method": "family", "between": [a.energy, b.energy]}
    multipliers = multipliers_of(system, report, found)
    return replace(found, multipliers=multipliers, on_family=inside, path=path)


def _interpolated(problem, report, a: Mode, b: Mode, energy):
    w_a, w_b = unknowns_on(problem, report, a), unknowns_on(problem, report, b)
    if b.energy == a.energy:
        return w_a
    fraction = (energy - a.energy) / (b.energy - a.energy)
    return (1 - fraction) * w_a + fraction * w_b


def _points_of_energies(energies, update) -> list[SpecialPoint]:
    """Special points from the lists of energies files of lsm_ocp 0.1 stored (the order
    among kinds is lost: by energy)."""
    kinds = (
        ("branch_points", PointKind.BRANCH_POINT),
        ("folds", PointKind.FOLD),
        ("equilibrium_crossings", PointKind.EQUILIBRIUM_CROSSING),
    )
    points = [
        SpecialPoint(kind, float(E), int(np.argmin(np.abs(energies - E))) if len(energies) else 0)
        for key, kind in kinds
        for E in update.get(key, [])
    ]
    return sorted(points, key=lambda point: point.energy)


def _members_at(family: Family, energy: float, system) -> list[Mode]:
    """`Family.modes_at`: the members at `energy` (J), re-solved between stored modes."""
    energies = family.energies
    if not len(energies) or not energies.min() <= energy <= energies.max():
        raise ValueError(
            f"energy {energy} J is outside the traced range "
            f"[{energies.min() if len(energies) else 'none'}, "
            f"{energies.max() if len(energies) else 'none'}] J."
        )
    system = family.model(system)
    found, skip = [], False
    for k, mode in enumerate(family.modes):
        if mode.energy == energy:  # a stored mode: itself (once, even if E turns there)
            if not skip:
                found.append(replace(mode, path={"method": "family", "index": k}))
            skip = True
            continue
        skip = False
        if (
            k + 1 < len(family)
            and (mode.energy - energy) * (family.modes[k + 1].energy - energy) < 0
        ):
            later = family.modes[k + 1]
            checks = family.options.verify
            found.append(mode_between(system, family.mode, mode, later, energy, checks))
    return found


def _energy(value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"energy must be a number of joules, got {value!r}.")
    return float(value)


def _summary(family: Family) -> str:
    """The lines of `Family.summary`."""
    energies = family.energies
    span = f"{energies.min():.4g} .. {energies.max():.4g} J" if len(family) else "none"
    lines = [
        f"{family.system_info['name']} family {family.mode}"
        f"{' (Rosenberg, quarter period)' if family.rosenberg else ''}: {len(family)} modes, "
        f"E = {span}",
        f"  stop: {family.stop_reason}",
        f"  worst closure {np.max(family.closures) if len(family) else float('nan'):.2e}, "
        f"all verified: {family.all_verified}",
        f"  period {family.linear_period:.6g} s (linear) -> "
        f"{family.periods[-1] if len(family) else float('nan'):.6g} s",
        f"  folds: {_list(family.folds)}; branch points: {_list(family.branch_points)}; "
        f"modes through qbar: {_list(family.equilibrium_crossings)}",
        f"  stability events: {_stability_events(family)}",
        "  special points (K of `lsm-ocp curve --point K`): "
        + (
            ", ".join(
                f"{k} {p.kind.value} {p.energy:.6g} J"
                for k, p in enumerate(family.special_points, start=1)
            )
            or "none"
        ),
        "  time: " + ", ".join(f"{k} {v:.2f} s" for k, v in family.timings.items()),
    ]
    return "\n".join(lines)


def _list(values):
    return ", ".join(f"{v:.6g} J" for v in values) if values else "none"


def _stability_events(family: Family) -> str:
    """Stability changes, period doublings and Krein collisions, each with how far off the
    unit circle its multipliers get and whether that is marginal."""
    events = [
        point
        for point in family.special_points
        if point.kind
        in (PointKind.STABILITY_CHANGE, PointKind.PERIOD_DOUBLING, PointKind.KREIN_COLLISION)
    ]
    described = []
    for point in events:
        data = point.data
        text = f"{point.kind.value} {point.energy:.6g} J"
        if data.get("unresolved"):
            low, high = data["bracket"]
            described.append(f"{point.kind.value} unresolved in {low:.6g} .. {high:.6g} J")
            continue
        if "excursion" in data:
            marginal = ", marginal" if data.get("marginal") else ""
            text += f" (|mu| - 1 up to {data['excursion']:.1e}{marginal})"
        if data.get("method", "").startswith("not located"):
            text += " (not located)"
        described.append(text)
    return ", ".join(described) if described else "none"
