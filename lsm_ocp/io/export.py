"""Trajectories out: a mode sampled on a uniform time grid, as CSV or NumPy's npz.

What a controller needs as a reference: one period [0, T] of the orbit on `samples`
uniformly spaced times, both ends included (t[0] = 0, t[-1] = T, so the last row repeats
the first state), with

    t          time (s)
    q_<name>   the coordinate `name` (rad for a revolute joint, m for a prismatic one or a
               length coordinate), one column per coordinate in the system's order
    qdot_<name> its velocity dq/dt = M(q)^-1 p (rad/s or m/s)
    p_<name>   its conjugate momentum p = M(q) qdot (kg m^2/s, or kg m/s)
    energy     H(q, p) - V(qbar): the total energy above the equilibrium qbar (J), the
               mode's `energy`; constant along the orbit up to the discretisation error

CSV files have one header row of these names and numbers at full double precision (17
significant digits, so every value reads back to the same double); npz files hold the
arrays `t` (K,), `q`, `qdot`, `p` (K, n), `energy` (K,) and `coordinates` (n,) (the
names, as strings).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..checks import MAX_SAMPLES, check_count
from ..numerics.calls import mapped
from ..progress import Meter
from .files import check_replaceable, write_atomically

__all__ = ["SUFFIXES", "trajectory", "write_table", "write_trajectory"]

SUFFIXES = (".csv", ".npz")


def trajectory(mode, samples: int = 1001) -> dict:
    """The orbit of `mode` on `samples` uniform times over one period, ends included:
    {"t": (K,), "q", "qdot", "p": (K, n), "energy": (K,), "coordinates": (n,) str}
    (units in the module docstring)."""
    samples = _check_samples(samples)
    system = mode.system
    if system is None:
        raise ValueError("the mode carries no model (an old file): it cannot be sampled.")
    t = np.linspace(0.0, mode.period, samples)
    q, qdot, p = mode.sample(t, velocities=True)
    params = np.asarray(mode.params, dtype=float)
    floor = float(system.V(np.asarray(mode.equilibrium, dtype=float), params))
    energy = mapped(system.H, params, q.T, p.T)[0] - floor
    return {
        "t": t,
        "q": q,
        "qdot": qdot,
        "p": p,
        "energy": energy,
        "coordinates": np.array(system.coordinates, dtype=str),
    }


def write_trajectory(
    mode, path, samples: int = 1001, overwrite: bool = False, progress: bool = True
) -> Path:
    """Write `trajectory(mode, samples)` to `path`: CSV for a ``.csv`` suffix, NumPy's
    npz for ``.npz`` (the columns and arrays of the module docstring). An existing file
    is replaced only with `overwrite=True` (FileError otherwise); the file is written
    atomically (a temporary file renamed over it). `progress` (default True, as
    `trace_family`'s): a line on stderr per phase (sampling, writing). Returns the path."""
    path = Path(path)
    check_trajectory_writable(path, overwrite)
    samples = _check_samples(samples)
    meter = Meter(progress)
    meter.stage(
        f"trajectory: sampling {samples} points over one period (T = {mode.period:.6g} s) ..."
    )
    data = trajectory(mode, samples)
    meter.stage(f"trajectory: writing {path} ({samples} rows) ...")
    return write_table(data, path, overwrite)


def write_table(data: dict, path, overwrite: bool = False) -> Path:
    """Write arrays in the trajectory layout ({"t", "q", "qdot", "p", "energy",
    "coordinates"}, and optionally "u" (K, n): joint torques, columns u_<name>) to `path`,
    CSV or npz by its suffix, atomically. Returns the path."""
    path = Path(path)
    suffix = _check_suffix(path)
    check_trajectory_writable(path, overwrite)
    if suffix == ".csv":
        payload = _csv(data).encode()
    else:
        buffer = io.BytesIO()
        np.savez(buffer, **data)
        payload = buffer.getvalue()
    write_atomically(path, payload)
    return path


def check_trajectory_writable(path, overwrite: bool = False) -> None:
    """ValueError for a suffix other than .csv / .npz; FileError if `path` exists and
    `overwrite` is False (a trajectory file is never appended to or merged)."""
    path = Path(path)
    _check_suffix(path)
    check_replaceable(path, overwrite)


def _check_suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(
            f"cannot write a trajectory to {path}: the suffix must be one of "
            f"{', '.join(SUFFIXES)} (got {path.suffix or 'none'!r})."
        )
    return suffix


def _check_samples(samples) -> int:
    """2 .. MAX_SAMPLES samples (both ends of the period)."""
    return check_count("samples (both ends of the period)", samples, 2, MAX_SAMPLES)


def _csv(data) -> str:
    names = list(data["coordinates"])
    header = (
        ["t"]
        + [f"q_{name}" for name in names]
        + [f"qdot_{name}" for name in names]
        + [f"p_{name}" for name in names]
        + ["energy"]
        + ([f"u_{name}" for name in names] if "u" in data else [])
    )
    columns = [data["t"], data["q"], data["qdot"], data["p"], data["energy"]]
    table = np.column_stack(columns + ([data["u"]] if "u" in data else []))
    text = io.StringIO()
    csv.writer(text, lineterminator="\n").writerow(header)  # quotes a name with a comma
    text.writelines(",".join(f"{value:.17g}" for value in row) + "\n" for row in table.tolist())
    return text.getvalue()
