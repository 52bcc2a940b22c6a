"""Bifurcation trees: the branches born at the branch points of library families.

Traces double-pendulum-s1 families 1 and 2 to 10 J and pendulum-5 families 1-5 to 20 J
(steps of at most 0.1 J: with 0.5 J pendulum-5 family 2 could jump onto a neighbouring
branch near 2.5 J), switches at every branch point and traces both directions of each
emanating branch (`lsm_ocp.trace_branches`, depth 1), checks every branch (every mode verified, its
start at the branch point, not the parent, the two directions mirror images where M
and V are symmetric about qbar), draws the bifurcation diagram of every family with
branches (bifurcations_<system>-<family>.png/pdf) and writes bifurcations.md: a table
of every branch (where it starts, what kind of point, how far it goes, why it stops)
and the special points that were not switched.

    python studies/bifurcations.py [--quick] [--out DIR]

--quick: double-pendulum-s1 family 1 to 8.5 J (its branch point is at 7.758 J) only.
Families are cached in out/families/, each tree in out/families/<family>-branches/
(one family file per branch and index.json; an interrupted run resumes).
"""

from __future__ import annotations

import sys
import time

import matplotlib.pyplot as plt
import numpy as np
from _common import Study, paper_style, study_parser

import lsm_ocp
from lsm_ocp.plot import plot_bifurcations

CASES = {  # quick -> [(system, families, energy_max J, max_step J)]
    False: [("double-pendulum-s1", (1, 2), 10.0, 0.1), ("pendulum-5", (1, 2, 3, 4, 5), 20.0, 0.1)],
    True: [("double-pendulum-s1", (1,), 8.5, 0.25)],
}
MIRROR_TOL = 1e-6  # rad: brake points of the two directions against the mirror image
START_TOL = 1e-3  # J: a branch's first mode lies this close to its branch point
DISTINCT_TOL = 1e-6  # rad: brake points of a branch and its parent at the same energy
PAPER_BRANCH_POINT = 7.758  # J: family 1 of (M_DP, V_s1), k = 10 (paper_table.py)


def tree_of(study: Study, system, mode: int, energy_max: float, max_step: float):
    """The family (cached) and its tree, checkpointed beside the family's file."""
    family = study.family(system, mode, energy_max, max_step)
    stem = f"{system.name}-{mode}-E{energy_max:g}-step{max_step:g}"
    folder = study.out / "families" / f"{stem}-branches"
    started = time.perf_counter()
    root = lsm_ocp.trace_branches(
        family,
        energy_max=energy_max,
        max_step=max_step,
        progress=False,
        folder=folder,
        root_file=f"{stem}.jsonl",
    )
    print(
        f"  {family.name}: {len(root.branches)} branches in {time.perf_counter() - started:.1f} "
        f"s, {len(root.unswitched)} special points not switched"
    )
    return root


def distance_to_parent(branch, energy: float) -> float:
    """Smallest distance of the branch's brake points from its parent's at `energy`."""
    mine = branch.mode_at(energy)
    points = np.r_[mine.q0, mine.q1]
    return min(
        min(np.linalg.norm(points - np.r_[p.q0, p.q1]), np.linalg.norm(points - np.r_[p.q1, p.q0]))
        for p in branch.parent.modes_at(energy)
    )


def check_branch(study: Study, branch) -> None:
    """Every mode verified (and the last by its own integration), the start at the branch
    point, and the branch not its parent where both exist."""
    name = branch.name
    energies = branch.energies
    study.check(
        len(branch) >= 2 and branch.all_verified,
        f"{name}: {len(branch)} modes, all verified",
    )
    if not len(branch):
        return
    last = branch.modes[-1]
    check = lsm_ocp.verify_orbit(branch.system, last.q0, last.period, branch.equilibrium)
    study.check(
        check.closure_error <= 1e-8 or last.verified,
        f"{name}: the last mode at {last.energy:.4g} J closes to {check.closure_error:.1e} "
        "by CVODES from its brake point",
    )
    study.check(
        energies.min() - branch.origin.energy <= START_TOL,
        f"{name}: starts {energies.min() - branch.origin.energy:.1e} J above its branch point",
    )
    parent = branch.parent.energies
    common = min(energies.max(), parent.max())
    if common > energies.min():
        distance = distance_to_parent(branch, common)
        study.check(
            distance > DISTINCT_TOL,
            f"{name}: at {common:.4g} J its brake points are {distance:.3g} from the parent's",
        )


