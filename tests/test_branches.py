"""Branch switching: the branch born at the branch point of double-pendulum-s1 family 1.

Expected values come from outside the switching code: the independent integration
(`lsm_ocp.verify_orbit`) of every branch orbit, the potential V written out from the
model, the parent family's own members (`Family.mode_at`) at the branch point and at
the branch's energies, and the mirror symmetry q -> 2 qbar - q of M_DP and V_s1 (which
`analyze` finds and which maps the orbit (q0, q1) to (2 qbar - q1, 2 qbar - q0)).
"""

import functools
import json
import math
import os
import shutil
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from independent import minus_one_crossing, shooting_branch_point

import lsm_ocp
from lsm_ocp import PointKind, SpecialPoint, StopKind
from lsm_ocp.continuation import branches
from lsm_ocp.continuation.branches import load_branches
from lsm_ocp.continuation.family import unknowns_on
from lsm_ocp.continuation.recorder import Recorder
from lsm_ocp.continuation.trace import Trace, trace_from_modes
from lsm_ocp.orbit.problem import duration_box
from lsm_ocp.viz.plot import plot_bifurcations

ENERGY_MAX = 9.0  # J
MAX_STEP = 0.1  # J
BRANCH_POINT = 7.758  # J, near family 1's branch point (`shooting_branch_point`)


@pytest.fixture(scope="module")
def system():
    return lsm_ocp.library.get("double-pendulum-s1")


@pytest.fixture(scope="module")
def parent(system):
    return lsm_ocp.trace_family(system, 1, ENERGY_MAX, max_step=MAX_STEP, progress=False)


@pytest.fixture(scope="module")
def tree(parent):
    return lsm_ocp.trace_branches(parent, energy_max=ENERGY_MAX, progress=False)


@pytest.fixture(scope="module")
def point(parent):
    (found,) = [p for p in parent.special_points if p.kind is PointKind.BRANCH_POINT]
    return found


def potential(q):
    """V(q) - V(0) of (M_DP, V_s1) written out: k/2 q2^2 - m g d (2 cos q1 + cos(q1 + q2))
    with k = 10 N m, m = 0.4 kg, g = 9.81 m/s^2, d = 1 m (library defaults)."""
    k, m, g, d = 10.0, 0.4, 9.81, 1.0

    def V(q):
        return 0.5 * k * q[1] ** 2 - m * g * d * (2 * math.cos(q[0]) + math.cos(q[0] + q[1]))

    return V(q) - V(np.zeros(2))


def test_the_arclength_guard_passes_a_branch_point_and_refuses_a_jump(system, parent, tree):
    """Under pseudo-arclength the branch index (the sign of the bordered determinant
    det [J, dg/dE; tangent]) flips at a branch point: a step along family 1 across its
    branch point at 7.758 J is one continuous branch and passes; a step from family 1
    past the point onto its branch 1+ (the index flips too, the orbits are 0.2 rad
    apart in the brake point) is a jump and is refused."""
    trace = Trace(system, 1, ENERGY_MAX, False, None, MAX_STEP, Recorder(None, False))
    mesh = max((m.mesh for m in parent.modes), key=lambda m: m.intervals)
    problem = trace.problem(mesh)

    def solution(family, energy):  # (w, E) of its mode nearest `energy`, solved on `mesh`
        mode = min(family.modes, key=lambda m: abs(m.energy - energy))
        w = unknowns_on(problem, trace.report, mode)
        solved = problem.newton(w, trace.nlp_params(problem, mode.energy), duration_box(problem, w))
        assert solved.stats.feasible
        return np.r_[solved.unknowns, mode.energy]

    def guard(start, end):
        direction = end - start
        indices = [
            problem.branch_index(z[:-1], trace.nlp_params(problem, z[-1]), direction)
            for z in (start, end)
        ]
        return indices, trace.stepper.index_guard(
            problem, start, end, direction / np.linalg.norm(direction)
        )

    indices, failure = guard(
        solution(parent, BRANCH_POINT - 0.06), solution(parent, BRANCH_POINT + 0.06)
    )
    assert indices[0] != indices[1] and failure is None
    (branch, *_) = tree.branches
    for start, end in ((8.0, 8.5), (8.2, 8.6)):
        indices, failure = guard(solution(parent, start), solution(branch, end))
        assert indices[0] != indices[1]
        assert failure is not None and "branch index" in str(failure)


def test_both_directions_switched_and_traced(tree, parent, point):
    assert point.energy == pytest.approx(shooting_branch_point(parent, point.energy), abs=1e-6)
    assert len(tree.branches) == 2 and not tree.unswitched
    assert sorted(b.parent_info["direction"] for b in tree.branches) == [-1, 1]
    for branch in tree.branches:
        assert branch.parent is tree and branch.origin == point
        assert branch.stop.kind is StopKind.REACHED
        assert branch.energies.max() == pytest.approx(ENERGY_MAX)
        assert branch.energies.min() - point.energy < 1e-3  # starts at the branch point
        assert np.all(np.diff(branch.energies) > 0)
        assert len(branch) >= 10
    assert tree.modes is parent.modes  # the parent's modes, in a copy with branches


