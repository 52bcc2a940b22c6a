"""Multipliers, stability and special points, against numbers from outside the code: exact
periods, monodromy matrices of our own scipy integration, other steps and meshes."""

import math

import casadi as cs
import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
import scipy.special
from independent import dop853_transfer

import lsm_ocp
from lsm_ocp import PointKind, solve_mode, trace_family
from lsm_ocp.orbit.stability import nontrivial


def own_multipliers(system, q0, period):
    """Floquet multipliers by scipy's DOP853 on the variational equations
    (`independent.dop853_transfer`)."""
    _, monodromy = dop853_transfer(system, np.r_[q0, np.zeros(system.n)], period)
    return np.linalg.eigvals(monodromy)


def test_multipliers_match_an_independent_monodromy(systems):
    """The collocation's multipliers (R A^-1 R A from the half-period transfer) against a
    monodromy of our own integration, on a stable and an unstable orbit."""
    for name, mode, energy in (("double-pendulum-s1", 1, 5.0), ("double-pendulum-a", 2, 6.0)):
        system = systems(name)
        found = solve_mode(system, mode, energy)
        own = own_multipliers(system, found.q0, found.period)
        mine, theirs = nontrivial(found.multipliers), nontrivial(own)
        for mu in theirs:
            assert np.min(np.abs(mine - mu)) <= 1e-6 * max(1.0, abs(mu))
        assert found.stable == bool(np.all(np.abs(theirs) <= 1 + 1e-6))
    assert not found.stable  # double-pendulum-a family 2 at 6 J: past its period doubling


def test_period_doubling_of_double_pendulum_a_is_located_and_real(systems):
    """double-pendulum-a family 2 has a pair through -1 near 4.1665 J: located to 1e-6 J
    (the same on 10, 20 and 40 intervals), and our own monodromy shows a real multiplier
    below -1 just above it and none just below."""
    system = systems("double-pendulum-a")
    located = []
    for intervals in (10, 20, 40):
        family = trace_family(
            system, 2, 5.0, mesh=lsm_ocp.Mesh(intervals=intervals), progress=False
        )
        points = [p for p in family.special_points if p.kind is PointKind.PERIOD_DOUBLING]
        assert len(points) == 1
        located.append(points[0].energy)
    assert max(located) - min(located) <= 1e-6
    energy = located[0]
    below, above = family.mode_at(energy - 1e-3), family.mode_at(energy + 1e-3)
    assert below.stable and not above.stable
    for mode, expected in ((below, False), (above, True)):
        own = nontrivial(own_multipliers(system, mode.q0, mode.period))
        doubling = (np.abs(own.imag) < 1e-8) & (own.real < -1 - 1e-6)
        assert bool(np.any(doubling)) is expected


def test_branch_point_does_not_depend_on_the_step(systems):
    """pendulum-5 family 1's branch point: the same energy (to 1e-6 J) whatever the step
    (a coarse mesh puts its determinant's sign change one step away from the shooting
    determinant's; at max_step 0.1 it used to be missed)."""
    system = systems("pendulum-5")
    found = []
    for max_step in (0.1, 0.4):
        family = trace_family(system, 1, 6.5, max_step=max_step, progress=False)
        found.append(family.branch_points)
    assert len(found[0]) == len(found[1]) == 1
    assert abs(found[0][0] - found[1][0]) <= 1e-6


def duffing(beta=1.0):
    q = cs.SX.sym("q", 1)
    return lsm_ocp.MechanicalSystem(
        q, cs.SX(1.0), 0.5 * q[0] ** 2 + 0.25 * beta * q[0] ** 4, name="duffing"
    )


def duffing_period(energy, beta=1.0):
    """Exact period of x'' = -x - beta x^3 at energy E: 4 int_0^A dq / sqrt(2 (E - V))."""
    amplitude = math.sqrt((-1 + math.sqrt(1 + 4 * beta * energy)) / beta)

    def potential(q):
        return 0.5 * q**2 + 0.25 * beta * q**4

    def integrand(theta):  # q = A sin(theta): the endpoint singularity removed
        q = amplitude * math.sin(theta)
        return amplitude * math.cos(theta) / math.sqrt(2 * (potential(amplitude) - potential(q)))

    return 4 * scipy.integrate.quad(integrand, 0.0, math.pi / 2, epsabs=1e-13, epsrel=1e-13)[0]


