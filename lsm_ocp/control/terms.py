"""The terms of the equations of motion M(q) qddot + C(q, qdot) qdot + grad V(q) = tau as
one CasADi Function per model, built once and shared by `with_params` copies."""

from __future__ import annotations

import casadi as cs
import numpy as np

from ..numerics.calls import BufferedFunction

__all__ = ["Terms"]


def _build(system):
    """terms(q, qdot, params) -> [vec(M); C(q, qdot) qdot + grad V; H(q, M qdot)], one
    column of n*n + n + 1 numbers."""
    q, params = system.symbols
    n = q.numel()
    qdot = cs.SX.sym("qdot", n)
    M = system.M(q, params)
    V = system.V(q, params)
    kinetic = 0.5 * cs.dot(qdot, cs.mtimes(M, qdot))
    # C qdot = (dM/dt) qdot - d/dq (1/2 qdot^T M qdot), with dM/dt qdot = d(M qdot)/dq qdot
    coriolis = cs.mtimes(cs.jacobian(cs.mtimes(M, qdot), q), qdot) - cs.gradient(kinetic, q)
    bias = coriolis + cs.gradient(V, q)
    out = cs.vertcat(cs.vec(M), bias, kinetic + V)
    return cs.Function("regulation_terms", [q, qdot, params], [out], ["q", "qdot", "params"], ["t"])


class Terms:
    """Numeric M(q) (n, n), b(q, qdot) = C qdot + grad V (n,) and H (J, absolute) of
    `system` at its current parameter values, one CasADi call per evaluation (through
    its buffer, `calls.BufferedFunction`: the regulation calls it at every step)."""

    def __init__(self, system):
        self.system = system
        self.n = system.n
        self.params = system.param_vector()
        self._function = system.cached(__name__, "terms", lambda: BufferedFunction(_build(system)))

    def __call__(self, q, qdot):
        """(M, b, H) at (q, qdot)."""
        n = self.n
        out = self._function(q, qdot, self.params)
        return out[: n * n].reshape(n, n, order="F"), out[n * n : n * n + n], float(out[-1])

    def acceleration(self, q, qdot, torque):
        """qddot of M qddot + b = torque."""
        M, b, _ = self(q, qdot)
        return np.linalg.solve(M, torque - b)
