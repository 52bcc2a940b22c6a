"""The design's homotopy: each target's mode followed from the nominal to the designed
parameters, and what it crosses on the way.

The designed parameter entries are reached along the straight path theta(t) = nominal +
t (designed - nominal), t in [0, 1] (`ParameterPath`). Along it each target's mode (the
member of the nominal family at the target energy, the design's warm start) is followed
at the target energy by continuation in t (`continuation.parameter`), every orbit
verified, and the linear frequencies are sampled. A target *crosses*

- a branch point or a fold of that continuation (its `ParameterPoint`s of those kinds,
  located to 1e-6 in t);
- an internal resonance: a ratio w_k / w_mode (k > mode; the linear frequencies about
  the equilibrium followed from the nominal one) passes or reaches an integer between
  t = 0 and 1. The ratios are sampled at t = 0, 1/64, ..., 1 and each crossing located
  by bisection to 1e-6 in t; a ratio that leaves an integer and comes back within one
  sample interval is missed.

`design` reports each crossing as a problem unless its kind is allowed (`CROSSING_KINDS`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ..continuation.family import PointKind
from ..continuation.options import ContinuationOptions
from ..continuation.parameter import ParameterProblem, trace_from_mode
from ..continuation.parameter_family import ParameterFamily, ParameterStopKind
from ..errors import ModelError
from ..model.analysis import analyze
from ..model.entries import ParameterPath
from ..numerics.calls import blas_single_threaded
from ..orbit.mode import Mode

__all__ = [
    "CROSSING_KINDS",
    "Crossing",
    "Homotopy",
    "follow_design",
    "follow_targets",
    "homotopy_findings",
    "resonance_crossings",
    "vector_text",
]

RESONANCE = "resonance"
CROSSING_KINDS = (RESONANCE, PointKind.BRANCH_POINT.value, PointKind.FOLD.value)
RESONANCE_SAMPLES = 64  # intervals of t at which the linear frequency ratios are sampled
LOCATE_TOL = 1e-6  # width in t to which crossings are located
MAX_STEP = 0.1  # largest step in t of the continuation


@dataclass(frozen=True)
class Crossing:
    """Something a target's mode meets on the homotopy: `kind` (one of CROSSING_KINDS),
    where (`t`, 0..1) and a sentence (`text`)."""

    kind: str
    t: float
    text: str

    def to_dict(self) -> dict:
        return {"kind": self.kind, "t": self.t, "text": self.text}

    @classmethod
    def from_dict(cls, data) -> Crossing:
        return cls(str(data["kind"]), float(data["t"]), str(data["text"]))


@dataclass
class Homotopy:
    """One target's mode followed from t = 0 (nominal) to t = 1 (designed) (a value).

    target : its number (from 1); mode, energy : the target's (J above qbar)
    t_reached : t of the last orbit followed (1 when the continuation reached the end)
    stop : the continuation's stop sentence; orbits : how many verified orbits
    end : the orbit at t = 1, a Mode of the designed system, or None
    crossings : `Crossing`s in order of t; wall_time : s
    """

    target: int
    mode: int
    energy: float
    t_reached: float
    stop: str
    orbits: int
    end: Mode | None = None
    crossings: list = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def reached(self) -> bool:
        """The continuation reached the designed parameters (t = 1)."""
        return self.end is not None

    def to_dict(self) -> dict:
        return {
            "target": self.target,
            "mode": self.mode,
            "energy": self.energy,
            "t_reached": self.t_reached,
            "stop": self.stop,
            "orbits": self.orbits,
            "end": None if self.end is None else self.end.to_dict(),
            "crossings": [c.to_dict() for c in self.crossings],
            "wall_time": self.wall_time,
        }

    @classmethod
    def from_dict(cls, data, system) -> Homotopy:
        """The Homotopy of a `to_dict` record; `system` the designed MechanicalSystem."""
        end = data["end"]
        return cls(
            target=int(data["target"]),
            mode=int(data["mode"]),
            energy=float(data["energy"]),
            t_reached=float(data["t_reached"]),
            stop=str(data["stop"]),
            orbits=int(data["orbits"]),
            end=None if end is None else Mode.from_dict(end, system),
            crossings=[Crossing.from_dict(c) for c in data["crossings"]],
            wall_time=float(data["wall_time"]),
        )


def follow_targets(system, path: ParameterPath, targets, starts, meter) -> list[Homotopy]:
    """Per target (ModeTarget) the `Homotopy` of its start (a verified Mode of `system`,
    the nominal one, at the target energy) along `path`; each said on `meter`."""
    resonances, homotopies = {}, []
    for number, (target, start) in enumerate(zip(targets, starts, strict=True), start=1):
        if target.mode not in resonances:
            resonances[target.mode] = resonance_crossings(system, path, target.mode)
        meter.stage(
            f"design: following target {number} (mode {target.mode} at {target.energy:g} J) "
            "from the nominal to the designed parameters by continuation in t ..."
        )
        homotopy = _follow(system, path, number, target, start)
        homotopy.crossings = sorted(resonances[target.mode] + homotopy.crossings, key=_t_of)
        homotopies.append(homotopy)
    return homotopies


def _t_of(crossing: Crossing) -> float:
    return crossing.t


def _follow(system, path, number, target, start) -> Homotopy:
    """The continuation in t of one target's `start`, its branch points and folds."""
    started = time.perf_counter()
    problem = ParameterProblem(system, path, target.mode, target.energy, ContinuationOptions())
    with blas_single_threaded():
        family = trace_from_mode(problem, start, 1.0, MAX_STEP, LOCATE_TOL, progress=False)
    reached = family.stop.kind is ParameterStopKind.REACHED
    return Homotopy(
        target=number,
        mode=target.mode,
        energy=target.energy,
        t_reached=float(family.parameter_values[-1]),
        stop=family.stop.message,
        orbits=len(family),
        end=family.modes[-1] if reached else None,
        crossings=_special_crossings(family),
        wall_time=time.perf_counter() - started,
    )


