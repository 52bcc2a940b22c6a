"""`lsm_ocp.from_urdf` against independent models: the library's n-link pendulum (built
by hand in lsm_ocp.library) and pinocchio's rigid-body algorithms (the `pin` wheel)."""

from __future__ import annotations

import importlib.util
import sys
import time

import numpy as np
import pytest
from independent import example_robot

import lsm_ocp
from lsm_ocp import library
from lsm_ocp.errors import ModelError
from lsm_ocp.model.urdf import from_urdf

# the tests that build a model need lsm_ocp[urdf]; the checks made before adam is used do not
requires_adam = pytest.mark.skipif(
    importlib.util.find_spec("adam") is None or importlib.util.find_spec("liecasadi") is None,
    reason="from_urdf needs lsm_ocp[urdf] (adam-robotics, liecasadi)",
)

# -- URDFs written by the tests -------------------------------------------------------------

_ZERO_INERTIA = '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>'


def pendulum_urdf(n, mass=0.4, length=1.0, joint_type="continuous"):
    """library.n_link_pendulum's conventions: point masses `mass` at the ends of massless
    links of `length`, hanging down (-z) at q = 0, relative angles about the y axis."""
    parts = ['<?xml version="1.0"?>', f'<robot name="pendulum-{n}-urdf">', '<link name="base"/>']
    for i in range(1, n + 1):
        parent = "base" if i == 1 else f"link{i - 1}"
        offset = 0.0 if i == 1 else -length
        limit = (
            '<limit lower="-3.5" upper="3.5" effort="10" velocity="10"/>'
            if joint_type == "revolute"
            else ""
        )
        parts += [
            f'<joint name="joint{i}" type="{joint_type}">',
            f'  <parent link="{parent}"/><child link="link{i}"/>',
            f'  <origin xyz="0 0 {offset}" rpy="0 0 0"/><axis xyz="0 1 0"/>{limit}',
            "</joint>",
            f'<link name="link{i}"><inertial><origin xyz="0 0 {-length}" rpy="0 0 0"/>',
            f'  <mass value="{mass}"/>{_ZERO_INERTIA}</inertial></link>',
        ]
    parts.append("</robot>")
    return "\n".join(parts)


# a spatial arm: general inertias with offsets and rotations, an unaligned revolute axis,
# a prismatic joint, a continuous joint, a massive link on a fixed joint, a vertical joint
ARM_URDF = """<?xml version="1.0"?>
<robot name="test-arm">
  <link name="base"/>
  <joint name="pan" type="revolute">
    <parent link="base"/><child link="shoulder"/>
    <origin xyz="0.1 -0.05 0.3" rpy="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="3"/>
  </joint>
  <link name="shoulder">
    <inertial><origin xyz="0.02 0.01 0.05" rpy="0.1 0.2 0.3"/><mass value="2.0"/>
      <inertia ixx="0.02" ixy="0.001" ixz="-0.002" iyy="0.03" iyz="0.0015" izz="0.025"/>
    </inertial>
  </link>
  <joint name="lift" type="revolute">
    <parent link="shoulder"/><child link="upper"/>
    <origin xyz="0 0.05 0.1" rpy="0.2 -0.1 0"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-2" upper="2.5" effort="10" velocity="3"/>
  </joint>
  <link name="upper">
    <inertial><origin xyz="0.15 0 0" rpy="0 0.4 0"/><mass value="1.5"/>
      <inertia ixx="0.004" ixy="0.0002" ixz="0" iyy="0.012" iyz="-0.0003" izz="0.011"/>
    </inertial>
  </link>
  <joint name="bracket" type="fixed">
    <parent link="upper"/><child link="clamp"/>
    <origin xyz="0.3 0 0" rpy="0 0 0.5"/>
  </joint>
  <link name="clamp">
    <inertial><origin xyz="0.01 0.02 0" rpy="0 0 0"/><mass value="0.3"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0004"/>
    </inertial>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="clamp"/><child link="carriage"/>
    <origin xyz="0.05 0.01 -0.02" rpy="0.2 0.3 -0.4"/><axis xyz="0.8 0 0.6"/>
    <limit lower="-0.1" upper="0.2" effort="50" velocity="1"/>
  </joint>
  <link name="carriage">
    <inertial><origin xyz="0.05 0 -0.02" rpy="0 0 0"/><mass value="0.8"/>
      <inertia ixx="0.001" ixy="0" ixz="0.0001" iyy="0.002" iyz="0" izz="0.0015"/>
    </inertial>
  </link>
  <joint name="wrist" type="continuous">
    <parent link="carriage"/><child link="hand"/>
    <origin xyz="0.1 0 0" rpy="0.3 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <link name="hand">
    <inertial><origin xyz="0.03 0.04 0.01" rpy="0.5 0.1 -0.2"/><mass value="0.5"/>
      <inertia ixx="0.0008" ixy="0.0001" ixz="0" iyy="0.0006" iyz="0" izz="0.0009"/>
    </inertial>
  </link>
</robot>
"""

