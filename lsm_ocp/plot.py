"""Figures from `Family` values (matplotlib, no computation of modes).

Colours follow the paper: the generator of the first family is drawn as a blue (q0
side) and orange (q1 side) pair, the second as purple and red; further families get
further pairs. Modal oscillations are dashed.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

__all__ = [
    "BRANCH_COLOURS",
    "family_figure",
    "plot_backbone",
    "plot_generator",
    "plot_oscillation",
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


def _generator_curves(family, i, j):
    """The two branches with the equilibrium prepended, each (N + 1, 2)."""
    qbar = family.equilibrium
    points = family.brake_points[:, :, [i, j]]
    start = qbar[[i, j]][None, :]
    return np.vstack([start, points[:, 0]]), np.vstack([start, points[:, 1]])


def plot_generator(family, ax=None, coordinates=(0, 1), label=True):
    """The generator's two branches in the (q_i, q_j) plane and the equilibrium."""
    ax = ax or plt.gca()
    i, j = coordinates
    first, second = _generator_curves(family, i, j)
    colour_q0, colour_q1 = branch_colours(family.mode)
    name = f"family {family.mode}"
    ax.plot(*first.T, "-", color=colour_q0, lw=1.6, label=f"{name}, $q_0$ side" if label else None)
    ax.plot(*second.T, "-", color=colour_q1, lw=1.6, label=f"{name}, $q_1$ side" if label else None)
    ax.plot(*family.equilibrium[[i, j]], "k+", ms=9, mew=1.5, label=r"$\bar q$" if label else None)
    ax.set_xlabel(f"$q_{i + 1}$ (rad)")
    ax.set_ylabel(f"$q_{j + 1}$ (rad)")
    return ax


def plot_oscillation(mode, ax=None, coordinates=(0, 1), colour=None, label=None, samples=400):
    """One modal oscillation (a Mode) in the (q_i, q_j) plane, dashed."""
    ax = ax or plt.gca()
    i, j = coordinates
    q, _ = mode.sample(np.linspace(0.0, mode.period / 2, samples))
    colour = colour or branch_colours(mode.mode)[0]
    ax.plot(q[:, i], q[:, j], "--", color=colour, lw=1.2, label=label)
    return ax


def plot_backbone(family, ax=None, label=True):
    """Frequency-energy (backbone) curve: f = 1/T (Hz) against E (J, log scale)."""
    ax = ax or plt.gca()
    colour = branch_colours(family.mode)[0]
    ax.semilogx(
        family.energies,
        1.0 / family.periods,
        "-",
        color=colour,
        lw=1.6,
        label=f"family {family.mode}" if label else None,
    )
    ax.axhline(1.0 / family.linear_period, color=colour, lw=0.8, ls=":")
    ax.set_xlabel("energy above equilibrium $E$ (J)")
    ax.set_ylabel("frequency $1/T$ (Hz)")
    return ax


def family_figure(families, path=None, coordinates=(0, 1), title=None):
    """Generator and one oscillation (left), backbone (right) for one or more families."""
    families = families if isinstance(families, (list, tuple)) else [families]
    figure, (left, right) = plt.subplots(1, 2, figsize=(9.0, 4.0), constrained_layout=True)
    for index, family in enumerate(families):
        plot_generator(family, left, coordinates, label=True)
        if family.modes:
            plot_oscillation(
                family.modes[-1],
                left,
                coordinates,
                label=f"mode at {family.modes[-1].energy:.3g} J",
            )
        plot_backbone(family, right)
        if index == 0:
            left.set_title(title or family.system["name"])
    left.set_aspect("equal", adjustable="datalim")
    left.legend(fontsize=7, loc="best")
    right.legend(fontsize=7, loc="best")
    right.set_title("backbone")
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure
