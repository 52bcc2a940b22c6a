"""A robot arm with elastic joints: its check report, first Eigenmanifolds and poses.

The arm is read from a URDF with `lsm_ocp.from_urdf` (pip install 'lsm_ocp[urdf]'): the
UR5 of the example-robot-data wheel when it is installed (--robot ur5, or auto), the
Franka Panda of that wheel (--robot panda: 7 joints, springs at its ready pose, the
fingers held closed), else a 3-joint spatial arm (pan, shoulder, elbow; --robot arm3)
whose URDF the study writes into the output folder. A spring sits in every joint. The
study prints and writes the `lsm-ocp check` report (and whether the equilibrium lies
within the joint limits), traces the first three Eigenmanifolds from the linear limit,
draws them (`family_figure`, joint names and units on the axes) and draws the
oscillation of each family's top mode as stroboscopic arm poses over half a period
(side and top view, `lsm_ocp.animate.stroboscope_figure`). Self-checks: M(q) and V(q)
against pinocchio's rigid-body algorithms when the `pin` wheel is there, the theorem's
three Eigenmanifolds, every mode verified, brake points within the joint limits, and
rigid links along every drawn orbit.

    python studies/robot_arm.py [--quick] [--robot auto|arm3|ur5|panda] [--out DIR]
"""

from __future__ import annotations

import hashlib
import sys
import warnings
from pathlib import Path

import numpy as np
from _common import Study, study_parser
from lsm_ocp.animate import stroboscope_figure
from lsm_ocp.plot import family_figure
from lsm_ocp.urdf import PANDA, UR5, URDFParserWarning, example_robot_urdf

import lsm_ocp
from lsm_ocp.model.limits import equilibrium_limit_problems

MODES = (1, 2, 3)
ENERGY = {False: (5.0, 0.1), True: (1.0, 0.25)}  # quick -> (energy_max, max_step), J

ARM3_URDF = """<?xml version="1.0"?>
<robot name="elastic-arm">
  <link name="base">
    <inertial><origin xyz="0 0 0.05"/><mass value="4.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="pan" type="revolute">
    <parent link="base"/><child link="turret"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="40" velocity="3"/>
  </joint>
  <link name="turret">
    <inertial><origin xyz="0 0 0.05"/><mass value="1.5"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.003"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="turret"/><child link="upper_arm"/>
    <origin xyz="0 0.06 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="40" velocity="3"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0 0 0.2"/><mass value="1.2"/>
      <inertia ixx="0.017" ixy="0" ixz="0" iyy="0.017" iyz="0" izz="0.0008"/></inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0 -0.05 0.4" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="20" velocity="3"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0 0 0.17"/><mass value="0.8"/>
      <inertia ixx="0.008" ixy="0" ixz="0" iyy="0.008" iyz="0" izz="0.0004"/></inertial>
  </link>
  <joint name="flange" type="fixed">
    <parent link="forearm"/><child link="hand"/>
    <origin xyz="0 0 0.35" rpy="0 0 0"/>
  </joint>
  <link name="hand">
    <inertial><origin xyz="0 0 0.04"/><mass value="0.5"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0003"/></inertial>
  </link>
</robot>
"""

# robot -> joint stiffness (N m/rad), spring rest angles (rad), one per joint, held joints
SPRINGS = {
    "arm3": ([20.0, 60.0, 25.0], [0.0, 0.6, 0.9], {}),
    "ur5": ([300.0, 600.0, 300.0, 40.0, 40.0, 10.0], [0.0, -1.2, 1.2, 0.0, 0.0, 0.0], {}),
    "panda": (
        [100.0] * 7,
        [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],  # its ready pose
        {"panda_finger_joint1": 0.0},  # finger 2 mimics finger 1: both closed
    ),
}
WHEEL = {"ur5": UR5, "panda": PANDA}  # robot -> its URDF in example-robot-data


def parse(argv):
    parser = study_parser(__doc__)
    parser.add_argument(
        "--robot",
        choices=["auto", "arm3", "ur5", "panda"],
        default="auto",
        help="the UR5 of example-robot-data if installed (auto), or the written 3-joint arm",
    )
    return parser.parse_args(argv)


def robot_urdf(study: Study, choice: str) -> tuple[str, Path]:
    """(robot, URDF path): the UR5 or the Panda if asked for (the UR5 if auto and
    installed), else arm3, written into the output folder."""
    if choice in ("auto", "ur5", "panda"):
        robot = "ur5" if choice == "auto" else choice
        path = example_robot_urdf(WHEEL[robot])
        if path is not None:
            return robot, path
        if choice != "auto":
            raise SystemExit(f"--robot {choice} needs the example-robot-data wheel (not installed)")
    path = study.out / "robot_arm.urdf"
    path.write_text(ARM3_URDF)
    print(f"  wrote {path}")
    return "arm3", path


def build(robot: str, path: Path):
    """The elastic arm, named with a digest of its URDF and springs (so that a changed
    model is never read from the family cache)."""
    stiffness, rest, locked = SPRINGS[robot]
    text = f"{path.read_text()}{stiffness}{rest}{locked}"
    digest = hashlib.sha256(text.encode()).hexdigest()[:8]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", URDFParserWarning)
        system = lsm_ocp.from_urdf(
            path, stiffness=stiffness, rest_angle=rest, locked=locked, name=f"{robot}-{digest}"
        )
    for warning in caught:
        print(f"  ({warning.message})")
    return system