ARM_JOINTS = ["pan", "lift", "slide", "wrist"]


def _random_configurations(count, n, seed, spread=3.0):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-spread, spread, n) for _ in range(count)]


# -- (a) the n-link pendulum of the library -------------------------------------------------


@requires_adam
@pytest.mark.parametrize("n", [1, 3, 5])
def test_pendulum_urdf_reproduces_library_pendulum(write, n):
    stiffness = np.linspace(5.0, 25.0, n)
    rest = np.linspace(-0.3, 0.4, n)
    system = from_urdf(write(pendulum_urdf(n)), stiffness=stiffness, rest_angle=rest)
    reference = library.n_link_pendulum(n, stiffness=stiffness).with_params(rest_angle=rest)
    assert system.coordinates == tuple(f"joint{i}" for i in range(1, n + 1))
    assert system.periodic == (True,) * n
    assert np.all(np.isinf(system.limits))
    np.testing.assert_array_equal(system.params["stiffness"], stiffness)
    np.testing.assert_array_equal(system.params["rest_angle"], rest)
    theta, theta_ref = system.param_vector(), reference.param_vector()
    worst_M = worst_V = 0.0
    for q in _random_configurations(20, n, seed=n):
        M, M_ref = np.array(system.M(q, theta)), np.array(reference.M(q, theta_ref))
        V, V_ref = float(system.V(q, theta)), float(reference.V(q, theta_ref))
        worst_M = max(worst_M, np.max(np.abs(M - M_ref)))
        worst_V = max(worst_V, abs(V - V_ref))
    print(f"pendulum-{n}: max |M - M_lib| = {worst_M:.1e}, max |V - V_lib| = {worst_V:.1e}")
    assert worst_M <= 1e-12
    assert worst_V <= 1e-12


@requires_adam
def test_params_vary_like_the_library(write):
    """The stiffness and rest_angle params act as in the library (design, sweeps)."""
    system = from_urdf(write(pendulum_urdf(2)), stiffness=3.0)
    reference = library.n_link_pendulum(2, stiffness=3.0)
    k, r = np.array([7.0, 11.0]), np.array([0.2, -0.5])
    varied, varied_ref = (s.with_params(stiffness=k, rest_angle=r) for s in (system, reference))
    q = np.array([0.7, -1.1])
    assert float(varied.V(q, varied.param_vector())) == pytest.approx(
        float(varied_ref.V(q, varied_ref.param_vector())), abs=1e-12
    )


