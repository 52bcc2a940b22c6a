"""One task of a sweep: the record of one grid cell and mode (the analysis, the family's
summary, and its modes at the sampled energies; `dataset.VARIABLES` names the fields),
and `CellFailure`, what a failed cell records instead."""

from __future__ import annotations

import enum
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..continuation.family import Family, PointKind, StopKind
from ..continuation.options import ContinuationOptions
from ..continuation.trace import trace_family
from ..io import files
from ..model.analysis import analyze
from .grid import cell_system
from .parallel import task_stop, worker_system

__all__ = ["CellFailure", "FailureKind", "cell_task", "sample_mode"]

STABLE_TOL = 1e-6  # stable: every |nontrivial Floquet multiplier| <= 1 + STABLE_TOL
SAMPLE_MATCH = 1e-9  # J: a stored mode this close to a sampled energy is used as it is
FAMILY = "family"  # the record's (optional) family as JSON, `family_json`


class FailureKind(enum.Enum):
    """Why a cell failed."""

    RAISED = "raised"  # the computation raised (no equilibrium, a solver error)
    WORKER_DIED = "worker died"  # its worker process died on every try (killed, crashed)
    TASK_ERROR = "task error"  # the task could not run (an error outside the computation)
    NO_MODE = "no mode"  # the family stopped before its first mode (its stop says why)


@dataclass(frozen=True)
class CellFailure:
    """A failed cell: its `kind`, the `message` ("Type: text"), and how many times its
    task ran (`attempts`, >= 1)."""

    kind: FailureKind
    message: str
    attempts: int = 1

    @property
    def recomputable(self) -> bool:
        """Whether a resume computes the cell again (a dead worker says nothing of it)."""
        return self.kind is FailureKind.WORKER_DIED

    def fields(self) -> dict:
        """The record's fields of this failure (`status`, `error`, `failure`, `attempts`)."""
        return {
            "status": "failed",
            "error": self.message,
            "failure": self.kind.name,
            "attempts": float(self.attempts),
        }

    @classmethod
    def of(cls, record: dict) -> CellFailure | None:
        """The failure a record holds, None for a cell done (a record without a `failure`
        field, from before it was stored, failed by RAISED)."""
        if record.get("status") != "failed":
            return None
        attempts = record.get("attempts")
        return cls(
            FailureKind[record.get("failure") or FailureKind.RAISED.name],
            str(record.get("error", "")),
            1 if attempts is None or math.isnan(attempts) else int(attempts),
        )


def cell_task(model_json: str, params: dict, mode: int, options: dict, stop_name):
    """Worker: the record of one cell and mode (`dataset.VARIABLES`), or None when the
    caller asked to stop (`task_stop`; before or during the trace: the cell is left for
    a resume). An exception of the computation makes a RAISED `CellFailure`."""
    with task_stop(stop_name) as stopped:
        if stopped():
            return None
        started = time.perf_counter()
        record = {"mode": mode, "status": "done", "error": "", "failure": "", "notes": ""}
        with warnings.catch_warnings(record=True) as caught:  # into the record's notes
            warnings.simplefilter("always")
            try:
                system = cell_system(worker_system(model_json), params)
                if _compute(system, mode, options, record) is None:
                    return None
            except Exception as error:  # the cell fails, the sweep goes on
                failure = CellFailure(FailureKind.RAISED, f"{type(error).__name__}: {error}")
                record.update(failure.fields())
        told = list(dict.fromkeys(f"warning: {w.message}" for w in caught))
        record["notes"] = "; ".join([n for n in [record["notes"]] if n] + told)
        record["seconds"] = time.perf_counter() - started
        return record


def _compute(system, mode, options, record):
    """Fill `record` for `mode` of `system`; None if the trace was interrupted."""
    report = analyze(system)
    record.update(
        rosenberg=float(report.rosenberg_predicted),
        rosenberg_energy_limit=float(report.rosenberg_energy_limit),
        equilibrium=report.equilibrium.tolist(),
        omega_squared=float(report.omega_squared[mode - 1]),
        resonance_margin=float(report.resonance_margins[mode - 1]),
    )
    continuation = options.get("continuation")
    family = trace_family(
        system,
        mode,
        options["energy_max"],
        max_step=options["max_step"],
        progress=False,
        options=None if continuation is None else ContinuationOptions.from_dict(continuation),
    )
    if family.stop.kind is StopKind.INTERRUPTED:
        return None
    record.update(family_fields(family))
    samples, notes = sample_family(family, options["energies"])
    record.update(samples)
    reached = [s for s in samples["stable"] if not math.isnan(s)]
    record["stable_fraction"] = float(np.mean(reached)) if reached else math.nan
    record["notes"] = "; ".join(notes)
    if not len(family):  # a cell that computed no mode failed: its stop says why
        stop = f"{family.stop.kind.name}: {family.stop.message}"
        record.update(CellFailure(FailureKind.NO_MODE, f"no mode computed ({stop})").fields())
    if options.get("families"):
        record[FAMILY] = family_json(family)
    return record


