"""Bifurcation trees: the branches born at the branch points and period doublings of
library families.

Traces double-pendulum-s1 families 1 and 2 to 10 J, double-pendulum-s2 families 1 and 2
and double-pendulum-a family 2 to 6 J and pendulum-5 families 1-5 to 20 J (steps of at
most 0.1 J: with 0.5 J pendulum-5 family 2 could jump onto a neighbouring branch near
2.5 J), switches at every branch point and traces both directions of each emanating
branch, and at every period doubling the doubled family (`lsm_ocp.trace_branches`,
depth 1), checks every branch (every mode verified, its start at the point, not the
parent (not the doubled parent, for a doubled family, whose period starts at twice the
parent's), the two directions mirror images where M and V are symmetric about qbar; for
pendulum-5 families 1 and 2, depth 2: the doubled families born on their branches too),
draws the bifurcation diagram of every family with branches
(bifurcations_<system>-<family>.png/pdf) and writes bifurcations.md: a table of every
branch (where it starts, what kind of point, how far it goes, why it stops) and the
special points that were not switched.

    python studies/bifurcations.py [--quick] [--out DIR]

--quick: double-pendulum-s1 family 1 to 8.5 J (its branch point is at 7.758 J) and
double-pendulum-s2 family 2 to 1 J (its period doubling is at 0.5778 J) only.
Families are cached in out/families/, each tree in out/families/<family>-branches/
(one family file per branch and index.json; an interrupted run resumes).
"""

from __future__ import annotations

import sys
import time

import matplotlib.pyplot as plt
import numpy as np
from _common import Study, paper_style, study_parser
from lsm_ocp.branches import label_of, tree_members
from lsm_ocp.plot import plot_bifurcations

import lsm_ocp

CASES = {  # quick -> [(system, families, energy_max J, max_step J)]
    False: [
        ("double-pendulum-s1", (1, 2), 10.0, 0.1),
        ("double-pendulum-s2", (1, 2), 6.0, 0.1),
        ("double-pendulum-a", (2,), 6.0, 0.1),
        ("pendulum-5", (1, 2, 3, 4, 5), 20.0, 0.1),
    ],
    True: [("double-pendulum-s1", (1,), 8.5, 0.25), ("double-pendulum-s2", (2,), 1.0, 0.05)],
}
MIRROR_TOL = 1e-6  # rad: brake points of the two directions against the mirror image
START_TOL = 1e-3  # J: a branch's first mode lies this close to its branch point
DISTINCT_TOL = 1e-6  # rad: brake points of a branch and its parent at the same energy
PAPER_BRANCH_POINT = 7.758  # J: family 1 of (M_DP, V_s1), k = 10 (paper_table.py)
DOUBLED_PERIOD_TOL = 1e-4  # relative: a doubled family's first period against 2 T of its parent
DEPTH = {("pendulum-5", 1): 2, ("pendulum-5", 2): 2}  # (system, family) -> levels (default 1):
# the doubled families born at the period doublings of the branches of pendulum-5 families
# 1 (6.677 J and 7.675 J) and 2 (9.235 J)
SAME_ORIGIN = 1e-5  # J: two switches this close in energy are one point (of mirror images)


def tree_of(study: Study, system, mode: int, energy_max: float, max_step: float):
    """The family (cached) and its tree, checkpointed beside the family's file."""
    family = study.family(system, mode, energy_max, max_step)
    stem = f"{system.name}-{mode}-E{energy_max:g}-step{max_step:g}"
    folder = study.out / "families" / f"{stem}-branches"
    started = time.perf_counter()
    root = lsm_ocp.trace_branches(
        family,
        depth=DEPTH.get((system.name, mode), 1),
        energy_max=energy_max,
        max_step=max_step,
        progress=False,
        folder=folder,
        root_file=f"{stem}.jsonl",
    )
    members = tree_members(root)[1:]
    print(
        f"  {family.name}: {len(members)} branches in {time.perf_counter() - started:.1f} "
        f"s, {sum(len(m.unswitched) for m in [root, *members])} special points not switched"
    )
    return root