@requires_adam
def test_revolute_limits_and_locked_joints(write):
    path = write(pendulum_urdf(3, joint_type="revolute"))
    system = from_urdf(path, stiffness=10.0, locked={"joint2": 0.4})
    assert system.coordinates == ("joint1", "joint3")
    assert system.periodic == (False, False)
    np.testing.assert_array_equal(system.limits, [[-3.5, 3.5], [-3.5, 3.5]])
    assert "joint2 = 0.4 (locked)" in system.description
    # held at 0.4: the 3-link pendulum's M and V with q2 = 0.4 and its row/column removed
    reference = library.n_link_pendulum(3, stiffness=[10.0, 0.0, 10.0])
    theta, theta_ref = system.param_vector(), reference.param_vector()
    for q in _random_configurations(5, 2, seed=7):
        full = np.array([q[0], 0.4, q[1]])
        M_ref = np.array(reference.M(full, theta_ref))[np.ix_([0, 2], [0, 2])]
        np.testing.assert_allclose(np.array(system.M(q, theta)), M_ref, rtol=0, atol=1e-12)
        assert float(system.V(q, theta)) == pytest.approx(
            float(reference.V(full, theta_ref)), abs=1e-12
        )

    only = from_urdf(path, stiffness=[10.0], joints=["joint3"])
    assert only.coordinates == ("joint3",)
    assert "joint1 = 0 (not in joints)" in only.description
    assert "joint2 = 0 (not in joints)" in only.description


# -- (b) pinocchio -----------------------------------------------------------------------------


def _pinocchio_model(pin, text, gravity):
    model = pin.buildModelFromXML(text)
    model.gravity.linear = np.array([0.0, 0.0, -gravity])
    return model, model.createData()


def _pinocchio_q(pin, model, values):
    """Pinocchio's configuration vector (cos, sin for a continuous joint) from joint values."""
    q = pin.neutral(model)
    for name, value in values.items():
        joint = model.joints[model.getJointId(name)]
        if joint.nq == 2:
            q[joint.idx_q : joint.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            q[joint.idx_q] = value
    return q


def _pinocchio_M(pin, model, data, q, names):
    upper = np.array(pin.crba(model, data, q))
    M = np.triu(upper) + np.triu(upper, 1).T
    columns = [model.joints[model.getJointId(name)].idx_v for name in names]
    return M[np.ix_(columns, columns)]


@requires_adam
@pytest.mark.parametrize("gravity", [9.81, 3.7])
def test_arm_against_pinocchio(write, gravity):
    pin = pytest.importorskip("pinocchio")
    stiffness = np.array([4.0, 6.0, 30.0, 2.0])
    rest = np.array([0.1, -0.2, 0.05, 0.3])
    system = from_urdf(write(ARM_URDF), stiffness=stiffness, rest_angle=rest, gravity=gravity)
    assert system.coordinates == tuple(ARM_JOINTS)
    assert system.periodic == (False, False, False, True)
    np.testing.assert_array_equal(
        system.limits, [[-3, 3], [-2, 2.5], [-0.1, 0.2], [-np.inf, np.inf]]
    )
    model, data = _pinocchio_model(pin, ARM_URDF, gravity)
    theta = system.param_vector()
    worst_M = worst_V = 0.0
    rng = np.random.default_rng(3)
    for _ in range(20):
        values = rng.uniform([-3, -2, -0.1, -4], [3, 2.5, 0.2, 4])
        q_pin = _pinocchio_q(pin, model, dict(zip(ARM_JOINTS, values, strict=True)))
        M_pin = _pinocchio_M(pin, model, data, q_pin, ARM_JOINTS)
        V_pin = pin.computePotentialEnergy(model, data, q_pin)
        V_pin += 0.5 * np.sum(stiffness * (values - rest) ** 2)
        worst_M = max(worst_M, np.max(np.abs(np.array(system.M(values, theta)) - M_pin)))
        worst_V = max(worst_V, abs(float(system.V(values, theta)) - V_pin))
    print(f"arm, g = {gravity}: max |M - M_pin| = {worst_M:.1e}, max |V - V_pin| = {worst_V:.1e}")
    assert worst_M <= 1e-12
    assert worst_V <= 1e-12


# URDF's defaults left out (no <origin>, no <axis>: (1, 0, 0)), a non-unit axis, and the
# tags of a robot's real URDF that are not links or joints
TERSE_URDF = """<robot name="terse">
  <link name="base"><inertial><mass value="3"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <joint name="a" type="continuous"><parent link="base"/><child link="one"/></joint>
  <link name="one"><inertial><origin xyz="0 0.1 -0.2"/><mass value="1.2"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.015"/></inertial></link>
  <joint name="b" type="revolute"><parent link="one"/><child link="two"/>
    <origin xyz="0 0.1 -0.4"/><axis xyz="0 2 1"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <link name="two"><inertial><mass value="0.7"/>
    <inertia ixx="0.003" ixy="0.0005" ixz="0" iyy="0.004" iyz="0" izz="0.002"/></inertial></link>
  <transmission name="t"><type>transmission_interface/SimpleTransmission</type></transmission>
  <gazebo reference="one"><material>Gazebo/Grey</material></gazebo>
</robot>
"""


@requires_adam
def test_urdf_defaults_against_pinocchio(write):
    pin = pytest.importorskip("pinocchio")
    system = from_urdf(write(TERSE_URDF), stiffness=[0.0, 3.0])
    model, data = _pinocchio_model(pin, TERSE_URDF, 9.81)
    theta = system.param_vector()
    for values in _random_configurations(8, 2, seed=5, spread=1.5):
        q_pin = _pinocchio_q(pin, model, {"a": values[0], "b": values[1]})
        M_pin = _pinocchio_M(pin, model, data, q_pin, ["a", "b"])
        V_pin = pin.computePotentialEnergy(model, data, q_pin) + 1.5 * values[1] ** 2
        np.testing.assert_allclose(np.array(system.M(values, theta)), M_pin, atol=1e-12, rtol=0)
        # the base's own weight is a constant in V that pinocchio leaves out
        V_base = 3.0 * 9.81 * 0.0
        assert float(system.V(values, theta)) == pytest.approx(V_pin + V_base, abs=1e-12)


@requires_adam
def test_locked_arm_against_pinocchio(write):
    pin = pytest.importorskip("pinocchio")
    system = from_urdf(write(ARM_URDF), stiffness=5.0, locked={"lift": 0.7, "slide": 0.15})
    assert system.coordinates == ("pan", "wrist")
    model, data = _pinocchio_model(pin, ARM_URDF, 9.81)
    theta = system.param_vector()
    for values in _random_configurations(8, 2, seed=11):
        all_values = {"pan": values[0], "lift": 0.7, "slide": 0.15, "wrist": values[1]}
        q_pin = _pinocchio_q(pin, model, all_values)
        M_pin = _pinocchio_M(pin, model, data, q_pin, ["pan", "wrist"])
        V_pin = pin.computePotentialEnergy(model, data, q_pin) + 2.5 * np.sum(values**2)
        np.testing.assert_allclose(np.array(system.M(values, theta)), M_pin, atol=1e-12, rtol=0)
        assert float(system.V(values, theta)) == pytest.approx(V_pin, abs=1e-12)


# -- (c) errors --------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    missing = tmp_path / "nowhere.urdf"
    with pytest.raises(ModelError, match=r"nowhere\.urdf.*does not exist"):
        from_urdf(missing, stiffness=1.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("<robot name='x'><link name='a'", "not well-formed XML"),
        ("<sdf version='1.6'><model name='x'/></sdf>", "root element is <sdf>"),
        ("<robot name='x'><link name='a'/></robot>", "without joints"),
    ],
)
def test_not_a_urdf(write, text, match):
    with pytest.raises(ModelError, match=match):
        from_urdf(write(text), stiffness=1.0)


