"""Atlases: how the modes of a system change with its parameters.

`sweep(system, grid, modes, energy_max)` traces the families of `modes` in every cell of
a grid of parameter values (the Cartesian product of `grid`'s values) on a
dask.distributed cluster (`lsm_ocp.parallel`: by default a local cluster of worker
processes, one per core) and gathers, per cell and mode, what the analysis predicts and
what the family does, into an `Atlas`. Its `dataset` is an xarray Dataset:

dimensions
    one per swept parameter, named as its grid key with "[i]" turned into "_i"
    ("stiffness", "stiffness_2" for the grid key "stiffness[2]", the second entry of a
    vector parameter, numbered as in `design`'s parameter labels); `mode` (the linear
    mode numbers traced); `energy` (the sampled energies, J above the equilibrium);
    `coordinate` (the system's coordinate names); `point` (special points, padded)
per cell (parameters)
    `rosenberg` (1: Rosenberg manifolds predicted, 0: not), `rosenberg_energy_limit`
    (J), `equilibrium` (…, coordinate)
per cell and mode (parameters, mode)
    `status` ("done", "failed", "" not computed), `error` (why a cell failed), `notes`,
    `omega_squared` (1/s^2), `resonance_margin`, `reach` (highest energy traced, J),
    `stop_kind` (a `StopKind` name), `stop_message`, `modes_traced`, `all_verified`,
    `max_potential_gap` (J; <= 1e-8 on a Rosenberg manifold), `first_branch_point`,
    `first_fold`, `first_equilibrium_crossing` (lowest energy of each kind, J; NaN:
    none up to `reach`), `special_energy`, `special_kind` (…, point: every special point
    in trace order), `stable_fraction` (of the sampled energies reached), `seconds`
at the sampled energies (parameters, mode, energy)
    `period` (s), `potential_gap` (J), `closure`, `max_multiplier` (the largest |Floquet
    multiplier| besides the trivial pair at +1), `stable` (1 when those all have
    |mu| <= 1 + 1e-6, else 0), and `q0`, `q1` (…, coordinate): the brake points (rad or
    m). NaN where the family does not reach the energy, or the cell failed.
the file
    `model` (the serialized model of the swept system, JSON, a variable since HDF5
    attributes are limited to 64 kB); optionally `family` (parameters, mode: each cell's
    family as JSON, `Atlas.family`); attributes `grid` and `options` (JSON), `system`,
    `fingerprint`, counts of cells done, failed and pending.

A value "at a sampled energy" is the family's stored mode when one lies at that energy
(within 1e-9 J), else the mode re-solved there (`Family.mode_at`), with its independent
verification and its Floquet multipliers (`verify.floquet_multipliers`) computed for it.
Flags (`rosenberg`, `all_verified`, `stable`) are floats, 1 or 0, NaN where unknown.

`out=` is one file, netCDF (`.nc`, h5netcdf) or Zarr (`.zarr`, a folder), rewritten
atomically (a temporary file renamed over it) at the end and at most every minute while
the sweep runs. Each finished task is also appended, as it arrives, to a journal beside
it (".NAME.journal.jsonl"), so a sweep that is killed loses no finished cell:
`resume=True` reads the file and the journal and computes only what is missing. The
journal is removed once the file holds every result.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import json
import math
import os
import re
import shutil
import sys
import time
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import interrupts
from ..checks import positive
from ..continuation.family import Family, PointKind, StopKind
from ..continuation.options import ContinuationOptions
from ..continuation.trace import trace_family
from ..errors import FileError, LsmOcpError
from ..io import files
from ..io.specs import read_spec, spec_outputs, spec_system, spec_value
from ..model import library
from ..model.analysis import analyze
from ..model.system import MechanicalSystem
from .parallel import (
    StopRequest,
    _checked_modes,
    check_workers,
    dask_client,
    task_stop,
    worker_system,
)

__all__ = ["Atlas", "load_atlas", "read_sweep_spec", "sweep"]

FORMAT_VERSION = 1
STABLE_TOL = 1e-6  # stable: every |nontrivial Floquet multiplier| <= 1 + STABLE_TOL
SAMPLE_MATCH = 1e-9  # J: a stored mode this close to a sampled energy is used as it is
SNAPSHOT_SECONDS = 60.0  # s between rewrites of `out` while a sweep runs
_SUFFIXES = (".nc", ".zarr")

# the dataset's variables: name -> (dimensions after the parameters', kind, units, meaning)
_CELL, _MODE, _ENERGY, _ENERGY_Q, _POINT, _CELL_Q = (
    (),
    ("mode",),
    ("mode", "energy"),
    ("mode", "energy", "coordinate"),
    ("mode", "point"),
    ("coordinate",),
)
VARIABLES = {
    "status": (_MODE, str, "", '"done", "failed", or "" (not computed)'),
    "error": (_MODE, str, "", "why the cell failed"),
    "notes": (_MODE, str, "", "warnings, and what went wrong at a sampled energy"),
    "omega_squared": (_MODE, float, "1/s^2", "linear frequency squared"),
    "resonance_margin": (_MODE, float, "1", "distance of the frequency ratios from integers"),
    "reach": (_MODE, float, "J", "highest energy traced above the equilibrium"),
    "stop_kind": (_MODE, str, "", "why the trace ended (a StopKind name)"),
    "stop_message": (_MODE, str, "", "why the trace ended, in words"),
    "modes_traced": (_MODE, float, "1", "modes in the family"),
    "all_verified": (_MODE, float, "1", "1 if every mode verified independently"),
    "max_potential_gap": (_MODE, float, "J", "largest min_t V - V(qbar) over the family"),
    "first_branch_point": (_MODE, float, "J", "lowest branch point (NaN: none)"),
    "first_fold": (_MODE, float, "J", "lowest fold (NaN: none)"),
    "first_equilibrium_crossing": (_MODE, float, "J", "lowest mode through qbar (NaN: none)"),
    "stable_fraction": (_MODE, float, "1", "stable share of the sampled energies reached"),
    "seconds": (_MODE, float, "s", "wall time of the cell's task"),
    "special_energy": (_POINT, float, "J", "energies of the special points, trace order"),
    "special_kind": (_POINT, str, "", "kinds of the special points (PointKind names)"),
    "period": (_ENERGY, float, "s", "period at the sampled energy"),
    "potential_gap": (_ENERGY, float, "J", "min_t V(q(t)) - V(qbar) at the sampled energy"),
    "closure": (_ENERGY, float, "1", "independent closure |x(T) - x(0)|"),
    "max_multiplier": (_ENERGY, float, "1", "largest |nontrivial Floquet multiplier|"),
    "stable": (_ENERGY, float, "1", f"1 if every |nontrivial multiplier| <= 1 + {STABLE_TOL:g}"),
    "q0": (_ENERGY_Q, float, "rad or m", "brake point at t = 0"),
    "q1": (_ENERGY_Q, float, "rad or m", "brake point at t = T/2"),
    "rosenberg": (_CELL, float, "1", "1 if Rosenberg manifolds are predicted (analyze)"),
    "rosenberg_energy_limit": (_CELL, float, "J", "energy below which the theorem holds"),
    "equilibrium": (_CELL_Q, float, "rad or m", "the equilibrium qbar"),
}
_FAMILY = "family"  # optional variable (parameters, mode): the family as JSON


# -- the grid ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One swept parameter entry: `label` as given ("stiffness[2]"), its dimension name
    ("stiffness_2"), the parameter `name`, the 0-based `entry` of a vector parameter
    (None: the whole parameter, every entry set to the value), and the `values`."""

    label: str
    dim: str
    name: str
    entry: int | None
    values: tuple

    def to_dict(self) -> dict:
        return {"label": self.label, "values": list(self.values)}


