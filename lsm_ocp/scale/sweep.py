"""`sweep`: the families of some modes in every cell of a parameter grid, gathered into
an `Atlas` (the lsm_ocp.atlas docstring describes it and its file).

Each cell and mode is one pure task (`cell.cell_task`) on a dask.distributed cluster
(`parallel.dask_client`), its record taken as it finishes (`parallel.completed`, on
`distributed.as_completed`). A task whose worker process dies is run again by dask's
scheduler, up to `distributed.scheduler.allowed-failures` times (DEATHS_ALLOWED on
lsm_ocp's own local cluster; a given cluster keeps its own setting); after that the
cell is a WORKER_DIED `CellFailure`, which a resume computes again. Each record is
appended to the journal as it arrives, and the file is rewritten at most every
SNAPSHOT_SECONDS and at the end.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import time
import uuid
from pathlib import Path

import numpy as np

from .. import interrupts
from ..checks import positive
from ..continuation.options import too_many_steps
from ..errors import FileError
from ..io import files
from ..model import library
from ..model.system import MechanicalSystem
from .cell import CellFailure, FailureKind, cell_task
from .dataset import atlas_path, build_dataset, read_dataset, records_of, require_for, write_dataset
from .grid import cell_params, grid_axes, grid_differences
from .parallel import (
    StopRequest,
    check_workers,
    checked_modes,
    completed,
    dask_client,
    worker_system,
)
from .progress import Progress
from .result import Atlas

__all__ = ["journal_path", "sweep"]

DEATHS_ALLOWED = 2  # runs of a task after its worker died, on lsm_ocp's local cluster
SNAPSHOT_SECONDS = 60.0  # s between rewrites of `out` while a sweep runs


def sweep(
    system,
    grid,
    modes=None,
    energy_max=None,
    energies=None,
    max_step=None,
    client=None,
    out=None,
    resume=False,
    *,
    overwrite=False,
    workers=None,
    families=False,
    progress=True,
    options=None,
) -> Atlas:
    """Trace the families of `modes` in every cell of `grid` and gather them in an Atlas.

    Parameters
    ----------
    system : MechanicalSystem, a built-in name, or "path/to/file.py:function"
    grid : mapping parameter label -> values; a label is a parameter name (a vector
        parameter: every entry set to the value) or one entry "name[i]" (i from 1, as in
        `design`); the cells are the Cartesian product, in the mapping's order
    modes : linear mode numbers (default all 1..n)
    energy_max : J above the equilibrium, the top of every trace
    energies : the sampled energies (J, <= energy_max); default energy_max * (1, 2, 3, 4) / 4
    max_step : largest continuation step, J (default energy_max / 25)
    client : a distributed.Client or a scheduler address "tcp://host:port" (default a
        local cluster of `workers` processes, one per core by default)
    out : the atlas file (.nc or .zarr), written as the sweep goes (module docstring);
        an existing one is replaced only with `overwrite=True`
    resume : continue the sweep in `out` (same system, grid, modes and options): the
        cells in it or its journal are not computed again; FileError where neither
        exists, ValueError without `out`
    workers : local worker processes; 1 (without `client`) computes in this process
    families : also keep each cell's family in the atlas (`Atlas.family`)
    progress : a line on stderr with the cells and families done, failures and an ETA
    options : the `ContinuationOptions` of every trace (stored in the atlas; default None)

    A cell that fails (no equilibrium, a solver error, its worker dying on every try) is
    recorded (`status` "failed", `error`, `failure`) and the sweep goes on. SIGINT or
    SIGTERM stops it: running traces end at their next step and are dropped, finished
    cells are kept (in `out`), and the Atlas returned has `interrupted` set.
    """
    system = _swept_system(system)
    axes = grid_axes(system, grid)
    options = _sweep_options(system, modes, energy_max, energies, max_step, families, options)
    check_workers(workers)
    _check_resume(resume, overwrite, out)
    out = None if out is None else atlas_path(out)
    require_for(out)  # before any work, not after
    running = _Sweep(system, axes, options)
    with files.locked(out) if out is not None else contextlib.nullcontext():
        if out is not None:
            running.open(out, resume, overwrite)
        running.run(client, workers, progress)
    return running.atlas()


def _check_resume(resume, overwrite, out) -> None:
    """ValueError for a resume that cannot be one: with overwrite, or without a file."""
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other: resume keeps the file.")
    if resume and out is None:
        raise ValueError("resume continues the sweep in out: give out (CLI --out).")


def _swept_system(system) -> MechanicalSystem:
    system = library.load(system) if isinstance(system, str) else system
    if not isinstance(system, MechanicalSystem):
        raise TypeError(
            "system must be a MechanicalSystem, a built-in name or 'path/to/file.py:function', "
            f"got {type(system).__name__}."
        )
    return system


def _sweep_options(system, modes, energy_max, energies, max_step, families, options) -> dict:
    """The options every cell is traced with, checked (the keys stored in the atlas);
    `options` the ContinuationOptions (or None), stored as its dict."""
    energy_max = positive("energy_max", energy_max, "J")
    max_step = None if max_step is None else positive("max_step", max_step, "J")
    stepped = max_step or (options.max_step if options is not None else None)
    problem = too_many_steps(stepped or energy_max / 25, energy_max)
    if problem:  # every cell would fail: refused before the cluster starts
        raise ValueError(f"{problem}, or a lower energy_max.")
    return {
        "modes": checked_modes(modes, system.n),
        "energy_max": energy_max,
        "max_step": max_step,
        "energies": _sampled_energies(energies, energy_max),
        "families": bool(families),
        "continuation": None if options is None else options.to_dict(),
    }


def _sampled_energies(energies, energy_max) -> list[float]:
    if energies is None:
        return [energy_max * f for f in (0.25, 0.5, 0.75, 1.0)]
    try:
        values = np.atleast_1d(np.asarray(energies, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(f"energies must be a list of numbers (J), got {energies!r}.") from None
    if values.ndim != 1 or values.size == 0:
        raise ValueError("energies must be a non-empty list of numbers (J).")
    if not np.all(np.isfinite(values) & (values > 0) & (values <= energy_max * (1 + 1e-12))):
        raise ValueError(
            f"energies must lie in (0, energy_max = {energy_max:g}] J, got {values.tolist()}."
        )
    if np.any(np.diff(values) <= 0):
        raise ValueError(f"energies must increase, got {values.tolist()}.")
    return [float(v) for v in values]


def journal_path(path) -> Path:
    """The journal of the atlas file `path` (hidden, beside it)."""
    path = Path(path)
    return path.parent / f".{path.name}.journal.jsonl"


class _Sweep:
    """One sweep: its cells, the records gathered so far, the file and its journal."""

    def __init__(self, system, axes, options):
        self.system, self.axes, self.options = system, axes, options
        self.model = json.dumps(system.serialize())
        self.cells = list(itertools.product(*[range(len(a.values)) for a in axes]))
        self.tasks = [(cell, mode) for cell in self.cells for mode in options["modes"]]
        self.records = {}  # (cell, mode) -> record
        self.out = self.journal = None
        self.interrupted = False
        self.retried = 0  # task runs repeated because their worker died
        self.written = 0.0

    def header(self) -> dict:
        return {
            "system": self.system.name,
            "model": self.system.serialize(),
            "grid": [a.to_dict() for a in self.axes],
            "options": self.options,
        }

    # -- the file ------------------------------------------------------------------------------

    def open(self, out: Path, resume: bool, overwrite: bool) -> None:
        """Check that `out` may be written (or resumed) and start its journal."""
        self.out, self.journal = out, journal_path(out)
        if resume:
            if not (out.exists() or self.journal.exists()):
                raise files.nothing_to_resume(out)
            if out.exists():
                self._adopt(read_dataset(out), out)
            if self.journal.exists():
                header, records = files.read_records(self.journal, "atlas journal")
                self._check_same(header["grid"], header["options"], header["model"], self.journal)
                for record in records:
                    self._keep(record)
            self.records = {k: r for k, r in self.records.items() if not _recomputable(r)}
        else:
            files.check_writable(out, overwrite)
            if self.journal.exists() and not overwrite and _journaled(self.journal):
                raise FileError(
                    f"{self.journal} holds the cells of a sweep into {out} that was stopped "
                    "before it finished; resume it (resume=True, CLI --resume), or replace "
                    "it (overwrite=True, --force)."
                )
        files.write_records(
            self.journal, "atlas journal", self.header(), list(self.records.values()), True
        )

    def _adopt(self, dataset, path) -> None:
        attrs = dataset.attrs
        self._check_same(
            json.loads(attrs["grid"]),
            json.loads(attrs["options"]),
            json.loads(str(dataset["model"].values.item())),
            path,
        )
        for record in records_of(dataset):
            self._keep(record)

    def _check_same(self, grid, options, model, path) -> None:
        """FileError unless the file is of this sweep (system, grid, modes, options)."""
        differences = grid_differences(grid, [a.to_dict() for a in self.axes])
        differences += [
            (key, value, options.get(key))
            for key, value in self.options.items()
            if options.get(key) != value
        ]
        try:
            stored = MechanicalSystem.deserialize(model)
            differences += stored.differences(self.system)
        except ValueError as error:
            differences.append(str(error))
        if differences:
            raise files.another_run(
                path,
                "sweep",
                differences,
                "Resume with the file's system, grid and options, or write another file.",
            )

    def _keep(self, record) -> None:
        self.records[(tuple(record["cell"]), int(record["mode"]))] = record

    def write(self) -> None:
        """Rewrite `out` atomically with every record so far."""
        if self.out is not None:
            write_dataset(self.dataset(), self.out)
            self.written = time.monotonic()

    # -- the work ------------------------------------------------------------------------------

    def run(self, client, workers, progress) -> None:
        todo = [task for task in self.tasks if task not in self.records]
        meter = Progress(self, len(todo), progress)
        try:
            with interrupts.deferred():
                if todo and workers == 1 and client is None:
                    self._run_here(todo, meter)
                elif todo:
                    self._run_on_cluster(todo, client, workers or os.cpu_count() or 1, meter)
        finally:
            meter.close()
            if self.records:
                self.write()
            if self.journal is not None:
                self.journal.unlink(missing_ok=True)  # the file holds every result now

    def params(self, cell) -> dict:
        return cell_params(self.system, self.axes, cell)

    def _run_here(self, todo, meter) -> None:
        worker_system(self.model, self.system)  # the caller's system, with its solvers
        for cell, mode in todo:
            if interrupts.requested():
                self.interrupted = True
                return
            record = cell_task(self.model, self.params(cell), mode, self.options, None)
            if record is None:
                self.interrupted = True
                return
            self._arrived(cell, record, meter)

    def _run_on_cluster(self, todo, client, workers, meter) -> None:
        """The tasks `todo` on a dask cluster, each record kept as it arrives; on a stop
        request the tasks not finished are cancelled."""
        with dask_client(client, min(workers, len(todo)), "sweep", DEATHS_ALLOWED) as dask:
            if interrupts.requested():
                self.interrupted = True
                return
            stop = StopRequest(dask)
            model = dask.scatter(self.model, broadcast=True)
            token = uuid.uuid4().hex[:8]
            futures = {
                dask.submit(
                    cell_task,
                    model,
                    self.params(cell),
                    mode,
                    self.options,
                    stop.name,
                    key=f"lsm_ocp_cell_{token}-{number}",  # prefix: this sweep's tasks
                    pure=False,
                ): (cell, mode)
                for number, (cell, mode) in enumerate(todo)
            }
            meter.started()
            died = 0
            try:
                for future, result in completed(futures, stop, cancel_on_stop=True):
                    cell, mode = futures[future]
                    record = task_record(result, mode)
                    future.release()
                    if record is not None:
                        died += record["failure"] == FailureKind.WORKER_DIED.name
                        self._arrived(cell, record, meter)
                self.interrupted = stop.is_set()
            finally:
                stop.set()
            self.retried = max(0, worker_deaths(dask, next(iter(futures)).key) - died)

    def _arrived(self, cell, record, meter) -> None:
        record["cell"] = list(cell)
        self._keep(record)
        if self.journal is not None:
            files.append_records(self.journal, [record])
        meter.done(cell, record)
        if self.out is not None and time.monotonic() - self.written > SNAPSHOT_SECONDS:
            self.write()

    # -- the result -------------------------------------------------------------------------------

    def dataset(self):
        return build_dataset(
            self.system, self.axes, self.options, self.records.values(), self.model
        )

    def atlas(self) -> Atlas:
        return Atlas(self.dataset(), self.system, self.out, self.interrupted, self.retried)


def _recomputable(record) -> bool:
    """Whether a resume computes the cell of `record` again (its worker died)."""
    failure = CellFailure.of(record)
    return failure is not None and failure.recomputable


def _journaled(path) -> int:
    """How many records a journal holds (0 for a torn or foreign file)."""
    try:
        return len(files.read_records(path, "atlas journal")[1])
    except (FileError, OSError, ValueError):
        return 0


def task_record(result, mode: int) -> dict | None:
    """The record of a finished task of `cell_task` from its `result` (`completed`): the
    task's own, a `CellFailure`'s when the task erred outside the computation or its
    worker died on every try (dask's KilledWorker), None for a task stopped or cancelled."""
    import distributed

    if isinstance(result, distributed.CancelledError):
        return None
    if not isinstance(result, BaseException):
        return result  # the task's record, None if it was stopped
    if isinstance(result, distributed.KilledWorker):
        tries = result.allowed_failures + 1
        failure = CellFailure(
            FailureKind.WORKER_DIED,
            f"KilledWorker: the worker process died during each of {tries} tries of the "
            "task (killed, out of memory or crashed)",
            tries,
        )
    else:
        failure = CellFailure(FailureKind.TASK_ERROR, f"{type(result).__name__}: {result}")
    return {"mode": mode, "notes": "", "seconds": math.nan} | failure.fields()


def worker_deaths(client, key) -> int:
    """How many times a worker died running a task of `key`'s dask prefix (this sweep's
    tasks): the scheduler's count, 0 when the scheduler runs no functions for clients."""
    from dask.utils import key_split

    prefix = key_split(key)

    def count(dask_scheduler):
        found = dask_scheduler.task_prefixes.get(prefix)
        return 0 if found is None else int(found.suspicious)

    try:
        return int(client.run_on_scheduler(count))
    except Exception:
        return 0
