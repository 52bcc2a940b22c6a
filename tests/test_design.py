"""Potential design: every expected number comes from solve_mode, not from the design code."""

import math
import warnings

import numpy as np
import pytest
import scipy.linalg
from independent import dop853_brake_orbit, dop853_shooting_determinant
from scipy.optimize import brentq

import lsm_ocp
from lsm_ocp import Design, ModeTarget, design, solve_mode
from lsm_ocp.cli import main
from lsm_ocp.model.entries import ParameterPath
from lsm_ocp.redesign.design import default_bounds, read_design_spec

ENERGY = 2.0  # J


def _check_verified(result):
    assert result.verified, result.summary()
    for mode in result.modes:
        assert mode.verification.closure_error <= 1e-8
    assert result.max_residual() <= 1e-8


@pytest.fixture(scope="module")
def recovered(systems):
    """double-pendulum-s1 at k = 7 designed back from the first coordinate of the
    brake point that mode 1 has at 2 J with the nominal k = 10."""
    nominal = systems("double-pendulum-s1")
    reference = solve_mode(nominal, 1, ENERGY)
    target = ModeTarget(
        mode=1, energy=ENERGY, brake_point=reference.q0, brake_point_mask=[True, False]
    )
    return reference, design(nominal.with_params(stiffness=7.0), ["stiffness"], [target])


def test_one_brake_point_coordinate_recovers_the_stiffness(recovered):
    reference, result = recovered
    assert abs(result.parameters["stiffness"] - 10.0) <= 1e-6
    assert result.system.params["stiffness"] == result.parameters["stiffness"]
    np.testing.assert_allclose(result.modes[0].q0, reference.q0, atol=1e-8)
    np.testing.assert_allclose(result.modes[0].q1, reference.q1, atol=1e-8)
    _check_verified(result)
    assert result.design_modes[0].verification.closure_error <= 1e-8
    assert not result.unmet and result.feasible


def test_both_coordinates_recover_stiffness_and_rest_angle(systems):
    nominal = systems("double-pendulum-a")
    reference = solve_mode(nominal, 1, ENERGY)
    start = nominal.with_params(stiffness=7.0, rest_angle=1.2)
    result = design(
        start,
        ["stiffness", "rest_angle"],
        [ModeTarget(mode=1, energy=ENERGY, brake_point=reference.q0)],
    )
    assert abs(result.parameters["stiffness"] - 10.0) <= 1e-6
    assert abs(result.parameters["rest_angle"] - math.pi / 2) <= 1e-6
    np.testing.assert_allclose(result.modes[0].q0, reference.q0, atol=1e-8)
    np.testing.assert_allclose(result.equilibrium, lsm_ocp.analyze(nominal).equilibrium, atol=1e-8)
    _check_verified(result)


def test_period_target_recovers_the_stiffness_that_produced_it(systems):
    nominal = systems("double-pendulum-s1")
    expected = solve_mode(nominal.with_params(stiffness=12.0), 1, ENERGY).period
    result = design(nominal, ["stiffness"], [ModeTarget(mode=1, energy=ENERGY, period=expected)])
    assert abs(result.parameters["stiffness"] - 12.0) <= 1e-6
    assert abs(result.modes[0].period - expected) <= 1e-8
    _check_verified(result)


def test_through_equilibrium_target_is_confirmed_by_the_integration(systems):
    """On the asymmetric double pendulum the mode at 2 J misses qbar (potential gap
    0.16 J); with the stiffness free it is designed to pass through it."""
    nominal = systems("double-pendulum-a")
    assert solve_mode(nominal, 1, ENERGY).verification.potential_gap > 0.1
    target = ModeTarget(mode=1, energy=ENERGY, through_equilibrium=True)
    result = design(nominal, ["stiffness"], [target])
    _check_verified(result)
    assert abs(result.modes[0].verification.potential_gap) <= 1e-8