_LABEL = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[\s*(\d+)\s*\])?\s*$")
_RESERVED = {"mode", "energy", "coordinate", "point"}


def grid_axes(system: MechanicalSystem, grid) -> list[Axis]:
    """The axes of `grid` (a mapping label -> values) for `system`; ValueError naming
    what is wrong."""
    if not hasattr(grid, "items") or not grid:
        raise ValueError(
            "grid must be a mapping from parameter labels to values, e.g. "
            "{'stiffness': [5, 10, 15], 'rest_angle': [0, 0.5]}."
        )
    axes, taken = [], set()
    sizes = dict(zip(system.param_names, system.param_sizes, strict=True))
    for label, values in grid.items():
        match = _LABEL.match(str(label))
        if match is None or match.group(1) not in sizes:
            raise ValueError(
                f"grid key {label!r} is not a parameter of {system.name}: give one of "
                f"{list(system.param_names)}, or one entry of a vector parameter as NAME[i] "
                "(i from 1)."
            )
        name, index = match.group(1), match.group(2)
        size = sizes[name]
        if index is not None:
            entry = int(index) - 1
            if size == 1:
                raise ValueError(f"grid key {label!r}: {name} is a scalar parameter, use {name!r}.")
            if not 0 <= entry < size:
                raise ValueError(
                    f"grid key {label!r}: {name} has entries {name}[1] .. {name}[{size}]."
                )
        else:
            entry = None
        entries = set(range(size)) if entry is None else {entry}
        if any((name, e) in taken for e in entries):
            raise ValueError(f"grid key {label!r} sets an entry of {name} another key sets too.")
        taken |= {(name, e) for e in entries}
        dim = name if entry is None else f"{name}_{entry + 1}"
        if dim in _RESERVED:
            raise ValueError(f"grid key {label!r}: the dimension {dim!r} is reserved.")
        axes.append(
            Axis(
                f"{name}[{entry + 1}]" if entry is not None else name,
                dim,
                name,
                entry,
                _axis_values(label, values),
            )
        )
    return axes


def _axis_values(label, values) -> tuple:
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"grid[{label!r}] must be a list of numbers, got {values!r}.") from None
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)):
        raise ValueError(f"grid[{label!r}] must be a non-empty list of finite numbers.")
    if np.unique(array).size != array.size:
        raise ValueError(f"grid[{label!r}] has repeated values: {array.tolist()}.")
    return tuple(float(v) for v in array)


