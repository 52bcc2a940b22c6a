"""Shared parts of the study scripts: arguments, cached families, self-checks, runtime."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import lsm_ocp
from lsm_ocp import StopKind

DEFAULT_OUT = Path(__file__).resolve().parent / "out"

# The paper's five 2-DoF pairs in the order of its table and figures: (name, label).
PAPER_SYSTEMS = (
    ("double-pendulum-s1", r"$(M_{DP}, V_{s1})$"),
    ("double-pendulum-a", r"$(M_{DP}, V_{a})$"),
    ("double-pendulum-s2", r"$(M_{DP}, V_{s2})$"),
    ("coupled-masses-s1", r"$(M_{C}, V_{s1})$"),
    ("coupled-masses-a", r"$(M_{C}, V_{a})$"),
)
TWO_DOF_RANGE = {False: (10.0, 0.1), True: (3.0, 0.25)}  # quick -> (energy_max, max_step), J

GAP_TOL = 1e-8  # J: largest potential gap of a mode on a Rosenberg manifold
GAP_FLOOR = 1e-12  # J: smallest gap that counts as positive (rounding of V is ~1e-15 J)
CROSSING_WINDOW = 0.3  # J: around a located mode through qbar the gap may vanish


def study_parser(doc: str) -> argparse.ArgumentParser:
    """An argument parser with the options every study takes: --quick and --out."""
    parser = argparse.ArgumentParser(
        description=doc.strip().splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--quick", action="store_true", help="coarser spacing and a lower top energy (for CI)"
    )
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})"
    )
    return parser


def unit(system_name: str) -> str:
    """Unit of the coordinates: the coupled masses move in metres, the pendulums in radians."""
    return "m" if system_name.startswith("coupled-masses") else "rad"


class Study:
    """One run of a study script: output folder, cached families, claims and runtime."""

    def __init__(self, args: argparse.Namespace):
        sys.stdout.reconfigure(line_buffering=True)  # progress shows up in logs as it happens
        self.quick = args.quick
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.started = time.perf_counter()
        self.failures = []
        self.claims = 0

    def check(self, passed, claim: str) -> bool:
        """Record and print one self-check."""
        passed = bool(passed)
        self.claims += 1
        if not passed:
            self.failures.append(claim)
        print(f"  [{'ok' if passed else 'FAILED'}] {claim}")
        return passed

    def family(self, system, mode: int, energy_max: float, max_step: float) -> lsm_ocp.Family:
        """The traced family, cached in out/families/: a finished trace of this lsm_ocp
        version is read back as is, an interrupted one is resumed. Traced without imposing
        the Rosenberg symmetry, so that passing through qbar is a result, not a constraint."""
        folder = self.out / "families"
        folder.mkdir(exist_ok=True)
        path = folder / f"{system.name}-{mode}-E{energy_max:g}-step{max_step:g}.jsonl"
        resume = None
        if path.exists():
            cached = lsm_ocp.load_family(path)
            if cached.package_version == lsm_ocp.__version__:
                if cached.stop.kind not in (StopKind.INTERRUPTED, StopKind.NOT_STARTED):
                    return _announce(cached, "cached")
                resume = path
        family = lsm_ocp.trace_family(
            system,
            mode,
            energy_max,
            max_step=max_step,
            checkpoint=path,
            resume=resume,
            progress=False,
        )
        if family.stop.kind is StopKind.INTERRUPTED:
            raise KeyboardInterrupt  # the checkpoint keeps every mode: a rerun resumes
        return _announce(family, f"traced in {family.timings.get('total', 0.0):.1f} s")

    def two_dof_families(self, system) -> list:
        """Families 1 and 2 of a 2-DoF system over the paper's energy range (or the quick one)."""
        energy_max, max_step = TWO_DOF_RANGE[self.quick]
        return [self.family(system, mode, energy_max, max_step) for mode in (1, 2)]

    def check_gaps(self, family, rosenberg: bool) -> None:
        """Rosenberg manifolds: every mode passes through qbar; otherwise only isolated ones."""
        gaps, energies = family.potential_gaps, family.energies
        name = f"{family.system.name} family {family.mode}"
        if not self.check(
            family.all_verified and len(family), f"{name}: all {len(family)} modes verified"
        ):
            return
        if rosenberg:
            largest = np.max(np.abs(gaps))
            self.check(
                largest <= GAP_TOL,
                f"{name}: largest |min V - V(qbar)| = {largest:.1e} J <= {GAP_TOL:g} J "
                "(every mode passes through qbar: a Rosenberg manifold)",
            )
            return
        crossings = np.asarray(family.equilibrium_crossings)
        near = np.array([np.any(np.abs(E - crossings) <= CROSSING_WINDOW) for E in energies])
        away = gaps[~near]
        located = ", ".join(f"{E:.4f} J" for E in crossings) or "none"
        self.check(
            np.all(away > GAP_FLOOR),
            f"{name}: min V - V(qbar) > 0 except near the isolated modes through qbar "
            f"(smallest {np.min(away):.2e} J; modes through qbar at {located})",
        )

    def save_figure(self, figure, stem: str) -> None:
        """Write `figure` as PNG and PDF into the output folder."""
        for suffix in ("png", "pdf"):
            path = self.out / f"{stem}.{suffix}"
            figure.savefig(path, dpi=200)
            print(f"  wrote {path}")

    def finish(self) -> int:
        """Print the runtime and the verdict; the exit code (1 when a claim failed)."""
        elapsed = time.perf_counter() - self.started
        mode = "quick" if self.quick else "full"
        verdict = f"{len(self.failures)} of {self.claims} self-checks FAILED"
        print(
            f"runtime ({mode}): {elapsed:.1f} s; "
            + (verdict if self.failures else f"all {self.claims} self-checks passed")
        )
        for claim in self.failures:
            print(f"  failed: {claim}", file=sys.stderr)
        return 1 if self.failures else 0


def _announce(family, how: str):
    energies = family.energies
    top = f"{energies.max():.4g} J" if len(family) else "no modes"
    branches = ", ".join(f"{e:.4g}" for e in family.branch_points) or "none"
    print(
        f"{family.system.name} family {family.mode}: {len(family)} modes up to {top} "
        f"({how}); branch points (J): {branches}; stop: {family.stop_reason}"
    )
    return family


def paper_style() -> None:
    """Matplotlib settings for figures printed at a paper's size (7 pt text)."""
    plt.rcParams.update(
        {
            "font.size": 7,
            "axes.titlesize": 7,
            "axes.labelsize": 7,
            "legend.fontsize": 7,
            "xtick.labelsize": 7,
            "ytick.labelsize": 7,
            "axes.linewidth": 0.6,
            "xtick.major.width": 0.6,
            "ytick.major.width": 0.6,
            "xtick.major.size": 2.5,
            "ytick.major.size": 2.5,
            "savefig.bbox": "tight",
            "savefig.pad_inches": 0.02,
        }
    )
