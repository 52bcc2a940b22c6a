"""The result of a sweep: `Atlas` (its Dataset, the swept system, its file) and
`load_atlas`, which reads one from its file."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..continuation.family import Family
from ..io import files
from ..model.system import MechanicalSystem
from .cell import FAMILY, CellFailure
from .dataset import atlas_path, read_dataset, write_dataset
from .grid import Axis, cell_params, cell_system, grid_axes

__all__ = ["Atlas", "load_atlas"]


@dataclass
class Atlas:
    """The result of `sweep`: `dataset` (xarray, see the module docstring), the swept
    `system` (the base model; `system_at` gives a cell's), the file `path` (None if not
    written), whether the sweep was `interrupted`, and how many task runs it `retried`
    because their worker died (dask's count; 0 for an atlas read from a file)."""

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
        """The failed cells: {"params": {label: value}, "mode": m, "error": reason,
        "failure": its `CellFailure`}."""
        failed = []
        ds, axes = self.dataset, self.axes
        for index in zip(*np.nonzero(ds["status"].values == "failed"), strict=True):
            record = {
                name: np.asarray(ds[name].values[index]).item()
                for name in ("status", "error", "failure", "attempts")
                if name in ds
            }
            failed.append(
                {
                    "params": {a.label: a.values[i] for a, i in zip(axes, index[:-1], strict=True)},
                    "mode": self.modes[index[-1]],
                    "error": str(record["error"]),
                    "failure": CellFailure.of(record),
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
        return cell_system(self.system, cell_params(self.system, self.axes, self._cell(values)))

    def family(self, mode: int, **values) -> Family:
        """The family of `mode` in a grid cell (a sweep with families=True)."""
        if FAMILY not in self.dataset:
            raise ValueError("this atlas holds no families: sweep with families=True.")
        cell = self._cell(values)
        if mode not in self.modes:
            raise ValueError(f"mode {mode} was not swept (modes {self.modes}).")
        text = str(self.dataset[FAMILY].values[(*cell, self.modes.index(mode))])
        if not text:
            raise ValueError(f"the family of mode {mode} in that cell was not computed.")
        data = files.from_json(text)
        system = self.system_at(**values)
        header = dict(data["header"], model=system.serialize())
        return Family.from_records(header, data["records"], path="atlas", system=system)

    def save(self, path, overwrite: bool = False) -> None:
        """Write the atlas to `path` (.nc or .zarr), atomically; an existing file is
        replaced only with `overwrite=True`."""
        path = atlas_path(path)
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
    dataset = read_dataset(path)
    system = files.stored_system(path, json.loads(str(dataset["model"].values.item())), system)
    return Atlas(dataset, system, Path(path))
