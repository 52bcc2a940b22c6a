"""One brake trajectory (a nonlinear normal mode) as a collocation problem.

At fixed energy the half- and quarter-period problems are square: they are solved by
Newton's method on the Jacobian condensed to (x0, T) (the collocation points eliminated
interval by interval), with chord steps while a Jacobian contracts; IPOPT solves them
where Newton fails and solves the two-phase problem, which has an objective.

A brake trajectory starts at rest at a brake point q0 and is at rest again at q1 half a
period later. Three transcriptions, each built once per (system, mesh) and reused for
every energy and parameter value (both are NLP parameters):

* ``half``: (q0, 0) -> (q1, 0) in the free time T/2, with V(q0) - V(qbar) = E;
* ``quarter`` (Rosenberg modes): (q0, 0) -> q(T/4) = qbar in the free time T/4, with the
  same energy condition; q1 = 2 qbar - q0 follows by symmetry. The quarter period uses
  half as many intervals as the mesh gives for a half period;
* ``through_equilibrium``: brake point -> qbar in t1, qbar -> brake point in t2, the
  energy free in a box around the requested one, minimising |q(t1) - qbar|^2 (zero for
  an isolated mode through the equilibrium on a non-symmetric system).
"""

from __future__ import annotations

import functools
import json
import math
import time
import warnings
from dataclasses import dataclass, field, replace

import casadi as cs
import numpy as np
import scipy.optimize

from . import stability
from .analysis import analyze
from .brake import (
    KINDS,
    BrakeLayout,
    brake_collocation,
    brake_equations,
    brake_layout,
    decode,
    seed,
)
from .calls import BufferedFunction
from .collocation import Mesh, Transfer, interpolate
from .errors import ModelError, SolveError
from .io import parse_record, read_document, stored_system, write_document
from .options import check_mesh, check_mode, positive
from .shooting import polish_brake_point
from .system import MechanicalSystem
from .verify import CLOSURE_TOL, ESCALATION, Verification, floquet_multipliers, verify_orbit

__all__ = [
    "KINDS",
    "Mode",
    "ModeProblem",
    "SolverStats",
    "mode_problem",
    "refine_mesh",
    "solve_mode",
]

FEASIBILITY_TOL = 1e-9  # largest constraint violation of an accepted solve
DEFAULT_MESH = Mesh()
IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-12,
    "ipopt.constr_viol_tol": 1e-11,
    "ipopt.acceptable_tol": 1e-9,
    "ipopt.acceptable_constr_viol_tol": 1e-10,
    "ipopt.acceptable_iter": 5,
    "ipopt.max_iter": 100,
}


