"""Figures of special-point curves (`SpecialCurve`) in (parameter, energy), alone or over
an atlas heatmap of the same parameter."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

__all__ = ["plot_special_curves"]


def plot_special_curves(curves, path=None, atlas=None, quantity="period", select=None, title=None):
    """Special-point curves (a `SpecialCurve` or a list of them, of one parameter) as
    energy (J) against the parameter, one panel per family mode.

    atlas : an `Atlas` (or its Dataset) sweeping the curves' parameter: the curves are
        drawn over the heatmap of its per-energy `quantity` (default "period"; or
        "stable", "max_multiplier") of that mode over (parameter, energy), with the atlas's own
        lowest branch point per cell marked (white dots) for comparison
    select : {dimension: value} fixing the atlas's other swept parameters
    Returns the figure (written to `path` if given).
    """
    curves = list(curves) if isinstance(curves, list | tuple) else [curves]
    if not curves:
        raise ValueError("curves is empty: give one SpecialCurve or a list of them.")
    labels = {curve.parameter for curve in curves}
    if len(labels) != 1:
        raise ValueError(f"the curves vary different parameters {sorted(labels)}: give one.")
    modes = sorted({curve.mode for curve in curves})
    figure, axes = plt.subplots(
        1, len(modes), figsize=(4.6 * len(modes) + 0.6, 3.8), squeeze=False, constrained_layout=True
    )
    for ax, mode in zip(axes[0], modes, strict=True):
        if atlas is not None:
            _heatmap(figure, ax, atlas, curves[0].entry.dim, mode, quantity, select)
        kinds = sorted({c.kind.value for c in curves if c.mode == mode})
        for curve in (c for c in curves if c.mode == mode):  # one colour per kind
            number = kinds.index(curve.kind.value) + (1 if atlas is not None else 0)
            label = f"{curve.kind.value} (curve)"
            drawn = label in ax.get_legend_handles_labels()[1]
            ax.plot(
                curve.parameter_values,
                curve.energies,
                "-o",
                ms=2.5,
                lw=1.4,
                color=f"C{number}",
                label=None if drawn else label,
            )
        ax.set_xlabel(curves[0].parameter)
        ax.set_ylabel("energy above the equilibrium (J)")
        ax.set_title(title or f"{curves[0].system_info['name']} family {mode}")
        ax.legend(fontsize=7, loc="best")
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure


def _heatmap(figure, ax, atlas, dim: str, mode: int, quantity: str, select) -> None:
    """The atlas's `quantity` of `mode` over (`dim`, energy) on `ax`, with its lowest
    branch point per cell; ValueError where the atlas does not sweep `dim` alone (after
    `select`)."""
    dataset = getattr(atlas, "dataset", atlas)
    if select:
        dataset = dataset.sel(select)
    if quantity not in dataset or "energy" not in dataset[quantity].dims:
        raise ValueError(
            f"quantity = {quantity!r} is not a per-energy variable of the atlas: give one of "
            f"{sorted(n for n in dataset.data_vars if 'energy' in dataset[n].dims)}."
        )
    swept = [d for d in dataset["rosenberg"].dims if dataset.sizes[d] > 1]
    if swept != [dim]:
        raise ValueError(
            f"the atlas sweeps {swept}, the curves {dim!r}: give an atlas of {dim!r} (select "
            "fixes the other swept parameters)."
        )
    cells = dataset.sel(mode=mode).squeeze()
    values = np.asarray(cells[quantity].transpose(dim, "energy").values, dtype=float)
    x, energies = dataset[dim].values, dataset["energy"].values
    mesh = ax.pcolormesh(x, energies, values.T, shading="nearest", cmap="viridis")
    figure.colorbar(mesh, ax=ax, label=cells[quantity].attrs.get("long_name", quantity))
    branch = np.asarray(cells["first_branch_point"].values, dtype=float)
    ax.plot(x, branch, "o", mfc="white", mec="k", ms=4, label="atlas: lowest branch point")
