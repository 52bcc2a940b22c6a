"""An animated GIF of a built-in mechanism swinging along one nonlinear normal mode.

Left: the mechanism (pendulums as chains of 1 m links, the coupled masses as two blocks
on rails); right: the mode's path in the (q1, q2) plane over the family's generator. The
family is traced from the linear limit up to the requested energy (cached in out/families/)
and its top mode is animated over one period. Writes SYSTEM-mode-M-E.gif.

    python studies/animate_mode.py SYSTEM --mode M --energy E [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import matplotlib.pyplot as plt
import numpy as np
from _common import Study, study_parser, unit
from matplotlib.animation import FuncAnimation, PillowWriter
from PIL import Image

import lsm_ocp
import lsm_ocp.plot as lplot

FRAMES = {False: 60, True: 8}  # quick -> frames per period
DPI = {False: 100, True: 50}
SUBSTEPS = 20  # samples of the tip's trail per frame


def parse(argv):
    parser = study_parser(__doc__)
    parser.add_argument("system", help="a built-in system, e.g. double-pendulum-s1")
    parser.add_argument("--mode", type=int, default=1, help="linear mode number (1 = lowest)")
    parser.add_argument("--energy", type=float, default=5.0, help="J above the equilibrium")
    parser.add_argument(
        "--max-step",
        type=float,
        help="largest energy step of the trace, J (default min(E/100, 1), E/10 with --quick)",
    )
    parser.add_argument("--fps", type=int, default=20)
    return parser.parse_args(argv)


class Mechanism:
    """The moving parts of the left panel for one configuration q."""

    def __init__(self, ax, system, family):
        self.chain = all(system.periodic)  # the built-in pendulums: joint angles of a chain
        reach = system.n + 0.3
        if self.chain:
            lplot.plot_chain(family.equilibrium, ax, colour="0.75", lw=0.8, joints=False)
            ax.set_xlim(-reach, reach)
            ax.set_ylim(-reach, min(reach, 1.0 + 0.5 * system.n))
            ax.plot(0.0, 0.0, "ks", ms=4)
            (self.links,) = ax.plot([], [], "-o", color="k", lw=2.0, ms=4)
            (self.trail,) = ax.plot([], [], "--", color=lplot.branch_colours(family.mode)[0])
        else:
            span = np.abs(family.brake_points - family.equilibrium).max() + 0.3
            rails = -np.arange(system.n, dtype=float)
            for rail, rest in zip(rails, family.equilibrium, strict=True):
                ax.plot([rest - span, rest + span], [rail - 0.12, rail - 0.12], color="0.5")
                ax.plot([rest, rest], [rail - 0.2, rail + 0.2], ":", color="0.5")
            ax.set_ylim(rails[-1] - 0.6, 0.6)
            ax.set_xlim(family.equilibrium.min() - span, family.equilibrium.max() + span)
            (self.links,) = ax.plot([], [], "-s", color="k", ms=10, lw=0.8, mfc="tab:blue")
            self.rails = rails
        ax.set_aspect("equal")
        ax.set_xlabel("$x$ (m)")

    def draw(self, q_history):
        q = q_history[-1]
        if self.chain:
            x, y = lplot.chain_positions(q)
            self.links.set_data(x[0], y[0])
            tip_x, tip_y = lplot.chain_positions(q_history)
            self.trail.set_data(tip_x[:, -1], tip_y[:, -1])
        else:
            self.links.set_data(q, self.rails)


def animate(study: Study, args) -> None:
    system = lsm_ocp.library.get(args.system)
    max_step = args.max_step or min(args.energy / (10 if study.quick else 100), 1.0)
    family = study.family(system, args.mode, args.energy, max_step)
    top = family.modes[-1] if len(family) else None
    reached = top is not None and abs(top.energy - args.energy) <= 1e-9 * args.energy
    if not study.check(reached and top.verified, f"a verified mode at {args.energy:g} J"):
        return
    frames = FRAMES[study.quick]
    q, _ = top.sample(np.linspace(0.0, top.period, SUBSTEPS * frames + 1))
    figure, (left, right) = plt.subplots(1, 2, figsize=(6.0, 3.2), constrained_layout=True)
    mechanism = Mechanism(left, system, family)
    lplot.plot_generator(family, right, label=False)
    lplot.plot_oscillation(top, right)
    right.set_xlabel(f"$q_1$ ({unit(system.name)})")
    right.set_ylabel(f"$q_2$ ({unit(system.name)})")
    (point,) = right.plot([], [], "ko", ms=5)
    figure.suptitle(
        f"{system.name}, mode {args.mode} at {top.energy:g} J above the equilibrium, "
        f"T = {top.period:.4g} s",
        fontsize=9,
    )

    def frame(index):
        history = q[: SUBSTEPS * index + 1]
        mechanism.draw(history)
        point.set_data([history[-1, 0]], [history[-1, 1]])
        return ()

    path = study.out / f"{system.name}-mode{args.mode}-E{args.energy:g}.gif"
    figure.canvas.draw()
    figure.set_layout_engine("none")  # the layout is fixed: do not redo it for every frame
    animation = FuncAnimation(figure, frame, frames=frames)
    animation.save(path, writer=PillowWriter(fps=args.fps), dpi=DPI[study.quick])
    plt.close(figure)
    with Image.open(path) as gif:
        study.check(gif.n_frames == frames, f"{path.name}: {gif.n_frames} frames, one period")
    print(f"  wrote {path}")


def main(argv=None) -> int:
    args = parse(argv)
    study = Study(args)
    animate(study, args)
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