def test_floating_joint_is_refused(write):
    text = ARM_URDF.replace('name="pan" type="revolute"', 'name="pan" type="floating"')
    with pytest.raises(ModelError, match="'pan' is floating"):
        from_urdf(write(text), stiffness=1.0)


def test_unknown_joint_names(write):
    path = write(pendulum_urdf(2))
    with pytest.raises(ValueError, match=r"\['elbow'\].*given in joints.*\['joint1', 'joint2'\]"):
        from_urdf(path, stiffness=1.0, joints=["joint1", "elbow"])
    with pytest.raises(ValueError, match=r"\['wrist'\].*given in locked"):
        from_urdf(path, stiffness=1.0, locked={"wrist": 0.0})
    with pytest.raises(ValueError, match="both in joints and in locked"):
        from_urdf(path, stiffness=1.0, joints=["joint1"], locked={"joint1": 0.0})


def test_wrong_stiffness_length(write):
    path = write(pendulum_urdf(3))
    with pytest.raises(ValueError, match=r"stiffness has 2 values but there are 3 joints"):
        from_urdf(path, stiffness=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"rest_angle has 4 values"):
        from_urdf(path, stiffness=1.0, rest_angle=[0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"stiffness as a mapping.*missing \['joint3'\]"):
        from_urdf(path, stiffness={"joint1": 1.0, "joint2": 1.0})


@requires_adam
def test_no_strict_minimum_without_springs(write):
    # the arm's pan joint turns about the vertical: gravity does not move it
    with pytest.raises(ModelError, match=r"'pan' \(gravity does not move it.*stiffness"):
        from_urdf(write(ARM_URDF), stiffness=[0.0, 1.0, 1.0, 1.0])
    # a prismatic joint without a spring never has a minimum
    with pytest.raises(ModelError, match=r"'slide' \(prismatic"):
        from_urdf(write(ARM_URDF), stiffness=[1.0, 1.0, 0.0, 1.0])
    # without gravity every joint needs its spring
    with pytest.raises(ModelError, match=r"'joint2' \(gravity does not move it: gravity = 0"):
        from_urdf(write(pendulum_urdf(2)), stiffness=[1.0, 0.0], gravity=0.0)
    with pytest.raises(ModelError, match=r"negative stiffness \(joint1 = -1\)"):
        from_urdf(write(pendulum_urdf(2)), stiffness=[-1.0, 1.0])
    # gravity alone holds a hanging pendulum: zero stiffness is fine there
    assert from_urdf(write(pendulum_urdf(2)), stiffness=0.0).n == 2


@requires_adam
def test_joint_without_mass(write):
    text = pendulum_urdf(2).replace('<mass value="0.4"/>', '<mass value="0"/>')
    text = text.replace('<mass value="0"/>', '<mass value="0.4"/>', 1)
    with pytest.raises(ModelError, match=r"\['joint2'\] move no mass"):
        from_urdf(write(text), stiffness=1.0)


def _link(name, mass="0.4", inertia=_ZERO_INERTIA):
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 -1" rpy="0 0 0"/>'
        f'<mass value="{mass}"/>{inertia}</inertial></link>'
    )


