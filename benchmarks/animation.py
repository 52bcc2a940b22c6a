"""Seconds to write 60 frames of a robot arm's mode as a GIF: `lsm_ocp.animate_mode`
(poses computed once, the still figure drawn once, the moving lines drawn over it)
against the baseline of a full redraw per frame (matplotlib's FuncAnimation saved by
its PillowWriter: what animate_mode did before), on the same figure and mode.

    python benchmarks/animation.py [--frames 60] [--json]

Robots: the Franka Panda (7 joints, fingers held, springs 100 N m/rad at its ready
pose) and the UR5 (6 joints, as in studies/robot_arm.py) of the example-robot-data
wheel, family 1 at 0.5 J (solved first, untimed). Rows are left out where lsm_ocp[urdf]
or the wheel is missing. Wall seconds by time.perf_counter; the target is at most 5 s
for 60 frames of the 7-joint arm.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter

import lsm_ocp
from lsm_ocp.model.urdf import PANDA, UR5, example_robot_urdf
from lsm_ocp.viz import animate

ROBOTS = {
    "panda": (
        PANDA,
        {
            "stiffness": 100.0,
            "rest_angle": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
            "locked": {"panda_finger_joint1": 0.0},
        },
    ),
    "ur5": (
        UR5,
        {
            "stiffness": [300.0, 600.0, 300.0, 40.0, 40.0, 10.0],
            "rest_angle": [0, -1.2, 1.2, 0, 0, 0],
        },
    ),
}
ENERGY = 0.5  # J above the equilibrium


def full_redraw(mode, path, frames, fps=20, dpi=100):
    """The baseline: the figure of animate_mode, every frame redrawn in full and saved by
    matplotlib's FuncAnimation and PillowWriter."""
    times = np.linspace(0.0, mode.period, animate._SUBSTEPS * frames, endpoint=False)
    x, y, plane = animate.mode_poses(mode, times, "auto")
    figure, (left, right) = plt.subplots(1, 2, figsize=(6.4, 3.2), constrained_layout=True)
    mechanism = animate._Mechanism(left, mode, x, y, plane)
    follow = animate._right_panel(right, mode, None, times)
    for artist in figure.findobj():
        if artist.get_animated():
            artist.set_animated(False)  # drawn with the rest, as before

    def frame(index):
        mechanism.draw(animate._SUBSTEPS * index)
        follow(animate._SUBSTEPS * index)
        return ()

    figure.canvas.draw()
    figure.set_layout_engine("none")
    FuncAnimation(figure, frame, frames=frames).save(path, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(figure)


def measure(robot, frames) -> dict | None:
    """Seconds of animate_mode and of the baseline for `frames` frames of `robot`."""
    relative, options = ROBOTS[robot]
    path = example_robot_urdf(relative)
    if path is None:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        system = lsm_ocp.from_urdf(path, **options)
        mode = lsm_ocp.solve_mode(system, 1, ENERGY)
    row = {"robot": robot, "joints": system.n, "frames": frames}
    with tempfile.TemporaryDirectory() as folder:
        for label, write in (("baseline_s", full_redraw), ("animate_mode_s", animate.animate_mode)):
            started = time.perf_counter()
            write(mode, Path(folder) / f"{label}.gif", frames=frames)
            row[label] = time.perf_counter() - started
    row["speedup"] = row["baseline_s"] / row["animate_mode_s"]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    try:
        rows = [row for robot in ROBOTS if (row := measure(robot, args.frames))]
    except lsm_ocp.errors.ModelError as exc:  # lsm_ocp[urdf] missing
        raise SystemExit(f"benchmarks/animation.py: {exc}") from None
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    header = ("robot", "joints", "frames", "full redraw s", "animate_mode s", "ratio")
    print(" ".join(f"{h:>{max(6, len(h))}}" for h in header))
    for r in rows:
        print(
            f"{r['robot']:>6} {r['joints']:>6} {r['frames']:>6} {r['baseline_s']:>14.2f} "
            f"{r['animate_mode_s']:>15.2f} {r['speedup']:>6.1f}"
        )


if __name__ == "__main__":
    main()
