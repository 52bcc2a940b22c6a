"""Regression tests named after the rules the continuation keeps; each docstring tells
the run that broke the rule before (the library's docstrings state the rules only).

Incidents already covered elsewhere (their tests name them):

* a step that lands on a neighbouring branch of almost the same period (sign and
  tangent guards):
  test_continuation.py::test_a_large_step_does_not_jump_onto_the_neighbouring_branch,
  test_stability.py::test_pendulum_5_family_2_is_the_same_at_every_step (slow)
* a sharp fold cut onto another branch, the secant past a sharp turn, the last step past
  energy_max at 100 J:
  test_continuation.py::test_the_folded_family_is_followed_to_100_J_without_leaving_it
  (slow)
* a Krein bubble narrower than the step:
  test_stability.py::test_a_narrow_krein_bubble_is_seen_at_every_step
* a pair that leaves at a branch point and comes back later is a stability change of its
  own: test_stability.py::test_marginal_stability_events_are_told_from_clear_ones
* Newton only on natural steps, the fold passed by arclength:
  test_continuation.py::test_fold_in_energy_is_passed_by_pseudo_arclength
"""

from __future__ import annotations

import numpy as np
import pytest
from independent import minus_one_crossing, shooting_branch_point

import lsm_ocp
from lsm_ocp import PointKind, StopKind, trace_family
from lsm_ocp.numerics.shooting import brake_jacobian_determinant
from lsm_ocp.orbit.stability import nontrivial
from lsm_ocp.orbit.verify import floquet_multipliers


def _shooting_sign(system, mode) -> float:
    """The sign of the shooting determinant of `mode` (CVODES flows, no collocation)."""
    params = system.param_vector()
    return float(np.sign(brake_jacobian_determinant(system, mode.q0, mode.period / 2, params)))


def test_a_branch_points_own_pair_is_not_a_stability_change():
    """At a branch point a pair of multipliers is at +1, and rounding splits it: the
    collocation's multipliers may show it slightly off the circle on either side
    (double-pendulum-s1 family 1's branch point at 7.758 J showed |mu| - 1 of 1.3e-4
    already 5e-4 J before it). That pair is the branch point's own: no stability change
    is reported next to it. Checked independently: the shooting determinant changes sign
    across the branch point, and the variational equations (CVODES) keep the family on
    the unit circle to 1e-3 on both sides (no clear change there to report)."""
    system = lsm_ocp.library.get("double-pendulum-s1")
    family = trace_family(system, 1, 8.0, max_step=0.1, progress=False)
    [energy] = family.branch_points
    below, above = family.mode_at(energy - 0.01), family.mode_at(energy + 0.01)
    assert _shooting_sign(system, below) == -_shooting_sign(system, above)
    changes = [p for p in family.special_points if p.kind is PointKind.STABILITY_CHANGE]
    assert not [p for p in changes if abs(p.energy - energy) <= 0.2]
    for mode in (below, above):
        mu = nontrivial(floquet_multipliers(system, mode.q0, mode.period))
        assert np.max(np.abs(mu)) < 1 + 1e-3


@pytest.fixture
def folded(traced):
    """pendulum-5 family 1 to 46 J at max_step 1 (about 40 s, shared with test_continuation's
    fold test): it folds near 45.86 J, comes down to a fold near 30.92 J and rises again to
    energy_max under arclength."""
    family = traced("pendulum-5", 1, 46.0, max_step=1.0)
    return family.system, family


@pytest.mark.slow
def test_a_trace_that_reaches_energy_max_under_arclength_ends_on_it_exactly(folded):
    """A step that would rise past energy_max is tried as a natural step to it first, so
    the last mode is at energy_max exactly, never past it (pendulum-5 family 1 at
    max_step 0.5 to 100 J once overshot under arclength to 100.455 J, where 256
    intervals no longer verified the orbit, and stopped with 'verification failed')."""
    _, family = folded
    assert len(family.folds) >= 2  # the last steps are taken under arclength
    assert family.stop.kind is StopKind.REACHED
    assert family.energies[-1] == 46.0 and np.max(family.energies) <= 46.0