def _special_crossings(family: ParameterFamily) -> list[Crossing]:
    """The branch points and folds of a continuation in t, as Crossings."""
    return [
        Crossing(
            point.kind.value,
            float(point.value),
            f"mode {family.mode} at {family.energy:g} J passes a {point.kind.value} of its "
            f"continuation from the nominal to the designed parameters at t = {point.value:.6f}",
        )
        for point in family.special_points
        if point.kind in (PointKind.BRANCH_POINT, PointKind.FOLD)
    ]


def resonance_crossings(system, path: ParameterPath, mode: int) -> list[Crossing]:
    """Where a linear frequency ratio w_k / w_mode (k > mode) of `path.applied(system, t)`
    passes or reaches an integer for t in [0, 1], each located to LOCATE_TOL in t. The
    sampling stops where the model is refused (the continuation reports that)."""
    samples, equilibria = [], []
    near = None
    for t in np.linspace(0.0, 1.0, RESONANCE_SAMPLES + 1):
        try:
            report = analyze(path.applied(system, t), equilibrium=near)
        except ModelError:
            break
        near = report.equilibrium
        samples.append((t, report.omega / report.omega[mode - 1]))
        equilibria.append(near)
    crossings = []
    for i in range(len(samples) - 1):
        (a, ratios_a), (b, ratios_b) = samples[i], samples[i + 1]
        for k in range(mode, system.n):
            for whole in _integers_between(ratios_a[k], ratios_b[k], first=i == 0):
                t = _located(system, path, mode, k, whole, (a, b), equilibria[i])
                crossings.append(_resonance(mode, k, whole, t, ratios_a[k], ratios_b[k]))
    return crossings


def _integers_between(a: float, b: float, first: bool) -> list[int]:
    """The integers c with c between a and b (b included; a only when `first`)."""
    low, high = sorted((a, b))
    return [c for c in range(math.ceil(low), math.floor(high) + 1) if first or c != a]


def _located(system, path, mode, k, whole, bracket, near) -> float:
    """The t in `bracket` where w_{k+1} / w_mode = `whole`, by bisection (brentq)."""

    def excess(t):
        omega = analyze(path.applied(system, t), equilibrium=near).omega
        return omega[k] / omega[mode - 1] - whole

    a, b = bracket
    ends = excess(a), excess(b)
    if ends[0] == 0 or ends[1] == 0:
        return float(a if ends[0] == 0 else b)
    return float(brentq(excess, a, b, xtol=LOCATE_TOL))


def _resonance(mode, k, whole, t, before, after) -> Crossing:
    return Crossing(
        RESONANCE,
        t,
        f"the linear frequencies cross the internal resonance w{k + 1}/w{mode} = {whole} at "
        f"t = {t:.6f} on the way from the nominal to the designed parameters (the ratio goes "
        f"from {before:.6g} to {after:.6g} over that sample interval)",
    )


def follow_design(system, free, designed, targets, starts, meter) -> list[Homotopy]:
    """`follow_targets` from the nominal `system` along the straight path of the `free`
    parameter entries (design's `_Free`) to their `designed` values (m,); where these are
    the nominal ones, each start is its own end (t = 1, nothing crossed)."""
    if np.array_equal(free.nominal, designed):
        return [
            Homotopy(number, t.mode, t.energy, 1.0, "the designed parameters are the nominal", 1, s)
            for number, (t, s) in enumerate(zip(targets, starts, strict=True), start=1)
        ]
    path = ParameterPath(free.index, free.nominal, designed, free.labels)
    return follow_targets(system, path, targets, starts, meter)


def homotopy_findings(homotopy: Homotopy, resolved, allow, tol) -> tuple[list, list]:
    """(notes, problems) of one target's `homotopy` against its `resolved` Mode (or None)
    on the designed system: each crossing a problem unless its kind is in `allow` (then
    a note); a problem where the continuation stops short of t = 1 or ends on another
    orbit than `resolved` (|dq0| > `tol`, rad)."""
    notes, problems = [], []
    for crossing in homotopy.crossings:
        allowed = crossing.kind in allow
        (notes if allowed else problems).append(
            crossing.text + (" (allowed)" if allowed else f"; allow={crossing.kind!r} accepts it")
        )
    if not homotopy.reached:
        problems.append(
            f"the mode could not be followed from the nominal to the designed parameters: "
            f"{homotopy.stop} (last orbit at t = {homotopy.t_reached:.6g})"
        )
        return notes, problems
    if resolved is not None:
        end = homotopy.end
        distance = float(np.linalg.norm(end.q0 - resolved.q0))
        if distance > tol:
            problems.append(
                f"followed from the nominal mode to the designed parameters the orbit ends "
                f"at q0 = {vector_text(end.q0)} (T = {end.period:.6g} s), not at the designed "
                f"q0 = {vector_text(resolved.q0)} (|dq0| = {distance:.2e} rad): the design "
                "reached its orbit on another branch than the nominal mode's"
            )
    return notes, problems


def vector_text(values) -> str:
    """(a, b, ...) of a vector, 6 significant digits."""
    return "(" + ", ".join(f"{v:.6g}" for v in np.ravel(values)) + ")"