def test_every_branch_orbit_verified_independently(tree, system):
    qbar = np.zeros(2)
    for branch in tree.branches:
        assert branch.all_verified
        for mode in branch.modes:
            assert mode.verified
            check = lsm_ocp.verify_orbit(system, mode.q0, mode.period, qbar)
            assert check.closure_error <= 1e-8
            assert check.rest_points == 2
            assert potential(mode.q0) == pytest.approx(mode.energy, abs=1e-9)
            assert potential(mode.q1) == pytest.approx(mode.energy, abs=1e-8)


def test_branch_orbits_approach_the_parent_orbit_at_the_point(tree, parent, point):
    """A pitchfork: the branch's brake points leave the parent's orbit at E* as
    sqrt(E - E*), so distance^2 / (E - E*) is constant near the point."""
    at_point = parent.mode_at(point.energy)  # the parent's own member at E*
    star = np.r_[at_point.q0, at_point.q1]
    for branch in tree.branches:
        first = branch.modes[:5]
        excess = np.array([m.energy - point.energy for m in first])
        distance = np.array([np.linalg.norm(np.r_[m.q0, m.q1] - star) for m in first])
        assert np.all(excess > 0) and np.all(np.diff(excess) > 0)
        assert np.all(np.diff(distance) > 0)  # closer as E approaches E*
        assert distance[0] < 1e-2 and excess[0] < 1e-3
        ratio = distance**2 / excess
        np.testing.assert_allclose(ratio, ratio[0], rtol=0.05)
        assert abs(first[0].period - at_point.period) < 1e-4


def test_branch_is_not_the_parent(tree, parent):
    for branch in tree.branches:
        for energy in (8.0, 8.5, ENERGY_MAX):
            mine = branch.mode_at(energy)
            theirs = parent.mode_at(energy)
            assert mine.energy == theirs.energy == energy
            mine_points = np.r_[mine.q0, mine.q1]
            for order in (np.r_[theirs.q0, theirs.q1], np.r_[theirs.q1, theirs.q0]):
                assert np.linalg.norm(mine_points - order) > 1e-2  # >> 1e-6
            assert abs(mine.period - theirs.period) > 1e-3


def test_the_two_directions_are_mirror_images(tree, system):
    report = lsm_ocp.analyze(system)
    assert report.inertia_symmetric and report.potential_symmetric
    qbar = report.equilibrium
    plus, minus = sorted(tree.branches, key=lambda b: -b.parent_info["direction"])
    for energy in (7.8, 8.3, 8.9):
        a, b = plus.mode_at(energy), minus.mode_at(energy)
        np.testing.assert_allclose(b.q0, 2 * qbar - a.q1, atol=1e-7)
        np.testing.assert_allclose(b.q1, 2 * qbar - a.q0, atol=1e-7)
        assert b.period == pytest.approx(a.period, rel=1e-9)
        # the branch breaks the symmetry its parent has (q1 = 2 qbar - q0)
        assert np.linalg.norm(a.q1 - (2 * qbar - a.q0)) > 1e-2


def test_branches_are_unstable_and_their_parent_stable(tree):
    assert tree.stable.all()
    for branch in tree.branches:
        assert not branch.stable.any()
        assert not [p for p in branch.special_points if p.kind is PointKind.STABILITY_CHANGE]


def test_figure_is_written(tree, tmp_path):
    path = tmp_path / "bifurcations.png"
    figure = plot_bifurcations(tree)
    left, right = figure.axes
    assert left.get_ylabel() == "period $T$ (s)"
    assert "(rad)" in right.get_ylabel()
    assert "energy" in left.get_xlabel() and "(J)" in right.get_xlabel()
    labels = left.get_legend_handles_labels()[1]
    assert sum(label.startswith("branch 1") for label in labels) == 2
    assert "branch point" in labels
    plot_bifurcations(tree, path)
    assert path.stat().st_size > 0


def test_branch_file_keeps_origin_and_parent(tree, tmp_path):
    branch = tree.branches[0]
    branch.save(tmp_path / "branch.jsonl")
    loaded = lsm_ocp.load_family(tmp_path / "branch.jsonl")
    assert loaded.origin == branch.origin
    assert loaded.parent_info["name"] == tree.name and loaded.parent is None
    assert loaded.name == branch.name
    np.testing.assert_array_equal(loaded.energies, branch.energies)


def test_stability_change_and_a_false_period_doubling_are_not_switched(parent):
    """A stability change is listed, not switched; a period doubling where the family
    has none (its multipliers are far from -1 at 3 J) finds no doubled branch."""
    points = [
        SpecialPoint(PointKind.PERIOD_DOUBLING, 3.0, 30),
        SpecialPoint(PointKind.STABILITY_CHANGE, 4.0, 40),
    ]
    family = replace(parent, special_points=points)
    root = lsm_ocp.trace_branches(family, progress=False)
    assert root.branches == []
    reasons = [reason for _, reason in root.unswitched]
    assert len(reasons) == 2
    assert "direction +1 not switched: the doubled problem is not singular" in reasons[0]
    assert "stability change without a brake branch point: not switched" in reasons[1]