def _one_joint_urdf(link, child="link1", parent="base"):
    """One continuous joint from `parent` to `child`, and the link elements `link`."""
    return (
        '<robot name="one"><link name="base"/>'
        f'<joint name="joint1" type="continuous"><parent link="{parent}"/>'
        f'<child link="{child}"/><axis xyz="0 1 0"/></joint>{link}</robot>'
    )


def _inertia(ixx, iyy, izz, ixy=0.0, ixz=0.0, iyz=0.0):
    return f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/>'


# a link frame rotated 45 degrees about z: principal moments (1, 3, 1.5) as ixx..iyz
_ROTATED = _inertia(2.0, 2.0, 1.5, ixy=1.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            _one_joint_urdf(_link("link1"), child="lnk1"),
            "joint 'joint1' names child link 'lnk1', which the URDF does not define (its "
            "links: 'base', 'link1')",
        ),
        (
            _one_joint_urdf(_link("link1"), parent="world"),
            "joint 'joint1' names parent link 'world', which the URDF does not define",
        ),
        (
            _one_joint_urdf(_link("link1", mass="-1")),
            "link 'link1' has mass -1 kg; a mass is a finite number >= 0",
        ),
        (
            _one_joint_urdf(_link("link1", mass="heavy")),
            "link 'link1' has mass value='heavy'; it must be a number",
        ),
        (
            _one_joint_urdf(_link("link1", inertia=_inertia(-0.1, 0.2, 0.2))),
            "link 'link1' has an inertia no body has: a negative principal moment (-0.1 kg m^2)",
        ),
        (
            _one_joint_urdf(_link("link1", inertia=_inertia(0.1, 0.1, 0.3))),
            "link 'link1' has an inertia no body has: a principal moment 0.3 kg m^2 larger "
            "than the sum of the other two (0.2",
        ),
        (
            _one_joint_urdf(_link("link1", inertia=_ROTATED)),
            "link 'link1' has an inertia no body has: a principal moment 3 kg m^2 larger",
        ),
        (
            _one_joint_urdf(_link("link1", inertia=_inertia("nan", 0.1, 0.1))),
            "link 'link1' has an inertia that is not finite",
        ),
    ],
)
def test_impossible_links_are_refused_naming_them(write, text, message):
    with pytest.raises(ModelError) as caught:
        from_urdf(write(text), stiffness=1.0)
    assert message in str(caught.value)


