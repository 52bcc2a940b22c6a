"""Continuation in a parameter at fixed energy (`lsm_ocp.trace_parameter`).

Truths from outside the code under test: at parameter values written here, each orbit
is compared with a shooting solve by scipy's DOP853 on the system's own equations
(`independent.dop853_brake_orbit`, the equilibrium found by scipy's root on grad V),
and with `trace_family` of the system at that value."""

from __future__ import annotations

import json
import os
import shutil
import signal

import casadi as cs
import numpy as np
import pytest
from independent import dop853_brake_orbit, dop853_shooting_determinant, dop853_transfer
from scipy.optimize import fsolve, minimize_scalar, root

import lsm_ocp
from lsm_ocp import ContinuationOptions, ParameterFamily, PointKind, interrupts
from lsm_ocp.continuation.parameter_family import ParameterStopKind

ENERGY = 2.0  # J above the equilibrium


@pytest.fixture(scope="module")
def pendulum():
    return lsm_ocp.library.get("double-pendulum-s1")


@pytest.fixture(scope="module")
def stiffer(pendulum):
    """Mode 1 at 2 J as the stiffness goes from 10 to 12 N m/rad in steps of at most 1."""
    return lsm_ocp.trace_parameter(
        pendulum, 1, ENERGY, "stiffness", 12.0, max_step=1.0, progress=False
    )


def _equilibrium(system):
    """qbar of `system` by scipy's root on grad V from q = 0 (not lsm_ocp's analysis)."""
    params = system.param_vector()

    def gradient(q):
        return np.array(system.V_gradient(q, params)).ravel()

    found = root(gradient, np.zeros(system.n), tol=1e-13)
    assert np.max(np.abs(gradient(found.x))) < 1e-12
    return found.x


def _at(family: ParameterFamily, value: float):
    index = int(np.flatnonzero(family.parameter_values == value)[0])
    return family.modes[index]


def _check_against_shooting(system, mode):
    """The brake points of `mode` against the DOP853 shooting solve at its energy."""
    qbar = _equilibrium(system)
    assert np.allclose(mode.equilibrium, qbar, atol=1e-10)
    q0, q1, half = dop853_brake_orbit(system, mode.q0, mode.period / 2, ENERGY, qbar)
    assert np.max(np.abs(mode.q0 - q0)) < 1e-8
    assert np.max(np.abs(mode.q1 - q1)) < 1e-8
    assert abs(mode.period / 2 - half) < 1e-8


def test_orbits_along_the_stiffness_match_shooting_and_families(pendulum, stiffer):
    assert stiffer.stop.kind is ParameterStopKind.REACHED
    assert stiffer.parameter_values[0] == 10.0 and stiffer.parameter_values[-1] == 12.0
    assert np.all(np.diff(stiffer.parameter_values) > 0)
    assert np.all(np.diff(stiffer.parameter_values) <= 1.0 + 1e-12)
    assert stiffer.all_verified and len(stiffer) >= 3
    for k in (11.0, 12.0):
        system = pendulum.with_params(stiffness=k)
        mode = _at(stiffer, k)
        assert np.allclose(mode.params, system.param_vector())
        _check_against_shooting(system, mode)
        family = lsm_ocp.trace_family(system, 1, ENERGY, max_step=0.25, progress=False)
        traced = family.modes[-1]
        assert traced.energy == ENERGY
        assert np.max(np.abs(traced.q0 - mode.q0)) < 1e-8
        assert np.max(np.abs(traced.q1 - mode.q1)) < 1e-8


def test_multipliers_and_stability_of_every_orbit(stiffer):
    multipliers = stiffer.multipliers
    assert multipliers.shape == (len(stiffer), 4)
    assert np.all(np.isfinite(multipliers))
    assert stiffer.stable.shape == (len(stiffer),)
    # a conservative system: the multipliers come in pairs (mu, 1/mu)
    for row in multipliers:
        assert np.allclose(np.sort_complex(row), np.sort_complex(1 / row), atol=1e-6)


