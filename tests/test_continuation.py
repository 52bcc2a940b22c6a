import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
from independent import dop853_shooting_determinant

import lsm_ocp
from lsm_ocp import ContinuationOptions, VerifyOptions, load_family, trace_family, verify_orbit
from lsm_ocp.continuation.state import ContinuationState
from lsm_ocp.numerics.calls import buffered


@pytest.fixture
def dp_s1_family(traced):
    family = traced("double-pendulum-s1", 1, 10.0, max_step=0.1)
    return family.system, family


def test_first_family_of_double_pendulum_s1(dp_s1_family):
    _, family = dp_s1_family
    assert family.stop_reason.startswith("reached energy_max")
    assert family.energies[-1] == 10.0
    assert np.all(np.diff(family.energies) > 0)
    assert np.max(np.diff(family.energies)) <= 0.1 + 1e-12
    assert all(m.verification.closure_error <= 1e-8 for m in family.modes)
    assert all(m.verification.rest_points == 2 for m in family.modes)
    assert family.brake_points.shape == (len(family), 2, 2)
    # Rosenberg system: every mode passes through qbar (independent integration)
    assert np.max(family.potential_gaps) <= 1e-8


def test_branch_point_near_7_76_matches_shooting(dp_s1_family):
    system, family = dp_s1_family
    assert len(family.branch_points) == 1
    energy = family.branch_points[0]
    assert energy == pytest.approx(shooting_root(family, energy), abs=1e-6)
    below, above = family.mode_at(energy - 0.005), family.mode_at(energy + 0.005)
    signs = [
        np.sign(dop853_shooting_determinant(system, m.q0, m.period / 2)) for m in (below, above)
    ]
    assert signs[0] == -signs[1]


def test_branch_point_between_modes_on_two_meshes_is_located(traced):
    """pendulum-5-paper family 2 at steps of 0.47 J: the branch point at 1.98 J falls
    between the last mode on 10 intervals and the first on 20, which was first solved on
    10 intervals: the determinant signs compare there."""
    family = traced("pendulum-5-paper", 2, 3.0, max_step=0.5)
    system = family.system
    assert len(family.branch_points) == 1
    energy = family.branch_points[0]
    # (the step schedule now refines the mesh after this bracket: the branch point is
    # located on finer meshes by the events' refinement, `data["locations"]`)
    (point,) = [p for p in family.special_points if p.kind is lsm_ocp.PointKind.BRANCH_POINT]
    assert [loc["mesh"] for loc in point.data["locations"]][-1] >= 20
    below, above = family.mode_at(energy - 0.005), family.mode_at(energy + 0.005)
    signs = [
        np.sign(dop853_shooting_determinant(system, m.q0, m.period / 2)) for m in (below, above)
    ]
    assert signs[0] == -signs[1]


def test_mode_at_re_solves_between_stored_modes(dp_s1_family):
    _, family = dp_s1_family
    mode = family.mode_at(3.333)
    assert mode.energy == 3.333 and mode.verified
    assert family.energies.min() < 3.333 < family.energies.max()


@pytest.mark.parametrize("name", ["double-pendulum-a", "coupled-masses-a"])
def test_isolated_modes_through_the_equilibrium(name):
    system = lsm_ocp.library.get(name)
    family = trace_family(system, 1, 9.0, max_step=0.25, progress=False)
    assert len(family.equilibrium_crossings) == 1
    energy = family.equilibrium_crossings[0]
    assert energy == pytest.approx(equilibrium_crossing_by_dop853(family, energy), abs=1e-7)
    # the independent integration of the mode at that energy touches qbar
    assert family.mode_at(energy).verification.potential_gap <= 1e-8
    # elsewhere the potential gap is positive (no Rosenberg manifold)
    assert np.all(family.potential_gaps[family.energies < energy - 0.5] > 0)


def test_rosenberg_family_with_the_quarter_period_problem():
    system = lsm_ocp.library.get("coupled-masses-s1")
    family = trace_family(system, 2, 5.0, rosenberg=True, max_step=0.25, progress=False)
    assert family.stop_reason.startswith("reached")
    assert all(m.kind == "quarter" and m.verified for m in family.modes)
    assert max(m.verification.equilibrium_error for m in family.modes) <= 1e-8