def test_a_strongly_stiffening_family_is_followed_below_half_its_linear_period():
    """The duration box of a cold solve ([0.5, 1.9] x the linear period) no longer limits
    solve_mode: at 40 J the Duffing period is 0.42 x the linear one."""
    system = duffing()
    found = solve_mode(system, 1, 40.0)
    exact = duffing_period(40.0)
    assert exact / (2 * math.pi) < 0.5
    assert found.period == pytest.approx(exact, rel=1e-8)
    assert found.on_family and found.verified


def test_the_pendulum_near_its_separatrix_has_its_elliptic_period():
    """The simple pendulum (M = m l^2, V = m g l (1 - cos q)) at 99 % of the energy of its
    separatrix 2 m g l: T = 4 sqrt(m l^2 / (m g l)) K(sin^2(q0 / 2)), cos q0 = 1 - E / mgl."""
    pendulum = lsm_ocp.library.n_link_pendulum(1, stiffness=0.0)
    params = pendulum.param_vector()
    inertia = float(pendulum.M([0.0], params))  # m l^2
    weight = float(pendulum.V_hessian([0.0], params))  # m g l
    energy = 0.99 * 2 * weight
    q0 = math.acos(1 - energy / weight)
    exact = 4 * math.sqrt(inertia / weight) * scipy.special.ellipk(math.sin(q0 / 2) ** 2)
    found = solve_mode(pendulum, 1, energy)
    assert found.period == pytest.approx(exact, rel=1e-8)
    assert abs(found.q0[0]) == pytest.approx(q0, abs=1e-9)
    assert found.period > 2.3 * 2 * math.pi * math.sqrt(inertia / weight)  # far from linear


@pytest.mark.parametrize(
    "name", ["coupled-masses-s1", "double-pendulum-s1", "double-pendulum-s2", "double-pendulum-a"]
)
def test_cold_solves_are_the_traced_family(systems, traced, name):
    """solve_mode without a guess (by continuation) gives the traced family's member at 1,
    5 and 10 J (the direct cold solve returned other families' orbits here)."""
    system = systems(name)
    for mode in (1, 2):
        family = traced(name, mode, 10.0)
        for energy in (1.0, 5.0, 10.0):
            if energy > family.energies.max():
                continue
            cold, member = solve_mode(system, mode, energy), family.mode_at(energy)
            assert cold.on_family and cold.path["method"] == "continuation"
            assert cold.period == pytest.approx(member.period, rel=1e-8)
            np.testing.assert_allclose(cold.q0, member.q0, atol=1e-7)


@pytest.mark.slow
def test_pendulum_5_family_2_is_the_same_at_every_step(systems):
    """pendulum-5 family 2 to 20 J at max_step 0.5, 0.1 and 0.02: mode_at agrees to 1e-7 in
    the brake point and the relative period on a grid of energies (large steps once
    landed on a neighbouring branch near 2.5 J, and steps of 0.05 J zigzagged between two
    branches 6e-7 apart in period near 2.6 J: the sign and tangent guards)."""
    system = systems("pendulum-5")
    families = [trace_family(system, 2, 20.0, max_step=s, progress=False) for s in (0.5, 0.1, 0.02)]
    for energy in np.linspace(1.0, 19.0, 7):
        modes = [f.mode_at(energy) for f in families]
        for other in modes[1:]:
            np.testing.assert_allclose(other.q0, modes[0].q0, atol=1e-7)
            assert other.period == pytest.approx(modes[0].period, rel=1e-7)


def test_pendulum_5_paper_family_1_is_the_same_at_every_step_across_8_2_j(systems):
    """Two branches of pendulum-5-paper pass within 1e-5 of each other in period near
    8.2 J; the trace at max_step 1 must stay on the one the small steps follow
    (mode_at agrees to 1e-7 in the brake point and the relative period)."""
    system = systems("pendulum-5-paper")
    large, small = (trace_family(system, 1, 10.0, max_step=s, progress=False) for s in (1.0, 0.1))
    assert large.branch_points == small.branch_points == []
    for energy in (7.5, 8.0, 8.2, 8.3, 8.6, 9.5):
        a, b = large.mode_at(energy), small.mode_at(energy)
        np.testing.assert_allclose(a.q0, b.q0, atol=1e-7)
        assert a.period == pytest.approx(b.period, rel=1e-7)