def test_a_moving_equilibrium_keeps_the_energy_above_it(pendulum):
    """rest_angle moves qbar: the energy is re-measured above V(qbar) at each value."""
    family = lsm_ocp.trace_parameter(
        pendulum, 1, ENERGY, "rest_angle", 0.2, max_step=0.1, progress=False
    )
    assert family.stop.kind is ParameterStopKind.REACHED and family.all_verified
    system = pendulum.with_params(rest_angle=0.2)
    mode = _at(family, 0.2)
    assert np.linalg.norm(mode.equilibrium) > 0.05  # it moved
    _check_against_shooting(system, mode)


def test_stop_below_the_start(pendulum):
    family = lsm_ocp.trace_parameter(
        pendulum, 1, ENERGY, "stiffness", 8.0, max_step=1.0, progress=False
    )
    assert family.stop.kind is ParameterStopKind.REACHED
    assert family.parameter_values[-1] == 8.0
    assert np.all(np.diff(family.parameter_values) < 0)
    assert family.all_verified
    _check_against_shooting(pendulum.with_params(stiffness=8.0), _at(family, 8.0))


def test_the_branch_point_of_family_1_at_k_10_is_found_in_the_stiffness(pendulum, traced):
    """At the energy of family 1's branch point at k = 10 (`trace_family`), the branch
    point along the stiffness is at k = 10, to 1e-6, from either side, the same on the
    finer mesh and confirmed by the CVODES shooting determinant; the DOP853 shooting
    determinant has opposite signs 1e-3 on either side of it."""
    energy = traced("double-pendulum-s1", 1, 9.0, max_step=0.1).branch_points[0]
    for first, last, step in ((9.8, 10.2, 0.1), (10.3, 9.7, 0.25)):
        nominal = pendulum.with_params(stiffness=first)
        family = lsm_ocp.trace_parameter(
            nominal, 1, energy, "stiffness", last, max_step=step, progress=False
        )
        assert family.stop.kind is ParameterStopKind.REACHED and family.all_verified
        points = family.special_points
        assert [p.kind for p in points] == [PointKind.BRANCH_POINT]
        assert abs(points[0].value - 10.0) < 1e-6
        low, high = points[0].data["bracket"]
        assert high - low <= 1e-6
        # settled on the mesh of twice the intervals, seen by the CVODES determinant
        assert points[0].data["settled"] and points[0].data["confirmed"]
    guess = family.modes[int(np.argmin(np.abs(family.parameter_values - 10.0)))]
    signs = []
    for k in (points[0].value - 1e-3, points[0].value + 1e-3):
        system = pendulum.with_params(stiffness=k)
        qbar = _equilibrium(system)
        q0, _, half = dop853_brake_orbit(system, guess.q0, guess.period / 2, energy, qbar)
        assert np.max(np.abs(q0 - guess.q0)) < 1e-2  # the same branch
        signs.append(np.sign(dop853_shooting_determinant(system, q0, half)))
    assert signs[0] == -signs[1]


def test_save_and_load_keep_the_model_and_every_mode(stiffer, tmp_path):
    path = tmp_path / "k.jsonl"
    stiffer.save(path)
    loaded = lsm_ocp.load_parameter_family(path)
    assert loaded.parameter == "stiffness" and loaded.stop == stiffer.stop
    assert np.array_equal(loaded.parameter_values, stiffer.parameter_values)
    assert np.array_equal(loaded.brake_points, stiffer.brake_points)
    assert np.array_equal(loaded.multipliers, stiffer.multipliers)
    assert loaded.system.differences(stiffer.system) == []
    assert loaded.special_points == stiffer.special_points
    last = loaded.modes[-1]
    assert last.system.params["stiffness"] == 12.0 and last.verified
    with pytest.raises(lsm_ocp.FileError, match="holds 3 modes; refusing to overwrite"):
        stiffer.save(path)


