"""The paper's figure "Results of numerical continuation": generators of the 2-DoF examples.

Ten panels, the five systems by their first (R_1) and second (R_2) Eigenmanifold: the
generator's two branches as solid lines in the (q1, q2) plane (first family blue/orange,
second purple/red, as in the paper), the equilibrium (+) and the modal oscillation at the
top energy dashed. Writes paper_generators.png and .pdf.

    python studies/paper_generators.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import lsm_ocp.plot as lplot
import matplotlib.pyplot as plt
from _common import PAPER_SYSTEMS, TWO_DOF_RANGE, Study, paper_style, study_parser, unit

import lsm_ocp


def panel(ax, family, title: str, coordinate_unit: str) -> None:
    """One generator with its top-energy modal oscillation."""
    lplot.plot_generator(family, ax, label=False)
    lplot.plot_oscillation(family.modes[-1], ax)
    ax.set_xlabel(f"$q_1$ ({coordinate_unit})", labelpad=1)
    ax.set_ylabel(f"$q_2$ ({coordinate_unit})", labelpad=1)
    ax.set_title(title, loc="left")
    ax.set_aspect("equal", adjustable="datalim")


def legend_panel(ax, energy_max: float) -> None:
    """The paper's legend panel (c): both generator pairs, the oscillation, qbar."""
    ax.axis("off")
    ax.set_title("(c) legend", loc="left")
    r11, r21, r12, r22, oscillation = lplot.generator_legend_handles((1, 2))
    oscillation.set_label(f"modal oscillation at {energy_max:g} J")
    equilibrium = plt.Line2D([], [], color="k", marker="+", ls="none", ms=7, label=r"$\bar q$")
    ax.legend(
        handles=[r11, r21, oscillation, r12, r22, equilibrium],
        loc="upper center",
        frameon=False,
        ncols=2,
    )
    ax.text(
        0.5,
        0.1,
        f"energies from 0 to {energy_max:g} J above the equilibrium. The theorem\n"
        '"Rosenberg manifolds" holds for (a, b) and (h, i): every mode\n'
        "passes through $\\bar q$; elsewhere only isolated modes do.",
        ha="center",
        va="bottom",
        transform=ax.transAxes,
    )


def main(argv=None) -> int:
    study = Study(study_parser(__doc__).parse_args(argv))
    paper_style()
    figure = plt.figure(figsize=(7.0, 5.6), constrained_layout=True)
    grid = figure.add_gridspec(3, 4)
    slots = [(0, 0), (0, 1)] + [(row, column) for row in (1, 2) for column in range(4)]
    letters = iter("abdefghijk")  # (c) is the legend, as in the paper
    for index, (name, label) in enumerate(PAPER_SYSTEMS):
        system = lsm_ocp.library.get(name)
        report = lsm_ocp.analyze(system)
        for family in study.two_dof_families(system):
            study.check_gaps(family, report.rosenberg_predicted)
            ax = figure.add_subplot(grid[slots[2 * index + family.mode - 1]])
            title = f"({next(letters)}) {label}, $R_{family.mode}$"
            panel(ax, family, title, unit(name))
    legend_panel(figure.add_subplot(grid[0, 2:]), TWO_DOF_RANGE[study.quick][0])
    study.save_figure(figure, "paper_generators")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
