"""Checks of a brake trajectory that are independent of the collocation.

The found initial condition (q0, p = 0) is integrated over one period with a method
unrelated to the collocation, using only the explicit vector field xdot = f(x):
CasADi's CVODES (variable-order Adams, compiled right-hand side; the default, a few ms
per mode) or scipy's DOP853 (explicit Runge-Kutta of order 8). Both at
rtol = atol = 1e-12 by default. Nothing of the collocation solution but q0 and the
period enters. The states are sampled 1024 times per period; energies are evaluated on
every 4th sample, and rest points and the potential gap refined by cubic Hermite
interpolation between samples (states and slopes known).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import casadi as cs
import numpy as np
import scipy.integrate

from .calls import BufferedFunction, adams_flow, buffered

__all__ = [
    "CLOSURE_TOL",
    "ESCALATION",
    "METHODS",
    "Verification",
    "floquet_multipliers",
    "integrated_motion",
    "verify_orbit",
]

CLOSURE_TOL = 1e-8  # a mode counts as verified with closure_error at most this
REST_TOL = 1e-8  # kinetic energy / energy below which the system is at rest
METHODS = ("cvodes", "dop853", "auto")
# "auto": the fast integrator first, then tighter ones while the closure exceeds CLOSURE_TOL
# (on unstable orbits the integration error grows by the largest Floquet multiplier).
# CVODES at 1e-13 and 1e-14 agree with DOP853 at 1e-12 to the first digit on the unstable
# 5-link orbits (multipliers 100-400) that fail at 1e-12, in a fifth of its time.
ESCALATION = (
    ("cvodes", 1e-12),
    ("cvodes", 1e-13),
    ("cvodes", 1e-14),
    ("dop853", 1e-12),
    ("dop853", 1e-13),
    ("dop853", 3e-14),
)
_SAMPLES = 1024  # per period, a multiple of 4 so that T/4 and T/2 are samples
_STRIDE = 4  # energies on every 4th sample; their minima are refined on all samples
_ZOOM_POINTS, _ZOOMS = 33, 3


@dataclass
class Verification:
    """Independent integration of (q0, 0) over one period T.

    closure_error : |x(T) - x(0)| with x = (q, p) (rad, kg m^2/s mixed, as the state)
    energy_drift : max_t |H(t) - H(0)| / E, E the energy above the equilibrium
    rest_points : number of zeros of p per period (2 for a brake trajectory)
    potential_gap : min_t V(q(t)) - V(qbar) in J (0 for an orbit through qbar)
    symmetry_error : |q(T/2) - (2 qbar - q0)| (0 for a Rosenberg mode)
    equilibrium_error : |q(T/4) - qbar| (0 for a Rosenberg mode)
    method, rtol, atol : the integrator and its tolerances
    """

    closure_error: float
    energy_drift: float
    rest_points: int
    potential_gap: float
    symmetry_error: float
    equilibrium_error: float
    method: str
    rtol: float
    atol: float

    @property
    def passed(self) -> bool:
        """Closure within CLOSURE_TOL and exactly two rest points per period."""
        return bool(self.closure_error <= CLOSURE_TOL and self.rest_points == 2)

    def to_dict(self) -> dict:
        return {**asdict(self), "passed": self.passed}

    @classmethod
    def from_dict(cls, data) -> Verification:
        return cls(**{k: v for k, v in data.items() if k != "passed"})


def verify_orbit(
    system,
    q0,
    period: float,
    qbar,
    params=None,
    rtol: float = 1e-12,
    atol: float = 1e-12,
    method: str = "cvodes",
) -> Verification:
    """Integrate (q0, 0) over `period` (s) and measure closure, energy and rest points.

    q0, qbar : (n,) brake point and equilibrium; params : stacked parameters (the
    system's defaults if omitted); method : "cvodes", "dop853", or "auto" (the ladder
    `ESCALATION` of methods and tolerances, `rtol`/`atol` ignored, stopping at the first
    that closes within CLOSURE_TOL).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}.")
    if method == "auto":
        for rung, tol in ESCALATION:
            result = verify_orbit(system, q0, period, qbar, params, tol, tol, rung)
            if result.closure_error <= CLOSURE_TOL:
                break
        return result
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    n = system.n
    q0, qbar = np.asarray(q0, dtype=float), np.asarray(qbar, dtype=float)
    x0 = np.concatenate([q0, np.zeros(n)])
    states = _integrate(system, x0, period, params, rtol, atol, method)  # (2n, S + 1)
    if states is None or not np.all(np.isfinite(states)):
        nan = float("nan")
        return Verification(nan, nan, 0, nan, nan, nan, method, rtol, atol)
    functions = _sample_functions(system)
    kinetic, V = _energies(functions["samples"], states[:, :_SAMPLES:_STRIDE], params)
    H = kinetic + V
    Vbar = float(buffered(system, "V", system.V)(qbar, params)[0])
    energy = max(abs(H[0] - Vbar), 1e-300)
    orbit = _Orbit(states, period, functions, params, n)
    candidates = [i for i in _local_minima(kinetic) if kinetic[i] <= 1e-2 * np.max(kinetic)]
    # a sample at rest is a rest point; the others may dip to rest between samples
    sampled = [i for i in candidates if kinetic[i] <= REST_TOL * energy]
    unclear = [i for i in candidates if kinetic[i] > REST_TOL * energy]
    coarse = np.array([*unclear, int(np.argmin(V))])
    minima = orbit.refined_minima(_STRIDE * coarse, [0] * len(unclear) + [1])
    rests = len(sampled) + int(np.sum(minima[:-1] <= REST_TOL * energy))
    gap = minima[-1] - Vbar
    return Verification(
        closure_error=float(np.linalg.norm(states[:, -1] - x0)),
        energy_drift=float(np.max(np.abs(H - H[0])) / energy),
        rest_points=int(rests),
        potential_gap=float(gap),
        symmetry_error=float(np.linalg.norm(states[:n, _SAMPLES // 2] - (2 * qbar - q0))),
        equilibrium_error=float(np.linalg.norm(states[:n, _SAMPLES // 4] - qbar)),
        method=method,
        rtol=rtol,
        atol=atol,
    )


def floquet_multipliers(system, q0, period: float, params=None, tol: float = 1e-11) -> np.ndarray:
    """Eigenvalues of the monodromy matrix d x(T) / d x(0) at (q0, 0), sorted by modulus.

    Two are 1 (time shift and energy); the others come in pairs (lambda, 1 / lambda) and
    measure stability: a modulus above 1 amplifies any error by that factor per period.
    """
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    nx = 2 * system.n
    key = ("verify.monodromy", tol)
    if key not in system.cache:  # the state and its variational equations, Phi' = df/dx Phi
        _, theta = system.symbols
        x, Phi, T = cs.SX.sym("x", nx), cs.SX.sym("Phi", nx, nx), cs.SX.sym("T")
        rhs = cs.vertcat(system.f(x, theta), cs.vec(cs.mtimes(system.f_jacobian(x, theta), Phi)))
        system.cache[key] = adams_flow("monodromy", cs.vertcat(x, cs.vec(Phi)), rhs, T, theta, tol)
    start = np.r_[np.asarray(q0, dtype=float), np.zeros(system.n), np.eye(nx).ravel(order="F")]
    final = system.cache[key](x0=start, p=np.r_[period, params])[0]
    multipliers = np.linalg.eigvals(final[nx:].reshape(nx, nx, order="F"))
    return multipliers[np.argsort(np.abs(multipliers))]


def integrated_motion(system, q0, period: float, params=None, tol: float = 1e-12):
    """state(t) -> (q, p), each (len(t), n), for t in [0, period]: the DOP853 dense output
    of (q0, 0), independent of any collocation (for distances along an orbit)."""
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    n = system.n
    solution = _dop853(
        system, np.r_[np.asarray(q0, dtype=float), np.zeros(n)], period, params, tol, tol
    )

    def state(times):
        x = solution.sol(np.asarray(times, dtype=float))
        return x[:n].T, x[n:].T

    return state


# -- integration ---------------------------------------------------------------------------


def _integrate(system, x0, period, params, rtol, atol, method):
    """States at the S + 1 sample times k T / S, shape (2n, S + 1), or None on failure."""
    if method == "cvodes":
        integrator = _cvodes(system, rtol, atol)
        try:
            states = integrator(x0=x0, p=np.concatenate([[period], params]))[0]
        except RuntimeError:
            return None
        return np.hstack([x0[:, None], states])
    solution = _dop853(system, x0, period, params, rtol, atol)
    if solution.status != 0:
        return None
    states = solution.sol(np.linspace(0.0, period, _SAMPLES + 1))
    states[:, -1] = solution.y[:, -1]
    return states


def _dop853(system, x0, period, params, rtol, atol):
    """scipy's DOP853 with dense output on the buffered vector field, over [0, period]."""
    field = buffered(system, "f", system.f)
    return scipy.integrate.solve_ivp(
        lambda t, x: field(x, params),
        (0.0, period),
        x0,
        method="DOP853",
        rtol=rtol,
        atol=atol,
        dense_output=True,
    )


def _cvodes(system, rtol, atol):
    """CVODES (Adams) over one period in scaled time s = t / T, output at every sample."""
    key = ("verify.cvodes", rtol, atol)
    if key not in system.cache:
        _, theta = system.symbols
        x, period = cs.SX.sym("x", 2 * system.n), cs.SX.sym("T")
        system.cache[key] = adams_flow(
            "verify",
            x,
            system.f(x, theta),
            period,
            theta,
            atol,
            outputs=np.linspace(0.0, 1.0, _SAMPLES + 1)[1:],
        )
    return system.cache[key]


# -- sampling and refinement ---------------------------------------------------------------


_ZOOM_BATCH = 1  # candidates refined per call (mostly one: the minimum of V)
_SLOPE_BATCH = 16  # sample columns per call of the vector field


def _sample_functions(system):
    """Buffered CasADi maps of fixed sizes: (kinetic energy, V) on all samples and on a
    batch of zoom points, and f on a batch of sample columns."""
    key = "verify.samples"
    if key not in system.cache:
        q, theta = system.symbols
        p = cs.SX.sym("p", system.n)
        energies = cs.Function(
            "energies",
            [cs.vertcat(q, p), theta],
            [system.kinetic_energy(q, p, theta), system.V(q, theta)],
        )

        def mapped(function, count):  # the parameters (input 1) are shared, not mapped
            return BufferedFunction(function.map(function.name(), "serial", count, [1], []))

        system.cache[key] = {
            "samples": mapped(energies, _SAMPLES // _STRIDE),
            "zoom": mapped(energies, _ZOOM_BATCH * _ZOOM_POINTS),
            "f": mapped(system.f, _SLOPE_BATCH),
        }
    return system.cache[key]


def _energies(function, states, params):
    """Kinetic and potential energy (J) at the columns of `states` (2n, K), K the size of
    the mapped `function`: two (K,) arrays."""
    kinetic, V = function(states, params)
    return np.ravel(kinetic), np.ravel(V)


def _in_batches(function, columns, batch, params):
    """`function` (mapped over `batch` columns) applied to the columns of an array, padding
    the last batch; returns the outputs stacked as columns."""
    count = columns.shape[1]
    padded = np.hstack([columns, np.repeat(columns[:, -1:], -count % batch, axis=1)])
    pieces = [function(padded[:, i : i + batch], params) for i in range(0, padded.shape[1], batch)]
    return np.hstack(pieces)[:, :count]


class _Orbit:
    """Samples of one period, refined by cubic Hermite interpolation between samples."""

    def __init__(self, states, period, functions, params, n):
        self.states = states  # (2n, S + 1)
        self.step = period / _SAMPLES
        self.functions, self.params, self.n = functions, params, n

    def refined_minima(self, indices, rows) -> np.ndarray:
        """Minimum within _STRIDE samples of each index of the kinetic energy (row 0) or of
        V (row 1), as each index's row says; all candidates refined together."""
        indices, rows = np.asarray(indices), np.asarray(rows)
        lefts = np.mod(indices[:, None] + np.arange(-_STRIDE, _STRIDE + 1)[None, :], _SAMPLES)
        columns = np.unique(np.concatenate([lefts.ravel(), lefts.ravel() + 1]))  # Hermite ends
        slopes = np.zeros_like(self.states)
        slopes[:, columns] = _in_batches(
            self.functions["f"], self.states[:, columns], _SLOPE_BATCH, self.params
        )
        centres = indices.astype(float)
        width, offsets = float(_STRIDE), np.linspace(-1.0, 1.0, _ZOOM_POINTS)
        best = np.full(centres.size, np.inf)
        zoom, every = self.functions["zoom"], np.arange(centres.size)
        for _ in range(_ZOOMS):
            times = (centres[:, None] + width * offsets[None, :]).ravel()
            energies = _in_batches(
                lambda x, params: np.vstack(_energies(zoom, x, params)),
                self._at(times, slopes),
                _ZOOM_BATCH * _ZOOM_POINTS,
                self.params,
            )
            values = energies.reshape(2, centres.size, -1)[rows, every]  # (candidates, points)
            k = np.argmin(values, axis=1)
            best = np.minimum(best, values[every, k])
            centres = times.reshape(centres.size, -1)[every, k]
            width *= 4.0 / (_ZOOM_POINTS - 1)
        return best

    def _at(self, times, slopes):
        """States at times in units of samples (periodic), (2n, len(times))."""
        times = np.mod(times, _SAMPLES)
        left = np.minimum(times.astype(int), _SAMPLES - 1)
        s = times - left
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        a, b = self.states[:, left], self.states[:, left + 1]
        da, db = slopes[:, left] * self.step, slopes[:, left + 1] * self.step
        return h00 * a + h10 * da + h01 * b + h11 * db


def _local_minima(values):
    """Indices of local minima of a periodic sequence."""
    before, after = np.roll(values, 1), np.roll(values, -1)
    return np.flatnonzero((values <= before) & (values <= after))