@requires_adam
@pytest.mark.parametrize(
    "inertia",
    [
        _ZERO_INERTIA,  # a point mass (and massless links are legal URDF)
        _inertia(0.1, 0.1, 0.2),  # a thin disc: the triangle inequality with equality
        _inertia(0.1, 0.1, 0.2 * (1 + 1e-8)),  # rounding, within INERTIA_TOL
        _inertia(0.05, 0.06, 0.07, ixy=0.001, ixz=-0.002, iyz=0.0015),
    ],
)
def test_possible_inertias_are_accepted(write, inertia):
    assert from_urdf(write(_one_joint_urdf(_link("link1", inertia=inertia))), stiffness=1.0).n == 1


@requires_adam
def test_name_and_description(write):
    system = from_urdf(write(pendulum_urdf(2)), stiffness=1.0)
    assert system.name == "pendulum-2-urdf"
    assert "joint1, joint2" in system.description
    assert from_urdf(write(pendulum_urdf(2)), stiffness=1.0, name="mine").name == "mine"


def test_missing_adam_names_the_extra(write, monkeypatch):
    path = write(pendulum_urdf(1))
    monkeypatch.setitem(sys.modules, "adam", None)
    monkeypatch.setitem(sys.modules, "adam.casadi", None)
    with pytest.raises(ModelError, match=r"pip install 'lsm_ocp\[urdf\]'"):
        from_urdf(path, stiffness=1.0)


