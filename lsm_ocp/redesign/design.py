"""Potential design: parameters of V as decision variables of one collocation NLP.

`design(system, parameters, targets)` makes the named parameters unknowns of a single
NLP (the simultaneous approach). Its unknowns are

    w = (free parameter entries (m), equilibrium qbar (n), one block per target)

where a block is the brake trajectory of one `ModeTarget` in the layout of `brake.py`
(`BrakeLayout` with the energy fixed): a collocation grid X of shape (2n, size) and the
duration T/2 (kind ``half``), or, for a target `through_equilibrium`, two grids and
durations: brake point -> qbar in t1 and qbar -> brake point in t2 (each phase on half
the mesh's intervals). Constraints: dV/dq(qbar; theta) = 0, and per block
`brake.brake_equations` (collocation, for two phases continuity, p(0) = 0, p(T/2) = 0,
V(q0) - V(qbar) = E) and the exact target equations (`ModeTarget.residual`, for two
phases including q(t1) = qbar). Soft targets and the regularisation toward the nominal
parameters form the objective.

The NLP is built once per (system, mesh, free parameters, target structure); energies,
target values, weights and the fixed parameter values are NLP parameters. Each block is
warm-started from the family traced on the nominal system; target values are stepped
from what the nominal modes do to what is asked when the direct solve fails. Every
targeted mode is then re-solved with `solve_mode` on the designed system (an NLP
independent of this one, with its own independent integration) and compared with its
target, and the family traced from the linear limit on the designed system must reach
that same orbit at the target energy: near internal resonances a family has several
branches at one energy, and the design may land on another one ("left the family").
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import casadi as cs
import numpy as np

from ..checks import check_kind
from ..continuation.trace import trace_family
from ..errors import FileError, LsmOcpError, ModelError, SolveError
from ..io.files import parse_record, read_document, stored_system, write_document
from ..io.specs import read_spec, spec_entries, spec_outputs, spec_system, spec_table
from ..model.analysis import analyze
from ..model.system import MechanicalSystem
from ..numerics.collocation import Mesh
from ..orbit.brake import (
    BrakeKind,
    BrakeLayout,
    brake_collocation,
    brake_equations,
    closest_approach,
    seed,
)
from ..orbit.mode import Mode, SolverStats, decode
from ..orbit.problem import DEFAULT_MESH, IPOPT_OPTIONS, run_ipopt
from ..orbit.verify import verify_orbit
from ..progress import Meter
from ..solve import solve_mode
from .homotopy import CROSSING_KINDS, Homotopy, follow_design, homotopy_findings, vector_text

__all__ = [
    "Design",
    "ModeTarget",
    "default_bounds",
    "design",
    "designed_families",
    "read_design_spec",
]

RESIDUAL_TOL = 1e-8  # a target counts as met when the re-solved mode misses it by at most this
BOUND_TOL = 1e-7  # relative distance at which a parameter counts as on its bound
FAMILY_TOL = 1e-6  # rad: largest |q0 - q0 of the designed family| of a mode on that family
# Regularisation weight with exact targets only: light enough that IPOPT's steps stay close
# to Newton on the constraints (1 sends square problems to distant roots), heavy enough to
# resolve the nearest design when targets are fewer than parameters (1e-4 stalls there).
_TIE_BREAK = 1e-2
_MIN_HOMOTOPY_STEP = 1 / 16  # smallest step of the target values between start and goal
_MAX_HOMOTOPY_SOLVES = 8  # solves spent stepping the target values before giving up
_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_DESIGN_IPOPT = {**IPOPT_OPTIONS, "ipopt.max_iter": 200}


# -- targets -----------------------------------------------------------------------------


def _as_tuple(values, cast):
    return None if values is None else tuple(cast(v) for v in np.ravel(values))


def _column(parts) -> np.ndarray | cs.MX:
    """Scalars and columns stacked: a CasADi column where any part is symbolic, else a
    numpy vector."""
    if any(isinstance(part, (cs.MX, cs.SX)) for part in parts):
        return cs.vertcat(*parts)
    return np.concatenate([np.ravel(np.asarray(part, dtype=float)) for part in parts] or [[]])


_TARGET_SCHEMA = {  # the kinds of the ModeTarget fields, in Python and in a spec
    "mode": int,
    "energy": float,
    "brake_point": [float],
    "brake_point_mask": [bool],
    "period": float,
    "through_equilibrium": bool,
    "soft": bool,
    "weight": float,
    "other_brake_point": [float],
    "other_brake_point_mask": [bool],
}


@dataclass(frozen=True)
class ModeTarget:
    """What one brake trajectory of the designed system must do (a value).

    mode : linear mode number (1 = lowest) whose family (Eigenmanifold) is targeted
    energy : J above the equilibrium at which the mode is targeted
    brake_point : (n,) wanted brake point q0 (rad or m), where the mode rests at t = 0.
        q0 is the brake point on the side the linear mode shape points to (the shape's
        largest entry positive), as `solve_mode` and `trace_family` orient it
    brake_point_mask : (n,) bool, the coordinates of `brake_point` that are targeted
        (default all; the other entries are ignored and may be NaN)
    other_brake_point, other_brake_point_mask : the same for q1, the brake point half a
        period later (for a pick-and-place motion between two configurations)
    period : wanted period T (s)
    through_equilibrium : the configuration path passes through the equilibrium of the
        designed system (n - 1 equations: q(t1) = qbar with t1 free)
    soft : the target enters the objective as weight * |residual|^2 instead of being
        imposed exactly
    weight : weight of a soft target (1/rad^2, 1/s^2)
    """

    mode: int = 1
    energy: float = 2.0
    brake_point: tuple | None = None
    brake_point_mask: tuple | None = None
    period: float | None = None
    through_equilibrium: bool = False
    soft: bool = False
    weight: float = 1.0
    other_brake_point: tuple | None = None
    other_brake_point_mask: tuple | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        for name, kind in _TARGET_SCHEMA.items():  # a field whose default is None is optional
            value = getattr(self, name)
            if value is not None or self.__dataclass_fields__[name].default is not None:
                set_(self, name, check_kind(f"ModeTarget.{name}", value, kind))
        if self.mode < 1:
            raise ValueError(f"ModeTarget.mode must be a positive integer, got {self.mode!r}.")
        if not (np.isfinite(self.energy) and self.energy > 0):
            raise ValueError(f"ModeTarget.energy must be positive (J), got {self.energy!r}.")
        if self.period is not None and not (np.isfinite(self.period) and self.period > 0):
            raise ValueError(f"ModeTarget.period must be positive (s), got {self.period!r}.")
        if not (np.isfinite(self.weight) and self.weight > 0):
            raise ValueError(f"ModeTarget.weight must be positive, got {self.weight!r}.")
        for point, mask in (
            ("brake_point", "brake_point_mask"),
            ("other_brake_point", "other_brake_point_mask"),
        ):
            values = _as_tuple(getattr(self, point), float)
            chosen = _as_tuple(getattr(self, mask), bool)
            if values is None and chosen is not None:
                raise ValueError(f"ModeTarget.{mask} is given without {point}.")
            if values is not None:
                chosen = chosen if chosen is not None else (True,) * len(values)
                if len(chosen) != len(values) or not any(chosen):
                    raise ValueError(
                        f"ModeTarget.{mask} must have one entry per coordinate of {point} "
                        f"({len(values)}) and select at least one, got {chosen}."
                    )
                if not all(np.isfinite(values[i]) for i in range(len(values)) if chosen[i]):
                    raise ValueError(f"ModeTarget.{point} has a targeted entry that is not finite.")
            set_(self, point, values)
            set_(self, mask, chosen)
        if self.equations(1) == 0 and not self.through_equilibrium:
            raise ValueError(
                "a ModeTarget must target something: brake_point, other_brake_point, period "
                "or through_equilibrium."
            )

    @property
    def kind(self) -> BrakeKind:
        """The block's transcription: half, or through the equilibrium (two phases)."""
        return BrakeKind.THROUGH_EQUILIBRIUM if self.through_equilibrium else BrakeKind.HALF

    def _coordinates(self, point):
        mask = getattr(self, f"{point}_mask")
        return [] if mask is None else [i for i, chosen in enumerate(mask) if chosen]

    def values(self) -> np.ndarray:
        """The targeted numbers in the order of `labels`, without the equilibrium miss."""
        q0, q1 = self._coordinates("brake_point"), self._coordinates("other_brake_point")
        parts = [self.brake_point[i] for i in q0] + [self.other_brake_point[i] for i in q1]
        return np.array(parts + ([self.period] if self.period is not None else []), dtype=float)

    def equations(self, n: int) -> int:
        """Number of scalar target equations for n coordinates."""
        return self.values().size + (n - 1 if self.through_equilibrium else 0)

    def labels(self) -> list[str]:
        """Names of the residuals: q0[i], q1[i] (1-based), T, |q - qbar|."""
        labels = [f"q0[{i + 1}]" for i in self._coordinates("brake_point")]
        labels += [f"q1[{i + 1}]" for i in self._coordinates("other_brake_point")]
        labels += ["T"] if self.period is not None else []
        return labels + (["|q - qbar|"] if self.through_equilibrium else [])

    def _measured_parts(self, q0, q1, period) -> list:
        parts = [q0[i] for i in self._coordinates("brake_point")]
        parts += [q1[i] for i in self._coordinates("other_brake_point")]
        return parts + ([period] if self.period is not None else [])

    def measured(self, q0, q1, period):
        """The targeted quantities of a brake trajectory, in the order of `values`: of
        q0, q1 ((n,) rad or m) and the period (s), numpy (a vector) or CasADi (a column)."""
        return _column(self._measured_parts(q0, q1, period))

    def residual(self, q0, q1, period, miss=None, wanted=None):
        """The target's residual, achieved - wanted: the targeted q0[i], q1[i] (rad or m)
        and T (s) minus `wanted` (default `values()`), then for `through_equilibrium` the n
        entries of `miss` = q(t1) - qbar. Zero where the target is met.

        The one definition of what a target asks: indexing, subtraction and stacking only,
        so it is evaluated on numpy arrays (a vector, for the re-solved modes) and on
        CasADi expressions (a column, the design NLP's constraints or soft terms) alike.
        """
        wanted = self.values() if wanted is None else wanted
        parts = [value - wanted[k] for k, value in enumerate(self._measured_parts(q0, q1, period))]
        return _column(parts + ([miss] if self.through_equilibrium else []))

    def residuals(self, q0, q1, period, miss=None) -> dict:
        """label -> signed residual (achieved - wanted) of `residual` on numbers; `miss`
        (n,) = q(t1) - qbar, reported as its length |q - qbar|."""
        q0, q1 = np.ravel(q0), np.ravel(q1)
        miss = None if miss is None else np.ravel(miss)
        vector = self.residual(q0, q1, float(period), miss)
        count = self.values().size
        out = dict(zip(self.labels()[:count], vector[:count], strict=True))
        if self.through_equilibrium:
            out["|q - qbar|"] = float(np.linalg.norm(vector[count:]))
        return {k: float(v) for k, v in out.items()}

    def describe(self) -> str:
        parts = [
            f"{label} = {value:.8g}"
            for label, value in zip(self.labels(), self.values(), strict=False)
        ]
        parts += ["through qbar"] if self.through_equilibrium else []
        soft = f", soft (weight {self.weight:g})" if self.soft else ""
        return f"mode {self.mode} at {self.energy:g} J: " + ", ".join(parts) + soft

    def structure(self):
        """What fixes the NLP's shape (the cache key part of this target)."""
        masks = (self.brake_point_mask, self.other_brake_point_mask)
        return (self.kind, masks, self.period is not None, self.soft)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, data) -> ModeTarget:
        return cls(**data)