def cell_params(system: MechanicalSystem, axes, cell) -> dict:
    """The parameter values (JSON-ready) of the grid cell with indices `cell`, the
    others as in `system`."""
    values = {}
    for axis, index in zip(axes, cell, strict=True):
        value = axis.values[index]
        current = values.get(axis.name, system.params[axis.name])
        if axis.entry is None:
            values[axis.name] = [value] * np.size(current) if np.ndim(current) else value
        else:
            current = list(np.ravel(current))
            current[axis.entry] = value
            values[axis.name] = current
    return values


def _with_cell(system, params: dict) -> MechanicalSystem:
    return system.with_params(
        **{k: (np.asarray(v, dtype=float) if isinstance(v, list) else v) for k, v in params.items()}
    )


# -- one task ------------------------------------------------------------------------------


def _cell_task(model_json: str, params: dict, mode: int, options: dict, stop_name):
    """Worker: the record of one cell and mode (see `VARIABLES`), or None when the
    caller asked to stop (before or during the trace: the cell is left for a resume)."""
    with task_stop(stop_name) as stopped:
        if stopped():
            return None
        started = time.perf_counter()
        record = {"mode": mode, "status": "done", "error": "", "notes": ""}
        with warnings.catch_warnings(record=True) as caught:  # into the record's notes
            warnings.simplefilter("always")
            try:
                system = _with_cell(worker_system(model_json), params)
                if _compute(system, mode, options, record) is None:
                    return None
            except Exception as error:  # the cell fails, the sweep goes on
                record.update(status="failed", error=f"{type(error).__name__}: {error}")
        told = list(dict.fromkeys(f"warning: {w.message}" for w in caught))
        record["notes"] = "; ".join([n for n in [record["notes"]] if n] + told)
        record["seconds"] = time.perf_counter() - started
        return record


def _compute(system, mode, options, record):
    """Fill `record` for `mode` of `system`; None if the trace was interrupted."""
    report = analyze(system)
    record.update(
        rosenberg=float(report.rosenberg_predicted),
        rosenberg_energy_limit=float(report.rosenberg_energy_limit),
        equilibrium=report.equilibrium.tolist(),
        omega_squared=float(report.omega_squared[mode - 1]),
        resonance_margin=float(report.resonance_margins[mode - 1]),
    )
    continuation = options.get("continuation") and ContinuationOptions.from_dict(
        options["continuation"]
    )
    family = trace_family(
        system,
        mode,
        options["energy_max"],
        max_step=options["max_step"],
        progress=False,
        options=continuation,
    )
    if family.stop.kind is StopKind.INTERRUPTED:
        return None
    record.update(family_fields(family))
    samples, notes = sample_family(family, options["energies"])
    record.update(samples)
    reached = [s for s in samples["stable"] if not math.isnan(s)]
    record["stable_fraction"] = float(np.mean(reached)) if reached else math.nan
    record["notes"] = "; ".join(notes)
    if options.get("families"):
        record[_FAMILY] = family_json(family)
    return record


def family_fields(family: Family) -> dict:
    """The per-family values of an atlas record (reach, stop, special points, ...)."""
    energies = family.energies

    def lowest(kind):
        found = family.energies_of(kind)
        return float(min(found)) if found else math.nan

    return {
        "reach": float(energies.max()) if len(energies) else math.nan,
        "stop_kind": family.stop.kind.name,
        "stop_message": family.stop.message,
        "modes_traced": float(len(family)),
        "all_verified": float(family.all_verified) if len(family) else math.nan,
        "max_potential_gap": float(np.max(np.abs(family.potential_gaps)))
        if len(family)
        else math.nan,
        "first_branch_point": lowest(PointKind.BRANCH_POINT),
        "first_fold": lowest(PointKind.FOLD),
        "first_equilibrium_crossing": lowest(PointKind.EQUILIBRIUM_CROSSING),
        "special_energy": [float(p.energy) for p in family.special_points],
        "special_kind": [p.kind.name for p in family.special_points],
    }


def sample_mode(family: Family, energy: float):
    """The family's mode at `energy`: the stored one within SAMPLE_MATCH J, else re-solved
    there (`Family.mode_at`); None beyond the energies traced."""
    energies = family.energies
    if (
        not len(energies)
        or not energies.min() - SAMPLE_MATCH <= energy <= energies.max() + SAMPLE_MATCH
    ):
        return None
    index = int(np.argmin(np.abs(energies - energy)))
    if abs(energies[index] - energy) <= SAMPLE_MATCH:
        return family.modes[index]
    return family.mode_at(energy)