def test_rosenberg_family_refused_on_an_asymmetric_system():
    with pytest.raises(lsm_ocp.ModelError, match="not predicted"):
        trace_family(lsm_ocp.library.get("double-pendulum-a"), 1, 5.0, rosenberg=True)


def test_separatrix_of_the_simple_pendulum_is_the_stop_reason():
    """One link, no spring: the brake orbits end at 2 m g l = 7.848 J (the upright position)."""
    pendulum = lsm_ocp.library.n_link_pendulum(1, stiffness=0.0)
    family = trace_family(pendulum, 1, 10.0, max_step=0.5, progress=False)
    assert "separatrix" in family.stop_reason
    assert 7.5 < family.energies[-1] <= 7.848
    assert family.all_verified


def test_interrupted_trace_resumes_to_the_same_family(tmp_path):
    system = lsm_ocp.library.get("double-pendulum-a")
    complete = trace_family(system, 2, 4.0, max_step=0.2, progress=False)
    checkpoint = tmp_path / "family.jsonl"
    partial, resumed = _interrupted_and_resumed(system, 2, 4.0, 0.2, 8, checkpoint)
    assert partial.stop.kind is lsm_ocp.StopKind.INTERRUPTED and len(partial) == 8
    np.testing.assert_allclose(resumed.energies, complete.energies, atol=1e-10)
    np.testing.assert_allclose(resumed.brake_points, complete.brake_points, atol=1e-10)
    assert load_family(checkpoint).energies.size == complete.energies.size


def _interrupted_and_resumed(system, mode, energy_max, max_step, after, checkpoint):
    """(partial, resumed): a trace stopped by a real SIGINT once it holds `after` modes,
    checkpointed, and the same trace resumed from its checkpoint."""

    def interrupt(family):
        if len(family.modes) == after:
            os.kill(os.getpid(), signal.SIGINT)  # a real Ctrl-C, delivered right here

    options = {"max_step": max_step, "checkpoint": checkpoint}
    partial = trace_family(system, mode, energy_max, progress=interrupt, **options)
    resumed = trace_family(system, mode, energy_max, resume=checkpoint, progress=False, **options)
    return partial, resumed


def test_save_load_and_a_torn_last_line(tmp_path, dp_s1_family):
    _, family = dp_s1_family
    path = tmp_path / "f.jsonl"
    family.save(path)
    loaded = load_family(path)
    np.testing.assert_array_equal(loaded.brake_points, family.brake_points)
    assert loaded.branch_points == family.branch_points
    assert loaded.system.name == "double-pendulum-s1"
    assert not loaded.system.differences(family.system)
    header = json.loads(path.read_text().splitlines()[0])
    assert header["kind"] == "family" and "package_version" in header
    with open(path, "a") as stream:
        stream.write('{"mode": {"energy": 1')  # a write cut short by a kill
    assert len(load_family(path)) == len(family)


