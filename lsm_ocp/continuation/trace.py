"""Tracing a family of brake trajectories (an Eigenmanifold) in energy.

`trace_family` checks the request (and, for a resume, that it is the same run), locks
the checkpoint and runs a `Trace`: from the linear limit, the `Stepper` (stepping.py)
proposes each next mode, the stop rules (stops.py) decide whether the trace ends, the
event detectors (events.py) record special points, and the `Recorder` (recorder.py)
checkpoints and reports progress. With a checkpoint file the family is saved after
every accepted step and a killed run resumes exactly.

The trace owns the `ContinuationState` and the options; the stepper, detectors and stop
rules read a `TraceView` and return values. Candidates are verified in chunks: each
joins the stepper's view on the collocation's word, provisionally (the family holds
verified modes only), and the chunk's orbits are integrated together
(`verify.verify_orbits`); the stop rules on candidates, the detectors, the checkpoint
and the progress then see each verified mode in trace order, with the family as it was
when the mode was found, as if it had been verified alone. A mode that fails there is
handled as before (`Stepper.refined`: finer mesh, tighter integrator, polish) after the
trace is rewound to it (the later provisional modes dropped). A checkpoint holds
verified modes only.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import interrupts
from ..checks import check_mesh, check_mode, positive, signal_name
from ..errors import FileError, ModelError, SolveError
from ..io.files import check_writable, locked
from ..model.analysis import analyze
from ..model.system import MechanicalSystem
from ..numerics.calls import blas_single_threaded
from ..numerics.collocation import Mesh
from ..orbit.direct import solve_direct
from ..orbit.mode import Mode
from ..orbit.problem import DEFAULT_MESH, mode_problem
from ..orbit.refine import multipliers_of
from ..orbit.verify import verify_orbit, verify_orbits
from .events import detectors
from .family import Family, SpecialPoint, Stop, StopKind, load_family
from .options import ContinuationOptions
from .recorder import Recorder
from .state import ContinuationState
from .stepping import Stepper, StepperMemory
from .stops import BEFORE_STEP, ON_CANDIDATE
from .view import Detection, TraceView

__all__ = ["Trace", "trace_family", "trace_from_modes"]

_PATH = {"method": "continuation"}  # how the modes of a family were reached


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
    options: ContinuationOptions | None = None,
) -> Family:
    """Trace the family of `mode` from the linear limit up to `energy_max` J above qbar.

    Parameters
    ----------
    system : MechanicalSystem
    mode : linear mode number, 1 = lowest
    energy_max : J above the equilibrium
    rosenberg : trace with the quarter-period problem (Rosenberg systems only)
    mesh : fixed collocation mesh; by default `Mesh()`, doubled where verification needs
    max_step : largest energy step, J (default options.max_step, else energy_max / 25;
        on resume, the file's)
    checkpoint : path rewritten (atomically) after every accepted step, locked against
        other writers while the trace runs; a file there that holds modes is replaced
        only with `overwrite=True` (or when it is the `resume` file)
    resume : path of a checkpoint of the same run to continue: the same model (name,
        expressions, parameter values), mode, `rosenberg`, mesh options and options
        (max_step among them), else FileError naming the difference. A higher
        `energy_max` extends the family; the result equals an uninterrupted run.
    progress : True prints a progress line to stderr; a callable receives the Family
    options : `ContinuationOptions` (default: the defaults; on resume, the file's)

    Returns a `Family`; its `stop` says why the trace ended (`StopKind`: reached
    energy_max, repeated solver failure, separatrix, rest points no longer 2,
    verification failed, interrupted, ...). SIGINT or SIGTERM stops the trace after the
    current step and returns (and saves) what was computed, stop kind INTERRUPTED; a
    second SIGINT raises KeyboardInterrupt at once.
    """
    _check_system(system)
    mode = check_mode(mode, system)
    energy_max = positive("energy_max", energy_max, "J")
    mesh = None if mesh is None else check_mesh(mesh)
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        saved = None
        if resume is not None:
            if not Path(resume).is_file():
                raise FileError(f"cannot resume: {resume} does not exist.")
            saved = load_family(resume, system)
            run = (mode, rosenberg, mesh, energy_max)
            options = _check_same_run(saved, resume, run, options, max_step)
        else:
            options = _requested(options, max_step)
        if checkpoint is not None and not _same_file(checkpoint, resume):
            check_writable(checkpoint, overwrite)
        with interrupts.deferred():
            recorder = Recorder(checkpoint, progress)
            trace = Trace(system, mode, energy_max, rosenberg, mesh, None, recorder, options)
            if saved is not None:
                trace.resume(saved)
            return trace.run()


def trace_from_modes(
    system,
    modes,
    energy_max: float,
    max_step: float | None = None,
    origin: SpecialPoint | None = None,
    parent_info: dict | None = None,
    checkpoint=None,
    resume=None,
    progress=True,
    overwrite: bool = False,
    timings: dict | None = None,
    options: ContinuationOptions | None = None,
) -> Family:
    """Trace a family on from given first `modes` instead of the linear limit, with the
    machinery of `trace_family` (step control, branch guard, verification, special
    points, stability, checkpoint and resume); e.g. a branch switched off another family
    (`branches.trace_branches`).

    modes : verified Modes of `system` in trace order, on one mesh and of one kind, the
        last two (at least two) with increasing energy; where the energy falls from
        the one before the last to the last, the family holds these modes only, with
        the stop FALLS (tracing downward in energy is not done)
    origin, parent_info : the `Family` fields of a branch (kept in the file's header)
    timings : seconds already spent on `modes` (keys "solve", "verify", "locate")
    The other arguments as in `trace_family`; a `resume` file must hold the same run
    (model, mode, kind, options, origin), and then `modes` are not used.
    """
    _check_system(system)
    modes = list(modes)
    energy_max = positive("energy_max", energy_max, "J")
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        saved, mode, rosenberg, options = _first_modes(
            system, modes, resume, origin, _requested(options, max_step, keep_none=True), energy_max
        )
        if checkpoint is not None and not _same_file(checkpoint, resume):
            check_writable(checkpoint, overwrite)
        with interrupts.deferred():
            recorder = Recorder(checkpoint, progress)
            trace = Trace(system, mode, energy_max, rosenberg, None, None, recorder, options)
            trace.family.origin, trace.family.parent_info = origin, dict(parent_info or {})
            if saved is not None:
                trace.resume(saved)
                return trace.run(saved.stop if saved.stop.kind is StopKind.FALLS else None)
            trace.begin(modes, timings)
            if modes[-1].energy < modes[-2].energy:
                message = (
                    f"the branch falls in energy from E = {modes[0].energy:.6g} J (to "
                    f"{modes[-1].energy:.6g} J over its first modes); tracing downward in "
                    "energy is not done"
                )
                return trace.run(trace.stopped(StopKind.FALLS, message))
            return trace.run()


def _check_system(system) -> None:
    if not isinstance(system, MechanicalSystem):
        raise TypeError(f"system must be a lsm_ocp.MechanicalSystem, got {type(system).__name__}.")


def _requested(options, max_step, keep_none: bool = False):
    """The options asked for: `options` (the defaults if None, or None with
    `keep_none`) with the `max_step` keyword (J) over its own."""
    if max_step is not None:
        max_step = positive("max_step", max_step, "J")
        return replace(options or ContinuationOptions(), max_step=max_step)
    return options if options is not None or keep_none else ContinuationOptions()


def _first_modes(system, modes, resume, origin, options, energy_max):
    """(saved Family or None, mode number, rosenberg, options) of `trace_from_modes`:
    the `resume` file's run, checked to be the same, or the given `modes`, checked."""
    saved = None
    if resume is not None and Path(resume).is_file():
        saved = load_family(resume, system)
        saved = saved if saved.modes else None  # nothing kept: start again
    if saved is None and (len(modes) < 2 or len({(m.mesh, m.kind, m.mode) for m in modes}) > 1):
        raise ValueError("give at least two first modes, of one mode number, mesh and kind.")
    first = saved.modes[0] if saved is not None else modes[0]
    mode, rosenberg = first.mode, first.kind == "quarter"
    if saved is not None:
        options = _check_same_run(saved, resume, (mode, rosenberg, None, energy_max), options)
        if saved.origin != origin:
            raise FileError(f"cannot resume {resume}: it is a branch of another origin.")
    return saved, mode, rosenberg, options


def _same_file(a, b) -> bool:
    return b is not None and Path(a).resolve() == Path(b).resolve()


def _check_same_run(saved: Family, path, run, options, max_step=None) -> ContinuationOptions:
    """The options to resume `saved` with (the file's where none are asked for); FileError
    naming what makes the request another run: `run` (mode, rosenberg, mesh, energy_max)
    or the options, compared as one value (the model is checked when the file is loaded)."""
    mode, rosenberg, mesh, energy_max = run
    asked = _requested(options or saved.options, max_step)
    if asked.max_step is None:
        asked = replace(asked, max_step=saved.max_step)
    asked = asked.resolved(energy_max)
    differences = [
        f"{label} {theirs} instead of {mine}"
        for label, mine, theirs in (
            ("mode", saved.mode, mode),
            ("rosenberg", saved.rosenberg, bool(rosenberg)),
            ("mesh", saved.mesh, (mesh or DEFAULT_MESH).to_dict()),
            ("adaptive mesh", saved.adaptive, mesh is None),
        )
        if mine != theirs
    ] + saved.options.differences(asked)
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
    return asked


def first_mode(view: TraceView) -> Mode:
    """The first mode, near the linear limit, by the direct solve (`solve_direct`) from the
    linear mode: at 1e-3 energy_max (or a tenth of the largest step), lowered tenfold (up to
    three times) while the period is not within NEAR_LINEAR of the linear one. Its build,
    solve and verify seconds are billed to the view."""
    energy = min(1e-3 * view.energy_max, 0.1 * view.options.max_step)
    problem = view.problem()  # the one solve_direct uses; its build is billed to "build"
    built, started = problem.build_time, time.perf_counter()
    for attempt in range(4):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore" if attempt < 3 else "default")
            mesh = None if view.adaptive else view.mesh
            first = solve_direct(view.system, view.mode, energy, view.kind == "quarter", mesh)
        if first.on_family or first.problems or not first.verified:
            break
        energy /= 10
    ipopt_build = problem.build_time - built  # where Newton failed and IPOPT was built
    view.bill("build", ipopt_build)
    view.bill("solve", first.solver.wall_time)
    view.bill("verify", time.perf_counter() - started - first.solver.wall_time - ipopt_build)
    if not first.verified or first.problems or not first.on_family:
        raise SolveError(
            f"the first mode at E = {energy:g} J did not verify or is not near the linear "
            f"limit (closure {first.verification.closure_error:.1e}, period "
            f"{first.period:.6g} s against {view.linear_period:.6g} s; "
            f"{first.problems})."
        )
    return first


class Trace:
    """One trace: its family (verified modes, special points), its `ContinuationState`
    (`state`, owned here), its options, the provisional modes of the chunk being
    verified (`pending`), and the parts that do the work: `stepper`, `detectors`,
    `recorder`. The parts read `view()` and return values; only the trace writes."""

    def __init__(self, system, mode, energy_max, rosenberg, mesh, max_step, recorder, options=None):
        self.system, self.report = system, analyze(system)
        if rosenberg and not self.report.rosenberg_predicted:
            raise ModelError(
                f"{system.name}: Rosenberg manifolds are not predicted "
                f"({self.report.rosenberg_reason}); trace with rosenberg=False. Isolated "
                "modes through the equilibrium are located along the way "
                "(Family.equilibrium_crossings)."
            )
        options = options or ContinuationOptions()
        options = replace(options, max_step=max_step or options.max_step).resolved(energy_max)
        self.options, self.adaptive = options, mesh is None
        self.kind = "quarter" if rosenberg else "half"
        self.params = system.param_vector()
        start_mesh = mesh or DEFAULT_MESH
        self.family = Family(
            system=system,
            system_info=system.describe(),
            mode=mode,
            rosenberg=bool(rosenberg),
            energy_max=energy_max,
            equilibrium=self.report.equilibrium.copy(),
            linear_period=float(self.report.linear_periods[mode - 1]),
            mesh=start_mesh.to_dict(),
            adaptive=self.adaptive,
            options=options,
        )
        first_step = min(options.max_step, options.first_step_ratio * energy_max)
        self.state = ContinuationState(first_step, start_mesh, chunk=options.chunk_start)
        self.recorder = recorder
        self.stepper = Stepper(self.view)
        self.detectors = detectors(self.report, system.n)
        self.pending: list[_Provisional] = []  # the provisional modes, in trace order

    # -- what the parts see ----------------------------------------------------------------

    @property
    def timings(self) -> dict:
        return self.recorder.timings

    def view(self, provisional: bool = True) -> TraceView:
        """The trace as its parts see it: the accepted modes with the `provisional` ones
        of the chunk (the stepper's and the step rules' view) or without them (the
        family as it is: the detectors' and the candidate rules' view)."""
        family = self.family
        modes = tuple(family.modes)
        if provisional:
            modes += tuple(entry.mode for entry in self.pending)
        return TraceView(
            system=self.system,
            report=self.report,
            params=self.params,
            mode=family.mode,
            kind=self.kind,
            adaptive=self.adaptive,
            energy_max=family.energy_max,
            linear_period=family.linear_period,
            period_multiple=int(family.parent_info.get("period_multiple", 1)),
            options=self.options,
            modes=modes,
            special_points=tuple(family.special_points),
            state=self.state,
            unrefined=self.stepper.unrefined,
            timings=MappingProxyType(self.timings),
            build=self.problem,
            bill=self._bill,
        )

    def problem(self, mesh=None, kind=None):
        """The mode problem on `mesh` (default the current one), built once per system."""
        started = time.perf_counter()
        problem = mode_problem(self.system, mesh or self.state.mesh, kind or self.kind)
        self._bill("build", time.perf_counter() - started)
        return problem

    def nlp_params(self, problem, energy: float) -> np.ndarray:
        """The NLP parameters of `problem` at `energy` (J above qbar)."""
        report = self.report
        return problem.nlp_params(
            energy, report.equilibrium_energy, report.equilibrium, self.params
        )

    def _bill(self, activity: str, seconds: float) -> None:
        self.timings[activity] += seconds

    def stopped(self, kind: StopKind, message: str) -> Stop:
        """A Stop at the last accepted mode."""
        return self.view().stopped(kind, message)

    # -- the loop -------------------------------------------------------------------------

    def resume(self, saved: Family):
        """Continue `saved` (checked to be the same run by `_check_same_run`)."""
        self.family.modes, self.family.special_points = saved.modes, saved.special_points
        self.state = saved.state
        for mode in self.family.modes:
            mode.system = self.system
        self.timings.update({k: v for k, v in saved.timings.items() if k in self.timings})
        problem = self.problem()
        for index in range(max(len(saved.modes) - 2, 0), len(saved.modes)):
            self.stepper.signs[index] = self._sign_of(problem, saved.modes[index])
            self.stepper.keep_tangent(index, problem)  # as the uninterrupted run had them

    def begin(self, modes, timings: dict | None = None):
        """Start from given first `modes` (verified, in trace order, on one mesh) instead
        of the linear limit: each accepted as a step would be; `timings` (s) spent on
        them are added to the trace's."""
        self.state = replace(self.state, mesh=modes[0].mesh)
        for name, seconds in (timings or {}).items():
            if name in self.timings:
                self.timings[name] += seconds
        for mode in modes:
            self.accept(mode)
        last_step = abs(modes[-1].energy - modes[-2].energy)
        step = min(self.options.max_step, max(last_step, self.options.min_step))
        self.state = replace(self.state, step=step)

    def run(self, stop: Stop | None = None) -> Family:
        """Step until a stop rule, a failure or an interrupt ends the trace (a `stop`
        given ends it at once); the detectors finish, the family is saved and returned.
        BLAS runs on one thread meanwhile (`calls.blas_single_threaded`)."""
        with blas_single_threaded():
            return self._run(stop)

    def _run(self, stop: Stop | None) -> Family:
        started = time.perf_counter() - sum(self.timings.values())
        try:
            if not self.family.modes and not interrupts.requested():
                self.accept(first_mode(self.view()))
            while stop is None:  # a finished family is finished, whatever was asked after
                stop = self.finished() or self.interrupted() or self.step()
                if stop is not None and self.pending:
                    stop = self.flush(stop)  # None where a rewind goes on from a mode
        except SolveError as error:
            stop = Stop(StopKind.START_FAILED, f"could not start: {error}")
        if self.pending:  # not verified: never saved
            self.rewind()
        located = time.perf_counter()
        for detector in self.detectors:
            points = detector.finish(self.view(), stop)
            if points is not None:
                self.family.special_points = list(points)
        self.timings["locate"] += time.perf_counter() - located
        self.family.stop, self.family.state = stop, self.state
        self.timings["total"] = time.perf_counter() - started
        self.family.timings = dict(self.timings)
        self.recorder.save(self.family)
        self.recorder.close()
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

    def finished(self) -> Stop | None:
        """The Stop of a stop rule on the last accepted mode (energy_max reached, ...)."""
        view = self.view()
        return next((s for rule in BEFORE_STEP if (s := rule(view, view.modes[-1]))), None)

    def step(self) -> Stop | None:
        """One continuation step; a Stop, or None to go on. Verifying in chunks, the
        candidate is accepted provisionally, and a full chunk verified (`flush`)."""
        result = self.stepper.next_mode()
        self.state = replace(self.state, step=result.step, arclength=result.arclength)
        if isinstance(result.outcome, Stop):
            return result.outcome
        if not self.options.chunked:
            return self.settle(result.outcome)
        before = self.snapshot()
        self.state = replace(self.state, step=self.stepper.adapt(result.outcome))
        self.accept(result.outcome, provisional=before)
        return self.flush() if len(self.pending) >= self.state.chunk else None

    def settle(self, candidate: Mode) -> Stop | None:
        """A verified `candidate` through the stop rules, the detectors' `before_accept`,
        step control and `accept`; a Stop, or None to go on."""
        stop = self.candidate_stop(candidate)
        if stop is not None:
            return stop
        self.detect_before(candidate)
        self.state = replace(self.state, step=self.stepper.adapt(candidate))
        self.accept(candidate)
        return None

    def candidate_stop(self, candidate: Mode) -> Stop | None:
        """The Stop of the first stop rule on a verified candidate (ON_CANDIDATE), or None."""
        view = self.view(provisional=False)
        return next((s for rule in ON_CANDIDATE if (s := rule(view, candidate))), None)

    def flush(self, stop: Stop | None = None) -> Stop | None:
        """Verify the provisional modes together (`verify.verify_orbits`), then take them
        in trace order as a trace verifying each alone would: the stop rules and the
        detectors see each verified mode with the family as it was then, and it is
        checkpointed and reported. At a mode that fails (refined by `Stepper.refined`)
        or where a stop rule ends the trace, the trace is rewound to it (the later
        provisional modes dropped) and goes on from there. A stop request arriving
        while a mode is reported keeps the modes up to it. Returns `stop` (the trace's,
        found after the last provisional mode) if all pass, else the Stop of the
        rewound step or None."""
        live, asked = self.state, interrupts.requested()
        for entry, check in zip(list(self.pending), self._chunk_checks(), strict=True):
            candidate = replace(entry.mode, verification=check or self._verified_alone(entry.mode))
            self.state = replace(
                self.state, step=entry.before.step, arclength=entry.before.arclength
            )
            if check_failed(candidate, self.options):
                self.rewind()
                return self.settle(self.stepper.refined(candidate))
            rule_stop = self.candidate_stop(candidate)
            if rule_stop is not None:
                self.rewind()
                return rule_stop
            self.detect_before(candidate)
            del self.pending[0]  # verified
            self.family.modes.append(candidate)
            self.detect(candidate, self.stepper.signs[len(self.family.modes) - 1])
            self.state = replace(self.state, step=entry.after.step, arclength=entry.after.arclength)
            self._save()
            if interrupts.requested() and not asked and self.pending:
                after = self.state
                self.rewind()  # asked while reporting: stop after this mode
                self.state = replace(self.state, step=after.step, arclength=after.arclength)
                return None
        self.state = replace(self.state, step=live.step, arclength=live.arclength)
        # the detectors' solves replaced the Jacobian kept for the next step's chord steps
        self.stepper.keep_tangent(len(self.family.modes) - 1, self.problem())
        closure = self.family.modes[-1].verification.closure_error
        risky = closure > self.options.chunk_risk * self.options.verify.closure_tol
        chunk = (
            self.options.chunk_start if risky else min(2 * self.state.chunk, self.options.chunk_max)
        )
        self.state = replace(self.state, chunk=chunk)
        return stop

    def _chunk_checks(self) -> list:
        """The provisional modes' Verifications from one batch (`verify_orbits`), None
        where not clearly passing together."""
        started = time.perf_counter()
        modes = [entry.mode for entry in self.pending]
        checks = verify_orbits(
            self.system,
            [m.q0 for m in modes],
            [m.period for m in modes],
            self.report.equilibrium,
            self.params,
            alone=False,
            options=self.options.verify,
        )
        self._bill("verify", time.perf_counter() - started)
        return checks

    def _verified_alone(self, mode: Mode):
        """The Verification of `mode` integrated alone, as build_mode would."""
        started = time.perf_counter()
        tol = self.options.verify.tol
        check = verify_orbit(
            self.system, mode.q0, mode.period, self.report.equilibrium, self.params, tol, tol
        )
        self._bill("verify", time.perf_counter() - started)
        return check

    def snapshot(self) -> ContinuationState:
        """The state a rewind to the next candidate restores the stepper's part of (step
        and arclength mode; the detectors see verified modes only: nothing to undo)."""
        return self.state

    def rewind(self) -> None:
        """Back to just before the first provisional mode was accepted: it and the
        later ones are dropped, the stepper's memory and its part of the state restored,
        the chunk back to chunk_start."""
        first = self.pending[0]
        self.stepper.restore(first.memory)
        before = first.before
        chunk = self.options.chunk_start
        self.state = replace(self.state, step=before.step, arclength=before.arclength, chunk=chunk)
        self.pending = []

    def detect_before(self, candidate: Mode) -> None:
        """The detectors' `before_accept` on a verified candidate (timed as locate);
        then the continuation moves to the candidate's mesh (refined)."""
        started = time.perf_counter()
        for detector in self.detectors:
            self._record(detector.before_accept(self.view(provisional=False), candidate))
        if candidate.mesh != self.state.mesh:
            self.state = replace(self.state, mesh=candidate.mesh)
        self._bill("locate", time.perf_counter() - started)

    def detect(self, mode: Mode, sign: int) -> None:
        """The detectors' `accepted` on the verified last mode (timed as locate)."""
        started = time.perf_counter()
        for detector in self.detectors:
            self._record(detector.accepted(self.view(provisional=False), mode, sign))
        self._bill("locate", time.perf_counter() - started)

    def _record(self, detection: Detection) -> None:
        """A detector's points into the family (each at the index of the nearer of its
        two modes; one not accepted yet gets the next index), its changes into the state."""
        modes = self.family.modes
        for found in detection.points:
            indices = [_index_of(modes, m) for m in found.between] or [0]
            energy = found.energy
            index = min(indices, key=lambda i: abs(_energy_at(modes, found.between, i) - energy))
            self.family.special_points.append(
                SpecialPoint(found.kind, float(energy), index, found.data)
            )
        self.state = self.state.with_detected(dict(detection.changes))

    def _sign_of(self, problem, mode: Mode) -> int:
        """The fixed-energy determinant's sign of an accepted `mode` on `problem`'s mesh
        (its Newton's, or factorised here after IPOPT or a refinement)."""
        sign = mode.solver.jacobian_sign
        if sign is None or mode.mesh != problem.mesh:
            sign = problem.jacobian_sign(mode.unknowns, self.nlp_params(problem, mode.energy))[0]
        return sign

    def accept(self, mode: Mode, provisional: ContinuationState | None = None):
        """Append `mode` (with its multipliers), let the detectors see it, checkpoint and
        report; a `provisional` mode (given the state `snapshot` before it) only joins
        the chunk and the stepper (`flush` does the rest once it is verified)."""
        problem = self.problem()
        multipliers = multipliers_of(self.system, self.report, mode)
        mode = replace(mode, multipliers=multipliers, on_family=True, path=_PATH)
        index = len(self.family.modes) + len(self.pending)
        if provisional is None:
            self.family.modes.append(mode)
        else:
            memory = self.stepper.memory()
            self.pending.append(_Provisional(mode, provisional, self.state, memory))
        started = time.perf_counter()
        sign = self._sign_of(problem, mode)
        self.stepper.signs[index] = sign
        self._bill("locate", time.perf_counter() - started)
        if provisional is None:
            self.detect(mode, sign)
        # after the detectors, whose solves replace the problem's kept Jacobian: the next
        # step then starts from the Jacobian at this mode, as a resumed trace does
        self.stepper.keep_tangent(index, problem)
        if provisional is None:
            self._save()

    def _save(self) -> None:
        """Checkpoint and report the family with the current state."""
        self.family.state = self.state
        self.recorder.save(self.family)
        self.recorder.report(self.family)


@dataclass(frozen=True)
class _Provisional:
    """A provisional mode of a chunk: the `mode`, the state `before` it was accepted
    (its `snapshot`) and just `after`, and the stepper's `memory` just before it."""

    mode: Mode
    before: ContinuationState
    after: ContinuationState
    memory: StepperMemory


def check_failed(candidate: Mode, options: ContinuationOptions) -> bool:
    """The closure of a verified candidate exceeds the closure tolerance."""
    return candidate.verification.closure_error > options.verify.closure_tol


def _index_of(modes, mode) -> int:
    """The index `mode` has in `modes`, or will have (the next) if not accepted yet."""
    return next((i for i in range(len(modes) - 1, -1, -1) if modes[i] is mode), len(modes))


def _energy_at(modes, between, index) -> float:
    return modes[index].energy if index < len(modes) else between[-1].energy
