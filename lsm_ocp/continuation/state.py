"""The memory of one continuation: `ContinuationState`, owned by its trace.

Everything a resume needs besides the modes and special points: the step and whether it
is in pseudo-arclength, the continuation's mesh, the detectors' sign and side
histories and their pending confirmations, the chunk size. It is frozen: the trace
replaces it with each accepted step, and rewinding is restoring an earlier value.

File form (`to_dict`, version 1): {"version": 1, "step": J (or arclength), "arclength":
bool, "mesh": Mesh.to_dict(), "signs": [+-1] (fixed-energy determinant signs of the
modes accepted on this mesh), "sides": [float] (the side of qbar, 2-DoF crossings),
"shooting_pending": J or null (a collocation sign change awaiting the shooting one),
"arclength_pending": [index, sign] or null (the same under arclength), "chunk": int}.
The form of files written before (no "version", no "chunk") still reads.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..numerics.collocation import Mesh

__all__ = ["DETECTOR_FIELDS", "STATE_VERSION", "ContinuationState"]

STATE_VERSION = 1
DETECTOR_FIELDS = frozenset({"signs", "sides", "shooting_pending", "arclength_pending"})


@dataclass(frozen=True)
class ContinuationState:
    """The continuation's memory (see the module docstring for each field)."""

    step: float
    mesh: Mesh
    arclength: bool = False
    signs: tuple[int, ...] = ()
    sides: tuple[float, ...] = ()
    shooting_pending: float | None = None
    arclength_pending: tuple[int, int] | None = None
    chunk: int = 1

    def with_detected(self, changes: dict) -> ContinuationState:
        """This state with a detector's `changes` (of DETECTOR_FIELDS only)."""
        foreign = sorted(set(changes) - DETECTOR_FIELDS)
        if foreign:
            raise ValueError(f"a detector may not change the continuation's {foreign}")
        return replace(self, **changes)

    def to_dict(self) -> dict:
        pending = self.arclength_pending
        return {
            "version": STATE_VERSION,
            "step": self.step,
            "arclength": self.arclength,
            "mesh": self.mesh.to_dict(),
            "signs": list(self.signs),
            "sides": list(self.sides),
            "shooting_pending": self.shooting_pending,
            "arclength_pending": None if pending is None else list(pending),
            "chunk": self.chunk,
        }

    @classmethod
    def from_dict(cls, data: dict, chunk: int = 1) -> ContinuationState:
        """From `to_dict`'s form, or the dict of files written before it (whose chunk,
        not stored, is `chunk`); ValueError for an unknown version."""
        version = data.get("version")
        if version not in (None, STATE_VERSION):
            raise ValueError(f"continuation state of version {version!r} is not known")
        pending = data.get("arclength_pending")
        shooting = data.get("shooting_pending")
        return cls(
            step=float(data["step"]),
            mesh=Mesh(**data["mesh"]),
            arclength=bool(data["arclength"]),
            signs=tuple(int(s) for s in data.get("signs", ())),
            sides=tuple(float(s) for s in data.get("sides", ())),
            shooting_pending=None if shooting is None else float(shooting),
            arclength_pending=None if pending is None else (int(pending[0]), int(pending[1])),
            chunk=int(data.get("chunk", chunk)),
        )
