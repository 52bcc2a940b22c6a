"""Direct collocation of F(x, xdot, params) = 0 on the unit interval, scaled by a duration.

Knows nothing about mechanics: the dynamics come as an implicit residual F (for an
explicit xdot = f(x, params) use F = xdot - f). The unit interval is cut into N equal intervals; in
each, the state is a polynomial of degree d through the interval's start (the knot)
and d collocation points (Gauss-Legendre or Radau IIA). The trajectory unknowns form
one grid `X` of shape (nx, N (d + 1) + 1), ordered in time: knot 0, its d collocation
points, knot 1, ..., knot N (the end). A duration D scales time: t = D tau.
"""

from __future__ import annotations

import functools
import numbers
from dataclasses import asdict, dataclass

import casadi as cs
import numpy as np

from .calls import BufferedFunction

__all__ = ["MAX_MESH_INTERVALS", "Collocation", "Mesh", "Transfer", "grid_tau", "interpolate"]

SCHEMES = ("legendre", "radau")

MAX_MESH_INTERVALS = 4096
"""The most intervals a Mesh may have: 16 times the finest mesh the verification ladder
reaches (`orbit.refine.MAX_INTERVALS`), far finer than any closure needs. The NLP grows
with it: the double pendulum's mode at 0.5 J took 16 s and 0.4 GB on 4096 intervals,
54 s and 5 GB on 131072; 10 million ran out of memory inside CasADi."""


@dataclass(frozen=True)
class Mesh:
    """Collocation mesh: `intervals` N over the solved time span, polynomial `degree` d,
    `scheme` "legendre" (order 2d at the knots) or "radau" (order 2d - 1)."""

    intervals: int = 10
    degree: int = 6
    scheme: str = "legendre"

    def __post_init__(self):
        for name in ("intervals", "degree"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(f"Mesh.{name} must be an integer, got {value!r}.")
        if not 1 <= self.intervals <= MAX_MESH_INTERVALS:
            raise ValueError(
                f"Mesh.intervals must be an integer from 1 to {MAX_MESH_INTERVALS} "
                f"(MAX_MESH_INTERVALS: a finer mesh is out of memory's and time's reach), got "
                f"{self.intervals!r}."
            )
        if not 1 <= self.degree <= 9:
            raise ValueError(f"Mesh.degree must be an integer from 1 to 9, got {self.degree!r}.")
        if self.scheme not in SCHEMES:
            raise ValueError(f"Mesh.scheme must be one of {SCHEMES}, got {self.scheme!r}.")

    @property
    def order(self) -> int:
        """Convergence order of the knot states in the interval length."""
        return 2 * self.degree if self.scheme == "legendre" else 2 * self.degree - 1

    def with_intervals(self, intervals: int) -> Mesh:
        return Mesh(intervals=intervals, degree=self.degree, scheme=self.scheme)

    def to_dict(self) -> dict:
        return asdict(self)


@functools.lru_cache(maxsize=64)
def _nodes(degree: int, scheme: str) -> tuple:
    return (0.0, *cs.collocation_points(degree, scheme))


def interval_nodes(mesh: Mesh) -> np.ndarray:
    """Local nodes of one interval: 0 and the d collocation points, (d + 1,)."""
    return np.array(_nodes(mesh.degree, mesh.scheme))


def grid_tau(mesh: Mesh) -> np.ndarray:
    """Grid times on [0, 1] in the order of the grid columns, (N (d + 1) + 1,)."""
    N = mesh.intervals
    return np.r_[(np.arange(N)[:, None] + interval_nodes(mesh)[None, :]).ravel() / N, 1.0]


def interpolate(mesh: Mesh, X, tau) -> np.ndarray:
    """The collocation polynomial at `tau` in [0, 1]; X (nx, N (d+1) + 1) -> (len(tau), nx)."""
    X = np.asarray(X, dtype=float)
    nodes = interval_nodes(mesh)
    width, N = len(nodes), mesh.intervals
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    interval = np.minimum((tau * N).astype(int), N - 1)
    local = tau * N - interval
    basis = np.ones((tau.size, width))
    for r in range(width):
        for s in range(width):
            if s != r:
                basis[:, r] *= (local - nodes[s]) / (nodes[r] - nodes[s])
    columns = interval[:, None] * width + np.arange(width)[None, :]
    return np.einsum("tr,itr->ti", basis, X[:, columns])


@dataclass
class Linearization:
    """The collocation equations of one grid linearised, by interval k = 0..N-1.

    defects (N, d nx) and continuity (N, nx) residuals; derivatives of the defects with
    respect to the interval's knot x_k (N, d nx, nx), its collocation points Z_k
    (N, d nx, d nx, point-major) and the duration (N, d nx).
    """

    defects: np.ndarray
    continuity: np.ndarray
    knot: np.ndarray
    interior: np.ndarray
    duration: np.ndarray


@dataclass
class Transfer:
    """Newton's equations of one linearisation with the collocation points eliminated.

    With B_k the interval's point block, A_k its knot block, c_k its duration column and
    D_k its defects, the points are Z_k = -B_k^-1 (A_k dx_k + c_k dT + D_k) and the knots
    obey dx_{k+1} = phi_k dx_k + psi_k dT + offset_k. `inverse` (N, d nx, d nx) holds
    B_k^-1 and `solved` (N, d nx, nx + 1) B_k^-1 [A_k, c_k]; they depend on the point of
    linearisation only, so the same Transfer serves chord steps for other residuals.
    """

    phi: np.ndarray  # (N, nx, nx)
    psi: np.ndarray  # (N, nx)
    inverse: np.ndarray
    solved: np.ndarray
    end_weights: np.ndarray  # (d + 1,)

    def accumulate(self):
        """(Phi, Psi) with dx_k = Phi_k dx_0 + Psi_k dT + R_k for k = 0..N."""
        N, nx = self.psi.shape
        Phi, Psi = np.zeros((N + 1, nx, nx)), np.zeros((N + 1, nx))
        Phi[0] = np.eye(nx)
        for k in range(N):
            Phi[k + 1] = self.phi[k] @ Phi[k]
            Psi[k + 1] = self.phi[k] @ Psi[k] + self.psi[k]
        return Phi, Psi

    def offsets(self, defects, continuity):
        """(B_k^-1 D_k (N, d nx), R (N + 1, nx)) for defects (N, d nx) and continuity
        residuals (N, nx): the residual's part of the points and of the knot steps."""
        N, nx = self.psi.shape
        interior = (self.inverse @ defects[:, :, None])[:, :, 0]
        ends = np.einsum("j,kji->ki", self.end_weights[1:], interior.reshape(N, -1, nx))
        offset = -(ends + continuity)
        R = np.zeros((N + 1, nx))
        for k in range(N):
            R[k + 1] = self.phi[k] @ R[k] + offset[k]
        return interior, R


def _lagrange_derivatives(nodes):
    """C[r, j] = d l_r / d tau at nodes[j]; l_r the Lagrange basis of `nodes`."""
    count = len(nodes)
    C = np.zeros((count, count))
    for r in range(count):
        basis = np.poly1d([1.0])
        for s in range(count):
            if s != r:
                basis *= np.poly1d([1.0, -nodes[s]]) / (nodes[r] - nodes[s])
        C[r] = np.polyder(basis)(nodes)
    return C


class Collocation:
    """Collocation constraints of `dynamics` on [0, 1] for one `Mesh`; built once, reused.

    Parameters
    ----------
    dynamics : casadi.Function
        F(x, xdot, params) -> residual of size nx, zero on solutions.
    mesh : Mesh

    Attributes
    ----------
    tau : (N (d + 1) + 1,) grid times on [0, 1]
    """

    def __init__(self, dynamics: cs.Function, mesh: Mesh):
        self.mesh = mesh
        self.nx = dynamics.size1_in(0)
        self.n_params = dynamics.numel_in(2)
        d, N = mesh.degree, mesh.intervals
        self.nodes = interval_nodes(mesh)
        C = _lagrange_derivatives(self.nodes)
        end_weights = interpolate(mesh.with_intervals(1), np.eye(d + 1), [1.0]).ravel()
        self.width = d + 1  # grid columns per interval
        self.size = N * self.width + 1
        self.tau = grid_tau(mesh)
        self.derivative_weights = C[:, 1:]  # (d + 1, d): d x / d tau at the collocation points
        self.end_weights = end_weights  # (d + 1,): x at tau = 1 of an interval
        interval = self._interval_function(dynamics, C[:, 1:], end_weights)
        self._interval = interval.map(N, "serial")
        # numeric evaluation: h and the parameters shared by the intervals, not repeated
        self._residuals = BufferedFunction(interval.map("residuals", "serial", N, [2, 3], []))
        self._point_columns = (np.arange(N)[:, None] * self.width + 1 + np.arange(d)).ravel()
        self._points = self._point_function(dynamics)

    def _interval_function(self, dynamics, C, end_weights):
        nx, d = self.nx, self.mesh.degree
        block = cs.SX.sym("block", nx, d + 1)  # knot and collocation states of one interval
        following = cs.SX.sym("next", nx)  # the next knot
        step = cs.SX.sym("h")  # interval length in time
        params = cs.SX.sym("params", self.n_params)
        slopes = cs.mtimes(block, cs.DM(C))  # d x / d tau at the collocation points
        defects = cs.horzcat(
            *[step * dynamics(block[:, j + 1], slopes[:, j] / step, params) for j in range(d)]
        )
        continuity = following - cs.mtimes(block, cs.DM(end_weights))
        interval = cs.Function(
            "collocation_interval",
            [block, following, step, params],
            [defects, continuity],
            ["block", "next", "h", "params"],
            ["defects", "continuity"],
        )
        return interval

    def _point_function(self, dynamics):
        """F, dF/dx and dF/dxdot at all N d collocation points in one call."""
        nx = self.nx
        x, xdot = cs.SX.sym("x", nx), cs.SX.sym("xdot", nx)
        params = cs.SX.sym("params", self.n_params)
        F = dynamics(x, xdot, params)
        point = cs.Function(
            "collocation_point",
            [x, xdot, params],
            [F, cs.jacobian(F, x), cs.jacobian(F, xdot)],
        )
        count = self.mesh.intervals * self.mesh.degree
        return BufferedFunction(point.map("collocation_points", "serial", count, [2], []))

    def linearize(self, X, duration, params) -> Linearization:
        """The collocation equations and their derivatives at grid X, by interval.

        X : (nx, size); duration : float; params : (n_params,).
        """
        nx, d, N, w = self.nx, self.mesh.degree, self.mesh.intervals, self.width
        blocks = X[:, : N * w].reshape(nx, N, w)
        slopes = np.einsum("ikr,rj->ikj", blocks, self.derivative_weights)
        h = duration / N
        points = blocks[:, :, 1:].reshape(nx, N * d)
        xdot = slopes.reshape(nx, N * d) / h
        F, Fx, Fxd = self._points(points, xdot, params)
        Fx = Fx.reshape(nx, N * d, nx).transpose(1, 0, 2)  # (points, nx, nx)
        Fxd = Fxd.reshape(nx, N * d, nx).transpose(1, 0, 2)
        j = np.arange(N * d) % d
        point_blocks = Fxd[:, None, :, :] * self.derivative_weights.T[j][:, :, None, None]
        point_blocks[np.arange(N * d), j + 1] += h * Fx  # [point, grid column r, i, c]
        by_interval = point_blocks.reshape(N, d, w, nx, nx)
        return Linearization(
            defects=(h * F).T.reshape(N, d * nx),
            continuity=(X[:, w::w] - np.einsum("ikr,r->ik", blocks, self.end_weights)).T,
            knot=by_interval[:, :, 0].reshape(N, d * nx, nx),
            interior=by_interval[:, :, 1:].transpose(0, 1, 3, 2, 4).reshape(N, d * nx, d * nx),
            duration=((F - np.einsum("pic,cp->ip", Fxd, xdot)).T / N).reshape(N, d * nx),
        )

    def condense(self, lin: Linearization) -> Transfer:
        """Eliminate the collocation points of every interval from the linearised equations
        (see `Transfer`)."""
        nx, d, N = self.nx, self.mesh.degree, self.mesh.intervals
        inverse = np.linalg.inv(lin.interior)
        solved = inverse @ np.concatenate([lin.knot, lin.duration[:, :, None]], 2)
        ends = np.einsum("j,kjim->kim", self.end_weights[1:], solved.reshape(N, d, nx, nx + 1))
        return Transfer(
            phi=self.end_weights[0] * np.eye(nx)[None] - ends[:, :, :nx],
            psi=-ends[:, :, nx],
            inverse=inverse,
            solved=solved,
            end_weights=self.end_weights,
        )

    def grid_step(self, transfer: Transfer, knot_steps, duration_step, interior) -> np.ndarray:
        """The grid step (nx, size) from the knot steps (N + 1, nx), the duration step and
        the residual's part of the points (`Transfer.offsets`)."""
        nx, d, N, w = self.nx, self.mesh.degree, self.mesh.intervals, self.width
        solved = transfer.solved
        points = -(
            (solved[:, :, :nx] @ knot_steps[:-1, :, None])[:, :, 0]
            + solved[:, :, nx] * duration_step
            + interior
        )  # (N, d nx), point-major
        step = np.zeros((nx, self.size))
        step[:, ::w] = knot_steps.T
        step[:, self._point_columns] = points.reshape(N * d, nx).T
        return step

    def product(self, lin: Linearization, step, duration_step):
        """(defects (N, d nx), continuity (N, nx)): the linearised collocation equations
        `lin` applied to a grid step (nx, size) and a duration step (the Jacobian of
        `residuals` times the step)."""
        nx, d, N, w = self.nx, self.mesh.degree, self.mesh.intervals, self.width
        blocks = step[:, : N * w].reshape(nx, N, w)
        knots = blocks[:, :, 0].T
        points = blocks[:, :, 1:].transpose(1, 2, 0).reshape(N, d * nx)  # point-major
        defects = (lin.knot @ knots[:, :, None] + lin.interior @ points[:, :, None])[:, :, 0]
        continuity = step[:, w::w].T - np.einsum("ikr,r->ki", blocks, self.end_weights)
        return defects + lin.duration * duration_step, continuity

    def residuals(self, X, duration, params):
        """(defects (N, d nx), continuity (N, nx)) at grid X: the residuals of `linearize`
        without the derivatives."""
        N, w, d, nx = self.mesh.intervals, self.width, self.mesh.degree, self.nx
        defects, continuity = self._residuals(X[:, : N * w], X[:, w::w], duration / N, params)
        defects = np.reshape(defects, (nx, N * d), order="F").T.reshape(N, d * nx)
        return defects, np.reshape(continuity, (nx, N), order="F").T

    def constraints(self, X, duration, params):
        """Collocation defects and continuity, each stacked as a column.

        X : (nx, size) grid of states (MX or SX); duration : scalar (time span); params.
        Returns (defects of size nx d N, continuity of size nx N).
        """
        N, w = self.mesh.intervals, self.width
        blocks = X[:, : N * w]
        following = X[:, w::w]
        defects, continuity = self._interval(blocks, following, duration / N, params)
        return cs.vec(defects), cs.vec(continuity)
