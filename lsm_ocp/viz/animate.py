"""Drawing a mode as a moving mechanism: poses, stroboscopic figures and animations.

Everything here draws values (a `Mode` and its system); nothing solves. A pose is the
polyline of the system's `points` (`MechanicalSystem.points`: the joints of the
library's chains, the link origins of a URDF robot, in m with z up) projected on a
plane: "xz" (side view, x to the right, z up), "yz", "xy" (top view), or "auto", the
side view (xz or yz) facing the larger horizontal motion over the orbit.
A system without `points` (e.g. the coupled masses) is drawn as one block per
coordinate on its own rail, at x = q_i.

    stroboscope_figure([mode], "poses.png")        # poses over half a period
    animate_mode(mode, "mode.gif", family=family)   # one period, GIF (MP4 with ffmpeg)
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FFMpegWriter
from PIL import Image

from ..checks import check_count
from ..io.files import check_output, check_replaceable
from ..progress import Meter
from .plot import (
    branch_colours,
    coordinate_label,
    coordinate_names_units,
    legend,
    no_offset,
    plot_generator,
    plot_oscillation,
)

__all__ = [
    "MAX_FRAMES",
    "PLANES",
    "animate_mode",
    "check_animation_path",
    "choose_plane",
    "mode_poses",
    "plot_pose",
    "plot_stroboscope",
    "poses",
    "stroboscope_figure",
]

PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}  # plane -> (horizontal, vertical) axis
SUFFIXES = (".gif", ".mp4")
_SUBSTEPS = 20  # samples of the tip's trail per frame
MAX_FRAMES = 1000
"""The most frames of one animation: every frame is held as an image until the file is
written (about 0.8 MB each at the default size and dpi, so 0.8 GB at this bound), and
1000 frames are 50 s of one period at 20 frames per second."""


# -- poses ------------------------------------------------------------------------------


def poses(system, q, params=None, plane="auto"):
    """(x, y, plane): the drawn poses of configurations q (N, n) of `system`, each (N, K)
    in m (the K `points` projected on `plane`, "auto" as `choose_plane` picks), or, for
    a system without points, the blocks on rails: x = q (N, n) in the coordinates'
    units, y = -i for coordinate i; plane is then "rails"."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if not getattr(system, "has_points", False):
        return q.copy(), np.broadcast_to(-np.arange(q.shape[1], dtype=float), q.shape), "rails"
    points = system.points(q, params)  # (N, 3, K)
    plane = choose_plane(points) if plane == "auto" else _check_plane(plane)
    horizontal, vertical = PLANES[plane]
    return points[:, horizontal, :], points[:, vertical, :], plane


def mode_poses(mode, times, plane="auto"):
    """`poses` of the system of `mode` at `times` (s), with the mode's parameters."""
    if mode.system is None:
        raise ValueError("the mode carries no model (an old file): it cannot be drawn.")
    q, _ = mode.sample(times)
    return poses(mode.system, q, np.asarray(mode.params, dtype=float), plane)


def choose_plane(points) -> str:
    """The side view (z up) that shows `points` (N, 3, K) move most: "xz" unless they move
    more along y than along x about their mean positions, then "yz"."""
    points = np.asarray(points, dtype=float)
    motion = points - points.mean(axis=0, keepdims=True)
    spread = np.sum(motion**2, axis=(0, 2))  # per direction x, y, z
    return "yz" if spread[1] > spread[0] * (1 + 1e-9) else "xz"


def _check_plane(plane) -> str:
    if plane not in PLANES:
        raise ValueError(f"plane must be 'auto' or one of {list(PLANES)}, got {plane!r}.")
    return plane


def _axis_labels(system, plane):
    """(horizontal, vertical) axis labels of poses drawn on `plane`."""
    if plane == "rails":
        units = sorted(set(coordinate_names_units(system)[1]))
        return f"$q_i$ ({', '.join(units)})", "coordinate"
    return f"${plane[0]}$ (m)", f"${plane[1]}$ (m)"


def plot_pose(x, y, ax=None, colour="k", alpha=1.0, lw=1.6, joints=True, rails=False, label=None):
    """One pose: the polyline through the points (x, y) (K,) each, joints as dots (the
    blocks of a rails drawing as squares)."""
    ax = ax or plt.gca()
    marker = ("s" if rails else "o") if joints else None
    size = 8 if rails else 3
    line_width = 0.8 if rails else lw
    ax.plot(
        x, y, "-", marker=marker, ms=size, color=colour, alpha=alpha, lw=line_width, label=label
    )
    return ax


