"""The paper's 5-link pendulum figures, for `pendulum-5-paper` (K = diag(0, 20, 0, 20, 0)).

* pendulum5_matrix: q_i-q_j planes; below the diagonal the five generators (dots at the
  highest-energy brake points), above it the highest-energy modal oscillation of the
  colour-matching family;
* pendulum5_cartesian: the generators as Cartesian paths of the joints (top) and one
  modal oscillation per family (bottom);
* pendulum5_fourth: several energies of the fourth Rosenberg manifold in Cartesian space:
  the initial configurations (left) and the paths of the tip (right).

Families are traced up to 100 J (5 J with --quick) or as far as they reach; each stop
reason is printed. Also checks the paper's printed eigenvalues and frequency ratios.

    python studies/paper_pendulum5.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import lsm_ocp.plot as lplot
import matplotlib.pyplot as plt
import numpy as np
from _common import Study, paper_style, study_parser

import lsm_ocp

SYSTEM = "pendulum-5-paper"
RANGE = {False: (100.0, 1.0), True: (5.0, 1.0)}  # quick -> (energy_max, max_step), J
# The eigenvalues of M(qbar)^-1 K printed in the paper, and those of K = 20 I (its text).
PAPER_EIGENVALUES = ("2.5957", "14.83", "37.05", "299.2911", "441.48")
K20_EIGENVALUES = ("3.115", "34.11", "172.9", "456.8", "778.3")
PAPER_RATIOS = {(5, 1): "13.04", (5, 4): "1.21"}  # "closest-to-integer" ratios w_j / w_k
FOURTH_ENERGIES = 6  # modes of the fourth family drawn in pendulum5_fourth
CHAIN_HEIGHT = 7.6  # m: vertical extent drawn in pendulum5_cartesian (5 links and a swing-up)


def matches_printed(value: float, printed: str) -> bool:
    """`value` rounded to the printed number of decimals equals the printed number."""
    decimals = len(printed.partition(".")[2])
    return round(value, decimals) == float(printed)


def check_spectrum(study: Study) -> None:
    """The eigenvalues and ratios the paper prints, and why K = 20 I does not give them."""
    for name, printed in (("pendulum-5-paper", PAPER_EIGENVALUES), ("pendulum-5", K20_EIGENVALUES)):
        omega_squared = lsm_ocp.analyze(lsm_ocp.library.get(name)).omega_squared
        study.check(
            all(matches_printed(v, p) for v, p in zip(omega_squared, printed, strict=True)),
            f"{name}: w^2 = {', '.join(f'{v:.6g}' for v in omega_squared)} "
            f"(printed: {', '.join(printed)})",
        )
    report = lsm_ocp.analyze(lsm_ocp.library.get(SYSTEM))
    for (j, k), printed in PAPER_RATIOS.items():
        ratio = report.omega[j - 1] / report.omega[k - 1]
        study.check(matches_printed(ratio, printed), f"w{j}/w{k} = {ratio:.4f} (paper {printed})")
    study.check(
        report.guaranteed_eigenmanifolds == 5 and report.rosenberg_predicted,
        f"5 mutually non-resonant modes (margins {np.round(report.resonance_margins, 3)}) and "
        "Rosenberg manifolds predicted",
    )


def matrix_figure(families):
    """Generators below the diagonal, highest-energy oscillations above it."""
    n = families[0].equilibrium.size
    figure, axes = plt.subplots(n, n, figsize=(7.0, 7.3), constrained_layout=True)
    for row in range(n):
        for column in range(n):
            ax = axes[row, column]
            ax.tick_params(pad=1)
            ax.xaxis.set_major_locator(plt.MaxNLocator(3))
            ax.yaxis.set_major_locator(plt.MaxNLocator(3))
            if row == column:
                ax.axis("off")
                ax.text(0.5, 0.5, f"$q_{row + 1}$ (rad)", ha="center", va="center", fontsize=9)
                continue
            for family in families:
                if row > column:
                    lplot.plot_generator(family, ax, (column, row), label=False)
                    for side, colour in enumerate(lplot.branch_colours(family.mode)):
                        top = family.brake_points[-1, side]
                        ax.plot(top[column], top[row], "o", color=colour, ms=2.5)
                else:
                    lplot.plot_oscillation(family.modes[-1], ax, (column, row))
            ax.set_xlabel(None)
            ax.set_ylabel(None)
    handles = []
    for family in families:
        first, second = lplot.generator_legend_handles([family.mode], oscillation=False)
        first.set_label(f"$R_{{1{family.mode}}}$, family {family.mode}")
        second.set_label(f"$R_{{2{family.mode}}}$, to {family.energies.max():.3g} J")
        handles += [first, second]
    figure.legend(handles=handles, loc="outside lower center", ncols=5, frameon=False)
    figure.text(
        0.5,
        1.0,
        "$q_i$ (row) against $q_j$ (column): generators below the diagonal (dots: top "
        "brake points), their modal oscillations above it (dashed)",
        ha="center",
        va="bottom",
    )
    return figure


def x_extent(family) -> tuple[float, float]:
    """Horizontal extent (m) of the family's generator and top-energy oscillation."""
    q, _ = family.modes[-1].sample(np.linspace(0.0, family.modes[-1].period, 200))
    x, _ = lplot.chain_positions(np.vstack([q, family.brake_points.reshape(-1, q.shape[1])]))
    return float(x.min()), float(x.max())