@pytest.mark.parametrize(
    ("name", "arguments", "error", "message"),
    [
        ("double-pendulum-s1", {"parameter": "stiff"}, ValueError, "parameter 'stiff' is not a"),
        (
            "double-pendulum-s1",
            {"parameter": "stiffness[2]"},
            ValueError,
            "stiffness is a scalar parameter",
        ),
        (
            "pendulum-5",
            {"parameter": "stiffness[6]"},
            ValueError,
            r"stiffness has entries stiffness\[1\] .. stiffness\[5\]",
        ),
        ("double-pendulum-s1", {"stop": 10.0}, ValueError, "stop = 10 is the start value"),
        ("double-pendulum-s1", {"stop": float("nan")}, ValueError, "stop must be a finite"),
        ("double-pendulum-s1", {"energy": 0.0}, ValueError, "energy"),
        ("double-pendulum-s1", {"energy": -1.0}, ValueError, "energy"),
        ("double-pendulum-s1", {"max_step": 0.0}, ValueError, "max_step"),
        ("double-pendulum-s1", {"max_step": 1e-6}, ValueError, "give max_step >= 2e-05"),
        ("double-pendulum-s1", {"mode": 3}, ValueError, "mode"),
    ],
)
def test_bad_requests_are_refused_naming_the_argument(name, arguments, error, message):
    system = lsm_ocp.library.get(name)
    request = {"mode": 1, "energy": ENERGY, "parameter": "stiffness", "stop": 12.0}
    with pytest.raises(error, match=message):
        lsm_ocp.trace_parameter(system, **{**request, **arguments}, progress=False)


def test_a_start_of_another_system_is_refused(pendulum, stiffer):
    with pytest.raises(ValueError, match=r"start cannot begin .* parameter values"):
        lsm_ocp.trace_parameter(
            pendulum, 1, ENERGY, "stiffness", 8.0, start=stiffer.modes[-1], progress=False
        )


def test_the_vary_command_writes_the_file_and_the_figure(tmp_path, capsys):
    from lsm_ocp.cli import main

    out, figure = tmp_path / "k.jsonl", tmp_path / "k.png"
    argv = ["vary", "double-pendulum-s1", "--mode", "1", "--energy", "2", "--param"]
    request = [*argv, "stiffness", "--to", "12", "--max-step", "1"]
    code = main([*request, "--out", str(out), "--plot", str(figure)])
    assert code == 0, capsys.readouterr().err
    assert "reached stiffness = 12" in capsys.readouterr().out
    loaded = lsm_ocp.load_parameter_family(out)
    assert loaded.parameter_values.tolist() == [10.0, 11.0, 12.0] and figure.stat().st_size
    # the outputs are checked before any work, the argument named
    again = main([*argv, "stiffness", "--to", "12", "--out", str(out)])
    assert again == 2 and "holds 3 modes" in capsys.readouterr().err
    bad = main([*request, "--out", str(tmp_path / "x.jsonl"), "--plot", str(tmp_path / "x.txt")])
    assert bad == 2 and "--plot" in capsys.readouterr().err
    assert not (tmp_path / "x.jsonl").exists()
    missing = main([*argv[:-1], "--to", "12", "--out", str(tmp_path / "y.jsonl")])
    assert missing == 2 and "give the parameter to vary as --param NAME" in capsys.readouterr().err


def _duffing():
    """A Duffing oscillator whose V is NaN for c < 0 (a model analyze refuses there)."""
    q, c = cs.SX.sym("q", 1), cs.SX.sym("c")
    V = 0.5 * q[0] ** 2 + 0.25 * q[0] ** 4 + 0.1 * c * q[0] ** 2
    V += cs.if_else(c < 0, cs.SX(np.nan), cs.SX(0.0))
    return lsm_ocp.MechanicalSystem(q, cs.SX.eye(1), V, params={"c": (c, 1.0)}, name="duffing")


def test_a_model_refused_past_a_value_stops_there():
    """V is NaN for c < 0 (a model analyze refuses): the continuation from c = 1 towards
    -1 ends at c = 0, MODEL_REFUSED, naming the parameter and analyze's reason."""
    system = _duffing()
    family = lsm_ocp.trace_parameter(system, 1, 0.5, "c", -1.0, max_step=0.5, progress=False)
    assert family.stop.kind is ParameterStopKind.MODEL_REFUSED
    assert family.parameter_values[-1] == 0.0 and family.all_verified
    assert "the model is refused at c = -" in family.stop.message
    # the orbit at c = 0 is the Duffing oscillator's: E = 0.5 = q0^2 / 2 + q0^4 / 4
    assert abs(family.modes[-1].q0[0] - np.sqrt(np.sqrt(3.0) - 1.0)) < 1e-9


