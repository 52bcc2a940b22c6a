"""Tracing a family of brake trajectories (an Eigenmanifold) in energy.

`trace_family` checks the request (and, for a resume, that it is the same run), locks
the checkpoint and runs a `Trace`: from the linear limit, the `Stepper` (stepping.py)
proposes each next mode, the stop rules (stops.py) decide whether the trace ends, the
event detectors (events.py) record special points, and the `Recorder` (recorder.py)
checkpoints and reports progress. With a checkpoint file the family is saved after
every accepted step and a killed run resumes exactly.

Candidates are verified in chunks: each joins the family and the stepper on the
collocation's word, provisionally, and the chunk's orbits are integrated together
(`verify.verify_orbits`); the stop rules on candidates, the detectors, the checkpoint
and the progress then see each verified mode in trace order, with the family as it was
when the mode was found, as if it had been verified alone. A mode that fails there is
handled as before (`Stepper.refined`: finer mesh, tighter integrator, polish) after the
trace is rewound to it (the later provisional modes dropped). A checkpoint holds
verified modes only.
"""

from __future__ import annotations

import contextlib
import itertools
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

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
from ..orbit.verify import CLOSURE_TOL, verify_orbit, verify_orbits
from .events import detectors
from .family import Family, PointKind, SpecialPoint, Stop, StopKind, load_family
from .recorder import Recorder
from .stepping import Stepper
from .stops import BEFORE_STEP, ON_CANDIDATE

__all__ = ["Trace", "trace_family", "trace_from_modes"]

_PATH = {"method": "continuation"}  # how the modes of a family were reached
CHUNK_START, CHUNK_MAX = 1, 32  # provisional modes per chunk: doubled after a chunk that
# verifies, back to CHUNK_START after a rewind or where the last closure exceeds
# CHUNK_RISK x CLOSURE_TOL (a failure, then a rewind, may come soon: each rewind re-solves
# the modes it drops; on pendulum-5-paper family 2 to 100 J, where most orbits need the
# segment test, restarting at 4 cost 18 s of solves); CHUNK_MAX <= 1 verifies each mode
# alone (`verify.verify_orbit`) before it is accepted
CHUNK_RISK = 0.1
_STEPPER_KEYS = ("step", "arclength")  # the stepper's keys of Family.state (the others
# are the detectors', and they see verified modes only)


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
            recorder = Recorder(checkpoint, progress)
            trace = Trace(system, mode, energy_max, rosenberg, mesh, max_step, recorder)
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
    (model, mode, kind, max_step, origin), and then `modes` are not used.
    """
    if not isinstance(system, MechanicalSystem):
        raise TypeError(f"system must be a lsm_ocp.MechanicalSystem, got {type(system).__name__}.")
    modes = list(modes)
    energy_max = positive("energy_max", energy_max, "J")
    max_step = None if max_step is None else positive("max_step", max_step, "J")
    with locked(checkpoint) if checkpoint is not None else contextlib.nullcontext():
        saved, mode, rosenberg, max_step = _first_modes(
            system, modes, resume, origin, max_step, energy_max
        )
        if checkpoint is not None and not _same_file(checkpoint, resume):
            check_writable(checkpoint, overwrite)
        with interrupts.deferred():
            recorder = Recorder(checkpoint, progress)
            trace = Trace(system, mode, energy_max, rosenberg, None, max_step, recorder)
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


def _first_modes(system, modes, resume, origin, max_step, energy_max):
    """(saved Family or None, mode number, rosenberg, max_step) of `trace_from_modes`:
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
        max_step = _check_same_run(saved, resume, mode, rosenberg, None, max_step, energy_max)
        if saved.origin != origin:
            raise FileError(f"cannot resume {resume}: it is a branch of another origin.")
    return saved, mode, rosenberg, max_step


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