@pytest.mark.slow
def test_folds_are_where_energy_turns_and_branch_points_where_shooting_changes_sign(folded):
    """Under arclength a determinant sign change is a fold where the branch index keeps
    its sign and a branch point where it changes, not decided by E turning next to it
    (unknown at a trace's last mode: pendulum-5 family 1 to 46 J once reported a fold
    as a branch point). Checked on the traced modes: at every fold the traced energies
    turn within one mode of it; across every branch point E does not turn, and the
    shooting determinant (independent of the collocation) changes sign."""
    system, family = folded
    energies = np.asarray(family.energies)
    points = [
        p for p in family.special_points if p.kind in (PointKind.FOLD, PointKind.BRANCH_POINT)
    ]
    assert [p.kind for p in points].count(PointKind.FOLD) == 2
    for point in points:
        i = point.index
        around = energies[i - 1 : i + 2]
        turns = np.diff(around[:-1]) * np.diff(around[1:]) < 0
        if point.kind is PointKind.FOLD:
            window = energies[max(i - 2, 0) : i + 3]
            assert np.any(np.diff(window[:-1]) * np.diff(window[1:]) < 0), point.energy
        else:
            assert not np.any(turns), point.energy
            signs = [_shooting_sign(system, m) for m in family.modes[i - 1 : i + 2]]
            assert signs[0] != signs[1] or signs[1] != signs[2], point.energy  # its step


@pytest.mark.slow
def test_mirror_image_branches_keep_the_same_stability_events():
    """A stability event is confirmed by the variational integration where it was seen,
    not at its located bracket, where the pair is within 2 event_tol of a double
    multiplier and the integration cannot tell the sides apart (pendulum-5 family 1's
    branch 1+ once lost its period doubling at 7.675 J so, while its mirror image 1-
    kept it). Both branches off family 1's branch point, traced to 8 J (about 45 s),
    have the same events that are not marginal at the same energies (a marginal one, a
    pair within 1e-3 of the circle, may come and go with the mesh), and every period
    doubling is where the variational equations' multiplier passes -1."""
    system = lsm_ocp.library.get("pendulum-5")
    family = trace_family(system, 1, 8.0, max_step=0.5, progress=False)
    tree = lsm_ocp.trace_branches(family, depth=1, energy_max=8.0, progress=False)
    found = [
        [(p.kind, p.energy) for p in b.special_points if not p.data.get("marginal")]
        for b in tree.branches
    ]
    assert len(found) == 2 and [k for k, _ in found[0]] == [k for k, _ in found[1]]
    for (_, a), (_, b) in zip(*found, strict=True):
        assert abs(a - b) <= 1e-6
    doublings = [e for k, e in found[0] if k is PointKind.PERIOD_DOUBLING]
    assert len(doublings) >= 2 and max(doublings) > 7.5
    for energy in doublings:
        assert energy == pytest.approx(minus_one_crossing(tree.branches[0], energy), abs=5e-6)


@pytest.mark.slow
@pytest.mark.parametrize("max_step", [None, 1.0])
def test_a_branch_point_closer_than_the_mesh_error_is_found_and_passed(max_step):
    """Near a branch point the steps can be shorter than the mesh's error in its location,
    so the shooting determinant may change sign one step away from the collocation's
    sign change; and there the tangent is ill-conditioned, so the secant is tried first
    (pendulum-5-paper family 1 near 36.04 J once lost its branch point, steps of 2e-5 J
    there, and once turned back along itself on the tangent). Traced to 37 J (30-60 s):
    the branch point is where the shooting determinant vanishes (brentq, to 1e-5 J), and
    the family goes on rising to energy_max. At the default step the trace reaches it by
    natural steps; at max_step 1 by arclength steps of 2e-6 to 2e-5 J, where the brake
    determinant's detector once lost it and the pair through +1 finds it (`watch`)."""
    system = lsm_ocp.library.get("pendulum-5-paper")
    family = trace_family(system, 1, 37.0, max_step=max_step, progress=False)
    assert family.stop.kind is StopKind.REACHED and family.energies[-1] == 37.0
    assert np.all(np.diff(family.energies) > 0) and family.folds == []
    last = [e for e in family.branch_points if e > 30.0]
    assert len(last) == 1
    assert last[0] == pytest.approx(shooting_branch_point(family, last[0]), abs=1e-5)
