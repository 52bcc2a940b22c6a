"""Checks of a brake trajectory that are independent of the collocation.

The found initial condition (q0, p = 0) is integrated over one period with a method
unrelated to the collocation, using only the explicit vector field xdot = f(x):
CasADi's CVODES (variable-order Adams, compiled right-hand side; the default, a few ms
per mode) or scipy's DOP853 (explicit Runge-Kutta of order 8). Both at
rtol = atol = 1e-12 by default. Nothing of the collocation solution but q0 and the
period enters. The states are sampled 1024 times per period; energies are evaluated on
every 4th sample, and rest points and the potential gap refined by cubic Hermite
interpolation between samples (states and slopes known).

On strongly unstable orbits one period amplifies any error by the largest Floquet
multiplier |mu|, and once |mu| eps exceeds the closure tolerance no closure test in
double precision can pass. The segment test (`segment_check`) is well conditioned: the
orbit's states at K equally spaced times (K from the multipliers, |mu|^(1/K) at most
`VerifyOptions.segment_growth`, 10 by default) are
integrated segment by segment, compared at the segment ends, then polished by multiple
shooting (`shooting.polish_segments`) into a true orbit nearby, whose distance to the
given orbit and whose own defects decide (`VerifyOptions.segment_tol`, relative to the
state scale). Every Verification records the closure and segment tolerances it is
judged by (`Verification.passed`); the module's constants are only their defaults.

Many orbits at once (`verify_orbits`): one CVODES integration of the orbits stacked, each
in its own time scale, and their measures evaluated together; what is not clearly
passing there is verified alone by `verify_orbit`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import casadi as cs
import numpy as np
import scipy.integrate

from ..errors import SolveError
from ..numerics.calls import BufferedFunction, adams_flow, buffered, variational_flow
from ..numerics.shooting import polish_segments
from .brake import BrakeKind

__all__ = [
    "CLOSURE_TOL",
    "ESCALATION",
    "METHODS",
    "SAMPLE_TOL",
    "SEGMENT_TOL",
    "SegmentCheck",
    "Verification",
    "VerifyOptions",
    "floquet_multipliers",
    "orbit_motion",
    "segment_check",
    "segment_count",
    "unverified",
    "verify_orbit",
    "verify_orbits",
    "verify_segments",
]

CLOSURE_TOL = 1e-8  # a mode counts as verified with closure_error at most this
SEGMENT_TOL = 1e-8  # or with polished defect and polish distance (relative) at most this
SEGMENT_GROWTH = 10.0  # K segments with |mu_max|^(1/K) at most this
MIN_SEGMENTS = 4  # so that T/4 and T/2 are segment ends
_FALLBACK_SEGMENTS = 32  # where the multipliers cannot be computed
SAMPLE_TOL = 1e-12  # rtol = atol of the integration behind Mode.sample (`orbit_motion`)
REST_TOL = 1e-8  # kinetic energy / energy below which the system is at rest
METHODS = ("cvodes", "dop853", "auto")
# "auto": the fast integrator first, then tighter ones while the closure exceeds closure_tol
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
BATCH_MARGIN = 0.5  # a batched closure passes clearly at most this x closure_tol
REST_MARGIN = 10.0  # and its rest candidates lie this factor off the REST_TOL threshold
_BATCH_QUANTUM = 8  # batches padded to a multiple of this (fewer integrators to build)
_STACK_LIMIT = 4096  # instructions of the stacked vector field expanded in SX
_SAMPLES = 1024  # per period, a multiple of 4 so that T/4 and T/2 are samples
_STRIDE = 4  # energies on every 4th sample; their minima are refined on all samples
_ZOOM_POINTS, _ZOOMS = 33, 3


@dataclass(frozen=True)
class VerifyOptions:
    """How a trace verifies its modes (a value, stored in family files).

    closure_tol : largest closure |x(T) - x(0)| of a verified mode
    segment_tol : largest polished defect and polish distance (relative) of the segment test
    segment_growth : K segments with |mu_max|^(1/K) at most this
    tol : rtol = atol of the CVODES integration of a closure
    batch_margin : a batched closure passes clearly at most this x closure_tol
    """

    closure_tol: float = CLOSURE_TOL
    segment_tol: float = SEGMENT_TOL
    segment_growth: float = SEGMENT_GROWTH
    tol: float = 1e-12
    batch_margin: float = BATCH_MARGIN

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data) -> VerifyOptions:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown verify options {unknown}")
        return cls(**{k: float(v) for k, v in data.items()})


@dataclass
class Verification:
    """Independent integration of (q0, 0) over one period T.

    closure_error : |x(T) - x(0)| with x = (q, p) (rad, kg m^2/s mixed, as the state)
    energy_drift : max_t |H(t) - H(0)| / E, E the energy above the equilibrium
    rest_points : number of zeros of p per period (2 for a brake trajectory)
    potential_gap : min_t V(q(t)) - V(qbar) in J (0 for an orbit through qbar)
    symmetry_error : |q(T/2) - (2 qbar - q0)| (0 for a Rosenberg mode)
    equilibrium_error : |q(T/4) - qbar| (0 for a Rosenberg mode)
    method, rtol, atol : the integrator and its tolerances (of the full-period closure)

    The segment test (`segment_check`, only where the closure fails; else these keep
    their defaults, as in records written before it existed):
    segments : K, the number of segments of one period (0: not run)
    segment_defect : max_k |phi(x_k) - x_{k+1}| / scale over the K segments started from
        the collocation's states x_k, scale = max(1, max_k |x_k|)
    polished_defect : the same for the states polished by multiple shooting
    polish_distance : max(max_k |x_k polished - x_k| / scale, |T polished - T| / T)
    max_multiplier : the largest Floquet multiplier's modulus, which set K
    decided_by : "closure" or "segments", the test `passed` reads; with "segments" the
        energy drift, rest points, potential gap and symmetry errors are those of the
        polished orbit integrated segment by segment
    batch : how many orbits were integrated together for the closure (`verify_orbits`;
        1: alone)
    closure_tol, segment_tol : the tolerances `passed` judges by (`VerifyOptions`'; older
        records without them read the defaults)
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
    segments: int = 0
    segment_defect: float | None = None
    polished_defect: float | None = None
    polish_distance: float | None = None
    max_multiplier: float | None = None
    decided_by: str = "closure"
    batch: int = 1
    closure_tol: float = CLOSURE_TOL
    segment_tol: float = SEGMENT_TOL

    @property
    def passed(self) -> bool:
        """Two rest points per period and: closure within closure_tol (decided by the
        closure), or polished defect and polish distance both within segment_tol (decided
        by the segments)."""
        if self.rest_points != 2:
            return False
        if self.decided_by == "segments":
            return bool(
                self.polished_defect is not None
                and self.polish_distance is not None
                and self.polished_defect <= self.segment_tol
                and self.polish_distance <= self.segment_tol
            )
        return bool(self.closure_error <= self.closure_tol)

    def to_dict(self) -> dict:
        return {**asdict(self), "passed": self.passed}

    @classmethod
    def from_dict(cls, data) -> Verification:
        """From `to_dict`'s output, or from an older record without the segment fields."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def verify_orbit(
    system,
    q0,
    period: float,
    qbar,
    params=None,
    rtol: float | None = None,
    atol: float | None = None,
    method: str = "cvodes",
    options: VerifyOptions | None = None,
) -> Verification:
    """Integrate (q0, 0) over `period` (s) and measure closure, energy and rest points.

    q0, qbar : (n,) brake point and equilibrium; params : stacked parameters (the
    system's defaults if omitted); rtol, atol : of the integrator (default options.tol);
    method : "cvodes", "dop853", or "auto" (the ladder `ESCALATION` of methods and
    tolerances, `rtol`/`atol` ignored, stopping at the first that closes within
    options.closure_tol); options : `VerifyOptions` (default the defaults), whose
    tolerances the Verification records and is judged by.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}.")
    options = options or VerifyOptions()
    if method == "auto":
        for rung, tol in ESCALATION:
            result = verify_orbit(system, q0, period, qbar, params, tol, tol, rung, options)
            if result.closure_error <= options.closure_tol:
                break
        return result
    rtol = options.tol if rtol is None else rtol
    atol = options.tol if atol is None else atol
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    n = system.n
    q0, qbar = np.asarray(q0, dtype=float), np.asarray(qbar, dtype=float)
    x0 = np.concatenate([q0, np.zeros(n)])
    states = _integrate(system, x0, period, params, rtol, atol, method)  # (2n, S + 1)
    failed = states is None or not np.all(np.isfinite(states))
    return Verification(
        closure_error=float("nan") if failed else float(np.linalg.norm(states[:, -1] - x0)),
        **_measures(system, states, period, qbar, params),
        method=method,
        rtol=rtol,
        atol=atol,
        **_tolerances(options),
    )