# -- parameters and bounds -----------------------------------------------------------------


def default_bounds(name: str, nominal) -> tuple[np.ndarray, np.ndarray]:
    """Default box of a parameter from its nominal value(s): names containing "angle"
    get nominal +- pi (rad); others keep their sign and stay within 10 x the nominal
    ([0, 10 v] for v > 0, [10 v, 0] for v < 0, [0, 10] for v = 0)."""
    nominal = np.atleast_1d(np.asarray(nominal, dtype=float))
    if "angle" in name:
        return nominal - math.pi, nominal + math.pi
    low = np.where(nominal < 0, 10 * nominal, 0.0)
    high = np.where(nominal > 0, 10 * nominal, np.where(nominal < 0, 0.0, 10.0))
    return low, high


@dataclass(frozen=True)
class _Free:
    """The free entries of the stacked parameter vector."""

    names: tuple[str, ...]
    index: np.ndarray  # (m,) positions in system.param_vector()
    labels: tuple[str, ...]
    nominal: np.ndarray  # (m,)
    lower: np.ndarray
    upper: np.ndarray

    @property
    def size(self) -> int:
        return self.index.size

    def on_bounds(self, values) -> list[str]:
        """Text per entry of `values` (m,) lying on its lower or upper bound."""
        out = []
        for label, value, low, high in zip(
            self.labels, values, self.lower, self.upper, strict=True
        ):
            for side, bound in (("lower", low), ("upper", high)):
                if abs(value - bound) <= BOUND_TOL * max(1.0, abs(bound)):
                    out.append(f"{label} = {value:.6g} on its {side} bound")
        return out


