"""The segment test (`verify.segment_check`): well conditioned on strongly unstable orbits,
where the full-period closure cannot verify, and in agreement with it on stable ones."""

import numpy as np
import pytest
import scipy.integrate

import lsm_ocp
from lsm_ocp import analyze, solve_mode, verify_orbit
from lsm_ocp.numerics.calls import buffered
from lsm_ocp.orbit.verify import (
    CLOSURE_TOL,
    SEGMENT_TOL,
    Verification,
    floquet_multipliers,
    segment_check,
    segment_count,
    verify_segments,
)


@pytest.fixture(scope="module")
def unstable(systems):
    """pendulum-5-paper family 2 at 34 J (largest Floquet multiplier about 2e6), traced in
    steps of up to 4 J (about 6 s)."""
    system = systems("pendulum-5-paper")
    family = lsm_ocp.trace_family(system, mode=2, energy_max=34.0, max_step=4.0, progress=False)
    assert family.modes[-1].energy == pytest.approx(34.0)
    return system, analyze(system), family.modes[-1]


def _flow(system, params):
    """x(t1) from x(t0) by scipy's DOP853 at 1e-13 on the explicit vector field only."""
    field = buffered(system, "f", system.f)

    def flow(x, t0, t1):
        solution = scipy.integrate.solve_ivp(
            lambda t, y: field(y, params), (t0, t1), x, method="DOP853", rtol=1e-13, atol=1e-13
        )
        assert solution.status == 0
        return solution.y[:, -1]

    return flow


def test_the_unstable_orbit_is_verified_by_segments_where_its_closure_fails(unstable):
    system, report, mode = unstable
    v = mode.verification
    assert mode.verified and v.decided_by == "segments"
    assert v.max_multiplier > 1e6
    assert v.segments == segment_count(v.max_multiplier) == 8
    assert v.max_multiplier ** (1 / v.segments) <= 10
    assert v.polished_defect <= SEGMENT_TOL and v.polish_distance <= SEGMENT_TOL
    assert v.rest_points == 2 and v.energy_drift < 1e-9
    assert v.closure_error > CLOSURE_TOL  # reported for what it is
    # no integrator of the ladder closes the (polished) orbit over one period
    assert verify_orbit(
        system, mode.q0, mode.period, report.equilibrium, method="auto"
    ).closure_error > (10 * CLOSURE_TOL)
    # and the figures survive a round trip through a record
    again = Verification.from_dict(v.to_dict())
    assert again == v and again.passed


def test_the_multipliers_agree_with_a_monodromy_of_finite_differences(unstable):
    """M = M_7 ... M_0 with M_k = d x(t_{k+1}) / d x(t_k) by central differences (step
    1e-6) of DOP853 flows over the 8 segments (each well conditioned)."""
    system, _, mode = unstable
    params, nx, K = system.param_vector(), 2 * system.n, 8
    flow, h = _flow(system, params), mode.period / K
    q, p = mode.sample(np.arange(K) * h)
    starts = np.vstack([q.T, p.T])
    monodromy, step = np.eye(nx), 1e-6
    for k in range(K):
        columns = [
            (flow(starts[:, k] + e, 0.0, h) - flow(starts[:, k] - e, 0.0, h)) / (2 * step)
            for e in step * np.eye(nx)
        ]
        monodromy = np.array(columns).T @ monodromy
    own = np.sort(np.abs(np.linalg.eigvals(monodromy)))
    found = np.sort(np.abs(floquet_multipliers(system, mode.q0, mode.period, params)))
    np.testing.assert_allclose(own[-2:], found[-2:], rtol=1e-3)
    assert mode.verification.max_multiplier == pytest.approx(own[-1], rel=1e-3)
    assert own[-1] > 1e6 and own[-2] > 1e3  # two unstable pairs