def _tolerances(options: VerifyOptions) -> dict:
    """The Verification fields of the tolerances in `options` it is judged by."""
    return {"closure_tol": options.closure_tol, "segment_tol": options.segment_tol}


def _padded(count: int) -> int:
    """The batch size that serves `count` orbits: 1 for one, else a multiple of
    _BATCH_QUANTUM (fewer integrators and maps to build)."""
    return 1 if count == 1 else -(-count // _BATCH_QUANTUM) * _BATCH_QUANTUM


def unverified() -> Verification:
    """The Verification of a mode not verified yet (a trace's provisional mode, verified
    later with its chunk by `verify_orbits`): NaN measures, no rest points, not passed."""
    return Verification(
        closure_error=float("nan"), **_NO_MEASURES, method="none", rtol=0.0, atol=0.0
    )


def verify_orbits(
    system,
    q0s,
    periods,
    qbar,
    params=None,
    tol: float | None = None,
    alone: bool = True,
    options: VerifyOptions | None = None,
) -> list[Verification | None]:
    """`verify_orbit` of K orbits at once: each (q0_k, 0) integrated over its T_k (s).

    q0s : (K, n) brake points; periods : (K,) s; qbar : (n,); params as in
    `verify_orbit`. Returns K Verifications in order. The orbits are stacked into one
    system, x_k' = T_k f(x_k) on tau in [0, 1], integrated by one CVODES (Adams) call
    and measured together (one mapped call of the energies on all samples, every rest
    candidate and minimum of V refined together).

    Tolerances: the K orbits share CVODES's steps and its error test, a weighted RMS
    norm over all 2nK components, in which one orbit's error would be diluted by
    sqrt(K). Integrated at rtol = atol = tol / sqrt(K), a stacked norm at most 1 bounds
    the RMS norm of each orbit's own block at tol by 1 (a block's sum of squares is at
    most the total): the test each orbit passes when `verify_orbit` integrates it alone
    at tol, and the shared steps are only smaller. An orbit passes clearly with two rest
    points, every rest candidate a factor REST_MARGIN off the REST_TOL threshold, and a
    closure at most batch_margin x closure_tol; every other orbit (all of them where the
    stacked integration fails) is verified again alone (`verify_orbit`, CVODES at tol)
    and gets that Verification (`batch` 1), so no verdict is weaker than the one-orbit
    path's; with `alone` False it gets None instead (for a caller that verifies alone
    only up to the first failure). Batches of several orbits are padded to a multiple of
    8 (copies of the first); one integrator is built per system, padded size and
    tolerance. `options` (default `VerifyOptions()`) give tol (unless `tol` is given),
    batch_margin and the tolerances every Verification records and is judged by.
    """
    options = options or VerifyOptions()
    tol = options.tol if tol is None else tol
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    q0s = np.atleast_2d(np.asarray(q0s, dtype=float))
    periods = np.atleast_1d(np.asarray(periods, dtype=float))
    qbar = np.asarray(qbar, dtype=float)
    found = _clearly_passing(system, q0s, periods, qbar, params, tol, options)
    if not alone:
        return found
    return [
        check or verify_orbit(system, q0s[k], periods[k], qbar, params, tol, tol, options=options)
        for k, check in enumerate(found)
    ]


def _clearly_passing(system, q0s, periods, qbar, params, tol, options) -> list:
    """The Verifications of the orbits that pass clearly when integrated together (the
    batch padded to `_padded` orbits, at tol / sqrt(size)), None for the others."""
    count = len(periods)
    if not count:
        return []
    size = _padded(count)
    batch_tol = tol / math.sqrt(size)
    q0s_padded = np.vstack([q0s, np.repeat(q0s[:1], size - count, axis=0)])
    periods_padded = np.r_[periods, np.repeat(periods[:1], size - count)]
    x0 = np.hstack([q0s_padded, np.zeros_like(q0s_padded)])  # (size, 2n)
    states = _integrate_batch(system, x0, periods_padded, params, batch_tol)
    found = [None] * count
    finite = np.all(np.isfinite(states[:count]), axis=(1, 2)) if states is not None else []
    good = np.flatnonzero(finite)
    if good.size:
        measures, clear = _batch_measures(system, states[good], periods[good], qbar, params)
        closures = np.linalg.norm(states[good, :, -1] - x0[good], axis=1)
        for k, closure, measured, sure in zip(good, closures, measures, clear, strict=True):
            check = Verification(
                closure_error=float(closure),
                **measured,
                method="cvodes",
                rtol=batch_tol,
                atol=batch_tol,
                batch=size,
                **_tolerances(options),
            )
            if sure and check.passed and closure <= options.batch_margin * options.closure_tol:
                found[k] = check
    return found


_NO_MEASURES = {  # of an integration that failed
    "energy_drift": float("nan"),
    "rest_points": 0,
    "potential_gap": float("nan"),
    "symmetry_error": float("nan"),
    "equilibrium_error": float("nan"),
}


def _measures(system, states, period, qbar, params) -> dict:
    """energy_drift, rest_points, potential_gap, symmetry_error and equilibrium_error of
    one period sampled at the S + 1 times k T / S (states (2n, S + 1), column 0 the brake
    point (q0, 0)); `_NO_MEASURES` if states is None or not finite."""
    if states is None or not np.all(np.isfinite(states)):
        return dict(_NO_MEASURES)
    measures, _ = _batch_measures(system, states[None], np.array([period]), qbar, params)
    return measures[0]


def _batch_measures(system, states, periods, qbar, params) -> tuple[list[dict], np.ndarray]:
    """The measures of `_measures` of K orbits together, states (K, 2n, S + 1) (finite)
    and periods (K,) s: K dicts, and (K,) bool, whether each rest count is clear (every
    rest candidate's kinetic energy a factor REST_MARGIN off the threshold)."""
    K, nx, _ = states.shape
    n = nx // 2
    columns = states[:, :, :_SAMPLES:_STRIDE].transpose(1, 0, 2).reshape(nx, -1)
    batch = _padded(K) * (_SAMPLES // _STRIDE)
    energies = _in_batches(
        lambda x, params: np.vstack(_energies(_mapped(system, "energies", batch), x, params)),
        columns,
        batch,
        params,
    )
    kinetic, V = (np.reshape(a, (K, -1)) for a in energies)
    H = kinetic + V
    Vbar = _potential(system, qbar, params)
    energy = np.maximum(np.abs(H[:, 0] - Vbar), 1e-300)
    threshold = REST_TOL * energy[:, None]
    candidates = (
        (kinetic <= np.roll(kinetic, 1, axis=1))
        & (kinetic <= np.roll(kinetic, -1, axis=1))
        & (kinetic <= 1e-2 * np.max(kinetic, axis=1, keepdims=True))
    )
    # a sample at rest is a rest point; the others may dip to rest between samples
    sampled = candidates & (kinetic <= threshold)
    orbits, indices = np.nonzero(candidates & ~sampled)
    everyone = np.arange(K)
    minima = _Orbits(system, states, periods, params).refined_minima(
        np.r_[orbits, everyone],
        _STRIDE * np.r_[indices, np.argmin(V, axis=1)],
        np.r_[np.zeros(orbits.size, dtype=int), np.ones(K, dtype=int)],
    )
    dips = minima[: orbits.size] / (REST_TOL * energy[orbits])
    rests = np.sum(sampled, axis=1) + np.bincount(orbits[dips <= 1.0], minlength=K)
    near = (1 / REST_MARGIN < dips) & (dips < REST_MARGIN)
    clear = ~np.any(sampled & (kinetic > threshold / REST_MARGIN), axis=1)
    clear &= np.bincount(orbits[near], minlength=K) == 0
    q0 = states[:, :n, 0]
    symmetry = np.linalg.norm(states[:, :n, _SAMPLES // 2] - (2 * qbar - q0), axis=1)
    equilibrium = np.linalg.norm(states[:, :n, _SAMPLES // 4] - qbar, axis=1)
    drift = np.max(np.abs(H - H[:, :1]), axis=1) / energy
    measures = [
        {
            "energy_drift": float(drift[k]),
            "rest_points": int(rests[k]),
            "potential_gap": float(minima[orbits.size + k] - Vbar),
            "symmetry_error": float(symmetry[k]),
            "equilibrium_error": float(equilibrium[k]),
        }
        for k in range(K)
    ]
    return measures, clear


def floquet_multipliers(system, q0, period: float, params=None, tol: float = 1e-11) -> np.ndarray:
    """Eigenvalues of the monodromy matrix d x(T) / d x(0) at (q0, 0), sorted by modulus.

    Two are 1 (time shift and energy); the others come in pairs (lambda, 1 / lambda) and
    measure stability: a modulus above 1 amplifies any error by that factor per period.
    """
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    nx = 2 * system.n
    start = np.r_[np.asarray(q0, dtype=float), np.zeros(system.n), np.eye(nx).ravel(order="F")]
    final = variational_flow(system, tol)(x0=start, p=np.r_[period, params])[0]
    multipliers = np.linalg.eigvals(final[nx:].reshape(nx, nx, order="F"))
    return multipliers[np.argsort(np.abs(multipliers))]


def orbit_motion(system, q0, period: float, params=None, anchors=None, tol: float = SAMPLE_TOL):
    """state(times) -> (q, p), each (len(times), n), for times in [0, period] (s): a brake
    orbit by DOP853 dense output (rtol = atol = `tol`), independent of any collocation.

    Without `anchors`: from (q0, 0) over [0, T/2]; the second half by the time reversal
    of a brake orbit, x(T - s) = (q(s), -p(s)). With `anchors` (2n, K), the orbit's
    states at t_k = k T / K (the segment test's multiple-shooting polish): each time from
    the anchor at or before it, so that no integration runs longer than T / K however
    unstable the orbit is. SolveError if an integration fails.
    """
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    n, period = system.n, float(period)
    if anchors is None:
        x0 = np.r_[np.asarray(q0, dtype=float), np.zeros(n)]
        pieces, h = [_dense(system, x0, period / 2, params, tol)], period / 2
    else:
        anchors = np.asarray(anchors, dtype=float)
        h = period / anchors.shape[1]
        pieces = [_dense(system, x, h, params, tol) for x in anchors.T]

    def state(times):
        times = np.atleast_1d(np.asarray(times, dtype=float))
        reversed_ = anchors is None and times > period / 2
        times = np.where(reversed_, period - times, times)
        index = np.clip((times // h).astype(int), 0, len(pieces) - 1)
        x = np.empty((times.size, 2 * n))
        for k in np.unique(index):
            inside = index == k
            x[inside] = pieces[k](times[inside] - k * h).T
        x[reversed_, n:] *= -1
        return x[:, :n], x[:, n:]

    return state


def _dense(system, x0, duration, params, tol):
    """The DOP853 dense output over [0, duration] from x0; SolveError on failure."""
    solution = _dop853(system, x0, duration, params, tol, tol, dense_output=True)
    if not solution.success:
        raise SolveError(f"integrating the orbit failed ({solution.message}).")
    return solution.sol


# -- the segment test ------------------------------------------------------------------


def segment_count(multiplier: float, growth: float = SEGMENT_GROWTH) -> int:
    """K: the smallest power of 2, at least MIN_SEGMENTS (and at most the 1024 samples of
    a period), with |multiplier|^(1/K) <= growth."""
    needed = math.log(max(abs(float(multiplier)), 1.0)) / math.log(growth)
    count = MIN_SEGMENTS
    while count < needed and count < _SAMPLES:
        count *= 2
    return count


@dataclass
class SegmentCheck:
    """What `segment_check` found: its `verification`, the K segment start times `times`
    (s), the states there `starts` (2n, K, from the orbit given), the `polished` ones
    (2n, K; None if the multiple-shooting Newton failed) and their `period`, and the
    relative defect of every segment, (K,) each (`polished_defects` None without polish).
    Segment k runs from times[k] to times[k] + T / K; its defect compares its end with
    the next start (the first one for the last segment)."""

    verification: Verification
    times: np.ndarray
    starts: np.ndarray
    polished: np.ndarray | None
    period: float
    defects: np.ndarray
    polished_defects: np.ndarray | None

    @property
    def q0(self) -> np.ndarray:
        """The brake point at t = 0 (polished if the polish succeeded)."""
        states = self.starts if self.polished is None else self.polished
        return states[: states.shape[0] // 2, 0].copy()

    @property
    def q1(self) -> np.ndarray:
        """The brake point at t = T/2 (polished if the polish succeeded)."""
        states = self.starts if self.polished is None else self.polished
        return states[: states.shape[0] // 2, states.shape[1] // 2].copy()


def segment_check(
    system,
    sample,
    period: float,
    qbar,
    energy: float | None = None,
    params=None,
    kind: BrakeKind | str = BrakeKind.HALF,
    segments: int | None = None,
    multiplier: float | None = None,
    closure: Verification | None = None,
    method: str = "cvodes",
    rtol: float = 1e-12,
    atol: float = 1e-12,
    options: VerifyOptions | None = None,
) -> SegmentCheck:
    """The segment test of a brake orbit, well conditioned however unstable the orbit.

    sample : times -> (q, p), each (len(times), n), the orbit to check over one period
        (e.g. `Mode.collocation_sample`); period : T (s); qbar : (n,)
    energy : J above V(qbar) (default V(q(0)) - V(qbar)); kind : "half" or "quarter"
        (Rosenberg, q(T/4) = qbar), the brake condition the polish keeps
    segments : K, a power of 2 from 4 to 1024; by default `segment_count` of the largest
        Floquet multiplier (`multiplier`, computed by `floquet_multipliers` if omitted),
        so that an error grows by at most options.segment_growth within one segment
    closure : a full-period Verification of the same orbit, whose closure (and its
        method and tolerances) is reported; by default one is run on the polished orbit
        (`verify_orbit` with `method`, `rtol`, `atol`)
    method, rtol, atol : the segments' integrator, "cvodes" (Adams) or "dop853" (scipy),
        on the explicit vector field f only
    options : `VerifyOptions` (segment_growth, the tolerances the Verification is judged by)

    The segments started from `sample` at t_k = k T / K give the collocation's defects;
    those of the orbit polished by multiple shooting (`_polished_orbit`), and its energy
    drift, rest points, potential gap and symmetry errors (integrated values), go into
    the Verification with decided_by = "segments".
    """
    kind, options = _checked_segment_kind(kind, method), options or VerifyOptions()
    params = system.param_vector() if params is None else np.asarray(params, dtype=float)
    qbar = np.asarray(qbar, dtype=float)
    q_first = np.asarray(sample(np.zeros(1))[0], dtype=float)[0]
    K, multiplier = _segment_plan(system, q_first, period, params, segments, multiplier, options)
    times = np.arange(K) * (period / K)
    starts = _states_at(sample, times)
    ends, run = _segments(system, starts, period, params, method, rtol, atol)
    defects = _defects(starts, ends, _state_scale(starts))
    Vbar = _potential(system, qbar, params)
    energy = _potential(system, q_first, params) - Vbar if energy is None else float(energy)
    brake = (qbar, energy, Vbar, kind is BrakeKind.QUARTER)
    polish = _polished_orbit(system, starts, period, brake, params, method, rtol, atol)
    if closure is None:
        q0 = q_first if polish.states is None else polish.states[: system.n, 0]
        closure = verify_orbit(system, q0, polish.period, qbar, params, rtol, atol, method, options)
    run = run if polish.run is None else polish.run
    measures = _measures(system, run, polish.period, qbar, params)
    verification = _segment_verification(closure, measures, K, defects, polish, multiplier, options)
    return SegmentCheck(
        verification, times, starts, polish.states, polish.period, defects, polish.defects
    )


def verify_segments(system, sample, period: float, qbar, **options) -> Verification:
    """`segment_check(system, sample, period, qbar, **options).verification`."""
    return segment_check(system, sample, period, qbar, **options).verification


def _checked_segment_kind(kind, method) -> BrakeKind:
    """`BrakeKind(kind)`; ValueError unless it is half or quarter and method "cvodes" or
    "dop853"."""
    kind = BrakeKind(kind)
    if kind not in (BrakeKind.HALF, BrakeKind.QUARTER):
        raise ValueError(f"kind must be 'half' or 'quarter', got {kind.value!r}.")
    if method not in ("cvodes", "dop853"):
        raise ValueError(f"method must be 'cvodes' or 'dop853', got {method!r}.")
    return kind


def _segment_plan(system, q0, period, params, segments, multiplier, options):
    """(K, the largest multiplier's modulus or None): K as given, else from the multiplier
    (computed at (q0, 0) if not given; _FALLBACK_SEGMENTS where it is not finite) by
    `segment_count` with options.segment_growth."""
    if segments is None:
        if multiplier is None:
            try:
                multiplier = float(np.max(np.abs(floquet_multipliers(system, q0, period, params))))
            except RuntimeError:  # CVODES gave up on the variational equations
                multiplier = float("nan")
        finite = np.isfinite(multiplier)
        segments = (
            segment_count(multiplier, options.segment_growth) if finite else _FALLBACK_SEGMENTS
        )
        multiplier = multiplier if finite else None
    K = int(segments)
    if K < MIN_SEGMENTS or K > _SAMPLES or K & (K - 1):
        raise ValueError(f"segments must be a power of 2 from {MIN_SEGMENTS} to {_SAMPLES}.")
    return K, multiplier


def _states_at(sample, times) -> np.ndarray:
    """The states (q, p) of `sample` at `times` as columns, (2n, len(times))."""
    q, p = sample(times)
    return np.vstack([np.asarray(q, dtype=float).T, np.asarray(p, dtype=float).T])


def _state_scale(starts) -> float:
    """max(1, max_k |x_k|) over the columns of `starts`, the scale of relative defects."""
    return max(1.0, float(np.max(np.linalg.norm(starts, axis=0))))


def _potential(system, q, params) -> float:
    """V(q) in J, by the buffered potential."""
    return float(buffered(system, "V", system.V)(q, params)[0])


@dataclass
class _Polish:
    """The orbit polished by `_polished_orbit`: its K segment `states` (2n, K), `period`
    (s), relative `defects` (K,), `distance` to the given orbit, and `run`, the states
    (2n, S + 1) of its segments; all None but the period (the given T) if the polish
    failed, and `run` None if the polished segments could not be integrated."""

    states: np.ndarray | None
    period: float
    defects: np.ndarray | None
    distance: float | None
    run: np.ndarray | None


def _polished_orbit(system, starts, period, brake, params, method, rtol, atol) -> _Polish:
    """The starts of [0, T/2] (of [0, T/4] for a quarter brake) polished by multiple
    shooting (`shooting.polish_segments`: brake condition, energy, continuity), extended to
    the period by the symmetries (`_whole_period`) and integrated again segment by segment.

    starts : (2n, K) on the given orbit of period T (s); brake : (qbar, energy (J),
    V(qbar) (J), quarter); the defects and distance are relative to `_state_scale(starts)`.
    """
    qbar, energy, Vbar, quarter = brake
    K, fraction = starts.shape[1], 4 if quarter else 2
    outcome = polish_segments(
        system, starts[:, : K // fraction], period / fraction, energy, qbar, Vbar, params, quarter
    )
    if outcome is None:
        return _Polish(None, period, None, None, None)
    X, end, duration, _ = outcome
    polished_period = fraction * duration
    polished = _whole_period(X, end, K, qbar, quarter)
    ends, run = _segments(system, polished, polished_period, params, method, rtol, atol)
    scale = _state_scale(starts)
    distance = max(
        float(np.max(np.linalg.norm(polished - starts, axis=0))) / scale,
        abs(polished_period - period) / period,
    )
    return _Polish(polished, polished_period, _defects(polished, ends, scale), distance, run)


def _segment_verification(closure, measures, K, defects, polish, multiplier, options):
    """The segment test's Verification: `closure`'s full-period closure, method and
    integrator tolerances, the `measures` of the segments' run, the K given and polished
    defects, judged by the tolerances of `options`."""
    return Verification(
        closure_error=closure.closure_error,
        **measures,
        method=closure.method,
        rtol=closure.rtol,
        atol=closure.atol,
        segments=K,
        segment_defect=float(np.max(defects)),
        polished_defect=None if polish.defects is None else float(np.max(polish.defects)),
        polish_distance=polish.distance,
        max_multiplier=None if multiplier is None else float(multiplier),
        decided_by="segments",
        **_tolerances(options),
    )


def _defects(starts, ends, scale) -> np.ndarray:
    """|end of segment k - start of segment k + 1| / scale, (K,); inf where it failed."""
    if ends is None:
        return np.full(starts.shape[1], np.inf)
    misses = np.linalg.norm(ends - np.roll(starts, -1, axis=1), axis=0) / scale
    return np.where(np.isfinite(misses), misses, np.inf)


def _whole_period(X, end, K, qbar, quarter) -> np.ndarray:
    """The K starts of a period from the m polished ones of [0, T/2] (or [0, T/4]) and the
    state `end` at T/2 (T/4), by the brake orbit's symmetries; (2n, K)."""
    nx, m = X.shape
    n = nx // 2
    full = np.zeros((nx, K))
    full[:, :m] = X
    if quarter:  # x(T/2 - t) = (2 qbar - q(t), p(t))
        full[:, m] = np.r_[qbar, end[n:]]
        for k in range(m):
            full[:, 2 * m - k] = np.r_[2 * qbar - X[:n, k], X[n:, k]]
        half = 2 * m
    else:
        full[:, m] = np.r_[end[:n], np.zeros(n)]
        half = m
    for k in range(1, half):  # x(T - t) = (q(t), -p(t))
        full[:, K - k] = np.r_[full[:n, k], -full[n:, k]]
    return full


def _segments(system, starts, period, params, method, rtol, atol):
    """Integrate K segments of T / K, each from its own start (columns of `starts`):
    (ends (2n, K), states (2n, S + 1) at the S + 1 times k T / S), the states at segment
    joins being the ends of the segments before; (None, None) if an integration failed."""
    nx, K = starts.shape
    per = _SAMPLES // K
    run, ends = np.zeros((nx, _SAMPLES + 1)), np.zeros((nx, K))
    run[:, 0] = starts[:, 0]
    for k in range(K):
        out = _segment_samples(system, starts[:, k], period / K, per, params, method, rtol, atol)
        if out is None:
            return None, None
        run[:, k * per + 1 : (k + 1) * per + 1] = out
        ends[:, k] = out[:, -1]
    return ends, run


def _segment_samples(system, start, h, per, params, method, rtol, atol):
    """States (2n, per) at the `per` equally spaced times of (0, h] (s) from `start`
    (2n,), by CVODES or DOP853; None if the integration failed."""
    if method == "cvodes":
        flow = _sampled_flow(system, "verify_segment", per, rtol, atol)
        try:
            out = flow(x0=start, p=np.r_[h, params])
        except RuntimeError:
            return None
        return np.reshape(out[0], (start.size, per), order="F")
    times = np.linspace(0.0, h, per + 1)[1:]
    solution = _dop853(system, start, h, params, rtol, atol, t_eval=times)
    return solution.y if solution.status == 0 else None


# -- integration ---------------------------------------------------------------------------


def _integrate(system, x0, period, params, rtol, atol, method):
    """States at the S + 1 sample times k T / S, shape (2n, S + 1), or None on failure."""
    if method == "cvodes":
        # reltol = abstol = atol over the full period (rtol is not read), as it always was
        integrator = _sampled_flow(system, "verify", _SAMPLES, atol, atol)
        try:
            states = integrator(x0=x0, p=np.concatenate([[period], params]))[0]
        except RuntimeError:
            return None
        return np.hstack([x0[:, None], states])
    solution = _dop853(system, x0, period, params, rtol, atol, dense_output=True)
    if solution.status != 0:
        return None
    states = solution.sol(np.linspace(0.0, period, _SAMPLES + 1))
    states[:, -1] = solution.y[:, -1]
    return states


def _integrate_batch(system, x0, periods, params, tol):
    """States of K orbits at their S + 1 sample times k T_k / S, (K, 2n, S + 1), from
    the rows of x0 (K, 2n) over periods (K,) s, by one stacked CVODES call at
    rtol = atol = tol; None if it failed."""
    count, nx = x0.shape
    flow = _batch_flow(system, count, tol)
    try:
        out = flow(x0=x0.ravel(), p=np.r_[1.0, periods, params])[0]  # (2n K, S)
    except RuntimeError:
        return None
    return np.concatenate([x0[:, :, None], np.reshape(out, (count, nx, _SAMPLES))], axis=2)


def _batch_flow(system, count, tol):
    """CVODES (Adams) for `count` stacked orbits, x_k' = T_k f(x_k) on the scaled time
    [0, 1]: state (2n count,) orbit after orbit, parameters (1, T_1..T_count, theta), the
    states at the S sample times (2n count, S); built once per system, count and tol.
    The vector field is mapped over the orbits: in SX, its copies expanded, where they
    hold at most _STACK_LIMIT instructions (faster to evaluate), else in MX (whose build
    does not grow with the field's size)."""

    def build():
        nx, small = 2 * system.n, count * system.f.n_instructions() <= _STACK_LIMIT
        sym = cs.SX.sym if small else cs.MX.sym
        X, periods = sym("x", nx, count), sym("T", 1, count)
        theta = sym("theta", system.f.sparsity_in(1))
        rhs = system.f.map(count, "serial")(X, theta) * cs.repmat(periods, nx, 1)
        return adams_flow(
            "verify_batch",
            cs.vec(X),
            cs.vec(rhs),
            sym("h"),  # the shared duration, 1: each orbit's period is in rhs
            cs.vertcat(periods.T, theta),
            tol,
            tol,
            outputs=np.linspace(0.0, 1.0, _SAMPLES + 1)[1:],
        )

    return system.cached(__name__, ("batch_flow", count, tol), build)


def _dop853(system, x0, duration, params, rtol, atol, **output):
    """scipy's DOP853 on the buffered vector field over [0, duration] (s) from x0 (2n,);
    `output`: solve_ivp's dense_output or t_eval."""
    field = buffered(system, "f", system.f)
    return scipy.integrate.solve_ivp(
        lambda t, x: field(x, params),
        (0.0, duration),
        x0,
        method="DOP853",
        rtol=rtol,
        atol=atol,
        **output,
    )


def _sampled_flow(system, name, samples, rtol, atol):
    """CVODES (Adams) for x' = f(x) over a duration (s, a parameter before the system's)
    in scaled time, reporting the state (2n,) at `samples` equal steps: (2n, samples)."""

    def build():
        _, theta = system.symbols
        x, duration = cs.SX.sym("x", 2 * system.n), cs.SX.sym("h")
        return adams_flow(
            name,
            x,
            system.f(x, theta),
            duration,
            theta,
            rtol,
            atol,
            outputs=np.linspace(0.0, 1.0, samples + 1)[1:],
        )

    return system.cached(__name__, (name, samples, rtol, atol), build)


# -- sampling and refinement ---------------------------------------------------------------


_ZOOM_BATCH = 1  # candidates refined per call and orbit (mostly one: the minimum of V)
_SLOPE_BATCH = 16  # sample columns per call of the vector field and orbit


def _mapped(system, name: str, count: int) -> BufferedFunction:
    """The buffered map over `count` columns (the parameters shared) of "energies",
    ((q, p), theta) -> (kinetic energy, V), or of the vector field "f"; built once per
    system, name and count."""

    def build():
        function = system.f
        if name == "energies":
            q, theta = system.symbols
            p = cs.SX.sym("p", system.n)
            function = cs.Function(
                "energies",
                [cs.vertcat(q, p), theta],
                [system.kinetic_energy(q, p, theta), system.V(q, theta)],
            )
        return BufferedFunction(function.map(function.name(), "serial", count, [1], []))

    return system.cached(__name__, ("mapped", name, count), build)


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


class _Orbits:
    """Samples of K periods, refined by cubic Hermite interpolation between samples."""

    def __init__(self, system, states, periods, params):
        self.states = states  # (K, 2n, S + 1)
        self.steps = np.asarray(periods, dtype=float) / _SAMPLES  # (K,) s
        self.system, self.params = system, params

    def refined_minima(self, orbits, indices, rows) -> np.ndarray:
        """Minimum within _STRIDE samples of each sample index, on orbit `orbits[i]`, of
        the kinetic energy (row 0) or of V (row 1), as `rows[i]` says; all candidates
        refined together. (C,) for C candidates."""
        orbits, indices, rows = (np.asarray(a, dtype=int) for a in (orbits, indices, rows))
        K = self.states.shape[0]
        lefts = np.mod(indices[:, None] + np.arange(-_STRIDE, _STRIDE + 1)[None, :], _SAMPLES)
        owners = np.broadcast_to(orbits[:, None], lefts.shape).ravel()
        ends = np.unique(  # (orbit, sample) of every Hermite end
            np.c_[np.r_[owners, owners], np.r_[lefts.ravel(), lefts.ravel() + 1]], axis=0
        )
        slopes = np.zeros_like(self.states)
        batch = _SLOPE_BATCH * _padded(K)
        slopes[ends[:, 0], :, ends[:, 1]] = _in_batches(
            _mapped(self.system, "f", batch),
            self.states[ends[:, 0], :, ends[:, 1]].T,
            batch,
            self.params,
        ).T
        centres = indices.astype(float)
        width, offsets = float(_STRIDE), np.linspace(-1.0, 1.0, _ZOOM_POINTS)
        best = np.full(centres.size, np.inf)
        every, points = np.arange(centres.size), np.repeat(orbits, _ZOOM_POINTS)
        batch = _ZOOM_BATCH * _ZOOM_POINTS * _padded(K)
        zoom = _mapped(self.system, "energies", batch)
        for _ in range(_ZOOMS):
            times = (centres[:, None] + width * offsets[None, :]).ravel()
            energies = _in_batches(
                lambda x, params: np.vstack(_energies(zoom, x, params)),
                self._at(points, times, slopes),
                batch,
                self.params,
            )
            values = energies.reshape(2, centres.size, -1)[rows, every]  # (candidates, points)
            k = np.argmin(values, axis=1)
            best = np.minimum(best, values[every, k])
            centres = times.reshape(centres.size, -1)[every, k]
            width *= 4.0 / (_ZOOM_POINTS - 1)
        return best

    def _at(self, orbits, times, slopes):
        """States of `orbits[i]` at `times[i]` in units of samples (periodic), (2n, len(times))."""
        times = np.mod(times, _SAMPLES)
        left = np.minimum(times.astype(int), _SAMPLES - 1)
        s = times - left
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        a, b = self.states[orbits, :, left].T, self.states[orbits, :, left + 1].T
        step = self.steps[orbits]
        da, db = slopes[orbits, :, left].T * step, slopes[orbits, :, left + 1].T * step
        return h00 * a + h10 * da + h01 * b + h11 * db
