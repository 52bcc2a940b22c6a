"""Mimic joints, joint limits and the parser's messages of `lsm_ocp.from_urdf`, against
hand-built equivalents (the library's pendulum through the chain rule) and pinocchio's
mimic joints (the `pin` wheel), and the Franka Panda of example-robot-data."""

from __future__ import annotations

import importlib.util
import time
import types
import warnings

import numpy as np
import pytest
from independent import example_robot
from test_urdf import _pinocchio_M, _random_configurations, pendulum_urdf

import lsm_ocp
from lsm_ocp import library
from lsm_ocp.model.limits import equilibrium_limit_problems, limit_midpoints
from lsm_ocp.model.urdf import PANDA, URDFError, URDFParserWarning, from_urdf

requires_adam = pytest.mark.skipif(
    importlib.util.find_spec("adam") is None or importlib.util.find_spec("liecasadi") is None,
    reason="from_urdf needs lsm_ocp[urdf] (adam-robotics, liecasadi)",
)
READY = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # the Panda's usual ready pose (rad)


def _mimic_pendulum(multiplier=-0.5, offset=0.1):
    """The 2-link pendulum URDF whose joint2 mimics joint1."""
    return pendulum_urdf(2).replace(
        '<child link="link2"/>',
        f'<child link="link2"/><mimic joint="joint1" multiplier="{multiplier}" offset="{offset}"/>',
    )


@requires_adam
def test_mimic_joint_follows_by_the_chain_rule(write):
    """q2 = m q1 + o: M = J^T M_full J and V = V_full(q1, m q1 + o) of the library's
    2-link pendulum (the spring of joint2 left out, as it is no coordinate)."""
    m, o = -0.5, 0.1
    system = from_urdf(write(_mimic_pendulum(m, o)), stiffness=7.0)
    assert system.coordinates == ("joint1",)
    assert "mimic: joint2 = -0.5 joint1 + 0.1" in system.description
    full = library.n_link_pendulum(2, stiffness=[7.0, 0.0])
    theta, theta_full, J = system.param_vector(), full.param_vector(), np.array([[1.0], [m]])
    for (q1,) in _random_configurations(10, 1, seed=2):
        q_full = np.array([q1, m * q1 + o])
        M_full = np.array(full.M(q_full, theta_full))
        np.testing.assert_allclose(np.array(system.M([q1], theta)), J.T @ M_full @ J, atol=1e-12)
        assert float(system.V([q1], theta)) == pytest.approx(
            float(full.V(q_full, theta_full)), abs=1e-12
        )


@requires_adam
def test_mimic_joint_is_no_coordinate_and_is_held_through_its_leader(write):
    path = write(_mimic_pendulum(1.0, 0.0))
    with pytest.raises(ValueError, match=r"mimic joint\(s\) joint2 \(follows joint1\)"):
        from_urdf(path, stiffness=1.0, joints=["joint1", "joint2"])
    with pytest.raises(URDFError, match=r"held by holding 'joint1': locked=\{'joint1': 0\.3\}"):
        from_urdf(path, stiffness=1.0, locked={"joint2": 0.3})
    try:
        from_urdf(path, stiffness=1.0, locked={"joint2": 0.3})
    except URDFError as error:
        assert "--lock joint1=0.3" in error.cli and "locked=" not in error.cli
    # the leader held, the follower with it (where the rule puts it, if given)
    with pytest.raises(ValueError, match=r"no joint .* is left to move"):
        from_urdf(path, stiffness=1.0, locked={"joint1": 0.3, "joint2": 0.3})


def test_limit_problems_name_the_joints_and_suggest_rest_angles():
    arm = types.SimpleNamespace(  # the values equilibrium_limit_problems reads
        n=2,
        coordinates=("shoulder", "elbow"),
        units=("rad", "rad"),
        limits=np.array([[-1.0, 1.0], [-3.0, -0.1]]),
        params={"rest_angle": np.zeros(2)},
    )

    assert equilibrium_limit_problems(arm, [0.5, -1.0]) == []
    python = equilibrium_limit_problems(arm, [0.5, 0.02])
    assert "elbow = 0.02 rad outside [-3, -0.1]" in python[0] and "shoulder" not in python[0]
    assert 'rest_angle="mid"' in python[1] and "rest_angle=[0, -1.55]" in python[1]
    cli = equilibrium_limit_problems(arm, [0.5, 0.02], cli=True)
    assert "--rest-angle mid" in cli[1] and "--rest-angle 0,-1.55" in cli[1]
    np.testing.assert_array_equal(limit_midpoints([[-1, 3], [-np.inf, np.inf]]), [1.0, 0.0])