def test_unreachable_target_gives_a_report_with_the_best_compromise(systems):
    nominal = systems("double-pendulum-s1")
    target = ModeTarget(
        mode=1, energy=ENERGY, brake_point=[1.5, 0.0], brake_point_mask=[True, False]
    )
    result = design(nominal, ["stiffness"], [target], bounds={"stiffness": (5.0, 20.0)})
    assert not result.feasible and not result.verified
    assert result.unmet == [1]
    assert any("target 1" in text and "not met" in text for text in result.problems)
    assert 5.0 <= result.parameters["stiffness"] <= 20.0
    assert result.residuals[0]["q0[1]"] < -0.5  # the compromise stays far below 1.5 rad
    assert any("upper bound" in text for text in result.notes)
    assert any("w2/w1 = 4" in text for text in result.problems)  # k = 20 pushes w2/w1 past 4
    assert result.modes[0].verified  # the compromise itself is a verified mode


def test_a_design_on_another_branch_is_reported(systems):
    """Near the 1:3 resonance of the asymmetric pendulum these pick and place shoulder angles
    are met within the bounds only by an orbit off the family traced from the linear limit."""
    nominal = systems("double-pendulum-a")
    target = ModeTarget(
        mode=1,
        energy=ENERGY,
        brake_point=[0.35, np.nan],
        brake_point_mask=[True, False],
        other_brake_point=[-1.2, np.nan],
        other_brake_point_mask=[True, False],
    )
    bounds = {"stiffness": (1.0, 60.0), "rest_angle": (0.5, 2.8)}
    result = design(nominal, ["stiffness", "rest_angle"], [target], bounds=bounds)
    assert result.max_residual() <= 1e-8 and result.modes[0].verified
    family = lsm_ocp.trace_family(result.system, 1, ENERGY, progress=False)
    assert np.linalg.norm(family.modes[-1].q0 - result.modes[0].q0) > 0.1
    assert not result.verified
    assert any("left the family" in text for text in result.problems)


def test_more_exact_equations_than_parameters_warn_and_solve_least_squares(systems):
    nominal = systems("double-pendulum-s1")
    reference = solve_mode(nominal, 1, ENERGY)
    with pytest.warns(UserWarning, match="degenerate: 2 exact target equations for 1 free"):
        result = design(
            nominal.with_params(stiffness=7.0),
            ["stiffness"],
            [ModeTarget(mode=1, energy=ENERGY, brake_point=reference.q0)],
        )
    assert any(text.startswith("degenerate") for text in result.notes)
    assert abs(result.parameters["stiffness"] - 10.0) <= 1e-5  # consistent targets
    assert result.max_residual() <= 1e-8


def test_design_saves_and_loads(recovered, tmp_path):
    _, result = recovered
    path = tmp_path / "design.json"
    result.save(path)
    loaded = Design.load(path)
    assert loaded.parameters == result.parameters
    assert loaded.targets == result.targets
    assert loaded.residuals == result.residuals
    assert loaded.verified == result.verified
    np.testing.assert_array_equal(loaded.modes[0].q0, result.modes[0].q0)
    assert loaded.system.params == result.system.params
    assert not loaded.system.differences(result.system)  # the designed model, stored
    assert loaded.modes[0].system is loaded.system
    assert loaded.summary() == result.summary()
    with pytest.raises(lsm_ocp.FileError, match="refusing to overwrite"):
        result.save(path)
    result.save(path, overwrite=True)
    nominal = lsm_ocp.library.get("double-pendulum-s1").with_params(stiffness=7.0)  # not designed
    with pytest.raises(lsm_ocp.FileError, match="parameter values differ: stiffness"):
        Design.load(path, system=nominal)


def test_cli_design_prints_the_table_and_writes_files(tmp_path, capsys):
    spec = tmp_path / "recover.toml"
    spec.write_text(
        'system = "double-pendulum-s1"\n'
        'parameters = ["stiffness"]\n'
        "[nominal]\nstiffness = 12.0\n"
        "[bounds]\nstiffness = [1.0, 30.0]\n"
        "[[targets]]\nmode = 1\nenergy = 2.0\nperiod = 2.7054811606655655\n"
        '[output]\nfile = "recover.json"\n'
    )
    assert main(["design", str(spec)]) == 0
    out = capsys.readouterr().out
    assert "stiffness" in out and "verified: yes" in out
    assert (tmp_path / "recover.json").exists() and (tmp_path / "recover.png").exists()
    assert abs(Design.load(tmp_path / "recover.json").parameters["stiffness"] - 10.0) < 1e-6


