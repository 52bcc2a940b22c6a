"""Direct collocation of F(x, xdot, params) = 0 on the unit interval, scaled by a duration.

Knows nothing about mechanics: the dynamics come as an implicit residual F (for an
explicit xdot = f(x, params) use F = xdot - f). The unit interval is cut into N equal intervals; in
each, the state is a polynomial of degree d through the interval's start (the knot)
and d collocation points (Gauss-Legendre or Radau IIA). The trajectory unknowns form
one grid `X` of shape (nx, N (d + 1) + 1), ordered in time: knot 0, its d collocation
points, knot 1, ..., knot N (the end). A duration D scales time: t = D tau.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import casadi as cs
import numpy as np

__all__ = ["Collocation", "Mesh", "grid_tau", "interpolate"]

SCHEMES = ("legendre", "radau")


@dataclass(frozen=True)
class Mesh:
    """Collocation mesh: `intervals` N over the solved time span, polynomial `degree` d,
    `scheme` "legendre" (order 2d at the knots) or "radau" (order 2d - 1)."""

    intervals: int = 16
    degree: int = 6
    scheme: str = "legendre"

    def __post_init__(self):
        if int(self.intervals) != self.intervals or self.intervals < 1:
            raise ValueError(f"Mesh.intervals must be a positive integer, got {self.intervals!r}.")
        if int(self.degree) != self.degree or not 1 <= self.degree <= 9:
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


def interval_nodes(mesh: Mesh) -> np.ndarray:
    """Local nodes of one interval: 0 and the d collocation points, (d + 1,)."""
    return np.r_[0.0, np.array(cs.collocation_points(mesh.degree, mesh.scheme))]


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
    knots : indices of the knots in the grid (N + 1 of them)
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
        self.knots = np.arange(N + 1) * self.width
        self.derivative_weights = C[:, 1:]  # (d + 1, d): d x / d tau at the collocation points
        self.end_weights = end_weights  # (d + 1,): x at tau = 1 of an interval
        self._interval = self._interval_function(dynamics, C[:, 1:], end_weights)
        self._points = self._point_function(dynamics)
        self.pattern = self._jacobian_pattern()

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
        return interval.map(self.mesh.intervals, "serial")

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
        return point.map(self.mesh.intervals * self.mesh.degree, "serial")

    def _jacobian_pattern(self):
        """(rows, columns) of the nonzeros that `evaluate` returns, in its order.

        Rows follow `constraints` (defects, then continuity); columns index vec(X)
        (column-major, nx per grid column), then the duration (column nx * size).
        """
        nx, d, N, w = self.nx, self.mesh.degree, self.mesh.intervals, self.width
        point = np.arange(N * d)
        k = point // d
        # defect blocks: [point, r, i, c] -> row nx * point + i, column nx * (k w + r) + c
        i = np.arange(nx)[None, None, :, None]
        c = np.arange(nx)[None, None, None, :]
        r = np.arange(w)[None, :, None, None]
        rows = np.broadcast_to(nx * point[:, None, None, None] + i, (N * d, w, nx, nx))
        cols = np.broadcast_to(nx * (k[:, None, None, None] * w + r) + c, (N * d, w, nx, nx))
        duration_rows = np.arange(nx * d * N)
        # continuity: -end_weights[r] I on the block, +I on the next knot
        offset = nx * d * N
        kk = np.arange(N)[:, None, None]
        ii = np.arange(nx)[None, None, :]
        rr = np.arange(w + 1)[None, :, None]
        continuity_rows = np.broadcast_to(offset + nx * kk + ii, (N, w + 1, nx))
        continuity_cols = np.broadcast_to(nx * (kk * w + rr) + ii, (N, w + 1, nx))
        return (
            np.concatenate([rows.ravel(), duration_rows, continuity_rows.ravel()]),
            np.concatenate(
                [cols.ravel(), np.full(duration_rows.size, nx * self.size), continuity_cols.ravel()]
            ),
        )

    def evaluate(self, X, duration, params):
        """Numeric defects, continuity and Jacobian values at grid X (numpy, fast path).

        X : (nx, size); duration : float; params : (n_params,).
        Returns (residual of size nx (d + 1) N, values matching `pattern`).
        """
        nx, d, N, w = self.nx, self.mesh.degree, self.mesh.intervals, self.width
        blocks = X[:, : N * w].reshape(nx, N, w)
        slopes = np.einsum("ikr,rj->ikj", blocks, self.derivative_weights)
        h = duration / N
        points = blocks[:, :, 1:].reshape(nx, N * d)
        xdot = slopes.reshape(nx, N * d) / h
        F, Fx, Fxd = (np.asarray(a) for a in self._points(points, xdot, params))
        Fx = Fx.reshape(nx, N * d, nx).transpose(1, 0, 2)  # (points, nx, nx)
        Fxd = Fxd.reshape(nx, N * d, nx).transpose(1, 0, 2)
        j = np.arange(N * d) % d
        blocks_jacobian = Fxd[:, None, :, :] * self.derivative_weights.T[j][:, :, None, None]
        blocks_jacobian[np.arange(N * d), j + 1] += h * Fx
        duration_column = (F - np.einsum("pic,cp->ip", Fxd, xdot)).T.ravel() / N
        continuity = X[:, w::w] - np.einsum("ikr,r->ik", blocks, self.end_weights)
        continuity_values = np.broadcast_to(
            np.r_[-self.end_weights, 1.0][None, :, None], (N, w + 1, nx)
        )
        residual = np.r_[(h * F).T.ravel(), continuity.T.ravel()]
        values = np.concatenate(
            [blocks_jacobian.ravel(), duration_column, continuity_values.ravel()]
        )
        return residual, values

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

    def interpolate(self, X, tau):
        """The collocation polynomial at times `tau` in [0, 1]; see `interpolate`."""
        return interpolate(self.mesh, X, tau)