class Trace:
    """One trace: its family (whose `state` holds all a resume needs), the shared
    problem builder and NLP parameters, and the parts that do the work: `stepper`,
    `detectors`, `recorder`."""

    def __init__(self, system, mode, energy_max, rosenberg, mesh, max_step, recorder: Recorder):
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
        }
        self.recorder = recorder
        self.stepper = Stepper(self)
        self.detectors = detectors(self)
        self.chunked = CHUNK_MAX > 1
        self.chunk = CHUNK_START
        self.pending: list[_Provisional] = []  # the provisional modes, in trace order

    # -- shared by the parts --------------------------------------------------------------

    @property
    def timings(self) -> dict:
        return self.recorder.timings

    @property
    def mesh(self) -> Mesh:
        """The continuation's current mesh."""
        return Mesh(**self.family.state["mesh"])

    def problem(self, mesh=None, kind=None):
        """The mode problem on `mesh` (default the current one), built once per system."""
        started = time.perf_counter()
        problem = mode_problem(self.system, mesh or self.mesh, kind or self.kind)
        self.timings["build"] += time.perf_counter() - started
        return problem

    def nlp_params(self, problem, energy: float) -> np.ndarray:
        """The NLP parameters of `problem` at `energy` (J above qbar)."""
        report = self.report
        return problem.nlp_params(
            energy, report.equilibrium_energy, report.equilibrium, self.params
        )

    def stopped(self, kind: StopKind, message: str) -> Stop:
        """A Stop at the last accepted mode."""
        modes = self.family.modes
        return Stop(kind, message, modes[-1].energy if modes else None)

    def add_point(self, kind: PointKind, energy: float, data: dict, between=None) -> None:
        """Record a special point found between two modes (`between`, default the last
        two): its index is the nearer one's (one not accepted yet gets the next index)."""
        modes = self.family.modes
        if between is None:
            between = modes[-2:]
        indices = [_index_of(modes, m) for m in between] or [0]
        index = min(indices, key=lambda i: abs(_energy_at(modes, between, i) - energy))
        self.family.special_points.append(SpecialPoint(kind, float(energy), index, data))

    # -- the loop -------------------------------------------------------------------------

    def resume(self, saved: Family):
        """Continue `saved` (checked to be the same run by `_check_same_run`)."""
        for name in ("modes", "special_points", "state"):
            setattr(self.family, name, getattr(saved, name))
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
        self.family.state["mesh"] = modes[0].mesh.to_dict()
        for name, seconds in (timings or {}).items():
            if name in self.timings:
                self.timings[name] += seconds
        for mode in modes:
            self.accept(mode)
        last_step = abs(modes[-1].energy - modes[-2].energy)
        self.family.state["step"] = min(self.max_step, max(last_step, self.min_step))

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
                self.start()
            while stop is None:  # a finished family is finished, whatever was asked after
                stop = self.finished() or self.interrupted() or self.step()
                if stop is not None and self.pending:
                    stop = self.flush(stop)  # None where a rewind goes on from a mode
        except SolveError as error:
            stop = Stop(StopKind.START_FAILED, f"could not start: {error}")
        if self.pending:  # not verified: never saved
            self.rewind(self.pending[0])
        located = time.perf_counter()
        for detector in self.detectors:
            detector.finish(self, stop)
        self.timings["locate"] += time.perf_counter() - located
        self.family.stop = stop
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

    def start(self):
        """The first mode, near the linear limit, by the direct solve (`solve_direct`) from the
        linear mode: at 1e-3 energy_max (or a tenth of the largest step), lowered tenfold (up to
        three times) while the period is not within NEAR_LINEAR of the linear one."""
        energy = min(1e-3 * self.family.energy_max, 0.1 * self.max_step)
        problem = self.problem()  # the one solve_direct uses; its build is billed to "build"
        built, started = problem.build_time, time.perf_counter()
        for attempt in range(4):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore" if attempt < 3 else "default")
                first = solve_direct(
                    self.system,
                    self.family.mode,
                    energy,
                    self.kind == "quarter",
                    None if self.adaptive else self.mesh,
                )
            if first.on_family or first.problems or not first.verified:
                break
            energy /= 10
        ipopt_build = problem.build_time - built  # where Newton failed and IPOPT was built
        self.timings["build"] += ipopt_build
        self.timings["solve"] += first.solver.wall_time
        self.timings["verify"] += (
            time.perf_counter() - started - first.solver.wall_time - ipopt_build
        )
        if not first.verified or first.problems or not first.on_family:
            raise SolveError(
                f"the first mode at E = {energy:g} J did not verify or is not near the linear "
                f"limit (closure {first.verification.closure_error:.1e}, period "
                f"{first.period:.6g} s against {self.family.linear_period:.6g} s; "
                f"{first.problems})."
            )
        self.accept(first)

    def finished(self) -> Stop | None:
        """The Stop of a stop rule on the last accepted mode (energy_max reached, ...)."""
        last = self.family.modes[-1]
        for rule in BEFORE_STEP:
            stop = rule(self, last)
            if stop is not None:
                return stop
        return None

    def step(self) -> Stop | None:
        """One continuation step; a Stop, or None to go on. Verifying in chunks, the
        candidate is accepted provisionally, and a full chunk verified (`flush`)."""
        candidate = self.stepper.next_mode()
        if isinstance(candidate, Stop):
            return candidate
        if not self.chunked:
            return self.settle(candidate)
        entry = _Provisional(self.snapshot())
        self.stepper.adapt(candidate)
        self.accept(candidate, provisional=True)
        entry.after = {key: self.family.state[key] for key in _STEPPER_KEYS}
        self.pending.append(entry)
        return self.flush() if len(self.pending) >= self.chunk else None

    def settle(self, candidate: Mode) -> Stop | None:
        """A verified `candidate` through the stop rules, the detectors' `before_accept`,
        step control and `accept`; a Stop, or None to go on."""
        stop = self.candidate_stop(candidate)
        if stop is not None:
            return stop
        self.detect_before(candidate)
        self.stepper.adapt(candidate)
        self.accept(candidate)
        return None

    def candidate_stop(self, candidate: Mode) -> Stop | None:
        """The Stop of the first stop rule on a verified candidate (ON_CANDIDATE), or None."""
        for rule in ON_CANDIDATE:
            stop = rule(self, candidate)
            if stop is not None:
                return stop
        return None

    def flush(self, stop: Stop | None = None) -> Stop | None:
        """Verify the provisional modes together (`verify.verify_orbits`), then take them
        in trace order as a trace verifying each alone would: the stop rules and the
        detectors (`detect_before`, `detect`) see each verified mode with the family as
        it was then, and it is checkpointed and reported. At a mode that fails (refined
        by `Stepper.refined`) or where a stop rule ends the trace, the trace is rewound to
        it (the later provisional modes dropped) and goes on from there. A stop request
        arriving while a mode is reported keeps the modes up to it. Returns `stop` (the
        trace's, found after the last provisional mode) if all pass, else the Stop of
        the rewound step or None."""
        pending, family = list(self.pending), self.family
        everything = family.modes
        first = len(everything) - len(pending)
        live = {key: family.state[key] for key in _STEPPER_KEYS}
        started = time.perf_counter()
        checks = verify_orbits(
            self.system,
            [m.q0 for m in everything[first:]],
            [m.period for m in everything[first:]],
            self.report.equilibrium,
            self.params,
            alone=False,
        )
        self.timings["verify"] += time.perf_counter() - started
        asked = interrupts.requested()
        for index, entry, check in zip(itertools.count(first), pending, checks, strict=False):
            mode = everything[index]
            if check is None:  # not clearly passing together: alone, as build_mode would
                started = time.perf_counter()
                check = verify_orbit(
                    self.system, mode.q0, mode.period, self.report.equilibrium, self.params
                )
                self.timings["verify"] += time.perf_counter() - started
            candidate = replace(mode, verification=check)
            family.modes = everything[:index]  # the family as the candidate found it
            family.state.update(entry.before["stepper"])
            if check.closure_error > CLOSURE_TOL:
                self.rewind(entry)
                return self.settle(self.stepper.refined(candidate))
            rule_stop = self.candidate_stop(candidate)
            if rule_stop is not None:
                self.rewind(entry)
                return rule_stop
            self.detect_before(candidate)
            everything[index] = candidate
            family.modes = everything[: index + 1]
            self.detect(candidate, self.stepper.signs[index])
            family.state.update(entry.after)
            del self.pending[0]  # verified
            self.recorder.save(family)
            self.recorder.report(family)
            if interrupts.requested() and not asked and self.pending:
                self.rewind(self.pending[0])  # asked while reporting: stop after this mode
                family.state.update(entry.after)
                return None
        family.modes = everything
        family.state.update(live)
        # the detectors' solves replaced the Jacobian kept for the next step's chord steps
        self.stepper.keep_tangent(len(everything) - 1, self.problem())
        risky = everything[-1].verification.closure_error > CHUNK_RISK * CLOSURE_TOL
        self.chunk = CHUNK_START if risky else min(2 * self.chunk, CHUNK_MAX)
        return stop

    def snapshot(self) -> dict:
        """What a rewind to the next candidate restores: the number of modes, the
        stepper's keys of the family's state and its tangents, signs and unrefined
        candidate (the detectors see verified modes only: nothing of theirs to undo)."""
        stepper = self.stepper
        return {
            "modes": len(self.family.modes),
            "stepper": {key: self.family.state[key] for key in _STEPPER_KEYS},
            "tangents": dict(stepper.tangents),
            "signs": dict(stepper.signs),
            "unrefined": stepper.unrefined,
        }

    def rewind(self, entry: _Provisional) -> None:
        """Back to just before the provisional mode of `entry` (the first of `pending`)
        was accepted: it and the later ones are dropped."""
        saved, stepper = entry.before, self.stepper
        del self.family.modes[saved["modes"] :]
        self.family.state.update(saved["stepper"])
        stepper.tangents, stepper.signs = saved["tangents"], saved["signs"]
        stepper.unrefined = saved["unrefined"]
        self.pending = []
        self.chunk = CHUNK_START

    def detect_before(self, candidate: Mode) -> None:
        """The detectors' `before_accept` on a verified candidate (timed as locate)."""
        started = time.perf_counter()
        for detector in self.detectors:
            detector.before_accept(self, candidate)
        self.timings["locate"] += time.perf_counter() - started

    def detect(self, mode: Mode, sign: int) -> None:
        """The detectors' `accepted` on the verified last mode (timed as locate)."""
        started = time.perf_counter()
        for detector in self.detectors:
            detector.accepted(self, mode, sign)
        self.timings["locate"] += time.perf_counter() - started

    def _sign_of(self, problem, mode: Mode) -> int:
        """The fixed-energy determinant's sign of an accepted `mode` on `problem`'s mesh
        (its Newton's, or factorised here after IPOPT or a refinement)."""
        sign = mode.solver.jacobian_sign
        if sign is None or mode.mesh != problem.mesh:
            sign = problem.jacobian_sign(mode.unknowns, self.nlp_params(problem, mode.energy))[0]
        return sign

    def accept(self, mode: Mode, provisional: bool = False):
        """Append `mode` (with its multipliers), let the detectors see it, checkpoint and
        report; a `provisional` mode only joins the family and the stepper (`flush` does
        the rest once it is verified)."""
        family = self.family
        problem = self.problem()
        multipliers = multipliers_of(self.system, self.report, mode)
        mode = replace(mode, multipliers=multipliers, on_family=True, path=_PATH)
        family.modes.append(mode)
        started = time.perf_counter()
        sign = self._sign_of(problem, mode)
        self.stepper.signs[len(family.modes) - 1] = sign
        self.timings["locate"] += time.perf_counter() - started
        if not provisional:
            self.detect(mode, sign)
        # after the detectors, whose solves replace the problem's kept Jacobian: the next
        # step then starts from the Jacobian at this mode, as a resumed trace does
        self.stepper.keep_tangent(len(family.modes) - 1, problem)
        if not provisional:
            self.recorder.save(family)
            self.recorder.report(family)


@dataclass
class _Provisional:
    """A provisional mode of a chunk: `before`, the trace's `snapshot` just before it
    was accepted; `after`, the stepper's keys of the family's state just after."""

    before: dict
    after: dict = field(default_factory=dict)


def _index_of(modes, mode) -> int:
    """The index `mode` has in `modes`, or will have (the next) if not accepted yet."""
    return next((i for i in range(len(modes) - 1, -1, -1) if modes[i] is mode), len(modes))


def _energy_at(modes, between, index) -> float:
    return modes[index].energy if index < len(modes) else between[-1].energy
