"""Checks of a brake trajectory that are independent of the collocation.

The found initial condition (q0, p = 0) is integrated over one period with scipy's
DOP853 (an explicit Runge-Kutta method of order 8 with its own step control,
rtol = atol = 1e-12 by default), using only the system's vector field. Nothing of the
collocation solution but q0 and the period enters.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import scipy.integrate
import scipy.optimize

__all__ = ["CLOSURE_TOL", "Verification", "verify_orbit"]

CLOSURE_TOL = 1e-8  # a mode counts as verified with closure_error at most this
REST_TOL = 1e-8  # kinetic energy / energy below which the system is at rest
_SAMPLES = 2048


@dataclass
class Verification:
    """Independent integration of (q0, 0) over one period T.

    closure_error : |x(T) - x(0)| with x = (q, p) (rad, kg m^2/s mixed, as the state)
    energy_drift : max_t |H(t) - H(0)| / E, E the energy above the equilibrium
    rest_points : number of zeros of p per period (2 for a brake trajectory)
    potential_gap : min_t V(q(t)) - V(qbar) in J (0 for an orbit through qbar)
    symmetry_error : |q(T/2) - (2 qbar - q0)| (0 for a Rosenberg mode)
    equilibrium_error : |q(T/4) - qbar| (0 for a Rosenberg mode)
    steps : integrator steps; rtol, atol : its tolerances
    """

    closure_error: float
    energy_drift: float
    rest_points: int
    potential_gap: float
    symmetry_error: float
    equilibrium_error: float
    steps: int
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


class _BufferedField:
    """x -> f(x, params) through CasADi's buffer interface (microseconds per call)."""

    def __init__(self, f, params):
        self._buffer, self._trigger = f.buffer()
        self._x = np.zeros(f.size1_in(0))
        self._params = np.asarray(params, dtype=float).copy()
        self._out = np.zeros(f.size1_out(0))
        self._buffer.set_arg(0, memoryview(self._x))
        self._buffer.set_arg(1, memoryview(self._params))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, t, x):
        self._x[:] = x
        self._trigger()
        return self._out.copy()


def _field(system, params):
    """One buffered vector field per system and thread of use; params are rewritten."""
    key = "verify.field"
    field = system.cache.get(key)
    if field is None:
        field = system.cache[key] = _BufferedField(system.f, params)
    field._params[:] = params
    return field


def verify_orbit(
    system,
    q0,
    period: float,
    qbar,
    params=None,
    rtol: float = 1e-12,
    atol: float = 1e-12,
) -> Verification:
    """Integrate (q0, 0) over `period` (s) and measure closure, energy and rest points.

    q0, qbar : (n,) brake point and equilibrium; params : stacked parameters
    (the system's defaults if omitted).
    """
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    n = system.n
    q0, qbar = np.asarray(q0, dtype=float), np.asarray(qbar, dtype=float)
    x0 = np.r_[q0, np.zeros(n)]
    solution = scipy.integrate.solve_ivp(
        _field(system, params),
        (0.0, period),
        x0,
        method="DOP853",
        rtol=rtol,
        atol=atol,
        dense_output=True,
    )
    if solution.status != 0:
        return _failed(rtol, atol, solution.t.size)
    closure = float(np.linalg.norm(solution.y[:, -1] - x0))
    times = np.linspace(0.0, period, _SAMPLES, endpoint=False)
    states = solution.sol(times)  # (2n, samples)
    Vbar = float(system.V(qbar, params))
    H0 = float(system.H(q0, np.zeros(n), params))
    energy = H0 - Vbar
    H_map = system.H.map(_SAMPLES)
    V_map = system.V.map(_SAMPLES)
    tiled = np.tile(params[:, None], _SAMPLES)
    H = np.array(H_map(states[:n], states[n:], tiled)).ravel()
    V = np.array(V_map(states[:n], tiled)).ravel()
    kinetic = H - V

    def kinetic_at(t):
        x = solution.sol(t)
        return float(system.kinetic_energy(x[:n], x[n:], params))

    def gap_at(t):
        return float(system.V(solution.sol(t)[:n], params)) - Vbar

    rests = _count_rests(times, kinetic, kinetic_at, REST_TOL * max(abs(energy), 1e-300))
    gap = _refined_minimum(times, V - Vbar, gap_at)
    return Verification(
        closure_error=closure,
        energy_drift=float(np.max(np.abs(H - H0)) / max(abs(energy), 1e-300)),
        rest_points=rests,
        potential_gap=gap,
        symmetry_error=float(np.linalg.norm(solution.sol(period / 2)[:n] - (2 * qbar - q0))),
        equilibrium_error=float(np.linalg.norm(solution.sol(period / 4)[:n] - qbar)),
        steps=int(solution.t.size - 1),
        rtol=rtol,
        atol=atol,
    )


def _failed(rtol, atol, steps):
    nan = float("nan")
    return Verification(nan, nan, 0, nan, nan, nan, int(steps), rtol, atol)


def _local_minima(values):
    """Indices of local minima of a periodic sequence."""
    before, after = np.roll(values, 1), np.roll(values, -1)
    return np.flatnonzero((values <= before) & (values <= after))


def _refine(times, index, function):
    """Minimise `function` between the samples around `index` (periodic in the samples)."""
    step = times[1] - times[0]
    t = times[index]
    result = scipy.optimize.minimize_scalar(
        function, bounds=(t - step, t + step), method="bounded", options={"xatol": 1e-12 * step}
    )
    return min(float(result.fun), float(function(t)))


def _count_rests(times, kinetic, kinetic_at, tol):
    """Zeros of the kinetic energy per period, each found as a refined local minimum."""
    period = times[-1] + (times[1] - times[0])
    count = 0
    for index in _local_minima(kinetic):
        if kinetic[index] > 1e3 * tol + 1e-2 * np.max(kinetic):
            continue

        def wrapped(t):
            return kinetic_at(t % period)

        if _refine(times, index, wrapped) <= tol:
            count += 1
    return count


def _refined_minimum(times, values, function):
    period = times[-1] + (times[1] - times[0])
    index = int(np.argmin(values))
    return _refine(times, index, lambda t: function(t % period))