def sample_family(family: Family, energies) -> tuple[dict, list]:
    """({variable: list over `energies`}, notes): period, brake points, potential gap,
    closure and Floquet stability of the family's mode at each energy (NaN beyond its
    reach or where the re-solve fails, with a note)."""
    from ..orbit.verify import floquet_multipliers

    n = family.equilibrium.size
    nan, nans = math.nan, [math.nan] * n
    out = {k: [] for k in ("period", "potential_gap", "closure", "max_multiplier", "stable")}
    out["q0"], out["q1"] = [], []
    notes = []
    for energy in energies:
        values = {k: nan for k in out} | {"q0": nans, "q1": nans}
        try:
            mode = sample_mode(family, energy)
            if mode is not None:
                multipliers = floquet_multipliers(family.system, mode.q0, mode.period, mode.params)
                largest = float(np.max(np.abs(nontrivial_multipliers(multipliers)), initial=1.0))
                values = {
                    "period": float(mode.period),
                    "potential_gap": float(mode.verification.potential_gap),
                    "closure": float(mode.verification.closure_error),
                    "max_multiplier": largest,
                    "stable": float(largest <= 1 + STABLE_TOL),
                    "q0": mode.q0.tolist(),
                    "q1": mode.q1.tolist(),
                }
        except Exception as error:
            notes.append(f"E = {energy:g} J: {type(error).__name__}: {error}")
        for key, value in values.items():
            out[key].append(value)
    return out, notes


def nontrivial_multipliers(multipliers) -> np.ndarray:
    """Floquet multipliers without the trivial pair at +1 (time shift and energy): the
    two closest to +1. They form a Jordan block, which the integration error splits by
    about its square root (|mu| = 1 + 3e-6 at tolerance 1e-11), so they say nothing
    about stability."""
    multipliers = np.asarray(multipliers, dtype=complex)
    return np.delete(multipliers, np.argsort(np.abs(multipliers - 1.0))[:2])


def family_json(family: Family) -> str:
    """A family as JSON text without its model (the atlas holds that)."""
    header = family.header()
    header["model"] = None
    return files.to_json({"header": header, "records": family.records()})


