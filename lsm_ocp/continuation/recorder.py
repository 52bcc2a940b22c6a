"""What a trace leaves behind as it goes: the checkpoint file, progress, timings.

The checkpoint is rewritten whole (atomically) on the first save of a run, then grows by
appended records: the new modes and the update that follows them, in one write. The
update commits the save (a reader drops modes not followed by one), so a run killed
during a write resumes from its last whole save. A trace from given first modes (a
branch's start modes) is first written once it holds a mode beyond them, or has ended: a
run killed earlier leaves no file and starts again, never one with some of its first
modes or the step they leave not yet set, from which a resume would step differently.
"""

from __future__ import annotations

from ..io.files import append_records
from ..progress import Meter
from .family import Family, StopKind

__all__ = ["Recorder"]


class Recorder:
    """Checkpoint, progress and timings of one trace. `checkpoint` a path or None;
    `progress` True (a line on stderr), False, or a callable receiving the Family;
    `first_modes` the number of given first modes, not checkpointed on their own."""

    def __init__(self, checkpoint, progress, first_modes: int = 0):
        self.checkpoint, self.progress = checkpoint, progress
        self.first_modes = first_modes
        self.timings = {"build": 0.0, "solve": 0.0, "verify": 0.0, "locate": 0.0}
        self.saved_modes = None  # modes already in the checkpoint during this run
        self.meter = Meter(progress is True)

    def save(self, family: Family) -> None:
        """Checkpoint `family` (whether the file may be replaced was checked at the start)."""
        if self.checkpoint is None or self._holding(family):
            return
        family.timings = dict(self.timings)
        if self.saved_modes is None:
            family.save(self.checkpoint, overwrite=True)
        else:
            append_records(self.checkpoint, family.records(self.saved_modes))
        self.saved_modes = len(family.modes)

    def _holding(self, family: Family) -> bool:
        """Whether `family` is still within its given first modes and running (its stop
        is set when the trace ends)."""
        running = family.stop.kind is StopKind.NOT_STARTED
        return running and self.saved_modes is None and len(family.modes) <= self.first_modes

    def report(self, family: Family) -> None:
        if callable(self.progress):
            self.progress(family)
        elif self.progress:
            self.meter.running(_progress_line(family), due=len(family) % 25 == 1)

    def close(self) -> None:
        self.meter.close()


def _progress_line(family: Family) -> str:
    """The running line of a trace: its energy bar, modes, step and last closure."""
    last = family.modes[-1]
    fraction = min(1.0, max(0.0, last.energy / family.energy_max))
    bar = "#" * int(30 * fraction) + "-" * (30 - int(30 * fraction))
    return (
        f"{family.system.name} mode {family.mode} [{bar}] E = {last.energy:.4g}/"
        f"{family.energy_max:g} J, {len(family)} modes, step {family.state.step:.3g} J, "
        f"closure {last.verification.closure_error:.1e}"
    )