def test_tree_folder_resumes_as_an_uninterrupted_trace(parent, tree, tmp_path):
    parent_file = tmp_path / "dp1.jsonl"
    parent.save(parent_file)
    folder = tmp_path / "dp1-branches"
    lsm_ocp.trace_branches(parent, energy_max=ENERGY_MAX, progress=False, folder=folder,
                           root_file=parent_file)  # fmt: skip
    index = json.loads((folder / "index.json").read_text())["data"]
    assert [row["label"] for row in index["branches"]] == ["1+", "1-"]
    # a run killed after 12 accepted modes of branch 1+: the file up to the update after
    # its 12th mode (header, the start modes and one traced mode with an update, then
    # (mode, update) pairs)
    path = folder / index["branches"][0]["file"]
    lines = path.read_text().splitlines(keepends=True)
    twelfth = [i for i, line in enumerate(lines) if '"mode"' in line[:12]][11]
    end = next(i for i in range(twelfth, len(lines)) if '"update"' in lines[i][:12])
    Path(path).write_text("".join(lines[: end + 1]))
    assert len(lsm_ocp.load_family(path)) == 12
    resumed = lsm_ocp.trace_branches(parent, energy_max=ENERGY_MAX, progress=False,
                                     folder=folder, root_file=parent_file)  # fmt: skip
    assert_same_tree(resumed, tree)  # the same modes to the last digit
    loaded = load_branches(folder)
    assert [b.name for b in loaded.branches] == [b.name for b in tree.branches]
    assert all(b.parent is loaded for b in loaded.branches)


CRASH_ENERGY_MAX = 8.2  # J: each direction of the switch at 7.758 J has 10 modes (6 start modes)


class Crash(BaseException):
    """A kill: nothing catches it, so the files are left as the save before it wrote them."""


@pytest.fixture(scope="module")
def short_tree(parent, tmp_path_factory):
    """(root file, tree, number of Recorder.save calls) of the uninterrupted tree to 8.2 J."""
    folder = tmp_path_factory.mktemp("short") / "dp1-branches"
    root_file = folder.parent / "dp1.jsonl"
    parent.save(root_file)
    calls = []
    with pytest.MonkeyPatch.context() as patch:
        save = Recorder.save
        patch.setattr(Recorder, "save", lambda self, f: (calls.append(1), save(self, f)))
        tree = lsm_ocp.trace_branches(parent, energy_max=CRASH_ENERGY_MAX, progress=False,
                                      folder=folder, root_file=root_file)  # fmt: skip
    assert [len(b) for b in tree.branches] == [10, 10] and len(calls) == 22
    return root_file, tree, len(calls)


def assert_same_tree(tree, reference):
    """The same branches, modes and energies (and brake points) to the last digit."""
    assert [b.name for b in tree.branches] == [b.name for b in reference.branches]
    for again, first in zip(tree.branches, reference.branches, strict=True):
        assert again.stop == first.stop and again.all_verified
        np.testing.assert_array_equal(again.energies, first.energies)
        np.testing.assert_array_equal(again.brake_points, first.brake_points)


# Recorder.save calls 1 .. 11 are branch 1+ (6 start modes, 3 traced, the final save),
# 12 .. 22 branch 1-: a kill among 1+'s start modes, after its last one (the step it
# leaves not yet saved), after its first traced mode, between the branches, among 1-'s
# start modes, in 1-'s trace.
@pytest.mark.parametrize("kill_after", [3, 6, 7, 11, 14, 19])
def test_a_tree_killed_after_any_save_resumes_to_the_same_tree(
    parent, short_tree, tmp_path, monkeypatch, kill_after
):
    root_file, reference, _ = short_tree
    folder = tmp_path / "dp1-branches"
    calls, save = [], Recorder.save

    def killed(self, family):
        save(self, family)
        calls.append(1)
        if len(calls) == kill_after:
            raise Crash

    arguments = {"energy_max": CRASH_ENERGY_MAX, "progress": False, "folder": folder,
                 "root_file": root_file}  # fmt: skip
    monkeypatch.setattr(Recorder, "save", killed)
    with pytest.raises(Crash):
        lsm_ocp.trace_branches(parent, **arguments)
    monkeypatch.setattr(Recorder, "save", save)
    assert_same_tree(lsm_ocp.trace_branches(parent, **arguments), reference)
    assert_same_tree(load_branches(folder, parent), reference)  # what the files store


