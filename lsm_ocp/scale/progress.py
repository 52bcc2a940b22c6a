"""The progress line of a sweep on stderr."""

from __future__ import annotations

import collections
import math
import time

from ..progress import Meter

__all__ = ["Progress"]


class Progress:
    """Families done, failures and an ETA on stderr: one line rewritten on a terminal,
    else a line every twentieth of the work (and at the end). `sweep` is the running
    sweep (its system, axes, options, cells, tasks and the records it holds); `todo`
    the tasks still to compute."""

    def __init__(self, sweep, todo: int, enabled: bool):
        self.sweep, self.todo, self.enabled = sweep, todo, bool(enabled) and todo > 0
        self.count = self.failed = 0
        self.modes = len(sweep.options["modes"])
        self.per_cell = collections.Counter(cell for cell, _ in sweep.records)
        self.cells_done = sum(count == self.modes for count in self.per_cell.values())
        self.begin = time.perf_counter()
        self.meter = Meter(self.enabled)
        self.every = max(1, todo // 20)
        done = len(sweep.tasks) - todo
        self.meter.stage(
            f"sweep {sweep.system.name}: {len(sweep.cells)} cells x {self.modes} modes = "
            f"{len(sweep.tasks)} families" + (f", {done} already done" if done else "")
        )

    def started(self) -> None:
        self.begin = time.perf_counter()  # the cluster is up: time the work from here

    def done(self, cell, record) -> None:
        self.count += 1
        self.per_cell[tuple(cell)] += 1
        self.cells_done += self.per_cell[tuple(cell)] == self.modes
        failed = record["status"] == "failed"
        self.failed += failed
        if failed:
            values = ", ".join(
                f"{a.label} = {a.values[i]:g}" for a, i in zip(self.sweep.axes, cell, strict=True)
            )
            self.meter.stage(
                f"cell {values}, mode {record['mode']} failed: {record['error']}"[:300]
            )
        due = self.count % self.every == 0 or self.count == self.todo
        self.meter.running(self.line(), due)

    def line(self) -> str:
        elapsed = time.perf_counter() - self.begin
        total = len(self.sweep.tasks)
        done = total - self.todo + self.count
        rate = elapsed / self.count if self.count else math.nan
        eta = rate * (self.todo - self.count)
        return (
            f"sweep: {self.cells_done}/{len(self.sweep.cells)} cells ({done}/{total} families), "
            f"{self.failed} failed, {elapsed / 60:.1f} min, ETA {_duration(eta)}"
        )

    def close(self) -> None:
        self.meter.close()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "unknown"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
