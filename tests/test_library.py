import numpy as np
import pytest

import lsm_ocp
from lsm_ocp import library


def cartesian_energies(q, qdot, stiffness, mass, length, gravity):
    """Kinetic and potential energy of an n-link pendulum from the mass positions."""
    phi = np.cumsum(q)
    phidot = np.cumsum(qdot)
    vx = np.cumsum(length * np.cos(phi) * phidot)
    vy = np.cumsum(length * np.sin(phi) * phidot)
    y = np.cumsum(-length * np.cos(phi))
    kinetic = 0.5 * mass * np.sum(vx**2 + vy**2)
    potential = mass * gravity * np.sum(y) + 0.5 * np.sum(stiffness * q**2)
    return kinetic, potential


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_n_link_pendulum_matches_cartesian_kinematics(n):
    rng = np.random.default_rng(n)
    stiffness = rng.uniform(0, 30, n)
    system = library.n_link_pendulum(n, stiffness=stiffness, mass=0.7, length=1.3, gravity=9.81)
    params = system.param_vector()
    for _ in range(5):
        q, qdot = rng.uniform(-3, 3, n), rng.normal(size=n)
        kinetic, potential = cartesian_energies(q, qdot, stiffness, 0.7, 1.3, 9.81)
        M = np.array(system.M(q, params))
        assert 0.5 * qdot @ M @ qdot == pytest.approx(kinetic, rel=1e-12)
        assert float(system.V(q, params)) == pytest.approx(potential, rel=1e-12, abs=1e-12)


def test_double_pendulum_inertia_is_the_corrected_formula():
    system = library.double_pendulum("s1")
    q2 = 0.7
    M = np.array(system.M([0.3, q2], system.param_vector()))
    I, m, d = 1 / 12, 0.4, 1.0
    expected = [
        [I + m * d**2 * (3 + 2 * np.cos(q2)), m * d**2 * (1 + np.cos(q2))],
        [m * d**2 * (1 + np.cos(q2)), I + m * d**2],
    ]
    np.testing.assert_allclose(M, expected, rtol=1e-14)
    # positive definite also at q2 = pi, where the paper's printed formula fails
    at_pi = np.array(system.M([0, np.pi], system.param_vector()))
    assert np.all(np.linalg.eigvalsh(at_pi) > 0)
    # and the eigenvalues there are those of the formula: [[I + m d^2, 0], [0, I + m d^2]]
    np.testing.assert_allclose(np.linalg.eigvalsh(at_pi), [I + m * d**2] * 2, rtol=1e-14)


def test_named_builtins_and_parameters():
    expected = {
        "coupled-masses-s1",
        "coupled-masses-a",
        "double-pendulum-s1",
        "double-pendulum-s2",
        "double-pendulum-a",
        "pendulum-5",
        "pendulum-5-paper",
    }
    assert expected <= set(library.names())
    paper = library.get("pendulum-5-paper")
    np.testing.assert_array_equal(paper.params["stiffness"], [0, 20, 0, 20, 0])
    assert set(library.get("double-pendulum-a").params) == {"stiffness", "rest_angle"}
    assert library.get("double-pendulum-a").params["rest_angle"] == pytest.approx(np.pi / 2)
    with pytest.raises(ValueError, match="unknown system"):
        library.get("triple-pendulum")


def test_load_from_file(tmp_path):
    source = tmp_path / "model.py"
    source.write_text(
        "import casadi as cs\nimport lsm_ocp\n"
        "def spring():\n"
        "    q = cs.SX.sym('q', 1)\n"
        "    return lsm_ocp.MechanicalSystem(q, cs.SX(1), 2 * q[0]**2 + q[0]**4, name='spring')\n"
    )
    assert library.load(f"{source}:spring").name == "spring"
    with pytest.raises(ValueError, match="no function 'missing'"):
        library.load(f"{source}:missing")
    assert isinstance(library.load("double-pendulum-s1"), lsm_ocp.MechanicalSystem)


def test_former_flat_module_paths_are_the_layered_modules():
    """Scripts written for the flat package keep working: `lsm_ocp.plot`, `lsm_ocp.atlas`,
    ... are the modules at their places in the layers, and `lsm_ocp.design` is the
    function even after its subpackage is imported."""
    import importlib

    import lsm_ocp.redesign.design

    for flat, layered in [("plot", "viz.plot"), ("atlas", "scale.atlas"), ("urdf", "model.urdf")]:
        module = importlib.import_module(f"lsm_ocp.{flat}")
        assert module is importlib.import_module(f"lsm_ocp.{layered}")
    from lsm_ocp.atlas import sweep

    from lsm_ocp.scale.sweep import sweep as layered_sweep

    assert sweep is layered_sweep
    assert lsm_ocp.design is lsm_ocp.redesign.design.design
