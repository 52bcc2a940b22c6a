"""The brake trajectory as unknowns and constraints, for every problem that holds one.

A brake trajectory starts at rest at a brake point q0 (t = 0) and is at rest again at
q1 half a period T later. Three transcriptions (kinds), each on a collocation mesh of
the time span scaled by free durations:

* ``half``: one grid (q0, 0) -> (q1, 0) over T/2;
* ``quarter`` (Rosenberg modes): one grid (q0, 0) -> q(T/4) = qbar over T/4, on half the
  mesh's intervals; q1 = 2 qbar - q0 by symmetry;
* ``through_equilibrium``: two grids, brake point -> qbar in t1 and qbar -> brake point
  in t2 (T/2 = t1 + t2), each on half the mesh's intervals; the mode problem holds the
  energy as an unknown too.

`BrakeLayout` says where these numbers sit in an unknown vector, `BrakeVariables` are
the same unknowns as CasADi symbols, `brake_equations` builds the constraints, `seed`
samples unknowns from a known motion.
What the unknowns must do beyond being a brake trajectory (an energy step, a design
target) belongs to the problem that holds them.
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass, field

import casadi as cs
import numpy as np
import scipy.optimize

from ..numerics.collocation import Collocation, Mesh, grid_tau

__all__ = [
    "BrakeEquations",
    "BrakeKind",
    "BrakeLayout",
    "BrakeVariables",
    "brake_collocation",
    "brake_equations",
    "brake_layout",
    "closest_approach",
    "phase_mesh",
    "seed",
]


class BrakeKind(enum.StrEnum):
    """The transcription of a brake trajectory (see the module docstring). Members equal
    (and serialise as) their strings, so `BrakeKind(value)` accepts "half", "quarter" and
    "through_equilibrium" from users and files; anything else is a ValueError."""

    HALF = "half"
    QUARTER = "quarter"
    THROUGH_EQUILIBRIUM = "through_equilibrium"

    @classmethod
    def _missing_(cls, value):
        kinds = ", ".join(repr(kind.value) for kind in cls)
        raise ValueError(f"kind must be one of {kinds}, got {value!r}.")


def phase_mesh(mesh: Mesh, kind: BrakeKind | str) -> Mesh:
    """The mesh of each phase: the half period uses `mesh`, quarter and two-phase half of
    its intervals (rounded up)."""
    if BrakeKind(kind) is BrakeKind.HALF:
        return mesh
    return mesh.with_intervals(math.ceil(mesh.intervals / 2))


def _ends(kind: BrakeKind, n: int, grids, durations, qbar):
    """(q0, q1, period) of grids and durations, numeric (numpy) or symbolic (CasADi)
    alike: indexing and arithmetic only. q1 is None for a quarter without qbar."""
    q0 = grids[0][:n, 0]
    if kind is BrakeKind.QUARTER:
        return q0, (None if qbar is None else 2 * qbar - q0), 4 * durations[0]
    return q0, grids[-1][:n, -1], 2 * sum(durations)


@dataclass(frozen=True)
class BrakeLayout:
    """Where one brake trajectory sits in an unknown vector w (a value).

    n : degrees of freedom; mesh : the collocation mesh of a half period; kind : a
    `BrakeKind` (or its string); energy_unknown : whether w ends with the energy E (J
    above V(qbar)); by default as the mode problem has it (``through_equilibrium`` only).

    w = (vec X_1, ..., vec X_phases, durations (phases,) in s, [E]), each grid X of shape
    (2n, size) holding (q, p) at the times `tau` of its phase, stored column by column
    (so w[:n] is q0). Attributes: `phases` (1 or 2), `phase_mesh`, `tau` (size,) on
    [0, 1], `size` (grid columns per phase), `grid_length` (2n size), `length` (of w).
    """

    n: int
    mesh: Mesh
    kind: BrakeKind = BrakeKind.HALF
    energy_unknown: bool | None = None
    phases: int = field(init=False, repr=False, compare=False)
    phase_mesh: Mesh = field(init=False, repr=False, compare=False)
    tau: np.ndarray = field(init=False, repr=False, compare=False)
    size: int = field(init=False, repr=False, compare=False)
    grid_length: int = field(init=False, repr=False, compare=False)
    length: int = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "kind", BrakeKind(self.kind))
        two_phase = self.kind is BrakeKind.THROUGH_EQUILIBRIUM
        if self.energy_unknown is None:
            set_(self, "energy_unknown", two_phase)
        set_(self, "phases", 2 if two_phase else 1)
        set_(self, "phase_mesh", phase_mesh(self.mesh, self.kind))
        tau = grid_tau(self.phase_mesh)
        tau.setflags(write=False)  # shared by every user of this layout
        set_(self, "tau", tau)
        set_(self, "size", int(self.tau.size))
        set_(self, "grid_length", 2 * self.n * self.size)
        set_(self, "length", self.phases * (self.grid_length + 1) + int(self.energy_unknown))

    @property
    def durations(self) -> slice:
        """The slice of w holding the duration(s) (s)."""
        start = self.phases * self.grid_length
        return slice(start, start + self.phases)

    @property
    def energy_index(self) -> int | None:
        """The index of E in w, or None where the layout does not hold it."""
        return self.length - 1 if self.energy_unknown else None

    def pack(self, grids, durations, energy=None) -> np.ndarray:
        """w (length,) from grids (each (2n, size)), durations (phases,) and, where the
        layout holds it, the energy (J)."""
        parts = [np.asarray(X, dtype=float).ravel(order="F") for X in grids]
        parts.append(np.asarray(durations, dtype=float).ravel())
        if self.energy_unknown:
            parts.append([float(energy)])
        return np.concatenate(parts)

    def unpack(self, w):
        """(grids (each (2n, size), views into w where w is a float array), durations
        (phases,) copied, energy float or None) of an unknown vector."""
        w = np.asarray(w, dtype=float).ravel()
        shape, length = (2 * self.n, self.size), self.grid_length
        grids = [
            w[i * length : (i + 1) * length].reshape(shape, order="F") for i in range(self.phases)
        ]
        durations = w[self.durations].copy()
        energy = float(w[self.energy_index]) if self.energy_unknown else None
        return grids, durations, energy

    def q0(self, w) -> np.ndarray:
        """The brake point at t = 0, (n,)."""
        return np.array(np.asarray(w, dtype=float).ravel()[: self.n])

    def q1(self, w, qbar=None) -> np.ndarray:
        """The brake point at t = T/2, (n,); a quarter needs the equilibrium qbar (n,)."""
        if self.kind is BrakeKind.QUARTER and qbar is None:
            raise ValueError("q1 of a quarter-period layout needs the equilibrium qbar.")
        grids, durations, _ = self.unpack(w)
        qbar = None if qbar is None else np.asarray(qbar, dtype=float)
        return np.array(_ends(self.kind, self.n, grids, durations, qbar)[1], dtype=float)

    def period(self, w) -> float:
        """The period T (s)."""
        grids, durations, _ = self.unpack(w)
        return float(_ends(self.kind, self.n, grids, durations, None)[2])

    def junction(self, w) -> np.ndarray:
        """Where the two phases meet, q(t1) (n,); ``through_equilibrium`` only."""
        self._check_two_phase()
        grids, _, _ = self.unpack(w)
        return np.array(grids[0][: self.n, -1])

    def symbols(self, prefix: str = "") -> BrakeVariables:
        """Fresh CasADi MX symbols of the unknowns, in this layout's order."""
        grids = tuple(cs.MX.sym(f"{prefix}X{i}", 2 * self.n, self.size) for i in range(self.phases))
        durations = tuple(cs.MX.sym(f"{prefix}duration{i}") for i in range(self.phases))
        energy = cs.MX.sym(f"{prefix}E") if self.energy_unknown else None
        return BrakeVariables(self, grids, durations, energy)

    def _check_two_phase(self):
        if self.phases != 2:
            raise ValueError(f"a {self.kind} layout has one phase and no junction.")