@pytest.mark.parametrize(
    "name", ["coupled-masses-a", "double-pendulum-s1", "double-pendulum-s2", "double-pendulum-a"]
)
def test_special_points_do_not_move_with_the_mesh(systems, name):
    """Every special point of the 2-DoF library families to 10 J, traced on fixed meshes
    of 10, 20 and 40 intervals (steps of up to 0.5 J, `_points_on_meshes`): the same
    kinds in the same order, energies within 1e-6 J."""
    system = systems(name)
    points = 0
    for mode in (1, 2):
        found = _points_on_meshes(system, mode, 10.0, (10, 20, 40))
        for other in found[:-1]:
            assert [k for k, *_ in other] == [k for k, *_ in found[-1]]
            for (_, a, _), (_, b, _) in zip(other, found[-1], strict=True):
                assert abs(a - b) <= 1e-6
        points += len(found[-1])
    assert points > 0  # each of these systems has special points in its first two families


def test_a_narrow_krein_bubble_is_seen_at_every_step(systems):
    """pendulum-5 family 3 has a complex quadruplet off the unit circle only between
    2.8399 and 2.8479 J (0.008 J); steps of 0.39 J sampled at 8 energies used to miss it.
    The closest approach to the collision is refined, so 1.0, 0.5 and 0.1 J steps find both
    ends to 1e-6 J, and our own monodromy shows the quadruplet off the circle inside."""
    system = systems("pendulum-5")
    ends = []
    for max_step in (1.0, 0.5, 0.1):
        family = trace_family(system, 3, 3.5, max_step=max_step, progress=False)
        ends.append(
            [p.energy for p in family.special_points if p.kind is PointKind.KREIN_COLLISION]
        )
    assert all(len(e) == 2 for e in ends)
    for other in ends[:-1]:
        np.testing.assert_allclose(other, ends[-1], atol=1e-6)
    inside = family.mode_at(0.5 * sum(ends[-1]))
    own = nontrivial(own_multipliers(system, inside.q0, inside.period))
    assert np.max(np.abs(own)) > 1 + 1e-4 and np.sum(np.abs(own) > 1 + 1e-5) == 2


def test_marginal_stability_events_are_told_from_clear_ones(systems):
    """pendulum-5-paper family 2 to 2.5 J: two Krein bubbles barely leave the circle and are
    flagged marginal (our own monodromy inside them: 1e-4 < |mu| - 1 < 1e-3); the pair that
    leaves at the branch point 1.9834 J and returns near 2.0296 J (where the variational
    equations' multipliers say, `plus_one_crossing`) is one clear stability change, not
    also one at the branch point (our own monodromy between: |mu| - 1 > 1e-3)."""
    system = systems("pendulum-5-paper")
    family = trace_family(
        system, 2, 2.5, max_step=0.5, mesh=lsm_ocp.Mesh(intervals=10), progress=False
    )
    krein = [p for p in family.special_points if p.kind is PointKind.KREIN_COLLISION]
    assert len(krein) >= 2 and all(p.data["marginal"] for p in krein)
    for leave, back in zip(krein[::2], krein[1::2], strict=True):
        inside = family.mode_at(0.5 * (leave.energy + back.energy))
        own = np.abs(nontrivial(own_multipliers(system, inside.q0, inside.period)))
        assert 1e-4 < np.max(own) - 1 < 1e-3
    [branch_point] = family.branch_points
    changes = [p for p in family.special_points if p.kind is PointKind.STABILITY_CHANGE]
    assert len(changes) == 1
    assert changes[0].energy == pytest.approx(
        plus_one_crossing(family, changes[0].energy), abs=1e-5
    )
    assert not changes[0].data["marginal"] and changes[0].data["counts"] == [1, 0]
    between = family.mode_at(0.5 * (branch_point + changes[0].energy))
    own = nontrivial(own_multipliers(system, between.q0, between.period))
    assert np.max(np.abs(own[np.abs(own.imag) < 1e-9])) > 1 + 1e-3
    assert "marginal" in family.summary()


