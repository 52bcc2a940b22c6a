"""The brake-trajectory problem of one system, mesh and kind, and how it is solved.

At fixed energy the half- and quarter-period problems are square: they are solved by
Newton's method on the Jacobian condensed to (x0, T) (the collocation points eliminated
interval by interval, `CondensedJacobian`), with chord steps while a Jacobian contracts;
IPOPT solves them where Newton fails and solves the two-phase problem, which has an
objective.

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
import time
from dataclasses import dataclass, field

import casadi as cs
import numpy as np

from ..numerics.calls import BufferedFunction
from ..numerics.collocation import Collocation, Linearization, Mesh, Transfer
from .brake import BrakeKind, BrakeLayout, brake_collocation, brake_equations, seed
from .mode import SolverStats

__all__ = [
    "DEFAULT_MESH",
    "IPOPT_OPTIONS",
    "CondensedJacobian",
    "ModeProblem",
    "NewtonResult",
    "NlpParameters",
    "duration_box",
    "mode_problem",
    "run_ipopt",
]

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


# -- the NLP -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NlpParameters:
    """The NLP parameters of a mode problem (a value): the energy E (J above V(qbar)), the
    reference potential V(qbar) (J), the equilibrium qbar (n,) and the system's
    parameters (n_params,). `vector()` is CasADi's parameter vector P = (E, V(qbar),
    qbar, params), built once; `np.asarray(value)` gives it too. Equal values have equal
    vectors."""

    energy: float
    reference_potential: float
    equilibrium: np.ndarray
    params: np.ndarray
    _vector: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        energy, reference = float(self.energy), float(self.reference_potential)
        equilibrium = np.array(self.equilibrium, dtype=float).ravel()
        params = np.array(self.params, dtype=float).ravel()
        vector = np.concatenate(([energy, reference], equilibrium, params))
        for array in (equilibrium, params, vector):
            array.flags.writeable = False
        set_ = object.__setattr__
        set_(self, "energy", energy)
        set_(self, "reference_potential", reference)
        set_(self, "equilibrium", equilibrium)
        set_(self, "params", params)
        set_(self, "_vector", vector)

    @classmethod
    def from_vector(cls, P, n: int) -> NlpParameters:
        """The value of a parameter vector P = (E, V(qbar), qbar (n), params)."""
        P = np.asarray(P, dtype=float).ravel()
        return cls(P[0], P[1], P[2 : 2 + n], P[2 + n :])

    @staticmethod
    def symbols(n: int, n_params: int):
        """(P, (E, V(qbar), qbar, params)): a CasADi MX symbol P of the vector's size and
        its parts, in the order of `vector`."""
        P = cs.MX.sym("P", 2 + n + n_params)
        return P, (P[0], P[1], P[2 : 2 + n], P[2 + n :])

    def vector(self) -> np.ndarray:
        """P = (E, V(qbar), qbar, params), read-only."""
        return self._vector

    def with_energy(self, energy: float) -> NlpParameters:
        """The same parameters at another energy (J above V(qbar))."""
        return NlpParameters(energy, self.reference_potential, self.equilibrium, self.params)

    def __array__(self, dtype=None, copy=None):
        return self._vector if dtype is None else self._vector.astype(dtype)

    def __eq__(self, other) -> bool:
        if not isinstance(other, NlpParameters):
            return NotImplemented
        return np.array_equal(self._vector, other._vector)

    __hash__ = None


@dataclass(frozen=True)
class NewtonResult:
    """What `ModeProblem.newton` ends with: the unknowns w (n_unknowns,), the energy (J
    above V(qbar): the given one at fixed energy, the solved one under arclength) and the
    `SolverStats` (converged or why not)."""

    unknowns: np.ndarray
    energy: float
    stats: SolverStats


@dataclass
class CondensedJacobian:
    """The fixed-energy Jacobian J at one point, the collocation points eliminated: the
    knot transfer (Phi_k, Psi_k) and the (2n + 1) reduced matrix in (dx_0, dT) with
    the boundary rows (p(0), the end condition, the energy), and its determinant; with
    the `collocation` and `layout` it was built on, it solves Newton's equations, and
    the systems bordered by the energy column dg/dE = -e_E and one row (`bordered`)."""

    linearization: Linearization
    transfer: Transfer
    Phi: np.ndarray  # (N + 1, 2n, 2n)
    Psi: np.ndarray  # (N + 1, 2n)
    reduced: np.ndarray  # (2n + 1, 2n + 1)
    end_rows: slice
    sign: int
    log_determinant: float
    point: np.ndarray  # the w of the linearisation
    params: np.ndarray  # the system's parameters there (J depends on E, V(qbar), qbar not)
    collocation: Collocation
    layout: BrakeLayout

    def solve(self, defects, continuity, boundary) -> np.ndarray:
        """-J^-1 g for g = (defects, continuity, boundary rows: p(0), end, energy)."""
        nx = self.Psi.shape[1]
        n = nx // 2
        interior, R = self.transfer.offsets(defects, continuity)
        right = -np.concatenate(
            [boundary[:n], boundary[n:nx] + R[-1][self.end_rows], boundary[nx:]]
        )
        y = np.linalg.solve(self.reduced, right)
        knots = np.einsum("kac,c->ka", self.Phi, y[:nx]) + self.Psi * y[nx] + R
        grid = self.collocation.grid_step(self.transfer, knots, y[nx], interior)
        return self.layout.pack([grid], [y[nx]])

    @functools.cached_property
    def energy_response(self) -> np.ndarray:
        """J^-1 e_E (e_E the energy row, dg/dE = -e_E): dw/dE along the family where J is
        linearised at a solution; computed on first use."""
        N, nx = self.transfer.psi.shape
        boundary = np.zeros(nx + 1)
        boundary[-1] = -1.0
        defects = np.zeros((N, self.collocation.mesh.degree * nx))
        return self.solve(defects, np.zeros((N, nx)), boundary)

    def product(self, v) -> np.ndarray:
        """A v (n_unknowns,) for A = [J, dg/dE] and v = (dw, dE) (n_unknowns + 1,)."""
        nx = self.Psi.shape[1]
        n = nx // 2
        (V,), durations, _ = self.layout.unpack(v[:-1])
        defects, continuity = self.collocation.product(self.linearization, V, durations[0])
        energy = self.reduced[nx, :n] @ V[:n, 0] - v[-1]
        rows = [defects.ravel(), continuity.ravel(), V[n:, 0], V[self.end_rows, -1], [energy]]
        return np.concatenate(rows)

    def bordered(self, right, border) -> np.ndarray:
        """y (n_unknowns + 1,) solving [A; border] y = right, A = [J, dg/dE]: by the
        condensation, y = (J^-1 r + e J^-1 e_E, e) for right = (r, s)."""
        N, nx = self.transfer.psi.shape
        split = np.cumsum([N * self.collocation.mesh.degree * nx, N * nx])
        defects, continuity, boundary = np.split(right[:-1], split)
        x = -self.solve(defects.reshape(N, -1), continuity.reshape(N, nx), boundary)
        return self._bordered(x, right[-1], border)

    def _bordered(self, x, s, border) -> np.ndarray:
        """(x + e J^-1 e_E, e) with e from the border row border . y = s, x = J^-1 r."""
        response = self.energy_response
        e = (s - border[:-1] @ x) / (border[:-1] @ response + border[-1])
        return np.r_[x + response * e, e]

    def newton_step(self, residual, z, arclength=None, tol=0.0):
        """(g, the step -J^-1 g; None if J is singular or if max |g| <= tol already, where
        no step is needed) for `residual` = (g, defects, continuity), the fixed-energy
        residual at z (`ModeProblem.newton_step`).

        z is w, or (w, E) with `arclength` = (tangent, anchor): then g gains the row
        tangent . (z - anchor) and the step solves the bordered system [J, dg/dE; tangent]
        by the same condensation, with J^-1 dg/dE (`energy_response`) as a second solve.
        """
        g, defects, continuity = residual
        if arclength is not None:
            tangent, anchor = arclength
            row = tangent @ (z - anchor)
            g_full = np.r_[g, row if self.sign else np.inf]
        else:
            g_full = g
        if self.sign == 0 or _max_abs(g_full) <= tol:
            return g_full, None
        step = self.solve(defects, continuity, g[-(self.Psi.shape[1] + 1) :])
        if arclength is None:
            return g, step
        return g_full, self._bordered(step, -row, tangent)


class ModeProblem:
    """The brake-trajectory NLP of one system, mesh and kind (see module docstring).

    NLP parameters: `NlpParameters` (energy, V(qbar), qbar, system params; the methods
    accept the value or its vector P). The unknowns w are laid out by `layout`
    (`brake.BrakeLayout`: the collocation grid(s) X of shape (2n, size) column by column,
    then the duration(s), and for ``through_equilibrium`` the energy); the constraints
    are `brake.brake_equations`.
    """

    def __init__(self, system, mesh: Mesh, kind: BrakeKind | str, solver_options=None):
        started = time.perf_counter()
        self.layout = BrakeLayout(system.n, mesh, BrakeKind(kind))
        self.kind, self.mesh, self.n = self.layout.kind, mesh, system.n
        self.collocation = brake_collocation(system, self.layout)
        n = system.n
        P, (energy, Vbar, qbar, theta) = NlpParameters.symbols(n, system.n_params)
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
        """The IPOPT solver, built on first use (Newton needs none; building is slow)."""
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

    def parameters(self, P) -> NlpParameters:
        """`P` as an `NlpParameters` value: itself, or read from its vector."""
        return P if isinstance(P, NlpParameters) else NlpParameters.from_vector(P, self.n)

    def solve(self, w0, P, duration_bounds, energy_bounds=None):
        """Solve from w0 with the durations boxed; returns (w, SolverStats)."""
        lbx, ubx = np.full(self.n_unknowns, -np.inf), np.full(self.n_unknowns, np.inf)
        box = self.duration_index()
        lbx[box], ubx[box] = duration_bounds[0], duration_bounds[1]
        if self.kind is BrakeKind.THROUGH_EQUILIBRIUM:
            lbx[-1], ubx[-1] = energy_bounds
        return run_ipopt(self.solver, self.residual, w0, self.parameters(P).vector(), lbx, ubx)

    # -- the square system at fixed energy: residual, sparse Jacobian, Newton -----------

    def _residual(self, w, parameters: NlpParameters, energy: float):
        """(g, collocation defects (N, d nx), continuity (N, nx)) of the fixed-energy
        system at w and `energy` (J above V(qbar)); g stacks them with p(0), the end
        condition and the energy row: the numbers of `brake.brake_equations`' rows."""
        n = self.n
        (X,), durations, _ = self.unpack(w)
        theta = parameters.params
        defects, continuity = self.collocation.residuals(X, durations[0], theta)
        end = X[:n, -1] - parameters.equilibrium if self.kind is BrakeKind.QUARTER else X[n:, -1]
        potential = self._potential(X[:n, 0], theta)[0]
        energy_row = [potential[0] - parameters.reference_potential - energy]
        g = np.concatenate([defects.ravel(), continuity.ravel(), X[n:, 0], end, energy_row])
        return g, defects, continuity

    def linearized(self, w, P) -> CondensedJacobian:
        """The fixed-energy Jacobian at w, condensed (`Collocation.condense`) to a (2n + 1)
        system in (dx_0, dT) with the boundary conditions; it depends on the system's
        parameters of `P` only, not on its energy, V(qbar) or qbar."""
        n, nx = self.n, 2 * self.n
        (X,), durations, _ = self.unpack(w)
        theta = self.parameters(P).params
        linearization = self.collocation.linearize(X, durations[0], theta)
        transfer = self.collocation.condense(linearization)
        Phi, Psi = transfer.accumulate()
        end_rows = slice(0, n) if self.kind is BrakeKind.QUARTER else slice(n, nx)
        gradient = self._potential(X[:n, 0], theta)[1]
        reduced = _reduced_matrix(Phi[-1][end_rows], Psi[-1][end_rows], gradient)
        sign, log_determinant = np.linalg.slogdet(reduced)
        return CondensedJacobian(
            linearization,
            transfer,
            Phi,
            Psi,
            reduced,
            end_rows,
            int(sign),
            log_determinant,
            np.array(w),
            theta,
            self.collocation,
            self.layout,
        )

    def newton_step(self, jacobian: CondensedJacobian, z, P, arclength=None, tol=0.0):
        """(g at z, the step -J^-1 g with J = `jacobian`; None if J is singular or if
        max |g| <= tol already), by `CondensedJacobian.newton_step`. z is w, or (w, E)
        with `arclength` = (tangent, anchor): then the residual is taken at the energy E
        of z, not at P's, and g gains the arclength row."""
        parameters = self.parameters(P)
        energy = parameters.energy if arclength is None else z[-1]
        residual = self._residual(z[: self.n_unknowns], parameters, energy)
        return jacobian.newton_step(residual, z, arclength, tol)

    def tangent(self, w, P) -> np.ndarray:
        """dw/dE at a solution w of the fixed-energy problem, on the Jacobian there: the
        one kept from the last converged Newton solve if that ended at w, else a fresh
        one, which is then kept (for the next solve's chord steps)."""
        if not self._kept_at(w, P):
            self._jacobian = self.linearized(w, P)
        return self._jacobian.energy_response

    def branch_index(self, w, P, direction) -> int:
        """sign det J * sign(dE/ds) at the solution w (energy P's), s the arclength along
        `direction` (size n_unknowns + 1, over (w, E)): the sign of the bordered
        determinant det [J, dg/dE; tangent], which keeps its sign through folds and
        changes it at branch points (J^-1 dg/dE = -dw/dE, the tangent being (dw/dE, 1))."""
        response = self.tangent(w, P)
        sign, _ = self.jacobian_sign(w, P)
        return int(sign * np.sign(direction[:-1] @ response + direction[-1]))

    def _kept_at(self, w, P) -> bool:
        """Is the kept Jacobian linearised at exactly w and P's system parameters?"""
        kept = self._jacobian
        return (
            kept is not None
            and np.array_equal(kept.point, w)
            and np.array_equal(kept.params, self.parameters(P).params)
        )

    def newton(
        self, w0, P, duration_bounds, tol=1e-10, max_iter=10, arclength=None, reuse=False
    ) -> NewtonResult:
        """Newton's method on the square fixed-energy system (P: `NlpParameters` or its
        vector), by condensation (`linearized`, `newton_step`); a `NewtonResult`.

        A Jacobian serves as long as it contracts: each step's residual must fall 4x
        below the last (2x for a step on a Jacobian linearised at its own start), else
        the step is retaken on a fresh Jacobian. With `reuse` the first Jacobian is the
        one kept from this problem's previous converged solve (continuation steps start
        close to it); the Jacobian at the solution is always fresh, its determinant sign
        goes into the stats and it is kept for the next `reuse`.
        With `arclength` = (tangent, anchor), both of size n_unknowns + 1 over (w, E), E is
        an unknown too (from P's) and tangent . ((w, E) - anchor) = 0 closes the system:
        the one bordered corrector (pseudo-arclength past folds, branch switching).
        Stops when max |g| <= tol; fails (status says why) on a singular Jacobian, a
        duration leaving its box, a residual that stops decreasing, or after `max_iter`
        Jacobians or 3 `max_iter` steps.
        """
        started = time.perf_counter()
        parameters = self.parameters(P)
        z = np.asarray(w0, dtype=float).copy()
        if arclength is not None:
            z = np.r_[z, parameters.energy]

        def linearize(z):  # J does not depend on the energy
            return self.linearized(z[: self.n_unknowns], parameters)

        def inside(z):  # the duration in its box
            return duration_bounds[0] < z[box][0] < duration_bounds[1]

        solve = functools.partial(self.newton_step, P=parameters, arclength=arclength, tol=tol)
        box = self.duration_index()
        kept = self._jacobian if reuse else None
        jacobian = linearize(z) if kept is None else kept
        z, jacobian, fresh, error, status, steps = _chord_iterations(
            solve, linearize, inside, z, jacobian, kept is None, tol, max_iter
        )
        sign = None
        if error <= tol:
            status = "converged"
            self._jacobian = jacobian if fresh else linearize(z)
            sign = self._jacobian.sign
        stats = SolverStats(status, steps, time.perf_counter() - started, error, "newton", sign)
        if arclength is None:
            return NewtonResult(z, parameters.energy, stats)
        return NewtonResult(z[:-1], float(z[-1]), stats)

    def correct(self, w0, P, duration_bounds, method="auto"):
        """Solve from w0 by `method`: "newton" (the square system only), "ipopt", or "auto"
        (Newton, then IPOPT where Newton fails); returns (w, SolverStats)."""
        if method in ("newton", "auto") and self.kind is not BrakeKind.THROUGH_EQUILIBRIUM:
            result = self.newton(w0, P, duration_bounds)
            if result.stats.feasible or method == "newton":
                return result.unknowns, result.stats
        return self.solve(w0, P, duration_bounds)

    def half_period_transfer(self, w, P, keep: bool = False) -> np.ndarray:
        """(2n, 2n) d x(T/2) / d x(0) at fixed duration of the solution `w`: the product
        of the condensed interval blocks (the collocation's own variational equations, on
        the kept Jacobian if it is at (w, P)). For the quarter kind the half period
        follows from the quarter by the reversing symmetry K (q, p) -> (2 qbar - q, p),
        which fixes x(T/4): A(T/2) = K A(T/4)^-1 K A(T/4). `keep`: keep a fresh Jacobian."""
        if self.kind is BrakeKind.THROUGH_EQUILIBRIUM:
            raise ValueError("the two-phase problem has no single transfer matrix.")
        jacobian = self._jacobian if self._kept_at(w, P) else self.linearized(w, P)
        if keep:
            self._jacobian = jacobian
        transfer = jacobian.Phi[-1]
        if self.kind is BrakeKind.QUARTER:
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

    def nlp_params(self, energy, Vbar, qbar, params) -> NlpParameters:
        """The `NlpParameters` at `energy` (J above `Vbar`), `Vbar` = V(qbar) (J), the
        equilibrium `qbar` (n,) and the system's parameters `params` (n_params,)."""
        return NlpParameters(energy, Vbar, qbar, params)


def mode_problem(
    system, mesh: Mesh | None = None, kind: BrakeKind | str = BrakeKind.HALF, solver_options=None
):
    """The `ModeProblem` of this system, mesh and kind, built on first use and cached."""
    mesh, kind = mesh or DEFAULT_MESH, BrakeKind(kind)
    options = json.dumps(solver_options, sort_keys=True) if solver_options else ""
    key = ("mode_problem", kind, mesh, options)
    return system.cached(__name__, key, lambda: ModeProblem(system, mesh, kind, solver_options))


def duration_box(problem: ModeProblem, w, low=0.8, high=1.25) -> tuple[float, float]:
    """Bounds (s) on the first duration of `problem`'s unknowns for a solve from `w`:
    (low, high) times the duration in w."""
    predicted = w[problem.duration_index()][0]
    return (low * predicted, high * predicted)


def _reduced_matrix(end_transfer, end_slope, gradient) -> np.ndarray:
    """The (2n + 1) condensed fixed-energy Jacobian in (dx_0, dT): rows p(0) (n), the end
    condition (n; `end_transfer` (n, 2n) and `end_slope` (n,): its rows of Phi_N and
    Psi_N) and the energy (dV/dq0 = `gradient`, (n,))."""
    n = end_slope.size
    reduced = np.zeros((2 * n + 1, 2 * n + 1))
    reduced[:n, n : 2 * n] = np.eye(n)
    reduced[n : 2 * n, : 2 * n], reduced[n : 2 * n, 2 * n] = end_transfer, end_slope
    reduced[2 * n, :n] = gradient
    return reduced


def _chord_iterations(solve, linearize, inside, z, jacobian, fresh, tol, max_iter):
    """The iterations of `ModeProblem.newton` from z on `jacobian` (`fresh`: linearised at
    z itself): `solve(jacobian, z)` gives (g, step), `linearize(z)` a fresh Jacobian and
    `inside(z)` whether the duration is in its box. Returns (z, jacobian, fresh, max |g|,
    status, steps) where they stop; the status is "max_iter" unless they stopped for
    another reason (or converged: max |g| <= tol)."""
    factorisations, steps = int(fresh), 0
    g, step = solve(jacobian, z)
    error, status = _max_abs(g), "max_iter"
    while error > tol:
        if step is None:
            status = "singular Jacobian"
            break
        if factorisations > max_iter or steps >= 3 * max_iter or not np.isfinite(error):
            break
        trial = z + step
        if not inside(trial):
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
    return z, jacobian, fresh, error, status, steps


def _max_abs(g) -> float:
    return float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else np.inf