@functools.lru_cache(maxsize=256)
def brake_layout(n: int, mesh: Mesh, kind: BrakeKind | str) -> BrakeLayout:
    """`BrakeLayout(n, mesh, kind)` (the mode problem's layout), built once per arguments:
    for readers of many stored unknowns, e.g. `Mode.sample`."""
    return BrakeLayout(n, mesh, BrakeKind(kind))


@dataclass(frozen=True)
class BrakeVariables:
    """The unknowns of one `BrakeLayout` as CasADi MX symbols: `grids` (each (2n, size)),
    `durations` (s, scalars), `energy` (J, or None where the layout does not hold it)."""

    layout: BrakeLayout
    grids: tuple
    durations: tuple
    energy: cs.MX | None

    @property
    def vector(self) -> cs.MX:
        """The symbols stacked as w (layout.length, 1)."""
        parts = [cs.vec(X) for X in self.grids] + list(self.durations)
        return cs.vertcat(*parts, *([self.energy] if self.energy is not None else []))

    @property
    def q0(self) -> cs.MX:
        return _ends(self.layout.kind, self.layout.n, self.grids, self.durations, None)[0]

    def q1(self, qbar=None) -> cs.MX:
        """q(T/2) (n, 1); a quarter needs qbar."""
        if self.layout.kind is BrakeKind.QUARTER and qbar is None:
            raise ValueError("q1 of a quarter-period layout needs the equilibrium qbar.")
        return _ends(self.layout.kind, self.layout.n, self.grids, self.durations, qbar)[1]

    @property
    def period(self) -> cs.MX:
        return _ends(self.layout.kind, self.layout.n, self.grids, self.durations, None)[2]

    @property
    def junction(self) -> cs.MX:
        """q(t1) (n, 1), where the two phases meet."""
        self.layout._check_two_phase()
        return self.grids[0][: self.layout.n, -1]


