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
    `status` ("done", "failed", "" not computed), `error` (why a cell failed),
    `failure` (its `FailureKind` name), `attempts` (runs of a failed cell's task), `notes`,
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
`resume=True` reads the file and the journal and computes only what is missing (and
the cells whose worker died). The journal is removed once the file holds every result.

The modules: `grid` (axes, cells), `cell` (one task, `CellFailure`), `sweep` (the run,
the journal), `dataset` (the Dataset and its file), `result` (`Atlas`, `load_atlas`),
`spec` (`read_sweep_spec`), `progress`.
"""

from __future__ import annotations

from .cell import STABLE_TOL, CellFailure, FailureKind, family_fields, sample_family, sample_mode
from .dataset import VARIABLES, build_dataset, records_of, write_dataset
from .grid import Axis, cell_params, cell_system, grid_axes
from .result import Atlas, load_atlas
from .spec import read_sweep_spec
from .sweep import journal_path, sweep

__all__ = [
    "STABLE_TOL",
    "VARIABLES",
    "Atlas",
    "Axis",
    "CellFailure",
    "FailureKind",
    "build_dataset",
    "cell_params",
    "cell_system",
    "family_fields",
    "grid_axes",
    "journal_path",
    "load_atlas",
    "read_sweep_spec",
    "records_of",
    "sample_family",
    "sample_mode",
    "sweep",
    "write_dataset",
]