def _free_parameters(system, parameters, bounds) -> _Free:
    if isinstance(parameters, str):
        parameters = [parameters]
    names = tuple(dict.fromkeys(parameters))
    unknown = [p for p in names if p not in system.param_names]
    if not names or unknown:
        raise ValueError(
            f"parameters must name some of {system.name}'s parameters {list(system.param_names)}"
            f", got {list(parameters)}."
        )
    extra = set(bounds or {}) - set(names)
    if extra:
        raise ValueError(f"bounds given for parameters that are not free: {sorted(extra)}.")
    slices, values = system.param_slices(), system.param_vector()
    index, labels, lower, upper = [], [], [], []
    for name in names:
        entries = np.arange(values.size)[slices[name]]
        low, high = default_bounds(name, values[entries])
        if bounds and name in bounds:
            low, high = (
                np.broadcast_to(np.asarray(b, dtype=float), entries.shape) for b in bounds[name]
            )
        index += list(entries)
        lower += list(low)
        upper += list(high)
        labels += [name] if entries.size == 1 else [f"{name}[{i + 1}]" for i in range(entries.size)]
    index, lower, upper = np.array(index), np.array(lower, float), np.array(upper, float)
    nominal = values[index]
    outside = [
        f"{label} = {v:g} not in [{lo:g}, {hi:g}]"
        for label, v, lo, hi in zip(labels, nominal, lower, upper, strict=True)
        if not lo <= v <= hi
    ]
    if outside:
        raise ValueError(f"nominal parameters outside their bounds: {'; '.join(outside)}.")
    return _Free(names, index, tuple(labels), nominal, lower, upper)


# -- the NLP -------------------------------------------------------------------------------


class _Block:
    """Where one target's brake trajectory (a `BrakeLayout`, the energy fixed) sits in the
    design unknowns: w[start:stop]."""

    def __init__(self, layout: BrakeLayout, start: int):
        self.layout, self.start, self.stop = layout, start, start + layout.length

    @property
    def durations(self) -> slice:
        """The block's duration(s) in the design unknowns."""
        inner = self.layout.durations
        return slice(self.start + inner.start, self.start + inner.stop)

    def unknowns(self, w) -> np.ndarray:
        """The block's part of the design unknowns, in its layout."""
        return np.asarray(w[self.start : self.stop], dtype=float)

    def seed(self, mode: Mode, qbar) -> np.ndarray:
        """Block unknowns sampled from a brake trajectory `mode`."""
        return seed(self.layout, mode.collocation_sample, mode.period, qbar)


class DesignProblem:
    """The design NLP of one system, mesh, free parameter set and target structure.

    NLP parameters P = (all system params (n_params), regularisation, then per target:
    energy, weight, target values). theta = the params with the free entries replaced
    by unknowns; the regularisation is sum(((free - nominal) / max(|nominal|, 1))^2).
    """

    def __init__(self, system, mesh: Mesh, free: _Free, targets):
        """`targets` (ModeTarget) enter only by their `structure()`; their energies,
        weights and values are NLP parameters."""
        n, n_params, m = system.n, system.n_params, free.size
        self.n = n
        selection = np.zeros((n_params, m))
        selection[free.index, np.arange(m)] = 1.0
        value_counts = [target.values().size for target in targets]
        P = cs.MX.sym("P", n_params + 1 + sum(2 + k for k in value_counts))
        nominal_theta, regularization = P[:n_params], P[n_params]
        free_symbol, qbar = cs.MX.sym("free", m), cs.MX.sym("qbar", n)
        theta = cs.mtimes(cs.DM(np.diag(1.0 - selection.sum(axis=1))), nominal_theta)
        theta += cs.mtimes(cs.DM(selection), free_symbol)
        nominal_free = cs.mtimes(cs.DM(selection.T), nominal_theta)
        objective = regularization * cs.sumsqr(
            (free_symbol - nominal_free) / cs.fmax(cs.fabs(nominal_free), 1.0)
        )
        unknowns, constraints = [free_symbol, qbar], [system.V_gradient(qbar, theta)]
        Vbar, collocations = system.V(qbar, theta), {}
        self.blocks, offset, start = [], n_params + 1, m + n
        for target, count in zip(targets, value_counts, strict=True):
            layout = BrakeLayout(n, mesh, target.kind, energy_unknown=False)
            block = _Block(layout, start)
            start = block.stop
            self.blocks.append(block)
            if target.kind not in collocations:
                collocations[target.kind] = brake_collocation(system, layout)
            energy, weight = P[offset], P[offset + 1]
            values = P[offset + 2 : offset + 2 + count]
            offset += 2 + count
            variables = layout.symbols()
            equations = brake_equations(
                system, collocations[target.kind], variables, qbar, Vbar, theta, energy
            )
            unknowns.append(variables.vector)
            constraints.append(equations.stacked())
            residual = target.residual(
                variables.q0, variables.q1(), variables.period, equations.miss, values
            )
            if target.soft:
                objective += weight * cs.sumsqr(residual)
            else:
                constraints.append(residual)
        w, g = cs.vertcat(*unknowns), cs.vertcat(*constraints)
        self.n_unknowns, self.free_size = w.numel(), m
        self.solver = cs.nlpsol(
            "design", "ipopt", {"x": w, "p": P, "g": g, "f": objective}, _DESIGN_IPOPT
        )
        self.residual = cs.Function("design_residual", [w, P], [g])

    def nlp_params(self, params, regularization, targets, values) -> np.ndarray:
        """P from the full parameter vector, the regularisation, targets and their values."""
        parts = [np.asarray(params, dtype=float), [float(regularization)]]
        for target, wanted in zip(targets, values, strict=True):
            parts += [[target.energy, target.weight], np.asarray(wanted, dtype=float)]
        return np.concatenate(parts)

    def unknowns(self, free_values, qbar, blocks) -> np.ndarray:
        return np.concatenate([free_values, qbar, *blocks])

    def split(self, w):
        """(free entries (m,), qbar (n,)) of an unknown vector."""
        m = self.free_size
        return np.asarray(w[:m]), np.asarray(w[m : m + self.n])

    def solve(self, w0, P, lbx, ubx) -> tuple[np.ndarray, SolverStats]:
        return run_ipopt(self.solver, self.residual, w0, P, lbx, ubx)


def design_problem(system, mesh: Mesh, free: _Free, targets) -> DesignProblem:
    """The `DesignProblem` for this structure, built on first use and cached on the system."""
    structures = tuple(t.structure() for t in targets)
    key = ("design_problem", mesh, tuple(free.index.tolist()), structures)
    return system.cached(__name__, key, lambda: DesignProblem(system, mesh, free, targets))


# -- the design --------------------------------------------------------------------------