@pytest.mark.parametrize("label", ["1p", "1m"])
@pytest.mark.parametrize("torn", [False, True], ids=["no update", "half update"])
def test_a_branch_file_cut_after_a_mode_line_resumes_to_the_same_tree(
    parent, short_tree, tmp_path, label, torn
):
    """A branch file ending with its 8th mode's line and no (or half its) update line, as
    a kill can leave its one write: that mode counts as not saved, and the same command
    gives the uninterrupted tree."""
    root_file, reference, _ = short_tree
    folder = tmp_path / "dp1-branches"
    shutil.copytree(root_file.parent / "dp1-branches", folder)
    path = folder / f"branch-{label}.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    eighth = [i for i, line in enumerate(lines) if '"mode"' in line[:12]][7]
    assert '"update"' in lines[eighth + 1][:12]
    tail = lines[eighth + 1][: len(lines[eighth + 1]) // 2] if torn else ""
    path.write_text("".join(lines[: eighth + 1]) + tail)
    assert len(lsm_ocp.load_family(path)) == 7
    resumed = lsm_ocp.trace_branches(parent, energy_max=CRASH_ENERGY_MAX, progress=False,
                                     folder=folder, root_file=root_file)  # fmt: skip
    assert_same_tree(resumed, reference)
    assert_same_tree(load_branches(folder, parent), reference)


def test_a_tree_interrupted_right_after_a_branchs_start_modes_resumes_exactly(
    parent, short_tree, tmp_path
):
    """SIGINT sent as branch 1+ has its 6 start modes: 1+ is saved with them (stop
    INTERRUPTED), 1- not begun; the resume gives the uninterrupted tree."""
    root_file, reference, _ = short_tree
    folder = tmp_path / "dp1-branches"

    def interrupt(family):
        if family.parent_info["label"] == "1+" and len(family) == 6:
            os.kill(os.getpid(), signal.SIGINT)

    partial = lsm_ocp.trace_branches(parent, energy_max=CRASH_ENERGY_MAX, progress=interrupt,
                                     folder=folder, root_file=root_file)  # fmt: skip
    (first,) = partial.branches
    assert first.stop.kind is StopKind.INTERRUPTED and len(first) == 6
    assert not (folder / "branch-1m.jsonl").exists()
    resumed = lsm_ocp.trace_branches(parent, energy_max=CRASH_ENERGY_MAX, progress=False,
                                     folder=folder, root_file=root_file)  # fmt: skip
    assert_same_tree(resumed, reference)


def _kill_self(*_):
    os.kill(os.getpid(), signal.SIGINT)


def test_sigint_as_the_complete_tree_writes_its_index_is_said_and_exits_130(
    short_tree, tmp_path, monkeypatch, capsys
):
    from lsm_ocp.cli import main

    root_file, reference, _ = short_tree
    folder = tmp_path / "tree"
    write_index = branches.write_index
    monkeypatch.setattr(branches, "write_index", lambda *a: (write_index(*a), _kill_self()))
    arguments = ["branches", str(root_file), "--energy-max", str(CRASH_ENERGY_MAX)]
    assert main([*arguments, "--out", str(folder)]) == 130
    err = capsys.readouterr().err
    assert (
        "lsm-ocp branches: interrupted after the tree was complete; the folder is complete "
        f"({folder})"
    ) in err
    assert_same_tree(load_branches(folder, reference), reference)


def test_sigint_between_two_branches_leaves_a_tree_the_same_command_completes(
    short_tree, tmp_path, monkeypatch, capsys
):
    """SIGINT as branch 1+ is saved finished: 1- is not traced, the index says so, the
    command says to resume (exit 130); the same command then completes the tree."""
    from lsm_ocp.cli import main

    root_file, reference, _ = short_tree
    folder, save = tmp_path / "tree", Recorder.save

    def killing(self, family):
        save(self, family)
        if family.stop.kind is StopKind.REACHED and family.parent_info["label"] == "1+":
            _kill_self()

    monkeypatch.setattr(Recorder, "save", killing)
    arguments = ["branches", str(root_file), "--energy-max", str(CRASH_ENERGY_MAX)]
    assert main([*arguments, "--out", str(folder)]) == 130
    assert "lsm-ocp branches: interrupted; resume with the same command" in capsys.readouterr().err
    index = json.loads((folder / "index.json").read_text())["data"]
    assert [row["label"] for row in index["branches"]] == ["1+"]
    [row] = index["not_switched"]
    assert row["reason"] == f"direction -1 {branches.NOT_TRACED}"
    monkeypatch.setattr(Recorder, "save", save)
    assert main([*arguments, "--out", str(folder)]) == 0
    assert_same_tree(load_branches(folder, reference), reference)


@pytest.fixture(scope="module")
def other_roots(system):
    """Families whose trees are not the short tree's: another mode, another model."""
    return {
        "family 2": lsm_ocp.trace_family(system, 2, 0.3, progress=False),
        "stiffness 11": lsm_ocp.trace_family(
            system.with_params(stiffness=11.0), 1, 0.3, progress=False
        ),
    }


def folder_contents(folder) -> dict:
    return {path.name: path.read_bytes() for path in Path(folder).iterdir()}


@pytest.mark.parametrize(
    ("other", "says"),
    [
        ("family 2", "this tree is of double-pendulum-s1 family 2"),
        ("stiffness 11", "of another model (parameter values differ: stiffness = 11"),
    ],
)
@pytest.mark.parametrize("index", [True, False], ids=["index", "branch files only"])
def test_a_folder_holding_another_familys_tree_is_refused_and_left_as_it_was(
    short_tree, other_roots, tmp_path, other, says, index
):
    """Never a silent rewrite of another family's index: a folder holding the tree of
    double-pendulum-s1 family 1 (its index.json, or only its branch files: a run killed
    before the index) is refused for another family's tree, naming both, untouched."""
    root_file, _, _ = short_tree
    folder = tmp_path / "tree"
    shutil.copytree(root_file.parent / "dp1-branches", folder)
    if not index:
        (folder / "index.json").unlink()
    before = folder_contents(folder)
    holder = "index.json" if index else "branch-1m.jsonl"
    expected = rf"holds another family's branch tree \({holder}: double-pendulum-s1 family 1"
    with pytest.raises(lsm_ocp.FileError, match=expected) as refused:
        lsm_ocp.trace_branches(other_roots[other], energy_max=0.3, progress=False, folder=folder)
    assert says in str(refused.value) and "Choose another folder" in str(refused.value)
    assert folder_contents(folder) == before


def test_a_second_writer_of_a_tree_folder_is_refused_at_once(short_tree, tmp_path):
    """While another process traces into a folder (it holds the lock on its index), a
    second trace there is refused before any work, naming the folder's index."""
    import subprocess
    import sys

    _, reference, _ = short_tree
    folder = tmp_path / "tree"
    folder.mkdir()
    holder = (
        "import fcntl, sys; stream = open(sys.argv[1], 'a+'); "
        "fcntl.flock(stream.fileno(), fcntl.LOCK_EX); print('held', flush=True); sys.stdin.read()"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", holder, str(folder / ".index.json.lock")],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert process.stdout.readline() == "held\n"
        with pytest.raises(lsm_ocp.FileError, match=r"index\.json is being written by"):
            lsm_ocp.trace_branches(reference, energy_max=CRASH_ENERGY_MAX, folder=folder)
    finally:
        process.communicate("")
    assert sorted(p.name for p in folder.iterdir()) == [".index.json.lock"]


def test_the_cli_refuses_another_familys_tree_folder(short_tree, other_roots, tmp_path, capsys):
    from lsm_ocp.cli import main

    root_file, _, _ = short_tree
    folder = root_file.parent / "dp1-branches"
    before = folder_contents(folder)
    other = tmp_path / "dp2.jsonl"
    other_roots["family 2"].save(other)
    assert main(["branches", str(other), "--out", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"lsm-ocp branches: error: {folder} holds another family's branch tree")
    assert "(CLI --out)" in err
    assert folder_contents(folder) == before


def test_cli_writes_the_tree_folder(parent, tmp_path):
    from lsm_ocp.cli import main

    path = tmp_path / "dp1.jsonl"
    parent.save(path)
    figure = tmp_path / "tree.png"
    arguments = ["branches", str(path), "--depth", "2", "--energy-max", "9", "--plot", str(figure)]
    assert main(arguments) == 0
    folder = tmp_path / "dp1-branches"
    assert sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")) == [
        "branch-1m.jsonl",
        "branch-1p.jsonl",
        "index.json",
    ]
    assert figure.stat().st_size > 0
    tree = load_branches(folder)  # the root read from the file the index names
    assert [b.parent_info["label"] for b in tree.branches] == ["1+", "1-"]
    assert all(b.branches == [] and not b.branch_points for b in tree.branches)
    drawn = tmp_path / "again.png"
    assert main(["plot", str(folder), "--out", str(drawn)]) == 0  # the diagram of the folder
    assert drawn.stat().st_size > 10_000


def test_first_modes_falling_in_energy_are_kept_and_not_traced_on(tree, system):
    branch = tree.branches[0]
    falling = [branch.modes[3], branch.modes[1]]  # energies decreasing
    family = trace_from_modes(system, falling, ENERGY_MAX, MAX_STEP, origin=branch.origin,
                              progress=False)  # fmt: skip
    assert family.stop.kind is StopKind.FALLS
    assert [m.energy for m in family.modes] == [m.energy for m in falling]
    assert family.origin == branch.origin and family.all_verified


def test_switch_directions_span_the_null_space(parent, point):
    """Against a dense SVD of the energy-extended Jacobian (285 x 286 on 10 intervals):
    two singular values vanish there (a simple branch point), both directions lie in
    that null space, and the residual off the parent along the new direction is of
    second order in the offset (its first order, A new, vanishes)."""
    import casadi as cs

    from lsm_ocp.continuation.branches import branch_directions, switch_mesh

    directions = branch_directions(parent, point, switch_mesh(parent, point))
    problem, z = directions.problem, directions.point
    report = lsm_ocp.analyze(parent.system)
    P = problem.nlp_params(z[-1], report.equilibrium_energy, report.equilibrium,
                           parent.system.param_vector())  # fmt: skip
    # A = [dg/dw, dg/dE] of the CasADi constraints, independent of the condensed solves
    w, energy = cs.MX.sym("w", problem.n_unknowns), cs.MX.sym("E")
    g = problem.residual(w, cs.vertcat(energy, P.reference_potential, P.equilibrium, P.params))
    extended = cs.horzcat(cs.jacobian(g, w), cs.jacobian(g, energy))
    A = np.array(cs.Function("A", [w, energy], [extended])(z[:-1], z[-1]))
    np.testing.assert_allclose(
        problem.linearized(z[:-1], P).product(directions.new), A @ directions.new, atol=1e-9
    )
    _, singular, rows = np.linalg.svd(A)
    assert singular[-1] < 1e-8 * singular[0] and singular[-2] > 1e-4 * singular[0]
    null = rows[-2:].T  # with the structural null vector of the m x (m + 1) matrix
    for v in (directions.new, directions.parent):
        unit = v / np.linalg.norm(v)
        assert np.linalg.norm(unit - null @ (null.T @ unit)) < 1e-6
    assert abs(directions.new @ directions.parent) < 1e-8 * np.linalg.norm(directions.new)

    def residual(h):
        y = z + h * directions.new
        return np.linalg.norm(np.array(problem.residual(y[:-1], P.with_energy(y[-1]).vector())))

    assert residual(1e-3) / residual(5e-4) == pytest.approx(4.0, rel=0.05)


# -- period doubling: the doubled family --------------------------------------------------------
#
# double-pendulum-s2 (M_DP, V_s2: two springs, no gravity) has a period doubling on family
# 1 (near 4.17 J) and on family 2 (near 0.578 J). Expected values come from the equations
# of motion written out below and integrated by scipy's DOP853 (the -1 eigenvector of a
# monodromy by finite differences, closures, rest), from the parent's own members
# (`Family.mode_at`), and the energy of the doubling from their multipliers by the
# variational equations (`minus_one_crossing`, at the end of this file).

DOUBLINGS = {  # family: (energy_max J, max_step J)
    1: (4.6, 0.1),
    2: (0.8, 0.05),
}
QBAR_S2 = np.array([0.0, math.pi / 2])  # V_s2 = k/2 q1^2 + k/2 (q2 - pi/2)^2 is least there


def s2_field(_, x):
    """xdot = (M^-1 p, 1/2 v^T dM/dq v - dV/dq) of the double pendulum (rotor inertia
    I = 1/12 kg m^2, m = 0.4 kg, d = 1 m) with V_s2, k = 10 N m (library defaults)."""
    I, md2, k = 1 / 12, 0.4, 10.0
    q, p = x[:2], x[2:]
    c, s = math.cos(q[1]), math.sin(q[1])
    M = np.array([[I + md2 * (3 + 2 * c), md2 * (1 + c)], [md2 * (1 + c), I + md2]])
    v = np.linalg.solve(M, p)
    dM2 = md2 * np.array([[-2 * s, -s], [-s, 0.0]])
    pdot = np.array([-k * q[0], 0.5 * v @ dM2 @ v - k * (q[1] - math.pi / 2)])
    return np.r_[v, pdot]


def s2_potential(q):
    return 5.0 * q[0] ** 2 + 5.0 * (q[1] - math.pi / 2) ** 2


def s2_flow(x0, duration, dense=False):
    from scipy.integrate import solve_ivp

    solution = solve_ivp(s2_field, (0.0, duration), np.asarray(x0, dtype=float),
                         method="DOP853", rtol=1e-12, atol=1e-12, dense_output=dense)  # fmt: skip
    assert solution.success
    return solution.sol if dense else solution.y[:, -1]


@functools.cache
def _doubling(mode):
    """(parent, tree, the period doubling) of double-pendulum-s2 family `mode` (1 or 2)."""
    energy_max, max_step = DOUBLINGS[mode]
    system = lsm_ocp.library.get("double-pendulum-s2")
    parent = lsm_ocp.trace_family(system, mode, energy_max, max_step=max_step, progress=False)
    tree = lsm_ocp.trace_branches(parent, energy_max=energy_max, progress=False)
    (point,) = [p for p in parent.special_points if p.kind is PointKind.PERIOD_DOUBLING]
    return parent, tree, point


@pytest.fixture(scope="module", params=sorted(DOUBLINGS))
def doubling(request):
    return _doubling(request.param)


@pytest.fixture(scope="module")
def doubling_2():
    """Family 2's (its doubled orbits start near q1, family 1's near q0): one suffices."""
    return _doubling(2)


def _brake_pairs(mode):
    """The doubled parent's brake points: (q0, q0) and (q1, q1), and the parent's own."""
    return [np.r_[mode.q0, mode.q0], np.r_[mode.q1, mode.q1], np.r_[mode.q0, mode.q1],
            np.r_[mode.q1, mode.q0]]  # fmt: skip


def test_doubled_family_switched_at_the_period_doubling(doubling):
    parent, tree, point = doubling
    assert point.energy == pytest.approx(minus_one_crossing(parent, point.energy), abs=5e-6)
    (branch,) = tree.branches
    assert branch.origin == point and branch.parent is tree
    assert branch.parent_info["period_multiple"] == 2 and branch.parent_info["label"] == "1+"
    assert "period doubling" in branch.name
    ((twin, reason),) = tree.unswitched  # the other direction: the same orbits
    assert twin == point and "direction -1 not traced" in reason
    assert branch.stop.kind is StopKind.REACHED
    assert branch.energies.max() == pytest.approx(DOUBLINGS[parent.mode][0])
    assert 0 < branch.energies.min() - point.energy < 1e-3
    assert np.all(np.diff(branch.energies) > 0) and len(branch) >= 10


def test_every_doubled_orbit_verified_independently(doubling):
    _, tree, _ = doubling
    (branch,) = tree.branches
    assert branch.all_verified
    for mode in branch.modes:
        assert mode.verified and mode.verification.rest_points == 2
        check = lsm_ocp.verify_orbit(branch.system, mode.q0, mode.period, QBAR_S2)
        assert check.closure_error <= 1e-8 and check.rest_points == 2
        assert s2_potential(mode.q0) == pytest.approx(mode.energy, abs=1e-9)
        assert s2_potential(mode.q1) == pytest.approx(mode.energy, abs=1e-8)


def test_doubled_orbits_start_along_the_minus_one_eigenvector(doubling):
    """The monodromy of the parent's orbit at the point (central differences of DOP853
    flows) has a multiplier at -1; its eigenvector, carried to the brake point where it
    is a pure displacement (at rest: q0 at t = 0 or q1 at t = T/2), is the direction in
    which the doubled orbits' brake points leave the parent's there."""
    parent, tree, point = doubling
    star = parent.mode_at(point.energy)
    x0, T = np.r_[star.q0, 0.0, 0.0], star.period
    h = 1e-6
    columns = [(s2_flow(x0 + h * e, T) - s2_flow(x0 - h * e, T)) / (2 * h) for e in np.eye(4)]
    multipliers, vectors = np.linalg.eig(np.array(columns).T)
    k = int(np.argmin(np.abs(multipliers + 1)))
    assert abs(multipliers[k] + 1) < 1e-3
    v = vectors[:, k].real / np.linalg.norm(vectors[:, k].real)
    # (the pair at -1 is split by ~1e-4 here: its eigenvector is good to ~1e-2/1)
    if np.linalg.norm(v[2:]) < 1e-2:  # at rest at q0: the doubled orbits start near q0
        rest, carried = star.q0, v
    else:  # a pure momentum at q0: carried over T/2 it is at rest at q1
        assert np.linalg.norm(v[:2]) < 1e-2
        half = [s2_flow(x0 + s * h * v, T / 2) for s in (1, -1)]
        carried = (half[0] - half[1]) / (2 * h)
        carried /= np.linalg.norm(carried)
        rest = star.q1
        assert np.linalg.norm(carried[2:]) < 1e-2
    (branch,) = tree.branches
    first = branch.modes[0]
    for offset in (first.q0 - rest, rest - first.q1):  # q0' = q* + e dq, q1' = q* - e dq
        cosine = abs(offset @ carried[:2]) / (np.linalg.norm(offset) * np.linalg.norm(carried[:2]))
        assert cosine > 0.999


def test_doubled_period_and_brake_points_approach_the_parent(doubling):
    """At the point the doubled orbits have twice the parent's period and start at its
    brake point; off it their brake points leave as sqrt(E - E*) (a pitchfork of the
    doubled problem)."""
    parent, tree, point = doubling
    star = parent.mode_at(point.energy)
    (branch,) = tree.branches
    first = branch.modes[:5]
    excess = np.array([m.energy - point.energy for m in first])
    assert np.all(excess > 0) and np.all(np.diff(excess) > 0) and excess[0] < 1e-4
    period_gap = np.array([abs(m.period - 2 * star.period) for m in first])
    assert period_gap[0] < 1e-5 and np.all(np.diff(period_gap) > 0)
    distance = np.array([min(np.linalg.norm(np.r_[m.q0, m.q1] - pair)
                             for pair in _brake_pairs(star)) for m in first])  # fmt: skip
    assert distance[0] < 1e-2 and np.all(np.diff(distance) > 0)
    ratio = distance**2 / excess
    np.testing.assert_allclose(ratio, ratio[0], rtol=0.05)


def test_doubled_family_is_not_the_doubled_parent(doubling):
    parent, tree, point = doubling
    (branch,) = tree.branches
    energy_max = DOUBLINGS[parent.mode][0]
    for energy in (point.energy + 0.5 * (energy_max - point.energy), energy_max):
        mine, theirs = branch.mode_at(energy), parent.mode_at(energy)
        distance = min(np.linalg.norm(np.r_[mine.q0, mine.q1] - pair)
                       for pair in _brake_pairs(theirs))  # fmt: skip
        assert distance > 1e-2  # >> the verification's 1e-8
        assert abs(mine.period - 2 * theirs.period) > 1e-4
        x = s2_flow(np.r_[mine.q0, 0.0, 0.0], theirs.period)  # after the parent's period
        assert np.linalg.norm(x[2:]) > 1e-2  # not at rest: no brake point there


def test_doubled_orbit_closes_only_after_the_doubled_period(doubling):
    """DOP853 from the doubled orbit's brake point over two periods of the parent: at
    rest again at its other brake point after half its own period and back after the
    whole, while near the parent's period it is nowhere near its start."""
    parent, tree, _ = doubling
    (branch,) = tree.branches
    mode = branch.modes[-1]
    theirs = parent.mode_at(mode.energy)
    x0 = np.r_[mode.q0, 0.0, 0.0]
    flow = s2_flow(x0, 1.01 * max(2 * theirs.period, mode.period), dense=True)
    assert np.linalg.norm(flow(mode.period) - x0) <= 1e-8
    half = flow(mode.period / 2)
    assert np.linalg.norm(half[2:]) < 1e-7 and np.linalg.norm(half[:2] - mode.q1) < 1e-7
    times = np.linspace(0.25 * mode.period, 0.75 * mode.period, 2001)
    assert theirs.period / mode.period == pytest.approx(0.5, abs=0.05)
    gaps = np.linalg.norm(flow(times) - x0[:, None], axis=0)
    assert gaps.min() > 1e-2  # no return to the start around the parent's period
    assert np.linalg.norm(flow(theirs.period) - x0) > 1e-2
    assert np.linalg.norm(flow(2 * theirs.period) - x0) > 1e-4  # nor after two of them


def test_the_other_direction_is_the_doubled_orbit_from_its_other_brake_point(doubling_2):
    from lsm_ocp.continuation.branches import start_modes

    parent, _, point = doubling_2
    plus, _, _ = start_modes(parent, point, 1, parent.max_step)
    minus, _, _ = start_modes(parent, point, -1, parent.max_step)
    assert len(plus) == len(minus) >= 2
    for a, b in zip(plus, minus, strict=True):
        assert a.energy == pytest.approx(b.energy, abs=1e-6)
        np.testing.assert_allclose(b.q0, a.q1, atol=1e-6)
        np.testing.assert_allclose(b.q1, a.q0, atol=1e-6)
        assert b.period == pytest.approx(a.period, rel=1e-7)


def test_doubled_tree_folder_resumes(doubling_2, tmp_path):
    parent, tree, _ = doubling_2
    energy_max = DOUBLINGS[parent.mode][0]
    folder = tmp_path / "s2-2-branches"
    lsm_ocp.trace_branches(parent, energy_max=energy_max, progress=False, folder=folder)
    index = json.loads((folder / "index.json").read_text())["data"]
    (row,) = index["branches"]
    assert row["label"] == "1+" and row["origin"]["kind"] == "PERIOD_DOUBLING"
    assert "direction -1 not traced" in index["not_switched"][0]["reason"]
    path = folder / row["file"]
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: 1 + 2 * 6]))  # killed after 6 accepted modes
    again = lsm_ocp.trace_branches(parent, energy_max=energy_max, progress=False, folder=folder)
    (a,), (b,) = again.branches, tree.branches  # resumed, uninterrupted
    assert a.stop == b.stop and a.all_verified
    assert a.parent_info["period_multiple"] == 2
    np.testing.assert_array_equal(a.energies[:6], b.energies[:6])
    for energy in (0.65, 0.75):
        x, y = a.mode_at(energy), b.mode_at(energy)
        np.testing.assert_allclose(np.r_[x.q0, x.q1], np.r_[y.q0, y.q1], rtol=0, atol=1e-7)