def cartesian_figure(families):
    """Top: generators as joint paths; bottom: the highest-energy modal oscillation.
    One scale (m per inch) in every panel; the columns are as wide as the families swing."""
    extents = [x_extent(family) for family in families]
    widths = [max(high - low + 0.6, 2.6) for low, high in extents]
    scale = 6.4 / sum(widths)  # inches per metre
    figure, axes = plt.subplots(
        2,
        len(families),
        figsize=(7.0, 2 * scale * CHAIN_HEIGHT + 1.0),
        sharey=True,
        gridspec_kw={"width_ratios": widths},
        constrained_layout=True,
    )
    for column, family in enumerate(families):
        top, bottom = axes[:, column]
        lplot.plot_chain_generator(family, top)
        top.set_title(f"family {family.mode}\n$R_{{1{family.mode}}}$, $R_{{2{family.mode}}}$")
        lplot.plot_chain_oscillation(family.modes[-1], bottom)
        bottom.set_title(f"mode at\n{family.modes[-1].energy:.3g} J")
        centre, width = 0.5 * sum(extents[column]), widths[column]
        for ax in (top, bottom):
            ax.set_xlim(centre - width / 2, centre + width / 2)
            ax.xaxis.set_major_locator(plt.MaxNLocator(3))
            ax.label_outer()
    return figure


def fourth_figure(family):
    """Initial configurations and tip paths of modes of the fourth family at several energies.
    The tip moves almost vertically: its path is drawn with x in mm."""
    targets = np.linspace(0, family.energies.max(), FOURTH_ENERGIES + 1)[1:]
    indices = sorted({int(np.argmin(np.abs(family.energies - E))) for E in targets})
    modes = [family.modes[i] for i in indices]
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(modes)))
    figure, (left, right) = plt.subplots(
        1, 2, figsize=(3.5, 3.3), sharey=True, constrained_layout=True
    )
    lplot.plot_chain(family.equilibrium, left, colour="0.6", lw=0.8, joints=False)
    for mode, colour in zip(modes, colours, strict=True):
        lplot.plot_chain(mode.q0, left, colour=colour, label=f"{mode.energy:.3g} J")
        q, _ = mode.sample(np.linspace(0.0, mode.period, 600))
        x, y = lplot.chain_positions(q)
        right.plot(1e3 * x[:, -1], y[:, -1], "-", color=colour, lw=1.1)
    left.plot(0.0, 0.0, "ks", ms=3)
    left.set_aspect("equal", adjustable="datalim")
    left.set_xlabel("$x$ (m)")
    left.set_ylabel("$y$ (m)")
    left.set_title("initial configurations", loc="left")
    right.set_xlabel("tip $x$ (mm)")
    right.set_title("path of the tip", loc="left")
    figure.legend(loc="outside lower center", ncols=3, frameon=False)
    return figure


def check_verification(study: Study, families) -> None:
    """Every family reaches energy_max (or turns back at a fold in energy, the highest
    its orbits go) with every mode verified: by the full-period
    closure where the orbit is mildly unstable, else by the segment test (K segments,
    polished by multiple shooting). Prints, per family, the largest Floquet multiplier,
    the segment counts and the largest defects."""
    for family in families:
        checks = [mode.verification for mode in family.modes]
        by_segments = [v for v in checks if v.decided_by == "segments"]
        largest = float(np.max(np.abs(family.multipliers))) if len(family) else float("nan")
        text = (
            f"family {family.mode}: {len(family)} modes to {family.energies[-1]:.4g} J "
            f"({family.stop.kind.name}), max |mu| = {largest:.3g}, "
            f"{len(by_segments)} verified by segments"
        )
        if by_segments:
            text += (
                f" (K = {sorted({v.segments for v in by_segments})}, largest defect "
                f"{max(v.polished_defect for v in by_segments):.1e}, polish distance "
                f"{max(v.polish_distance for v in by_segments):.1e})"
            )
        closed = [v.closure_error for v in checks if v.decided_by == "closure"]
        if closed:
            text += f", largest closure of the others {max(closed):.1e}"
        if family.stop.kind is not lsm_ocp.StopKind.REACHED:
            text += f"; highest energy {np.max(family.energies):.5g} J"
            text += f", folds at {', '.join(f'{E:.5g}' for E in family.folds)} J" * bool(
                family.folds
            )
            text += f"; stop: {family.stop_reason}"
        study.check(
            (family.stop.kind is lsm_ocp.StopKind.REACHED or bool(family.folds))
            and family.all_verified,
            text + "; every mode verified, reaching energy_max or turning at a fold",
        )


def main(argv=None) -> int:
    study = Study(study_parser(__doc__).parse_args(argv))
    paper_style()
    check_spectrum(study)
    system = lsm_ocp.library.get(SYSTEM)
    energy_max, max_step = RANGE[study.quick]
    families = [study.family(system, mode, energy_max, max_step) for mode in range(1, 6)]
    for family in families:
        study.check_gaps(family, rosenberg=True)
    check_verification(study, families)
    for stem, figure in (
        ("pendulum5_matrix", matrix_figure(families)),
        ("pendulum5_cartesian", cartesian_figure(families)),
        ("pendulum5_fourth", fourth_figure(families[3])),
    ):
        study.save_figure(figure, stem)
        plt.close(figure)
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