def design(
    system,
    parameters,
    targets,
    bounds: dict | None = None,
    regularization: float = 1e-10,
    mesh: Mesh | None = None,
    progress: bool = True,
    allow=(),
) -> Design:
    """Choose the `parameters` of `system` so that its modes meet `targets`.

    Parameters
    ----------
    system : MechanicalSystem; its current parameter values are the nominal design
    parameters : names of `system.params` that become decision variables (every entry
        of a vector parameter is free)
    targets : ModeTarget or list of them; each adds one brake-trajectory block
    bounds : name -> (low, high), scalars or arrays of the parameter's size; default
        `default_bounds` (stiffness-like in [0, 10 x nominal], angles nominal +- pi)
    regularization : weight of R = sum(((theta - nominal) / max(|nominal|, 1))^2)
        relative to the soft targets' terms: a tie-breaker towards the nominal design,
        small enough by default not to bias a least-squares fit noticeably. With exact
        targets only, R alone is minimised subject to them, whatever this weight
    mesh : collocation mesh of every block (default `Mesh()` per half period)
    progress : True (default, as `trace_family`'s): each stage and IPOPT solve on stderr
    allow : crossing kinds accepted on the homotopy (`redesign.homotopy`, which follows
        each target's nominal mode to the designed parameters): some of "resonance",
        "branch point", "fold", reported as notes instead of problems

    Exact targets are constraints; more equations than free entries warn and are solved
    as least squares. Targets not met within the bounds give the best compromise (every
    target soft) and `Design.unmet`, `Design.problems` instead of raising. ValueError for
    malformed requests; SolveError where the nominal family of a targeted mode does not
    reach its target energy (nothing to start the design from).
    """
    started, meter = time.perf_counter(), Meter(progress)
    request = _request(system, parameters, targets, bounds, regularization, allow, meter)
    targets, free, starts = request.targets, request.free, request.starts
    mesh = mesh or DEFAULT_MESH
    timings = {"warm start": time.perf_counter() - started}
    posed, notes = _posed_targets(system, targets, free)
    mark = time.perf_counter()
    meter.stage(f"design: building the NLP ({len(targets)} target(s), {free.size} free) ...")
    problem = design_problem(system, mesh, free, posed)
    timings["build"] = time.perf_counter() - mark
    w0, box = _start_unknowns(problem, free, targets, starts, request.report.equilibrium)
    nlp_params = _target_schedule(problem, system, targets, posed, starts, regularization)
    mark = time.perf_counter()
    solved = _solve_targets(system, mesh, free, posed, problem, w0, box, nlp_params, notes, meter)
    timings["solve"] = time.perf_counter() - mark
    mark = time.perf_counter()
    shortfall = "the least-squares solution" if posed is not targets else "the best compromise"
    result = _assess(request, problem, box, solved, shortfall, meter)
    timings["verify"] = time.perf_counter() - mark
    timings["total"] = time.perf_counter() - started
    result.notes = notes + result.notes
    result.timings, result.regularization, result.mesh = timings, float(regularization), mesh
    return result


def _request(system, parameters, targets, bounds, regularization, allow, meter) -> _Request:
    """The `_Request` of `design`'s arguments, its warm starts traced (said on `meter`);
    ValueError for a malformed request."""
    targets = _check_targets(system, targets)
    free = _free_parameters(system, parameters, bounds)
    if not (np.isfinite(regularization) and regularization > 0):
        raise ValueError(f"regularization must be positive, got {regularization!r}.")
    allow = _checked_allow(allow)
    report = analyze(system)
    return _Request(system, report, free, targets, _warm_starts(system, targets, meter), allow)


def _checked_allow(allow) -> tuple[str, ...]:
    """`allow` as a tuple of crossing kinds; ValueError naming it for anything else."""
    kinds = (allow,) if isinstance(allow, str) else tuple(allow)
    unknown = [kind for kind in kinds if kind not in CROSSING_KINDS]
    if unknown:
        raise ValueError(
            f"allow must hold kinds of crossing among {list(CROSSING_KINDS)}, got {unknown}."
        )
    return kinds


@dataclass(frozen=True)
class _Request:
    """A checked design request: the nominal system and its analysis, the free
    parameters, the targets, their nominal modes (the warm starts) and the crossing kinds
    allowed."""

    system: MechanicalSystem
    report: object
    free: _Free
    targets: list
    starts: list
    allow: tuple


def _start_unknowns(problem, free, targets, starts, qbar):
    """(w0, box): the design unknowns at the nominal parameters and the warm starts, and
    their bounds (lbx, ubx)."""
    seeds = [b.seed(s, qbar) for b, s in zip(problem.blocks, starts, strict=True)]
    w0 = problem.unknowns(free.nominal, qbar, seeds)
    return w0, _unknown_box(problem, free, targets, starts)


def _target_schedule(problem, system, targets, posed, starts, regularization):
    """nlp_params(fraction, soft=False): the design NLP's parameters with every target's
    value `fraction` of the way from its nominal mode's value to the requested one."""
    params = system.param_vector()
    start_values = [t.measured(s.q0, s.q1, s.period) for t, s in zip(targets, starts, strict=True)]

    def nlp_params(fraction, soft=False):
        values = [
            a + fraction * (t.values() - a) for t, a in zip(targets, start_values, strict=True)
        ]
        weight = regularization if soft or any(t.soft for t in posed) else _TIE_BREAK
        return problem.nlp_params(params, weight, posed, values)

    return nlp_params


def _solve_targets(system, mesh, free, posed, problem, w0, box, nlp_params, notes, meter):
    """(w, solves, feasible): the targets stepped from the nominal modes' values; where
    the exact targets are not all met, the best compromise (every target soft); each
    solve said on `meter`."""
    w, solves, reached = _step_targets(problem, w0, nlp_params, box, meter)
    if len(solves) > 1:
        notes.append(f"target values stepped from the nominal modes' values ({len(solves)} solves)")
    feasible = reached == 1
    if not feasible:
        compromise = design_problem(system, mesh, free, [replace(t, soft=True) for t in posed])
        stage = "compromise: every target soft"
        w_soft, stats = _solve(compromise, w, nlp_params(1.0, soft=True), box, meter, stage)
        solves.append((stage, stats))
        if stats.feasible:
            w = w_soft
    return w, solves, feasible


def _posed_targets(system, targets, free) -> tuple[list[ModeTarget], list[str]]:
    """(the targets as posed, notes): all soft, with a warning, when the exact ones give
    more equations than there are free parameter entries (degenerate)."""
    exact = sum(t.equations(system.n) for t in targets if not t.soft)
    if exact <= free.size:
        return targets, []
    message = (
        f"degenerate: {exact} exact target equations for {free.size} free parameters; "
        "solved as least squares"
    )
    warnings.warn(f"{system.name}: {message}", stacklevel=3)
    return [replace(t, soft=True) for t in targets], [message]


def _check_targets(system, targets) -> list[ModeTarget]:
    targets = [targets] if isinstance(targets, ModeTarget) else list(targets)
    if not targets:
        raise ValueError("design needs at least one ModeTarget.")
    for number, target in enumerate(targets, start=1):
        if not isinstance(target, ModeTarget):
            raise ValueError(f"target {number} is a {type(target).__name__}, not a ModeTarget.")
        if target.mode > system.n:
            raise ValueError(f"target {number}: {system.name} has modes 1..{system.n} only.")
        for point in (target.brake_point, target.other_brake_point):
            if point is not None and len(point) != system.n:
                raise ValueError(
                    f"target {number}: a brake point of {system.name} has {system.n} "
                    f"coordinates, got {len(point)}."
                )
    return targets


def _families(system, targets, meter, which) -> dict:
    """mode -> the Family traced on `system` (the `which` one: nominal, designed) from
    the linear limit up to the largest target energy of that mode, each said on `meter`."""
    families = {}
    for mode in sorted({t.mode for t in targets}):
        energy = max(t.energy for t in targets if t.mode == mode)
        numbers = ", ".join(str(k) for k, t in enumerate(targets, start=1) if t.mode == mode)
        meter.stage(
            f"design: {'checking' if which == 'designed' else 'tracing'} target(s) {numbers}: "
            f"family {mode} of the {which} system to {energy:g} J by trace_family ..."
        )
        families[mode] = trace_family(system, mode, energy, max_step=energy / 4, progress=False)
    return families