@requires_adam
def test_panda_against_pinocchio_mimic_joints():
    """The Panda's fingers: finger 2 mimics finger 1 in the model (8 coordinates), M equal
    to pinocchio's crba with its mimic joints at random configurations within the limits,
    V (up to the base's constant weight) to pinocchio's model without the mimic, the
    follower set by hand; the parser's complaints come as one warning."""
    pin = pytest.importorskip("pinocchio")
    path = example_robot(PANDA)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        system = from_urdf(path, stiffness=100.0, rest_angle="mid")
    parser = [w.message for w in caught if isinstance(w.message, URDFParserWarning)]
    assert len(parser) == 1 and len(parser[0].messages) == 28
    assert "28 entries" in str(parser[0]) and "7 x unknown attribute mu_coulomb" in str(parser[0])
    assert system.n == 8 and system.coordinates[-1] == "panda_finger_joint1"
    np.testing.assert_allclose(system.params["rest_angle"], limit_midpoints(system.limits))
    mimic = pin.buildModelFromXML(path.read_text(), mimic=True)
    plain = pin.buildModelFromXML(path.read_text())
    mimic_data, plain_data = mimic.createData(), plain.createData()
    theta, rest = system.param_vector(), system.params["rest_angle"]
    rng = np.random.default_rng(8)
    samples = [rng.uniform(system.limits[:, 0], system.limits[:, 1]) for _ in range(6)]
    offsets = []
    for q in samples:
        expected = _pinocchio_M(pin, mimic, mimic_data, q, system.coordinates)
        np.testing.assert_allclose(np.array(system.M(q, theta)), expected, atol=1e-12)
        V_pin = pin.computePotentialEnergy(plain, plain_data, np.r_[q, q[-1]])
        offsets.append(float(system.V(q, theta)) - V_pin - 50.0 * np.sum((q - rest) ** 2))
    np.testing.assert_allclose(offsets, offsets[0], atol=1e-11)


@requires_adam
def test_panda_equilibrium_outside_its_limits_is_named():
    path = example_robot(PANDA)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", URDFParserWarning)
        at_zero = from_urdf(path, stiffness=100.0, locked={"panda_finger_joint1": 0.0})
        ready = from_urdf(path, stiffness=100.0, rest_angle=[*READY, 0.02])
    report = lsm_ocp.analyze(at_zero)
    problems = equilibrium_limit_problems(at_zero, report.equilibrium)
    assert "panda_joint4" in problems[0] and "panda_joint6" in problems[0]
    assert "panda_joint1 " not in problems[0] and 'rest_angle="mid"' in problems[1]
    assert report.joint_limit_problems == tuple(problems)  # analyze says it too
    family = lsm_ocp.trace_family(at_zero, 1, 1.0, progress=False)
    assert family.stop.kind is lsm_ocp.StopKind.JOINT_LIMITS and not len(family)
    assert family.stop.message.startswith(problems[0])  # the reason first
    assert equilibrium_limit_problems(ready, lsm_ocp.analyze(ready).equilibrium) == []


@pytest.mark.slow
@requires_adam
def test_panda_family_from_its_ready_pose():
    """The Panda, fingers held, springs at its ready pose: family 1 to 2 J, every mode
    verified by the independent integration, inside the joint limits. (Slow, about 15 s:
    a verified family of a real arm is test_urdf.py::
    test_a_real_six_joint_arm_gives_a_verified_family, and the Panda's model, held finger
    and ready pose inside its limits are the tests above.)"""
    path = example_robot(PANDA)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", URDFParserWarning)
        system = from_urdf(
            path, stiffness=100.0, rest_angle=READY, locked={"panda_finger_joint1": 0.0}
        )
    started = time.perf_counter()
    family = lsm_ocp.trace_family(system, 1, 2.0, progress=False)
    seconds = time.perf_counter() - started
    assert family.stop.kind is lsm_ocp.StopKind.REACHED and family.all_verified, family.summary()
    assert len(family) > 10 and np.max(family.closures) <= 1e-8
    print(f"Panda family 1 to 2 J: {len(family)} verified modes in {seconds:.1f} s")


# -- the lsm-ocp command on the Panda ------------------------------------------------------


def _run(capsys, *argv):
    from lsm_ocp.cli import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@requires_adam
def test_cli_check_of_the_panda(capsys):
    path = example_robot(PANDA)
    code, out, err = _run(capsys, "check", path, "--stiffness", "100")
    assert code == 0 and "System panda (n = 8)" in out
    assert err.count("\n") == 1 and "28 entries" in err and "--verbose" in err
    assert "panda_joint4 = 0.02444 rad outside [-3.072, -0.0698]" in out
    assert "--rest-angle mid" in out and "rest_angle=" not in out
    code, out, err = _run(
        capsys, "check", path, "--stiffness", "100", "--verbose", "--rest-angle", "mid"
    )
    assert code == 0 and err.count("Unknown attribute") == 28 and "joint limits" not in out
    # holding the mimic finger alone: the fix as a flag
    code, _, err = _run(
        capsys, "check", path, "--stiffness", "100", "--lock", "panda_finger_joint2=0"
    )
    assert code == 2 and "--lock panda_finger_joint1=0" in err and "locked=" not in err


@requires_adam
def test_cli_family_outside_the_limits_draws_no_figure(tmp_path, capsys):
    figure = tmp_path / "family.png"
    argv = ["family", example_robot(PANDA), "--stiffness", "100", "--lock", "panda_finger_joint1=0"]
    argv += ["--energy-max", "1", "--out", tmp_path / "family.jsonl", "--plot", figure]
    code, _, err = _run(capsys, *argv)
    assert code == 1 and not figure.exists()
    lines = [line for line in err.splitlines() if line.startswith("lsm-ocp family")]
    assert "joint limits: the equilibrium lies outside" in lines[0] and "no mode" in lines[-1]
    assert "rest_angle=" not in err  # the suggestion in flag form only
    stored = lsm_ocp.load_family(tmp_path / "family.jsonl")
    assert stored.stop.kind is lsm_ocp.StopKind.JOINT_LIMITS