def _points(family):
    """[(kind, E, marginal)] of every special point of `family`."""
    return [(p.kind, p.energy, p.data.get("marginal", False)) for p in family.special_points]


def _points_on_meshes(system, mode, energy_max, meshes, max_step=0.5):
    """[(kind, E, marginal)] of every special point, traced on each fixed mesh."""
    found = []
    for intervals in meshes:
        family = trace_family(
            system, mode, energy_max, max_step=max_step, mesh=lsm_ocp.Mesh(intervals=intervals),
            progress=False,
        )  # fmt: skip
        found.append(_points(family))
    return found


def _assert_same_points(found):
    """Every point on one mesh is on the others (same kind, within 1e-6 J) unless it is
    marginal (found or not depending on the samples)."""
    for mine in found:
        for other in found:
            for kind, energy, marginal in mine:
                partner = [e for k, e, _ in other if k is kind and abs(e - energy) <= 1e-6]
                assert partner or marginal, (kind, energy)


def test_5_link_special_points_do_not_move_with_the_mesh(systems):
    """pendulum-5-paper family 4 to 11 J (three Krein collisions, a stability change) on 20
    and 40 intervals, steps of up to 1 J sampled on both: the same points to 1e-6 J."""
    found = _points_on_meshes(systems("pendulum-5-paper"), 4, 11.0, (20, 40), max_step=1.0)
    assert len(found[-1]) == 4 and not any(marginal for *_, marginal in found[-1])
    _assert_same_points(found)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pendulum-5", "pendulum-5-paper"])
def test_every_5_link_family_has_the_same_clear_points_on_every_mesh(systems, name):
    """Families 1 to 5 to 20 J on 20 and 40 intervals: every special point that is not
    marginal is found on both meshes, of the same kind, within 1e-6 J."""
    for mode in range(1, 6):
        _assert_same_points(_points_on_meshes(systems(name), mode, 20.0, (20, 40)))


LIBRARY_FAMILIES = [(name, mode, 10.0) for name in (
    "coupled-masses-s1", "coupled-masses-a", "double-pendulum-s1", "double-pendulum-s2",
    "double-pendulum-a") for mode in (1, 2)] + [
    (name, mode, 20.0) for name in ("pendulum-5", "pendulum-5-paper") for mode in range(1, 6)
]  # fmt: skip


@pytest.mark.slow
def test_every_library_family_has_the_same_points_at_every_step(systems):
    """Every library family (2-DoF to 10 J, 5-link to 20 J) at max_step 0.5 and 0.1 on its
    adaptive mesh: every special point that is not marginal is found at both steps, of
    the same kind, within 1e-6 J."""
    for name, mode, energy_max in LIBRARY_FAMILIES:
        families = [
            trace_family(systems(name), mode, energy_max, max_step=step, progress=False)
            for step in (0.5, 0.1)
        ]
        _assert_same_points([_points(f) for f in families])


def plus_one_crossing(family, near, width=0.01):
    """The energy (J) within `width` of `near` where a nontrivial multiplier pair of
    `family`'s orbits (`Family.mode_at`) passes +1, by brentq to 1e-9 J on the sum of
    the multipliers within 0.1 of +1 minus their count: mu + 1/mu - 2 of the pair (the
    trivial pair adds 2 whichever way rounding splits it), smooth through the crossing.
    The multipliers come from a monodromy of the variational equations by CVODES
    (`verify.floquet_multipliers`), not from the collocation's transfer."""
    from lsm_ocp.orbit.verify import floquet_multipliers

    def excess(energy):
        mode = family.mode_at(energy)
        multipliers = floquet_multipliers(family.system, mode.q0, mode.period)
        cluster = multipliers[np.abs(multipliers - 1.0) < 0.1]
        assert cluster.size == 4  # the trivial pair and the crossing one
        return float(np.sum(cluster).real) - cluster.size

    return scipy.optimize.brentq(excess, near - width, near + width, xtol=1e-9)