def test_spec_errors_are_clear(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text('system = "double-pendulum-s1"\nparameters = ["stiffness"]\n')
    with pytest.raises(ValueError, match="needs system, parameters and"):
        read_design_spec(spec)
    spec.write_text(
        'system = "double-pendulum-s1"\nparameters = ["stiffness"]\n'
        "[[targets]]\nmode = 1\nenergy = 2.0\nperiode = 2.7\n"
    )
    with pytest.raises(ValueError, match="unknown field"):
        read_design_spec(spec)


def test_malformed_requests_raise(systems):
    system = systems("double-pendulum-s1")
    period = ModeTarget(period=2.7)
    with pytest.raises(ValueError, match="must target something"):
        ModeTarget(mode=1, energy=1.0)
    with pytest.raises(ValueError, match="without brake_point"):
        ModeTarget(brake_point_mask=[True, False], period=2.0)
    with pytest.raises(ValueError, match="parameters must name"):
        design(system, ["spring"], [period])
    with pytest.raises(ValueError, match="outside their bounds"):
        design(system, ["stiffness"], [period], bounds={"stiffness": (11.0, 20.0)})
    with pytest.raises(ValueError, match="allow must hold kinds of crossing"):
        design(system, ["stiffness"], [period], allow=["resonances"])
    with pytest.raises(ValueError, match="2 coordinates"):
        design(system, ["stiffness"], [ModeTarget(brake_point=[0.1, 0.2, 0.3])])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ModeTarget(brake_point=[0.5, 0.0], soft=True).equations(2) == 2


def test_default_bounds_keep_sign_and_bound_angles():
    low, high = default_bounds("stiffness", [10.0, 0.0, -2.0])
    np.testing.assert_array_equal(low, [0.0, 0.0, -20.0])
    np.testing.assert_array_equal(high, [100.0, 10.0, 0.0])
    low, high = default_bounds("rest_angle", 0.5)
    np.testing.assert_allclose([low[0], high[0]], [0.5 - math.pi, 0.5 + math.pi])


def _linear_ratio(system, k, mode=1):
    """w_{k+1} / w_mode of `system` (its parameter values) about q = 0, from M(0) and the
    Hessian of V there by scipy's generalised symmetric eigensolver (not `analyze`)."""
    theta, origin = system.param_vector(), np.zeros(system.n)
    M = np.array(system.M(origin, theta))
    K = np.array(system.V_hessian(origin, theta))
    omega = np.sqrt(scipy.linalg.eigh(K, M, eigvals_only=True))
    return omega[k] / omega[mode - 1]


def _crossings(result, kind):
    return [c for c in result.homotopies[0].crossings if c.kind == kind]


@pytest.fixture(scope="module")
def across_resonance(systems):
    """double-pendulum-s1 designed from k = 10 (w2/w1 = 3.57) to the period its mode 1 has
    at 2 J with k = 16 (w2/w1 = 4.33): the naive design crosses w2/w1 = 4."""
    nominal = systems("double-pendulum-s1")
    period = solve_mode(nominal.with_params(stiffness=16.0), 1, ENERGY).period
    target = ModeTarget(mode=1, energy=ENERGY, period=period)
    return nominal, target, design(nominal, ["stiffness"], [target])


def test_a_design_across_a_resonance_reports_the_crossing(across_resonance):
    nominal, _, result = across_resonance
    k = result.parameters["stiffness"]
    assert abs(k - 16.0) <= 1e-6 and result.max_residual() <= 1e-8

    def stiffness_at(t):  # the homotopy's path
        return 10.0 + t * (k - 10.0)

    # the linear resonance w2/w1 = 4, located by scipy on M and the Hessian of V
    k_resonance = brentq(lambda s: _linear_ratio(nominal.with_params(stiffness=s), 1) - 4, 10, 16)
    (resonance,) = _crossings(result, "resonance")
    assert abs(stiffness_at(resonance.t) - k_resonance) <= 1e-5
    # a branch point of the continuation at 2 J: the shooting determinant of DOP853 brake
    # orbits (refined by their own Newton) changes sign across it
    (branch,) = _crossings(result, "branch point")
    signs = []
    for t in (branch.t - 0.02, branch.t + 0.02):
        system = nominal.with_params(stiffness=stiffness_at(t))
        guess = solve_mode(system, 1, ENERGY)
        q0, _, half = dop853_brake_orbit(system, guess.q0, guess.period / 2, ENERGY, np.zeros(2))
        signs.append(np.sign(dop853_shooting_determinant(system, q0, half)))
    assert signs[0] * signs[1] < 0
    assert not result.verified
    assert any("w2/w1 = 4" in text and "allow='resonance'" in text for text in result.problems)
    assert any("branch point" in text for text in result.problems)
    # the design still ends on family 1 from the linear limit (traced here independently)
    assert result.on_family == [True]
    family = lsm_ocp.trace_family(result.system, 1, ENERGY, progress=False)
    np.testing.assert_allclose(family.mode_at(ENERGY).q0, result.modes[0].q0, atol=1e-6)
    np.testing.assert_allclose(result.homotopies[0].end.q0, result.modes[0].q0, atol=1e-6)


def test_allowed_crossings_are_notes(across_resonance):
    nominal, target, _ = across_resonance
    allowed = design(nominal, ["stiffness"], [target], allow=["resonance", "branch point"])
    assert allowed.verified, allowed.summary()
    assert any("w2/w1 = 4" in text and "(allowed)" in text for text in allowed.notes)
    only = design(nominal, ["stiffness"], [target], allow="resonance")
    assert not only.verified and any("branch point" in text for text in only.problems)


def test_cli_design_exits_non_zero_on_a_crossing_unless_allowed(across_resonance, tmp_path):
    _, target, _ = across_resonance
    spec = tmp_path / "across.toml"
    spec.write_text(
        'system = "double-pendulum-s1"\nparameters = ["stiffness"]\n'
        f"[[targets]]\nmode = 1\nenergy = 2.0\nperiod = {target.period!r}\n"
    )
    assert main(["design", str(spec)]) == 1
    assert main(["design", str(spec), "--allow", "resonance", "--allow", "branch point"]) == 0


def test_parameter_path_moves_entries_together(systems):
    system = systems("pendulum-5")
    labels = tuple(f"stiffness[{i}]" for i in (2, 4))
    path = ParameterPath([1, 3], [20.0, 20.0], [30.0, 10.0], labels)
    half = path.applied(system, 0.5)
    np.testing.assert_array_equal(half.params["stiffness"], [20.0, 25.0, 20.0, 15.0, 20.0])
    assert path.value_in(half) == 0.5 and path.value_in(system) == 0.0
    np.testing.assert_array_equal(path.applied(system, 1.0).params["stiffness"][[1, 3]], [30, 10])
    with pytest.raises(ValueError, match="not on the path"):
        path.value_in(system.with_params(stiffness=np.full(5, 21.0)))
    with pytest.raises(ValueError, match="no length"):
        ParameterPath([1], [20.0], [20.0], ("stiffness[2]",))


@pytest.mark.slow
def test_five_link_design_reports_the_resonance_it_crosses(systems):
    """Two period targets whose values solve_mode measures on another stiffness profile;
    five free stiffnesses, so the design is the nearest profile with those periods. On the
    way w4/w1 passes 12: reported, and family 1 of the designed system, traced from the
    linear limit, does not reach the designed orbit."""
    nominal = systems("pendulum-5")
    other = nominal.with_params(stiffness=np.array([30.0, 25.0, 20.0, 15.0, 10.0]))
    periods = [solve_mode(other, mode, 5.0).period for mode in (1, 2)]
    targets = [
        ModeTarget(mode=m, energy=5.0, period=T) for m, T in zip((1, 2), periods, strict=True)
    ]
    result = design(nominal, ["stiffness"], targets)
    designed = result.parameters["stiffness"]

    def along(t):  # the homotopy's path
        return nominal.with_params(stiffness=20.0 + t * (designed - 20.0))

    t_resonance = brentq(lambda t: _linear_ratio(along(t), 3) - 12, 0.0, 1.0, xtol=1e-12)
    resonances = [c for c in _crossings(result, "resonance") if "w4/w1 = 12" in c.text]
    assert len(resonances) == 1 and abs(resonances[0].t - t_resonance) <= 1e-5
    assert any("target 1" in text and "w4/w1 = 12" in text for text in result.problems)
    assert not result.verified
    family = lsm_ocp.trace_family(result.system, 1, 5.0, max_step=5.0 / 4, progress=False)
    on_family = family.mode_at(5.0)
    assert np.linalg.norm(on_family.q0 - result.modes[0].q0) > 1e-3
    assert result.on_family[0] is False
