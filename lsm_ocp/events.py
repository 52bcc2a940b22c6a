"""Special points of a family, found along the trace by event detectors.

Every detector has the same small interface (`Detector`): `before_accept(trace,
candidate)` sees a verified candidate before it joins the family, `accepted(trace,
mode, sign)` sees it after (with the sign of its fixed-energy Jacobian's determinant on
the continuation's mesh), and `finish(trace, stop)` decides what only the end of the
trace shows. A detector records a point with `trace.add_point`. Whatever a detector must
remember across a resume lives in `trace.family.state`. A new event is one new class
here, listed in `detectors`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .family import PointKind, Stop, StopKind
from .mode import Mode
from .shooting import brake_jacobian_determinant

if TYPE_CHECKING:
    from .continuation import Trace

__all__ = ["BranchPoints", "Detector", "EquilibriumCrossings", "Folds", "detectors"]

LOCATE_TOL = 1e-7  # J, bracket width when locating branch points and crossings


class Detector:
    """The interface of an event detector (each hook does nothing by default)."""

    def before_accept(self, trace: Trace, candidate: Mode) -> None:
        """`candidate` is verified and will be accepted; `trace.family.modes[-1]` is the
        mode before it, `trace.mesh` still the continuation's mesh."""

    def accepted(self, trace: Trace, mode: Mode, sign: int) -> None:
        """`mode` (now `trace.family.modes[-1]`) was accepted; `sign` of its Jacobian."""

    def finish(self, trace: Trace, stop: Stop) -> None:
        """The trace ends with `stop`."""


def detectors(trace: Trace) -> tuple[Detector, ...]:
    """The detectors of a trace: branch points and folds always, modes through the
    equilibrium on 2-DoF systems without the Rosenberg symmetry."""
    found = [BranchPoints(), Folds()]
    if not trace.report.rosenberg_predicted and trace.system.n == 2:
        found.append(EquilibriumCrossings())
    return tuple(found)


def duration_box(problem, w, low=0.8, high=1.25) -> tuple[float, float]:
    """Bounds (s) on the duration of the unknowns `w` for a Newton solve near them."""
    predicted = w[problem.duration_index()][0]
    return (low * predicted, high * predicted)


# -- branch points ------------------------------------------------------------------------


class BranchPoints(Detector):
    """Sign changes of the condensed fixed-energy Jacobian's determinant, confirmed by the
    shooting determinant (independent of the mesh), located in energy. Signs compare on
    one mesh: across a refinement, on the coarser one (the candidate as first solved
    there). Under pseudo-arclength a change next to a turn of E is a fold, not a branch
    point, which only the next mode shows: it is decided one mode late."""

    def before_accept(self, trace, candidate):
        state = trace.family.state
        if candidate.mesh == trace.mesh:
            return
        right, sign = trace.stepper.unrefined  # the candidate on the continuation's mesh
        self._check(trace, trace.problem(), trace.family.modes[-1], candidate, right, sign)
        state["mesh"] = candidate.mesh.to_dict()
        state["signs"] = []

    def accepted(self, trace, mode, sign):
        family, state = trace.family, trace.family.state
        if len(family.modes) >= 2 and state["arclength"]:
            pending, state["sign_change"] = state.get("sign_change"), None
            if state["signs"] and sign != state["signs"][-1]:
                state["sign_change"] = [len(family.modes) - 1, state["signs"][-1]]
            if pending is not None:
                self._decide(trace, *pending)
        elif len(family.modes) >= 2:
            right = (mode.energy, mode.unknowns)
            self._check(trace, trace.problem(), family.modes[-2], mode, right, sign)
        state["signs"].append(sign)

    def finish(self, trace, stop):
        pending = trace.family.state.get("sign_change")
        if pending is not None and stop.kind is not StopKind.INTERRUPTED:
            self._decide(trace, *pending)  # a change between the trace's last two modes

    def _check(self, trace, problem, previous: Mode, mode: Mode, right, sign):
        """Locate a branch point between the accepted `previous` and `mode` if the
        determinant on `problem`'s mesh changed sign from `previous` to `right` = (energy,
        w), `mode` as solved on that mesh, and the shooting determinant did too."""
        state = trace.family.state
        if state["arclength"] or not state["signs"] or sign == state["signs"][-1]:
            return
        if _shooting_sign_changed(trace, previous, mode):
            left = (previous.energy, previous.unknowns)
            energy, data = _regula_falsi(trace, problem, left, right, state["signs"][-1])
            trace.add_point(PointKind.BRANCH_POINT, energy, data)

    def _decide(self, trace, later, left_sign):
        """The sign change between modes `later` - 1 and `later` under arclength: a fold if
        E turns at either (at the last mode of a trace, only the turn before it is known)."""
        modes = trace.family.modes
        left, right = modes[later - 1], modes[later]
        steps = np.diff([m.energy for m in modes[max(later - 2, 0) : later + 2]])
        if np.any(steps[:-1] * steps[1:] < 0) or left.mesh != right.mesh:
            return  # E turns: a fold
        if _shooting_sign_changed(trace, left, right):
            energy, data = _bisect_segment(trace, trace.problem(right.mesh), left, right, left_sign)
            trace.add_point(PointKind.BRANCH_POINT, energy, data)