def run_ipopt(solver, residual, w0, P, lbx, ubx):
    """Solve an NLP with equality constraints g = 0 by IPOPT; (w, SolverStats) with the
    constraint violation measured by `residual(w, P)`, not taken from IPOPT's status."""
    started = time.perf_counter()
    try:
        result = solver(x0=w0, p=P, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        stats = solver.stats()
        w = np.array(result["x"]).ravel()
        status, iterations = stats.get("return_status", "unknown"), stats.get("iter_count", 0)
    except RuntimeError as exc:  # evaluation errors inside IPOPT
        w, status, iterations = np.asarray(w0, dtype=float), f"error: {exc}", 0
    g = np.array(residual(w, P)).ravel()
    violation = float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else float("inf")
    return w, SolverStats(status, int(iterations), time.perf_counter() - started, violation)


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


# -- the NLP -----------------------------------------------------------------------------


@dataclass
class CondensedJacobian:
    """The fixed-energy Jacobian at one point, the collocation points eliminated: the
    knot transfer (Phi_k, Psi_k) and the (2n + 1) reduced matrix in (dx_0, dT) with
    the boundary rows (p(0), the end condition, the energy), and its determinant."""

    transfer: Transfer
    Phi: np.ndarray  # (N + 1, 2n, 2n)
    Psi: np.ndarray  # (N + 1, 2n)
    reduced: np.ndarray  # (2n + 1, 2n + 1)
    end_rows: slice
    sign: int
    log_determinant: float
    point: np.ndarray  # the w of the linearisation
    params: np.ndarray  # the NLP parameters P there
    energy_response: np.ndarray | None = None  # J^-1 e_E = dw/dE there, on first use


class ModeProblem:
    """The brake-trajectory NLP of one system, mesh and kind (see module docstring).

    NLP parameters P = (E, V(qbar), qbar (n), system params). The unknowns w are laid
    out by `layout` (`brake.BrakeLayout`: the collocation grid(s) X of shape (2n, size)
    column by column, then the duration(s), and for ``through_equilibrium`` the energy);
    the constraints are `brake.brake_equations`.
    """

    def __init__(self, system, mesh: Mesh, kind: str, solver_options=None):
        started = time.perf_counter()
        self.layout = BrakeLayout(system.n, mesh, kind)
        self.kind, self.mesh, self.n = kind, mesh, system.n
        self.collocation = brake_collocation(system, self.layout)
        n = system.n
        P = cs.MX.sym("P", 2 + n + system.n_params)
        energy, Vbar, qbar, theta = P[0], P[1], P[2 : 2 + n], P[2 + n :]
        variables = self.layout.symbols()
        fixed_energy = None if self.layout.energy_unknown else energy
        equations = brake_equations(
            system, self.collocation, variables, qbar, Vbar, theta, fixed_energy
        )
        w, g = variables.vector, equations.stacked()
        self.n_unknowns = w.numel()
        self._nlp = {"x": w, "p": P, "g": g, "f": equations.objective}
        self._options = {**IPOPT_OPTIONS, **(solver_options or {})}
        self._solver = None
        self.residual = cs.Function("residual", [w, P], [g])
        q, theta = system.symbols
        self._potential = BufferedFunction(
            cs.Function("potential", [q, theta], [system.V(q, theta), system.V_gradient(q, theta)])
        )
        self._jacobian = None  # the condensed Jacobian at the last Newton solution
        self.build_time = time.perf_counter() - started

    @property
    def solver(self):
        """The IPOPT solver, built on first use (Newton needs none; building takes 0.05 s
        on the double pendulum and 1.5 s on the 5-link pendulum at 20 intervals)."""
        if self._solver is None:
            started = time.perf_counter()
            self._solver = cs.nlpsol(f"brake_{self.kind}", "ipopt", self._nlp, self._options)
            self.build_time += time.perf_counter() - started
        return self._solver

    # -- packing ----------------------------------------------------------------------

    def pack(self, grids, durations, energy=None) -> np.ndarray:
        """Unknown vector from grids (each (2n, size)), durations and (two-phase) energy
        (`BrakeLayout.pack`)."""
        return self.layout.pack(grids, durations, energy)

    def unpack(self, w):
        """(grids, durations, energy or None) from an unknown vector (`BrakeLayout.unpack`)."""
        return self.layout.unpack(w)

    def duration_index(self) -> slice:
        """The slice of the unknowns holding the duration(s) (`BrakeLayout.durations`)."""
        return self.layout.durations

    # -- solving ----------------------------------------------------------------------

    def solve(self, w0, P, duration_bounds, energy_bounds=None):
        """Solve from w0 with the durations boxed; returns (w, SolverStats)."""
        lbx = np.full(self.n_unknowns, -np.inf)
        ubx = np.full(self.n_unknowns, np.inf)
        box = self.duration_index()
        lbx[box], ubx[box] = duration_bounds[0], duration_bounds[1]
        if self.kind == "through_equilibrium":
            lbx[-1], ubx[-1] = energy_bounds
        return run_ipopt(self.solver, self.residual, w0, P, lbx, ubx)

    # -- the square system at fixed energy: residual, sparse Jacobian, Newton -----------

    def _residual(self, w, P):
        """(g, collocation defects (N, d nx), continuity (N, nx)) of the fixed-energy
        system at w; g stacks them with p(0), the end condition and the energy."""
        n = self.n
        (X,), durations, _ = self.unpack(w)
        defects, continuity = self.collocation.residuals(X, durations[0], P[2 + n :])
        end = X[:n, -1] - P[2 : 2 + n] if self.kind == "quarter" else X[n:, -1]
        potential = self._potential(X[:n, 0], P[2 + n :])[0]
        energy = [potential[0] - P[1] - P[0]]
        g = np.concatenate([defects.ravel(), continuity.ravel(), X[n:, 0], end, energy])
        return g, defects, continuity

    def linearized(self, w, P) -> CondensedJacobian:
        """The fixed-energy Jacobian at w, condensed (`Collocation.condense`) to a (2n + 1)
        system in (dx_0, dT) with the boundary conditions."""
        n, nx = self.n, 2 * self.n
        (X,), durations, _ = self.unpack(w)
        theta = P[2 + n :]
        transfer = self.collocation.condense(self.collocation.linearize(X, durations[0], theta))
        Phi, Psi = transfer.accumulate()
        end_rows = slice(0, n) if self.kind == "quarter" else slice(n, nx)
        reduced = np.zeros((nx + 1, nx + 1))
        reduced[:n, n:nx] = np.eye(n)
        reduced[n:nx, :nx], reduced[n:nx, nx] = Phi[-1][end_rows], Psi[-1][end_rows]
        reduced[nx, :n] = self._potential(X[:n, 0], theta)[1]
        sign, log_determinant = np.linalg.slogdet(reduced)
        return CondensedJacobian(
            transfer,
            Phi,
            Psi,
            reduced,
            end_rows,
            int(sign),
            log_determinant,
            np.array(w),
            np.array(P),
        )

    def newton_step(self, jacobian: CondensedJacobian, z, P, arclength=None, tol=0.0):
        """(g at z, the step -J^-1 g with J = `jacobian`; None if J is singular or if
        max |g| <= tol already, where no step is needed).

        z is w, or (w, E) with `arclength` = (tangent, anchor): then the residual is taken
        at energy E (P with P[0] = E; `P` itself is not changed), g gains the row
        tangent . (z - anchor) and the step solves the bordered system [J, dg/dE; tangent]
        by the same condensation, with J^-1 dg/dE as a second solve.
        """
        if arclength is not None:
            P = np.r_[z[-1], P[1:]]
        g, defects, continuity = self._residual(z[: self.n_unknowns], P)
        if arclength is not None:
            tangent, anchor = arclength
            border = tangent @ (z - anchor)
            g_full = np.r_[g, border if jacobian.sign else np.inf]
        else:
            g_full = g
        if jacobian.sign == 0 or _max_abs(g_full) <= tol:
            return g_full, None
        step = self._condensed_solve(jacobian, defects, continuity, g[-(2 * self.n + 1) :])
        if arclength is None:
            return g, step
        response = self.energy_response(jacobian)
        energy_step = -(border + tangent[:-1] @ step) / (tangent[:-1] @ response + tangent[-1])
        return g_full, np.r_[step + response * energy_step, energy_step]

    def energy_response(self, jacobian: CondensedJacobian) -> np.ndarray:
        """J^-1 e_E (e_E the energy row, dg/dE = -e_E): dw/dE along the family where J is
        linearised at a solution; computed once per Jacobian."""
        if jacobian.energy_response is None:
            N, nx = jacobian.transfer.psi.shape
            boundary = np.zeros(nx + 1)
            boundary[-1] = -1.0
            defects = np.zeros((N, self.mesh.degree * nx))
            jacobian.energy_response = self._condensed_solve(
                jacobian, defects, np.zeros((N, nx)), boundary
            )
        return jacobian.energy_response

    def tangent(self, w, P) -> np.ndarray:
        """dw/dE at a solution w of the fixed-energy problem, on the Jacobian there: the
        one kept from the last converged Newton solve if that ended at w, else a fresh
        one, which is then kept (for the next solve's chord steps)."""
        if not self._kept_at(w, P):
            self._jacobian = self.linearized(w, P)
        return self.energy_response(self._jacobian)

    def _kept_at(self, w, P) -> bool:
        """Is the kept Jacobian linearised at exactly (w, P)?"""
        kept = self._jacobian
        return kept is not None and np.array_equal(kept.point, w) and np.array_equal(kept.params, P)

    def _condensed_solve(self, jacobian, defects, continuity, boundary):
        """-J^-1 g for g = (defects, continuity, boundary rows: p(0), end, energy)."""
        n, nx = self.n, 2 * self.n
        interior, R = jacobian.transfer.offsets(defects, continuity)
        right = -np.concatenate(
            [boundary[:n], boundary[n:nx] + R[-1][jacobian.end_rows], boundary[nx:]]
        )
        y = np.linalg.solve(jacobian.reduced, right)
        knots = np.einsum("kac,c->ka", jacobian.Phi, y[:nx]) + jacobian.Psi * y[nx] + R
        grid = self.collocation.grid_step(jacobian.transfer, knots, y[nx], interior)
        return self.pack([grid], [y[nx]])

    def newton(self, w0, P, duration_bounds, tol=1e-10, max_iter=10, arclength=None, reuse=False):
        """Newton's method on the square fixed-energy system; returns (w, SolverStats).

        Steps are solved by condensation (`linearized`, `newton_step`), and a Jacobian
        serves as long as it contracts: each step's residual must fall 4x below the last
        (2x for a step on a Jacobian linearised at its own start), else the step is
        retaken on a fresh Jacobian. With `reuse` the first Jacobian is the one kept from
        this problem's previous converged solve (continuation steps start close to it);
        the Jacobian at the solution is always fresh, its determinant sign goes into the
        stats and it is kept for the next `reuse`.
        With `arclength` = (tangent, anchor), both of size n_unknowns + 1 over (w, E), the
        energy P[0] becomes an unknown too and the row tangent . ((w, E) - anchor) = 0
        closes the system (pseudo-arclength, for passing folds in E), and the result is
        (w, E, stats).
        Stops when max |g| <= tol; fails (status says why) on a singular Jacobian, a
        duration leaving its box, a residual that stops decreasing, or after `max_iter`
        Jacobians or 3 `max_iter` steps.
        """
        started = time.perf_counter()
        z = np.asarray(w0, dtype=float).copy()
        P = np.asarray(P, dtype=float).copy()
        if arclength is not None:
            z = np.r_[z, P[0]]

        def linearize(z):  # at the energy of z under arclength
            return self.linearized(
                z[: self.n_unknowns], P if arclength is None else np.r_[z[-1], P[1:]]
            )

        solve = functools.partial(self.newton_step, P=P, arclength=arclength, tol=tol)
        box = self.duration_index()
        jacobian, fresh, factorisations, steps = self._jacobian if reuse else None, False, 0, 0
        if jacobian is None:
            jacobian, fresh, factorisations = linearize(z), True, 1
        g, step = solve(jacobian, z)
        error, status = _max_abs(g), "max_iter"
        while error > tol:
            if step is None:
                status = "singular Jacobian"
                break
            if factorisations > max_iter or steps >= 3 * max_iter or not np.isfinite(error):
                break
            trial = z + step
            if not duration_bounds[0] < trial[box][0] < duration_bounds[1]:
                status, error = "duration left its box", np.inf
                break
            trial_g, trial_step = solve(jacobian, trial)
            trial_error = _max_abs(trial_g)
            if trial_error <= (0.5 if fresh else 0.25) * error:
                z, g, step, error = trial, trial_g, trial_step, trial_error
                steps, fresh = steps + 1, False
                continue
            if fresh:
                status = "diverged"
                break
            jacobian, fresh = linearize(z), True  # the chord stalls: a full step from z
            factorisations += 1
            g, step = solve(jacobian, z)
        sign = None
        if error <= tol:
            status = "converged"
            self._jacobian = jacobian if fresh else linearize(z)
            sign = self._jacobian.sign
        stats = SolverStats(status, steps, time.perf_counter() - started, error, "newton", sign)
        if arclength is not None:
            return z[:-1], float(z[-1]), stats
        return z, stats

    def correct(self, w0, P, duration_bounds, method="auto"):
        """Solve from w0 by `method`: "newton" (the square system only), "ipopt", or "auto"
        (Newton, then IPOPT where Newton fails); returns (w, SolverStats)."""
        if method in ("newton", "auto") and self.kind != "through_equilibrium":
            w, stats = self.newton(w0, P, duration_bounds)
            if stats.feasible or method == "newton":
                return w, stats
        return self.solve(w0, P, duration_bounds)

    def half_period_transfer(self, w, P) -> np.ndarray:
        """(2n, 2n) d x(T/2) / d x(0) at fixed duration of the solution `w`: the product
        of the condensed interval blocks (the collocation's own variational equations, on
        the kept Jacobian if it is at (w, P)). For the quarter kind the half period
        follows from the quarter by the reversing symmetry K (q, p) -> (2 qbar - q, p),
        which fixes x(T/4): A(T/2) = K A(T/4)^-1 K A(T/4)."""
        if self.kind == "through_equilibrium":
            raise ValueError("the two-phase problem has no single transfer matrix.")
        jacobian = self._jacobian if self._kept_at(w, P) else self.linearized(w, P)
        transfer = jacobian.Phi[-1]
        if self.kind == "quarter":
            K = np.diag(np.r_[-np.ones(self.n), np.ones(self.n)])
            transfer = K @ np.linalg.solve(transfer, K @ transfer)
        return transfer

    def jacobian_sign(self, w, P) -> tuple[int, float]:
        """(sign, log |det|) of the condensed fixed-energy Jacobian (`linearized`, or the
        kept one if it is at (w, P)): a sign change along a family marks a branch point (a
        Floquet multiplier through +1) or a fold. As the mesh is refined it tends to the
        determinant of the shooting Jacobian in (q0, p0, T/2); on a coarse mesh the
        unresolved fast modes can still flip it, hence the shooting check in
        continuation."""
        jacobian = self._jacobian if self._kept_at(w, P) else self.linearized(w, P)
        return jacobian.sign, jacobian.log_determinant

    # -- guesses ----------------------------------------------------------------------

    def seed(self, state, period, qbar, energy):
        """Unknowns sampled from a periodic brake motion `state(t) -> (q, p)` of `period`
        (`brake.seed`)."""
        return seed(self.layout, state, period, qbar, energy)

    def nlp_params(self, energy, Vbar, qbar, params) -> np.ndarray:
        return np.r_[float(energy), float(Vbar), np.asarray(qbar, dtype=float), params]


def mode_problem(system, mesh: Mesh | None = None, kind: str = "half", solver_options=None):
    """The `ModeProblem` of this system, mesh and kind, built on first use and cached."""
    mesh = mesh or DEFAULT_MESH
    options = json.dumps(solver_options, sort_keys=True) if solver_options else ""
    key = ("mode_problem", kind, mesh, options)
    return system.cached(__name__, key, lambda: ModeProblem(system, mesh, kind, solver_options))


# -- the result --------------------------------------------------------------------------


@dataclass
class Mode:
    """A brake trajectory of `mode` at `energy` (J above the equilibrium).

    q0, q1 : (n,) brake points at t = 0 and t = T/2; period T (s);
    t (K,), q (K, n), p (K, n): the half period [0, T/2] on the collocation grid;
    `sample(times)` evaluates the collocation polynomial anywhere (periodic extension);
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
    kind: str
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
        if self.kind == "quarter":
            t = np.r_[t, self.period / 2 - t[-2::-1]]
            mirrored = np.vstack([2 * self.equilibrium[:, None] - X[:n, -2::-1], X[n:, -2::-1]])
            X = np.hstack([X, mirrored])
        return t, X[:n].T.copy(), X[n:].T.copy()

    def sample(self, times, velocities: bool = False):
        """(q, p) at any `times` (s), each of shape (len(times), n); periodic in T.

        With `velocities=True`, (q, qdot, p): also the joint velocities qdot = M(q)^-1 p
        (rad/s or m/s), M evaluated numerically at every sample with the mode's
        parameters.
        """
        times = np.atleast_1d(np.asarray(times, dtype=float)) % self.period
        half = self.period / 2
        forward = times <= half
        s = np.where(forward, times, self.period - times)  # x(T - s) = (q(s), -p(s))
        q, p = self._half_period_state(s)
        p[~forward] *= -1
        if not velocities:
            return q, p
        params = np.asarray(self.params, dtype=float)
        qdot = np.array(
            [
                np.linalg.solve(np.array(self.system.M(qk, params)), pk)
                for qk, pk in zip(q, p, strict=True)
            ]
        ).reshape(q.shape)
        return q, qdot, p

    def _half_period_state(self, s):
        n, mesh = self.n, self.layout.phase_mesh
        if self.kind == "quarter":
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
        v = self.verification
        lines = [
            f"{self.system.name} mode {self.mode} at E = {self.energy:.8g} J ({self.kind} problem)",
            f"  q0 = {_fmt(self.q0)}",
            f"  q1 = {_fmt(self.q1)}",
            f"  period T = {self.period:.12g} s",
            f"  solver: {self.solver.status}, {self.solver.iterations} iterations, "
            f"{self.solver.wall_time * 1e3:.1f} ms, constraint violation "
            f"{self.solver.constraint_violation:.1e}",
            f"  verification ({v.method}, rtol = {v.rtol:g}): closure {v.closure_error:.2e}, "
            f"energy drift {v.energy_drift:.1e}, rest points {v.rest_points}, "
            f"potential gap {v.potential_gap:.3e} J",
            f"  symmetry |q1 - (2 qbar - q0)| = {v.symmetry_error:.2e}, "
            f"|q(T/4) - qbar| = {v.equilibrium_error:.2e}",
            f"  verified: {'yes' if self.verified else 'NO'}",
        ]
        if self.multipliers is not None:
            largest = float(np.max(np.abs(self.multipliers)))
            lines.append(
                f"  {'stable' if self.stable else 'UNSTABLE'}: largest Floquet multiplier "
                f"|mu| = {largest:.6g}"
            )
        if self.path:
            how = ", ".join(f"{k} {v}" for k, v in self.path.items() if k != "method")
            lines.append(f"  reached by {self.path['method']}{f' ({how})' if how else ''}")
        if self.on_family is False:
            lines.append(f"  NOT established as a member of family {self.mode}")
        if self.rosenberg_found is not None:
            lines.append(f"  mode through the equilibrium found: {self.rosenberg_found}")
        if self.polish_change is not None:
            lines.append(f"  brake point polished by shooting (change {self.polish_change:.1e})")
        lines += [f"  problem: {text}" for text in self.problems]
        return "\n".join(lines)


# -- solve_mode --------------------------------------------------------------------------


def solve_mode(
    system,
    mode: int = 1,
    energy: float | None = None,
    rosenberg: bool = False,
    mesh: Mesh | None = None,
    guess: Mode | None = None,
    solver_options: dict | None = None,
    method: str = "auto",
) -> Mode:
    """The brake trajectory of linear mode `mode` (1 = lowest) at `energy` J above qbar.

    Parameters
    ----------
    system : MechanicalSystem (its current parameter values are used)
    mode : int, 1..n
    energy : float > 0, J above the equilibrium energy
    rosenberg : solve the quarter-period problem q(T/4) = qbar (Rosenberg modes). On a
        system where Rosenberg manifolds are not predicted this warns and looks for an
        isolated mode through qbar with the energy free near `energy`; the result's
        `rosenberg_found` says whether one was found.
    mesh : Mesh; by default `Mesh()` (10 Legendre intervals of degree 6 per half period),
        doubled up to 256 intervals while the independent closure exceeds 1e-8 (a mesh
        given here is used as it is)
    guess : a Mode to start from (e.g. at a neighbouring energy); default the linear mode
        with amplitude from the energy and T/2 = pi / w
    solver_options : IPOPT/CasADi options merged over the defaults
    method : "auto" (default): without a guess, arrive by continuation from the linear
        limit (`trace_family` with large steps and all its guards; the path is cached per
        system and mode, so repeated calls are cheap), so that the result is the member
        of Eigenmanifold `mode` at `energy`; with a guess, solve from it. "direct": the
        cold solve from the linear mode (or the guess) alone; its membership of the
        family is established only near the linear limit (`Mode.on_family`).
        "continuation": always by continuation.

    Guards against known traps (each reported in `Mode.problems`, or raised):
    * *zero or negative duration*: T/2 = 0 with any q0 on the energy level satisfies all
      constraints, T/2 < 0 gives the mirrored orbit; the duration is boxed in
      [0.5, 1.9] x the predicted one and a solution on the box edge is rejected;
    * *orbit traversed several times*: the box stays below 2x the prediction, and an
      interior near-zero of |p| on the collocation grid is reported;
    * *another mode or branch*: the brake point's modal content is compared with the
      guess (dominant linear mode, cosine similarity);
    * *sliding to the equilibrium*: the energy equation keeps q0 off qbar; the two-phase
      problem boxes the energy in [0.5, 1.5] E;
    * *failed solve*: Newton on the square system runs first and IPOPT (with the box)
      where Newton fails; a constraint violation above 1e-9 raises `SolveError`; the
      solver's status is reported, not trusted.

    Returns a `Mode` whose `verification` is an independent integration (`verify_orbit`),
    with its Floquet `multipliers`, `path` (how it was reached) and `on_family`: False
    (with a warning) where its membership of the family could not be established.
    Raises SolveError where the family does not reach `energy` (its stop says why).
    """
    mode, energy = _check_request(system, mode, energy, mesh)
    if method not in ("auto", "direct", "continuation"):
        raise ValueError(f'method must be "auto", "direct" or "continuation", got {method!r}.')
    report = analyze(system)
    _warn_if_resonant(report, mode)
    through_equilibrium = rosenberg and not report.rosenberg_predicted
    if method == "continuation" or (method == "auto" and guess is None and not through_equilibrium):
        from .continuation import mode_by_continuation  # continuation builds on this module

        return mode_by_continuation(system, mode, energy, rosenberg, mesh)
    result = _solve_direct(system, report, mode, energy, rosenberg, mesh, guess, solver_options)
    result = replace(result, multipliers=multipliers_of(system, report, result))
    return _with_membership(report, result, guess)


def _solve_direct(system, report, mode, energy, rosenberg, mesh, guess, solver_options) -> Mode:
    """The cold solve from the linear mode, or from `guess` (see `solve_mode`)."""
    adaptive, mesh = mesh is None, mesh or DEFAULT_MESH
    if rosenberg and not report.rosenberg_predicted:
        warnings.warn(
            f"{system.name}: Rosenberg manifolds are not predicted ({report.rosenberg_reason}); "
            f"looking for an isolated mode through the equilibrium near E = {energy:g} J.",
            stacklevel=2,
        )
        base = solve_mode(
            system, mode, energy, False, None if adaptive else mesh, guess, solver_options
        )
        found = _solve_through_equilibrium(system, report, base, base.mesh, solver_options)
        return replace(found, on_family=base.on_family, path={**base.path, "then": "two-phase"})
    kind = "quarter" if rosenberg else "half"
    problem = mode_problem(system, mesh, kind, solver_options)
    state, period = _seed_motion(system, report, mode, energy, guess)
    w0 = problem.seed(state, period, report.equilibrium, energy)
    bounds = _duration_box(w0[problem.duration_index()][0])
    result = solve_and_check(system, report, problem, mode, energy, w0, bounds, guess)
    path = {"method": "direct", "guess_energy": None if guess is None else guess.energy}
    result = replace(result, path=path)
    return refine_mesh(system, report, result, solver_options) if adaptive else result


def multipliers_of(system, report, mode: Mode) -> np.ndarray:
    """(2n,) complex Floquet multipliers of `mode`: from the collocation's own half-period
    transfer matrix (`stability`), or, for the two-phase kind, by integrating the
    variational equations."""
    if mode.kind == "through_equilibrium":
        return stability.ordered(floquet_multipliers(system, mode.q0, mode.period, mode.params))
    problem = mode_problem(system, mode.mesh, mode.kind)
    P = problem.nlp_params(mode.energy, report.equilibrium_energy, report.equilibrium, mode.params)
    return stability.multipliers_of_transfer(problem.half_period_transfer(mode.unknowns, P))


NEAR_LINEAR = 0.01  # |T / T_linear - 1| within which a cold solve is taken as on its family


def _with_membership(report, result: Mode, guess: Mode | None) -> Mode:
    """`result` with `on_family` set: from a guess, the guess's membership where the
    guards passed; cold, only near the linear limit (period within NEAR_LINEAR of the
    linear one and the brake point dominated by the linear mode). A warning where the
    membership is not established."""
    if guess is not None:
        on_family = bool(guess.on_family) and not result.problems
    else:
        linear = report.linear_periods[result.mode - 1]
        near = abs(result.period / linear - 1) <= NEAR_LINEAR
        on_family = near and not result.problems
    if not on_family:
        warnings.warn(
            f"{result.system.name} mode {result.mode} at E = {result.energy:g} J: the orbit "
            "found is not established as a member of this Eigenmanifold (a direct solve far "
            "from the linear limit can land on another family); use method='auto' (by "
            "continuation) or trace_family.",
            stacklevel=3,
        )
    return replace(result, on_family=on_family)


MAX_INTERVALS = 256


def refine_mesh(system, report, result: Mode, solver_options=None, max_intervals=MAX_INTERVALS):
    """Make `result` verify when its independent closure exceeds CLOSURE_TOL.

    First re-solve on meshes with twice the intervals while that divides the closure by
    at least 2 (the error was the discretisation's); a finer mesh that does not help is
    dropped. Then check with CVODES at tighter tolerances (the first rungs of
    `verify.ESCALATION`): on unstable orbits the check's own error is amplified by the
    Floquet multipliers. Where the closure still fails, the segment test decides
    (`polish_by_shooting(..., segments=True)`: K segments from the collocation, polished by multiple
    shooting; well conditioned however unstable the orbit); where it fails, the mesh is
    refined again (twice the intervals, at most `max_intervals`) while that brings the
    collocation closer to the polished orbit. Only where the segment test fails on the
    finest mesh too: polish the brake point by single shooting and run the whole ladder
    of integrators (the Verification then keeps the segment figures, and the closure
    decides).
    """
    if result.kind == "through_equilibrium":
        return result

    def resolved(result, intervals):  # `result` re-solved on a finer mesh, or None
        problem = mode_problem(
            system, result.mesh.with_intervals(intervals), result.kind, solver_options
        )
        w0 = problem.seed(result.sample, result.period, report.equilibrium, result.energy)
        P = problem.nlp_params(
            result.energy, report.equilibrium_energy, report.equilibrium, system.param_vector()
        )
        w, stats = problem.correct(w0, P, _duration_box(w0[problem.duration_index()][0], 0.9, 1.1))
        if not stats.feasible:
            return None
        finer = build_mode(system, report, problem, result.mode, w, P, stats)
        finer.problems = list(result.problems)
        return finer

    while (
        result.verification.closure_error > CLOSURE_TOL
        and 2 * result.mesh.intervals <= max_intervals
    ):
        finer = resolved(result, 2 * result.mesh.intervals)
        if finer is None:
            break
        ratio = finer.verification.closure_error / result.verification.closure_error
        if ratio >= 1.0:
            break  # no better on the finer mesh: keep the coarse one
        result = finer
        if ratio > 0.5:
            break  # better, but not by the discretisation's factor: stop refining
    for method, tol in ESCALATION[1:]:  # maybe the check was short: tighter CVODES is cheap
        if method != "cvodes" or result.verification.closure_error <= CLOSURE_TOL:
            break
        check = verify_orbit(
            system, result.q0, result.period, report.equilibrium, result.params, tol, tol, method
        )
        result = replace(result, verification=check)
    if result.verification.closure_error <= CLOSURE_TOL:
        return result
    by_segments = polish_by_shooting(system, report, result, segments=True)
    # the closure cannot tell the discretisation's error here; the polish distance can
    while not by_segments.verified and result.mesh.intervals < max_intervals:
        finer = resolved(result, min(2 * result.mesh.intervals, max_intervals))
        if finer is None:
            break
        if finer.verification.closure_error <= CLOSURE_TOL:
            return finer
        again = polish_by_shooting(system, report, finer, segments=True)
        distance = again.verification.polish_distance
        before = by_segments.verification.polish_distance
        if distance is None or (before is not None and distance >= before):
            break  # no closer on the finer mesh: keep the coarse one
        result, by_segments = finer, again
    if by_segments.verified:
        return by_segments
    result = polish_by_shooting(system, report, result)
    if result.verification.closure_error > CLOSURE_TOL:
        result = replace(
            result,
            verification=verify_orbit(
                system, result.q0, result.period, report.equilibrium, result.params, method="auto"
            ),
        )
    if result.verified:
        return result
    closure = result.verification  # failed both: the segment figures, the best closure
    return replace(
        result,
        verification=replace(
            by_segments.verification,
            closure_error=closure.closure_error,
            method=closure.method,
            rtol=closure.rtol,
            atol=closure.atol,
        ),
    )


def polish_by_shooting(system, report, result: Mode, segments: bool = False) -> Mode:
    """`result` with q0, q1 and T from Newton by shooting, re-verified.

    By single shooting (default): verified by the full-period closure, by CVODES first,
    then, if the closure still fails, by DOP853 at its tightest tolerance (slower, and on
    orbits with multipliers of 1e3-1e4 the difference between verifying and not).
    `result` itself if the polish fails or verifies worse.

    With `segments`: the segment test (`verify.segment_check` on `result.sample`, K from
    the largest Floquet multiplier, polished by multiple shooting); the Verification is
    the segment test's (decided_by "segments", with `result`'s full-period closure), and
    q0, q1, T are the polished ones where the polish converged.

    Either way the collocation trajectory (`unknowns`, hence `sample`) is kept.
    """
    if segments:
        from .verify import segment_check  # (module imports are shared with other edits)

        check = segment_check(
            system,
            result.sample,
            result.period,
            report.equilibrium,
            result.energy,
            result.params,
            kind=result.kind,
            closure=result.verification,
        )
        if check.polished is None:
            return replace(result, verification=check.verification)
        correction = float(
            np.max(np.abs(np.r_[check.q0 - result.q0, (check.period - result.period) / 2]))
        )
        return replace(
            result,
            q0=check.q0,
            q1=check.q1,
            period=check.period,
            verification=check.verification,
            polish_change=correction,
        )
    best = result
    for method in ("cvodes", "dop853"):
        outcome = polish_brake_point(
            system,
            best.q0,
            best.period / 2,
            best.energy,
            report.equilibrium,
            report.equilibrium_energy,
            best.params,
            quarter=best.kind == "quarter",
            method=method,
        )
        if outcome is not None:
            q0, q1, half_period, _ = outcome
            verification = verify_orbit(
                system, q0, 2 * half_period, report.equilibrium, best.params, method="auto"
            )
            if verification.closure_error < best.verification.closure_error:
                correction = float(
                    np.max(np.abs(np.r_[q0 - result.q0, half_period - result.period / 2]))
                )
                best = replace(
                    best,
                    q0=q0,
                    q1=q1,
                    period=2 * half_period,
                    verification=verification,
                    polish_change=correction,
                )
        if best.verification.closure_error <= CLOSURE_TOL:
            break
    return best


def solve_and_check(
    system, report, problem, mode, energy, w0, bounds, guess=None, energy_bounds=None
):
    """Solve (Newton on the square problems, IPOPT where it fails and for the two-phase
    one), build the Mode, run the guards and the verification."""
    params = system.param_vector()
    P = problem.nlp_params(energy, report.equilibrium_energy, report.equilibrium, params)
    if problem.kind == "through_equilibrium":
        w, stats = problem.solve(w0, P, bounds, energy_bounds)
    else:
        w, stats = problem.correct(w0, P, bounds)
    if not stats.feasible:
        raise SolveError(
            f"{system.name} mode {mode}: no brake trajectory found at E = {energy:g} J "
            f"({stats.method}: {stats.status}, {stats.iterations} iterations, constraint violation "
            f"{stats.constraint_violation:.1e}). The energy may be beyond what this family "
            "reaches (a separatrix or a fold), or the guess too far: try a smaller energy, a "
            "guess from a neighbouring energy, or trace_family to see how far the family goes."
        )
    result = build_mode(system, report, problem, mode, w, P, stats)
    result.problems += _guard_problems(report, problem, result, w, bounds, guess)
    return result


def build_mode(system, report, problem, mode, w, P, stats) -> Mode:
    """The `Mode` value of an NLP solution `w` (with its independent verification)."""
    grids, _durations, free_energy = problem.unpack(w)
    n = system.n
    energy = float(P[0]) if free_energy is None else free_energy
    qbar = report.equilibrium
    q0, period = problem.layout.q0(w), problem.layout.period(w)
    params = np.asarray(P[2 + n :])
    check_inertia(system, np.hstack([X[:n] for X in grids]).T, params, mode, energy)
    verification = verify_orbit(system, q0, period, qbar, params)
    decoded = decode(
        problem.layout,
        w,
        system=system,
        mode=mode,
        energy=energy,
        equilibrium=qbar,
        params=params,
        solver=stats,
        verification=verification,
    )
    return replace(decoded, problems=limit_problems(system, decoded.q0, decoded.q1))


def limit_problems(system, q0, q1) -> list[str]:
    """Where the brake points leave the coordinates' limits (`MechanicalSystem.limits`,
    e.g. a URDF's joint limits): the orbit reaches at least that far."""
    problems = []
    for name, point in (("q0", q0), ("q1", q1)):
        low, high = system.limits[:, 0], system.limits[:, 1]
        outside = np.flatnonzero((point < low) | (point > high))
        if outside.size:
            joints = ", ".join(
                f"{system.coordinates[i]} = {point[i]:.4g} (limits {low[i]:.4g} .. {high[i]:.4g})"
                for i in outside
            )
            problems.append(f"brake point {name} leaves the joint limits: {joints}")
    return problems


def check_inertia(system, configurations, params, mode: int, energy: float) -> None:
    """ModelError unless M(q) is positive definite at every row of `configurations`
    ((K, n), on an orbit): where it is singular the equations of motion break down."""
    count, n = len(configurations), system.n

    def build():
        return BufferedFunction(system.M.map("M", "serial", count, [1], []))

    stacked = np.asarray(system.cached(__name__, ("M_map", count), build)(configurations.T, params))
    matrices = np.transpose(stacked.reshape(n, count, n), (1, 0, 2))  # (K, n, n)
    smallest = np.linalg.eigvalsh(0.5 * (matrices + np.transpose(matrices, (0, 2, 1))))[:, 0]
    worst = int(np.argmin(smallest))
    if not smallest[worst] > 0:
        raise ModelError(
            f"{system.name}: M(q) is singular or not positive definite on the orbit of "
            f"mode {mode} at E = {energy:.6g} J, at q = {_fmt(configurations[worst])} "
            f"(smallest eigenvalue {smallest[worst]:.3g}): the equations of motion break "
            "down there. Check M, or stay at lower energies."
        )


def _check_request(system, mode, energy, mesh):
    """(mode, energy) checked; lsm_ocp's TypeError or ValueError for a bad argument."""
    if not isinstance(system, MechanicalSystem):
        raise TypeError(f"system must be a lsm_ocp.MechanicalSystem, got {type(system).__name__}.")
    if mesh is not None:
        check_mesh(mesh)
    return check_mode(mode, system), positive("energy", energy, "J above the equilibrium")


def _warn_if_resonant(report, mode):
    if not report.non_resonant[mode - 1]:
        ratios = report.frequency_ratios[mode - 1]
        warnings.warn(
            f"{report.system_info['name']}: mode {mode} is resonant (frequency ratios "
            f"{np.round(ratios, 4)}, "
            f"margin {report.resonance_margins[mode - 1]:.2e}); the Lyapunov subcenter theorem "
            "does not guarantee a unique family, and the solve may land on another family.",
            stacklevel=3,
        )


def linear_motion(system, report, mode, energy):
    """(state(t) -> (q, p), period) of the linear mode, its amplitude set by the energy.

    The amplitude a solves V(qbar + a v) - V(qbar) = E along the mode shape v where that
    has a root below 3 times the linear estimate sqrt(2 E) / w, else the linear estimate.
    """
    qbar, params = report.equilibrium, system.param_vector()
    shape, omega = report.mode_shapes[:, mode - 1], report.omega[mode - 1]
    Vbar = report.equilibrium_energy
    linear = math.sqrt(2 * energy) / omega

    def rise(a):
        return float(system.V(qbar + a * shape, params)) - Vbar - energy

    amplitude = linear
    if rise(3 * linear) > 0:
        amplitude = scipy.optimize.brentq(rise, 0.0, 3 * linear, xtol=1e-14)
    M = np.array(system.M(qbar, params))

    def state(t):
        t = np.asarray(t, dtype=float)[:, None]
        q = qbar + amplitude * np.cos(omega * t) * shape
        p = -amplitude * omega * np.sin(omega * t) * (M @ shape)
        return q, p

    return state, 2 * np.pi / omega


def _seed_motion(system, report, mode, energy, guess):
    if guess is None:
        return linear_motion(system, report, mode, energy)
    if not isinstance(guess, Mode):
        raise ValueError(f"guess must be a Mode, got {type(guess).__name__}.")
    return guess.sample, guess.period


def _duration_box(predicted, low=0.5, high=1.9):
    return (low * predicted, high * predicted)


def modal_coordinates(report, q):
    """Coefficients of q - qbar in the M(qbar)-normalised mode shapes, (n,)."""
    return np.linalg.solve(report.mode_shapes, np.asarray(q) - report.equilibrium)


def interior_rests(mode: Mode, tol=1e-6) -> int:
    """Near-zeros of the kinetic energy strictly inside (0, T/2) on the collocation grid."""
    t, _q, p = mode.t, mode.q, mode.p
    speed = np.sum(p**2, axis=1)
    scale = np.max(speed)
    inner = speed[1:-1]
    minima = (inner <= speed[:-2]) & (inner <= speed[2:]) & (inner < tol * scale)
    edge = max(2, len(t) // 50)
    minima[: edge - 1] = False
    minima[-(edge - 1) :] = False
    return int(np.sum(minima))


def _guard_problems(report, problem, result, w, bounds, guess):
    problems = []
    durations = w[problem.duration_index()]
    if np.any(np.isclose(durations, bounds[0], rtol=1e-6)) or np.any(
        np.isclose(durations, bounds[1], rtol=1e-6)
    ):
        problems.append(
            f"the duration reached its box [{bounds[0]:.4g}, {bounds[1]:.4g}] s: a spurious "
            "solution (zero or multiple traversal); try a guess closer to the expected period"
        )
    extra = interior_rests(result)
    if extra:
        problems.append(
            f"|p| nearly vanishes {extra} time(s) inside the half period: the orbit found "
            f"is traversed {extra + 1} times or is not a brake trajectory of this family"
        )
    found = modal_coordinates(report, result.q0)
    if guess is None:
        dominant = int(np.argmax(np.abs(found))) + 1
        if dominant != result.mode:
            problems.append(
                f"the brake point is dominated by linear mode {dominant}, not {result.mode}: "
                "the solve may have landed on another family; trace the family from low energy"
            )
    else:
        expected = modal_coordinates(report, guess.q0)
        similarity = abs(found @ expected) / (np.linalg.norm(found) * np.linalg.norm(expected))
        if similarity < 0.9:
            problems.append(
                f"the brake point's modal content differs from the guess (cosine {similarity:.3f})"
                ": possibly another branch"
            )
    return problems


def _solve_through_equilibrium(system, report, base, mesh, solver_options):
    """Isolated mode through qbar near `base.energy` (two-phase problem, energy free)."""
    problem = mode_problem(system, mesh, "through_equilibrium", solver_options)
    w0 = problem.seed(base.sample, base.period, report.equilibrium, base.energy)
    _grids, durations, _ = problem.unpack(w0)
    total = float(np.sum(durations))
    bounds = (0.02 * total, 0.98 * total)
    energy_bounds = (0.5 * base.energy, 1.5 * base.energy)
    try:
        result = solve_and_check(
            system, report, problem, base.mode, base.energy, w0, bounds, base, energy_bounds
        )
    except SolveError:
        problems = [*base.problems, "no mode through the equilibrium found near this energy"]
        return replace(base, rosenberg_found=False, problems=problems)
    miss = float(np.linalg.norm(result.segments[0][1][: system.n, -1] - report.equilibrium))
    on_edge = np.isclose(result.energy, energy_bounds, rtol=1e-6).any()
    result.rosenberg_found = bool(miss <= 1e-8 and not on_edge and result.verified)
    if not result.rosenberg_found:
        found = (
            f"no mode through the equilibrium found near this energy (closest approach "
            f"{miss:.2e}{', energy at the edge of its box' if on_edge else ''}); for n > 2 such "
            "modes are generically absent"
        )
        return replace(base, rosenberg_found=False, problems=[*base.problems, found])
    return result


def _complex(pairs) -> np.ndarray | None:
    """Complex numbers stored as [[re, im], ...] (None stays None)."""
    if pairs is None:
        return None
    array = np.asarray(pairs, dtype=float).reshape(-1, 2)
    return array[:, 0] + 1j * array[:, 1]


def _max_abs(g) -> float:
    return float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else np.inf


def _fmt(values):
    return "(" + ", ".join(f"{v:.10g}" for v in np.ravel(values)) + ")"