def check_against_pinocchio(study: Study, system, path: Path) -> None:
    """M(q) and V(q) against pinocchio (crba, the potential energy) at random q."""
    try:
        import pinocchio as pin
    except ImportError:
        print("  (pinocchio not installed: no comparison with an independent rigid-body code)")
        return
    model = pin.buildModelFromXML(path.read_text())
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    data = model.createData()
    columns = [model.joints[model.getJointId(j)].idx_v for j in system.coordinates]
    if any(model.joints[model.getJointId(j)].nq != 1 for j in system.coordinates):
        print("  (a continuous joint: no comparison with pinocchio here)")
        return
    theta = system.param_vector()
    stiffness, rest = system.params["stiffness"], system.params["rest_angle"]
    rng = np.random.default_rng(0)
    worst_M = worst_V = 0.0
    floor = None
    for _ in range(10):
        low, high = np.clip(system.limits[:, 0], -np.pi, 0), np.clip(system.limits[:, 1], 0, np.pi)
        q = rng.uniform(low, high)
        q_pin = pin.neutral(model)
        q_pin[columns] = q
        upper = np.array(pin.crba(model, data, q_pin))
        M_pin = (np.triu(upper) + np.triu(upper, 1).T)[np.ix_(columns, columns)]
        V_pin = pin.computePotentialEnergy(model, data, q_pin)
        V_pin += 0.5 * np.sum(stiffness * (q - rest) ** 2)
        worst_M = max(worst_M, float(np.max(np.abs(np.array(system.M(q, theta)) - M_pin))))
        # the fixed base's own weight is a constant in V that pinocchio leaves out
        offset = float(system.V(q, theta)) - V_pin
        floor = offset if floor is None else floor
        worst_V = max(worst_V, abs(offset - floor))
    study.check(
        worst_M <= 1e-12 and worst_V <= 1e-12,
        f"M(q) and V(q) agree with pinocchio at 10 random configurations (max |M - M_pin| "
        f"= {worst_M:.1e} kg m^2, V up to a constant: {worst_V:.1e} J)",
    )


def check_report(study: Study, system) -> None:
    """The `lsm-ocp check` report, printed and written; the theorem's predictions."""
    report = lsm_ocp.analyze(system)
    text = str(report)
    print(text)
    path = study.out / "robot_arm_check.txt"
    path.write_text(text + "\n")
    print(f"  wrote {path}")
    study.check(
        report.inertia_positive_definite and report.hessian_positive_definite,
        "M(qbar) and the Hessian of V at qbar are positive definite (a strict minimum)",
    )
    outside = equilibrium_limit_problems(system, report.equilibrium)
    study.check(not outside, "the equilibrium lies within the joint limits" + "".join(outside))
    study.check(
        report.guaranteed_eigenmanifolds >= len(MODES),
        f"the theorem guarantees {report.guaranteed_eigenmanifolds} Eigenmanifolds "
        f"(>= {len(MODES)}: modes {', '.join(map(str, MODES))} are non-resonant)",
    )


def check_rigid_links(study: Study, mode) -> None:
    """The drawn points keep their distances along the orbit (rigid links)."""
    q, _ = mode.sample(np.linspace(0.0, mode.period, 101))
    points = mode.system.points(q, mode.params)  # (N, 3, K)
    lengths = np.linalg.norm(np.diff(points, axis=2), axis=1)  # (N, K - 1)
    change = float(np.max(np.abs(lengths - lengths[0])))
    study.check(
        change <= 1e-12,
        f"family {mode.mode}: the {lengths.shape[1]} drawn links keep their lengths along the "
        f"orbit at {mode.energy:.3g} J (largest change {change:.1e} m)",
    )


def main(argv=None) -> int:
    args = parse(argv)
    study = Study(args)
    robot, path = robot_urdf(study, args.robot)
    system = build(robot, path)
    print(f"{system.name}: {system.description}")
    check_against_pinocchio(study, system, path)
    check_report(study, system)
    energy_max, max_step = ENERGY[study.quick]
    families = [study.family(system, mode, energy_max, max_step) for mode in MODES]
    tops = []
    for family in families:
        name = f"family {family.mode}"
        reached = len(family) and abs(family.energies[-1] - energy_max) <= 1e-9 * energy_max
        study.check(
            family.all_verified and reached,
            f"{name}: {len(family)} verified modes up to {energy_max:g} J "
            f"(traced in {family.timings.get('total', 0.0):.1f} s)",
        )
        top = family.modes[-1]
        study.check(not top.problems, f"{name}: the top mode's brake points are in the limits")
        check_rigid_links(study, top)
        tops.append(top)
    figure = family_figure(families, title=f"{robot}: Eigenmanifolds {MODES}")
    study.save_figure(figure, "robot_arm_families")
    titles = [f"family {m.mode} at {m.energy:.3g} J, T = {m.period:.3g} s" for m in tops]
    figure = stroboscope_figure(tops, planes=("xz", "xy"), titles=titles)
    study.save_figure(figure, "robot_arm_poses")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
