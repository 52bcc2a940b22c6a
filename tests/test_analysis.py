import casadi as cs
import numpy as np
import pytest
import scipy.linalg

import lsm_ocp
from lsm_ocp import MechanicalSystem, ModelError, analyze


def test_coupled_masses_s1_matches_the_paper(systems):
    report = analyze(systems("coupled-masses-s1"))
    np.testing.assert_allclose(report.omega_squared, [21.95, 42.29], atol=5e-3)
    assert report.omega[1] / report.omega[0] == pytest.approx(1.39, abs=5e-3)
    assert report.rosenberg_predicted
    assert report.guaranteed_eigenmanifolds == 2
    np.testing.assert_allclose(report.equilibrium, [0, 0], atol=1e-12)


def test_coupled_masses_a_equilibrium_and_no_rosenberg(systems):
    report = analyze(systems("coupled-masses-a"))
    np.testing.assert_allclose(report.equilibrium, [-0.3940, 1.2695], atol=5e-5)
    assert not report.potential_symmetric
    assert report.inertia_symmetric
    assert not report.rosenberg_predicted
    assert "V is not" in report.rosenberg_reason


def test_double_pendulum_s2_potential_symmetric_inertia_not(systems):
    report = analyze(systems("double-pendulum-s2"))
    np.testing.assert_allclose(report.equilibrium, [0, np.pi / 2], atol=1e-10)
    assert report.potential_symmetric and not report.inertia_symmetric
    assert not report.rosenberg_predicted
    assert report.rosenberg_reason == "V is symmetric about qbar but M is not"


def test_pendulum_5_paper_eigenvalues(systems):
    report = analyze(systems("pendulum-5-paper"))
    printed = [2.5957, 14.83, 37.05, 299.2911, 441.48]
    for computed, value in zip(report.omega_squared, printed, strict=True):
        decimals = len(str(value).split(".")[1])
        assert abs(computed - value) <= 0.5 * 10.0**-decimals
    assert report.guaranteed_eigenmanifolds == 5
    assert report.rosenberg_predicted
    # the paper's closest-to-integer ratios
    assert report.frequency_ratios[0, 4] == pytest.approx(13.04, abs=5e-3)
    assert report.frequency_ratios[3, 4] == pytest.approx(1.21, abs=5e-3)


def test_pendulum_5_with_uniform_stiffness(systems):
    report = analyze(systems("pendulum-5"))
    np.testing.assert_allclose(report.omega_squared, [3.115, 34.11, 172.9, 456.8, 778.3], rtol=1e-3)


def test_mode_shapes_are_mass_normalised(systems):
    report = analyze(systems("double-pendulum-a"))
    system = systems("double-pendulum-a")
    M = np.array(system.M(report.equilibrium, system.param_vector()))
    np.testing.assert_allclose(report.mode_shapes.T @ M @ report.mode_shapes, np.eye(2), atol=1e-12)
    assert set(report.to_dict()) >= {
        "equilibrium",
        "equilibrium_energy",
        "omega_squared",
        "mode_shapes",
        "resonance_margins",
        "guaranteed_eigenmanifolds",
        "inertia_symmetric",
        "potential_symmetric",
        "rosenberg_predicted",
    }


def test_constant_inertia_quadratic_potential_matches_eigh():
    rng = np.random.default_rng(7)
    n = 4
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    M, K = A @ A.T + n * np.eye(n), B @ B.T + n * np.eye(n)
    q = cs.SX.sym("q", n)
    system = MechanicalSystem(q, cs.SX(M), 0.5 * cs.dot(q, cs.mtimes(cs.DM(K), q)))
    report = analyze(system)
    np.testing.assert_allclose(
        report.omega_squared, scipy.linalg.eigh(K, M, eigvals_only=True), rtol=1e-12
    )
    assert report.euclidean and report.rosenberg_predicted


def test_resonance_is_reported():
    q = cs.SX.sym("q", 2)
    # w1 = 1, w2 = 3: a 1:3 internal resonance
    system = MechanicalSystem(q, cs.SX.eye(2), 0.5 * q[0] ** 2 + 4.5 * q[1] ** 2 + q[0] ** 4)
    report = analyze(system)
    assert report.resonance_margins[0] == pytest.approx(0.0, abs=1e-12)
    assert not report.eigenmanifold_predicted[0]
    # w1 / w2 = 1/3 is no integer: Lyapunov's condition holds for mode 2
    assert report.eigenmanifold_predicted[1]
    assert report.guaranteed_eigenmanifolds == 1


def one_dof(V, M=None):
    q = cs.SX.sym("q", 1)
    return MechanicalSystem(q, cs.SX(1.0) if M is None else M(q), V(q), name="bad")


def test_unbounded_potential_has_no_minimum():
    with pytest.raises(ModelError, match="no strict local minimum"):
        analyze(one_dof(lambda q: -0.5 * q[0] ** 2))


def test_flat_direction_has_no_strict_minimum():
    q = cs.SX.sym("q", 2)
    system = MechanicalSystem(q, cs.SX.eye(2), 0.5 * q[0] ** 2, name="free rotation")
    with pytest.raises(ModelError, match="flat direction"):
        analyze(system)


def test_inertia_not_positive_definite_at_equilibrium():
    q = cs.SX.sym("q", 2)
    M = cs.vertcat(cs.horzcat(1.0, 0.0), cs.horzcat(0.0, cs.cos(q[0]) - 1.5))
    system = MechanicalSystem(q, M, cs.sumsqr(q), name="negative mass")
    with pytest.raises(ModelError, match="not positive definite"):
        analyze(system)


def test_infinite_inertia_at_equilibrium():
    system = one_dof(lambda q: q[0] ** 2, M=lambda q: 1.0 / cs.sin(q[0]) ** 2)
    with pytest.raises(ModelError, match="NaN or infinite"):
        analyze(system)


def test_library_systems_have_documented_params():
    assert lsm_ocp.library.get("pendulum-5").params["stiffness"].tolist() == [20.0] * 5


def test_the_report_is_immutable_and_kept_under_its_arguments(systems):
    import dataclasses

    system = systems("double-pendulum-s1")
    report = analyze(system)
    with pytest.raises(dataclasses.FrozenInstanceError):
        report.n = 3
    with pytest.raises(ValueError, match="read-only"):
        report.equilibrium[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        report.minima[0][0][0] = 1.0
    assert isinstance(report.notes, tuple)
    assert analyze(system) is report  # kept: the same value a fresh call computes
    again = analyze(system, equilibrium=report.equilibrium)
    np.testing.assert_array_equal(again.omega_squared, report.omega_squared)
    stiffer = analyze(system.with_params(stiffness=20.0))  # other values: another key
    assert stiffer.omega_squared[0] > report.omega_squared[0]
    assert analyze(system, resonance_tol=0.5).resonance_tol == 0.5 != report.resonance_tol