def brake_collocation(system, layout: BrakeLayout) -> Collocation:
    """The `Collocation` of `system`'s implicit dynamics on each phase of `layout`."""
    return Collocation(system.implicit_dynamics, layout.phase_mesh)


@dataclass(frozen=True)
class BrakeEquations:
    """The constraints of one brake trajectory, CasADi columns that vanish on solutions.

    collocation : per phase, (defects, continuity) of `Collocation.constraints`
    continuity : two-phase only, x at the start of phase 2 - x at the end of phase 1 (2n)
    rest : p(0) (n); end : p at the end (half, two-phase) or q(T/4) - qbar (quarter) (n)
    energy : V(q0) - V(qbar) - E (J); miss : two-phase only, q(t1) - qbar (n, rad or m)
    objective : two-phase |miss|^2 / max(|q0 - qbar|^2, 1e-12), else 0
    """

    collocation: tuple
    continuity: cs.MX | None
    rest: cs.MX
    end: cs.MX
    energy: cs.MX
    miss: cs.MX | None
    objective: object

    def stacked(self) -> cs.MX:
        """g: the collocation of every phase, the continuity, rest, end and energy rows."""
        parts = [part for phase in self.collocation for part in phase]
        parts += [self.continuity] if self.continuity is not None else []
        return cs.vertcat(*parts, self.rest, self.end, self.energy)


def brake_equations(
    system, collocation: Collocation, variables: BrakeVariables, qbar, Vbar, theta, energy=None
) -> BrakeEquations:
    """The constraints of a brake trajectory of `system` on the symbols `variables`.

    collocation : `brake_collocation(system, variables.layout)` (built once, reused)
    qbar : the equilibrium (n); Vbar : V(qbar) (J); theta : the system's parameters,
    CasADi expressions (NLP parameters or unknowns); energy : E (J above Vbar), given
    exactly when the layout does not hold it as an unknown.
    """
    layout = variables.layout
    if collocation.mesh != layout.phase_mesh:
        raise ValueError(
            f"the collocation's mesh {collocation.mesh} is not the layout's {layout.phase_mesh}."
        )
    if (energy is None) == (variables.energy is None):
        raise ValueError("give the energy exactly when the layout does not hold it.")
    energy = variables.energy if energy is None else energy
    n, grids = layout.n, variables.grids
    phases = tuple(
        tuple(collocation.constraints(X, duration, theta))
        for X, duration in zip(grids, variables.durations, strict=True)
    )
    start, end = grids[0][:, 0], grids[-1][:, -1]
    continuity = miss = None
    objective = 0
    if layout.phases == 2:
        continuity = grids[1][:, 0] - grids[0][:, -1]
        miss = variables.junction - qbar
        objective = cs.sumsqr(miss) / cs.fmax(cs.sumsqr(start[:n] - qbar), 1e-12)
    return BrakeEquations(
        collocation=phases,
        continuity=continuity,
        rest=start[n:],
        end=end[:n] - qbar if layout.kind is BrakeKind.QUARTER else end[n:],
        energy=system.V(start[:n], theta) - Vbar - energy,
        miss=miss,
        objective=objective,
    )


def closest_approach(state, period, qbar, samples=801) -> tuple[float, float]:
    """(t in s, |q(t) - qbar|) where the motion `state(t) -> (q (K, n), p (K, n))` of
    `period` (s) comes closest to qbar (n,) within [0, T/2], refined between samples."""
    times = np.linspace(0.0, period / 2, samples)
    q, _ = state(times)
    index = int(np.clip(np.argmin(np.linalg.norm(q - qbar, axis=1)), 1, samples - 2))
    best = scipy.optimize.minimize_scalar(
        lambda t: float(np.sum((state(np.array([t]))[0][0] - qbar) ** 2)),
        bounds=(times[index - 1], times[index + 1]),
        method="bounded",
        options={"xatol": 1e-13},
    )
    return float(best.x), math.sqrt(max(float(best.fun), 0.0))


def seed(layout: BrakeLayout, state, period, qbar, energy=None) -> np.ndarray:
    """Unknowns w (layout.length,) sampled from a periodic brake motion `state(t) -> (q
    (K, n), p (K, n))` of `period` T (s) at rest at t = 0: over [0, T/2] (half), [0, T/4]
    (quarter), or [0, t*] and [t*, T/2] with t* its closest approach to qbar (n,)
    (two-phase); `energy` (J) where the layout holds it. A `Mode`'s `sample` is such a
    motion."""
    if layout.kind is BrakeKind.THROUGH_EQUILIBRIUM:
        t_star = closest_approach(state, period, qbar)[0]
        pieces = [(0.0, t_star), (t_star, period / 2)]
    else:
        pieces = [(0.0, period / 2 if layout.kind is BrakeKind.HALF else period / 4)]
    grids, durations = [], []
    for begin, end in pieces:
        q, p = state(begin + (end - begin) * layout.tau)
        grids.append(np.vstack([q.T, p.T]))
        durations.append(end - begin)
    return layout.pack(grids, durations, energy)
