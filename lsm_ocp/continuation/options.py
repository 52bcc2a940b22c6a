"""The settings of a continuation as one value: `ContinuationOptions`.

A trace is the problem (system, mode, kind, mesh), these options and its state. The
options are frozen, stored in the family file's header (`to_dict`, versioned) and
compared as one value when a file is resumed (`differences`). A header without options
(files written before they existed) reads as the defaults with the file's max_step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from ..checks import positive
from ..orbit.verify import VerifyOptions

__all__ = ["MAX_STEPS", "OPTIONS_VERSION", "ContinuationOptions", "too_many_steps"]

OPTIONS_VERSION = 3  # of the form `to_dict` writes
# fields of older versions that read as the defaults: of version 1 the sampled watch of
# stability events (test functions replaced it); of versions 1 and 2 locate_budget, then
# in wall seconds per trace (machine load decided which events were located), now
# corrector solves per step: no count of solves follows from seconds
_RETIRED = {
    1: ("near_critical", "substeps", "refine_levels", "locate_budget"),
    2: ("locate_budget",),
}
MAX_STEPS = 100_000
"""The most steps a trace may need at the least: energy_max / max_step must not exceed
it. Each step is at least one solve and one verification (milliseconds to seconds), so
more than this is not a trace that ends; and a max_step this far below energy_max
(e.g. 1e-300 J) leaves the step control nothing to resolve in double precision."""


def too_many_steps(max_step: float, energy_max: float) -> str | None:
    """The refusal of a `max_step` (J) with which reaching `energy_max` (J) takes more
    than MAX_STEPS steps, ending "Give max_step >= ... J" (the caller says where to give
    it); None for one that does not."""
    if energy_max / max_step <= MAX_STEPS:
        return None
    return (
        f"max_step = {max_step:g} J with energy_max = {energy_max:g} J: reaching energy_max "
        f"takes at least {energy_max / max_step:.3g} steps, more than the {MAX_STEPS} a trace "
        f"may take (MAX_STEPS). Give max_step >= energy_max / {MAX_STEPS} = "
        f"{energy_max / MAX_STEPS:.3g} J"
    )


@dataclass(frozen=True)
class ContinuationOptions:
    """How a family is traced. Energies in J; None where the default depends on the run.

    Steps: max_step (default energy_max / 25), min_step (default min_step_ratio x
        max_step; below it the trace switches to pseudo-arclength, then stops),
        first_step_ratio (the first step is min(max_step, this x energy_max)).
    Chunking: chunk_start, chunk_max provisional modes per chunk, doubled after a chunk
        that verifies, back to chunk_start after a rewind or where the last closure
        exceeds chunk_risk x verify.closure_tol; chunk_max <= 1 verifies each mode alone.
    Branch guard: period_tol (|T/2 / predicted - 1|), similarity_tol (modal-content
        cosine with the predictor), confirm_tol (a step walked in pieces reaches the same
        unknowns, relative), walk_pieces and walk_depth (pieces of a step whose
        determinant changes sign, levels of pieces of pieces), tangent_tol (cosine of the
        secant with the tangents at both ends), index_pieces (an index change is bisected
        to this fraction of its step), index_gap (largest jump |dz| / |d anchor| across
        an index change).
    Location: locate_tol (J, bracket width of branch points and crossings),
        locate_max_intervals (finest mesh of a location), stability_locate_tol (J,
        bracket width of a stability event), coincide_tol (J: a stability change this
        close to a branch point is its pair at +1), locate_budget (corrector solves of
        stability-event location per step: once a step's locations have spent more,
        its further events are recorded at their bracket, not located).
    Watch: event_tol (|mu| > 1 + event_tol is off the unit circle, for the branch tree's
        switching), marginal_ratio (an event not further off than marginal_ratio x
        event_tol is marginal), watch_checks (corrector solves per step spent checking
        for two crossings of a test function hidden inside it, `watch`),
        separatrix_ratio (period / linear period beyond which the family is near a
        separatrix).
    verify : the `VerifyOptions` of every mode.
    """

    max_step: float | None = None
    min_step: float | None = None
    min_step_ratio: float = 1e-6
    first_step_ratio: float = 1e-2
    chunk_start: int = 1
    chunk_max: int = 32
    chunk_risk: float = 0.1
    period_tol: float = 0.05
    similarity_tol: float = 0.99
    confirm_tol: float = 1e-7
    walk_pieces: int = 8
    walk_depth: int = 2
    tangent_tol: float = 0.5
    index_pieces: int = 64
    index_gap: float = 4.0
    locate_tol: float = 1e-7
    locate_max_intervals: int = 80
    stability_locate_tol: float = 1e-6
    coincide_tol: float = 1e-5
    locate_budget: int = 200
    event_tol: float = 1e-4
    marginal_ratio: float = 10.0
    watch_checks: int = 6
    separatrix_ratio: float = 10.0
    verify: VerifyOptions = field(default_factory=VerifyOptions)

    def __post_init__(self):
        for name in ("max_step", "min_step"):
            value = getattr(self, name)
            if value is not None:
                positive(name, value, "J")

    @property
    def chunked(self) -> bool:
        """Candidates are verified in chunks (`chunk_max` > 1)."""
        return self.chunk_max > 1

    @property
    def marginal_tol(self) -> float:
        return self.marginal_ratio * self.event_tol

    @property
    def smallest_step(self) -> float:
        """min_step, else min_step_ratio x max_step (of resolved options), J."""
        return float(self.min_step or self.min_step_ratio * self.max_step)

    def resolved(self, energy_max: float) -> ContinuationOptions:
        """These options with max_step set for a trace to `energy_max` J; ValueError if
        reaching it takes more than `MAX_STEPS` steps of max_step."""
        max_step = float(self.max_step or energy_max / 25)
        problem = too_many_steps(max_step, energy_max)
        if problem:
            raise ValueError(f"{problem} (CLI: --max-step), or a lower energy_max (--energy-max).")
        return replace(self, max_step=max_step)

    def differences(self, other: ContinuationOptions) -> list[tuple]:
        """(name, other's value, this one's) for every field that differs."""
        mine, theirs = self.to_dict(), other.to_dict()
        mine.update({f"verify.{k}": v for k, v in mine.pop("verify").items()})
        theirs.update({f"verify.{k}": v for k, v in theirs.pop("verify").items()})
        return [
            (name, theirs[name], mine[name])
            for name in mine
            if name != "version" and mine[name] != theirs[name]
        ]

    def to_dict(self) -> dict:
        """JSON-ready, with the form's version."""
        return {"version": OPTIONS_VERSION, **asdict(self)}

    @classmethod
    def from_dict(cls, data: dict) -> ContinuationOptions:
        """From `to_dict`'s output (of this version, or of an older one with its retired
        fields at their defaults, `_RETIRED`); ValueError for an unknown version or field."""
        data = dict(data)
        version = data.pop("version", None)
        if version != OPTIONS_VERSION and version not in _RETIRED:
            raise ValueError(f"continuation options of version {version!r} are not known")
        for name in _RETIRED.get(version, ()):
            data.pop(name, None)
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown continuation options {unknown}")
        verify = VerifyOptions.from_dict(data.pop("verify", {}))
        return cls(**data, verify=verify)
