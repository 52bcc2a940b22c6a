"""Figures from `Family` values (matplotlib, no computation of modes).

Colours follow the paper: the generator of the first family is drawn as a blue (q0
side) and orange (q1 side) pair, the second as purple and red; further families get
further pairs. Modal oscillations are dashed. The paper names the two branches of
family k "generator R_1k" (q0 side) and "R_2k" (q1 side).

Axes are labelled with the system's coordinate names and units (`MechanicalSystem.
coordinates` and `.units`: rad, or m for displacements and prismatic joints), tick
labels carry no offset, and a legend lists each entry once.

Chains of links (the double and n-link pendulums) are drawn in Cartesian space from
relative joint angles: link i has the absolute angle q_1 + ... + q_i, 0 hanging down.
Mechanisms with kinematics (`MechanicalSystem.points`: URDF robots too) are drawn by
`lsm_ocp.animate`.
"""

from __future__ import annotations

import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.ticker import ScalarFormatter

__all__ = [
    "BRANCH_COLOURS",
    "atlas_figure",
    "branch_colours",
    "chain_positions",
    "coordinate_label",
    "coordinate_names_units",
    "design_figure",
    "family_figure",
    "generator_legend_handles",
    "hatch_cells",
    "legend",
    "no_offset",
    "parameter_figure",
    "plot_backbone",
    "plot_bifurcations",
    "plot_chain",
    "plot_chain_generator",
    "plot_chain_oscillation",
    "plot_generator",
    "plot_oscillation",
    "plot_potential_gaps",
]

BRANCH_COLOURS = [
    ("tab:blue", "tab:orange"),
    ("tab:purple", "tab:red"),
    ("tab:green", "tab:olive"),
    ("tab:brown", "tab:pink"),
    ("tab:cyan", "tab:gray"),
]


def branch_colours(mode: int) -> tuple[str, str]:
    """(q0 side, q1 side) colours of family `mode` (1-based)."""
    return BRANCH_COLOURS[(mode - 1) % len(BRANCH_COLOURS)]


def coordinate_names_units(value) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(names, units) of the coordinates of a MechanicalSystem, or of the system of a
    Family or Mode (q1 .. qn in rad for a family stored without its model)."""
    system = getattr(value, "system", value)
    if system is not None and hasattr(system, "coordinates"):
        return tuple(system.coordinates), tuple(getattr(system, "units", ("rad",) * system.n))
    n = np.asarray(value.equilibrium).size
    return tuple(f"q{k + 1}" for k in range(n)), ("rad",) * n


def coordinate_label(value, index: int) -> str:
    """The axis label of coordinate `index` (0-based) of a system, family or mode: its
    name (q_k set as maths) and unit, e.g. "$q_{2}$ (rad)", "shoulder (rad)", or
    "$q_{1}$ (m)" for the coupled masses."""
    names, units = coordinate_names_units(value)
    found = re.fullmatch(r"q(\d+)", names[index])
    text = f"$q_{{{found.group(1)}}}$" if found else names[index]
    return f"{text} ({units[index]})"


def legend(ax, **options):
    """`ax.legend` with every label once (the first handle of a label) and none of
    matplotlib's '_' labels; None when there is nothing to list."""
    seen = {}
    for handle, text in zip(*ax.get_legend_handles_labels(), strict=True):
        if text and not text.startswith("_") and text not in seen:
            seen[text] = handle
    if not seen:
        return None
    return ax.legend(list(seen.values()), list(seen), **options)


def no_offset(ax):
    """Tick labels as plain numbers: no '+1.234e0' offset on the linear axes of `ax`."""
    for axis in (ax.xaxis, ax.yaxis):
        formatter = axis.get_major_formatter()
        if isinstance(formatter, ScalarFormatter):
            formatter.set_useOffset(False)
    return ax


def _generator_curves(family, i, j):
    """The two branches with the equilibrium prepended, each (N + 1, 2)."""
    qbar = family.equilibrium
    points = family.brake_points[:, :, [i, j]]
    start = qbar[[i, j]][None, :]
    return np.vstack([start, points[:, 0]]), np.vstack([start, points[:, 1]])


def _stability_runs(ax, x, y, stable, colour, label):
    """A curve through (x, y), solid where `stable` and dashed where not (each run
    joined to the next at their common point); one legend entry."""
    start = 0
    for end in range(1, len(x) + 1):
        if end == len(x) or stable[end] != stable[start]:
            stop = min(end + 1, len(x))
            ax.plot(
                x[start:stop],
                y[start:stop],
                "-" if stable[start] else "--",
                color=colour,
                lw=1.6,
                label=label,
            )
            label, start = None, end