def _shooting_sign_changed(trace, left: Mode, right: Mode) -> bool:
    determinants = [
        brake_jacobian_determinant(
            trace.system, m.q0, m.period / 2, trace.params, quarter=m.kind == "quarter"
        )
        for m in (left, right)
    ]
    return bool(np.sign(determinants[0]) * np.sign(determinants[1]) < 0)


def _bisect_segment(trace, problem, left: Mode, right: Mode, left_sign):
    """Bisect the segment between two modes in (w, E) for the determinant's sign change,
    each point solved by pseudo-arclength on the hyperplane through it normal to the
    segment (robust next to a fold, where fixed-energy solves can change branch)."""
    start, end = (np.r_[m.unknowns, m.energy] for m in (left, right))
    chord = end - start
    tangent = chord / np.linalg.norm(chord)
    low, high, estimate = 0.0, 1.0, 0.5 * (left.energy + right.energy)
    while (high - low) * abs(chord[-1]) > LOCATE_TOL:
        middle = 0.5 * (low + high)
        anchor = start + middle * chord
        P = trace.nlp_params(problem, anchor[-1])
        box = duration_box(problem, anchor[:-1])
        w, energy, stats = problem.newton(anchor[:-1], P, box, arclength=(tangent, anchor))
        if not stats.feasible:
            break
        estimate = energy
        if problem.jacobian_sign(w, trace.nlp_params(problem, energy))[0] == left_sign:
            low = middle
        else:
            high = middle
    width = (high - low) * abs(chord[-1])
    return float(estimate), {"method": "bisection along the segment", "bracket_width": width}


def _regula_falsi(trace, problem, left, right, left_sign):
    """Locate the determinant's zero between two solutions (energy, w) of the branch on
    `problem`'s mesh: Illinois regula falsi on sign * |det| (scaled by the left one's),
    each iterate solved by marching from one end of the bracket. Next to the zero Newton
    fails (the Jacobian is singular there); the last estimate is returned."""
    (a, w_a), (b, w_b) = left, right
    reference = problem.jacobian_sign(w_a, trace.nlp_params(problem, a))[1]

    def march(energy, w_from, energy_from, chord):
        """Solve at `energy` from (w_from, energy_from) along `chord` in 1, else 4 steps."""
        for substeps in (1, 4):
            w, reached = w_from, energy_from
            for k in range(1, substeps + 1):
                target = energy_from + (energy - energy_from) * k / substeps
                seed = w + chord * (target - reached)
                P = trace.nlp_params(problem, target)
                w, stats = problem.newton(seed, P, duration_box(problem, seed), reuse=True)
                if not stats.feasible:
                    break
                reached = target
            else:
                return w
        return None

    def determinant(energy, ends):
        chord = (ends[1][1] - ends[0][1]) / (ends[1][0] - ends[0][0])
        for end_energy, end_w in ends:
            w = march(energy, end_w, end_energy, chord)
            if w is not None:
                sign, logdet = problem.jacobian_sign(w, trace.nlp_params(problem, energy))
                return sign * math.exp(min(logdet - reference, 700.0)), w
        return None, None

    f_a = float(left_sign)
    f_b, _ = determinant(b, [(b, w_b), (a, w_a)])
    estimate, side = 0.5 * (a + b), 0
    for _ in range(60):
        if f_b is None or abs(b - a) <= LOCATE_TOL or f_a == f_b:
            break
        estimate = b - f_b * (b - a) / (f_b - f_a)
        ends = sorted([(a, w_a), (b, w_b)], key=lambda end: abs(end[0] - estimate))
        f_c, w_c = determinant(estimate, ends)
        if f_c is None:
            break
        if np.sign(f_c) == np.sign(f_b):
            f_a = f_a / 2 if side == 1 else f_a  # Illinois: halve the kept end
            side = 1
        else:
            a, w_a, f_a = b, w_b, f_b
            side = -1
        b, w_b, f_b = estimate, w_c, f_c
    data = {
        "method": "regula falsi on the condensed determinant",
        "mesh": problem.mesh.to_dict(),
        "bracket_width": abs(b - a),
    }
    return float(estimate), data


