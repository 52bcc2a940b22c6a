"""The atlas Dataset (xarray) of a sweep's records, and its file (.nc or .zarr).

`VARIABLES` names every variable: name -> (dimensions after the parameters', kind,
units, meaning); the lsm_ocp.atlas docstring describes them. A file is rewritten
atomically (a temporary file renamed over it).
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

import numpy as np

from ..errors import FileError, LsmOcpError
from ..io import files
from .cell import FAMILY, STABLE_TOL

__all__ = [
    "VARIABLES",
    "atlas_path",
    "build_dataset",
    "read_dataset",
    "records_of",
    "require_for",
    "write_dataset",
]

FORMAT_VERSION = 1
SUFFIXES = (".nc", ".zarr")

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
    "failure": (_MODE, str, "", 'the kind of failure (a FailureKind name), or ""'),
    "attempts": (_MODE, float, "1", "runs of a failed cell's task (NaN: not failed)"),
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


def atlas_path(path) -> Path:
    """`path` as a Path; ValueError unless it names a .nc or .zarr file."""
    path = Path(path)
    if path.suffix not in SUFFIXES:
        raise ValueError(f"an atlas file is .nc (netCDF) or .zarr, not {path.name!r}.")
    return path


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
        data_vars[FAMILY] = ([*param_dims, "mode"], family_text, {"long_name": "family, JSON"})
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
        if family_text is not None and FAMILY in record:
            family_text[(*cell, k)] = record[FAMILY]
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
    values = {name: dataset[name].values for name in VARIABLES if name in dataset}
    families = dataset[FAMILY].values if FAMILY in dataset else None
    modes = [int(m) for m in dataset["mode"].values]
    records = []
    for index in zip(*np.nonzero(status != ""), strict=True):
        cell, k = tuple(int(i) for i in index[: len(dims)]), int(index[len(dims)])
        record = {"cell": list(cell), "mode": modes[k]}
        for name, (kind_dims, kind, _, _) in VARIABLES.items():
            if name not in values:  # a file from before the variable was stored
                continue
            if kind_dims in (_CELL, _CELL_Q):
                value = values[name][cell]
            else:
                value = values[name][(*cell, k)]
            if kind_dims == _POINT:
                kinds = values["special_kind"][(*cell, k)]
                value = value[[bool(str(x)) for x in kinds]]
            record[name] = _plain(value, kind)
        if families is not None and str(families[(*cell, k)]):
            record[FAMILY] = str(families[(*cell, k)])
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
        require_for(path)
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


def read_dataset(path):
    store = Path(path).suffix == ".zarr"  # a .zarr store is a folder
    expected = "an atlas (a .nc file, or a .zarr store: a folder named NAME.zarr)"
    path = files.check_input(path, expected, "folder" if store else "file")
    require_for(path)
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
    dataset = _fixed_width_strings(dataset)
    if int(dataset.attrs.get("format_version", 0)) > FORMAT_VERSION:
        raise FileError(
            f"{path} was written by lsm_ocp {dataset.attrs.get('package_version')} in atlas "
            f"format {dataset.attrs['format_version']}; this lsm_ocp reads up to "
            f"{FORMAT_VERSION}: upgrade lsm_ocp."
        )
    return dataset


def _fixed_width_strings(dataset):
    """`dataset` with its text as fixed-width numpy strings ("<U..."), as netCDF gives
    it: zarr gives numpy's variable-width StringDType, which numpy cannot cast to str
    (so an atlas read from .zarr equals the one read from .nc, and plots)."""
    texts = [name for name, variable in dataset.variables.items() if variable.dtype.kind == "T"]
    for name in texts:
        values = dataset[name].values
        width = max(1, int(np.strings.str_len(values).max(initial=0)))
        dataset[name] = dataset[name].copy(data=values.astype(f"<U{width}"))
    return dataset


def require_for(path) -> None:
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