def plot_generator(family, ax=None, coordinates=(0, 1), label=True):
    """The generator's two branches in the (q_i, q_j) plane and the equilibrium; stretches
    of unstable modes (a Floquet multiplier off the unit circle) dashed, special points
    marked by kind (`mark_special_points`)."""
    ax = ax or plt.gca()
    i, j = coordinates
    first, second = _generator_curves(family, i, j)
    colour_q0, colour_q1 = branch_colours(family.mode)
    name = f"family {family.mode}"
    stable = np.r_[True, family.stable]  # the linear limit first
    _stability_runs(ax, *first.T, stable, colour_q0, f"{name}, $q_0$ side" if label else None)
    _stability_runs(ax, *second.T, stable, colour_q1, f"{name}, $q_1$ side" if label else None)
    for side in (first, second):  # the curves without the equilibrium prepended
        mark_special_points(ax, family, side[1:, 0], side[1:, 1])
    shown = r"$\bar q$" in ax.get_legend_handles_labels()[1]  # one entry for several families
    qbar_label = r"$\bar q$" if label and not shown else None
    ax.plot(*family.equilibrium[[i, j]], "k+", ms=9, mew=1.5, label=qbar_label)
    ax.set_xlabel(coordinate_label(family, i))
    ax.set_ylabel(coordinate_label(family, j))
    return no_offset(ax)


def plot_oscillation(mode, ax=None, coordinates=(0, 1), colour=None, label=None, samples=400):
    """One modal oscillation (a Mode) in the (q_i, q_j) plane, dashed."""
    ax = ax or plt.gca()
    i, j = coordinates
    q, _ = mode.sample(np.linspace(0.0, mode.period / 2, samples))
    colour = colour or branch_colours(mode.mode)[0]
    ax.plot(q[:, i], q[:, j], "--", color=colour, lw=1.2, label=label)
    return no_offset(ax)


LINEAR_LABEL = "linear frequency $1/T_0$"


def plot_backbone(family, ax=None, label=True):
    """Frequency-energy (backbone) curve: f = 1/T (Hz, not the rad/s of
    `Family.frequencies`) against E (J, log scale), dashed where the modes are unstable,
    and the linear frequency 1/T_0 of the linear limit dotted (one legend entry for any
    number of families), special points marked by kind (`mark_special_points`)."""
    ax = ax or plt.gca()
    colour = branch_colours(family.mode)[0]
    ax.set_xscale("log")
    shown = LINEAR_LABEL in ax.get_legend_handles_labels()[1]
    linear_label = LINEAR_LABEL if label and not shown else None
    label = f"family {family.mode}" if label else None
    _stability_runs(ax, family.energies, 1.0 / family.periods, family.stable, colour, label)
    mark_special_points(ax, family, None, 1.0 / family.periods)
    ax.axhline(1.0 / family.linear_period, color=colour, lw=0.8, ls=":", label=linear_label)
    ax.set_xlabel("energy above equilibrium $E$ (J)")
    ax.set_ylabel("frequency $1/T$ (Hz)")
    return no_offset(ax)


def family_figure(families, path=None, coordinates=(0, 1), title=None):
    """Generator and one oscillation (left), backbone (right) for one or more families."""
    families = families if isinstance(families, (list, tuple)) else [families]
    figure, (left, right) = plt.subplots(1, 2, figsize=(9.0, 4.0), constrained_layout=True)
    for index, family in enumerate(families):
        plot_generator(family, left, coordinates, label=True)
        if family.modes:
            which = f"family {family.mode}, " if len(families) > 1 else ""
            plot_oscillation(
                family.modes[-1],
                left,
                coordinates,
                label=f"{which}mode at {family.modes[-1].energy:.3g} J",
            )
        plot_backbone(family, right)
        if index == 0:
            left.set_title(title or family.system_info["name"])
    units = coordinate_names_units(families[0])[1]
    if units[coordinates[0]] == units[coordinates[1]]:  # equal scales only in one unit
        left.set_aspect("equal", adjustable="datalim")
    legend(left, fontsize=7, loc="best")
    legend(right, fontsize=7, loc="best")
    right.set_title("backbone")
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure


def generator_legend_handles(modes=(1, 2), oscillation=True):
    """Legend entries in the paper's style: "generator R_1k", "R_2k" per family k, and
    a dashed "modal oscillation"."""
    handles = []
    for mode in modes:
        for side, colour in enumerate(branch_colours(mode), start=1):
            label = f"generator $R_{{{side}{mode}}}$"
            handles.append(Line2D([], [], color=colour, lw=1.6, label=label))
    if oscillation:
        handles.append(Line2D([], [], color="0.3", ls="--", lw=1.2, label="modal oscillation"))
    return handles


def _with_crossings(energies, gaps, crossings):
    """The (E, gap) curve with a zero gap inserted at each located mode through qbar,
    between the two modes that bracket it (the curve may fold back in E)."""
    for crossing in crossings:
        around = (energies[:-1] - crossing) * (energies[1:] - crossing) <= 0
        if np.any(around):
            index = int(np.argmax(around)) + 1
            energies = np.insert(energies, index, crossing)
            gaps = np.insert(gaps, index, 0.0)
    return energies, gaps


def plot_potential_gaps(family, ax=None, label=None, colour=None, linestyle="-"):
    """min over each mode of V - V(qbar) (J) against its energy E (J); the located modes
    through qbar (family.equilibrium_crossings) are zeros of the curve, circled."""
    ax = ax or plt.gca()
    colour = colour or branch_colours(family.mode)[0]
    crossings = np.asarray(family.equilibrium_crossings, dtype=float)
    energies, gaps = _with_crossings(family.energies, family.potential_gaps, crossings)
    ax.plot(energies, gaps, linestyle, color=colour, lw=1.4, label=label)
    if crossings.size:
        ax.plot(crossings, np.zeros_like(crossings), "o", mfc="none", mec=colour, ms=5)
    ax.set_xlabel("energy above equilibrium $E$ (J)")
    ax.set_ylabel(r"$\min_t V(q(t)) - V(\bar q)$ (J)")
    return ax


def chain_positions(q, length=1.0):
    """Joint positions of a chain of links from relative joint angles q (K, n) or (n,):
    x (K, n + 1), y (K, n + 1), the base at the origin, 0 hanging straight down."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    phi = np.cumsum(q, axis=1)
    zeros = np.zeros((q.shape[0], 1))
    x = np.hstack([zeros, np.cumsum(length * np.sin(phi), axis=1)])
    y = np.hstack([zeros, -np.cumsum(length * np.cos(phi), axis=1)])
    return x, y


def plot_chain(q, ax=None, colour="k", alpha=1.0, lw=1.6, joints=True, label=None):
    """One configuration q (n,) of a chain of unit links, drawn as links and joints."""
    ax = ax or plt.gca()
    x, y = chain_positions(q)
    marker = "o" if joints else None
    ax.plot(x[0], y[0], "-", marker=marker, ms=2.5, color=colour, alpha=alpha, lw=lw, label=label)
    return ax


def _cartesian_axes(ax):
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("$x$ (m)")
    ax.set_ylabel("$y$ (m)")
    ax.plot(0.0, 0.0, "ks", ms=3)


def plot_chain_generator(family, ax=None):
    """The generator in Cartesian space: the path of every joint as the brake point moves
    along each branch (the family's colour pair), and the chain at the last brake points."""
    ax = ax or plt.gca()
    for side, colour in enumerate(branch_colours(family.mode)):
        x, y = chain_positions(np.vstack([family.equilibrium, family.brake_points[:, side]]))
        ax.plot(x[:, 1:], y[:, 1:], "-", color=colour, lw=1.0)
        plot_chain(family.brake_points[-1, side], ax, colour=colour, lw=1.2)
    plot_chain(family.equilibrium, ax, colour="0.6", lw=0.8, joints=False)
    _cartesian_axes(ax)
    return ax


def plot_chain_oscillation(mode, ax=None, colour=None, snapshots=9, samples=400):
    """One modal oscillation in Cartesian space: the chain at `snapshots` instants of a
    half period (light) and the path of the tip (dashed)."""
    ax = ax or plt.gca()
    colour = colour or branch_colours(mode.mode)[0]
    q, _ = mode.sample(np.linspace(0.0, mode.period / 2, samples))
    x, y = chain_positions(q)
    ax.plot(x[:, -1], y[:, -1], "--", color=colour, lw=1.2)
    for index in np.linspace(0, samples - 1, snapshots).astype(int):
        plot_chain(q[index], ax, colour=colour, alpha=0.35, lw=0.9, joints=False)
    plot_chain(mode.q0, ax, colour=colour, lw=1.4)
    _cartesian_axes(ax)
    return ax


def design_figure(result, families, path):
    """`family_figure` of a Design's re-traced families with its targeted brake-point
    coordinates marked: crosses where both plotted coordinates are targeted, dotted lines
    where one is."""
    figure = family_figure(families, title=f"{result.system.name}, designed")
    axes = figure.axes[0]
    for target in result.targets:
        for point, mask in (
            (target.brake_point, target.brake_point_mask),
            (target.other_brake_point, target.other_brake_point_mask),
        ):
            if point is None:
                continue
            if mask[0] and mask[1]:
                axes.plot(point[0], point[1], "kx", ms=9, mew=2)
            elif mask[0]:
                axes.axvline(point[0], color="k", ls=":", lw=1)
            elif mask[1]:
                axes.axhline(point[1], color="k", ls=":", lw=1)
    figure.savefig(path, dpi=150)
    plt.close(figure)
    return figure


def hatch_cells(ax, x, y, mask, edgecolor="0.2"):
    """Hatch the cells (i, j) of a grid with centres x (nx,) and y (ny,) where `mask`
    (nx, ny) is True (e.g. the Rosenberg cells of an atlas heatmap)."""
    dx = np.diff(x).min() if np.size(x) > 1 else 1.0
    dy = np.diff(y).min() if np.size(y) > 1 else 1.0
    for i, j in zip(*np.nonzero(mask), strict=True):
        corner = (x[i] - dx / 2, y[j] - dy / 2)
        ax.add_patch(Rectangle(corner, dx, dy, fill=False, hatch="////", edgecolor=edgecolor, lw=0))


_ATLAS_LOG = {"max_potential_gap", "potential_gap", "max_multiplier", "closure"}


def atlas_figure(atlas, path=None, energy=None, select=None, quantities=None, title=None):
    """Heatmaps (two swept parameters) or lines (one) of an atlas, one column per mode,
    one row per quantity.

    atlas : an `lsm_ocp.atlas.Atlas` (or its Dataset)
    energy : the sampled energy (J) of the per-energy quantities (default the highest)
    select : {dimension: value} fixing the swept parameters beyond the two drawn
    quantities : dataset variables per (parameters, mode), or per energy (taken at
        `energy`); default period, reach, first branch point and stable fraction

    Marked on every panel: cells where Rosenberg manifolds are predicted (hatched, or
    filled dots on lines), failed cells (x), cells not computed (grey dots), and where
    the linear frequency ratio of the highest over the lowest mode drawn crosses an
    integer (dashed contours, or vertical lines, labelled with the integer). In heatmaps
    a blank cell is NaN: for a special point, none up to the family's reach.
    """
    dataset = getattr(atlas, "dataset", atlas)
    quantities = _atlas_quantities(dataset, quantities)
    dataset, energy = _atlas_slice(dataset, select, energy)
    dims = list(dataset["rosenberg"].dims)
    modes = [int(m) for m in dataset["mode"].values]
    labels = _atlas_labels(energy)
    grid = _AtlasGrid(dataset, dims, modes)
    figure, axes = plt.subplots(
        len(quantities),
        len(modes),
        figsize=(3.3 * len(modes) + 0.4, 2.5 * len(quantities) + 0.5),
        squeeze=False,
        constrained_layout=True,
    )
    for row, name in enumerate(quantities):
        for column, mode in enumerate(modes):
            ax = axes[row][column]
            values = np.asarray(dataset[name].sel(mode=mode).transpose(*dims).values, dtype=float)
            status = np.asarray(dataset["status"].sel(mode=mode).transpose(*dims).values, dtype=str)
            label = labels.get(name, name)
            if grid.y is None:
                grid.line_panel(ax, values, mode, name, label, legend=row == column == 0)
            else:
                grid.heatmap_panel(figure, ax, values, name, label)
                ax.set_ylabel(dataset[dims[1]].attrs.get("label", dims[1]) if column == 0 else "")
            grid.cell_marks(ax, status)
            grid.ratio_marks(ax)
            if row == 0:
                ax.set_title(f"mode {mode}")
            if row == len(quantities) - 1:
                ax.set_xlabel(dataset[dims[0]].attrs.get("label", dims[0]))
    system = dataset.attrs.get("system", "")
    fixed = ", ".join(f"{d} = {float(v):g}" for d, v in (select or {}).items())
    figure.suptitle(title or f"atlas of {system}" + (f" ({fixed})" if fixed else ""), fontsize=9)
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure


def _atlas_quantities(dataset, quantities) -> list[str]:
    """`quantities` (default period, reach, first branch point, stable fraction),
    ValueError unless each is a numeric variable of one value per cell and mode (or per
    cell, mode and sampled energy): the ones a panel can draw."""
    swept = set(dataset["rosenberg"].dims) | {"mode"}
    drawable = sorted(
        name
        for name, variable in dataset.data_vars.items()
        if "mode" in variable.dims
        and set(variable.dims) - {"energy"} <= swept
        and variable.dtype.kind in "fiu"
    )
    quantities = quantities or ("period", "reach", "first_branch_point", "stable_fraction")
    if isinstance(quantities, str):
        quantities = [quantities]
    unknown = [name for name in quantities if name not in drawable]
    if unknown:
        raise ValueError(
            f"quantities: {', '.join(map(repr, unknown))} cannot be drawn: the atlas figure "
            "draws a number per cell and mode (a per-energy one at the chosen energy); give "
            f"some of {', '.join(drawable)}."
        )
    return list(quantities)


def _atlas_slice(dataset, select, energy):
    """The dataset at the selected parameter values and sampled energy (J), checked."""
    if select:
        for dim, value in select.items():
            if dim not in dataset.dims:
                raise ValueError(f"select: {dim!r} is not a swept parameter of the atlas.")
            grid = np.asarray(dataset[dim].values, dtype=float)
            if not np.any(np.isclose(grid, float(value), rtol=1e-9, atol=1e-12)):
                raise ValueError(f"select: {dim} = {value} is not a grid value ({grid.tolist()}).")
        dataset = dataset.sel({d: float(v) for d, v in select.items()}, method="nearest")
    energies = np.asarray(dataset["energy"].values, dtype=float)
    energy = float(energies[-1] if energy is None else energy)
    if not np.any(np.isclose(energies, energy, rtol=1e-9, atol=1e-12)):
        raise ValueError(f"energy {energy} J is not a sampled energy ({energies.tolist()} J).")
    dataset = dataset.sel(energy=energy, method="nearest")
    dims = list(dataset["rosenberg"].dims)
    if not 1 <= len(dims) <= 2:
        raise ValueError(
            f"the atlas has {len(dims)} swept parameters {dims}: fix all but two with select "
            "(CLI: --select NAME=VALUE)."
        )
    return dataset, energy


def _atlas_labels(energy) -> dict:
    return {
        "period": f"period at {energy:g} J (s)",
        "reach": "reach (J)",
        "first_branch_point": "first branch point (J)",
        "first_fold": "first fold (J)",
        "first_equilibrium_crossing": "first mode through $\\bar q$ (J)",
        "stable_fraction": "stable fraction",
        "max_potential_gap": "max potential gap (J)",
        "potential_gap": f"potential gap at {energy:g} J (J)",
        "max_multiplier": f"max |Floquet multiplier| at {energy:g} J",
    }


class _AtlasGrid:
    """The drawn grid of an atlas slice: x (and y) values, the Rosenberg cells, the
    linear frequency ratio of the highest over the lowest mode drawn; its panels."""

    def __init__(self, dataset, dims, modes):
        self.x = np.asarray(dataset[dims[0]].values, dtype=float)
        self.y = np.asarray(dataset[dims[-1]].values, dtype=float) if len(dims) == 2 else None
        self.rosenberg = np.asarray(dataset["rosenberg"].transpose(*dims).values, dtype=float) == 1
        omega = np.asarray(dataset["omega_squared"].transpose(*dims, "mode").values, dtype=float)
        high, low = int(np.argmax(modes)), int(np.argmin(modes))
        self.ratio = np.sqrt(omega[..., high] / omega[..., low]) if len(modes) > 1 else None
        self.ratio_name = f"$\\omega_{{{max(modes)}}}/\\omega_{{{min(modes)}}}$"

    def line_panel(self, ax, values, mode, name, label, legend):
        colour, rosenberg = branch_colours(mode)[0], self.rosenberg
        ax.plot(self.x, values, "-", color=colour, lw=1.4)
        ax.plot(
            self.x[rosenberg],
            values[rosenberg],
            "o",
            color=colour,
            ms=4,
            label="Rosenberg predicted",
        )
        ax.plot(
            self.x[~rosenberg],
            values[~rosenberg],
            "o",
            mfc="white",
            color=colour,
            ms=4,
            label="not predicted",
        )
        if name in _ATLAS_LOG and np.any(values > 0):
            ax.set_yscale("log")
        ax.set_ylabel(label)
        if legend:
            ax.legend(fontsize=6, loc="best")

    def heatmap_panel(self, figure, ax, values, name, label):
        norm = _log_norm(values) if name in _ATLAS_LOG else None
        if norm is not None:
            values = np.where(np.isfinite(values) & (values <= 0), norm.vmin, values)  # NaN: blank
        limits = {"vmin": 0.0, "vmax": 1.0} if name == "stable_fraction" else {}
        mesh = ax.pcolormesh(
            self.x, self.y, values.T, shading="nearest", cmap="viridis", norm=norm, **limits
        )
        figure.colorbar(mesh, ax=ax, label=label, shrink=0.9)

    def cell_marks(self, ax, status):
        failed, pending = status == "failed", status == ""
        if self.y is None:
            bottom = ax.get_ylim()[0]
            ax.plot(self.x[failed], np.full(failed.sum(), bottom), "kx", ms=6, clip_on=False)
            return
        X, Y = np.meshgrid(self.x, self.y, indexing="ij")
        ax.plot(X[failed], Y[failed], "kx", ms=6)
        ax.plot(X[pending], Y[pending], ".", color="0.6", ms=4)
        hatch_cells(ax, self.x, self.y, self.rosenberg, edgecolor="0.2")

    def ratio_marks(self, ax):
        ratio, x, y = self.ratio, self.x, self.y
        if ratio is None or not np.any(np.isfinite(ratio)):
            return
        levels = np.arange(np.ceil(np.nanmin(ratio)), np.floor(np.nanmax(ratio)) + 1)
        if y is None:
            for level in levels:
                for i in np.nonzero(np.diff(np.sign(ratio - level)))[0]:
                    x0 = x[i] + (level - ratio[i]) * (x[i + 1] - x[i]) / (ratio[i + 1] - ratio[i])
                    ax.axvline(x0, color="k", ls="--", lw=0.8)
                    ax.annotate(
                        f"{int(level)}",
                        (x0, 1.0),
                        xycoords=("data", "axes fraction"),
                        fontsize=7,
                        ha="left",
                        va="top",
                    )
        elif levels.size and x.size > 1 and y.size > 1:
            lines = ax.contour(
                x, y, ratio.T, levels=levels, colors="k", linestyles="--", linewidths=0.8
            )
            ax.clabel(lines, fmt=lambda v: f"{self.ratio_name} = {v:g}", fontsize=6)


def _log_norm(values):
    """A logarithmic colour scale over the positive finite values, or None if there are none."""
    from matplotlib.colors import LogNorm

    positive = values[np.isfinite(values) & (values > 0)]
    if not positive.size:
        return None
    if np.all(values[np.isfinite(values)] > 0):
        return LogNorm(vmin=positive.min(), vmax=max(positive.max(), positive.min() * 10))
    return LogNorm(vmin=max(positive.min(), positive.max() * 1e-12), vmax=positive.max())


# -- bifurcation diagrams ------------------------------------------------------------------

POINT_MARKERS = {  # PointKind name -> (marker, label): special points in bifurcation diagrams
    "BRANCH_POINT": ("o", "branch point"),
    "FOLD": ("s", "fold"),
    "EQUILIBRIUM_CROSSING": ("X", "mode through $\\bar q$"),
    "STABILITY_CHANGE": ("^", "stability change"),
    "PERIOD_DOUBLING": ("D", "period doubling"),
    "KREIN_COLLISION": ("v", "Krein collision"),
}


def mark_special_points(ax, family, x_values, y_values) -> None:
    """Every special point of `family` marked by kind (`POINT_MARKERS`, an unresolved
    event with a cross of its own) at its place on a curve drawn from per-mode
    `x_values` and `y_values` (each (N,); `x_values` None: the energy itself),
    interpolated at the point's energy, labelled by kind (`legend` lists each once)."""
    for point in family.special_points:
        marker, kind = POINT_MARKERS.get(point.kind.name, ("*", point.kind.value))
        if point.data.get("unresolved"):
            marker, kind = "x", f"{kind} (unresolved)"
        x = point.energy
        if x_values is not None:
            x = _value_at(family, x_values, point.energy, point.index)
        y = _value_at(family, y_values, point.energy, point.index)
        ax.plot(x, y, marker, color="k", mfc="none", ms=7, label=kind)


def _tree_of(family) -> list:
    """`family` and every branch below it, depth first (`Family.branches`)."""
    return [family, *(member for branch in family.branches for member in _tree_of(branch))]


def _branch_name(family) -> str:
    """Legend name of a member of a tree: the root's name, or "branch 1+ (branch point at
    7.758 J)" for a branch."""
    if family.origin is None:
        return family.name
    label = family.parent_info.get("label", "")
    return f"branch {label} ({family.origin.kind.value} at {family.origin.energy:.4g} J)"


def _value_at(family, values, energy, index) -> float:
    """`values` (one per mode) at `energy`, interpolated between the two modes around it
    nearest mode `index` (the nearest mode's value where none bracket it)."""
    energies = family.energies
    around = [
        k
        for k in range(len(energies) - 1)
        if (energies[k] - energy) * (energies[k + 1] - energy) <= 0
    ]
    if not around:
        return float(values[int(np.clip(index, 0, len(values) - 1))])
    k = min(around, key=lambda k: abs(k + 0.5 - index))
    span = energies[k + 1] - energies[k]
    fraction = 0.0 if span == 0 else (energy - energies[k]) / span
    return float((1 - fraction) * values[k] + fraction * values[k + 1])


def _departing_coordinate(members) -> int:
    """The brake-point coordinate in which the branches depart most from the root's
    (0 without branches)."""
    root, others = members[0], [m for m in members[1:] if len(m)]
    if not others or len(root) < 2:
        return 0
    order = np.argsort(root.energies)
    energies, q0 = root.energies[order], root.brake_points[order, 0]
    departure = [
        max(
            np.max(np.abs(m.brake_points[:, 0, k] - np.interp(m.energies, energies, q0[:, k])))
            for m in others
        )
        for k in range(q0.shape[1])
    ]
    return int(np.argmax(departure))


def plot_bifurcations(family, path=None, coordinate=None, title=None):
    """The bifurcation diagram of a family and its branches (`branches.trace_branches`):
    the period T (left) and the brake-point coordinate q0[`coordinate`] (right; default
    the coordinate in which the branches depart most from the family) against the
    energy E, every branch of the tree, solid where the modes are stable and dashed
    where not (`Family.stable`), the special points marked by kind, a legend naming the
    branches. Saved to `path` if given; returns the figure."""
    members = [m for m in _tree_of(family) if len(m)]
    coordinate = _departing_coordinate(members) if coordinate is None else int(coordinate)
    figure, (left, right) = plt.subplots(1, 2, figsize=(10.0, 4.2), constrained_layout=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    curves = [(member, member.periods, member.brake_points[:, 0, coordinate]) for member in members]
    for number, (member, periods, q0) in enumerate(curves):
        colour, name = colours[number % len(colours)], _branch_name(member)
        for ax, values in ((left, periods), (right, q0)):
            _stability_runs(ax, member.energies, values, member.stable, colour, name)
    for member, periods, q0 in curves:  # on top of every curve, listed after them
        for ax, values in ((left, periods), (right, q0)):
            mark_special_points(ax, member, None, values)
    left.plot([], [], "k-", lw=1.2, label="stable")
    left.plot([], [], "k--", lw=1.2, label="unstable")
    left.set_ylabel("period $T$ (s)")
    right.set_ylabel(coordinate_label(family, coordinate).replace("(", "of $q_0$ (", 1))
    for ax in (left, right):
        ax.set_xlabel("energy above equilibrium $E$ (J)")
        no_offset(ax)
    legend(left, fontsize=7, loc="best")
    left.set_title(title or f"{family.name}: bifurcation diagram", fontsize=9)
    right.set_title("brake point $q_0$", fontsize=9)
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure


# -- regulation (lsm_ocp.regulate) --------------------------------------------------------


def plot_regulation(regulations, path=None, joint=0, title=None):
    """Regulations (`lsm_ocp.Regulation`, one or several, e.g. the natural and harmonic
    references overlaid): distance to the target orbit and |H - E| against time (log),
    the torque of every joint against time, and the phase portrait (q, qdot) of
    coordinate `joint` with the target orbit. Saved to `path` if given; returns the
    figure."""
    runs = [regulations] if not isinstance(regulations, (list, tuple)) else list(regulations)
    figure, axes = plt.subplots(2, 2, figsize=(10.0, 7.0), constrained_layout=True)
    (distance_ax, energy_ax), (torque_ax, phase_ax) = axes
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names, units = coordinate_names_units(runs[0].system)
    floor = 1e-15  # below this the log axes show round-off only (rad or m, J)
    for number, run in enumerate(runs):
        style = {
            "color": colours[number % len(colours)],
            "label": f"{run.controller}, {run.reference}",
        }
        distance_ax.semilogy(run.t, np.maximum(run.distance, floor), **style)
        energy_ax.semilogy(run.t, np.maximum(np.abs(run.energy - run.mode.energy), floor), **style)
        for i, name in enumerate(names):
            torque_ax.plot(
                run.t,
                run.torque[:, i],
                color=style["color"],
                lw=1.0,
                ls=("-", "--", ":", "-.")[i % 4],
                label=f"{style['label']}: {name}",
            )
        phase_ax.plot(run.q[:, joint], run.qdot[:, joint], lw=0.8, **style)
    _regulation_targets(phase_ax, runs, joint)
    steady = min(float(np.max(np.abs(run.torque[run.steady]))) for run in runs)
    if steady > 0:  # the steady torque readable beside a large transient
        torque_ax.set_yscale("symlog", linthresh=steady)
    distance_ax.set_ylabel("distance to the reference orbit")
    energy_ax.set_ylabel("$|H - E|$ (J)")
    torque_ax.set_ylabel("joint torque $u$ (N m or N)")
    for ax in (distance_ax, energy_ax, torque_ax):
        ax.set_xlabel("time $t$ (s)")
    phase_ax.set_xlabel(coordinate_label(runs[0].system, joint))
    phase_ax.set_ylabel(f"$\\dot q$ of {names[joint]} ({units[joint]}/s)")
    for ax in axes.ravel():
        legend(ax, fontsize=7, loc="best")
    first = runs[0]
    distance_ax.set_title(
        title
        or f"{first.system.name} mode {first.mode.mode} at {first.mode.energy:g} J, "
        f"D = {np.max(np.diag(first.damping)):g}",
        fontsize=9,
    )
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure


def _regulation_targets(ax, runs, joint):
    """The target mode's phase curve of coordinate `joint`, and the harmonic reference's
    where one of the runs tracked it."""
    mode = runs[0].mode
    times = np.linspace(0.0, mode.period, 400)
    q, qdot, _ = mode.sample(times, velocities=True)
    ax.plot(q[:, joint], qdot[:, joint], "k--", lw=1.4, label="target mode")
    if any(run.reference == "harmonic" for run in runs):
        w = 2 * np.pi / mode.period
        centre, amplitude = (
            (mode.q0[joint] + mode.q1[joint]) / 2,
            (mode.q0[joint] - mode.q1[joint]) / 2,
        )
        ax.plot(
            centre + amplitude * np.cos(w * times),
            -amplitude * w * np.sin(w * times),
            "k:",
            lw=1.4,
            label="harmonic reference",
        )


__all__.append("plot_regulation")  # appended with its block


def parameter_figure(family, path=None, title=None):
    """A `ParameterFamily`: the brake point q0 (left, one curve per coordinate) and the
    period (right) against the parameter (folded curves too), dashed where unstable,
    special points marked by kind (`POINT_MARKERS`) at their nearer orbit."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(9.0, 4.0), constrained_layout=True)
    x, stable = family.parameter_values, family.stable
    curves = [
        (left, family.brake_points[:, 0, i], coordinate_label(family, i), f"C{i}")
        for i in range(family.system.n)
    ]
    curves.append((right, family.periods, "period T (s)", "k"))
    for ax, y, label, colour in curves:
        _stability_runs(ax, x, y, stable, colour, label)
        for point in family.special_points:  # at its nearer orbit's y (a folded curve)
            marker, kind = POINT_MARKERS.get(point.kind.name, ("*", point.kind.value))
            ax.plot(point.value, y[point.index], marker, color="k", mfc="none", ms=7, label=kind)
        ax.set_xlabel(family.parameter)
        no_offset(ax)
    left.set_ylabel("brake point $q_0$")
    right.set_ylabel("period T (s)")
    left.set_title(
        title or f"{family.system_info['name']} mode {family.mode}, E = {family.energy:g} J"
    )
    legend(left, fontsize=7, loc="best")
    legend(right, fontsize=7, loc="best")
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure
