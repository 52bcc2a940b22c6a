"""The `Mode` value: one brake trajectory (a nonlinear normal mode) and its file form.

A Mode holds what a solve found (brake points, period, the collocation unknowns, the
solver's stats, the independent verification, the guards' problems, the Floquet
multipliers) and evaluates its verified trajectory anywhere (`sample`, an independent
integration) or its collocation polynomial (`collocation_sample`). It is built from the
unknowns by `decode` (through `refine.build_mode`), returned by `solve.solve_mode`, and
written and read with its model by `save`/`load` (`to_dict`/`from_dict` per record).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..checks import MAX_SAMPLES, check_count
from ..io.files import parse_record, read_document, stored_system, write_document
from ..model.system import MechanicalSystem
from ..numerics.calls import mapped
from ..numerics.collocation import Mesh, interpolate
from . import stability
from .brake import BrakeKind, BrakeLayout, brake_layout
from .verify import Verification, orbit_motion

__all__ = ["FEASIBILITY_TOL", "Mode", "SolverStats", "decode"]

FEASIBILITY_TOL = 1e-9  # largest constraint violation of an accepted solve


@dataclass
class SolverStats:
    """How a solve went: `status` as IPOPT returned it, `iterations`, `wall_time` (s),
    `constraint_violation` (largest |g|), `method`; for Newton also the sign of the
    fixed-energy Jacobian's determinant at the last factorisation (`jacobian_sign`)."""

    status: str
    iterations: int
    wall_time: float
    constraint_violation: float
    method: str = "ipopt"
    jacobian_sign: int | None = None

    @property
    def feasible(self) -> bool:
        return bool(self.constraint_violation <= FEASIBILITY_TOL)

    def to_dict(self) -> dict:
        return {**self.__dict__, "feasible": self.feasible}

    @classmethod
    def from_dict(cls, data) -> SolverStats:
        return cls(**{k: v for k, v in data.items() if k != "feasible"})


@dataclass
class Mode:
    """A brake trajectory of `mode` at `energy` (J above the equilibrium).

    q0, q1 : (n,) brake points at t = 0 and t = T/2; period T (s);
    t (K,), q (K, n), p (K, n): the half period [0, T/2] on the collocation grid;
    `sample(times)`: the verified orbit anywhere, by an integration independent of the
    collocation from the nearest of its `anchors` (the segment test's polished states at
    k T / K) or, without anchors, from (q0, 0); `collocation_sample(times)`: the
    collocation polynomial (what seeds other solves; within about 1e-6 of the orbit
    between its knots);
    `solver`: SolverStats; `verification`: the independent check (`verify.Verification`);
    `problems`: guards that tripped (another mode, a spurious period, ...), empty if none;
    `system`: the MechanicalSystem it is a mode of (in files: its serialized model).
    """

    system: MechanicalSystem
    mode: int
    energy: float
    q0: np.ndarray
    q1: np.ndarray
    period: float
    equilibrium: np.ndarray
    params: np.ndarray
    kind: BrakeKind  # a string of one is accepted and normalised
    mesh: Mesh
    unknowns: np.ndarray  # the NLP solution: collocation grid(s) and duration(s)
    solver: SolverStats
    verification: Verification
    problems: list = field(default_factory=list)
    rosenberg_found: bool | None = None
    polish_change: float | None = None  # |change of (q0, T/2)| when polished by shooting
    multipliers: np.ndarray | None = None  # (2n,) complex Floquet multipliers (`stability`)
    on_family: bool | None = None  # reached along Eigenmanifold `mode` from the linear limit
    path: dict = field(default_factory=dict)  # how it was reached ("method" and details)
    anchors: np.ndarray | None = None  # (2n, K) orbit states at k T / K (segment polish)

    def __post_init__(self):
        self.kind = BrakeKind(self.kind)

    @property
    def stable(self) -> bool | None:
        """Every Floquet multiplier on or inside the unit circle, |mu| <= 1 +
        `stability.STABILITY_TOL` (None where the multipliers are not known)."""
        if self.multipliers is None:
            return None
        return stability.is_stable(self.multipliers)

    @property
    def n(self) -> int:
        return self.q0.size

    @property
    def verified(self) -> bool:
        """Two rest points per period and the independent closure <= 1e-8, or, where the
        closure failed, the segment test passed (`verify.Verification.passed`)."""
        return self.verification.passed

    @property
    def half_period(self) -> float:
        return self.period / 2

    @property
    def frequency(self) -> float:
        """Angular frequency 2 pi / T (rad/s)."""
        return 2 * np.pi / self.period

    @property
    def t(self) -> np.ndarray:
        return self._grid()[0]

    @property
    def q(self) -> np.ndarray:
        return self._grid()[1]

    @property
    def p(self) -> np.ndarray:
        return self._grid()[2]

    @property
    def layout(self) -> BrakeLayout:
        """Where the numbers of `unknowns` sit (`brake.BrakeLayout` of n, mesh, kind)."""
        return brake_layout(self.n, self.mesh, self.kind)

    @property
    def segments(self) -> list:
        """[(duration, grid (2n, size))] covering [0, T/2], or [0, T/4] for quarter."""
        grids, durations, _ = self.layout.unpack(self.unknowns)
        return [(float(d), X) for d, X in zip(durations, grids, strict=True)]

    def _grid(self):
        n, tau = self.n, self.layout.tau
        times, states, offset = [], [], 0.0
        for duration, X in self.segments:
            times.append(offset + duration * tau)
            states.append(X)
            offset += duration
        t, X = np.concatenate(times), np.hstack(states)
        if self.kind is BrakeKind.QUARTER:
            t = np.r_[t, self.period / 2 - t[-2::-1]]
            mirrored = np.vstack([2 * self.equilibrium[:, None] - X[:n, -2::-1], X[n:, -2::-1]])
            X = np.hstack([X, mirrored])
        return t, X[:n].T.copy(), X[n:].T.copy()

    def sample(self, times, velocities: bool = False):
        """(q, p) of the verified orbit at any `times` (s), each (len(times), n); periodic
        in T. An independent integration (`verify.orbit_motion`: DOP853 at rtol = atol =
        1e-12) from the nearest anchor at or before each time, or from (q0, 0) with the
        time reversal of a brake orbit for the second half period. At most
        `checks.MAX_SAMPLES` times (ValueError naming `times` beyond).

        With `velocities=True`, (q, qdot, p): also the joint velocities qdot = M(q)^-1 p
        (rad/s or m/s), the model's dH/dp evaluated at every sample with the mode's
        parameters, all samples in one call.
        """
        times = np.atleast_1d(np.asarray(times, dtype=float)) % self.period
        check_count("len(times)", times.size, 0, MAX_SAMPLES)
        q, p = self._motion(times)
        if not velocities:
            return q, p
        x = np.hstack([q, p]).T  # (2n, K)
        qdot = mapped(self.system.f, np.asarray(self.params, dtype=float), x)[: self.n]
        return q, qdot.T.reshape(q.shape), p

    @cached_property
    def _motion(self):
        return orbit_motion(self.system, self.q0, self.period, self.params, self.anchors)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_motion", None)  # integrator closures: rebuilt on first use
        return state

    def collocation_sample(self, times):
        """(q, p) of the collocation polynomial at any `times` (s), each (len(times), n);
        periodic in T (the second half period by time reversal)."""
        times = np.atleast_1d(np.asarray(times, dtype=float)) % self.period
        forward = times <= self.period / 2
        s = np.where(forward, times, self.period - times)  # x(T - s) = (q(s), -p(s))
        q, p = self._half_period_state(s)
        p[~forward] *= -1
        return q, p

    def _half_period_state(self, s):
        n, mesh = self.n, self.layout.phase_mesh
        if self.kind is BrakeKind.QUARTER:
            quarter = self.period / 4
            mirrored = s > quarter
            r = np.where(mirrored, self.period / 2 - s, s)
            duration, X = self.segments[0]
            x = interpolate(mesh, X, r / duration)
            q, p = x[:, :n], x[:, n:]
            q[mirrored] = 2 * self.equilibrium - q[mirrored]
            return q, p
        out = np.zeros((s.size, 2 * n))
        offset = 0.0
        for index, (duration, X) in enumerate(self.segments):
            last = index == len(self.segments) - 1
            inside = (s >= offset) & ((s <= offset + duration) | last)
            out[inside] = interpolate(mesh, X, (s[inside] - offset) / duration)
            offset += duration
        return out[:, :n], out[:, n:]

    def to_dict(self) -> dict:
        """JSON-ready data, enough to rebuild the Mode with `Mode.from_dict` given its
        system (the model itself is stored once per file, not per mode)."""
        return {
            "system": self.system.name,
            "mode": self.mode,
            "energy": self.energy,
            "q0": self.q0.tolist(),
            "q1": self.q1.tolist(),
            "period": self.period,
            "equilibrium": self.equilibrium.tolist(),
            "params": np.asarray(self.params).tolist(),
            "kind": self.kind,
            "mesh": self.mesh.to_dict(),
            "solver": self.solver.to_dict(),
            "verification": self.verification.to_dict(),
            "verified": self.verified,
            "problems": list(self.problems),
            "rosenberg_found": self.rosenberg_found,
            "polish_change": self.polish_change,
            "multipliers": None
            if self.multipliers is None
            else np.column_stack([self.multipliers.real, self.multipliers.imag]).tolist(),
            "stable": self.stable,
            "on_family": self.on_family,
            "path": self.path,
            "unknowns": self.unknowns.tolist(),
            "anchors": None if self.anchors is None else self.anchors.tolist(),
        }

    @classmethod
    def from_dict(cls, data, system: MechanicalSystem | None) -> Mode:
        """The Mode of a `to_dict` record, a mode of `system`; KeyError, TypeError or
        ValueError for a malformed record."""
        return cls(
            system=system,
            mode=int(data["mode"]),
            energy=float(data["energy"]),
            q0=np.array(data["q0"], dtype=float),
            q1=np.array(data["q1"], dtype=float),
            period=float(data["period"]),
            equilibrium=np.array(data["equilibrium"], dtype=float),
            params=np.array(data["params"], dtype=float),
            kind=data["kind"],
            mesh=Mesh(**data["mesh"]),
            unknowns=np.array(data["unknowns"], dtype=float),
            solver=SolverStats.from_dict(data["solver"]),
            verification=Verification.from_dict(data["verification"]),
            problems=list(data.get("problems", [])),
            rosenberg_found=data.get("rosenberg_found"),
            polish_change=data.get("polish_change", data.get("polish")),
            multipliers=_complex(data.get("multipliers")),
            on_family=data.get("on_family"),
            path=dict(data.get("path") or {}),
            anchors=None if data.get("anchors") is None else np.array(data["anchors"], float),
        )

    def save(self, path, overwrite: bool = False) -> None:
        """Write the mode and its model as one JSON file (atomically); a file that
        already holds modes is replaced only with `overwrite=True`."""
        data = {**self.to_dict(), "model": self.system.serialize()}
        write_document(path, "mode", data, overwrite=overwrite)

    @classmethod
    def load(cls, path, system: MechanicalSystem | None = None) -> Mode:
        """Read a mode written by `save`, a mode of the model stored with it; `system`,
        if given, must be that model (else ValueError saying what differs)."""
        data = read_document(path, "mode")
        stored = stored_system(path, data.get("model"), system)
        return parse_record(path, "the mode", lambda: cls.from_dict(data, stored))

    def summary(self) -> str:
        return _summary(self)


def _complex(pairs) -> np.ndarray | None:
    """Complex numbers stored as [[re, im], ...] (None stays None)."""
    if pairs is None:
        return None
    array = np.asarray(pairs, dtype=float).reshape(-1, 2)
    return array[:, 0] + 1j * array[:, 1]


def _fmt(values):
    return "(" + ", ".join(f"{v:.10g}" for v in np.ravel(values)) + ")"


def _summary(mode: Mode) -> str:
    v = mode.verification
    lines = [
        f"{mode.system.name} mode {mode.mode} at E = {mode.energy:.8g} J ({mode.kind} problem)",
        f"  q0 = {_fmt(mode.q0)}",
        f"  q1 = {_fmt(mode.q1)}",
        f"  period T = {mode.period:.12g} s",
        f"  solver: {mode.solver.status}, {mode.solver.iterations} iterations, "
        f"{mode.solver.wall_time * 1e3:.1f} ms, constraint violation "
        f"{mode.solver.constraint_violation:.1e}",
        f"  verification ({v.method}, rtol = {v.rtol:g}): closure {v.closure_error:.2e}, "
        f"energy drift {v.energy_drift:.1e}, rest points {v.rest_points}, "
        f"potential gap {v.potential_gap:.3e} J",
        f"  symmetry |q1 - (2 qbar - q0)| = {v.symmetry_error:.2e}, "
        f"|q(T/4) - qbar| = {v.equilibrium_error:.2e}",
        f"  verified: {'yes' if mode.verified else 'NO'}",
    ]
    if mode.multipliers is not None:
        largest = float(np.max(np.abs(mode.multipliers)))
        lines.append(
            f"  {'stable' if mode.stable else 'UNSTABLE'}: largest Floquet multiplier "
            f"|mu| = {largest:.6g}"
        )
    if mode.path:
        how = ", ".join(f"{k} {v}" for k, v in mode.path.items() if k != "method")
        lines.append(f"  reached by {mode.path['method']}{f' ({how})' if how else ''}")
    if mode.on_family is False:
        lines.append(f"  NOT established as a member of family {mode.mode}")
    if mode.rosenberg_found is not None:
        lines.append(f"  mode through the equilibrium found: {mode.rosenberg_found}")
    if mode.polish_change is not None:
        lines.append(f"  brake point polished by shooting (change {mode.polish_change:.1e})")
    lines += [f"  problem: {text}" for text in mode.problems]
    return "\n".join(lines)


def decode(
    layout: BrakeLayout,
    w,
    *,
    system,
    mode: int,
    energy: float,
    equilibrium,
    params,
    solver,
    verification,
):
    """The `Mode` value of unknowns w in `layout`: q0, q1, period read from w, its
    `unknowns` in the mode problem's layout of the same (n, mesh, kind) (the energy
    appended where that holds it). energy (J above V(qbar)), equilibrium qbar (n,),
    params (n_params,), solver (SolverStats) and verification (`verify.Verification`,
    computed by the caller from `layout.q0(w)` and `layout.period(w)`) as given."""
    qbar = np.asarray(equilibrium, dtype=float)
    grids, durations, _ = layout.unpack(w)
    unknowns = brake_layout(layout.n, layout.mesh, layout.kind).pack(grids, durations, energy)
    return Mode(
        system=system,
        mode=mode,
        energy=float(energy),
        q0=layout.q0(w),
        q1=layout.q1(w, qbar),
        period=layout.period(w),
        equilibrium=qbar.copy(),
        params=np.asarray(params, dtype=float).copy(),
        kind=layout.kind,
        mesh=layout.mesh,
        unknowns=unknowns,
        solver=solver,
        verification=verification,
    )