def _fold_of_shooting(pendulum, guess, first_coordinate, sign):
    """The largest (`sign` 1) or smallest (-1) stiffness k at 2 J along the brake
    orbits with q0[0] in `first_coordinate` (a bracket), each solved for (q0[1], T/2,
    k) by DOP853 shooting (scipy's fsolve on p(T/2) = 0 and V(q0) - V(0) = E): the
    fold's k by scipy's bounded scalar search, not lsm_ocp's continuation."""
    state = {"x": np.asarray(guess, dtype=float)}

    def residual(x, c):
        system = pendulum.with_params(stiffness=x[2])
        params, q0 = system.param_vector(), np.array([c, x[0]])
        end, _ = dop853_transfer(system, np.r_[q0, 0.0, 0.0], x[1])
        potential = float(system.V(q0, params)) - float(system.V(np.zeros(2), params))
        return [end[2], end[3], potential - ENERGY]

    def minus_k(c):
        state["x"] = fsolve(residual, state["x"], args=(c,), xtol=1e-13)
        return -sign * state["x"][2]

    found = minimize_scalar(minus_k, bounds=first_coordinate, method="bounded")
    return -sign * found.fun


FOLD_COPIES = (20, 50)  # orbits: natural steps halving before the fold; arclength past it


def _orbits_in(path) -> int:
    """The mode records in the file at `path` (0 where there is none yet)."""
    if not path.exists():
        return 0
    return sum('"mode"' in line for line in path.read_text().splitlines()[1:])


@pytest.fixture(scope="module")
def folding(pendulum, tmp_path_factory):
    """(family, copies): mode 1 at 2 J from k = 10 to 5 (past two folds), checkpointed,
    and copies of its checkpoint as a kill would have left it once it held each of
    FOLD_COPIES orbits (taken when the trace asks whether to stop, after each step)."""
    folder = tmp_path_factory.mktemp("folding")
    path, copies = folder / "k.jsonl", {}

    def copy_when_due():
        held = _orbits_in(path)
        if held in FOLD_COPIES and held not in copies:
            copies[held] = folder / f"killed-{held}.jsonl"
            shutil.copy(path, copies[held])
        return False  # never asked to stop

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(interrupts, "requested", copy_when_due)
        family = lsm_ocp.trace_parameter(
            pendulum, 1, ENERGY, "stiffness", 5.0, max_step=1.0, checkpoint=path, progress=False
        )
    return family, copies


def test_the_folds_in_the_stiffness_are_passed_by_arclength(pendulum, folding):
    """At 2 J, mode 1 folds back at k = 5.8595 and again at k = 7.4005 (near the 1:3
    resonance): natural steps stop at the first fold, pseudo-arclength in (w, k) passes
    both and reaches k = 5, where the orbit is family 1's of the system at k = 5 (its
    brake points in the other order) and the DOP853 shooting solve's. Each fold is the
    smallest or largest k of the brake orbits solved by DOP853 shooting with k free, to
    1e-6; across the first the DOP853 shooting determinant of the fixed-(E, k) problem
    changes sign, across the second it does not (it vanishes twice: a branch point
    next to the fold, in the same step)."""
    family = folding[0]
    assert family.stop.kind is ParameterStopKind.REACHED and family.all_verified
    assert [p.kind for p in family.special_points] == [PointKind.FOLD] * 2
    first, second = family.special_points
    signs = []
    for index in (first.index - 1, first.index):
        mode = family.modes[index]
        system = pendulum.with_params(stiffness=family.parameter_values[index])
        q0, _, half = dop853_brake_orbit(system, mode.q0, mode.period / 2, ENERGY, np.zeros(2))
        signs.append(np.sign(dop853_shooting_determinant(system, q0, half)))
    assert signs[0] == -signs[1] and not first.data["branch_point_in_step"]
    assert second.data["branch_point_in_step"]
    for point, bracket, sign in ((first, (0.52, 0.532), -1), (second, (-0.26, -0.24), 1)):
        mode = family.modes[point.index]
        guess = [mode.q0[1], mode.period / 2, point.value]
        assert abs(point.value - _fold_of_shooting(pendulum, guess, bracket, sign)) < 1e-6
    system = pendulum.with_params(stiffness=5.0)
    last = family.modes[-1]
    _check_against_shooting(system, last)
    traced = lsm_ocp.trace_family(system, 1, ENERGY, max_step=0.25, progress=False).modes[-1]
    assert np.max(np.abs(traced.q0 - last.q1)) < 1e-8
    assert np.max(np.abs(traced.q1 - last.q0)) < 1e-8


