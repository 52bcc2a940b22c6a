"""What the parts of a trace see of it, and what its detectors hand back.

`TraceView` is a read-only view of a trace at one moment: the run's fixed data, the
accepted modes as they were (a tuple), the special points so far, the `ContinuationState`
and the stepper's last unrefined candidate; with the problem builder and a timer to bill
work to. The stepper, the event detectors and the stop rules receive one and return
values: a candidate or a `StepFailure`, a `Detection`, a `Stop`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .family import PointKind, SpecialPoint, Stop, StopKind
from .options import ContinuationOptions
from .state import ContinuationState

__all__ = ["Detection", "Detector", "Found", "TraceView"]


@dataclass(frozen=True)
class Found:
    """A special point a detector found: its kind, energy (J), what located it (`data`,
    JSON-ready) and the two modes it lies `between` (its index is the nearer one's)."""

    kind: PointKind
    energy: float
    data: dict
    between: tuple


@dataclass(frozen=True)
class Detection:
    """What a detector's hook returns: the points it found and the changes to its own
    fields of the state (`state.DETECTOR_FIELDS`)."""

    points: tuple[Found, ...] = ()
    changes: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    @classmethod
    def of(cls, points=(), **changes) -> Detection:
        return cls(tuple(points), MappingProxyType(changes))


@dataclass(frozen=True)
class TraceView:
    """A trace at one moment, read-only.

    system, report, params : the model, its analysis and stacked parameter values
    mode, kind, adaptive : linear mode number, brake kind, whether the mesh may be refined
    energy_max, linear_period, period_multiple : J, s, and 2 on a family born at a
        period doubling (1 else)
    options : the `ContinuationOptions` (resolved: max_step set)
    modes : the accepted modes (trace order); special_points : found so far
    state : the `ContinuationState`; unrefined : the stepper's last candidate on the
        continuation's mesh, ((E, w), determinant sign), or None; tangents : dw/dE of
        accepted modes by index, where the stepper kept one (natural steps, the mode's
        own mesh); timings : seconds spent so far per activity
    build : (mesh, kind) -> the mode problem; bill : (activity, seconds) -> None
    """

    system: object
    report: object
    params: np.ndarray
    mode: int
    kind: str
    adaptive: bool
    energy_max: float
    linear_period: float
    period_multiple: int
    options: ContinuationOptions
    modes: tuple
    special_points: tuple
    state: ContinuationState
    unrefined: tuple | None
    tangents: MappingProxyType
    timings: MappingProxyType
    build: Callable
    bill: Callable

    @property
    def mesh(self):
        """The continuation's current mesh."""
        return self.state.mesh

    @property
    def reference_period(self) -> float:
        """The period (s) the separatrix rules compare with: the linear period times the
        period multiple (orbits born at a period doubling start at twice the period)."""
        return self.linear_period * self.period_multiple

    def problem(self, mesh=None, kind=None):
        """The mode problem on `mesh` (default the current one), built once per system."""
        return self.build(mesh or self.mesh, kind or self.kind)

    def nlp_params(self, problem, energy: float) -> np.ndarray:
        """The NLP parameters of `problem` at `energy` (J above qbar)."""
        report = self.report
        return problem.nlp_params(
            energy, report.equilibrium_energy, report.equilibrium, self.params
        )

    def stopped(self, kind: StopKind, message: str) -> Stop:
        """A Stop at the last accepted mode."""
        return Stop(kind, message, self.modes[-1].energy if self.modes else None)


class Detector:
    """The interface of an event detector (each hook finds nothing by default)."""

    def before_accept(self, view: TraceView, candidate) -> Detection:
        """`candidate` is verified and will be accepted; `view.modes[-1]` is the mode
        before it, `view.mesh` still the continuation's mesh."""
        return Detection()

    def accepted(self, view: TraceView, mode, sign: int) -> Detection:
        """`mode` (now `view.modes[-1]`) was accepted; `sign` of its Jacobian."""
        return Detection()

    def finish(self, view: TraceView, stop: Stop) -> tuple[SpecialPoint, ...] | None:
        """The trace ends with `stop`: the family's special points revised, or None."""
        return None
