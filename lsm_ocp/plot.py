"""Figures from `Family` values (matplotlib, no computation of modes).

Colours follow the paper: the generator of the first family is drawn as a blue (q0
side) and orange (q1 side) pair, the second as purple and red; further families get
further pairs. Modal oscillations are dashed. The paper names the two branches of
family k "generator R_1k" (q0 side) and "R_2k" (q1 side).

Chains of links (the double and n-link pendulums) are drawn in Cartesian space from
relative joint angles: link i has the absolute angle q_1 + ... + q_i, 0 hanging down.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

__all__ = [
    "BRANCH_COLOURS",
    "branch_colours",
    "chain_positions",
    "design_figure",
    "family_figure",
    "generator_legend_handles",
    "plot_backbone",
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
            left.set_title(title or family.system_info["name"])
    left.set_aspect("equal", adjustable="datalim")
    left.legend(fontsize=7, loc="best")
    right.legend(fontsize=7, loc="best")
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
