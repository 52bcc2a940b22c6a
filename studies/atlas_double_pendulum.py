"""Atlas of the double pendulum: its first two Eigenmanifolds over the elbow spring's
stiffness and rest angle.

The rest angle r of the elbow spring turns V_s1 (r = 0: M and V symmetric about the
equilibrium qbar = 0, so the Eigenmanifolds are Rosenberg manifolds) into V_a (r = pi/2,
asymmetric). `lsm_ocp.atlas.sweep` traces families 1 and 2 to 10 J on every cell of
stiffness k (12 values, 4 .. 26 N m/rad) x rest angle r (8 values, 0 .. pi/2) on a local
dask cluster (one worker process per core), sampling the periods at 1, 2, ..., 10 J. The
figure marks, per cell and mode,

* where Rosenberg holds: predicted by `analyze` (hatched cells) and measured, the
  largest min_t V - V(qbar) over the family (0 on a Rosenberg manifold);
* where branch points occur (the lowest, J) and where a family passes through qbar
  (isolated Rosenberg modes, the lowest, J);
* where an integer frequency ratio is crossed: dashed contours of the linear ratio
  w2/w1 over the grid, and, for the stiffnesses at r = 0 and r = pi/2, the energies
  where T1(E) / T2 (the period of family 1 over the linear period of mode 2) is an
  integer, against the branch points found.

Writes atlas_double_pendulum.nc (the atlas; a rerun reads it, an interrupted one
resumes it) and atlas_double_pendulum.png/.pdf. `--quick`: 4 x 3 cells to 3 J.

    python studies/atlas_double_pendulum.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from _common import GAP_FLOOR, GAP_TOL, Study, paper_style, study_parser
from lsm_ocp.atlas import journal_path, load_atlas, sample_mode, sweep
from lsm_ocp.plot import branch_colours, hatch_cells
from matplotlib.colors import LogNorm

import lsm_ocp

SYSTEM = "double-pendulum-s1"
FULL = {
    "stiffness": np.linspace(4.0, 26.0, 12),
    "rest_angle": np.linspace(0.0, np.pi / 2, 8),
    "energy_max": 10.0,
    "max_step": 0.25,
    "energies": np.arange(1.0, 10.5, 1.0),
}
QUICK = {
    "stiffness": np.array([6.0, 10.0, 14.0, 18.0]),
    "rest_angle": np.array([0.0, np.pi / 4, np.pi / 2]),
    "energy_max": 3.0,
    "max_step": 0.5,
    "energies": np.array([1.0, 2.0, 3.0]),
}
PAPER_BRANCH_POINT = 7.758  # J: family 1 of (M_DP, V_s1), k = 10 (paper_table.py)
PAPER_CROSSING = 8.4293  # J: family 1 of (M_DP, V_a) passes through qbar (paper_table.py)


def atlas_of(study: Study, spec: dict):
    """The atlas, cached in the output folder: read back if complete and of this lsm_ocp,
    resumed if a run was interrupted, else swept."""
    path = study.out / f"atlas_double_pendulum{'-quick' if study.quick else ''}.nc"
    resume = journal_path(path).exists()  # a run was killed: its cells are in the journal
    if path.exists():
        cached = load_atlas(path)
        same = cached.dataset.attrs.get("package_version") == lsm_ocp.__version__
        if same and cached.complete:
            print(f"atlas read from {path}")
            return cached
        resume = resume or same
    atlas = sweep(
        SYSTEM,
        {"stiffness": spec["stiffness"].tolist(), "rest_angle": spec["rest_angle"].tolist()},
        modes=[1, 2],
        energy_max=spec["energy_max"],
        energies=spec["energies"].tolist(),
        max_step=spec["max_step"],
        out=path,
        resume=resume,
        overwrite=not resume,
    )
    if atlas.interrupted:
        raise KeyboardInterrupt  # the file keeps every finished cell: a rerun resumes
    seconds = atlas.dataset["seconds"].values
    print(
        f"atlas swept into {path}: {seconds.size} families, {np.nansum(seconds):.0f} s of "
        f"work ({np.nanmean(seconds):.2f} s per family)"
    )
    return atlas


def period_ratio(ds, rest_angle):
    """(energies with 0 first, T1(E) / T2 per stiffness): family 1's period over mode 2's
    linear period, from the linear limit through the sampled energies."""
    cells = ds.sel(rest_angle=rest_angle)
    omega2 = cells["omega_squared"].values  # (stiffness, mode)
    T_linear = 2 * np.pi / np.sqrt(omega2)
    T1 = cells["period"].sel(mode=1).values  # (stiffness, energy)
    ratio = np.column_stack([T_linear[:, 0], T1]) / T_linear[:, [1]]
    return np.r_[0.0, cells["energy"].values], ratio


def heatmap(figure, ax, ds, name, mode, label, log=False, rosenberg=None):
    """One quantity of `mode` over stiffness x rest angle, with the integer contours of
    the linear frequency ratio w2/w1."""
    k, r = ds["stiffness"].values, ds["rest_angle"].values
    values = ds[name].sel(mode=mode).values
    norm = None
    if log:
        positive = values[values > 0]
        norm = LogNorm(vmin=max(positive.min(), 1e-6), vmax=positive.max())
        values = np.where(values > 0, np.maximum(values, norm.vmin), np.nan)
    limits = {"vmin": 0.0, "vmax": 1.0} if name == "stable_fraction" else {}
    mesh = ax.pcolormesh(k, r, values.T, shading="nearest", cmap="viridis", norm=norm, **limits)
    figure.colorbar(mesh, ax=ax, label=label, shrink=0.95, pad=0.02)
    if rosenberg is not None:
        hatch_cells(ax, k, r, rosenberg, edgecolor="0.25")
    ratio = np.sqrt(ds["omega_squared"].sel(mode=2) / ds["omega_squared"].sel(mode=1)).values
    levels = np.arange(np.ceil(np.nanmin(ratio)), np.floor(np.nanmax(ratio)) + 1)
    if levels.size and k.size > 1 and r.size > 1:
        lines = ax.contour(
            k, r, ratio.T, levels=levels, colors="w", linestyles="--", linewidths=0.7
        )
        ax.clabel(lines, fmt=lambda v: f"{v:g}", fontsize=6)
    ax.set_xlabel("stiffness $k$ (N m/rad)")
    ax.set_ylabel("rest angle $r$ (rad)")


def resonance_panel(ax, ds):
    """r = 0 (V_s1): energy against stiffness, family 1's branch points (dots) and where
    T1(E) / T2 is an integer (dashed contours, labelled)."""
    k = ds["stiffness"].values
    energies, ratio = period_ratio(ds, 0.0)
    levels = np.arange(np.ceil(np.nanmin(ratio)), np.floor(np.nanmax(ratio)) + 1)
    if levels.size and k.size > 1:
        lines = ax.contour(
            k, energies, ratio.T, levels=levels, colors="0.4", linestyles="--", linewidths=0.8
        )
        ax.clabel(lines, fmt=lambda v: f"{v:g}", fontsize=6)
    cells = ds.sel(rest_angle=0.0, mode=1)
    colour = branch_colours(1)[0]
    for i in range(k.size):
        for kind, energy in zip(
            cells["special_kind"].values[i], cells["special_energy"].values[i], strict=True
        ):
            if str(kind) == "BRANCH_POINT":
                ax.plot(k[i], energy, "o", color=colour, ms=4)
    ax.plot([], [], "o", color=colour, ms=4, label="branch point of $R_1$")
    ax.plot([], [], "--", color="0.4", lw=0.8, label="$T_1(E)/T_2$ integer")
    ax.legend(loc="lower right", frameon=True, framealpha=0.9)
    margin = 0.04 * (k[-1] - k[0])
    ax.set_xlim(k[0] - margin, k[-1] + margin)
    ax.set_ylim(0.0, energies[-1])
    ax.set_xlabel("stiffness $k$ (N m/rad)")
    ax.set_ylabel("energy $E$ (J)")


def draw(ds):
    rosenberg = ds["rosenberg"].values == 1
    figure, axes = plt.subplots(2, 3, figsize=(7.0, 4.4), constrained_layout=True)
    (a, b, c), (d, e, f) = axes
    heatmap(figure, a, ds, "max_potential_gap", 1, "max gap (J)", log=True, rosenberg=rosenberg)
    heatmap(figure, b, ds, "first_equilibrium_crossing", 1, r"through $\bar q$ at (J)")
    heatmap(figure, c, ds, "first_branch_point", 1, "branch point at (J)")
    heatmap(figure, d, ds, "max_potential_gap", 2, "max gap (J)", log=True, rosenberg=rosenberg)
    heatmap(figure, e, ds, "stable_fraction", 2, "stable fraction")
    resonance_panel(f, ds)
    titles = (
        r"(a) $R_1$: max$_E$ min$_t\,V - V(\bar q)$",
        r"(b) $R_1$: lowest mode through $\bar q$",
        r"(c) $R_1$: lowest branch point",
        r"(d) $R_2$: max$_E$ min$_t\,V - V(\bar q)$",
        "(e) $R_2$: stable share of 1..10 J",
        "(f) $r = 0$: branch points, $T_1(E)/T_2$",
    )
    for ax, title in zip(axes.ravel(), titles, strict=True):
        ax.set_title(title, loc="left")
    return figure


def main(argv=None) -> int:
    args = study_parser(__doc__).parse_args(argv)
    study = Study(args)
    spec = QUICK if args.quick else FULL
    atlas = atlas_of(study, spec)
    ds = atlas.dataset
    print(atlas.summary())

    study.check(
        atlas.complete and not atlas.failures,
        f"all {ds['status'].size} families computed, none failed",
    )
    rest = ds["rest_angle"].values
    predicted = ds["rosenberg"].values == 1
    study.check(
        np.array_equal(predicted, np.broadcast_to(rest == 0, predicted.shape)),
        "Rosenberg manifolds predicted exactly where the rest angle is 0 (V_s1)",
    )
    gaps = ds["max_potential_gap"].values  # (stiffness, rest_angle, mode)
    on, off = gaps[:, rest == 0], gaps[:, rest > 0]
    study.check(
        np.all(on <= GAP_TOL),
        f"r = 0: every mode of both families passes through qbar (largest gap "
        f"{np.max(on):.1e} J <= {GAP_TOL:g} J): Rosenberg manifolds, measured",
    )
    study.check(
        np.all(off > GAP_FLOOR),
        f"r > 0: every family leaves qbar somewhere (smallest largest gap {np.min(off):.2e} J)",
    )
    cell = ds.sel(stiffness=10.0, rest_angle=0.0)
    system = lsm_ocp.library.get(SYSTEM).with_params(stiffness=10.0, rest_angle=0.0)
    direct = lsm_ocp.trace_family(
        system, 1, spec["energy_max"], max_step=spec["max_step"], progress=False
    )
    top = spec["energies"][-1]
    study.check(
        abs(cell["period"].sel(mode=1, energy=top).item() - sample_mode(direct, top).period)
        <= 1e-10,
        f"the cell k = 10, r = 0 equals a direct trace_family: T1({top:g} J) = "
        f"{sample_mode(direct, top).period:.10g} s",
    )
    if not args.quick:
        branch = cell["first_branch_point"].sel(mode=1).item()
        study.check(
            abs(branch - PAPER_BRANCH_POINT) < 1e-3,
            f"k = 10, r = 0 (V_s1): family 1's branch point at {branch:.4f} J, as in "
            f"paper_table.py ({PAPER_BRANCH_POINT} J)",
        )
        crossing = (
            ds.sel(stiffness=10.0, rest_angle=np.pi / 2, method="nearest")[
                "first_equilibrium_crossing"
            ]
            .sel(mode=1)
            .item()
        )
        study.check(
            abs(crossing - PAPER_CROSSING) < 1e-3,
            f"k = 10, r = pi/2 (V_a): family 1 passes through qbar at {crossing:.4f} J, as in "
            f"paper_table.py ({PAPER_CROSSING} J)",
        )

    energies, ratio = period_ratio(ds, 0.0)
    at_branch = []
    for i, k in enumerate(ds["stiffness"].values):
        for energy in ds["special_energy"].sel(rest_angle=0.0, mode=1).values[i]:
            if np.isfinite(energy):
                at_branch.append((k, energy, float(np.interp(energy, energies, ratio[i]))))
    for k, energy, value in at_branch:
        print(
            f"  r = 0, k = {k:g}: branch point of R1 at {energy:.4g} J, "
            f"where T1(E)/T2 = {value:.3f}"
        )

    paper_style()
    figure = draw(ds)
    study.save_figure(figure, "atlas_double_pendulum")
    overview = lsm_ocp.plot.atlas_figure(atlas, study.out / "atlas_double_pendulum_overview.png")
    plt.close(overview)
    print(f"  wrote {study.out / 'atlas_double_pendulum_overview.png'} (lsm_ocp.plot.atlas_figure)")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
