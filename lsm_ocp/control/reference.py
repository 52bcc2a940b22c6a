"""Periodic references in phase space and the nearest point of their orbit.

A `PhaseTable` holds one period of a closed curve x(t) = (q(t), qdot(t)) on N uniform
times with its derivative xdot(t) = (qdot, qddot), as piecewise cubic Hermite
polynomials (error O((T/N)^4): about 1e-13 for N = 2000 on the library's modes), and
finds the point of the curve nearest to a state in the scaled phase norm

    |(dq, dqdot)|^2 = sum_i dq_i^2 + (dqdot_i / w)^2,   w = 2 pi / T

(in the coordinates' units, rad or m): the nearest of the N samples (a k-d tree), then
Newton steps on the phase t of the Hermite curve.

References: "natural" (the mode itself, sampled by `Mode.sample`, qddot from the
model) and "harmonic" (the sinusoid between the same brake points with the same
period, q(t) = (q0 + q1)/2 + (q0 - q1)/2 cos(2 pi t / T): not a motion of the model).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["REFERENCES", "TABLE_SAMPLES", "PhaseTable", "harmonic_table", "natural_table"]

REFERENCES = ("natural", "harmonic")
TABLE_SAMPLES = 2000  # samples of the target orbit per period


class PhaseTable:
    """A closed phase curve, one period `period` (s) on N uniform samples.

    x (N, 2n): (q, qdot) at t_k = k T / N; xdot (N, 2n): (qdot, qddot) there.
    """

    def __init__(self, x, xdot, period: float):
        x, xdot = np.asarray(x, dtype=float), np.asarray(xdot, dtype=float)
        self.size, width = x.shape
        self.n = width // 2
        self.period = float(period)
        self.step = self.period / self.size
        self.frequency = 2 * np.pi / self.period
        self.weights = np.r_[np.ones(self.n), np.full(self.n, self.frequency**-2)]
        self.scale = np.sqrt(self.weights)
        self.x, self.xdot = x, xdot
        x1, d0, d1 = np.roll(x, -1, axis=0), self.step * xdot, self.step * np.roll(xdot, -1, axis=0)
        # p(tau) = a + b tau + c tau^2 + d tau^3 on each segment, tau in [0, 1]
        self._coefficients = np.stack(
            [x, d0, 3 * (x1 - x) - 2 * d0 - d1, 2 * (x - x1) + d0 + d1], axis=1
        )
        self._tree = cKDTree(x * self.scale)

    def evaluate(self, t, derivatives: int = 0):
        """x(t) of the Hermite curve (periodic); with derivatives=2, (x, x', x'')."""
        u = (float(t) % self.period) / self.step
        k = min(int(u), self.size - 1)
        tau = u - k
        a, b, c, d = self._coefficients[k]
        x = a + tau * (b + tau * (c + tau * d))
        if not derivatives:
            return x
        h = self.step
        return x, (b + tau * (2 * c + 3 * tau * d)) / h, (2 * c + 6 * tau * d) / h**2

    def nearest(self, state, iterations: int = 4):
        """(phase t in [0, T), nearest point (2n,), distance) of `state` (2n,)."""
        state = np.asarray(state, dtype=float)
        _, k = self._tree.query(state * self.scale)
        t = k * self.step
        w = self.weights
        for _ in range(iterations):
            x, dx, ddx = self.evaluate(t, 2)
            error = state - x
            slope = -np.dot(error * w, dx)
            curvature = np.dot(dx * w, dx) - np.dot(error * w, ddx)
            if curvature <= 0:  # not convex here: a Gauss-Newton step
                curvature = np.dot(dx * w, dx)
            change = -slope / curvature
            change = max(-self.step, min(self.step, change))
            t += change
            if abs(change) < 1e-14 * self.period:
                break
        t %= self.period
        x = self.evaluate(t)
        return t, x, float(np.sqrt(np.dot((state - x) ** 2, w)))

    def distances(self, states):
        """The distance of each of `states` (K, 2n) to the curve, (K,)."""
        return np.array([self.nearest(s)[2] for s in np.asarray(states, dtype=float)])


def natural_table(mode, terms, samples: int = TABLE_SAMPLES) -> PhaseTable:
    """The mode's orbit (`Mode.sample`), qddot from the model's M qddot + b = 0."""
    times = np.arange(samples) * (mode.period / samples)
    q, qdot, _ = mode.sample(times, velocities=True)
    qddot = np.array([terms.acceleration(a, b, 0.0) for a, b in zip(q, qdot, strict=True)])
    return PhaseTable(np.hstack([q, qdot]), np.hstack([qdot, qddot]), mode.period)


class Harmonic:
    """q(t) = c + a cos(w t), c = (q0 + q1)/2, a = (q0 - q1)/2, w = 2 pi / T."""

    def __init__(self, q0, q1, period):
        self.centre = (np.asarray(q0, dtype=float) + np.asarray(q1, dtype=float)) / 2
        self.amplitude = (np.asarray(q0, dtype=float) - np.asarray(q1, dtype=float)) / 2
        self.frequency = 2 * np.pi / float(period)

    def __call__(self, t):
        """(q, qdot, qddot) at times t (scalar or (K,)): arrays (n,) or (K, n)."""
        w = self.frequency
        phase = w * np.asarray(t, dtype=float)[..., None]  # (1,) or (K, 1)
        cos, sin = np.cos(phase), np.sin(phase)
        a = self.amplitude
        return self.centre + a * cos, -a * w * sin, -a * w**2 * cos


def harmonic_table(mode, samples: int = TABLE_SAMPLES) -> tuple[PhaseTable, Harmonic]:
    """The harmonic reference of `mode` and its phase table."""
    harmonic = Harmonic(mode.q0, mode.q1, mode.period)
    times = np.arange(samples) * (mode.period / samples)
    q, qdot, qddot = harmonic(times)
    table = PhaseTable(np.hstack([q, qdot]), np.hstack([qdot, qddot]), mode.period)
    return table, harmonic
