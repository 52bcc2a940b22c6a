"""The paper's figure "Minimal potential energy for modes" of the 2-DoF examples.

For every mode, min over the orbit of V - V(qbar) (from the independent integration)
against the mode's energy; one panel per generator (R_1, R_2), the five systems in each.
The Rosenberg systems lie flat at zero; the others are positive except at isolated modes
through qbar (circles). The vertical axis is linear up to 1e-9 J and logarithmic above,
so that the small gaps of (M_C, V_a) show. Writes paper_min_potential.png and .pdf.

    python studies/paper_min_potential.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import lsm_ocp.plot as lplot
import matplotlib.pyplot as plt
from _common import PAPER_SYSTEMS, Study, paper_style, study_parser

import lsm_ocp

SYSTEM_STYLES = {  # (M_C, V_s1) dashed: both Rosenberg systems show on the zero line
    "double-pendulum-s1": ("tab:blue", "-"),
    "double-pendulum-a": ("tab:orange", "-"),
    "double-pendulum-s2": ("tab:green", "-"),
    "coupled-masses-s1": ("tab:red", "--"),
    "coupled-masses-a": ("tab:purple", "-"),
}
LINEAR_THRESHOLD = 1e-9  # J: the symlog axis is linear below


def main(argv=None) -> int:
    study = Study(study_parser(__doc__).parse_args(argv))
    paper_style()
    figure, axes = plt.subplots(1, 2, figsize=(7.0, 2.8), sharey=True, constrained_layout=True)
    for name, label in PAPER_SYSTEMS:
        system = lsm_ocp.library.get(name)
        report = lsm_ocp.analyze(system)
        for ax, family in zip(axes, study.two_dof_families(system), strict=True):
            study.check_gaps(family, report.rosenberg_predicted)
            colour, linestyle = SYSTEM_STYLES[name]
            lplot.plot_potential_gaps(family, ax, label, colour, linestyle)
    for mode, ax in enumerate(axes, start=1):
        ax.set_yscale("symlog", linthresh=LINEAR_THRESHOLD, linscale=0.5)
        ax.set_ylim(-0.5 * LINEAR_THRESHOLD, 2.0)
        ax.set_xlim(left=0.0)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_title(f"({'ab'[mode - 1]}) generators $R_{mode}$", loc="left")
    axes[1].set_ylabel(None)
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(plt.Line2D([], [], color="k", marker="o", mfc="none", ls="none", ms=5))
    labels.append(r"mode through $\bar q$ (located)")
    figure.legend(handles, labels, loc="outside right center", frameon=False)
    study.save_figure(figure, "paper_min_potential")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
