import math
import warnings

import numpy as np
import pytest
import scipy.integrate

import lsm_ocp
from lsm_ocp import Mesh, SolveError, analyze, solve_mode
from lsm_ocp.orbit.direct import linear_motion, solve_and_check
from lsm_ocp.orbit.mode import Mode
from lsm_ocp.orbit.problem import mode_problem

TWO_DOF = [
    "coupled-masses-s1",
    "coupled-masses-a",
    "double-pendulum-s1",
    "double-pendulum-s2",
    "double-pendulum-a",
]


@pytest.mark.parametrize("name", TWO_DOF)
@pytest.mark.parametrize("mode", [1, 2])
@pytest.mark.parametrize("energy", [0.05, 1.0, 5.0])
def test_default_mesh_closes_on_the_two_dof_systems(systems, name, mode, energy):
    result = solve_mode(systems(name), mode, energy, mesh=Mesh())
    assert result.verification.closure_error <= 1e-8
    assert result.verification.rest_points == 2
    assert result.verified and not result.problems
    assert result.energy == energy and result.mesh == Mesh()


@pytest.mark.parametrize("mode", [1, 2, 3, 4, 5])
def test_default_mesh_closes_on_the_five_link_pendulum(systems, mode):
    result = solve_mode(systems("pendulum-5-paper"), mode, 1.0, mesh=Mesh())
    assert result.verification.closure_error <= 1e-8
    assert result.verified and not result.problems


def test_closure_falls_at_the_order_of_the_scheme(systems):
    """Legendre of degree 2 has order 4: doubling N divides the closure by about 16."""
    system = systems("double-pendulum-s1")
    with pytest.warns(UserWarning, match="not established as a member"):  # direct, at 2 J
        closures = [
            solve_mode(
                system, 1, 2.0, mesh=Mesh(intervals=N, degree=2), method="direct"
            ).verification.closure_error
            for N in (6, 12, 24)
        ]
    orders = np.log2(np.array(closures[:-1]) / np.array(closures[1:]))
    assert np.all((orders > 3.5) & (orders < 5.0)), (closures, orders)


def test_linear_limit_period_and_shape(systems):
    system = systems("double-pendulum-a")
    report = analyze(system)
    for mode in (1, 2):
        result = solve_mode(system, mode, 1e-6)
        assert result.period == pytest.approx(2 * math.pi / report.omega[mode - 1], rel=1e-6)
        direction = result.q0 - report.equilibrium
        direction /= np.linalg.norm(direction)
        shape = report.mode_shapes[:, mode - 1] / np.linalg.norm(report.mode_shapes[:, mode - 1])
        assert abs(direction @ shape) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("name", ["double-pendulum-s1", "coupled-masses-s1"])
def test_rosenberg_and_half_period_give_the_same_mode(systems, name):
    system = systems(name)
    for mode in (1, 2):
        half = solve_mode(system, mode, 3.0)
        quarter = solve_mode(system, mode, 3.0, rosenberg=True)
        assert quarter.kind == "quarter"
        np.testing.assert_allclose(quarter.q0, half.q0, atol=1e-8)
        np.testing.assert_allclose(quarter.q1, half.q1, atol=1e-8)
        assert quarter.period == pytest.approx(half.period, abs=1e-8)
        assert quarter.verification.equilibrium_error <= 1e-8
        assert quarter.verification.symmetry_error <= 1e-8
        assert quarter.verified


def test_sample_matches_an_independent_integration(systems):
    system = systems("double-pendulum-a")
    result = solve_mode(system, 1, 2.0)
    params = system.param_vector()
    solution = scipy.integrate.solve_ivp(
        lambda t, x: np.array(system.f(x, params)).ravel(),
        (0, 1.7 * result.period),
        np.r_[result.q0, 0, 0],
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        dense_output=True,
    )
    times = np.linspace(0, 1.7 * result.period, 37)
    q, p = result.sample(times)
    np.testing.assert_allclose(q, solution.sol(times)[:2].T, atol=1e-8)
    np.testing.assert_allclose(p, solution.sol(times)[2:].T, atol=1e-8)
    # the grid arrays cover the half period from q0 to q1
    assert result.t[0] == 0 and result.t[-1] == pytest.approx(result.period / 2)
    np.testing.assert_allclose(result.q[0], result.q0)
    np.testing.assert_allclose(result.q[-1], result.q1)