def test_an_interrupt_keeps_the_orbits_so_far(pendulum, monkeypatch):
    from lsm_ocp import interrupts

    start = lsm_ocp.solve_mode(pendulum, 1, ENERGY, progress=False)
    asked = iter([False, False, True])  # asked to stop after the second step
    monkeypatch.setattr(interrupts, "requested", lambda: next(asked, True))
    family = lsm_ocp.trace_parameter(
        pendulum, 1, ENERGY, "stiffness", 14.0, start=start, max_step=1.0, progress=False
    )
    assert family.stop.kind is ParameterStopKind.INTERRUPTED
    assert family.parameter_values.tolist() == [10.0, 11.0, 12.0] and family.all_verified


def test_a_checkpoint_is_written_and_not_replaced_without_overwrite(pendulum, tmp_path):
    path = tmp_path / "k.jsonl"
    family = lsm_ocp.trace_parameter(
        pendulum, 1, ENERGY, "stiffness", 12.0, max_step=1.0, checkpoint=path, progress=False
    )
    saved = lsm_ocp.load_parameter_family(path)
    assert saved.stop == family.stop and len(saved) == len(family) == 3
    with pytest.raises(lsm_ocp.FileError, match="holds 3 modes"):
        lsm_ocp.trace_parameter(pendulum, 1, ENERGY, "stiffness", 8.0, checkpoint=path)
    with pytest.raises(lsm_ocp.FileError, match=r"checkpoint .* is a folder"):
        lsm_ocp.trace_parameter(pendulum, 1, ENERGY, "stiffness", 8.0, checkpoint=tmp_path)


# -- resume -------------------------------------------------------------------------------


def _assert_same_continuation(family, reference):
    """The same orbits and special points to the last digit, and the same stop."""
    assert family.stop == reference.stop
    assert np.array_equal(family.parameter_values, reference.parameter_values)
    assert np.array_equal(family.brake_points, reference.brake_points)
    assert np.array_equal(family.periods, reference.periods)
    assert np.array_equal(family.multipliers, reference.multipliers)
    assert _points(family) == _points(reference)


def _points(family):
    return [
        (p.kind, p.value, p.index, json.dumps(p.data, sort_keys=True))
        for p in family.special_points
    ]


@pytest.mark.parametrize("orbits", FOLD_COPIES)
def test_a_killed_continuation_through_folds_resumes_to_the_uninterrupted_one(
    pendulum, folding, orbits
):
    """The checkpoint a kill leaves (its stop "running"), natural steps halving before
    the first fold or arclength steps past it: resumed, the same 2 folds and orbits."""
    family, copies = folding
    path = copies[orbits]
    killed = lsm_ocp.load_parameter_family(path)
    assert len(killed) == orbits and not killed.stop.ended
    assert (killed.state.ds is None) == (orbits == FOLD_COPIES[0])  # arclength past the fold
    resumed = lsm_ocp.trace_parameter(
        pendulum, 1, ENERGY, "stiffness", 5.0, checkpoint=path, resume=path, progress=False
    )
    _assert_same_continuation(resumed, family)
    _assert_same_continuation(lsm_ocp.load_parameter_family(path), family)


@pytest.fixture(scope="module")
def branching(pendulum):
    """(system, request, start, family): mode 1 at 7.758 J from k = 9.8 to 10.2 in steps
    of 0.1, across family 1's branch point at k = 10 (located in the second step)."""
    system = pendulum.with_params(stiffness=9.8)
    request = (1, 7.758, "stiffness", 10.2)
    start = lsm_ocp.solve_mode(system, 1, 7.758, progress=False)
    family = lsm_ocp.trace_parameter(system, *request, start=start, max_step=0.1, progress=False)
    assert [p.kind for p in family.special_points] == [PointKind.BRANCH_POINT]
    return system, request, start, family


