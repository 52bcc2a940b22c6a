"""Tracing a family of brake trajectories (an Eigenmanifold) in energy.

From the linear limit, each step predicts the next solution (a cubic through the last
two modes and their tangents dw/dE, else a parabola or a secant), corrects it with
Newton on the square collocation system (chord steps on the Jacobian kept from the last
mode), checks that the step stayed on the branch, and verifies the mode independently.
Steps grow on easy corrections and halve on failure. A fold in energy is passed by
pseudo-arclength. Sign changes of the condensed Jacobian's determinant, confirmed by the
shooting determinant, mark branch points (compared on one mesh: across a refinement, on
the coarser one; under arclength, those where E does not turn); on systems without the
Rosenberg symmetry, sign changes of the side on which qbar lies mark isolated modes
through the equilibrium. With a checkpoint file the family is saved after every
accepted step and a killed run resumes exactly.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from pathlib import Path

import numpy as np

from . import interrupts
from .analysis import analyze
from .collocation import Mesh
from .errors import FileError, ModelError, SolveError
from .family import Family, Stop, StopKind, load_family, unknowns_on
from .io import append_records, check_writable, locked
from .mode import (
    DEFAULT_MESH,
    MAX_INTERVALS,
    Mode,
    build_mode,
    modal_coordinates,
    mode_problem,
    refine_mesh,
    solve_mode,
)
from .options import check_mesh, check_mode, positive, signal_name
from .shooting import brake_jacobian_determinant
from .system import MechanicalSystem
from .verify import CLOSURE_TOL, floquet_multipliers

__all__ = ["trace_family"]

_PERIOD_TOL = 0.05  # branch guard: |T/2 / predicted - 1|
_SIMILARITY_TOL = 0.99  # branch guard: modal-content cosine with the predictor
_SEPARATRIX_RATIO = 10.0  # period / linear period beyond which the family is near a separatrix
_LOCATE_TOL = 1e-7  # J, bracket width when locating branch points and crossings


# -- tracing ---------------------------------------------------------------------------------


def trace_family(
    system,
    mode: int = 1,
    energy_max: float | None = None,
    rosenberg: bool = False,
    mesh: Mesh | None = None,
    max_step: float | None = None,
    checkpoint=None,
    resume=None,
    progress=True,
    overwrite: bool = False,
) -> Family:
    """Trace the family of `mode` from the linear limit up to `energy_max` J above qbar.

    Parameters
    ----------
    system : MechanicalSystem
    mode : linear mode number, 1 = lowest
    energy_max : J above the equilibrium
    rosenberg : trace with the quarter-period problem (Rosenberg systems only)
    mesh : fixed collocation mesh; by default `Mesh()`, doubled where verification needs
    max_step : largest energy step, J (default energy_max / 25; on resume, the file's)
    checkpoint : path rewritten (atomically) after every accepted step, locked against
        other writers while the trace runs; a file there that holds modes is replaced
        only with `overwrite=True` (or when it is the `resume` file)
    resume : path of a checkpoint of the same run to continue: the same model (name,
        expressions, parameter values), mode, `rosenberg`, mesh options and `max_step`,
        else FileError naming the difference. A higher `energy_max` extends the family;
        the result equals an uninterrupted run.
    progress : True prints a progress line to stderr; a callable receives the Family

    Returns a `Family`; its `stop` says why the trace ended (`StopKind`: reached
    energy_max, repeated solver failure, separatrix, rest points no longer 2,
    verification failed, interrupted, ...). SIGINT or SIGTERM stops the trace after the
    current step and returns (and saves) what was computed, stop kind INTERRUPTED; a
    second SIGINT raises KeyboardInterrupt at once.
    """
    if not isinstance(system, MechanicalSystem):
        raise TypeError(f"system must be a lsm_ocp.MechanicalSystem, got {type(system).__name__}.")
    mode = check_mode(mode, system)
    energy_max = positive("energy_max", energy_max, "J")
    max_step = None if max_step is None else positive("max_step", max_step, "J")
    mesh = None if mesh is None else check_mesh(mesh)
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        saved = None
        if resume is not None:
            if not Path(resume).is_file():
                raise FileError(f"cannot resume: {resume} does not exist.")
            saved = load_family(resume, system)
            max_step = _check_same_run(saved, resume, mode, rosenberg, mesh, max_step, energy_max)
        if checkpoint is not None and not _same_file(checkpoint, resume):
            check_writable(checkpoint, overwrite)
        with interrupts.deferred():
            tracer = _Tracer(system, mode, energy_max, rosenberg, mesh, max_step, checkpoint)
            tracer.progress = progress
            if saved is not None:
                tracer.resume(saved)
            return tracer.run()


def _same_file(a, b) -> bool:
    return b is not None and Path(a).resolve() == Path(b).resolve()


def _check_same_run(saved: Family, path, mode, rosenberg, mesh, max_step, energy_max) -> float:
    """The max_step to resume `saved` with; FileError naming what makes the request
    another run (the model is checked when the file is loaded)."""
    wanted_mesh = (mesh or DEFAULT_MESH).to_dict()
    differences = [
        f"{label} {theirs} instead of {mine}"
        for label, mine, theirs in (
            ("mode", saved.mode, mode),
            ("rosenberg", saved.rosenberg, bool(rosenberg)),
            ("mesh", saved.mesh, wanted_mesh),
            ("adaptive mesh", saved.adaptive, mesh is None),
            ("max_step", saved.max_step, saved.max_step if max_step is None else max_step),
        )
        if mine != theirs
    ]
    if differences:
        raise FileError(
            f"cannot resume {path}: it is another run (asked for "
            + "; ".join(differences)
            + "). Resume with the file's options, or start a new file."
        )
    reached = float(np.max(saved.energies)) if len(saved) else 0.0
    if energy_max < reached * (1 - 1e-12):
        raise FileError(
            f"cannot resume {path} to energy_max = {energy_max:g} J: the file already reaches "
            f"{reached:.6g} J. Ask for energy_max >= {reached:.6g} J to extend it, or read it "
            "with load_family."
        )
    return saved.max_step


class _Tracer:
    """Mutable state of one trace; everything needed to resume lives in `family.state`."""

    def __init__(self, system, mode, energy_max, rosenberg, mesh, max_step, checkpoint):
        self.system, self.report = system, analyze(system)
        if rosenberg and not self.report.rosenberg_predicted:
            raise ModelError(
                f"{system.name}: Rosenberg manifolds are not predicted "
                f"({self.report.rosenberg_reason}); trace with rosenberg=False. Isolated "
                "modes through the equilibrium are located along the way "
                "(Family.equilibrium_crossings)."
            )
        self.kind = "quarter" if rosenberg else "half"
        self.adaptive = mesh is None
        self.max_step = float(max_step or energy_max / 25)
        self.min_step = 1e-6 * self.max_step
        self.checkpoint, self.progress = checkpoint, True
        self.saved_modes = None  # modes already in the checkpoint file during this run
        self.params = system.param_vector()
        start_mesh = (mesh or DEFAULT_MESH).to_dict()
        self.family = Family(
            system=system,
            system_info=system.describe(),
            mode=mode,
            rosenberg=bool(rosenberg),
            energy_max=energy_max,
            max_step=self.max_step,
            equilibrium=self.report.equilibrium.copy(),
            linear_period=float(self.report.linear_periods[mode - 1]),
            mesh=start_mesh,
            adaptive=self.adaptive,
        )
        self.family.state = {
            "mesh": start_mesh,
            "step": min(self.max_step, 1e-2 * energy_max),
            "arclength": False,
            "signs": [],
            "sides": [],
            "sign_change": None,  # [index, sign before]: under arclength, awaiting the next mode
        }
        self.timings = {"build": 0.0, "solve": 0.0, "verify": 0.0, "locate": 0.0}
        self.tangents = {}  # dw/dE of accepted modes by index, where Newton's Jacobian gave it
        self.unrefined = None  # ((E, w), sign): the last candidate on the continuation's mesh

    # -- bookkeeping ----------------------------------------------------------------------

    def resume(self, saved: Family):
        """Continue `saved` (checked to be the same run by `_check_same_run`)."""
        keep = ("modes", "folds", "branch_points", "equilibrium_crossings", "state")
        for name in keep:
            setattr(self.family, name, getattr(saved, name))
        for mode in self.family.modes:
            mode.system = self.system
        self.timings.update({k: v for k, v in saved.timings.items() if k in self.timings})
        for index in range(max(len(saved.modes) - 2, 0), len(saved.modes)):
            self.keep_tangent(index, self.problem())  # as the uninterrupted run had them

    def keep_tangent(self, index, problem):
        """Store dw/dE of accepted mode `index` for the predictor (natural steps only)."""
        mode = self.family.modes[index]
        natural = not self.family.state["arclength"]
        if natural and mode.mesh == problem.mesh and mode.kind == problem.kind:
            P = self.P(problem, mode.energy)
            self.tangents[index] = problem.tangent(mode.unknowns, P)

    @property
    def mesh(self) -> Mesh:
        return Mesh(**self.family.state["mesh"])

    def problem(self, mesh=None, kind=None):
        started = time.perf_counter()
        problem = mode_problem(self.system, mesh or self.mesh, kind or self.kind)
        self.timings["build"] += time.perf_counter() - started
        return problem

    def P(self, problem, energy):
        report = self.report
        return problem.nlp_params(
            energy, report.equilibrium_energy, report.equilibrium, self.params
        )

    def save(self):
        """Checkpoint: the whole file on the first save of a run, then appended records."""
        if self.checkpoint is None:
            return
        self.family.timings = dict(self.timings)
        if self.saved_modes is None:  # whether it may be replaced was checked at the start
            self.family.save(self.checkpoint, overwrite=True)
        else:
            append_records(self.checkpoint, self.family.records(self.saved_modes))
        self.saved_modes = len(self.family.modes)

    def report_progress(self):
        if callable(self.progress):
            self.progress(self.family)
        elif self.progress:
            _print_progress(self.family)

    # -- the loop -------------------------------------------------------------------------

    def run(self) -> Family:
        started = time.perf_counter() - sum(self.timings.values())
        try:
            if not self.family.modes and not interrupts.requested():
                self.start()
            stop = None
            while stop is None:
                stop = self.interrupted() or self.step()
        except SolveError as error:
            stop = Stop(StopKind.START_FAILED, f"could not start: {error}")
        pending = self.family.state.get("sign_change")
        if pending is not None and stop.kind is not StopKind.INTERRUPTED:
            located = time.perf_counter()  # a change between the trace's last two modes
            self.decide_sign_change(*pending)
            self.timings["locate"] += time.perf_counter() - located
        self.family.stop = stop
        self.timings["total"] = time.perf_counter() - started
        self.family.timings = dict(self.timings)
        self.save()
        if self.progress is True:
            sys.stderr.write("\n")
        return self.family

    def interrupted(self) -> Stop | None:
        """The stop of a trace asked to end (SIGINT, SIGTERM, a parent's request)."""
        if not interrupts.requested():
            return None
        signum = interrupts.received()
        by = f" by {signal_name(signum)}" if signum else ""
        return self.stopped(
            StopKind.INTERRUPTED, f"interrupted{by}; every accepted mode is kept (resume it)"
        )

    def separatrix(self, mode: Mode) -> Stop:
        ratio = mode.period / self.family.linear_period
        return self.stopped(
            StopKind.SEPARATRIX,
            f"period growing without bound: T = {mode.period:.4g} s is {ratio:.1f} x the "
            f"linear period at E = {mode.energy:.6g} J (a separatrix: the family ends at an "
            "orbit of infinite period)",
        )

    def stopped(self, kind: StopKind, message: str) -> Stop:
        modes = self.family.modes
        return Stop(kind, message, modes[-1].energy if modes else None)

    def start(self):
        """The first mode, near the linear limit, by `solve_mode` from the linear mode."""
        energy = min(1e-3 * self.family.energy_max, 0.1 * self.max_step)
        problem = self.problem()  # the one solve_mode uses; its build is billed to "build"
        built, started = problem.build_time, time.perf_counter()
        first = solve_mode(
            self.system,
            self.family.mode,
            energy,
            self.kind == "quarter",
            None if self.adaptive else self.mesh,
        )
        ipopt_build = problem.build_time - built  # where Newton failed and IPOPT was built
        self.timings["build"] += ipopt_build
        self.timings["solve"] += first.solver.wall_time
        self.timings["verify"] += (
            time.perf_counter() - started - first.solver.wall_time - ipopt_build
        )
        if not first.verified or first.problems:
            raise SolveError(
                f"the first mode at E = {energy:g} J did not verify "
                f"(closure {first.verification.closure_error:.1e}; {first.problems})."
            )
        self.accept(first, self.problem())

    def step(self):
        """One continuation step; returns a Stop or None to go on."""
        state, family = self.family.state, self.family
        last = family.modes[-1]
        if last.energy >= family.energy_max * (1 - 1e-12):
            return self.stopped(StopKind.REACHED, f"reached energy_max = {family.energy_max:g} J")
        if state["arclength"] and last.energy < family.modes[0].energy:
            return self.stopped(
                StopKind.FOLDED_BACK, "the family folded back below its first energy"
            )
        if last.period > _SEPARATRIX_RATIO * family.linear_period:
            return self.separatrix(last)
        halvings = 0
        while True:
            result = self.attempt(state["step"])
            if isinstance(result, Mode):
                return self.after_accept(result)
            state["step"] *= 0.5
            halvings += 1
            if halvings >= 8 and last.period > 3 * family.linear_period:
                return self.separatrix(last)
            if state["step"] < self.min_step:
                if not state["arclength"] and len(family.modes) >= 2:
                    state["arclength"] = True  # maybe a fold: try pseudo-arclength
                    state["step"] = self.max_step * 0.1
                    continue
                if last.period > 2 * family.linear_period:
                    return self.separatrix(last)
                return self.stopped(
                    StopKind.SOLVER_FAILURE,
                    f"repeated solver failure near E = {last.energy:.6g} J ({result})",
                )

    def attempt(self, step):
        """Predict, correct and check one step of size `step`; a Mode or a failure text."""
        family, state = self.family, self.family.state
        problem = self.problem()
        last = family.modes[-1]
        w_last = unknowns_on(problem, self.report, last)
        if len(family.modes) >= 2:
            previous = family.modes[-2]
            w_prev = unknowns_on(problem, self.report, previous)
            secant_w, secant_E = w_last - w_prev, last.energy - previous.energy
        else:
            secant_w, secant_E = _scaling_secant(problem, self.report, w_last, last.energy)
        started = time.perf_counter()
        if state["arclength"]:
            length = math.hypot(np.linalg.norm(secant_w), secant_E)
            tangent = np.r_[secant_w, secant_E] / length
            scale = step / max(abs(secant_E), 1e-3 * step) if secant_E else 1.0
            anchor = np.r_[w_last, last.energy] + min(scale, 10.0) * length * tangent
            predicted_w, predicted_E = anchor[:-1], float(anchor[-1])
            box = _box(problem, predicted_w)
            w, energy, stats = problem.newton(
                predicted_w, self.P(problem, predicted_E), box, arclength=(tangent, anchor)
            )
        else:
            energy = min(last.energy + step, family.energy_max)
            if family.energy_max - energy < 0.05 * step:
                energy = family.energy_max
            predicted_w = self.extrapolate(problem, energy, w_last, secant_w, secant_E)
            box = _box(problem, predicted_w)
            # Newton only: a failed step is halved (IPOPT, slow to build on fine meshes, was
            # tried here and cost a minute on the 5-link pendulum before a fold it can't pass)
            w, stats = problem.newton(predicted_w, self.P(problem, energy), box, reuse=True)
        self.timings["solve"] += time.perf_counter() - started
        if not stats.feasible:
            return f"corrector: {stats.status}"
        failure = self.branch_guard(problem, w, predicted_w, w_last)
        if failure:
            return failure
        self.unrefined = (energy, w), stats.jacobian_sign  # before any refinement of the mesh
        started = time.perf_counter()
        try:
            candidate = build_mode(
                self.system, self.report, problem, family.mode, w, self.P(problem, energy), stats
            )
        except ModelError as error:  # M singular on the orbit: a smaller step may stay clear
            return str(error)
        if candidate.verification.closure_error > CLOSURE_TOL:
            finest = MAX_INTERVALS if self.adaptive else candidate.mesh.intervals
            candidate = refine_mesh(self.system, self.report, candidate, max_intervals=finest)
        self.timings["verify"] += time.perf_counter() - started
        return candidate

    def extrapolate(self, problem, energy, w_last, secant_w, secant_E):
        """Predicted unknowns at `energy`: the cubic through the last two modes and their
        tangents dw/dE when both are known on this mesh; else the parabola through the
        last three modes when they share the mesh and lie on one side of E; else the
        secant. (The cubic leaves a residual about 100x below the parabola's.)"""
        modes = self.family.modes
        last = modes[-1]
        count = len(modes)
        if count >= 2 and all(
            modes[i].mesh == problem.mesh and i in self.tangents for i in (count - 2, count - 1)
        ):
            before = modes[-2]
            span = last.energy - before.energy
            s = (energy - before.energy) / span
            weights = (
                2 * s**3 - 3 * s**2 + 1,
                s**3 - 2 * s**2 + s,
                3 * s**2 - 2 * s**3,
                s**3 - s**2,
            )
            return (
                weights[0] * before.unknowns
                + weights[1] * span * self.tangents[count - 2]
                + weights[2] * last.unknowns
                + weights[3] * span * self.tangents[count - 1]
            )
        if len(modes) >= 3 and all(m.mesh == problem.mesh for m in modes[-3:]):
            energies = np.array([m.energy for m in modes[-3:]])
            if np.all(np.diff(energies) > 0):
                others = [i for i in range(3)]
                weights = [
                    np.prod(
                        [
                            (energy - energies[j]) / (energies[i] - energies[j])
                            for j in others
                            if j != i
                        ]
                    )
                    for i in others
                ]
                return sum(c * m.unknowns for c, m in zip(weights, modes[-3:], strict=True))
        return w_last + secant_w * ((energy - last.energy) / secant_E)

    def branch_guard(self, problem, w, predicted, w_last):
        """A failure text if the corrected step jumped off the branch, else None."""
        n = self.system.n
        span = problem.duration_index()
        ratio = w[span][0] / predicted[span][0]
        if abs(ratio - 1) > _PERIOD_TOL:
            return f"branch guard: T/2 moved {100 * (ratio - 1):+.1f}% from the prediction"
        found = modal_coordinates(self.report, w[:n])
        expected = modal_coordinates(self.report, predicted[:n])
        cosine = found @ expected / (np.linalg.norm(found) * np.linalg.norm(expected))
        if cosine < _SIMILARITY_TOL:
            return f"branch guard: modal content cosine {cosine:.4f} with the prediction"
        correction = np.linalg.norm(w[:n] - predicted[:n])
        stride = np.linalg.norm(predicted[:n] - w_last[:n])
        if correction > max(stride, 1e-9):
            return "branch guard: the correction exceeded the step"
        return None

    def after_accept(self, candidate: Mode):
        """Accept (or stop on) a corrected, verified candidate; a Stop or None."""
        family, state = self.family, self.family.state
        if candidate.verification.rest_points != 2:
            return self.stopped(
                StopKind.REST_POINTS,
                f"brake points no longer 2: {candidate.verification.rest_points} rest points "
                f"per period at E = {candidate.energy:.6g} J",
            )
        if not candidate.verified and candidate.period > 3 * family.linear_period:
            return self.separatrix(candidate)
        if not candidate.verified:  # the closure failed, and the segment test where run
            from .verify import SEGMENT_TOL

            check = candidate.verification
            largest = check.max_multiplier
            if largest is None:
                largest = np.max(
                    np.abs(
                        floquet_multipliers(
                            self.system, candidate.q0, candidate.period, self.params
                        )
                    )
                )
            segments = ""
            if check.decided_by == "segments":
                polish = (
                    "its multiple-shooting polish failed"
                    if check.polished_defect is None
                    else f"polished defect {check.polished_defect:.1e}, distance to the "
                    f"polished orbit {check.polish_distance:.1e}"
                )
                segments = (
                    f"; the segment test on {check.segments} segments fails too (defect "
                    f"{check.segment_defect:.1e}, {polish}, tolerance {SEGMENT_TOL:g})"
                )
            return self.stopped(
                StopKind.VERIFICATION,
                f"verification failed at E = {candidate.energy:.6g} J: closure "
                f"{check.closure_error:.1e} even on "
                f"{candidate.mesh.intervals} intervals (max {MAX_INTERVALS}) and with "
                f"{check.method} at rtol {check.rtol:g}{segments}; the "
                f"orbit's largest Floquet multiplier is {largest:.3g}, which amplifies "
                "integration errors by that factor over one period",
            )
        if candidate.mesh != self.mesh:  # determinant signs compare on one mesh only:
            started = time.perf_counter()  # look on the old mesh, then drop its signs
            right, sign = self.unrefined
            self.check_branch_point(self.problem(), family.modes[-1], candidate, right, sign)
            self.timings["locate"] += time.perf_counter() - started
            state["mesh"] = candidate.mesh.to_dict()
            state["signs"] = []
        # Newton steps to converge: full steps under arclength, chord steps (contracting
        # about 50x each on a good step) otherwise
        fast, slow = (3, 6) if state["arclength"] else (5, 10)
        iterations = candidate.solver.iterations
        if iterations <= fast:
            state["step"] = min(2 * state["step"], self.max_step)
        elif iterations >= slow:
            state["step"] *= 0.7
        if state["arclength"]:
            self.record_fold(candidate)
        self.accept(candidate, self.problem())
        return None

    def accept(self, mode: Mode, problem):
        family, state = self.family, self.family.state
        family.modes.append(mode)
        self.keep_tangent(len(family.modes) - 1, problem)
        started = time.perf_counter()
        sign = mode.solver.jacobian_sign
        if sign is None or mode.mesh != problem.mesh:  # IPOPT, or refined: factorise here
            sign = problem.jacobian_sign(mode.unknowns, self.P(problem, mode.energy))[0]
        if len(family.modes) >= 2 and state["arclength"]:
            self.check_arclength_change(sign)
        elif len(family.modes) >= 2:
            right = (mode.energy, mode.unknowns)
            self.check_branch_point(problem, family.modes[-2], mode, right, sign)
        state["signs"].append(sign)
        if not self.report.rosenberg_predicted and self.system.n == 2:
            side = _equilibrium_side(mode, self.report.equilibrium)
            if state["sides"] and side * state["sides"][-1] < 0:
                self.locate_crossing(family.modes[-2], mode)
            state["sides"].append(side)
        self.timings["locate"] += time.perf_counter() - started
        self.save()
        self.report_progress()

    # -- events ---------------------------------------------------------------------------

    def record_fold(self, candidate):
        modes = self.family.modes
        if len(modes) >= 2:
            before = modes[-1].energy - modes[-2].energy
            after = candidate.energy - modes[-1].energy
            if before * after < 0:
                self.family.folds.append(_fold_energy(modes[-2], modes[-1], candidate))

    def check_branch_point(self, problem, previous: Mode, mode: Mode, right, sign):
        """Locate a branch point between the accepted modes `previous` and `mode` if the
        condensed determinant on `problem`'s mesh changed sign from `previous` to `right`
        = (energy, w), `mode` as solved on that mesh (before any refinement), and the
        shooting determinant, independent of the mesh, did too (else the collocation's
        change was a mesh artefact). Under pseudo-arclength, see check_arclength_change."""
        state = self.family.state
        if state["arclength"] or not state["signs"] or sign == state["signs"][-1]:
            return
        if self.shooting_sign_changed(previous, mode):
            left = (previous.energy, previous.unknowns)
            self.locate_branch_point(problem, left, right, state["signs"][-1])

    def check_arclength_change(self, sign):
        """Under pseudo-arclength a sign change of the fixed-energy determinant between two
        modes is a fold when E turns at either of them, which only the next mode shows: a
        change is decided one mode late. If E does not turn and the shooting determinant
        changed sign too, it is a branch point, located along the segment."""
        modes, state = self.family.modes, self.family.state
        pending, state["sign_change"] = state.get("sign_change"), None
        if state["signs"] and sign != state["signs"][-1]:
            state["sign_change"] = [len(modes) - 1, state["signs"][-1]]  # the last two modes
        if pending is not None:
            self.decide_sign_change(*pending)

    def decide_sign_change(self, later, left_sign):
        """The sign change between modes `later` - 1 and `later` under arclength: a fold if E
        turns at either (at the last mode of a trace, only the turn before it is known)."""
        modes = self.family.modes
        left, right = modes[later - 1], modes[later]
        steps = np.diff([m.energy for m in modes[max(later - 2, 0) : later + 2]])
        if np.any(steps[:-1] * steps[1:] < 0) or left.mesh != right.mesh:
            return  # E turns: a fold
        if self.shooting_sign_changed(left, right):
            self.locate_on_segment(self.problem(right.mesh), left, right, left_sign)

    def locate_on_segment(self, problem, left: Mode, right: Mode, left_sign):
        """Bisect the segment between two modes in (w, E) for the determinant's sign change,
        each point solved by pseudo-arclength on the hyperplane through it normal to the
        segment (robust next to a fold, where fixed-energy solves can change branch)."""
        start, end = (np.r_[m.unknowns, m.energy] for m in (left, right))
        chord = end - start
        tangent = chord / np.linalg.norm(chord)
        low, high, estimate = 0.0, 1.0, 0.5 * (left.energy + right.energy)
        while (high - low) * abs(chord[-1]) > _LOCATE_TOL:
            middle = 0.5 * (low + high)
            anchor = start + middle * chord
            P = self.P(problem, anchor[-1])
            box = _box(problem, anchor[:-1])
            w, energy, stats = problem.newton(anchor[:-1], P, box, arclength=(tangent, anchor))
            if not stats.feasible:
                break
            estimate = energy
            if problem.jacobian_sign(w, self.P(problem, energy))[0] == left_sign:
                low = middle
            else:
                high = middle
        self.family.branch_points.append(float(estimate))

    def shooting_sign_changed(self, left: Mode, right: Mode) -> bool:
        determinants = [
            brake_jacobian_determinant(
                self.system, m.q0, m.period / 2, self.params, quarter=m.kind == "quarter"
            )
            for m in (left, right)
        ]
        return bool(np.sign(determinants[0]) * np.sign(determinants[1]) < 0)

    def locate_branch_point(self, problem, left, right, left_sign):
        """Locate the determinant's zero between two solutions (energy, w) of the branch on
        `problem`'s mesh: Illinois regula falsi on sign * |det| (scaled by the left one's),
        each iterate solved by marching from one end of the bracket. Next to the zero
        Newton fails (the Jacobian is singular there); the last estimate is recorded."""
        (a, w_a), (b, w_b) = left, right
        reference = problem.jacobian_sign(w_a, self.P(problem, a))[1]

        def march(energy, w_from, energy_from, chord):
            """Solve at `energy` from (w_from, energy_from) along `chord` in 1, else 4 steps."""
            for substeps in (1, 4):
                w, reached = w_from, energy_from
                for k in range(1, substeps + 1):
                    target = energy_from + (energy - energy_from) * k / substeps
                    seed = w + chord * (target - reached)
                    P = self.P(problem, target)
                    w, stats = problem.newton(seed, P, _box(problem, seed), reuse=True)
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
                    sign, logdet = problem.jacobian_sign(w, self.P(problem, energy))
                    return sign * math.exp(min(logdet - reference, 700.0)), w
            return None, None

        f_a = float(left_sign)
        f_b, _ = determinant(b, [(b, w_b), (a, w_a)])
        estimate, side = 0.5 * (a + b), 0
        for _ in range(60):
            if f_b is None or abs(b - a) <= _LOCATE_TOL or f_a == f_b:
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
        self.family.branch_points.append(float(estimate))

    def locate_crossing(self, left: Mode, right: Mode):
        """Refine a mode through qbar between two modes (two-phase problem, energy free)."""
        problem = self.problem(left.mesh, "through_equilibrium")
        closer = left.verification.potential_gap < right.verification.potential_gap
        seed_from = left if closer else right
        w0 = problem.seed(
            seed_from.sample, seed_from.period, self.report.equilibrium, seed_from.energy
        )
        _, durations, _ = problem.unpack(w0)
        total = float(np.sum(durations))
        low, high = sorted((left.energy, right.energy))
        margin = high - low
        P = self.P(problem, seed_from.energy)
        w, stats = problem.solve(w0, P, (0.02 * total, 0.98 * total), (low - margin, high + margin))
        if not stats.feasible:
            return
        grids, _, energy = problem.unpack(w)
        miss = np.linalg.norm(grids[0][: self.system.n, -1] - self.report.equilibrium)
        if miss <= 1e-8 and low - margin < energy < high + margin:
            self.family.equilibrium_crossings.append(float(energy))


# -- helpers ---------------------------------------------------------------------------------


def _box(problem, w, low=0.8, high=1.25):
    predicted = w[problem.duration_index()][0]
    return (low * predicted, high * predicted)


def _scaling_secant(problem, report, w, energy):
    """d(unknowns)/dE near the linear limit: amplitudes scale as sqrt(E), T/2 stays."""
    (X,), _durations, _ = problem.unpack(w)
    n = report.n
    offset = np.r_[report.equilibrium, np.zeros(n)][:, None]
    derivative = (X - offset) / (2 * energy)
    return problem.pack([derivative], [0.0]), 1.0


def _equilibrium_side(mode: Mode, qbar) -> float:
    """Signed distance of qbar from the configuration path (n = 2): which side it lies on."""
    times = np.linspace(0.0, mode.period / 2, 801)
    q, _ = mode.sample(times)
    index = int(np.argmin(np.linalg.norm(q - qbar, axis=1)))
    index = min(max(index, 1), len(times) - 2)
    tangent = q[index + 1] - q[index - 1]
    offset = qbar - q[index]
    return float(tangent[0] * offset[1] - tangent[1] * offset[0])


def _fold_energy(a: Mode, b: Mode, c: Mode) -> float:
    """Extremal energy of the parabola through three modes (parametrised by their order)."""
    E = np.array([a.energy, b.energy, c.energy])
    coefficients = np.polyfit([0.0, 1.0, 2.0], E, 2)
    if coefficients[0] == 0:
        return float(E[1])
    vertex = -coefficients[1] / (2 * coefficients[0])
    return float(np.polyval(coefficients, np.clip(vertex, 0.0, 2.0)))


def _print_progress(family: Family):
    last = family.modes[-1]
    fraction = min(1.0, max(0.0, last.energy / family.energy_max))
    bar = "#" * int(30 * fraction) + "-" * (30 - int(30 * fraction))
    text = (
        f"\r{family.system.name} mode {family.mode} [{bar}] E = {last.energy:.4g}/"
        f"{family.energy_max:g} J, {len(family)} modes, step {family.state['step']:.3g} J, "
        f"closure {last.verification.closure_error:.1e}"
    )
    stream = sys.stderr
    if stream.isatty():
        stream.write(text)
    elif len(family) % 25 == 1:
        stream.write(text.lstrip("\r") + "\n")
    stream.flush()