# -- the sweep -----------------------------------------------------------------------------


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
    energies : energies (J, at most energy_max) at which periods, brake points, potential
        gaps and stability are sampled; default energy_max * (0.25, 0.5, 0.75, 1)
    max_step : largest continuation step, J (default energy_max / 25)
    client : a dask.distributed Client or a scheduler address "tcp://host:port"; default
        a local cluster of `workers` processes (default one per core), shut down at the end
    out : the atlas file (.nc or .zarr), written as the sweep goes (module docstring);
        an existing one is replaced only with `overwrite=True`
    resume : continue the sweep in `out` (the same system, grid, modes and options):
        cells already there (or in its journal) are not computed again; without `out`
        or its journal, a new sweep starts
    workers : local worker processes; 1 (without `client`) computes in this process
    families : also keep each cell's family in the atlas (`Atlas.family`)
    progress : a line on stderr with the cells and families done, failures and an ETA
    options : the `ContinuationOptions` of every trace (stored in the atlas; default None)

    Each cell and mode is one task (the serialized model, the parameter values, the mode,
    the options) -> record. A task that fails (no equilibrium, a solver error, its worker
    dying twice: a task whose worker dies is tried once more elsewhere) is recorded with
    its reason (`status` "failed", `error`) and the sweep goes on. SIGINT or SIGTERM
    stops the sweep: running traces end at their next step and are dropped, every
    finished cell is kept (in `out`), and the Atlas returned has `interrupted` set.
    """
    system = _swept_system(system)
    axes = grid_axes(system, grid)
    continuation, options = (
        options,
        _sweep_options(system, modes, energy_max, energies, max_step, families),
    )
    options["continuation"] = None if continuation is None else continuation.to_dict()
    check_workers(workers)
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other: resume keeps the file.")
    out = None if out is None else _atlas_path(out)
    _require_for(out)  # before any work, not after
    sweep_ = _Sweep(system, axes, options)
    with files.locked(out) if out is not None else contextlib.nullcontext():
        if out is not None:
            sweep_.open(out, resume, overwrite)
        sweep_.run(client, workers, progress)
    return sweep_.atlas()


def _swept_system(system) -> MechanicalSystem:
    system = library.load(system) if isinstance(system, str) else system
    if not isinstance(system, MechanicalSystem):
        raise TypeError(
            "system must be a MechanicalSystem, a built-in name or 'path/to/file.py:function', "
            f"got {type(system).__name__}."
        )
    return system


def _sweep_options(system, modes, energy_max, energies, max_step, families) -> dict:
    """The options every cell is traced with, checked (the keys stored in the atlas)."""
    energy_max = positive("energy_max", energy_max, "J")
    return {
        "modes": _checked_modes(modes, system.n),
        "energy_max": energy_max,
        "max_step": None if max_step is None else positive("max_step", max_step, "J"),
        "energies": _sampled_energies(energies, energy_max),
        "families": bool(families),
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


def _atlas_path(path) -> Path:
    path = Path(path)
    if path.suffix not in _SUFFIXES:
        raise ValueError(f"an atlas file is .nc (netCDF) or .zarr, not {path.name!r}.")
    return path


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
        self.retried = 0  # tasks run again because their worker died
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
            if out.exists():
                self._adopt(_read_dataset(out), out)
            if self.journal.exists():
                header, records = files.read_records(self.journal, "atlas journal")
                self._check_same(header["grid"], header["options"], header["model"], self.journal)
                for record in records:
                    self._keep(record)
            # a worker that died says nothing about the cell: compute it again
            self.records = {
                k: r for k, r in self.records.items() if not r["error"].startswith("KilledWorker")
            }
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
        differences = []
        mine = [a.to_dict() for a in self.axes]
        if grid != mine:
            differences.append(f"grid {_grid_text(grid)} instead of {_grid_text(mine)}")
        for key, value in self.options.items():
            if options.get(key) != value:
                differences.append(f"{key} {options.get(key)!r} instead of {value!r}")
        try:
            stored = MechanicalSystem.deserialize(model)
            differences += stored.differences(self.system)
        except ValueError as error:
            differences.append(str(error))
        if differences:
            raise FileError(
                f"cannot resume {path}: it is another sweep ("
                + "; ".join(differences)
                + "). Resume with the file's system and options, or write another file."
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
        meter = _Progress(self, len(todo), progress)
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
            record = _cell_task(self.model, self.params(cell), mode, self.options, None)
            if record is None:
                self.interrupted = True
                return
            self._arrived(cell, record, meter)

    def _run_on_cluster(self, todo, client, workers, meter) -> None:
        import distributed

        with dask_client(client, min(workers, len(todo)), "sweep") as dask:
            if interrupts.requested():
                self.interrupted = True
                return
            stop = StopRequest(dask)
            model = dask.scatter(self.model, broadcast=True)
            token = uuid.uuid4().hex[:8]
            futures, tries = {}, {}

            def submit(cell, mode):
                tries[(cell, mode)] = tries.get((cell, mode), 0) + 1
                number = len(tries) + sum(tries.values())
                future = dask.submit(
                    _cell_task,
                    model,
                    self.params(cell),
                    mode,
                    self.options,
                    stop.name,
                    key=f"lsm_ocp-cell-{token}-{number}",
                    pure=False,
                )
                futures[future] = (cell, mode)
                return future

            for cell, mode in todo:
                submit(cell, mode)
            meter.started()
            pending = distributed.as_completed(list(futures), loop=dask.loop)
            try:
                while not pending.is_empty():
                    batch = pending.next_batch(block=False)
                    for future in batch:
                        cell, mode = futures.pop(future)
                        record, died = _result(future, mode)
                        future.release()
                        if died and tries[(cell, mode)] < 2:
                            # a dying worker takes its finished results and the tasks it
                            # held with it: once more, elsewhere
                            pending.add(submit(cell, mode))
                            self.retried += 1
                        elif record is not None:
                            self._arrived(cell, record, meter)
                    if interrupts.requested():
                        self.interrupted = True
                        stop.set()  # running traces end at their next step ...
                        dask.cancel(list(futures))  # ... and are dropped, with the queued ones
                        return
                    if not batch:
                        time.sleep(0.1)
            finally:
                stop.set()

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


def _journaled(path) -> int:
    """How many records a journal holds (0 for a torn or foreign file)."""
    try:
        return len(files.read_records(path, "atlas journal")[1])
    except (FileError, OSError, ValueError):
        return 0


def _result(future, mode) -> tuple[dict | None, bool]:
    """(record, whether its worker died): the task's record, a failed record for a worker
    that died or an error outside the task, None for a task stopped or cancelled."""
    import distributed

    try:
        return future.result(), False
    except distributed.CancelledError:
        return None, False
    except distributed.KilledWorker:
        reason = (
            "KilledWorker: the worker process died during the task, twice (killed, out of "
            "memory or crashed)"
        )
        died = True
    except Exception as error:
        reason, died = f"{type(error).__name__}: {error}", False
    failed = {"mode": mode, "status": "failed", "error": reason, "notes": "", "seconds": math.nan}
    return failed, died


def _grid_text(grid) -> str:
    return "{" + ", ".join(f"{g['label']}: {len(g['values'])} values" for g in grid) + "}"


class _Progress:
    """Families done, failures and an ETA on stderr: one line rewritten on a terminal,
    else a line every twentieth of the work (and at the end)."""

    def __init__(self, sweep: _Sweep, todo: int, enabled: bool):
        self.sweep, self.todo, self.enabled = sweep, todo, bool(enabled) and todo > 0
        self.count = self.failed = 0
        self.modes = len(sweep.options["modes"])
        self.per_cell = collections.Counter(cell for cell, _ in sweep.records)
        self.cells_done = sum(count == self.modes for count in self.per_cell.values())
        self.begin = time.perf_counter()
        self.stream = sys.stderr
        self.tty = self.enabled and self.stream.isatty()
        self.every = max(1, todo // 20)
        if self.enabled:
            done = len(sweep.tasks) - todo
            modes = len(sweep.options["modes"])
            self.stream.write(
                f"sweep {sweep.system.name}: {len(sweep.cells)} cells x {modes} modes = "
                f"{len(sweep.tasks)} families" + (f", {done} already done" if done else "") + "\n"
            )
            self.stream.flush()

    def started(self) -> None:
        self.begin = time.perf_counter()  # the cluster is up: time the work from here

    def done(self, cell, record) -> None:
        self.count += 1
        self.per_cell[tuple(cell)] += 1
        self.cells_done += self.per_cell[tuple(cell)] == self.modes
        failed = record["status"] == "failed"
        self.failed += failed
        if not self.enabled:
            return
        if failed:
            values = ", ".join(
                f"{a.label} = {a.values[i]:g}" for a, i in zip(self.sweep.axes, cell, strict=True)
            )
            text = f"cell {values}, mode {record['mode']} failed: {record['error']}"
            self.stream.write(("\r" if self.tty else "") + text[:300] + "\n")
        if self.tty or self.count % self.every == 0 or self.count == self.todo:
            self.stream.write(("\r" if self.tty else "") + self.line() + ("" if self.tty else "\n"))
        self.stream.flush()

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
        if self.tty and self.count:
            self.stream.write("\n")
            self.stream.flush()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "unknown"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


# -- the dataset ---------------------------------------------------------------------------


def build_dataset(system, axes, options, records, model_json=None):
    """The atlas Dataset of `records` (those missing: NaN and "")."""
    import xarray as xr

    arrays, family_text = _filled_arrays(system, axes, options, list(records))
    param_dims = [a.dim for a in axes]
    data_vars = {}
    for name, (dims, _, units, meaning) in VARIABLES.items():
        attrs = {"long_name": meaning} | ({"units": units} if units else {})
        data_vars[name] = (param_dims + list(dims), arrays[name], attrs)
    if family_text is not None:
        data_vars[_FAMILY] = ([*param_dims, "mode"], family_text, {"long_name": "family, JSON"})
    data_vars["model"] = (
        (),
        model_json or json.dumps(system.serialize()),
        {"long_name": "the swept system's serialized model (MechanicalSystem.serialize), JSON"},
    )
    coords = _dataset_coordinates(system, axes, options)
    return xr.Dataset(data_vars, coords, _dataset_attributes(system, axes, options, arrays))


def _filled_arrays(system, axes, options, records):
    """The variables' arrays (cells x their own dims), and the families' JSON or None."""
    modes, energies = list(options["modes"]), list(options["energies"])
    points = max([len(r.get("special_energy", [])) for r in records] + [1])
    shape = [len(a.values) for a in axes]
    sizes = {"mode": len(modes), "energy": len(energies), "coordinate": system.n, "point": points}
    arrays = {}
    for name, (dims, kind, _, _) in VARIABLES.items():
        full = shape + [sizes[d] for d in dims]
        arrays[name] = np.full(full, "", dtype=object) if kind is str else np.full(full, np.nan)
    family_text = (
        np.full([*shape, len(modes)], "", dtype=object) if options.get("families") else None
    )
    column = {mode: k for k, mode in enumerate(modes)}
    for record in records:
        cell, k = tuple(record["cell"]), column[int(record["mode"])]
        for name, (dims, _, _, _) in VARIABLES.items():
            if name not in record:
                continue
            value = record[name]
            if dims in (_CELL, _CELL_Q):
                arrays[name][cell] = value
            elif dims == _POINT:
                arrays[name][(*cell, k, slice(0, len(value)))] = value
            else:
                arrays[name][(*cell, k)] = value
        if family_text is not None and _FAMILY in record:
            family_text[(*cell, k)] = record[_FAMILY]
    return arrays, family_text


def _dataset_coordinates(system, axes, options) -> dict:
    coords = {
        a.dim: (
            a.dim,
            np.array(a.values),
            {"label": a.label, "parameter": a.name}
            | ({"entry": a.entry + 1} if a.entry is not None else {}),
        )
        for a in axes
    }
    modes, energies = list(options["modes"]), list(options["energies"])
    return coords | {
        "mode": ("mode", np.array(modes, dtype=np.int64), {"long_name": "linear mode number"}),
        "energy": ("energy", np.array(energies), {"units": "J", "long_name": "energy above qbar"}),
        "coordinate": ("coordinate", np.array(system.coordinates, dtype=object)),
    }


def _dataset_attributes(system, axes, options, arrays) -> dict:
    status = arrays["status"]
    return {
        "format": "lsm_ocp",
        "kind": "atlas",
        "format_version": FORMAT_VERSION,
        "package_version": files.package_version(),
        "system": system.name,
        "fingerprint": system.fingerprint,
        "grid": json.dumps([a.to_dict() for a in axes]),
        "options": json.dumps(options),
        "families_done": int(np.sum(status == "done")),
        "families_failed": int(np.sum(status == "failed")),
        "families_pending": int(np.sum(status == "")),
    }


def records_of(dataset) -> list[dict]:
    """The records (as the tasks made them) of an atlas Dataset's computed cells."""
    axes_dims = [a["label"] for a in json.loads(dataset.attrs["grid"])]
    dims = list(dataset["status"].dims[: len(axes_dims)])
    status = dataset["status"].values
    values = {name: dataset[name].values for name in VARIABLES}
    families = dataset[_FAMILY].values if _FAMILY in dataset else None
    modes = [int(m) for m in dataset["mode"].values]
    records = []
    for index in zip(*np.nonzero(status != ""), strict=True):
        cell, k = tuple(int(i) for i in index[: len(dims)]), int(index[len(dims)])
        record = {"cell": list(cell), "mode": modes[k]}
        for name, (kind_dims, kind, _, _) in VARIABLES.items():
            if kind_dims in (_CELL, _CELL_Q):
                value = values[name][cell]
            else:
                value = values[name][(*cell, k)]
            if kind_dims == _POINT:
                kinds = values["special_kind"][(*cell, k)]
                value = value[[bool(str(x)) for x in kinds]]
            record[name] = _plain(value, kind)
        if families is not None and str(families[(*cell, k)]):
            record[_FAMILY] = str(families[(*cell, k)])
        records.append(record)
    return records