def test_cli_run_killed_midway_resumes_to_the_same_family(tmp_path):
    command = [
        sys.executable,
        "-m",
        "lsm_ocp",
        "family",
        "double-pendulum-s1",
        "--mode",
        "1",
        "--energy-max",
        "6",
        "--max-step",
        "0.1",
    ]
    reference = tmp_path / "reference.jsonl"
    subprocess.run([*command, "--out", str(reference)], check=True, capture_output=True)
    killed = tmp_path / "killed.jsonl"
    process = subprocess.Popen(
        [*command, "--out", str(killed)], stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        if killed.exists() and len(killed.read_text().splitlines()) > 40:
            break
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    partial = load_family(killed)
    assert 0 < len(partial) < len(load_family(reference))
    subprocess.run([*command, "--out", str(killed), "--resume"], check=True, capture_output=True)
    expected, resumed = load_family(reference), load_family(killed)
    np.testing.assert_allclose(resumed.energies, expected.energies, atol=1e-10)
    np.testing.assert_allclose(resumed.brake_points, expected.brake_points, atol=1e-10)


def test_fold_in_energy_is_passed_by_pseudo_arclength(traced):
    """pendulum-5 (K = 20 I) family 1 folds: E peaks near 45.86 J (at the largest energy of
    the brake orbits shot at fixed half periods, `fold_energy_by_shooting`) and the branch
    comes back down (to fold again near 30.9 J and rise past 46 J, where this trace
    stops). Two verified brake orbits of the family then share an energy below the first
    fold. (Natural steps are corrected by Newton only: IPOPT, tried there once, cost a
    minute on this family before the fold, which it cannot pass either.)"""
    family = traced("pendulum-5", 1, 46.0, max_step=1.0)  # shared with test_regressions
    system, energies = family.system, family.energies
    peak = int(np.argmax(np.diff(energies) < 0))  # the first turn
    assert family.folds[0] == pytest.approx(fold_energy_by_shooting(family, peak), abs=1e-5)
    assert 0 < peak < len(energies) - 3 and np.min(energies[peak:]) < energies[peak] - 1.0
    periods = family.periods
    rising = np.interp(44.0, energies[: peak + 1], periods[: peak + 1])
    trough = peak + int(np.argmin(energies[peak:]))  # the falling part: peak to trough
    falling = np.interp(44.0, energies[peak : trough + 1][::-1], periods[peak : trough + 1][::-1])
    assert abs(rising - falling) > 1e-3  # two different orbits of the family at 44 J
    assert family.all_verified
    # branch points (recorded in the order traced) on both sides of the fold: one rising,
    # one falling, found although under arclength, where the other sign changes are folds
    assert len([e for e in family.branch_points if 45.0 < e < family.folds[0]]) == 2
    found = family.branch_points[-1]  # the falling one
    falling_part = family.modes[peak : trough + 1]
    right = next(m for m in falling_part if m.energy < found)
    left = falling_part[falling_part.index(right) - 1]
    assert left.energy > found > right.energy
    signs = [
        np.sign(dop853_shooting_determinant(system, m.q0, m.period / 2)) for m in (left, right)
    ]
    assert signs[0] == -signs[1]


@pytest.mark.slow
@pytest.mark.parametrize("max_step", [1.0, 0.5])
def test_the_folded_family_is_followed_to_100_J_without_leaving_it(max_step):
    """pendulum-5 (K = 20 I) family 1 turns eight times in energy before it rises past
    100 J (about 4 min per trace). Its return branch once cut a sharp turn near 29 J onto
    family 1 itself (then down family 1 and through the linear limit onto its mirror
    image), and at max_step 0.5 stopped at the turn near 30.92 J: the family is now
    followed without leaving it. Checked by the orbits, not by earlier output: every
    mode verified by the independent integration; after its third turn the family never
    comes back onto its own rising part or its mirror image (the orbits family 1 has at
    the same energy) and never falls to the linear limit; it reaches 100 J (at max_step
    0.5 its last arclength step once overshot to 100.455 J, where 256 intervals no
    longer verified the orbit, and the trace stopped with 'verification failed')."""
    system = lsm_ocp.library.get("pendulum-5")
    family = trace_family(system, 1, 100.0, max_step=max_step, progress=False)
    assert family.stop.kind is lsm_ocp.StopKind.REACHED and family.energies[-1] >= 100.0
    assert family.all_verified
    energies = np.asarray(family.energies)
    turns = np.flatnonzero(np.diff(energies[:-1]) * np.diff(energies[1:]) < 0) + 1
    assert len(turns) >= 8
    fold = fold_energy_by_shooting(family, turns[0])
    assert energies[turns[0]] == pytest.approx(fold, abs=0.01)
    assert np.min(energies[turns[0] :]) > 1.0  # not back to the linear limit
    rising = slice(0, turns[0] + 1)
    brake = np.array([m.q0 for m in family.modes])
    for index in range(turns[2], len(family.modes)):
        if energies[index] > energies[turns[0]]:
            continue
        on_rising = np.array(
            [np.interp(energies[index], energies[rising], brake[rising, k]) for k in range(5)]
        )
        distance = min(np.linalg.norm(brake[index] - s * on_rising) for s in (1, -1))
        assert distance > 1e-2, f"back on family 1 at {energies[index]:.4f} J"


def test_a_large_step_does_not_jump_onto_the_neighbouring_branch():
    """pendulum-5 family 2 passes within 1e-3 in period of another branch near 2.5 J
    (which folds there, its determinant of the other sign): steps of 0.5 J used to land
    on it, reporting a branch point at 2.51 J and a family 2 % off in period from 3 J on.
    With the sign guard the large steps shrink there and follow the small steps' branch.
    (Steps of 0.05 J once zigzagged between two branches 6e-7 apart in period near 2.6 J:
    the tangent guard refuses a step across the tangents.)"""
    system = lsm_ocp.library.get("pendulum-5")
    large = trace_family(system, 2, 4.0, max_step=0.5, progress=False)
    small = trace_family(system, 2, 4.0, max_step=0.05, progress=False)
    assert large.branch_points == small.branch_points == []
    for energy in (2.0, 2.6, 3.0, 3.9):
        a, b = large.mode_at(energy), small.mode_at(energy)
        np.testing.assert_allclose(a.q0, b.q0, atol=1e-7)
        assert a.period == pytest.approx(b.period, rel=1e-7)
    # the orbit the small steps follow closes under an independent integration
    check = lsm_ocp.verify_orbit(system, b.q0, b.period, lsm_ocp.analyze(system).equilibrium)
    assert check.passed


def test_a_resumed_trace_repeats_the_steps_of_a_watched_family(tmp_path):
    """pendulum-5 family 3 to 4 J has watched steps (a Krein bubble at 2.84 J), whose
    sampling solves replace the Jacobian the next step starts from. Interrupted after 12
    modes and resumed, the trace takes the same steps as the uninterrupted one (it used
    to end with 29 modes instead of 30) and finds the same special points."""
    system = lsm_ocp.library.get("pendulum-5")
    complete = trace_family(system, 3, 4.0, max_step=0.5, progress=False)
    partial, resumed = _interrupted_and_resumed(system, 3, 4.0, 0.5, 12, tmp_path / "f.jsonl")
    assert partial.stop.kind is lsm_ocp.StopKind.INTERRUPTED and len(partial) == 12
    np.testing.assert_allclose(resumed.energies, complete.energies, atol=1e-10)
    np.testing.assert_allclose(resumed.brake_points, complete.brake_points, atol=1e-10)
    found = [(p.kind, round(p.energy, 9)) for p in resumed.special_points]
    assert found == [(p.kind, round(p.energy, 9)) for p in complete.special_points]
    assert len(found) == 2


def fold_energy_by_shooting(family, index, relative=1e-5):
    """The largest energy (J) of `family`'s brake orbits near its member `index` (at a
    turn in energy), as a function of the half period h: each orbit shot from rest at
    fixed h, Newton on p(h) = 0 in q0 from the member's q0 with d p(h) / d q0 from the
    variational equations (CVODES, `calls.variational_flow`, no collocation); the
    maximum of E(h) from a parabola through h0 (1 - relative, 1, 1 + relative), h0 the
    member's (or the last vertex while the vertex lies outside), and E shot once more at
    its vertex."""
    from lsm_ocp.numerics.calls import variational_flow

    system, start = family.system, family.modes[index]
    n, params = system.n, system.param_vector()
    flow = variational_flow(system, 1e-12)
    potential = lsm_ocp.analyze(system).equilibrium_energy

    def energy(half_period):
        q0 = np.array(start.q0, dtype=float)
        for _ in range(10):
            x0 = np.r_[q0, np.zeros(n), np.eye(2 * n).ravel(order="F")]
            y = flow(x0=x0, p=np.r_[half_period, params])[0]
            if np.max(np.abs(y[n : 2 * n])) < 1e-11:
                return float(system.V(q0, params)) - potential
            transfer = y[2 * n :].reshape(2 * n, 2 * n, order="F")
            q0 = q0 - np.linalg.solve(transfer[n:, :n], y[n : 2 * n])
        raise AssertionError(f"no brake orbit shot at h = {half_period} s")

    vertex, step = start.period / 2, relative * start.period / 2
    for _ in range(4):  # recentred on the vertex until it falls inside the three shots
        h0 = vertex
        low, middle, high = (energy(h0 + k * step) for k in (-1, 0, 1))
        assert high - 2 * middle + low < 0  # a maximum
        vertex = h0 - step * (high - low) / (2 * (high - 2 * middle + low))
        if abs(vertex - h0) < step:
            return energy(vertex)
    raise AssertionError(f"no maximum of E(h) found near h = {start.period / 2} s")


def equilibrium_crossing_by_dop853(family, near, width=0.02):
    """The energy (J) within `width` of `near` where `family`'s orbits (`Family.mode_at`,
    2 DoF) pass through qbar, by brentq to 1e-8 J on the signed distance of qbar from the
    orbit's path: cross(qdot, q - qbar) / |qdot| where q(t) comes closest to qbar, the
    orbit integrated from (q0, 0) over T/2 by scipy's DOP853 at rtol = atol = 1e-12."""
    system = family.system
    params, n = system.param_vector(), system.n
    qbar = lsm_ocp.analyze(system).equilibrium
    f = buffered(system, "f", system.f)  # the system's f through its CasADi buffer

    def field(_, x):
        return f(x, params)

    def signed_distance(energy):
        mode = family.mode_at(energy)
        motion = scipy.integrate.solve_ivp(
            field, (0.0, mode.period / 2), np.r_[mode.q0, np.zeros(n)], method="DOP853",
            rtol=1e-12, atol=1e-12, dense_output=True,
        ).sol  # fmt: skip
        times = np.linspace(0.0, mode.period / 2, 401)
        k = int(np.argmin(np.linalg.norm(motion(times)[:n] - qbar[:, None], axis=0)))
        closest = scipy.optimize.minimize_scalar(
            lambda t: np.linalg.norm(motion(t)[:n] - qbar),
            bounds=(times[max(k - 1, 0)], times[min(k + 1, times.size - 1)]),
            method="bounded", options={"xatol": 1e-12},
        ).x  # fmt: skip
        x = motion(closest)
        velocity, offset = field(0.0, x)[:n], x[:n] - qbar
        return float(velocity[0] * offset[1] - velocity[1] * offset[0]) / np.linalg.norm(velocity)

    return scipy.optimize.brentq(signed_distance, near - width, near + width, xtol=1e-8)


def shooting_root(family, near, width=0.01):
    """The energy (J) within `width` of `near` where `dop853_shooting_determinant` (scipy
    DOP853 on the variational equations) of `family`'s orbits (`Family.mode_at`) is zero,
    by brentq to 1e-8 J."""

    def determinant(energy):
        mode = family.mode_at(energy)
        return dop853_shooting_determinant(family.system, mode.q0, mode.period / 2)

    return scipy.optimize.brentq(determinant, near - width, near + width, xtol=1e-8)


# -- the typed state and the options as values ------------------------------------------------

OLD_FILE = Path(__file__).parent / "data" / "family-v0-interrupted.jsonl"  # lsm_ocp 0.2.0


def test_the_typed_state_round_trips_through_the_file_and_resumes_the_same_steps(tmp_path):
    system = lsm_ocp.library.get("double-pendulum-s1")
    complete = trace_family(system, 1, 1.0, max_step=0.1, progress=False)
    checkpoint = tmp_path / "family.jsonl"
    partial, resumed = _interrupted_and_resumed(system, 1, 1.0, 0.1, 6, checkpoint)
    assert len(partial) == 6 and isinstance(partial.state, ContinuationState)
    stored = json.loads(checkpoint.read_text().splitlines()[-1])["update"]["state"]
    assert stored["version"] == 1 and ContinuationState.from_dict(stored) == resumed.state
    assert ContinuationState.from_dict(partial.state.to_dict()) == partial.state
    np.testing.assert_allclose(resumed.energies, complete.energies, atol=1e-10)
    np.testing.assert_allclose(resumed.brake_points, complete.brake_points, atol=1e-10)
    assert resumed.options == complete.options


def test_a_family_file_of_today_s_format_loads_and_resumes(tmp_path):
    """A file written before options and the versioned state (no options in its header,
    the state a dict) reads with the default options and resumes as an uninterrupted
    trace."""
    old = load_family(OLD_FILE)
    assert "options" not in json.loads(OLD_FILE.read_text().splitlines()[0])["header"]
    assert old.options == ContinuationOptions(max_step=0.1).resolved(1.0)
    assert old.state.chunk == 1 and old.state.signs == (-1, -1, -1, -1) and len(old) == 4
    copy = tmp_path / "old.jsonl"
    shutil.copy(OLD_FILE, copy)
    system = old.system
    resumed = trace_family(system, 1, 1.0, checkpoint=copy, resume=copy, progress=False)
    complete = trace_family(system, 1, 1.0, max_step=0.1, progress=False)
    np.testing.assert_allclose(resumed.energies, complete.energies, atol=1e-10)
    np.testing.assert_allclose(resumed.brake_points, complete.brake_points, atol=1e-10)
    assert load_family(copy).options == complete.options


def test_options_round_trip_and_a_resume_with_other_options_is_refused(tmp_path):
    options = ContinuationOptions(chunk_max=4, verify=VerifyOptions(closure_tol=1e-9))
    assert ContinuationOptions.from_dict(json.loads(json.dumps(options.to_dict()))) == options
    with pytest.raises(ValueError, match="unknown continuation options"):
        ContinuationOptions.from_dict({**options.to_dict(), "chunk_size": 3})
    copy = tmp_path / "old.jsonl"
    shutil.copy(OLD_FILE, copy)
    system = load_family(OLD_FILE).system
    with pytest.raises(lsm_ocp.FileError, match=r"chunk_max 4 instead of 32.*closure_tol 1e-09"):
        trace_family(system, 1, 1.0, resume=copy, options=options, progress=False)
    with pytest.raises(lsm_ocp.FileError, match=r"max_step 0\.2 instead of 0\.1"):
        trace_family(system, 1, 1.0, resume=copy, max_step=0.2, progress=False)
    family = trace_family(system, 1, 0.05, options=options, progress=False)
    family.save(tmp_path / "new.jsonl")
    assert load_family(tmp_path / "new.jsonl").options == family.options
    assert family.options == options.resolved(0.05) and family.max_step == 0.05 / 25


def test_options_of_version_2_read_with_the_default_location_budget():
    """Version 2 stored locate_budget in wall seconds per trace: no count of solves
    follows, so such options read with the default budget (solves per step), and the
    rest as stored."""
    stored = {**ContinuationOptions(chunk_max=4).to_dict(), "version": 2, "locate_budget": 30.0}
    options = ContinuationOptions.from_dict(stored)
    assert options == ContinuationOptions(chunk_max=4)
    assert options.locate_budget == ContinuationOptions.locate_budget == 200
    assert options.to_dict()["version"] == 3


def test_a_detector_may_change_only_its_own_fields_of_the_state():
    state = ContinuationState(0.1, lsm_ocp.Mesh())
    assert state.with_detected({"signs": (1, -1)}).signs == (1, -1)
    with pytest.raises(ValueError, match="may not change the continuation's"):
        state.with_detected({"mesh": lsm_ocp.Mesh(intervals=20)})
    with pytest.raises(ValueError, match="version 2"):
        ContinuationState.from_dict({**state.to_dict(), "version": 2})


def _traced_with(closure_tol):
    system = lsm_ocp.library.get("double-pendulum-s1")
    options = ContinuationOptions(verify=VerifyOptions(closure_tol=closure_tol))
    return system, trace_family(system, 1, 1.0, max_step=0.25, options=options, progress=False)


def test_the_modes_of_a_trace_are_judged_by_its_closure_tolerance():
    _, family = _traced_with(1e-6)
    assert family.energies.max() == 1.0 and family.all_verified
    assert {m.verification.closure_tol for m in family.modes} == {1e-6}
    assert family.mode_at(0.5).verification.closure_tol == 1e-6  # re-solved by its options
    loose = replace(family.modes[-1].verification, closure_error=1e-7)
    assert loose.passed and not replace(loose, closure_tol=1e-8).passed


def test_a_tighter_closure_tolerance_makes_the_refinement_ladder_work_harder():
    system, tight = _traced_with(1e-10)
    _, default = _traced_with(1e-8)
    assert tight.energies.max() == 1.0 and tight.all_verified
    assert {m.verification.closure_tol for m in tight.modes} == {1e-10}
    finest = max(m.mesh.intervals for m in default.modes)
    assert max(m.mesh.intervals for m in tight.modes) > finest  # refined where 1e-8 was not
    for mode in tight.modes:  # an independent integrator at tight tolerances
        check = verify_orbit(
            system, mode.q0, mode.period, mode.equilibrium, mode.params, 1e-13, 1e-13, "dop853"
        )
        assert check.closure_error <= 1e-10, mode.energy


def test_old_verification_records_load_with_the_default_tolerances():
    family = load_family(OLD_FILE)
    records = [json.loads(line) for line in OLD_FILE.read_text().splitlines()[1:] if line]
    stored = [r["mode"]["verification"] for r in records if "mode" in r]
    assert stored and all("closure_tol" not in v for v in stored)
    assert len(family) == len(stored)
    for mode, record in zip(family.modes, stored, strict=True):
        assert mode.verification.closure_tol == VerifyOptions().closure_tol
        assert mode.verification.segment_tol == VerifyOptions().segment_tol
        assert mode.verified == record["passed"]