def _short_of_energy(family) -> str | None:
    """Why `family` does not reach its energy_max, or None when it does."""
    if len(family) and family.energies.max() >= family.energy_max * (1 - 1e-12):
        return None
    return (
        f"the family of mode {family.mode} stops below the target energy "
        f"{family.energy_max:g} J ({family.stop_reason})"
    )


def _warm_starts(system, targets, meter) -> list[Mode]:
    """Each target's mode on the nominal system, from the family traced up to its energy."""
    families = _families(system, targets, meter, "nominal")
    for family in families.values():
        reason = _short_of_energy(family)
        if reason:
            raise SolveError(
                f"{system.name} (nominal parameters): {reason}; start from parameters whose "
                "family reaches it, or lower the target energy."
            )
    return [families[t.mode].mode_at(t.energy) for t in targets]


def _unknown_box(problem, free, targets, starts):
    """Bounds on the unknowns: the parameter box, and each block's duration(s) within
    [0.5, 1.9] x the nominal and wanted half periods (two phases: 2 % .. 98 % of that)."""
    lbx, ubx = np.full(problem.n_unknowns, -np.inf), np.full(problem.n_unknowns, np.inf)
    lbx[: free.size], ubx[: free.size] = free.lower, free.upper
    for block, target, start in zip(problem.blocks, targets, starts, strict=True):
        halves = [start.period / 2] + ([target.period / 2] if target.period else [])
        low, high = 0.5 * min(halves), 1.9 * max(halves)
        if block.layout.phases == 2:
            low, high = 0.02 * low, 0.98 * high
        lbx[block.durations], ubx[block.durations] = low, high
    return lbx, ubx


def _step_targets(problem, w0, nlp_params, box, meter):
    """Solve with the target values at fraction 1 of the way from the nominal modes'
    values; where that fails, step the fraction (halving, down to 1/16, doubling after
    a success; at most 8 solves). Returns (w at the largest fraction met,
    [(stage, SolverStats)], fraction)."""
    w, solves, reached, step = w0, [], 0.0, 1.0
    while reached < 1.0 and step >= _MIN_HOMOTOPY_STEP and len(solves) < _MAX_HOMOTOPY_SOLVES:
        trial = min(1.0, reached + step)
        stage = f"target values at {trial:.4g}"
        candidate, stats = _solve(problem, w, nlp_params(trial), box, meter, stage)
        solves.append((stage, stats))
        if stats.status in _SUCCESS and stats.feasible:
            w, reached, step = candidate, trial, 2 * step
        else:
            step /= 2
    return w, solves, reached


def _solve(problem, w, P, box, meter, stage) -> tuple[np.ndarray, SolverStats]:
    """`problem.solve` from `w`, said on `meter` before (the `stage`) and after (IPOPT's
    status and iterations)."""
    meter.stage(f"design: solving (IPOPT), {stage} ...")
    found, stats = problem.solve(w, P, *box)
    meter.stage(f"design: IPOPT {stats.status} after {stats.iterations} iterations")
    return found, stats


def _assess(request, problem, box, solved, shortfall, meter):
    """The Design of an NLP solution (`solved`: w, solves, feasible) of a `_Request`:
    checks, independent re-solves, the homotopy and residuals, the families traced said
    on `meter`; `shortfall` names the solution in the text of a target it misses."""
    system, report, free, targets = request.system, request.report, request.free, request.targets
    w, solves, feasible = solved
    free_values, qbar = problem.split(w)
    theta = system.param_vector()
    theta[free.index] = free_values
    designed = system.with_params(**system.params_from_vector(theta))
    hessian = np.linalg.eigvalsh(np.array(designed.V_hessian(qbar, theta)))
    problems = _equilibrium_problems(designed, report.equilibrium, qbar, hessian)
    notes = free.on_bounds(free_values)
    families = _checked_families(designed, targets, meter)
    stats = solves[-1][1]
    outcomes = [
        _assess_target(designed, target, block, w, qbar, theta, stats, box, families[target.mode])
        for target, block in zip(targets, problem.blocks, strict=True)
    ]
    homotopies = follow_design(system, free, free_values, targets, request.starts, meter)
    for number, (outcome, homotopy) in enumerate(zip(outcomes, homotopies, strict=True), 1):
        found = homotopy_findings(homotopy, outcome.resolved, request.allow, FAMILY_TOL)
        notes += [f"target {number}: {text}" for text in outcome.notes + found[0]]
        problems += [f"target {number}: {text}" for text in outcome.problems + found[1]]
    residuals = [outcome.residual for outcome in outcomes]
    unmet = _unmet(targets, residuals)
    active = "; ".join(free.on_bounds(free_values))
    problems += [_unmet_text(number, targets, residuals, shortfall, active) for number in unmet]
    problems += _feasibility(feasible, stats, unmet, notes)
    return Design(
        system_info=designed.describe(),
        free=list(free.names),
        parameters={name: designed.params[name] for name in free.names},
        nominal={name: system.params[name] for name in free.names},
        bounds=_bounds_by_name(system, free),
        targets=list(targets),
        modes=[outcome.resolved for outcome in outcomes],
        design_modes=[outcome.own for outcome in outcomes],
        residuals=residuals,
        design_residuals=[outcome.design_residual for outcome in outcomes],
        equilibrium=qbar.copy(),
        nominal_equilibrium=report.equilibrium.copy(),
        hessian_eigenvalues=hessian,
        frequency_ratios=(report.frequency_ratios, _frequency_ratios(designed)),
        feasible=bool(feasible),
        on_family=[outcome.on_family for outcome in outcomes],
        homotopies=homotopies,
        allow=list(request.allow),
        unmet=unmet,
        problems=problems,
        notes=notes,
        solves=[{"stage": stage, **s.to_dict()} for stage, s in solves],
        system=designed,
    )


def _feasibility(feasible, stats, unmet, notes) -> list[str]:
    """Problems of an infeasible design whose compromise failed too; a note into `notes`
    where the compromise meets every target nevertheless."""
    if not feasible and not stats.feasible:
        return [f"the compromise solve failed as well ({stats.status})"]
    if not feasible and not unmet:
        notes.append(
            "the exact targets could not be imposed as constraints, but the compromise "
            f"meets each within {RESIDUAL_TOL:g} (the target map may be singular here)"
        )
    return []


def _checked_families(designed, targets, meter) -> dict:
    """`_families` of the designed system, or for each mode the reason there is none
    (no equilibrium to trace from: reported by `_equilibrium_problems`)."""
    try:
        return _families(designed, targets, meter, "designed")
    except LsmOcpError as error:
        return dict.fromkeys({t.mode for t in targets}, f"no family traced: {error}")


def _unmet(targets, residuals) -> list[int]:
    """Numbers (1-based) of the exact targets whose residuals exceed RESIDUAL_TOL."""
    return [
        number
        for number, (target, residual) in enumerate(zip(targets, residuals, strict=True), start=1)
        if not target.soft and not max(map(abs, residual.values())) <= RESIDUAL_TOL
    ]