def test_the_segment_test_rejects_a_brake_point_moved_off_the_orbit(unstable):
    system, report, mode = unstable
    direction = np.random.default_rng(0).standard_normal(system.n)
    moved = 1e-6 * direction / np.linalg.norm(direction)

    def sample(times):
        q, p = mode.collocation_sample(times)
        q[np.asarray(times) == 0.0] += moved
        return q, p

    v = verify_segments(system, sample, mode.period, report.equilibrium, energy=mode.energy)
    assert not v.passed
    assert v.segment_defect > 1e-7 and v.polish_distance > 1e-7
    assert v.polished_defect <= SEGMENT_TOL  # the polish found the orbit nearby: the true one


def test_sample_is_the_verified_orbit_within_1e_8_at_any_time(unstable):
    """`Mode.sample` against this test's own DOP853 at 1e-13 from the nearest anchor (the
    polished segment state at or before t), at random times over more than a period; the
    anchors chain into one orbit through the brake point (q0, 0)."""
    system, _, mode = unstable
    n, K = system.n, mode.verification.segments
    anchors = mode.anchors
    assert anchors.shape == (2 * n, K) and mode.verification.decided_by == "segments"
    np.testing.assert_array_equal(anchors[:n, 0], mode.q0)
    assert np.max(np.abs(anchors[n:, 0])) < 1e-12  # at rest at the brake point
    flow, h = _flow(system, mode.params), mode.period / K
    scale = max(1.0, float(np.max(np.abs(anchors))))
    for k in range(K):
        end = flow(anchors[:, k], 0.0, h)
        assert np.max(np.abs(end - anchors[:, (k + 1) % K])) / scale < SEGMENT_TOL
    times = np.random.default_rng(2).uniform(0.0, 1.3 * mode.period, 40)
    q, p = mode.sample(times)
    worst = 0.0
    for t, qt, pt in zip(times, q, p, strict=True):
        k = int((t % mode.period) // h)
        x = flow(anchors[:, k], 0.0, t % mode.period - k * h)
        worst = max(worst, float(np.max(np.abs(np.r_[qt, pt] - x))))
    assert worst < 1e-8
    again = type(mode).from_dict(mode.to_dict(), system)  # the anchors are in the record
    np.testing.assert_array_equal(again.sample(times[:5])[0], q[:5])


def test_sample_of_a_closure_verified_mode_is_its_integration_from_rest(systems):
    """Without anchors, `Mode.sample` is the orbit integrated from (q0, 0): against this
    test's own DOP853 over the whole period, where the collocation polynomial between
    its knots is further off."""
    system = systems("double-pendulum-s1")
    mode = solve_mode(system, 1, 5.0)
    assert mode.verification.decided_by == "closure" and mode.anchors is None
    flow = _flow(system, mode.params)
    times = np.sort(np.random.default_rng(3).uniform(0.0, mode.period, 12))
    q, p = mode.sample(times)
    start = np.r_[mode.q0, np.zeros(system.n)]
    exact = np.array([flow(start, 0.0, t) for t in times])
    assert np.max(np.abs(np.c_[q, p] - exact)) < 1e-8
    cq, cp = mode.collocation_sample(times)
    assert np.max(np.abs(np.c_[cq, cp] - exact)) < 1e-5  # the polynomial: close, not exact


def test_the_collocation_knots_are_within_1e_8_of_the_polished_segments(unstable):
    """`Mode.collocation_sample` at the mesh points of the collocation (superconvergent, where the
    segment test reads it) against DOP853 from the nearest polished segment state. Between
    them the degree-6 polynomial is off by up to ~1e-6 on this orbit (its stage order
    is 7), which the test documents."""
    system, report, mode = unstable
    check = segment_check(
        system, mode.collocation_sample, mode.period, report.equilibrium, mode.energy
    )
    flow, K = _flow(system, system.param_vector()), check.polished.shape[1]
    h, stretch = mode.period / K, check.period / mode.period
    knots = np.linspace(0.0, mode.period, 2 * mode.mesh.intervals + 1)
    picked = np.random.default_rng(1).choice(knots.size, 24, replace=False)
    worst = {"knots": 0.0, "between": 0.0}
    for where, times in (("knots", knots[picked]), ("between", knots[picked] + 0.4 * knots[1])):
        for t in times:
            k = round(float(t) / h)
            x = flow(check.polished[:, k % K], k * h * stretch, t * stretch)
            q, p = mode.collocation_sample([t])
            worst[where] = max(worst[where], float(np.linalg.norm(np.r_[q[0], p[0]] - x)))
    assert worst["knots"] < 1e-8
    assert worst["between"] < 1e-5  # the collocation polynomial's own accuracy


def test_segments_agree_with_the_closure_on_a_stable_orbit(systems):
    system = systems("double-pendulum-a")
    report = analyze(system)
    mode = solve_mode(system, 1, 3.0)
    closure = mode.verification
    assert closure.decided_by == "closure" and closure.passed
    multipliers = np.abs(floquet_multipliers(system, mode.q0, mode.period))
    assert np.max(multipliers) < 1.0 + 1e-6  # stable: K = 4
    check = segment_check(
        system, mode.collocation_sample, mode.period, report.equilibrium, mode.energy
    )
    v = check.verification
    assert v.passed and v.segments == 4 and v.decided_by == "segments"
    assert v.closure_error <= CLOSURE_TOL  # the full-period closure of the polished orbit
    given = verify_segments(
        system,
        mode.collocation_sample,
        mode.period,
        report.equilibrium,
        segments=4,
        closure=closure,
    )
    assert given.closure_error == closure.closure_error and given.max_multiplier is None
    assert v.segment_defect < 1e-9 and v.polished_defect < 1e-10 and v.polish_distance < 1e-9
    assert v.rest_points == closure.rest_points == 2
    assert abs(v.energy_drift - closure.energy_drift) < 1e-9
    assert abs(v.symmetry_error - closure.symmetry_error) < 1e-9
    assert abs(v.potential_gap - closure.potential_gap) < 1e-9
    np.testing.assert_allclose(check.q0, mode.q0, atol=1e-9)
    np.testing.assert_allclose(check.q1, mode.q1, atol=1e-9)
    assert check.period == pytest.approx(mode.period, rel=1e-10)


def test_segments_of_a_rosenberg_mode_keep_its_mirror_symmetry(systems):
    system = systems("double-pendulum-s1")
    report = analyze(system)
    mode = solve_mode(system, 2, 2.0, rosenberg=True)
    check = segment_check(
        system,
        mode.collocation_sample,
        mode.period,
        report.equilibrium,
        mode.energy,
        kind="quarter",
    )
    assert check.verification.passed
    np.testing.assert_allclose(check.q1, 2 * report.equilibrium - check.q0, atol=1e-14)
    assert check.verification.equilibrium_error < 1e-9
    with pytest.raises(ValueError, match="power of 2"):
        segment_check(system, mode.collocation_sample, mode.period, report.equilibrium, segments=6)


def test_old_verification_records_load_and_decide_by_closure():
    old = {
        "closure_error": 2e-9,
        "energy_drift": 1e-12,
        "rest_points": 2,
        "potential_gap": 0.1,
        "symmetry_error": 0.2,
        "equilibrium_error": 0.3,
        "method": "cvodes",
        "rtol": 1e-12,
        "atol": 1e-12,
        "passed": True,
    }
    v = Verification.from_dict(old)
    assert v.decided_by == "closure" and v.segments == 0 and v.polish_distance is None
    assert v.passed
    failed = Verification.from_dict({**old, "closure_error": 1e-5})
    assert not failed.passed
    # the segment figures decide when the segments did: the closure is only reported
    decided = Verification.from_dict(
        {
            **old,
            "closure_error": 1e-5,
            "segments": 8,
            "segment_defect": 3e-10,
            "polished_defect": 2e-10,
            "polish_distance": 1e-10,
            "decided_by": "segments",
        }
    )
    assert decided.passed
    assert not Verification.from_dict({**decided.to_dict(), "polish_distance": 1e-7}).passed
    assert not Verification.from_dict({**decided.to_dict(), "polished_defect": None}).passed