# -- folds ---------------------------------------------------------------------------------


class Folds(Detector):
    """Turns of the energy along the family (under pseudo-arclength), at the vertex of the
    parabola through the three modes around the turn."""

    def before_accept(self, trace, candidate):
        modes = trace.family.modes
        if not trace.family.state["arclength"] or len(modes) < 2:
            return
        before = modes[-1].energy - modes[-2].energy
        after = candidate.energy - modes[-1].energy
        if before * after < 0:
            trace.add_point(
                PointKind.FOLD,
                _fold_energy(modes[-2], modes[-1], candidate),
                {"method": "parabola through three modes"},
            )


def _fold_energy(a: Mode, b: Mode, c: Mode) -> float:
    """Extremal energy of the parabola through three modes (parametrised by their order)."""
    E = np.array([a.energy, b.energy, c.energy])
    coefficients = np.polyfit([0.0, 1.0, 2.0], E, 2)
    if coefficients[0] == 0:
        return float(E[1])
    vertex = -coefficients[1] / (2 * coefficients[0])
    return float(np.polyval(coefficients, np.clip(vertex, 0.0, 2.0)))


# -- modes through the equilibrium -----------------------------------------------------------


class EquilibriumCrossings(Detector):
    """On 2-DoF systems without the Rosenberg symmetry: sign changes of the side on which
    qbar lies of the configuration path mark an isolated mode through qbar, refined by
    the two-phase problem with the energy free."""

    def accepted(self, trace, mode, sign):
        state = trace.family.state
        side = _equilibrium_side(mode, trace.report.equilibrium)
        if state["sides"] and side * state["sides"][-1] < 0:
            self._locate(trace, trace.family.modes[-2], mode)
        state["sides"].append(side)

    def _locate(self, trace, left: Mode, right: Mode):
        problem = trace.problem(left.mesh, "through_equilibrium")
        closer = left.verification.potential_gap < right.verification.potential_gap
        seed_from = left if closer else right
        w0 = problem.seed(
            seed_from.sample, seed_from.period, trace.report.equilibrium, seed_from.energy
        )
        _, durations, _ = problem.unpack(w0)
        total = float(np.sum(durations))
        low, high = sorted((left.energy, right.energy))
        margin = high - low
        P = trace.nlp_params(problem, seed_from.energy)
        w, stats = problem.solve(w0, P, (0.02 * total, 0.98 * total), (low - margin, high + margin))
        if not stats.feasible:
            return
        grids, _, energy = problem.unpack(w)
        miss = np.linalg.norm(grids[0][: trace.system.n, -1] - trace.report.equilibrium)
        if miss <= 1e-8 and low - margin < energy < high + margin:
            data = {"method": "two-phase problem, energy free", "miss": float(miss)}
            trace.add_point(PointKind.EQUILIBRIUM_CROSSING, float(energy), data)


def _equilibrium_side(mode: Mode, qbar) -> float:
    """Signed distance of qbar from the configuration path (n = 2): which side it lies on."""
    times = np.linspace(0.0, mode.period / 2, 801)
    q, _ = mode.sample(times)
    index = int(np.argmin(np.linalg.norm(q - qbar, axis=1)))
    index = min(max(index, 1), len(times) - 2)
    tangent = q[index + 1] - q[index - 1]
    offset = qbar - q[index]
    return float(tangent[0] * offset[1] - tangent[1] * offset[0])