def _frame_axes(ax, x, y, system, plane, margin=0.08):
    """Equal scales, limits around every drawn point (x, y), the base and labels."""
    low = np.array([np.min(x), np.min(y)])
    high = np.array([np.max(x), np.max(y)])
    pad = margin * max(float(np.max(high - low)), 1e-3)
    ax.set_xlim(low[0] - pad, high[0] + pad)
    ax.set_ylim(low[1] - pad, high[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    horizontal, vertical = _axis_labels(system, plane)
    ax.set_xlabel(horizontal)
    ax.set_ylabel(vertical)
    if plane == "rails":
        ax.set_yticks(-np.arange(system.n), coordinate_names_units(system)[0])
    else:
        ax.plot(x[0, 0], y[0, 0], "ks", ms=4)  # the base (the first point)
    no_offset(ax)


# -- stroboscopic poses -------------------------------------------------------------------


def plot_stroboscope(mode, ax=None, plane="auto", count=7, colour=None, samples=200):
    """The mechanism at `count` instants of one half period of `mode`, from the brake
    point q0 (faint) to q1 (solid), the path of its last point dashed and the
    equilibrium pose in grey; returns the plane drawn on."""
    ax = ax or plt.gca()
    colour = colour or branch_colours(mode.mode)[0]
    half = mode.period / 2
    x, y, plane = mode_poses(mode, np.linspace(0.0, half, samples), plane)
    rails = plane == "rails"
    rest_x, rest_y, _ = poses(mode.system, mode.equilibrium, mode.params, plane)
    plot_pose(rest_x[0], rest_y[0], ax, colour="0.6", lw=0.9, joints=False, rails=rails)
    ax.plot(x[:, -1], y[:, -1], "--", color=colour, lw=1.0)
    for k, index in enumerate(np.linspace(0, samples - 1, max(count, 2)).round().astype(int)):
        alpha = 0.25 + 0.75 * k / max(count - 1, 1)
        plot_pose(x[index], y[index], ax, colour=colour, alpha=alpha, lw=1.4, rails=rails)
    _frame_axes(ax, np.vstack([x, rest_x]), np.vstack([y, rest_y]), mode.system, plane)
    return plane


def stroboscope_figure(modes, path=None, planes=("auto",), count=7, titles=None):
    """Stroboscopic poses (`plot_stroboscope`) of one or more modes: one row per mode,
    one column per plane (e.g. ("xz", "xy"): side and top view). Saved to `path` (PNG
    or PDF, then closed) if given; returns the figure."""
    modes = modes if isinstance(modes, (list, tuple)) else [modes]
    planes = [planes] if isinstance(planes, str) else list(planes)
    figure, axes = plt.subplots(
        len(modes),
        len(planes),
        figsize=(3.2 * len(planes) + 0.4, 3.0 * len(modes)),
        squeeze=False,
        constrained_layout=True,
    )
    for row, mode in enumerate(modes):
        for column, plane in enumerate(planes):
            drawn = plot_stroboscope(mode, axes[row][column], plane=plane, count=count)
            title = titles[row] if titles else f"mode {mode.mode} at {mode.energy:.3g} J"
            view = "" if drawn == "rails" else f", {drawn} plane"
            axes[row][column].set_title(f"{title}{view}", fontsize=8)
    if path is not None:
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return figure


# -- animations -----------------------------------------------------------------------------


def animate_mode(
    mode, path, family=None, frames=60, fps=20, dpi=100, plane="auto", title=None, progress=True
) -> Path:
    """Write one period of `mode` as an animation: GIF (``.gif``, Pillow) or MP4
    (``.mp4``, needs ffmpeg on the PATH), `frames` frames at `fps` per second.

    Left: the mechanism (`poses`) with the trail of its last point; right: with a
    `family` of two or more coordinates, the mode's path over the family's generator in
    the (q1, q2) plane, else every coordinate against time; a marker follows the mode.
    The poses are computed once as arrays; the still parts are drawn once and only the
    moving lines are drawn over them in each frame. `progress` (default True, as
    `trace_family`'s): the frames drawn (every tenth of them) and the writing on stderr.
    Returns the path. ValueError for
    another suffix, MP4 without ffmpeg, frames beyond 1 .. `MAX_FRAMES`, or a mode
    without its model; FileError for a path that cannot be written (`check_output`),
    all before any drawing."""
    path = check_output(path)
    _check_writable_suffix(path)
    frames = check_count("frames", frames, 1, MAX_FRAMES)
    times = np.linspace(0.0, mode.period, _SUBSTEPS * frames, endpoint=False)
    x, y, plane = mode_poses(mode, times, plane)
    figure, (left, right) = plt.subplots(1, 2, figsize=(6.4, 3.2), dpi=dpi, constrained_layout=True)
    try:
        mechanism = _Mechanism(left, mode, x, y, plane)
        follow = _right_panel(right, mode, family, times)
        figure.suptitle(
            title
            or f"{mode.system.name}, mode {mode.mode} at {mode.energy:.4g} J above the "
            f"equilibrium, T = {mode.period:.4g} s",
            fontsize=8,
        )
        meter = Meter(progress)
        images = _rendered_frames(figure, [mechanism.draw, follow], frames, meter)
        meter.stage(f"animate: writing {path} ({frames} frames) ...")
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_frames(path, images, fps)
    finally:
        plt.close(figure)
    return path


def _rendered_frames(figure, updates, frames, meter) -> list[np.ndarray]:
    """The RGBA images (H, W, 4) of `figure` at each of `frames` frames (every
    _SUBSTEPS-th sample): the still artists drawn once, then per frame each
    update(index) moves the animated artists, which are drawn over a copy of the still
    image; `meter` counts the frames drawn."""
    canvas = figure.canvas
    canvas.draw()  # the layout, then the still image (a draw leaves animated artists out)
    figure.set_layout_engine("none")
    still = canvas.copy_from_bbox(figure.bbox)
    moving = [artist for artist in figure.findobj() if artist.get_animated()]
    images = []
    for count, index in enumerate(_SUBSTEPS * np.arange(frames), start=1):
        canvas.restore_region(still)
        for update in updates:
            update(int(index))
        for artist in moving:
            artist.axes.draw_artist(artist)
        images.append(np.asarray(canvas.buffer_rgba()).copy())
        meter.count(count, frames, "animate: frame")
    return images


def _write_frames(path, images, fps) -> None:
    """`_encode_frames` to a temporary file beside `path`, renamed over it: an interrupt
    or a failure leaves the former file (or none), never half an animation."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")
    try:
        _encode_frames(temporary, images, fps)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def _encode_frames(path, images, fps) -> None:
    """Write RGBA `images` (H, W, 4) as a GIF (Pillow) or an MP4 (ffmpeg) at `fps`."""
    if path.suffix.lower() == ".gif":
        frames = [Image.fromarray(image) for image in images]
        frames[0].save(
            path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0
        )
        return
    height, width = images[0].shape[:2]
    command = [
        matplotlib.rcParams["animation.ffmpeg_path"], "-y", "-loglevel", "error",
        "-f", "rawvideo", "-pix_fmt", "rgba", "-s", f"{width}x{height}", "-r", str(fps),
        "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", str(path),
    ]  # fmt: skip
    result = subprocess.run(
        command, input=b"".join(i.tobytes() for i in images), capture_output=True
    )
    if result.returncode:
        raise OSError(f"ffmpeg could not write {path}: {result.stderr.decode(errors='replace')}")


def check_animation_path(path, overwrite: bool = False) -> Path:
    """`path` as a Path, after checking that an animation may be written there: ValueError
    for a suffix other than .gif / .mp4 or an MP4 without ffmpeg; FileError if it exists
    and `overwrite` is False."""
    path = Path(path)
    _check_writable_suffix(path)
    check_replaceable(path, overwrite)
    return path


def _check_writable_suffix(path) -> None:
    """ValueError unless `path` ends in .gif, or in .mp4 with ffmpeg on the PATH."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{path}: an animation is a {' or '.join(SUFFIXES)} file.")
    if suffix == ".mp4" and not FFMpegWriter.isAvailable():
        raise ValueError(
            f"{path}: an MP4 needs ffmpeg on the PATH, and there is none; install ffmpeg "
            "or write a .gif."
        )


class _Mechanism:
    """The moving parts of the left panel: the pose and the trail of its last point."""

    def __init__(self, ax, mode, x, y, plane):
        self.x, self.y = x, y
        rails = plane == "rails"
        rest_x, rest_y, _ = poses(mode.system, mode.equilibrium, mode.params, plane)
        plot_pose(rest_x[0], rest_y[0], ax, colour="0.75", lw=0.8, joints=False, rails=rails)
        _frame_axes(ax, np.vstack([x, rest_x]), np.vstack([y, rest_y]), mode.system, plane)
        style = {"ms": 8, "lw": 0.8, "mfc": "tab:blue"} if rails else {"ms": 4, "lw": 2.0}
        (self.links,) = ax.plot([], [], "-s" if rails else "-o", color="k", animated=True, **style)
        colour = branch_colours(mode.mode)[0]
        (self.trail,) = ax.plot([], [], "--", color=colour, lw=1.0, animated=True)
        self.rails = rails

    def draw(self, index):
        self.links.set_data(self.x[index], self.y[index])
        if not self.rails:
            self.trail.set_data(self.x[: index + 1, -1], self.y[: index + 1, -1])


def _right_panel(ax, mode, family, times):
    """Draw the right panel; the function that moves its marker to sample `index`."""
    q, _ = mode.sample(times)
    if family is not None and q.shape[1] >= 2:
        plot_generator(family, ax, label=False)
        plot_oscillation(mode, ax)
        ax.set_title(f"generator of family {family.mode}", fontsize=8)
        (point,) = ax.plot([], [], "ko", ms=5, animated=True)
        return lambda index: point.set_data([q[index, 0]], [q[index, 1]])
    units = coordinate_names_units(mode)[1]
    for k in range(q.shape[1]):
        label = coordinate_label(mode, k).rsplit(" (", 1)[0]  # the unit is on the axis
        ax.plot(np.r_[times, mode.period], np.r_[q[:, k], q[0, k]], lw=1.2, label=label)
    ax.set_xlabel("time $t$ (s)")
    ax.set_ylabel(f"joint positions ({', '.join(sorted(set(units)))})")
    legend(ax, fontsize=6, loc="upper right")
    no_offset(ax)
    cursor = ax.axvline(0.0, color="k", lw=0.8, animated=True)
    return lambda index: cursor.set_xdata([times[index], times[index]])