def check_mirror(study: Study, root) -> None:
    """Where M and V are symmetric about qbar, the two directions of a switch are mirror
    images: (q0, q1) of one is (2 qbar - q1, 2 qbar - q0) of the other."""
    report = lsm_ocp.analyze(root.system)
    if not (report.inertia_symmetric and report.potential_symmetric):
        return
    qbar = report.equilibrium
    pairs = {}
    for branch in root.branches:
        pairs.setdefault(branch.origin.energy, []).append(branch)
    for energy, pair in pairs.items():
        if len(pair) != 2 or not all(len(b) for b in pair):
            continue
        low = max(b.energies.min() for b in pair)
        high = min(b.energies.max() for b in pair)
        middle = 0.5 * (low + high)
        a, b = (branch.mode_at(middle) for branch in pair)
        error = max(
            np.max(np.abs(b.q0 - (2 * qbar - a.q1))), np.max(np.abs(b.q1 - (2 * qbar - a.q0)))
        )
        study.check(
            error <= MIRROR_TOL,
            f"{root.name}: the two branches born at {energy:.6g} J are mirror images at "
            f"{middle:.4g} J (brake points {error:.1e} from the reflection)",
        )


def table(roots) -> str:
    """bifurcations.md: every branch of every tree, and the points not switched."""
    lines = [
        "| family | branch | born at | from (J) | to (J) | modes | stable | special points "
        "| stop |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    skipped = []
    for root in roots:
        for branch in root.branches:
            energies = branch.energies
            points = ", ".join(f"{p.kind.value} {p.energy:.4g}" for p in branch.special_points)
            lines.append(
                f"| {root.name} | {branch.parent_info.get('label')} | "
                f"{branch.origin.kind.value} {branch.origin.energy:.6g} J | "
                f"{energies.min():.6g} | {energies.max():.6g} | {len(branch)} | "
                f"{100 * branch.stable.mean():.0f} % | {points or '-'} | {branch.stop_reason} |"
            )
        skipped += [
            f"- {root.name}: {p.kind.value} at {p.energy:.6g} J: {reason}"
            for p, reason in root.unswitched
        ]
    return "\n".join([*lines, "", "Special points not switched:", "", *(skipped or ["- none"])])


def main(argv=None) -> int:
    study = Study(study_parser(__doc__).parse_args(argv))
    paper_style()
    roots = []
    for name, modes, energy_max, max_step in CASES[study.quick]:
        system = lsm_ocp.library.get(name)
        for mode in modes:
            root = tree_of(study, system, mode, energy_max, max_step)
            roots.append(root)
            for branch in root.branches:
                check_branch(study, branch)
            check_mirror(study, root)
            if root.branches:
                figure = plot_bifurcations(root)
                study.save_figure(figure, f"bifurcations_{name}-{mode}")
                plt.close(figure)
    born = [
        branch
        for root in roots
        if root.system.name == "double-pendulum-s1" and root.mode == 1
        for branch in root.branches
        if abs(branch.origin.energy - PAPER_BRANCH_POINT) < 1e-3 and len(branch) >= 2
    ]
    study.check(
        len(born) == 2,
        f"double-pendulum-s1 family 1: both directions of the branch born at "
        f"{PAPER_BRANCH_POINT} J traced",
    )
    text = table(roots)
    path = study.out / "bifurcations.md"
    path.write_text(text + "\n")
    print(text)
    print(f"  wrote {path}")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