def test_import_of_lsm_ocp_does_not_need_adam():
    import subprocess

    code = (
        "import sys; sys.modules['adam'] = None; sys.modules['liecasadi'] = None; "
        "import lsm_ocp, lsm_ocp.urdf; print('ok')"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


# -- (d) end to end ----------------------------------------------------------------------------


@requires_adam
def test_family_of_a_urdf_pendulum(write):
    start = time.perf_counter()
    system = from_urdf(write(pendulum_urdf(2)), stiffness=[10.0, 20.0])
    report = lsm_ocp.analyze(system)
    reference = lsm_ocp.analyze(library.n_link_pendulum(2, stiffness=[10.0, 20.0]))
    np.testing.assert_allclose(report.omega, reference.omega, rtol=1e-10)
    family = lsm_ocp.trace_family(system, mode=1, energy_max=0.5, progress=False)
    assert len(family.modes) >= 3
    assert family.all_verified
    assert family.energies[-1] == pytest.approx(0.5, rel=1e-9)
    # the same orbit as the library's pendulum at the top energy
    library_family = lsm_ocp.trace_family(
        library.n_link_pendulum(2, stiffness=[10.0, 20.0]), mode=1, energy_max=0.5, progress=False
    )
    assert library_family.energies[-1] == pytest.approx(0.5, rel=1e-9)
    assert family.periods[-1] == pytest.approx(library_family.periods[-1], rel=1e-6)
    np.testing.assert_allclose(family.modes[-1].q0, library_family.modes[-1].q0, atol=1e-6)
    assert time.perf_counter() - start < 60.0


# -- (e) the drawn points: forward kinematics ---------------------------------------------------


@requires_adam
def test_pendulum_urdf_points_are_the_chain(write):
    """The links of a URDF pendulum turn about +y: (x, z) = (-sum sin phi, -sum cos phi),
    the library chain mirrored in x (its M and V are the same); the tip is the last
    point mass."""
    n = 3
    system = from_urdf(write(pendulum_urdf(n)), stiffness=5.0)
    assert system.units == ("rad",) * n
    for q in _random_configurations(5, n, seed=2):
        phi = np.cumsum(q)
        ends = np.c_[-np.cumsum(np.sin(phi)), np.zeros(n), -np.cumsum(np.cos(phi))].T
        points = system.points(q)
        # base, joint 1 at the base, joints 2 .. n at the link ends, then the tip mass
        np.testing.assert_allclose(points[:, 0], 0.0, atol=1e-15)
        np.testing.assert_allclose(points[:, 1], 0.0, atol=1e-15)
        np.testing.assert_allclose(points[:, 2:], ends, atol=1e-14)


@requires_adam
def test_arm_points_against_pinocchio(write):
    """The drawn points of the spatial arm: the link frames along the chain (and the
    prismatic joint's origin), then the hand's centre of mass, against pinocchio's
    forward kinematics; the prismatic joint's unit is m."""
    pin = pytest.importorskip("pinocchio")
    system = from_urdf(write(ARM_URDF), stiffness=5.0)
    assert system.units == ("rad", "rad", "m", "rad")
    model, data = _pinocchio_model(pin, ARM_URDF, 9.81)
    rng = np.random.default_rng(8)
    for _ in range(6):
        values = rng.uniform([-3, -2, -0.1, -4], [3, 2.5, 0.2, 4])
        q_pin = _pinocchio_q(pin, model, dict(zip(ARM_JOINTS, values, strict=True)))
        pin.framesForwardKinematics(model, data, q_pin)

        def link(name):
            return data.oMf[model.getFrameId(name)]

        slide = model.getJointId("slide")
        slide_origin = data.oMi[model.parents[slide]] * model.jointPlacements[slide]
        expected = np.column_stack(
            [link(name).translation for name in ("base", "shoulder", "upper", "clamp")]
            + [slide_origin.translation]
            + [link(name).translation for name in ("carriage", "hand")]
            + [link("hand").act(np.array([0.03, 0.04, 0.01]))]
        )
        np.testing.assert_allclose(system.points(values), expected, rtol=0, atol=1e-12)


@requires_adam
def test_urdf_points_travel_with_the_stored_model(write, tmp_path):
    system = from_urdf(write(pendulum_urdf(2)), stiffness=[10.0, 20.0])
    family = lsm_ocp.trace_family(system, mode=1, energy_max=0.05, progress=False)
    path = tmp_path / "family.jsonl"
    family.save(path)
    stored = lsm_ocp.load_family(path).system
    q = np.array([0.3, -0.4])
    np.testing.assert_allclose(stored.points(q), system.points(q), rtol=0, atol=1e-15)
    assert stored.units == system.units and stored.coordinates == ("joint1", "joint2")


@requires_adam
def test_a_real_six_joint_arm_gives_a_verified_family():
    """The UR5 of example-robot-data with springs in its joints: M against pinocchio's crba
    at random configurations, and family 1 to 2 J with every mode verified by the
    independent integration."""
    pin = pytest.importorskip("pinocchio")
    path = example_robot("ur_description/urdf/ur5_robot.urdf")
    stiffness = [300.0, 600.0, 300.0, 40.0, 40.0, 10.0]
    rest = [0.0, -1.2, 1.2, 0.0, 0.0, 0.0]
    system = from_urdf(path, stiffness=stiffness, rest_angle=rest)
    assert system.n == 6 and system.coordinates[0] == "shoulder_pan_joint"
    model, data = _pinocchio_model(pin, path.read_text(), 9.81)
    params = system.param_vector()
    for q in _random_configurations(5, 6, seed=4):
        expected = _pinocchio_M(pin, model, data, _pinocchio_q(pin, model, dict(zip(
            system.coordinates, q, strict=True))), system.coordinates)  # fmt: skip
        np.testing.assert_allclose(np.array(system.M(q, params)), expected, atol=1e-12)
    started = time.perf_counter()
    family = lsm_ocp.trace_family(system, 1, 2.0, max_step=0.1, progress=False)
    seconds = time.perf_counter() - started
    assert family.stop.kind is lsm_ocp.StopKind.REACHED and family.all_verified, family.summary()
    assert len(family) > 10 and np.max(family.closures) <= 1e-8
    print(f"UR5 family 1 to 2 J: {len(family)} verified modes in {seconds:.1f} s")