def test_separatrix_rules_compare_a_doubled_family_with_its_doubled_period(doubling):
    from types import SimpleNamespace

    from lsm_ocp.continuation import stops
    from lsm_ocp.continuation.family import Stop

    _, tree, _ = doubling
    (branch,) = tree.branches
    assert stops.reference_period(branch) == 2 * branch.linear_period
    assert stops.reference_period(tree) == tree.linear_period

    def trace(multiple):  # the view of a trace the stop rules read
        return SimpleNamespace(
            linear_period=1.0,
            period_multiple=multiple,
            reference_period=1.0 * multiple,
            options=lsm_ocp.ContinuationOptions(),
            stopped=lambda kind, message: Stop(kind, message),
        )

    def at(period):
        return SimpleNamespace(period=period, energy=1.0)

    assert stops.beyond_separatrix(trace(1), at(15.0)).kind is StopKind.SEPARATRIX
    assert stops.beyond_separatrix(trace(2), at(15.0)) is None  # 7.5 x twice the linear
    stop = stops.beyond_separatrix(trace(2), at(25.0))
    assert stop.kind is StopKind.SEPARATRIX and "2 x on this period-multiplied" in stop.message


def test_a_period_doubling_on_a_branch_is_switched_at_depth_2():
    """pendulum-5 family 2: a branch point at 6.615 J, and on each of its two branches a
    period doubling near 9.235 J (where its members' multipliers by the variational
    equations pass -1, `minus_one_crossing`). With depth 2 each branch gets its own
    doubled family, whose parent is the branch, born at twice the branch's period, every
    orbit verified; the two doubled families are mirror images (q -> -q) of each other,
    as their parents are."""
    system = lsm_ocp.library.get("pendulum-5")
    family = lsm_ocp.trace_family(system, 2, 9.6, max_step=0.5, progress=False)
    tree = lsm_ocp.trace_branches(family, depth=2, energy_max=9.6, progress=False)
    assert len(tree.branches) == 2
    doubled = []
    for branch in tree.branches:
        [child] = branch.branches
        assert child.parent is branch and child.origin.kind is PointKind.PERIOD_DOUBLING
        independent = minus_one_crossing(branch, child.origin.energy)
        assert child.origin.energy == pytest.approx(independent, abs=5e-6)
        assert child.parent_info["period_multiple"] == 2 and child.all_verified
        first, at_origin = child.modes[0], branch.mode_at(child.origin.energy)
        assert first.period == pytest.approx(2 * at_origin.period, rel=1e-3)
        doubled.append(child)
    for energy in (9.4, 9.55):
        a, b = (child.mode_at(energy) for child in doubled)
        mirrored = min(
            np.linalg.norm(np.r_[a.q0, a.q1] + np.r_[b.q0, b.q1]),
            np.linalg.norm(np.r_[a.q0, a.q1] + np.r_[b.q1, b.q0]),
        )
        assert mirrored <= 1e-7
