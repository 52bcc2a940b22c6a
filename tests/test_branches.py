"""Branch switching: the branch born at the branch point of double-pendulum-s1 family 1.

Expected values come from outside the switching code: the independent integration
(`lsm_ocp.verify_orbit`) of every branch orbit, the potential V written out from the
model, the parent family's own members (`Family.mode_at`) at the branch point and at
the branch's energies, and the mirror symmetry q -> 2 qbar - q of M_DP and V_s1 (which
`analyze` finds and which maps the orbit (q0, q1) to (2 qbar - q1, 2 qbar - q0)).
"""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import lsm_ocp
from lsm_ocp import PointKind, SpecialPoint, StopKind
from lsm_ocp.branches import load_branches
from lsm_ocp.continuation import trace_from_modes
from lsm_ocp.plot import plot_bifurcations

ENERGY_MAX = 9.0  # J
MAX_STEP = 0.1  # J
BRANCH_POINT = 7.758  # J (the paper's table; `tests/test_continuation.py` checks it by shooting)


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


def test_both_directions_switched_and_traced(tree, parent, point):
    assert point.energy == pytest.approx(BRANCH_POINT, abs=1e-3)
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


def test_period_doubling_and_stability_change_are_not_switched(parent):
    points = [
        SpecialPoint(PointKind.PERIOD_DOUBLING, 3.0, 30),
        SpecialPoint(PointKind.STABILITY_CHANGE, 4.0, 40),
    ]
    family = replace(parent, special_points=points)
    root = lsm_ocp.trace_branches(family, progress=False)
    assert root.branches == []
    reasons = [reason for _, reason in root.unswitched]
    assert "period doubling: not switched" in reasons[0]
    assert "not switched" in reasons[1]


def test_tree_folder_resumes_as_an_uninterrupted_trace(parent, tree, tmp_path):
    parent_file = tmp_path / "dp1.jsonl"
    parent.save(parent_file)
    folder = tmp_path / "dp1-branches"
    lsm_ocp.trace_branches(parent, energy_max=ENERGY_MAX, progress=False, folder=folder,
                           root_file=parent_file)  # fmt: skip
    index = json.loads((folder / "index.json").read_text())["data"]
    assert [row["label"] for row in index["branches"]] == ["1+", "1-"]
    # a run killed after 12 accepted modes of branch 1+: header, then (mode, update) pairs
    path = folder / index["branches"][0]["file"]
    lines = path.read_text().splitlines(keepends=True)
    Path(path).write_text("".join(lines[: 1 + 2 * 12]))
    assert len(lsm_ocp.load_family(path)) == 12
    resumed = lsm_ocp.trace_branches(parent, energy_max=ENERGY_MAX, progress=False,
                                     folder=folder, root_file=parent_file)  # fmt: skip
    # the same orbits (the step sequence after the resume may differ: the first chord
    # Newton step starts from the Jacobian at the last mode, where the uninterrupted run
    # had the one the stability detector's last watched sub-step left)
    for again, first in zip(resumed.branches, tree.branches, strict=True):
        assert again.stop == first.stop and again.all_verified
        np.testing.assert_array_equal(again.energies[:12], first.energies[:12])
        for energy in (8.45, 8.75, 8.95):
            a, b = again.mode_at(energy), first.mode_at(energy)
            np.testing.assert_allclose(np.r_[a.q0, a.q1], np.r_[b.q0, b.q1], rtol=0, atol=1e-7)
            assert a.period == pytest.approx(b.period, rel=1e-9)
    loaded = load_branches(folder)
    assert [b.name for b in loaded.branches] == [b.name for b in tree.branches]
    assert all(b.parent is loaded for b in loaded.branches)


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
    from lsm_ocp.branches import branch_directions, extended_jacobian, switch_mesh

    directions = branch_directions(parent, point, switch_mesh(parent, point))
    problem, z = directions.problem, directions.point
    report = lsm_ocp.analyze(parent.system)
    P = problem.nlp_params(z[-1], report.equilibrium_energy, report.equilibrium,
                           parent.system.param_vector())  # fmt: skip
    A = extended_jacobian(parent.system, problem, z, P).toarray()
    _, singular, rows = np.linalg.svd(A)
    assert singular[-1] < 1e-8 * singular[0] and singular[-2] > 1e-4 * singular[0]
    null = rows[-2:].T  # with the structural null vector of the m x (m + 1) matrix
    for v in (directions.new, directions.parent):
        unit = v / np.linalg.norm(v)
        assert np.linalg.norm(unit - null @ (null.T @ unit)) < 1e-6
    assert abs(directions.new @ directions.parent) < 1e-8 * np.linalg.norm(directions.new)

    def residual(h):
        y = z + h * directions.new
        return np.linalg.norm(np.array(problem.residual(y[:-1], np.r_[y[-1], P[1:]])))

    assert residual(1e-3) / residual(5e-4) == pytest.approx(4.0, rel=0.05)