def test_quarter_period_sample_uses_the_symmetry(systems):
    system = systems("double-pendulum-s1")
    result = solve_mode(system, 2, 1.0, rosenberg=True)
    q_mid, _p_mid = result.sample([result.period / 4])
    np.testing.assert_allclose(q_mid[0], [0, 0], atol=1e-10)
    q_half, p_half = result.sample([result.period / 2])
    np.testing.assert_allclose(q_half[0], -result.q0, atol=1e-12)
    np.testing.assert_allclose(p_half[0], 0, atol=1e-9)
    assert result.t[-1] == pytest.approx(result.period / 2)


def test_save_and_load(systems, tmp_path):
    result = solve_mode(systems("double-pendulum-s1"), 1, 1.0)
    path = tmp_path / "mode.json"
    result.save(path)
    loaded = Mode.load(path)
    np.testing.assert_array_equal(loaded.q0, result.q0)
    assert loaded.period == result.period and loaded.verified == result.verified
    np.testing.assert_array_equal(loaded.sample([0.3])[0], result.sample([0.3])[0])


def test_bad_requests_are_rejected(systems):
    system = systems("double-pendulum-s1")
    with pytest.raises(ValueError, match="positive"):
        solve_mode(system, 1, 0.0)
    with pytest.raises(ValueError, match="positive"):
        solve_mode(system, 1, -1.0)
    with pytest.raises(ValueError, match="from 1 to 2"):
        solve_mode(system, 3, 1.0)


def test_energy_above_the_separatrix_is_not_a_silent_answer():
    """A simple pendulum (2 m g l = 7.848 J to the upright position) has no brake orbit at 10 J."""
    pendulum = lsm_ocp.library.n_link_pendulum(1, stiffness=0.0)
    with pytest.raises(SolveError, match=r"ends at E = 7.84\d* J.*separatrix"):
        solve_mode(pendulum, 1, 10.0)  # by continuation: the family ends at its separatrix
    try:
        result = solve_mode(pendulum, 1, 10.0, method="direct")
    except SolveError as error:
        assert "no brake trajectory" in str(error)
    else:
        assert not result.verified or result.problems or not result.on_family


def test_triple_traversal_is_detected(systems):
    """A guess with 3x the linear half period converges to the orbit traversed 3 times."""
    system = systems("double-pendulum-s1")
    report = analyze(system)
    problem = mode_problem(system, Mesh(intervals=48), "half")
    state, period = linear_motion(system, report, 1, 0.5)
    w0 = problem.seed(state, 3 * period, report.equilibrium, 0.5)
    duration = w0[problem.duration_index()][0]
    result = solve_and_check(system, report, problem, 1, 0.5, w0, (0.8 * duration, 1.2 * duration))
    assert any("traversed 3 times" in text for text in result.problems)
    assert result.verification.rest_points == 6
    assert not result.verified


def test_rosenberg_on_an_asymmetric_system_finds_the_isolated_mode(systems):
    """double-pendulum-a mode 1 passes through qbar at one energy near 8.43 J."""
    system = systems("double-pendulum-a")
    guess = None
    for energy in np.arange(1.0, 8.6, 0.5):
        guess = solve_mode(system, 1, energy, guess=guess)
    with pytest.warns(UserWarning, match="not predicted"):
        result = solve_mode(system, 1, 8.5, rosenberg=True, guess=guess)
    assert result.rosenberg_found is True
    assert 8.0 < result.energy < 9.0
    assert result.verified
    assert result.verification.potential_gap <= 1e-8  # the independent integration agrees


def test_rosenberg_not_found_is_reported(systems):
    system = systems("double-pendulum-s2")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = solve_mode(system, 2, 1.0, rosenberg=True)
    assert result.rosenberg_found is False
    assert result.verified  # the ordinary brake trajectory at the requested energy
    assert result.energy == 1.0


def test_solve_mode_returns_the_same_orbit_whatever_was_solved_before():
    """The same request before and after other requests (and on a fresh copy of the
    model, which has no kept results) gives the same orbit, mesh and path: the path to
    E is traced with steps from E alone, not extended from an earlier path."""
    first = lsm_ocp.library.get("double-pendulum-s1")
    before = solve_mode(first, 1, 0.5)
    for energy in (2.0, 0.3):
        solve_mode(first, 1, energy)
    after = solve_mode(first, 1, 0.5)
    fresh = lsm_ocp.library.get("double-pendulum-s1")
    for energy in (2.0, 0.3):
        solve_mode(fresh, 1, energy)
    cold_after_others = solve_mode(fresh, 1, 0.5)
    for mode in (after, cold_after_others):
        assert mode.path == before.path and mode.mesh == before.mesh
        np.testing.assert_array_equal(mode.q0, before.q0)
        assert mode.period == before.period
    assert after is not before  # a copy: a caller cannot change what the next one gets
