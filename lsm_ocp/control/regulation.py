"""Periodic regulation: the real robot (the model plus viscous damping and a joint
torque) driven onto a mode, simulated, and what it costs.

The plant is

    M(q) qddot + C(q, qdot) qdot + grad V(q) = u - D qdot

(M, V of `plant`, default the model itself; D the joint damping, N m s/rad, or N s/m
for a prismatic joint). Two controllers, both using the model `system` and D:

* "orbit": orbital stabilisation, no time reference. With w = 2 pi / T of the mode, E
  its energy (J above the equilibrium) and (q*, qdot*) the point of the target orbit
  nearest to the state in the scaled phase norm (`reference.PhaseTable`),

      u = D qdot                                    damping compensation
          - k_E (w / E) (H(q, qdot) - E) M(q) qdot  energy regulation
          - M(q) (k_p (q - q*) + k_d (qdot - qdot*))   attraction to the orbit

  On the orbit of an exact model every term vanishes but D qdot: the steady torque
  only replaces what the damping takes. Energy regulation alone pumps no energy from
  exact rest at the equilibrium, where the nearest point of the orbit is not unique
  either: such a start is refused (start slightly displaced, or use "tracking").
* "tracking": computed torque on the time-indexed reference q_r(t) (starting at q0 at
  t = 0),

      u = M(q) (qddot_r - k_p (q - q_r) - k_d (qdot - qdot_r)) + C qdot + grad V + D qdot.

Gains (`gains={"energy": k_E, "stiffness": k_p, "damping": k_d}`, any subset): k_E
dimensionless, default 0.5 (H - E decays at about k_E w); k_p in 1/s^2, default w^2;
k_d in 1/s, default 2 w (critically damped error dynamics at the mode's frequency).

The closed loop is integrated by scipy's DOP853 at rtol = atol = 1e-11 (`RTOL`, `ATOL`),
with events at the plant's brake points (qdot_j crossing zero downwards in
sign(q0_j - q1_j) qdot_j, j the coordinate of largest swing: the plant passes q0's side)
and, with a torque limit, where a joint's torque reaches or leaves it.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from ..checks import check_count, positive
from ..continuation.family import Family
from ..errors import ModelError, SolveError
from ..io.export import write_table
from ..io.files import parse_record, read_document, stored_system, write_document
from ..model.system import MechanicalSystem
from ..orbit.mode import Mode
from ..progress import Meter
from .reference import REFERENCES, harmonic_table, natural_table
from .terms import Terms

__all__ = [
    "ATOL",
    "CONTROLLERS",
    "MAX_PERIODS",
    "RTOL",
    "SETTLING_TOL",
    "STEADY_PERIODS",
    "Regulation",
    "check_damping",
    "check_torque_limit",
    "regulate",
]

CONTROLLERS = ("orbit", "tracking")
RTOL = ATOL = 1e-11  # the closed-loop integration (DOP853)
SETTLING_TOL = 1e-6  # distance (rad or m, scaled phase norm) below which the plant has settled
STEADY_PERIODS = 5  # the steady-state figures are over the last 5 periods of the mode
DEFAULT_ENERGY_GAIN = 0.5
MAX_PERIODS = 1000
"""The most periods one run simulates. The default gains settle a lightly damped plant
within 5 periods and the steady figures are over the last STEADY_PERIODS = 5: 1000 are
200 times that, about 3 minutes on a 2-DoF model (0.2 s a period); 100000 would be 5
hours of one integration that reports nothing new."""
_GAINS = ("energy", "stiffness", "damping")


def regulate(
    system,
    target,
    damping,
    controller: str = "orbit",
    reference: str = "natural",
    plant=None,
    start=None,
    periods: int = 20,
    gains: dict | None = None,
    torque_limit=None,
    samples_per_period: int = 200,
    progress: bool = True,
) -> Regulation:
    """Simulate the plant regulated onto `target` and report what it costs.

    Parameters
    ----------
    system : MechanicalSystem, the model the controller uses
    target : a Mode of `system`, or (family, energy): `family.mode_at(energy)`
    damping : the plant's viscous joint damping D: a number (D = d I), (n,) (diagonal) or
        (n, n) symmetric positive semidefinite; N m s/rad (N s/m for a prismatic joint)
    controller : "orbit" (orbital stabilisation, no time reference) or "tracking"
        (computed torque on the time-indexed reference); see the module docstring
    reference : "natural" (the mode) or "harmonic" (the sinusoid between the same brake
        points with the same period; "tracking" only)
    plant : MechanicalSystem with the same coordinates (e.g. `system.with_params(...)`):
        what is simulated; default `system` (an exact model)
    start : (q, qdot) of the plant at t = 0; default at rest at the brake point q0
    periods : simulated time in periods of the mode, 1 .. MAX_PERIODS
    gains : {"energy": k_E, "stiffness": k_p (1/s^2), "damping": k_d (1/s)}, any subset;
        defaults 0.5, w^2, 2 w with w = 2 pi / T
    torque_limit : per-joint saturation |u_i| <= limit_i (N m or N), a number or (n,);
        where it is hit is recorded (`saturation_events`, `saturated`)
    samples_per_period : samples of the returned uniform time grid per period
    progress : True (default, as `trace_family`'s): what it simulates and the periods
        done (every tenth of them) on stderr

    The default gains are chosen so that a lightly damped plant started at rest inside
    the orbit (at half the brake point, or near the equilibrium) settles (distance <
    SETTLING_TOL) within 5 periods; tests/test_regulation.py checks this on a 2-DoF
    mode.

    Returns a `Regulation`. ValueError (TypeError for a non-number) for a bad option,
    ModelError for a target or plant of another model, SolveError if the integration
    fails (e.g. the plant diverges).
    """
    arguments = dict(locals())
    meter = Meter(arguments.pop("progress"))
    setup = _setup(**arguments)  # every argument, checked
    mode = setup.mode
    meter.stage(
        f"regulate: simulating {setup.periods} periods of {system.name} mode {mode.mode} at "
        f"E = {mode.energy:.6g} J ({setup.controller} controller) ..."
    )
    solution, torque = _simulate(setup, meter)
    meter.close()
    return _regulation(setup, solution, torque)


@dataclass(frozen=True)
class _Setup:
    """A checked request: the model, the plant (None: the model), the target mode, the
    reference table, the control law u(t, q, qdot) -> (u, M, b), the damping D (n, n), the
    saturation (n,) or None, the start state (2n,) and the time grid (K,) (s)."""

    system: MechanicalSystem
    plant: MechanicalSystem | None
    mode: Mode
    controller: str
    reference: str
    gains: dict
    damping: np.ndarray
    limit: np.ndarray | None
    table: object
    law: object
    floor: float
    start: np.ndarray
    grid: np.ndarray
    periods: int


def _setup(
    system,
    target,
    damping,
    controller,
    reference,
    plant,
    start,
    periods,
    gains,
    torque_limit,
    samples_per_period,
) -> _Setup:
    """Every argument of `regulate` checked, and the control law built."""
    if not isinstance(system, MechanicalSystem):
        raise TypeError(f"system must be a lsm_ocp.MechanicalSystem, got {system!r}.")
    mode = _target_mode(system, target)
    controller = _choice("controller", controller, CONTROLLERS)
    reference = _choice("reference", reference, REFERENCES)
    if controller == "orbit" and reference == "harmonic":
        raise ValueError(
            "the harmonic reference is not a motion of the model: the orbit controller "
            "(no time reference) cannot follow it. Use controller='tracking' with "
            "reference='harmonic', or reference='natural'."
        )
    n, w = system.n, 2 * np.pi / mode.period
    D, gains = check_damping(damping, n), _gains(gains, w)
    periods = check_count("periods", periods, 1, MAX_PERIODS)
    samples = _count("samples_per_period", samples_per_period, 8)
    q_start, qdot_start = _start(start, mode, n)
    model = Terms(system)
    if reference == "natural":
        table, harmonic = natural_table(mode, model), None
    else:
        table, harmonic = harmonic_table(mode)
    floor = float(system.V(mode.equilibrium, system.param_vector()))
    if controller == "orbit":
        _check_orbit_start(q_start, qdot_start, mode, table)
        energy = float(np.mean([model(x[:n], x[n:])[2] for x in table.x])) - floor
        law = _orbit_law(model, table, D, gains, energy + floor, energy, w, n)
    else:
        law = _tracking_law(model, table, harmonic, D, gains, n)
    return _Setup(
        system,
        _plant(system, plant),
        mode,
        controller,
        reference,
        gains,
        D,
        check_torque_limit(torque_limit, n),
        table,
        law,
        floor,
        np.concatenate([q_start, qdot_start]),
        np.linspace(0.0, periods * mode.period, periods * samples + 1),
        periods,
    )


def _simulate(setup: _Setup, meter: Meter):
    """The closed loop integrated by DOP853 at RTOL/ATOL over the grid, with the brake
    and saturation events: (scipy's solution, torque(t, x) -> (applied, commanded, M, b)).
    `meter` counts the periods the integration has reached."""
    n, D, limit, law = setup.system.n, setup.damping, setup.limit, setup.law
    plant_terms = None if setup.plant is None else Terms(setup.plant)
    reached = _PeriodCount(setup.periods, setup.mode.period, meter)

    def torque(t, x):
        u, M, b = law(t, x[:n], x[n:])
        return (u if limit is None else np.clip(u, -limit, limit)), u, M, b

    def rhs(t, x):
        reached(t)
        u, _, M, b = torque(t, x)
        q, qdot = x[:n], x[n:]
        if plant_terms is not None:
            M, b, _ = plant_terms(q, qdot)
        return np.concatenate([qdot, np.linalg.solve(M, u - D @ qdot - b)])

    events = _events(setup.mode, n, torque, limit)[0]
    duration = setup.grid[-1]
    solution = solve_ivp(
        rhs,
        (0.0, duration),
        setup.start,
        method="DOP853",
        t_eval=setup.grid,
        rtol=RTOL,
        atol=ATOL,
        events=events,
    )
    if solution.status != 0 or not np.all(np.isfinite(solution.y)):
        raise SolveError(
            f"the closed-loop integration stopped at t = {solution.t[-1]:.6g} s of "
            f"{duration:.6g} s: {solution.message}. The plant may diverge: lower the gains, "
            "start nearer the orbit, or raise the torque limit."
        )
    reached(duration)
    return solution, torque


class _PeriodCount:
    """Called with the integration's times: counts on `meter` each period reached."""

    def __init__(self, periods: int, period: float, meter: Meter):
        self.periods, self.period, self.meter, self.done = periods, period, meter, 0

    def __call__(self, t: float) -> None:
        done = min(self.periods, int(t / self.period * (1 + 1e-12)))
        for count in range(self.done + 1, done + 1):
            self.meter.count(count, self.periods, "regulate: period")
        self.done = max(self.done, done)


def _regulation(setup: _Setup, solution, torque) -> Regulation:
    """The `Regulation` of an integrated closed loop."""
    system, mode, grid = setup.system, setup.mode, setup.grid
    n, model = system.n, Terms(system)
    x = solution.y.T
    q, qdot = x[:, :n], x[:, n:]
    applied = np.array([torque(t, state)[0] for t, state in zip(grid, x, strict=True)])
    energy = np.array([model(a, b)[2] for a, b in zip(q, qdot, strict=True)]) - setup.floor
    brake_times = np.asarray(solution.t_events[0], dtype=float)
    _, j, sense = _events(mode, n, torque, setup.limit)
    return Regulation(
        system=system,
        plant=setup.plant,
        mode=mode,
        controller=setup.controller,
        reference=setup.reference,
        damping=setup.damping,
        gains=setup.gains,
        torque_limit=setup.limit,
        t=grid,
        q=q,
        qdot=qdot,
        torque=applied,
        energy=energy,
        distance=setup.table.distances(x),
        brake_times=brake_times[brake_times > 0.25 * mode.period],  # not the start itself
        saturation_events=_saturation_events(solution, setup.limit, system.coordinates, torque),
        brake_coordinate=j,
        brake_sense=sense,
        evaluations=int(solution.nfev),
    )


# -- the controllers ---------------------------------------------------------------------


def _orbit_law(model, table, D, gains, H_target, energy, w, n):
    """u(t, q, qdot) of the orbit controller (module docstring); H_target absolute (J)."""
    energy_gain = gains["energy"] * w / energy
    k_p, k_d = gains["stiffness"], gains["damping"]

    def law(t, q, qdot):
        M, b, H = model(q, qdot)
        _, nearest, _ = table.nearest(np.concatenate([q, qdot]))
        pull = energy_gain * (H - H_target) * qdot + k_p * (q - nearest[:n])
        u = D @ qdot - M @ (pull + k_d * (qdot - nearest[n:]))
        return u, M, b

    return law


def _tracking_law(model, table, harmonic, D, gains, n):
    k_p, k_d = gains["stiffness"], gains["damping"]

    def law(t, q, qdot):
        if harmonic is None:
            x_r = table.evaluate(t)
            q_r, qdot_r = x_r[:n], x_r[n:]
            qddot_r = model.acceleration(q_r, qdot_r, 0.0)
        else:
            q_r, qdot_r, qddot_r = harmonic(t)
        M, b, _ = model(q, qdot)
        u = M @ (qddot_r - k_p * (q - q_r) - k_d * (qdot - qdot_r)) + b + D @ qdot
        return u, M, b

    return law


# -- events --------------------------------------------------------------------------------


def _events(mode, n, torque, limit):
    """[brake event, saturation events...], the brake coordinate j and its sense."""
    swing = np.asarray(mode.q0) - np.asarray(mode.q1)
    j = int(np.argmax(np.abs(swing)))
    sense = 1.0 if swing[j] >= 0 else -1.0

    def brake(t, x):
        return sense * x[n + j]

    brake.direction = -1
    events = [brake]
    if limit is not None:
        for i in range(n):

            def saturation(t, x, i=i):
                return limit[i] - abs(torque(t, x)[1][i])

            events.append(saturation)
    return events, j, sense


def _saturation_events(solution, limit, coordinates, torque) -> list:
    if limit is None:
        return []
    out = []
    for i, (times, states) in enumerate(
        zip(solution.t_events[1:], solution.y_events[1:], strict=True)
    ):
        for t, x in zip(times, states, strict=True):
            # the limit is reached when |u| grows through it: just after, |u| > limit
            rate = torque(t, x)[1][i]
            out.append({"t": float(t), "joint": coordinates[i], "torque": float(rate)})
    out.sort(key=lambda e: e["t"])
    return out


# -- checks of the arguments -------------------------------------------------------------


def _target_mode(system, target):
    if isinstance(target, Mode):
        mode = target
    elif isinstance(target, (tuple, list)) and len(target) == 2:
        family, energy = target
        if not isinstance(family, Family):
            raise TypeError(f"target (family, energy): {family!r} is not a lsm_ocp.Family.")
        energy = positive("the target energy", energy, "J")
        mode = family.mode_at(energy)
    else:
        raise TypeError(
            f"target must be a lsm_ocp.Mode or (family, energy), got {type(target).__name__}."
        )
    if mode.system is None:
        raise ModelError("the target mode carries no model (an old file): it cannot be checked.")
    differences = mode.system.differences(system)
    if differences:
        raise ModelError(
            f"the target is a mode of {mode.system.name}, not of the model given "
            f"({system.name}): " + "; ".join(differences) + ". Regulate a mode of the "
            "controller's model, and give the real robot as plant=..."
        )
    return mode


def _choice(name, value, choices):
    if value not in choices:
        raise ValueError(
            f"{name} must be one of {', '.join(repr(c) for c in choices)}, got {value!r}."
        )
    return value


def check_damping(damping, n: int, name: str = "damping") -> np.ndarray:
    """The damping D as an (n, n) symmetric positive semidefinite matrix from a number
    (D = d I), (n,) (diagonal) or (n, n); TypeError or ValueError naming `name` (the
    argument, or the flag that gave it)."""
    try:
        array = np.asarray(damping, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(
            f"{name} must be a number, (n,) or (n, n) array, got {damping!r}."
        ) from None
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.shape == (n,):
        array = np.diag(array)
    if array.shape != (n, n):
        raise ValueError(
            f"{name} must be a number, {n} numbers (the diagonal) or an ({n}, {n}) matrix "
            f"for {n} coordinates, got {array.size} values of shape {array.shape}."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has values that are NaN or infinite: {damping!r}.")
    scale = max(1.0, float(np.max(np.abs(array))))
    if np.max(np.abs(array - array.T)) > 1e-12 * scale:
        raise ValueError(f"{name} must be a symmetric matrix, got\n{array}.")
    lowest = float(np.min(np.linalg.eigvalsh(array)))
    if lowest < -1e-12 * scale:
        raise ValueError(
            f"{name} must be positive semidefinite (a damper takes energy, it does not "
            f"give it): its smallest eigenvalue is {lowest:.6g} N m s/rad."
        )
    return (array + array.T) / 2


def _plant(system, plant):
    if plant is None or plant is system:
        return None
    if not isinstance(plant, MechanicalSystem):
        raise TypeError(f"plant must be a lsm_ocp.MechanicalSystem, got {plant!r}.")
    if plant.n != system.n or tuple(plant.coordinates) != tuple(system.coordinates):
        raise ModelError(
            f"the plant {plant.name} has coordinates {list(plant.coordinates)}, the model "
            f"{system.name} has {list(system.coordinates)}: the controller's torques and "
            "states would not match. The plant must have the model's coordinates (e.g. "
            "system.with_params(...))."
        )
    return None if not system.differences(plant) else plant


def _gains(gains, w) -> dict:
    out = {"energy": DEFAULT_ENERGY_GAIN, "stiffness": w**2, "damping": 2 * w}
    if gains is None:
        return out
    if not isinstance(gains, dict):
        raise TypeError(f"gains must be a dict with keys {list(_GAINS)}, got {gains!r}.")
    unknown = sorted(set(gains) - set(_GAINS))
    if unknown:
        raise ValueError(f"gains: unknown key(s) {unknown}; the gains are {list(_GAINS)}.")
    units = {"energy": "(dimensionless)", "stiffness": "1/s^2", "damping": "1/s"}
    for key, value in gains.items():
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError(f"gains[{key!r}] must be a number {units[key]}, got {value!r}.")
        if not math.isfinite(value) or value < 0:
            raise ValueError(
                f"gains[{key!r}] must be a finite number >= 0 {units[key]}, got {value!r}."
            )
        out[key] = float(value)
    return out


def check_torque_limit(limit, n: int, name: str = "torque_limit"):
    """The saturation (n,) of a positive number or n of them, or None; ValueError naming
    `name` (the argument, or the flag that gave it)."""
    if limit is None:
        return None
    array = np.asarray(limit, dtype=float)
    array = np.full(n, float(array)) if array.ndim == 0 else array
    if array.shape != (n,) or not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise ValueError(
            f"{name} must be a positive number or {n} positive numbers (N m or N), got {limit!r}."
        )
    return array


def _count(name, value, least):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
        raise ValueError(f"{name} must be an integer >= {least}, got {value!r}.")
    return int(value)


def _start(start, mode, n):
    if start is None:
        return np.array(mode.q0, dtype=float), np.zeros(n)
    try:
        q, qdot = start
        q, qdot = np.asarray(q, dtype=float), np.asarray(qdot, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"start must be (q, qdot), two arrays of {n} numbers.") from None
    if q.shape != (n,) or qdot.shape != (n,) or not np.all(np.isfinite(np.r_[q, qdot])):
        raise ValueError(f"start must be (q, qdot), two finite arrays of {n} numbers each.")
    return q.copy(), qdot.copy()


def _check_orbit_start(q, qdot, mode, table):
    swing = float(np.max(np.abs(np.asarray(mode.q0) - mode.equilibrium)))
    if np.all(qdot == 0) and np.max(np.abs(q - mode.equilibrium)) <= 1e-9 * swing:
        raise ValueError(
            "the orbit controller cannot start from exact rest at the equilibrium: there is "
            "no velocity to pump energy through, and the nearest point of the orbit is not "
            "unique. Start slightly displaced (e.g. start=(qbar + 0.01 * (mode.q0 - qbar), "
            "0 * qbar)) or with a small velocity, or use controller='tracking'."
        )


# -- the result ------------------------------------------------------------------------------


def _window(t, period):
    """The samples of the last STEADY_PERIODS periods (all of a shorter run)."""
    return t >= t[-1] - STEADY_PERIODS * period - 1e-9 * period


def _mean(t, values):
    """Time mean over t by the trapezoidal rule (spectral for periodic samples)."""
    mean = np.trapezoid(values, t, axis=0) / (t[-1] - t[0])
    return float(mean) if np.ndim(mean) == 0 else mean


@dataclass
class Regulation:
    """A simulated regulation onto `mode` (see `regulate`).

    On the uniform grid t (K,) (s): q, qdot (K, n) of the plant, torque (K, n) the
    applied (saturated) joint torque u (N m or N), energy (K,) the model's H above the
    equilibrium (J), distance (K,) to the reference orbit in the scaled phase norm
    sqrt(|dq|^2 + |dqdot / w|^2), w = 2 pi / T (rad or m).
    brake_times: the plant's brake points (integration events); saturation_events: where
    a joint's torque crossed its limit ({"t", "joint", "torque"}); damping (n, n);
    gains: the values used; plant: the simulated model (None: `system` itself).
    """

    system: object
    plant: object
    mode: object
    controller: str
    reference: str
    damping: np.ndarray
    gains: dict
    torque_limit: np.ndarray | None
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    torque: np.ndarray
    energy: np.ndarray
    distance: np.ndarray
    brake_times: np.ndarray
    saturation_events: list = field(default_factory=list)
    brake_coordinate: int = 0
    brake_sense: float = 1.0
    evaluations: int = 0

    @property
    def period(self) -> float:
        return float(self.mode.period)

    @property
    def steady(self) -> np.ndarray:
        """(K,) bool: the samples of the last 5 periods (`STEADY_PERIODS`)."""
        return _window(self.t, self.period)

    @property
    def settling_time(self) -> float:
        """First time from which the distance stays below SETTLING_TOL (1e-6) to the end
        (s); NaN if it does not settle."""
        above = np.nonzero(self.distance >= SETTLING_TOL)[0]
        if above.size == 0:
            return 0.0
        if above[-1] == self.t.size - 1:
            return float("nan")
        return float(self.t[above[-1] + 1])

    @property
    def torque_rms(self) -> np.ndarray:
        """(n,) RMS of each joint's torque over the last 5 periods (N m or N)."""
        s = self.steady
        return np.sqrt(_mean(self.t[s], self.torque[s] ** 2))

    @property
    def torque_rms_total(self) -> float:
        """sqrt(mean |u|^2) over the last 5 periods (the joints together)."""
        return float(np.sqrt(np.sum(self.torque_rms**2)))

    @property
    def torque_peak(self) -> np.ndarray:
        """(n,) largest |torque| of each joint over the last 5 periods."""
        return np.max(np.abs(self.torque[self.steady]), axis=0)

    @property
    def power_in(self) -> float:
        """Mean of u . qdot over the last 5 periods (W)."""
        s = self.steady
        return _mean(self.t[s], np.einsum("ki,ki->k", self.torque[s], self.qdot[s]))

    @property
    def dissipated(self) -> float:
        """Mean of qdot^T D qdot over the last 5 periods (W)."""
        s = self.steady
        qdot = self.qdot[s]
        return _mean(self.t[s], np.einsum("ki,ij,kj->k", qdot, self.damping, qdot))

    @property
    def measured_period(self) -> float:
        """Time between the plant's last two brake points (s); NaN with fewer than two."""
        if self.brake_times.size < 2:
            return float("nan")
        return float(self.brake_times[-1] - self.brake_times[-2])

    @property
    def period_error(self) -> float:
        """(measured_period - T) / T."""
        return (self.measured_period - self.period) / self.period

    @property
    def saturated(self) -> np.ndarray:
        """(n,) share of the samples at which each joint's torque is at its limit."""
        if self.torque_limit is None:
            return np.zeros(self.q.shape[1])
        return np.mean(np.abs(self.torque) >= self.torque_limit * (1 - 1e-12), axis=0)

    def summary(self) -> str:
        mode, coordinates = self.mode, self.system.coordinates
        plant = "the model" if self.plant is None else f"{self.plant.name} ({_param_text(self)})"
        D = np.diag(self.damping) if _diagonal(self.damping) else self.damping.ravel()
        lines = [
            f"{self.system.name} mode {mode.mode} at E = {mode.energy:.8g} J (T = "
            f"{mode.period:.10g} s): {self.controller} controller, {self.reference} reference",
            f"  plant {plant}, damping {_vector(D)}; gains k_E = {self.gains['energy']:.4g}, "
            f"k_p = {self.gains['stiffness']:.4g} 1/s^2, k_d = {self.gains['damping']:.4g} 1/s",
            f"  {self.t[-1] / self.period:.4g} periods; distance at the end "
            f"{self.distance[-1]:.2e}, settling time (distance < {SETTLING_TOL:g}) "
            + (
                "not reached"
                if math.isnan(self.settling_time)
                else f"{self.settling_time:.4g} s ({self.settling_time / self.period:.3g} periods)"
            ),
            f"  over the last {min(STEADY_PERIODS, round(self.t[-1] / self.period))} periods: "
            "torque RMS "
            + ", ".join(f"{c} {v:.4g}" for c, v in zip(coordinates, self.torque_rms, strict=True))
            + f" (total {self.torque_rms_total:.4g}), peak "
            + ", ".join(f"{v:.4g}" for v in self.torque_peak),
            f"  power in {self.power_in:.6g} W, dissipated {self.dissipated:.6g} W; per period "
            f"{self.power_in * self.period:.6g} J in, {self.dissipated * self.period:.6g} J lost",
            f"  energy at the end {self.energy[-1]:.10g} J; measured period "
            f"{self.measured_period:.10g} s (error {self.period_error:.2e})",
        ]
        if self.torque_limit is not None:
            lines.append(
                f"  torque limit {_vector(self.torque_limit)}: {len(self.saturation_events)} "
                "crossings, saturated share "
                + ", ".join(
                    f"{c} {v:.1%}" for c, v in zip(coordinates, self.saturated, strict=True)
                )
            )
        return "\n".join(lines)

    # -- files -----------------------------------------------------------------------------

    _ARRAYS = ("damping", "t", "q", "qdot", "torque", "energy", "distance", "brake_times")

    def to_dict(self) -> dict:
        return {
            "controller": self.controller,
            "reference": self.reference,
            "gains": dict(self.gains),
            "torque_limit": None if self.torque_limit is None else self.torque_limit.tolist(),
            **{name: np.asarray(getattr(self, name)).tolist() for name in self._ARRAYS},
            "saturation_events": list(self.saturation_events),
            "brake_coordinate": self.brake_coordinate,
            "brake_sense": self.brake_sense,
            "evaluations": self.evaluations,
            "mode": self.mode.to_dict(),
            "model": self.system.serialize(),
            "plant": None if self.plant is None else self.plant.serialize(),
        }

    def save(self, path, overwrite: bool = False) -> Path:
        """Write the regulation with its model, its plant and its target mode as one JSON
        document (kind "regulation"), atomically; an existing file only with overwrite."""
        write_document(path, "regulation", self.to_dict(), overwrite=overwrite)
        return Path(path)

    @classmethod
    def load(cls, path, system=None) -> Regulation:
        """A regulation written by `save`, of the model stored with it; a `system` given
        must be that model (FileError saying what differs)."""
        data = read_document(path, "regulation")
        stored = stored_system(path, data.get("model"), system)
        return parse_record(path, "the regulation", lambda: cls._from_dict(data, stored))

    @classmethod
    def _from_dict(cls, data, stored) -> Regulation:
        arrays = {name: np.asarray(data[name], dtype=float) for name in cls._ARRAYS}
        for name in ("q", "qdot", "torque"):
            arrays[name] = arrays[name].reshape(-1, stored.n)
        limit = data["torque_limit"]
        return cls(
            system=stored,
            plant=None if data["plant"] is None else MechanicalSystem.deserialize(data["plant"]),
            mode=Mode.from_dict(data["mode"], stored),
            controller=data["controller"],
            reference=data["reference"],
            gains=dict(data["gains"]),
            torque_limit=None if limit is None else np.asarray(limit, dtype=float),
            saturation_events=list(data["saturation_events"]),
            brake_coordinate=int(data["brake_coordinate"]),
            brake_sense=float(data["brake_sense"]),
            evaluations=int(data.get("evaluations", 0)),
            **arrays,
        )

    def trajectory(self) -> dict:
        """The README's trajectory layout plus the torques: {"t", "q", "qdot", "p",
        "energy", "u", "coordinates"}; p = M(q) qdot of the plant."""
        plant = Terms(self.system if self.plant is None else self.plant)
        p = np.array([plant(a, b)[0] @ b for a, b in zip(self.q, self.qdot, strict=True)])
        return {
            "t": self.t,
            "q": self.q,
            "qdot": self.qdot,
            "p": p.reshape(self.q.shape),
            "energy": self.energy,
            "u": self.torque,
            "coordinates": np.array(self.system.coordinates, dtype=str),
        }

    def export(self, path, overwrite: bool = False) -> Path:
        """Write `trajectory()` as CSV (columns t, q_*, qdot_*, p_*, energy, u_*) or npz
        (arrays of the same names), by the suffix of `path`."""
        return write_table(self.trajectory(), path, overwrite)


# -- helpers -------------------------------------------------------------------------------


def _diagonal(matrix) -> bool:
    return bool(np.all(matrix == np.diag(np.diag(matrix))))


def _vector(values) -> str:
    values = np.ravel(values)
    return f"{values[0]:.4g}" if np.all(values == values[0]) else _fmt(values)


def _fmt(values) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"


def _param_text(regulation) -> str:
    ours, theirs = regulation.system.params, regulation.plant.params
    changed = [k for k in theirs if not np.allclose(ours.get(k, np.nan), theirs[k])]
    return ", ".join(f"{k} = {_vector(theirs[k])}" for k in changed) or "another model"
