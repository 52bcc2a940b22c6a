"""Special points followed in a system parameter (`lsm_ocp.trace_special_point`).

Truths from outside the code under test: the paper's branch point of double-pendulum-s1
family 1 at k = 10 (7.758 J); at parameter values of the curve, the branch point of
`trace_family` of the system at that value (located by its own event machinery on its
own family), and the sign change of the shooting determinant of orbits solved by scipy's
DOP853 either side of the curve's energy; for a period doubling, the energy where the
CVODES monodromy of that family's orbits has a multiplier at -1 (`independent`)."""

from __future__ import annotations

import numpy as np
import pytest
from independent import dop853_brake_orbit, dop853_shooting_determinant, minus_one_crossing

import lsm_ocp
from lsm_ocp import PointKind, SpecialCurve
from lsm_ocp.continuation.parameter_family import ParameterStopKind

PAPER_BRANCH_POINT = 7.758  # J, double-pendulum-s1 family 1 at k = 10 (the paper)
SIDE = 1e-4  # J either side of a curve point where the DOP853 determinant is read


@pytest.fixture(scope="module")
def pendulum():
    return lsm_ocp.library.get("double-pendulum-s1")


@pytest.fixture(scope="module")
def family(pendulum):
    return lsm_ocp.trace_family(pendulum, 1, 9.0, progress=False)


@pytest.fixture(scope="module")
def curve(family):
    """Family 1's branch point as the stiffness goes from 10 to 11 N m/rad."""
    return lsm_ocp.trace_special_point(family, 1, "stiffness", 11.0, max_step=0.5, progress=False)


def _dop853_determinant_changes(family, energy):
    """Does the DOP853 shooting determinant change sign between the brake orbits of
    `family` at `energy` -+ SIDE J (solved by DOP853 shooting from the family's orbits
    there, which keep the shooting on the family: from the branch point's own orbit it
    may land on the branch that emanates there)?"""
    system, signs = family.system, []
    for side in (-1, 1):
        guess = family.mode_at(energy + side * SIDE)
        q0, _, half = dop853_brake_orbit(
            system, guess.q0, guess.period / 2, guess.energy, guess.equilibrium
        )
        assert np.max(np.abs(q0 - guess.q0)) < 1e-6  # the same orbit
        signs.append(np.sign(dop853_shooting_determinant(system, q0, half)))
    return signs[0] != signs[1]


def test_the_curve_starts_at_the_paper_branch_point(curve, family):
    assert curve.stop.kind is ParameterStopKind.REACHED
    assert curve.kind is PointKind.BRANCH_POINT
    assert curve.parameter_values[0] == 10.0 and curve.parameter_values[-1] == 11.0
    assert abs(curve.energies[0] - PAPER_BRANCH_POINT) < 5e-4
    assert _dop853_determinant_changes(family, curve.energies[0])


