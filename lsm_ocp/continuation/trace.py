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
from ..io.files import another_run, check_writable, locked, nothing_to_resume, same_file
from ..model.analysis import analyze, warn_if_resonant
from ..model.limits import outside_limits
from ..model.system import MechanicalSystem
from ..numerics.calls import blas_single_threaded
from ..numerics.collocation import Mesh
from ..orbit.brake import BrakeKind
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
from .stops import BEFORE_STEP, ON_CANDIDATE, first_stop, period_multiple
from .view import Detection, Found, TraceView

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
    max_step : largest energy step, J (over options.max_step; default energy_max / 25)
    checkpoint : path rewritten (atomically) after every accepted step, locked against
        other writers while the trace runs; a file there that holds modes is replaced
        only with `overwrite=True` (or when it is the `resume` file)
    resume : path of a checkpoint of the same run to continue: the same model (name,
        expressions, parameter values), mode, `rosenberg`, mesh options and options
        (max_step among them), else FileError naming the difference. A higher
        `energy_max` extends the family; the result equals an uninterrupted run.
    progress : True prints a progress line to stderr; a callable receives the Family
    options : `ContinuationOptions` (default the defaults; on resume, the file's)

    Returns a `Family`; its `stop` says why the trace ended (`StopKind`). SIGINT or
    SIGTERM stops the trace after the current step and returns (and saves) what was
    computed, stop kind INTERRUPTED; a second SIGINT raises KeyboardInterrupt at once.
    """
    _check_system(system)
    mode = check_mode(mode, system)
    energy_max = positive("energy_max", energy_max, "J")
    mesh = None if mesh is None else check_mesh(mesh)
    warn_if_resonant(analyze(system), mode)
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        saved = None
        if resume is not None:
            if not Path(resume).exists():  # a folder there is refused by the reader
                raise nothing_to_resume(resume)
            saved = load_family(resume, system)
            run = (mode, rosenberg, mesh, energy_max)
            options = _check_same_run(saved, resume, run, options, max_step)
        else:
            options = _requested(options, max_step)
        if checkpoint is not None and not same_file(checkpoint, resume):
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
        if checkpoint is not None and not same_file(checkpoint, resume):
            check_writable(checkpoint, overwrite)
        with interrupts.deferred():
            recorder = Recorder(
                checkpoint, progress, first_modes=0 if saved is not None else len(modes)
            )
            branch = {"origin": origin, "parent_info": parent_info}
            trace = Trace(
                system, mode, energy_max, rosenberg, None, None, recorder, options, **branch
            )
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
                return trace.run(trace.view().stopped(StopKind.FALLS, message))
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
    mode, rosenberg = first.mode, first.kind == BrakeKind.QUARTER
    if saved is not None:
        options = _check_same_run(saved, resume, (mode, rosenberg, None, energy_max), options)
        if saved.origin != origin:
            raise FileError(f"cannot resume {resume}: it is a branch of another origin.")
    return saved, mode, rosenberg, options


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
        (label, asked_value, stored)
        for label, stored, asked_value in (
            ("mode", saved.mode, mode),
            ("rosenberg", saved.rosenberg, bool(rosenberg)),
            ("mesh", saved.mesh, (mesh or DEFAULT_MESH).to_dict()),
            ("adaptive mesh", saved.adaptive, mesh is None),
        )
        if stored != asked_value
    ] + saved.options.differences(asked)
    if differences:
        raise another_run(
            path, "run", differences, "Resume with the file's options, or start a new file."
        )
    reached = float(np.max(saved.energies)) if len(saved) else 0.0
    if energy_max < reached * (1 - 1e-12):
        raise FileError(
            f"cannot resume {path} to energy_max = {energy_max:g} J: the file already reaches "
            f"{reached:.6g} J. Ask for energy_max >= {reached:.6g} J to extend it, or read it "
            "with load_family."
        )
    return asked


class LimitsLeft(SolveError):
    """The equilibrium, or the first mode (verified and near the linear limit), lies
    outside the joint limits: no mode of the family is a pose the robot can take."""


def _start_failure(error: SolveError) -> Stop:
    """The stop of a trace that could not start: JOINT_LIMITS where they are the reason."""
    if isinstance(error, LimitsLeft):
        return Stop(StopKind.JOINT_LIMITS, str(error))
    return Stop(StopKind.START_FAILED, f"could not start: {error}")


def first_mode(view: TraceView) -> Mode:
    """The first mode, near the linear limit, by the direct solve (`solve_direct`) from the
    linear mode: at 1e-3 energy_max (or a tenth of the largest step), lowered tenfold (up to
    three times) while the period is not within NEAR_LINEAR of the linear one. Its build,
    solve and verify seconds are billed to the view."""
    if view.report.joint_limit_problems:
        raise LimitsLeft("; ".join(view.report.joint_limit_problems))
    energy = min(1e-3 * view.energy_max, 0.1 * view.options.max_step)
    problem = view.problem()  # the one solve_direct uses; its build is billed to "build"
    built, started = problem.build_time, time.perf_counter()
    for attempt in range(4):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore" if attempt < 3 else "default")
            mesh = None if view.adaptive else view.mesh
            first = solve_direct(
                view.system,
                view.mode,
                energy,
                view.kind == BrakeKind.QUARTER,
                mesh,
                verify_options=view.options.verify,
            )
        if first.on_family or first.problems or not first.verified:
            break
        energy /= 10
    ipopt_build = problem.build_time - built  # where Newton failed and IPOPT was built
    view.bill("build", ipopt_build)
    view.bill("solve", first.solver.wall_time)
    view.bill("verify", time.perf_counter() - started - first.solver.wall_time - ipopt_build)
    outside = [outside_limits(view.system.limits, q) for q in (first.q0, first.q1)]
    if first.verified and first.on_family and any(index.size for index in outside):
        raise LimitsLeft(
            f"could not start: the first mode at E = {energy:g} J leaves the joint limits: "
            + "; ".join(first.problems)
            + " (verified, closure "
            f"{first.verification.closure_error:.1e}). Put the springs' rest positions "
            "inside the limits so that the modes around the equilibrium stay there."
        )
    if not first.verified or first.problems or not first.on_family:
        raise SolveError(
            f"the first mode at E = {energy:g} J did not verify or is not near the linear "
            f"limit (closure {first.verification.closure_error:.1e}, period "
            f"{first.period:.6g} s against {view.linear_period:.6g} s; "
            f"{first.problems})."
        )
    return first


class Trace:
    """One trace: its family (verified modes), `state` (a `ContinuationState`), options,
    the provisional modes of its chunk (`pending`) and the parts that do the work
    (`stepper`, `detectors`, `recorder`), which read `view()` and return values."""

    def __init__(
        self, system, mode, energy_max, rosenberg, mesh, max_step, recorder, options=None, **branch
    ):
        """`branch`: the Family's `origin` and `parent_info` of a branch."""
        self.system, self.report = system, _analysis(system, rosenberg)
        options = options or ContinuationOptions()
        self.options = replace(options, max_step=max_step or options.max_step).resolved(energy_max)
        self.kind, self.adaptive = BrakeKind.QUARTER if rosenberg else BrakeKind.HALF, mesh is None
        self.params = system.param_vector()
        start_mesh = mesh or DEFAULT_MESH
        self.family = _new_family(self, mode, rosenberg, energy_max, start_mesh, branch)
        first_step = min(self.options.max_step, self.options.first_step_ratio * energy_max)
        self.state = ContinuationState(first_step, start_mesh, chunk=self.options.chunk_start)
        self.recorder = recorder
        self.stepper = Stepper(self.view)
        self.detectors = detectors(self.report, system.n)
        self.pending: list[_Provisional] = []  # the provisional modes, in trace order
        self._fixed = _view_fields(self)  # what every view holds

    def view(self, provisional: bool = True) -> TraceView:
        """The trace as its parts see it: the accepted modes with the `provisional` ones
        of the chunk (the stepper's and the step rules' view) or without them (the
        family as it is: the detectors' and the candidate rules' view)."""
        modes = (*self.family.modes, *(e.mode for e in self.pending if provisional))
        return TraceView(
            **self._fixed,
            modes=modes,
            special_points=tuple(self.family.special_points),
            state=self.state,
            unrefined=self.stepper.unrefined,
            tangents=MappingProxyType(self.stepper.tangents),
            timings=MappingProxyType(self.recorder.timings),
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
        self.recorder.timings[activity] += seconds

    # -- the loop -------------------------------------------------------------------------

    def resume(self, saved: Family):
        """Continue `saved` (checked to be the same run by `_check_same_run`)."""
        self.family.modes, self.family.special_points = saved.modes, saved.special_points
        self.state = saved.state or self.state  # files of lsm_ocp 0.1 may hold none
        for mode in self.family.modes:
            mode.system = self.system
        self.recorder.timings.update(
            {k: v for k, v in saved.timings.items() if k in self.recorder.timings}
        )
        problem = self.problem()
        for index in range(max(len(saved.modes) - 2, 0), len(saved.modes)):
            self.stepper.signs[index] = determinant_sign(self, problem, saved.modes[index])
            self.stepper.keep_tangent(index, problem)  # as the uninterrupted run had them

    def begin(self, modes, timings: dict | None = None):
        """Start from given first `modes` (verified, in trace order, on one mesh) instead
        of the linear limit: each accepted as a step would be; `timings` (s) spent on
        them are added to the trace's."""
        self.state = replace(self.state, mesh=modes[0].mesh)
        for name in set(timings or {}) & set(self.recorder.timings):
            self._bill(name, timings[name])
        for mode in modes:
            self.accept(mode)
        last_step = abs(modes[-1].energy - modes[-2].energy)
        step = min(self.options.max_step, max(last_step, self.options.smallest_step))
        self.state = replace(self.state, step=step)

    def run(self, stop: Stop | None = None) -> Family:
        """Step until a stop rule, a failure or an interrupt ends the trace (a `stop`
        given ends it at once); the detectors finish, the family is saved and returned.
        BLAS runs on one thread meanwhile (`calls.blas_single_threaded`)."""
        with blas_single_threaded():
            started = time.perf_counter() - sum(self.recorder.timings.values())
            try:
                if not self.family.modes and not interrupts.requested():
                    self.accept(first_mode(self.view()))
                while stop is None:  # a finished family is finished, whatever was asked after
                    view = self.view()
                    last = view.modes[-1:]  # none where asked to stop before the first mode
                    stop = (last and first_stop(BEFORE_STEP, view, *last)) or interrupt_stop(view)
                    stop = stop or self.step()
                    if stop is not None and self.pending:
                        stop = self.flush(stop)  # None where a rewind goes on from a mode
            except SolveError as error:
                stop = _start_failure(error)
            return self._finish(stop, started)

    def _finish(self, stop: Stop, started: float) -> Family:
        """Drop what is not verified, let the detectors finish, save and close."""
        if self.pending:  # not verified: never saved
            self.rewind()
        located = time.perf_counter()
        for detector in self.detectors:
            points = detector.finish(self.view(), stop)
            if points is not None:
                self.family.special_points = list(points)
        self._bill("locate", time.perf_counter() - located)
        self.family.stop, self.family.state = stop, self.state
        self.recorder.timings["total"] = time.perf_counter() - started
        self.family.timings = dict(self.recorder.timings)
        self.recorder.save(self.family)
        self.recorder.close()
        return self.family

    def step(self) -> Stop | None:
        """One continuation step; a Stop, or None to go on. Verifying in chunks, the
        candidate is accepted provisionally, and a full chunk verified (`flush`)."""
        result = self.stepper.next_mode()
        self.state = replace(self.state, step=result.step, arclength=result.arclength)
        if isinstance(result.outcome, Stop):
            return result.outcome
        if not self.options.chunked:
            return self.settle(result.outcome)
        before = self.state  # a rewind restores the stepper's part of it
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
        return first_stop(ON_CANDIDATE, self.view(provisional=False), candidate)

    def flush(self, stop: Stop | None = None) -> Stop | None:
        """Verify the provisional modes together (`verify.verify_orbits`), then take them
        in trace order as if each were verified alone: stop rules and detectors see each
        with the family as it was then; it is checkpointed and reported. At a mode that
        fails (refined by `Stepper.refined`) or that a stop rule ends at, the trace is
        rewound to it. A stop request arriving while a mode is reported keeps the modes
        up to it. Returns `stop` if all pass, else the rewound step's Stop or None."""
        live, asked = self.state, interrupts.requested()
        view = self.view()
        checks = chunk_checks(view, [entry.mode for entry in self.pending])
        for entry, check in zip(list(self.pending), checks, strict=True):
            candidate = replace(entry.mode, verification=check or verified_alone(view, entry.mode))
            self.state = _stepping_as(self.state, entry.before)
            if candidate.verification.closure_error > self.options.verify.closure_tol:
                self.rewind()
                return self.settle(self.stepper.refined(candidate))
            rule_stop = self.candidate_stop(candidate)
            if rule_stop is not None:
                self.rewind()
                return rule_stop
            self.detect_before(candidate)
            del self.pending[0]  # verified
            self.family.modes.append(candidate)
            self.detect("accepted", candidate, self.stepper.signs[len(self.family.modes) - 1])
            self.state = _stepping_as(self.state, entry.after)
            self._save()
            if interrupts.requested() and not asked and self.pending:
                self.rewind()  # asked while reporting: stop after this mode
                self.state = _stepping_as(self.state, entry.after)
                return None
        self.state = _stepping_as(self.state, live)
        # the detectors' solves replaced the Jacobian kept for the next step's chord steps
        self.stepper.keep_tangent(len(self.family.modes) - 1, self.problem())
        self.state = replace(
            self.state, chunk=next_chunk(self.state.chunk, self.family, self.options)
        )
        return stop

    def rewind(self) -> None:
        """Back to just before the first provisional mode: it and the later ones dropped,
        the stepper's memory and its part of the state restored (the detectors saw
        verified modes only), the chunk back to chunk_start."""
        first = self.pending[0]
        self.stepper.restore(first.memory)
        self.state = replace(_stepping_as(self.state, first.before), chunk=self.options.chunk_start)
        self.pending = []

    def detect_before(self, candidate: Mode) -> None:
        """The detectors' `before_accept` on a verified candidate; then the continuation
        moves to the candidate's mesh (refined)."""
        self.detect("before_accept", candidate)
        if candidate.mesh != self.state.mesh:
            self.state = replace(self.state, mesh=candidate.mesh)

    def detect(self, hook: str, *args) -> None:
        """Each detector's `hook` ("before_accept", "accepted") on a verified mode, with
        the family as it is (timed as locate)."""
        started = time.perf_counter()
        for detector in self.detectors:
            self._record(getattr(detector, hook)(self.view(provisional=False), *args))
        self._bill("locate", time.perf_counter() - started)

    def _record(self, detection: Detection) -> None:
        """A detector's points into the family, its changes into the state."""
        modes = self.family.modes
        self.family.special_points += [special_point(found, modes) for found in detection.points]
        self.state = self.state.with_detected(dict(detection.changes))

    def accept(self, mode: Mode, provisional: ContinuationState | None = None):
        """Append `mode` (with its multipliers), let the detectors see it, checkpoint and
        report; a `provisional` mode (given the state before it) only joins the chunk
        and the stepper (`flush` does the rest once it is verified)."""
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
        sign = determinant_sign(self, problem, mode)
        self.stepper.signs[index] = sign
        self._bill("locate", time.perf_counter() - started)
        if provisional is None:
            self.detect("accepted", mode, sign)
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


def _analysis(system, rosenberg: bool):
    """`analyze(system)`; ModelError for `rosenberg` where its manifolds are not predicted."""
    report = analyze(system)
    if rosenberg and not report.rosenberg_predicted:
        raise ModelError(
            f"{system.name}: Rosenberg manifolds are not predicted "
            f"({report.rosenberg_reason}); trace with rosenberg=False. Isolated "
            "modes through the equilibrium are located along the way "
            "(Family.equilibrium_crossings)."
        )
    return report


def _view_fields(trace: Trace) -> dict:
    """The fields of every `TraceView` of `trace` that stay fixed while it runs."""
    family = trace.family
    return {
        "system": trace.system,
        "report": trace.report,
        "params": trace.params,
        "mode": family.mode,
        "kind": trace.kind,
        "adaptive": trace.adaptive,
        "energy_max": family.energy_max,
        "linear_period": family.linear_period,
        "period_multiple": period_multiple(family),
        "options": trace.options,
        "build": trace.problem,
        "bill": trace._bill,
    }


def _new_family(trace: Trace, mode, rosenberg, energy_max, mesh: Mesh, branch: dict) -> Family:
    """The empty Family a trace starts (`branch`: its origin and parent_info, if any)."""
    report = trace.report
    return Family(
        system=trace.system,
        system_info=trace.system.describe(),
        mode=mode,
        rosenberg=bool(rosenberg),
        energy_max=energy_max,
        equilibrium=report.equilibrium.copy(),
        linear_period=float(report.linear_periods[mode - 1]),
        mesh=mesh.to_dict(),
        adaptive=trace.adaptive,
        options=trace.options,
        origin=branch.get("origin"),
        parent_info=dict(branch.get("parent_info") or {}),
    )


def interrupt_stop(view: TraceView) -> Stop | None:
    """The stop of a trace asked to end (SIGINT, SIGTERM, a parent's request)."""
    if not interrupts.requested():
        return None
    signum = interrupts.received()
    by = f" by {signal_name(signum)}" if signum else ""
    return view.stopped(
        StopKind.INTERRUPTED, f"interrupted{by}; every accepted mode is kept (resume it)"
    )


def chunk_checks(view: TraceView, modes) -> list:
    """The Verifications of provisional `modes` from one batch (`verify_orbits`), None
    where not clearly passing together (billed)."""
    started = time.perf_counter()
    checks = verify_orbits(
        view.system,
        [m.q0 for m in modes],
        [m.period for m in modes],
        view.report.equilibrium,
        view.params,
        alone=False,
        options=view.options.verify,
    )
    view.bill("verify", time.perf_counter() - started)
    return checks


def verified_alone(view: TraceView, mode: Mode):
    """The Verification of `mode` integrated alone, as build_mode would (billed)."""
    started = time.perf_counter()
    check = verify_orbit(
        view.system,
        mode.q0,
        mode.period,
        view.report.equilibrium,
        view.params,
        options=view.options.verify,
    )
    view.bill("verify", time.perf_counter() - started)
    return check


def determinant_sign(trace: Trace, problem, mode: Mode) -> int:
    """The fixed-energy determinant's sign of an accepted `mode` on `problem`'s mesh
    (its Newton's, or factorised here after IPOPT or a refinement)."""
    sign = mode.solver.jacobian_sign
    if sign is None or mode.mesh != problem.mesh:
        sign = problem.jacobian_sign(mode.unknowns, trace.nlp_params(problem, mode.energy))[0]
    return sign


def next_chunk(chunk: int, family: Family, options: ContinuationOptions) -> int:
    """The chunk after one that verified: doubled up to chunk_max, or chunk_start where
    the last closure exceeds chunk_risk x closure_tol (a failure may come soon)."""
    closure = family.modes[-1].verification.closure_error
    risky = closure > options.chunk_risk * options.verify.closure_tol
    return options.chunk_start if risky else min(2 * chunk, options.chunk_max)


def special_point(found: Found, modes) -> SpecialPoint:
    """The SpecialPoint of a detector's `found` point: its index is that of the nearer
    of its two modes among `modes` (one not accepted yet gets the next index)."""
    indices = [_index_of(modes, m) for m in found.between] or [0]
    energy = float(found.energy)
    index = min(indices, key=lambda i: abs(_energy_at(modes, found.between, i) - energy))
    return SpecialPoint(found.kind, energy, index, found.data)


def _stepping_as(state: ContinuationState, other: ContinuationState) -> ContinuationState:
    """`state` with the stepper's part (step, arclength) of `other`."""
    return replace(state, step=other.step, arclength=other.arclength)


@dataclass(frozen=True)
class _Provisional:
    """A provisional mode of a chunk: the `mode`, the state `before` it was accepted
    (its `snapshot`) and just `after`, and the stepper's `memory` just before it."""

    mode: Mode
    before: ContinuationState
    after: ContinuationState
    memory: StepperMemory


def _index_of(modes, mode) -> int:
    """The index `mode` has in `modes`, or will have (the next) if not accepted yet."""
    return next((i for i in range(len(modes) - 1, -1, -1) if modes[i] is mode), len(modes))


def _energy_at(modes, between, index) -> float:
    return modes[index].energy if index < len(modes) else between[-1].energy
