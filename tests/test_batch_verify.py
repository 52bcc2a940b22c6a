"""Verification in batches (`verify.verify_orbits`) and the trace verifying in chunks.

The batched path must give the one-orbit path's verdicts and rest points, and closures
of the same orbits; one bad orbit must fail however many good ones share its batch; a
trace verifying its candidates in chunks must be the trace verifying each alone, and
its checkpoint must hold verified modes only, also across an interrupt.
"""

import os
import signal

import numpy as np
import pytest

from lsm_ocp import ContinuationOptions, StopKind, load_family, trace_family
from lsm_ocp.orbit.verify import CLOSURE_TOL, verify_orbit, verify_orbits

FAMILIES = [("double-pendulum-s1", 1, 10.0, 0.1), ("pendulum-5-paper", 1, 10.0, 0.5)]
CLOSURE_FLOOR = 3e-11  # the batch's own integration error (rtol = atol = 1e-12 / sqrt(K))


def brake_orbits(family):
    """(q0s (K, n), periods (K,)) of a family's modes."""
    return np.array([m.q0 for m in family.modes]), np.array([m.period for m in family.modes])


@pytest.fixture
def dp_family(traced):
    return traced("double-pendulum-s1", 1, 10.0, max_step=0.1)


@pytest.mark.parametrize(("name", "mode", "energy_max", "max_step"), FAMILIES)
def test_batched_path_agrees_with_the_one_orbit_path(traced, name, mode, energy_max, max_step):
    """Same rest points and verdicts as `verify_orbit`; closures within a factor 2 (or
    CLOSURE_FLOOR) of `verify_orbit` at 1e-14, where its own integration error is below
    the closures (at its default 1e-12 it is up to 2.6e-10 on the double pendulum, 40x
    some closures); energy drifts (the integration's own error) no larger than its."""
    family = traced(name, mode, energy_max, max_step=max_step)
    system = family.system
    q0s, periods = brake_orbits(family)
    qbar = family.equilibrium
    batched = verify_orbits(system, q0s, periods, qbar)
    orbits = list(zip(q0s, periods, strict=True))
    alone = [verify_orbit(system, q0, T, qbar) for q0, T in orbits]
    tight = [verify_orbit(system, q0, T, qbar, None, 1e-14, 1e-14) for q0, T in orbits]
    assert [v.rest_points for v in batched] == [v.rest_points for v in alone]
    assert [v.passed for v in batched] == [v.passed for v in alone]
    assert sum(v.batch > 1 for v in batched) >= 0.9 * len(batched)  # most not re-run alone
    closure, reference = (np.array([v.closure_error for v in c]) for c in (batched, tight))
    within = (closure <= 2 * reference) & (reference <= 2 * closure)
    assert np.all(within | (np.abs(closure - reference) <= CLOSURE_FLOOR))
    drift, drift_alone = (np.array([v.energy_drift for v in c]) for c in (batched, alone))
    assert np.all(drift <= 1.1 * drift_alone + 1e-12)
    for key in ("symmetry_error", "equilibrium_error", "potential_gap"):
        values, expected = (np.array([getattr(v, key) for v in c]) for c in (batched, tight))
        np.testing.assert_allclose(values, expected, rtol=0.5, atol=1e-10)


def test_one_bad_orbit_in_a_batch_fails_while_the_others_pass(systems, dp_family):
    """A brake point moved 1e-6 off its orbit among 15 good ones: its closure is its
    own (verified again alone), the others pass in the batch of 16."""
    system = systems("double-pendulum-s1")
    q0s, periods = (a[40:56].copy() for a in brake_orbits(dp_family))
    q0s[5, 0] += 1e-6
    checks = verify_orbits(system, q0s, periods, dp_family.equilibrium)
    bad = checks[5]
    assert not bad.passed and bad.closure_error > 100 * CLOSURE_TOL and bad.batch == 1
    expected = verify_orbit(system, q0s[5], periods[5], dp_family.equilibrium)
    assert bad.closure_error == expected.closure_error
    others = checks[:5] + checks[6:]
    assert all(v.passed and v.batch == 16 for v in others)
    assert max(v.closure_error for v in others) < 1e-9
    together = verify_orbits(system, q0s, periods, dp_family.equilibrium, alone=False)
    assert together[5] is None and all(v is not None for v in together[:5] + together[6:])


def assert_same_trace(family, reference):
    assert family.stop.kind is reference.stop.kind
    np.testing.assert_allclose(family.energies, reference.energies, rtol=0, atol=1e-10)
    np.testing.assert_allclose(family.brake_points, reference.brake_points, rtol=0, atol=1e-9)
    assert [m.mesh for m in family.modes] == [m.mesh for m in reference.modes]
    assert [p.kind for p in family.special_points] == [p.kind for p in reference.special_points]
    np.testing.assert_allclose(
        [p.energy for p in family.special_points],
        [p.energy for p in reference.special_points],
        rtol=0,
        atol=1e-9,
    )
    assert family.all_verified


@pytest.mark.parametrize(
    ("name", "mode", "energy_max", "max_step"),
    # pendulum-5 family 2 to 3 J: a branch point at 1.983 J and a mode at 2.3 J that
    # fails on 10 intervals, in the middle of a chunk (the trace rewinds to it)
    [("double-pendulum-s1", 1, 10.0, 0.1), ("pendulum-5-paper", 2, 3.0, 0.05)],
)
def test_a_chunked_trace_is_the_trace_verifying_each_mode_alone(
    systems, traced, name, mode, energy_max, max_step
):
    system = systems(name)
    chunked = traced(name, mode, energy_max, max_step=max_step)
    one = ContinuationOptions(chunk_max=1)
    alone = trace_family(system, mode, energy_max, max_step=max_step, progress=False, options=one)
    assert_same_trace(chunked, alone)
    assert all(m.verification.batch == 1 for m in alone.modes)
    assert sum(m.verification.batch > 1 for m in chunked.modes) >= 0.8 * len(chunked)
    if name == "pendulum-5-paper":
        assert len({m.mesh.intervals for m in chunked.modes}) > 1


def test_the_checkpoint_holds_verified_modes_only_and_an_interrupt_keeps_them(systems, tmp_path):
    """Every time the trace reports, its checkpoint holds exactly the reported modes, all
    verified. A SIGINT sent while the 7th mode is reported (in the middle of a chunk)
    ends the trace with 7 modes, all in the file, and the resumed trace is the
    uninterrupted one."""
    system = systems("double-pendulum-s1")
    path = tmp_path / "family.jsonl"
    seen = []

    def watch(family):
        saved = load_family(path)
        assert len(saved) == len(family) and saved.all_verified
        seen.append(len(family))
        if len(family) == 7:
            os.kill(os.getpid(), signal.SIGINT)

    partial = trace_family(system, 1, 3.0, max_step=0.1, checkpoint=path, progress=watch)
    assert partial.stop.kind is StopKind.INTERRUPTED and len(partial) == 7
    assert seen == list(range(1, 8))
    assert len(load_family(path)) == 7
    resumed = trace_family(system, 1, 3.0, checkpoint=path, resume=path, progress=False)
    assert_same_trace(resumed, trace_family(system, 1, 3.0, max_step=0.1, progress=False))