def _plain(value, kind):
    if kind is str:
        return [str(v) for v in value] if np.ndim(value) else str(value)
    return np.asarray(value, dtype=float).tolist()


def write_dataset(dataset, path) -> None:
    """Write an atlas Dataset to `path` (.nc or .zarr) atomically: to a temporary name
    beside it, then renamed over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}"
    try:
        _require_for(path)
        if path.suffix == ".zarr":
            dataset.to_zarr(temporary, mode="w", zarr_format=2, consolidated=True)
            previous = path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.old"
            if path.exists():
                os.replace(path, previous)
            os.replace(temporary, path)
            shutil.rmtree(previous, ignore_errors=True)
        else:
            dataset.to_netcdf(temporary, engine="h5netcdf")
            os.replace(temporary, path)
    except BaseException:
        if temporary.is_dir():
            shutil.rmtree(temporary, ignore_errors=True)
        else:
            temporary.unlink(missing_ok=True)
        raise


def _read_dataset(path):
    path = Path(path)
    if not path.exists():
        raise FileError(f"{path} does not exist.")
    _require_for(path)
    import xarray as xr

    try:
        if path.suffix == ".zarr":
            with xr.open_zarr(path, consolidated=True) as opened:
                dataset = opened.load()
        else:
            with xr.open_dataset(path, engine="h5netcdf") as opened:
                dataset = opened.load()
    except (OSError, ValueError, KeyError) as error:
        raise FileError(
            f"{path} is not a readable atlas ({type(error).__name__}: {error})."
        ) from None
    if dataset.attrs.get("format") != "lsm_ocp" or dataset.attrs.get("kind") != "atlas":
        raise FileError(f"{path} is not an lsm_ocp atlas.")
    if int(dataset.attrs.get("format_version", 0)) > FORMAT_VERSION:
        raise FileError(
            f"{path} was written by lsm_ocp {dataset.attrs.get('package_version')} in atlas "
            f"format {dataset.attrs['format_version']}; this lsm_ocp reads up to "
            f"{FORMAT_VERSION}: upgrade lsm_ocp."
        )
    return dataset


def _require_for(path) -> None:
    """LsmOcpError unless the packages for atlases (and for `path`'s format) import."""
    _require("xarray", "atlases")
    if path is not None and Path(path).suffix == ".zarr":
        _require("zarr", ".zarr atlases")
    elif path is not None:
        _require("h5netcdf", "netCDF atlases")
        _require("h5py", "netCDF atlases")


def _require(module: str, what: str) -> None:
    try:
        __import__(module)
    except ImportError:
        raise LsmOcpError(
            f"{what} need the package {module}: pip install 'lsm_ocp[atlas]'."
        ) from None


# -- the value -----------------------------------------------------------------------------


@dataclass
class Atlas:
    """The result of `sweep`: `dataset` (xarray, see the module docstring), the swept
    `system` (the base model; `system_at` gives a cell's), the file `path` (None if not
    written), whether the sweep was `interrupted`, and how many tasks it `retried`
    because their worker died (0 for an atlas read from a file)."""

    dataset: object
    system: MechanicalSystem
    path: Path | None = None
    interrupted: bool = False
    retried: int = 0

    @property
    def axes(self) -> list[Axis]:
        return grid_axes(
            self.system,
            {g["label"]: g["values"] for g in json.loads(self.dataset.attrs["grid"])},
        )

    @property
    def grid(self) -> dict:
        """{label: values} of the swept parameters, in order."""
        return {a.label: np.array(a.values) for a in self.axes}

    @property
    def options(self) -> dict:
        return json.loads(self.dataset.attrs["options"])

    @property
    def modes(self) -> list[int]:
        return [int(m) for m in self.dataset["mode"].values]

    @property
    def energies(self) -> np.ndarray:
        return np.asarray(self.dataset["energy"].values, dtype=float)

    @property
    def complete(self) -> bool:
        """Every cell and mode computed (done or failed)."""
        return bool(np.all(self.dataset["status"].values != ""))

    @property
    def failures(self) -> list[dict]:
        """The failed cells: {"params": {label: value}, "mode": m, "error": reason}."""
        failed = []
        status, errors = self.dataset["status"].values, self.dataset["error"].values
        axes = self.axes
        for index in zip(*np.nonzero(status == "failed"), strict=True):
            failed.append(
                {
                    "params": {a.label: a.values[i] for a, i in zip(axes, index[:-1], strict=True)},
                    "mode": self.modes[index[-1]],
                    "error": str(errors[index]),
                }
            )
        return failed

    def _cell(self, values: dict) -> tuple:
        axes, cell = self.axes, []
        by_key = {a.dim: a for a in axes} | {a.label: a for a in axes}
        unknown = set(values) - set(by_key)
        missing = [a.dim for a in axes if a.dim not in values and a.label not in values]
        if unknown or missing:
            raise ValueError(
                f"give a value of each swept parameter {[a.dim for a in axes]}"
                + (f"; unknown: {sorted(unknown)}" if unknown else "")
            )
        chosen = {by_key[k].dim: v for k, v in values.items()}
        for axis in axes:
            grid = np.array(axis.values)
            index = int(np.argmin(np.abs(grid - chosen[axis.dim])))
            if not np.isclose(grid[index], chosen[axis.dim], rtol=1e-9, atol=1e-12):
                raise ValueError(
                    f"{axis.label} = {chosen[axis.dim]} is not a grid value ({axis.values})."
                )
            cell.append(index)
        return tuple(cell)

    def system_at(self, **values) -> MechanicalSystem:
        """The system of a grid cell, given by its swept values (by dimension name or
        label), e.g. `atlas.system_at(stiffness=10.0, rest_angle=0.0)`."""
        return _with_cell(self.system, cell_params(self.system, self.axes, self._cell(values)))

    def family(self, mode: int, **values) -> Family:
        """The family of `mode` in a grid cell (a sweep with families=True)."""
        if _FAMILY not in self.dataset:
            raise ValueError("this atlas holds no families: sweep with families=True.")
        cell = self._cell(values)
        if mode not in self.modes:
            raise ValueError(f"mode {mode} was not swept (modes {self.modes}).")
        text = str(self.dataset[_FAMILY].values[(*cell, self.modes.index(mode))])
        if not text:
            raise ValueError(f"the family of mode {mode} in that cell was not computed.")
        data = files.from_json(text)
        system = self.system_at(**values)
        header = dict(data["header"], model=system.serialize())
        return Family.from_records(header, data["records"], path="atlas", system=system)

    def save(self, path, overwrite: bool = False) -> None:
        """Write the atlas to `path` (.nc or .zarr), atomically; an existing file is
        replaced only with `overwrite=True`."""
        path = _atlas_path(path)
        files.check_writable(path, overwrite)
        write_dataset(self.dataset, path)

    def summary(self) -> str:
        ds, axes = self.dataset, self.axes
        grid = " x ".join(
            f"{a.label} ({len(a.values)}: {a.values[0]:g} .. {a.values[-1]:g})" for a in axes
        )
        status = ds["status"].values
        lines = [
            f"atlas of {self.system.name}: {grid}; modes {self.modes}, to "
            f"{self.options['energy_max']:g} J",
            f"  families: {int(np.sum(status == 'done'))} done, {int(np.sum(status == 'failed'))} "
            f"failed, {int(np.sum(status == ''))} not computed"
            + (" (interrupted)" if self.interrupted else ""),
        ]
        rosenberg = ds["rosenberg"].values
        if np.any(np.isfinite(rosenberg)):
            lines.append(
                f"  Rosenberg manifolds predicted in {int(np.nansum(rosenberg))} of "
                f"{int(np.sum(np.isfinite(rosenberg)))} cells analysed"
            )
        for k, mode in enumerate(self.modes):
            reach = ds["reach"].values[..., k]
            branch = ds["first_branch_point"].values[..., k]
            stable = ds["stable_fraction"].values[..., k]
            done = np.isfinite(reach)
            if not np.any(done):
                lines.append(f"  mode {mode}: nothing computed")
                continue
            kinds = {}
            for kind in ds["stop_kind"].values[..., k][done].ravel():
                kinds[str(kind)] = kinds.get(str(kind), 0) + 1
            lines.append(
                f"  mode {mode}: reach {np.nanmin(reach):.4g} .. {np.nanmax(reach):.4g} J "
                f"(stops: {', '.join(f'{n} {kind}' for kind, n in kinds.items())}); "
                f"branch points in {int(np.sum(np.isfinite(branch)))} cells"
                + (f", lowest {np.nanmin(branch):.4g} J" if np.any(np.isfinite(branch)) else "")
                + (
                    f"; stable fraction {np.nanmean(stable):.2f} on average"
                    if np.any(np.isfinite(stable))
                    else ""
                )
            )
        for failure in self.failures[:5]:
            values = ", ".join(f"{k} = {v:g}" for k, v in failure["params"].items())
            lines.append(f"  failed: {values}, mode {failure['mode']}: {failure['error'][:160]}")
        if len(self.failures) > 5:
            lines.append(f"  ... and {len(self.failures) - 5} more failures")
        return "\n".join(lines)


def load_atlas(path, system: MechanicalSystem | None = None) -> Atlas:
    """Read an atlas file (.nc or .zarr); its system is the model stored in it (`system`,
    if given, must be that model)."""
    dataset = _read_dataset(path)
    system = files.stored_system(path, json.loads(str(dataset["model"].values.item())), system)
    return Atlas(dataset, system, Path(path))


# -- specs ---------------------------------------------------------------------------------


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