def _unmet_text(number, targets, residuals, shortfall, active) -> str:
    """What target `number` misses, by its worst residual; `active` the bounds text."""
    target, residual = targets[number - 1], residuals[number - 1]
    worst = max(residual, key=lambda k: abs(residual[k]))
    return (
        f"target {number} ({target.describe()}) not met: {shortfall} misses {worst} by "
        f"{residual[worst]:+.3g}" + (f" ({active})" if active else "")
    )


def _equilibrium_problems(designed, nominal_qbar, qbar, hessian) -> list[str]:
    """The designed qbar must be a strict minimum (`hessian`: the eigenvalues of V's
    Hessian there), where V descends to from the nominal equilibrium, and the
    equilibrium `analyze` (hence `solve_mode`) picks on the designed system."""
    problems = []
    if hessian[0] <= 0:
        problems.append(
            f"the designed equilibrium {vector_text(qbar)} is not a strict minimum (Hessian "
            f"eigenvalues {vector_text(hessian)})"
        )
    try:
        descended = analyze(designed, equilibrium=nominal_qbar).equilibrium
        chosen = analyze(designed).equilibrium
    except ModelError as error:
        return [*problems, f"the designed system has no usable equilibrium: {error}"]
    if not _same_configuration(descended, qbar, designed.periodic):
        problems.append(
            f"the equilibrium moved to another minimum: V descends from the nominal "
            f"{vector_text(nominal_qbar)} to {vector_text(descended)}, not to {vector_text(qbar)}"
        )
    if not _same_configuration(chosen, qbar, designed.periodic):
        problems.append(
            f"the designed system's lowest minimum is {vector_text(chosen)}, not the designed "
            f"equilibrium {vector_text(qbar)}; its modes are solved about the former"
        )
    return problems


def _same_configuration(a, b, periodic, tol=1e-6) -> bool:
    difference = np.asarray(a) - np.asarray(b)
    wrapped = np.where(periodic, (difference + math.pi) % (2 * math.pi) - math.pi, difference)
    return bool(np.linalg.norm(wrapped) <= tol)


def _block_mode(system, target, block, w, qbar, params, stats) -> Mode:
    """One block of the design NLP as a `Mode`, checked by the independent integration."""
    unknowns, layout = block.unknowns(w), block.layout
    q0, period = layout.q0(unknowns), layout.period(unknowns)
    return decode(
        layout,
        unknowns,
        system=system,
        mode=target.mode,
        energy=target.energy,
        equilibrium=qbar,
        params=params,
        solver=stats,
        verification=verify_orbit(system, q0, period, qbar, params, method="auto"),
    )


@dataclass(frozen=True)
class _Outcome:
    """One target's block checked: the design NLP's Mode (`own`), the re-solved Mode or
    None, their residuals (label -> achieved - wanted), whether the re-solved orbit is on
    the family traced from the linear limit (None: not known), notes and problems."""

    own: Mode
    resolved: Mode | None
    design_residual: dict
    residual: dict
    on_family: bool | None
    notes: list
    problems: list


def _assess_target(designed, target, block, w, qbar, theta, stats, box, family) -> _Outcome:
    """The `_Outcome` of one target's block in the solution `w`."""
    problems = []
    durations, (lbx, ubx) = w[block.durations], box
    edge = np.isclose(durations, lbx[block.durations], rtol=1e-6)
    if np.any(edge | np.isclose(durations, ubx[block.durations], rtol=1e-6)):
        problems.append("a duration reached its box (a spurious orbit)")
    own = _block_mode(designed, target, block, w, qbar, theta, stats)
    miss = None
    if target.through_equilibrium:
        miss = block.layout.junction(block.unknowns(w)) - qbar
    design_residual = target.residuals(own.q0, own.q1, own.period, miss)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            resolved = solve_mode(designed, target.mode, target.energy, guess=own)
        except LsmOcpError as error:
            resolved = None
            problems.append(f"re-solving with solve_mode failed: {error}")
    notes = [f"solve_mode: {w.message}" for w in caught]
    if resolved is None:
        unknown = dict.fromkeys(target.labels(), math.nan)
        return _Outcome(own, None, design_residual, unknown, None, notes, problems)
    miss = None
    if target.through_equilibrium:
        closest = closest_approach(resolved.sample, resolved.period, qbar)[0]
        miss = resolved.sample(np.array([closest]))[0][0] - qbar  # the verified orbit's
    residual = target.residuals(resolved.q0, resolved.q1, resolved.period, miss)
    problems += [f"solve_mode: {text}" for text in resolved.problems]
    problems += _verification_problems(resolved)
    on_family, family_problems = _on_family(target, resolved, family)
    return _Outcome(
        own, resolved, design_residual, residual, on_family, notes, problems + family_problems
    )


def _verification_problems(resolved) -> list[str]:
    """The independent closure of the re-solved mode."""
    if resolved.verified:
        return []
    v = resolved.verification
    return [
        f"the re-solved mode does not verify (closure {v.closure_error:.1e} > "
        f"{v.closure_tol:g} or {v.rest_points} rest points)"
    ]


def _on_family(target, resolved, family) -> tuple[bool | None, list[str]]:
    """(whether `resolved` is the mode the family of the targeted mode, traced on the
    designed system from the linear limit, has at the target energy (None: no family
    there), problems). `family` is the Family, or a text saying why there is none."""
    if isinstance(family, str):
        return None, [family]
    reason = _short_of_energy(family)
    if reason:
        return False, [f"on the designed system {reason}"]
    try:
        on_family = family.mode_at(target.energy)
    except SolveError as error:
        return None, [f"the designed family could not be re-solved at the target: {error}"]
    distance = float(np.linalg.norm(on_family.q0 - resolved.q0))
    if distance <= FAMILY_TOL:
        return True, []
    return False, [
        f"left the family: traced from the linear limit on the designed system, family "
        f"{target.mode} rests at q0 = {vector_text(on_family.q0)} (T = {on_family.period:.6g} "
        f"s) at {target.energy:g} J, not at the designed q0 = {vector_text(resolved.q0)} "
        f"(|dq0| = {distance:.2e} rad): the design reached another branch of orbits at this "
        "energy (near internal resonances there are several); try other targets, bounds "
        "or nominal parameters"
    ]


def _frequency_ratios(system) -> np.ndarray:
    try:
        return analyze(system).frequency_ratios
    except ModelError:
        return np.full((system.n, system.n), np.nan)


def _bounds_by_name(system, free) -> dict:
    out, start = {}, 0
    for name in free.names:
        size = system.param_sizes[system.param_names.index(name)]
        out[name] = [
            free.lower[start : start + size].tolist(),
            free.upper[start : start + size].tolist(),
        ]
        start += size
    return out


# -- the result ----------------------------------------------------------------------------