@pytest.mark.parametrize(("case", "checks"), [("branch", 2), ("branch", 3), ("refused", 4)])
def test_an_interrupted_continuation_resumes_to_the_uninterrupted_one(
    branching, tmp_path, monkeypatch, case, checks
):
    """Interrupted at the trace's `checks`-th look at the stop request (a step each),
    then resumed from its file: right after the branch point was located (the next
    step's corrector must start as it did), a step later, or after two refused values
    of the Duffing oscillator (the file holds the halved step and the refusal)."""
    if case == "branch":
        system, request, start, reference = branching
        arguments = {"start": start, "max_step": 0.1}
    else:
        system, request, arguments = _duffing(), (1, 0.5, "c", -1.0), {"max_step": 0.5}
        reference = lsm_ocp.trace_parameter(system, *request, **arguments, progress=False)
    path = tmp_path / "p.jsonl"
    asked = iter([False] * checks)
    monkeypatch.setattr(interrupts, "requested", lambda: next(asked, True))
    partial = lsm_ocp.trace_parameter(
        system, *request, **arguments, checkpoint=path, progress=False
    )
    monkeypatch.undo()
    assert partial.stop.kind is ParameterStopKind.INTERRUPTED
    assert len(partial) == (checks + 1 if case == "branch" else len(reference))
    saved = lsm_ocp.load_parameter_family(path)
    if case == "refused":
        assert saved.state.refusal[0] == -0.25 and saved.state.step == 0.125
    resumed = lsm_ocp.trace_parameter(
        system, *request, **arguments, checkpoint=path, resume=path, progress=False
    )
    _assert_same_continuation(resumed, reference)
    _assert_same_continuation(lsm_ocp.load_parameter_family(path), reference)


@pytest.fixture
def interrupted(pendulum, tmp_path, monkeypatch):
    """The file of k = 10 .. 12 at 2 J (steps of 1) interrupted after its first step."""
    path = tmp_path / "k.jsonl"
    asked = iter([False])
    monkeypatch.setattr(interrupts, "requested", lambda: next(asked, True))
    lsm_ocp.trace_parameter(
        pendulum, 1, ENERGY, "stiffness", 12.0, max_step=1.0, checkpoint=path, progress=False
    )
    monkeypatch.undo()
    assert lsm_ocp.load_parameter_family(path).stop.kind is ParameterStopKind.INTERRUPTED
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"stop": 14.0}, "asked for stop 14.0 instead of 12.0 in the file"),
        ({"mode": 2}, "asked for mode 2 instead of 1 in the file"),
        ({"energy": 2.5}, "asked for energy 2.5 instead of 2.0 in the file"),
        ({"max_step": 0.5}, "asked for max_step 0.5 instead of 1.0 in the file"),
        ({"locate_tol": 1e-8}, "asked for locate_tol 1e-08 instead of 1e-06 in the file"),
        (
            {"options": ContinuationOptions(period_tol=0.1)},
            "asked for period_tol 0.1 instead of 0.05 in the file",
        ),
        (
            {"parameter": "rest_angle", "stop": 0.2, "max_step": 0.1},
            "asked for parameter rest_angle instead of stiffness in the file; asked for stop "
            "0.2 instead of 12.0 in the file; asked for max_step 0.1 instead of 1.0 in the file",
        ),
    ],
)
def test_a_resume_of_another_request_is_refused_naming_it(pendulum, interrupted, change, message):
    request = {"mode": 1, "energy": ENERGY, "parameter": "stiffness", "stop": 12.0}
    with pytest.raises(lsm_ocp.FileError) as refused:
        lsm_ocp.trace_parameter(
            pendulum, **{**request, **change}, resume=interrupted, progress=False
        )
    assert str(refused.value) == (
        f"cannot resume {interrupted}: it is another run ({message}). Resume with the "
        "file's request, or start a new file."
    )