def doubled(branch) -> bool:
    """Is `branch` the doubled family of a period doubling?"""
    return branch.origin.kind is lsm_ocp.PointKind.PERIOD_DOUBLING


def distance_to_parent(branch, energy: float) -> float:
    """Smallest distance of the branch's brake points from its parent's at `energy` (from
    the doubled parent's, (q0, q0) and (q1, q1), for a doubled family)."""
    mine = branch.mode_at(energy)
    points = np.r_[mine.q0, mine.q1]
    pairs = []
    for p in branch.parent.modes_at(energy):
        pairs += [np.r_[p.q0, p.q0], np.r_[p.q1, p.q1]] if doubled(branch) else []
        pairs += [np.r_[p.q0, p.q1], np.r_[p.q1, p.q0]]
    return min(np.linalg.norm(points - pair) for pair in pairs)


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
    if doubled(branch):
        first = branch.modes[0]
        twice = 2 * branch.parent.mode_at(branch.origin.energy).period
        study.check(
            abs(first.period / twice - 1) <= DOUBLED_PERIOD_TOL,
            f"{name}: its first period {first.period:.7g} s is twice the parent's at the "
            f"period doubling ({twice:.7g} s)",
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
    images: (q0, q1) of one is (2 qbar - q1, 2 qbar - q0) of the other; so are the
    doubled families born at the (same) period doubling of two mirror-image branches, up
    to the order of their brake points (each is its own family started from the other)."""
    report = lsm_ocp.analyze(root.system)
    if not (report.inertia_symmetric and report.potential_symmetric):
        return
    qbar = report.equilibrium
    pairs = []
    for branch in tree_members(root)[1:]:
        for pair in pairs:
            if pair[0].origin.kind is branch.origin.kind and (
                abs(pair[0].origin.energy - branch.origin.energy) <= SAME_ORIGIN
            ):
                pair.append(branch)
                break
        else:
            pairs.append([branch])
    for pair in pairs:
        if len(pair) != 2 or not all(len(b) for b in pair):
            continue
        low = max(b.energies.min() for b in pair)
        high = min(b.energies.max() for b in pair)
        middle = 0.5 * (low + high)
        a, b = (branch.mode_at(middle) for branch in pair)
        mine = np.r_[b.q0, b.q1]
        images = [np.r_[2 * qbar - a.q1, 2 * qbar - a.q0]]
        if doubled(pair[0]):
            images.append(np.r_[2 * qbar - a.q0, 2 * qbar - a.q1])
        error = min(np.max(np.abs(mine - image)) for image in images)
        study.check(
            error <= MIRROR_TOL,
            f"{root.name}: {' and '.join(label_of(m) for m in pair)}, born at "
            f"{pair[0].origin.energy:.6g} J, are mirror images at {middle:.4g} J (brake "
            f"points {error:.1e} from the reflection)",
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
        for branch in tree_members(root)[1:]:
            energies = branch.energies
            points = ", ".join(f"{p.kind.value} {p.energy:.4g}" for p in branch.special_points)
            multiple = branch.parent_info.get("period_multiple", 1)
            label = f"{branch.parent_info.get('label')}{f' ({multiple}T)' if multiple > 1 else ''}"
            lines.append(
                f"| {root.name} | {label} | "
                f"{branch.origin.kind.value} {branch.origin.energy:.6g} J | "
                f"{energies.min():.6g} | {energies.max():.6g} | {len(branch)} | "
                f"{100 * branch.stable.mean():.0f} % | {points or '-'} | {branch.stop_reason} |"
            )
        skipped += [
            f"- {root.name}{' ' + label_of(m) if m is not root else ''}: {p.kind.value} at "
            f"{p.energy:.6g} J: {reason}"
            for m in tree_members(root)
            for p, reason in m.unswitched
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
            for branch in tree_members(root)[1:]:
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