@dataclass
class Design:
    """The outcome of `design` (a value).

    parameters : name -> optimal value (float or array) of each free parameter
    nominal, bounds : their nominal values and boxes, name -> [low, high]
    system : the designed MechanicalSystem (param defaults at the optimum)
    targets : the ModeTargets as requested
    modes : per target, the mode re-solved by `solve_mode` on the designed system (an
        NLP independent of the design NLP, verified by its own integration), or None
    design_modes : per target, the design NLP's own block as a Mode (also integrated)
    residuals, design_residuals : per target, label -> achieved - wanted of `modes` and
        of `design_modes` (q0[i], q1[i] in rad, T in s, |q - qbar| in rad)
    equilibrium, nominal_equilibrium : (n,) designed and nominal qbar; hessian_eigenvalues
    frequency_ratios : ([j, k] = w_k / w_j of the nominal, of the designed system)
    feasible : the design NLP with the exact targets as constraints converged (False: only
        the all-soft compromise was solved)
    on_family : per target, True where family `mode` of the designed system, traced from
        the linear limit, reaches the re-solved orbit at the target energy (|dq0| <= 1e-6
        rad), False where it does not, None where that is not known (no re-solved mode)
    homotopies : per target, its `Homotopy`: the nominal mode followed by continuation
        in t from the nominal (t = 0) to the designed parameters (t = 1), the orbit at
        t = 1, the resonances, branch points and folds crossed (`Crossing`, with t)
    allow : the crossing kinds allowed (`design`'s `allow`)
    unmet : numbers (1-based) of exact targets the re-solved modes miss by > 1e-8
    problems : what makes the design fail (unmet targets, a mode left its family, a
        crossing not allowed, a homotopy stopped short or ending elsewhere, no minimum,
        closure); notes : what to know (degenerate, bounds active, allowed crossings,
        steps taken)
    solves : each IPOPT solve ({"stage", "status", "iterations", "wall_time", ...});
    timings : seconds per activity
    """

    system_info: dict
    free: list
    parameters: dict
    nominal: dict
    bounds: dict
    targets: list
    modes: list
    design_modes: list
    residuals: list
    design_residuals: list
    equilibrium: np.ndarray
    nominal_equilibrium: np.ndarray
    hessian_eigenvalues: np.ndarray
    frequency_ratios: tuple
    feasible: bool
    on_family: list = field(default_factory=list)
    homotopies: list = field(default_factory=list)
    allow: list = field(default_factory=list)
    unmet: list = field(default_factory=list)
    problems: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    solves: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    regularization: float = 1e-10
    mesh: Mesh = DEFAULT_MESH
    system: MechanicalSystem | None = field(default=None, repr=False, compare=False)

    @property
    def verified(self) -> bool:
        """No problems: every exact target met by a re-solved, verified mode on the
        targeted family."""
        return not self.problems and all(m is not None for m in self.modes)

    @property
    def iterations(self) -> int:
        """IPOPT iterations of every solve of the design NLP."""
        return int(sum(s["iterations"] for s in self.solves))

    def max_residual(self, exact_only: bool = True) -> float:
        """Largest |residual| of the re-solved modes (over the exact targets by default)."""
        values = [
            abs(v)
            for target, residual in zip(self.targets, self.residuals, strict=True)
            if not (exact_only and target.soft)
            for v in residual.values()
        ]
        return float(max(values, default=0.0))

    # -- files --------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """JSON-ready data, enough to rebuild the Design with `from_dict` given its
        designed system (`save` stores that model with it)."""
        return {
            "system": self.system_info,
            "free": list(self.free),
            "parameters": _jsonable(self.parameters),
            "nominal": _jsonable(self.nominal),
            "bounds": self.bounds,
            "targets": [t.to_dict() for t in self.targets],
            "modes": [None if m is None else m.to_dict() for m in self.modes],
            "design_modes": [m.to_dict() for m in self.design_modes],
            "residuals": self.residuals,
            "design_residuals": self.design_residuals,
            "equilibrium": self.equilibrium.tolist(),
            "nominal_equilibrium": self.nominal_equilibrium.tolist(),
            "hessian_eigenvalues": self.hessian_eigenvalues.tolist(),
            "frequency_ratios": [np.asarray(r).tolist() for r in self.frequency_ratios],
            "feasible": self.feasible,
            "on_family": list(self.on_family),
            "homotopies": [h.to_dict() for h in self.homotopies],
            "allow": list(self.allow),
            "verified": self.verified,
            "unmet": list(self.unmet),
            "problems": list(self.problems),
            "notes": list(self.notes),
            "solves": self.solves,
            "timings": self.timings,
            "regularization": self.regularization,
            "mesh": self.mesh.to_dict(),
        }

    @classmethod
    def from_dict(cls, data, system: MechanicalSystem | None) -> Design:
        """The Design of a `to_dict` record; `system` the designed MechanicalSystem."""
        designed = system
        return cls(
            system_info=data["system"],
            free=list(data["free"]),
            parameters=_arrays(data["parameters"]),
            nominal=_arrays(data["nominal"]),
            bounds=data["bounds"],
            targets=[ModeTarget.from_dict(t) for t in data["targets"]],
            modes=[None if m is None else Mode.from_dict(m, designed) for m in data["modes"]],
            design_modes=[Mode.from_dict(m, designed) for m in data["design_modes"]],
            residuals=data["residuals"],
            design_residuals=data["design_residuals"],
            equilibrium=np.array(data["equilibrium"]),
            nominal_equilibrium=np.array(data["nominal_equilibrium"]),
            hessian_eigenvalues=np.array(data["hessian_eigenvalues"]),
            frequency_ratios=tuple(np.array(r) for r in data["frequency_ratios"]),
            feasible=bool(data["feasible"]),
            on_family=list(data["on_family"]),
            homotopies=[Homotopy.from_dict(h, designed) for h in data["homotopies"]],
            allow=list(data["allow"]),
            unmet=list(data["unmet"]),
            problems=list(data["problems"]),
            notes=list(data["notes"]),
            solves=list(data["solves"]),
            timings=dict(data["timings"]),
            regularization=float(data["regularization"]),
            mesh=Mesh(**data["mesh"]),
            system=designed,
        )

    def save(self, path, overwrite: bool = False) -> None:
        """Write the design and its designed model as one JSON document (atomically); a
        file that holds modes is replaced only with `overwrite=True`."""
        data = {**self.to_dict(), "model": self.system.serialize()}
        write_document(path, "design", data, overwrite=overwrite)

    @classmethod
    def load(cls, path, system: MechanicalSystem | None = None) -> Design:
        """Read a saved design, of the designed model stored with it; `system`, if given,
        must be that model (the designed parameter values included)."""
        data = read_document(path, "design")
        designed = stored_system(path, data.get("model"), system)
        return parse_record(path, "the design", lambda: cls.from_dict(data, designed))

    # -- report -------------------------------------------------------------------------

    def _homotopy_line(self, number: int) -> str:
        """Target `number`'s homotopy and family membership, in one line."""
        homotopy, on_family = self.homotopies[number - 1], self.on_family[number - 1]
        end = homotopy.end
        reached = (
            f"reached t = 1 in {homotopy.orbits} orbits, T = {end.period:.10g} s"
            if end is not None
            else f"stopped at t = {homotopy.t_reached:.6g}"
        )
        crossed = ", ".join(f"{c.kind} at t = {c.t:.6f}" for c in homotopy.crossings)
        family = {True: "yes", False: "NO", None: "unknown"}[on_family]
        return (
            f"     homotopy from the nominal mode: {reached}; crossed: {crossed or 'nothing'}; "
            f"on family {homotopy.mode} from the linear limit: {family}"
        )

    def summary(self) -> str:
        exact = sum(t.equations(self.equilibrium.size) for t in self.targets if not t.soft)
        lines = [
            f"design of {self.system_info['name']}: free {', '.join(self.free)}; "
            f"{len(self.targets)} target(s), {exact} exact equation(s)",
            f"  {'parameter':<16} {'nominal':>14} {'designed':>18}   bounds",
        ]
        for name in self.free:
            low, high = self.bounds[name]
            for index, (before, after) in enumerate(
                zip(np.ravel(self.nominal[name]), np.ravel(self.parameters[name]), strict=True)
            ):
                label = name if np.ndim(self.nominal[name]) == 0 else f"{name}[{index + 1}]"
                lines.append(
                    f"  {label:<16} {before:>14.8g} {after:>18.12g}   "
                    f"[{low[index]:.4g}, {high[index]:.4g}]"
                )
        lines.append(
            f"  {'target':<28} {'wanted':>14} {'achieved':>18} {'residual':>10} {'design NLP':>10}"
        )
        for number, target in enumerate(self.targets, start=1):
            mode = self.modes[number - 1]
            lines.append(f"  {number}: {target.describe()}")
            wanted = dict(zip(target.labels(), target.values(), strict=False))
            for label, residual in self.residuals[number - 1].items():
                goal = wanted.get(label, 0.0)
                lines.append(
                    f"     {label:<25} {goal:>14.10g} {goal + residual:>18.12g} "
                    f"{residual:>10.1e} {self.design_residuals[number - 1][label]:>10.1e}"
                )
            if mode is not None:
                v = mode.verification
                lines.append(
                    f"     re-solved: T = {mode.period:.10g} s, q0 = {vector_text(mode.q0)}, "
                    f"q1 = {vector_text(mode.q1)}, closure {v.closure_error:.1e}, "
                    f"verified {'yes' if mode.verified else 'NO'}"
                )
            lines.append(self._homotopy_line(number))
        lines += [
            f"  equilibrium {vector_text(self.equilibrium)} "
            f"(nominal {vector_text(self.nominal_equilibrium)}), "
            f"Hessian eigenvalues {vector_text(self.hessian_eigenvalues)}",
            "  solves: "
            + "; ".join(
                f"{s['stage']}: {s['status']}, {s['iterations']} it, {s['wall_time']:.2f} s"
                for s in self.solves
            ),
            "  time: " + ", ".join(f"{k} {v:.2f} s" for k, v in self.timings.items()),
            f"  verified: {'yes' if self.verified else 'NO'}",
        ]
        lines += [f"  note: {text}" for text in self.notes]
        lines += [f"  problem: {text}" for text in self.problems]
        return "\n".join(lines)