def test_a_resume_of_another_model_or_start_or_no_file_is_refused(pendulum, interrupted):
    def resume(system=pendulum, path=interrupted, **arguments):
        lsm_ocp.trace_parameter(
            system, 1, ENERGY, "stiffness", 12.0, resume=path, progress=False, **arguments
        )

    with pytest.raises(lsm_ocp.FileError, match="the system given is not that model"):
        resume(pendulum.with_params(stiffness=11.0))
    other = lsm_ocp.solve_mode(pendulum, 1, ENERGY, mesh=lsm_ocp.Mesh(intervals=30), progress=False)
    with pytest.raises(lsm_ocp.FileError, match="the start given is not the file's first mode"):
        resume(start=other)
    missing = interrupted.parent / "none.jsonl"
    with pytest.raises(lsm_ocp.FileError, match=f"cannot resume: {missing} does not exist"):
        resume(path=missing)
    assert not missing.exists()


def test_a_resume_of_a_finished_file_says_so_and_returns_it(pendulum, stiffer, tmp_path):
    path = tmp_path / "k.jsonl"
    stiffer.save(path)
    written = path.read_text()
    with pytest.warns(UserWarning, match=r"its continuation had ended \(reached stiffness = 12\)"):
        again = lsm_ocp.trace_parameter(
            pendulum, 1, ENERGY, "stiffness", 12.0, checkpoint=path, resume=path, progress=False
        )
    _assert_same_continuation(again, stiffer)
    assert path.read_text() == written  # nothing computed, nothing written
    other = tmp_path / "other.jsonl"  # another checkpoint: written with the file's family
    with pytest.warns(UserWarning, match="its continuation had ended"):
        lsm_ocp.trace_parameter(
            pendulum, 1, ENERGY, "stiffness", 12.0, checkpoint=other, resume=path, progress=False
        )
    _assert_same_continuation(lsm_ocp.load_parameter_family(other), stiffer)


def test_a_file_without_the_state_loads_and_cannot_be_resumed(pendulum, interrupted):
    """The form written before the state was stored (no "state" in the last record)."""
    lines = interrupted.read_text().splitlines()
    last = json.loads(lines[-1])
    del last["state"]
    interrupted.write_text("\n".join([*lines[:-1], json.dumps(last)]) + "\n")
    old = lsm_ocp.load_parameter_family(interrupted)
    assert old.state is None and len(old) == 2
    with pytest.raises(lsm_ocp.FileError, match="holds no state of the continuation"):
        lsm_ocp.trace_parameter(
            pendulum, 1, ENERGY, "stiffness", 12.0, resume=interrupted, progress=False
        )
    last["state"] = {"version": 2}
    interrupted.write_text("\n".join([*lines[:-1], json.dumps(last)]) + "\n")
    with pytest.raises(lsm_ocp.FileError, match="state of version 2 is not known"):
        lsm_ocp.load_parameter_family(interrupted)


def test_the_vary_command_resumes_its_file(stiffer, tmp_path, monkeypatch, capsys):
    """`vary --resume` after a Ctrl-C (a real SIGINT, sent as the first orbit is saved)
    ends with the uninterrupted run's file, the file's max_step taken; on the finished
    file it says so; with another request it names the difference."""
    from lsm_ocp.cli import main

    out = tmp_path / "k.jsonl"
    argv = ["vary", "double-pendulum-s1", "--energy", "2", "--param", "stiffness"]
    argv += ["--out", str(out), "--to"]
    save = ParameterFamily.save

    def save_then_interrupt(family, path, overwrite=False):
        save(family, path, overwrite)
        monkeypatch.setattr(ParameterFamily, "save", save)  # once
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(ParameterFamily, "save", save_then_interrupt)
    assert main([*argv, "12", "--max-step", "1"]) == 130
    assert "the modes are kept (resume it)" in capsys.readouterr().err
    assert len(lsm_ocp.load_parameter_family(out)) == 2
    assert main([*argv, "12", "--resume"]) == 0
    _assert_same_continuation(lsm_ocp.load_parameter_family(out), stiffer)
    assert main([*argv, "12", "--resume"]) == 0
    said = f"warning: {out}: its continuation had ended (reached stiffness = 12); nothing to "
    assert said + "resume, the family is the file's\n" in capsys.readouterr().err
    assert main([*argv, "14", "--resume"]) == 2
    assert "asked for stop 14.0 instead of 12.0 in the file" in capsys.readouterr().err