def test_the_curve_agrees_with_the_branch_points_of_energy_families(curve, pendulum):
    """At three parameter values of the curve, the branch point of family 1 of the
    system at that value traced from its linear limit, to 1e-6 J, and the DOP853
    determinant's sign change across the curve's energy."""
    picks = sorted({0, len(curve) // 2, len(curve) - 1})
    assert len(picks) == 3
    for index in picks:
        value, energy = curve.parameter_values[index], curve.energies[index]
        system = pendulum.with_params(stiffness=value)
        traced = lsm_ocp.trace_family(system, 1, energy + 0.5, progress=False)
        assert traced.branch_points, f"no branch point at k = {value}"
        assert abs(traced.branch_points[0] - energy) < 1e-6, (value, energy)
        assert _dop853_determinant_changes(traced, energy)


def test_each_point_is_verified_and_held_to_its_tolerance(curve):
    assert len(curve) >= 3 and curve.all_verified
    assert np.all(np.diff(curve.parameter_values) > 0)
    assert np.all(np.diff(curve.energies) < 0)  # a stiffer pendulum branches lower
    for mode, value, condition in zip(curve.modes, curve.values, curve.conditions, strict=True):
        low, high = condition["bracket"]
        assert high - low <= curve.energy_tol and low <= mode.energy <= high
        assert np.sign(condition["test"][0]) != np.sign(condition["test"][1])
        assert condition["settled"] and condition["confirmed"]
        assert mode.system.params["stiffness"] == pytest.approx(value)
        assert mode.verification.closure_error < 1e-8


def test_a_curve_saves_with_its_model_and_loads(curve, tmp_path):
    path = tmp_path / "curve.jsonl"
    curve.save(path)
    loaded = lsm_ocp.load_special_curve(path)
    assert isinstance(loaded, SpecialCurve)
    assert loaded.kind is curve.kind and loaded.parameter == "stiffness"
    assert np.array_equal(loaded.parameter_values, curve.parameter_values)
    assert np.array_equal(loaded.energies, curve.energies)
    assert loaded.conditions == curve.conditions
    assert loaded.stop == curve.stop
    assert loaded.system.fingerprint == curve.system.fingerprint
    assert loaded.modes[-1].system.params["stiffness"] == pytest.approx(11.0)
    with pytest.raises(lsm_ocp.FileError, match="exists"):
        curve.save(path)


def test_a_point_that_is_not_there_is_refused(family):
    with pytest.raises(ValueError, match="1 special points, counted from 1"):
        lsm_ocp.trace_special_point(family, 2, "stiffness", 11.0)
    with pytest.raises(ValueError, match="counted from 1"):
        lsm_ocp.trace_special_point(family, 0, "stiffness", 11.0)
    with pytest.raises(TypeError, match="int K"):
        lsm_ocp.trace_special_point(family, "1", "stiffness", 11.0)
    with pytest.raises(ValueError, match="stop = 10 is the start value"):
        lsm_ocp.trace_special_point(family, 1, "stiffness", 10.0)
    with pytest.raises(ValueError, match="damping"):
        lsm_ocp.trace_special_point(family, 1, "damping", 11.0)


def test_a_period_doubling_curve_agrees_with_the_monodromy_of_energy_families():
    """double-pendulum-a family 2's period doubling (4.1665 J at k = 10) followed to
    k = 11: at three of its values, where the monodromy of family 2 of the system at that
    value (traced from the linear limit; CVODES variational equations, brentq) has a
    multiplier at -1, to 1e-8 J."""
    system = lsm_ocp.library.get("double-pendulum-a")
    family = lsm_ocp.trace_family(system, 2, 5.0, progress=False)
    (point,) = [
        k for k, p in enumerate(family.special_points, 1) if p.kind is PointKind.PERIOD_DOUBLING
    ]
    curve = lsm_ocp.trace_special_point(
        family, point, "stiffness", 11.0, max_step=0.5, progress=False
    )
    assert curve.stop.kind is ParameterStopKind.REACHED and curve.all_confirmed
    assert curve.kind is PointKind.PERIOD_DOUBLING
    for index in sorted({0, len(curve) // 2, len(curve) - 1}):
        value, energy = curve.parameter_values[index], curve.energies[index]
        traced = lsm_ocp.trace_family(
            system.with_params(stiffness=value), 2, energy + 0.5, progress=False
        )
        assert abs(minus_one_crossing(traced, energy) - energy) < 1e-8, value
        multipliers = curve.modes[index].multipliers
        assert np.min(np.abs(multipliers + 1)) < 1e-3  # a pair at -1 on the orbit itself


def test_the_curve_command_writes_the_file_and_the_figure(family, tmp_path, capsys):
    from lsm_ocp.cli import main

    source, out, figure = tmp_path / "f1.jsonl", tmp_path / "bp.jsonl", tmp_path / "bp.png"
    family.save(source)
    argv = ["curve", str(source), "--point", "1", "--param", "stiffness", "--to", "10.5"]
    code = main([*argv, "--max-step", "0.5", "--out", str(out), "--plot", str(figure)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "reached stiffness = 10.5" in printed.out and figure.stat().st_size
    loaded = lsm_ocp.load_special_curve(out)
    assert loaded.parameter_values[-1] == 10.5 and loaded.all_confirmed
    again = main([*argv, "--out", str(out)])  # the output is checked before any work
    assert again == 2 and "holds" in capsys.readouterr().err
    wrong = main([*argv[:3], "2", *argv[4:], "--out", str(tmp_path / "x.jsonl")])
    assert wrong == 2 and "1 special points" in capsys.readouterr().err


def test_a_curve_is_drawn_over_an_atlas_of_its_parameter(curve, tmp_path):
    """The atlas's own lowest branch point per cell (families traced on the grid) lies on
    the curve, and the figure is written."""
    atlas = lsm_ocp.sweep(
        "double-pendulum-s1",
        {"stiffness": [10.0, 10.5, 11.0]},
        modes=[1],
        energy_max=8.0,
        energies=[2.0, 4.0, 6.0, 8.0],
        progress=False,
    )
    cells = atlas.dataset["first_branch_point"].sel(mode=1).values
    on_curve = np.interp([10.0, 10.5, 11.0], curve.parameter_values, curve.energies)
    assert np.max(np.abs(cells - on_curve)) < 1e-3
    figure = lsm_ocp.plot_special_curves(curve, tmp_path / "map.png", atlas=atlas)
    assert (tmp_path / "map.png").stat().st_size and figure is not None
    with pytest.raises(ValueError, match="per-energy variable"):
        lsm_ocp.plot_special_curves(curve, atlas=atlas, quantity="reach")