def family_fields(family: Family) -> dict:
    """The per-family values of an atlas record (reach, stop, special points, ...)."""
    energies = family.energies

    def lowest(kind):
        found = family.energies_of(kind)
        return float(min(found)) if found else math.nan

    return {
        "reach": float(energies.max()) if len(energies) else math.nan,
        "stop_kind": family.stop.kind.name,
        "stop_message": family.stop.message,
        "modes_traced": float(len(family)),
        "all_verified": float(family.all_verified) if len(family) else math.nan,
        "max_potential_gap": float(np.max(np.abs(family.potential_gaps)))
        if len(family)
        else math.nan,
        "first_branch_point": lowest(PointKind.BRANCH_POINT),
        "first_fold": lowest(PointKind.FOLD),
        "first_equilibrium_crossing": lowest(PointKind.EQUILIBRIUM_CROSSING),
        "special_energy": [float(p.energy) for p in family.special_points],
        "special_kind": [p.kind.name for p in family.special_points],
    }


def sample_mode(family: Family, energy: float):
    """The family's mode at `energy`: the stored one within SAMPLE_MATCH J, else re-solved
    there (`Family.mode_at`); None beyond the energies traced."""
    energies = family.energies
    if (
        not len(energies)
        or not energies.min() - SAMPLE_MATCH <= energy <= energies.max() + SAMPLE_MATCH
    ):
        return None
    index = int(np.argmin(np.abs(energies - energy)))
    if abs(energies[index] - energy) <= SAMPLE_MATCH:
        return family.modes[index]
    return family.mode_at(energy)


def sample_family(family: Family, energies) -> tuple[dict, list]:
    """({variable: list over `energies`}, notes): period, brake points, potential gap,
    closure and Floquet stability of the family's mode at each energy (NaN beyond its
    reach or where the re-solve fails, with a note)."""
    from ..orbit.verify import floquet_multipliers

    n = family.equilibrium.size
    nan, nans = math.nan, [math.nan] * n
    out = {k: [] for k in ("period", "potential_gap", "closure", "max_multiplier", "stable")}
    out["q0"], out["q1"] = [], []
    notes = []
    for energy in energies:
        values = {k: nan for k in out} | {"q0": nans, "q1": nans}
        try:
            mode = sample_mode(family, energy)
            if mode is not None:
                multipliers = floquet_multipliers(family.system, mode.q0, mode.period, mode.params)
                largest = float(np.max(np.abs(nontrivial_multipliers(multipliers)), initial=1.0))
                values = {
                    "period": float(mode.period),
                    "potential_gap": float(mode.verification.potential_gap),
                    "closure": float(mode.verification.closure_error),
                    "max_multiplier": largest,
                    "stable": float(largest <= 1 + STABLE_TOL),
                    "q0": mode.q0.tolist(),
                    "q1": mode.q1.tolist(),
                }
        except Exception as error:
            notes.append(f"E = {energy:g} J: {type(error).__name__}: {error}")
        for key, value in values.items():
            out[key].append(value)
    return out, notes


def nontrivial_multipliers(multipliers) -> np.ndarray:
    """Floquet multipliers without the trivial pair at +1 (time shift and energy): the
    two closest to +1. They form a Jordan block, which the integration error splits by
    about its square root (|mu| = 1 + 3e-6 at tolerance 1e-11), so they say nothing
    about stability."""
    multipliers = np.asarray(multipliers, dtype=complex)
    return np.delete(multipliers, np.argsort(np.abs(multipliers - 1.0))[:2])


def family_json(family: Family) -> str:
    """A family as JSON text without its model (the atlas holds that)."""
    header = family.header()
    header["model"] = None
    return files.to_json({"header": header, "records": family.records()})