def _jsonable(values: dict) -> dict:
    return {k: np.ravel(v).tolist() if np.ndim(v) else float(v) for k, v in values.items()}


def _arrays(values: dict) -> dict:
    return {k: np.array(v) if isinstance(v, list) else v for k, v in values.items()}


# -- spec files and figures ------------------------------------------------------------------


_DESIGN_SCHEMA = {
    "system": str,
    "parameters": [str],
    "targets": [dict],
    "regularization": float,
    "allow": [str],
    "nominal": dict,
    "bounds": dict,
    "mesh": dict,
    "output": dict,
}
_MESH_SCHEMA = {"intervals": int, "degree": int, "scheme": str}
_BOUND = [(float, [float])]  # [low, high], each a number or one per entry


def read_design_spec(path) -> tuple[dict, dict]:
    """(keyword arguments of `design`, outputs) from a TOML spec.

    Keys: ``system`` (built-in name or path/to/file.py:function), ``parameters`` (list of
    names), optional ``regularization`` and ``allow`` (crossing kinds, as `design`'s),
    tables ``[nominal]`` (parameter values set before designing), ``[bounds]`` (name =
    [low, high]), ``[mesh]`` (Mesh fields), an array of tables ``[[targets]]``
    (ModeTarget fields), and ``[output]`` with ``figure`` and ``file`` (paths relative to
    the spec's folder). Outputs: {"figure": Path (default the spec's name with .png),
    "file": Path or None}. Every value is type-checked: FileError naming the file and
    the key.
    """
    path = Path(path)
    spec = read_spec(path, _DESIGN_SCHEMA, ("system", "parameters", "targets"))
    system = spec_system(path, spec)
    targets, mesh = _spec_targets(path, spec), _spec_mesh(path, spec)  # errors in this order
    arguments = {
        "system": system,
        "parameters": spec["parameters"],
        "targets": targets,
        "bounds": _spec_bounds(path, spec["bounds"]) if "bounds" in spec else None,
        "mesh": mesh,
    }
    for optional in ("regularization", "allow"):
        if optional in spec:
            arguments[optional] = spec[optional]
    return arguments, _spec_outputs(path, spec)


def _spec_targets(path, spec) -> list[ModeTarget]:
    """The ModeTargets of a spec's [[targets]], FileError naming the entry at fault."""
    targets = []
    for number, entry in enumerate(spec["targets"], start=1):
        where = f"[[targets]] entry {number}"
        fields = spec_table(
            path, entry, _TARGET_SCHEMA, where, {"energy": "an energy (J above the equilibrium)"}
        )
        try:
            targets.append(ModeTarget(**fields))
        except (TypeError, ValueError) as error:
            raise FileError(f"{path}: {where}: {error}") from None
    return targets


def _spec_mesh(path, spec) -> Mesh | None:
    """The spec's [mesh], or None where it has none."""
    if "mesh" not in spec:
        return None
    fields = spec_table(path, spec["mesh"], _MESH_SCHEMA, "[mesh]")
    try:
        return Mesh(**fields)
    except ValueError as error:
        raise FileError(f"{path}: [mesh]: {error}") from None


def _spec_bounds(path, table) -> dict:
    """{name: (low, high)} of the spec's [bounds]."""
    bounds = spec_entries(path, table, _BOUND, "[bounds]")
    for name, bound in bounds.items():
        if len(bound) != 2:
            raise FileError(
                f"{path}: [bounds] {name} must be [low, high], got {len(bound)} entries."
            )
    return bounds


def _spec_outputs(path, spec) -> dict:
    """{"figure": Path, "file": Path or None} from the spec's [output]."""
    return spec_outputs(path, spec, {"figure": ".png", "file": None})


def designed_families(result: Design, max_step: float | None = None, progress=True) -> list:
    """The designed system's targeted families, traced up to their largest target energy
    (`progress` of each trace as `trace_family`'s)."""
    families = []
    for mode in sorted({t.mode for t in result.targets}):
        energy = max(t.energy for t in result.targets if t.mode == mode)
        families.append(
            trace_family(
                result.system, mode, energy, max_step=max_step or energy / 8, progress=progress
            )
        )
    return families
