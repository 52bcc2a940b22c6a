"""Robots from URDF files: a fixed-base robot's joints as a `MechanicalSystem`.

`from_urdf` reads the joints, limits and inertias of a URDF, builds the inertia matrix
M(q) and the centre of mass with adam-robotics (CasADi SX, an optional dependency:
``pip install 'lsm_ocp[urdf]'``) and adds elastic joints:

    V(q) = m g z_com(q) + 1/2 sum_i k_i (q_i - r_i)^2,

with gravity g along -z of the root link's frame, the total mass m, per-joint stiffness
k (N m / rad or N / m) and rest positions r, the parameters ``stiffness`` and
``rest_angle``. A joint with ``<mimic joint= multiplier= offset=>`` follows its leader,
q_j = m q_i + o: it is no coordinate, and M, V and the points follow by the chain rule.
SI units throughout.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import importlib.metadata
import math
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

import casadi as cs
import numpy as np

from ..errors import ModelError
from .limits import limit_midpoints
from .system import MechanicalSystem

__all__ = ["PANDA", "UR5", "URDFError", "URDFParserWarning", "example_robot_urdf", "from_urdf"]

_MOVABLE = ("revolute", "continuous", "prismatic")
UR5 = "ur_description/urdf/ur5_robot.urdf"  # in the example-robot-data wheel
PANDA = "panda_description/urdf/panda.urdf"  # 7 revolute joints, two fingers (one mimics)
_INSTALL = "pip install 'lsm_ocp[urdf]'"


class URDFError(ModelError):
    """A ModelError whose suggested actions are given in two forms: `str(error)` with
    Python keywords (``locked={'j': 0.0}``), `error.cli` with lsm-ocp flags
    (``--lock j=0``). Each keyword `fixes` name=(python, cli) replaces the marker
    ``{name}`` of `text`."""

    def __init__(self, text: str, **fixes: tuple[str, str]):
        python, cli = text, text
        for marker, (in_python, in_cli) in fixes.items():
            python = python.replace("{" + marker + "}", in_python)
            cli = cli.replace("{" + marker + "}", in_cli)
        super().__init__(python)
        self.cli = cli


class URDFParserWarning(UserWarning):
    """The URDF parser's complaints about one file (unknown attributes, ...) as one
    warning: its text counts them by kind; `messages` holds each one in full."""

    def __init__(self, text: str, messages: list[str]):
        super().__init__(text)
        self.messages = list(messages)


_HOLD = ("locked={name: value}", "--lock NAME=VALUE")  # how to hold joints, (python, cli)


def _lock_fix(joint, value=0.0):
    """(python, cli) forms of "hold `joint` at `value`"."""
    return f"locked={{{joint!r}: {float(value)!r}}}", f"--lock {joint}={float(value):g}"


def example_robot_urdf(relative: str = UR5) -> Path | None:
    """The path of a URDF of the example-robot-data wheel (`relative` to its robots
    folder: `UR5` by default, `PANDA` for the Franka Panda; a cmeel wheel keeps its files
    under cmeel.prefix/share), or None where the wheel or that file is not installed."""
    try:
        wheel = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return None
    path = Path(wheel.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{relative}"))
    return path if path.is_file() else None


def from_urdf(
    path,
    stiffness,
    joints=None,
    rest_angle=None,
    gravity: float = 9.81,
    locked: Mapping | None = None,
    name: str | None = None,
) -> MechanicalSystem:
    """The `MechanicalSystem` of a fixed-base robot described by a URDF file.

    The coordinates q are the robot's revolute, continuous and prismatic joints (rad or
    m), named after them; M(q) is the joint-space inertia matrix of the URDF's links (the
    root link fixed in the world, its frame the world frame); V(q) is the gravity
    potential (total mass * `gravity` * height of the centre of mass, gravity along -z)
    plus a spring in every joint, 1/2 sum_i k_i (q_i - r_i)^2.

    path : str or Path, the URDF file (plain URDF; run xacro first on a .xacro file)
    stiffness : the joint stiffness k (N m / rad, N / m if prismatic): one value for all,
        one per coordinate, or a mapping joint -> value covering every joint. Required (a
        robot without springs has in general no strict minimum of V); k = 0 only where
        gravity moves the joint (a revolute joint whose axis is not vertical).
    joints : sequence of str, the joints that move, in this order; default every movable
        joint of the URDF in file order, less those in `locked` and the mimic joints
        (which follow their leaders). Others are held at 0.
    rest_angle : the spring rest positions r (rad or m), given as `stiffness`, or "mid":
        the midpoints of the joints' limits (0 for an unlimited joint); default 0
    gravity : gravitational acceleration in m / s^2 along -z (0 for none)
    locked : mapping joint name -> value, joints held at these positions (rad or m)
    name : the system's name; default the URDF's robot name

    Returns the system with `coordinates` the joint names, `limits` the URDF's joint
    limits (+-inf for continuous joints), `periodic` True for continuous joints, the
    vector parameters ``stiffness`` and ``rest_angle``, and a description of which joints
    are held or follow which. Raises ModelError (`URDFError` where it suggests an action)
    if adam-robotics or liecasadi is missing, the file is missing or not a URDF, the robot
    has a floating or planar joint, a mimic joint is given in `joints` or held apart from
    its leader, a joint moves no mass, or V cannot have a strict minimum (a joint with
    zero stiffness that gravity does not move; a negative stiffness); ValueError for
    unknown joint names, or `stiffness` / `rest_angle` with the wrong number of values.
    The URDF parser's complaints come as one `URDFParserWarning`."""
    path = Path(path)
    root = _read_urdf(path)
    urdf_joints = _movable_joints(root, path)
    followers = _mimic_rules(path, urdf_joints)
    locked = dict(locked or {})
    free = _free_joints(path, urdf_joints, joints, locked, followers)
    held = _held_joints(path, urdf_joints, free, locked, followers)
    k_values = _per_joint("stiffness", stiffness, free, required=True)
    r_values = _rest_positions(rest_angle, free, urdf_joints)
    gravity = _finite("gravity", gravity)
    joint_roles = (free, held, followers)
    q, M, V_gravity, points = _gravity_model(path, root, urdf_joints, joint_roles, gravity)
    _check_inertia(path, q, M, free, urdf_joints)
    _check_minimum(path, q, V_gravity, free, urdf_joints, k_values, gravity)
    robot = root.get("name") or path.stem
    description = _description(robot, path, free, held, followers, gravity)
    return _elastic_system(
        q, M, V_gravity, free, urdf_joints, (k_values, r_values), name or robot, description, points
    )


def _elastic_system(q, M, V_gravity, free, urdf_joints, values, name, description, points):
    """The MechanicalSystem of M(q) and V = V_gravity + 1/2 sum_i k_i (q_i - r_i)^2 (J),
    its vector parameters ``stiffness`` k and ``rest_angle`` r defaulting to `values`
    = (k_values, r_values), (n,) each; coordinates, limits, periodic and units (m for a
    prismatic joint, else rad) from the `free` joints; `points` its drawn points."""
    n = len(free)
    k, rest = cs.SX.sym("stiffness", n), cs.SX.sym("rest_angle", n)
    k_values, r_values = values
    return MechanicalSystem(
        q,
        M,
        V_gravity + 0.5 * cs.dot(k, (q - rest) ** 2),
        params={"stiffness": (k, k_values), "rest_angle": (rest, r_values)},
        name=name,
        description=description,
        periodic=[urdf_joints[j]["type"] == "continuous" for j in free],
        coordinates=free,
        limits=[urdf_joints[j]["limits"] for j in free],
        units=["m" if urdf_joints[j]["type"] == "prismatic" else "rad" for j in free],
        points=points,
    )


# -- reading the URDF -------------------------------------------------------------------


def _read_urdf(path: Path) -> ET.Element:
    """The <robot> element of the URDF file at `path`; ModelError if it is not one, or if
    a joint's link is missing or a link's mass or inertia is impossible (`_check_links`)."""
    if not path.is_file():
        where = "is a directory" if path.is_dir() else "does not exist"
        raise ModelError(
            f"cannot read the URDF {str(path)!r}: the path {where}. Give the path of a "
            ".urdf file (relative to the current directory or absolute)."
        )
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ModelError(
            f"{str(path)!r} is not a URDF: it is not well-formed XML ({exc}). A .xacro file "
            "must be expanded first: xacro robot.urdf.xacro > robot.urdf."
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelError(f"cannot read the URDF {str(path)!r}: {exc}.") from None
    if root.tag != "robot":
        raise ModelError(
            f"{str(path)!r} is not a URDF: its root element is <{root.tag}>, not <robot>. "
            "from_urdf reads URDF files (an SDF or MJCF model must be converted to URDF)."
        )
    if root.find("joint") is None:
        raise ModelError(f"{str(path)!r} is a URDF without joints: there is nothing to move.")
    if any("xacro" in str(element.tag) for element in root.iter()):
        raise ModelError(
            f"{str(path)!r} contains xacro macros; expand it first: "
            "xacro robot.urdf.xacro > robot.urdf."
        )
    _check_links(root, path)
    return root


INERTIA_TOL = 1e-6
"""Relative tolerance of the triangle inequality of a link's principal moments of inertia
(each at most the sum of the other two, up to this fraction of their sum): what rounding
a URDF's six inertia numbers leaves, not what a real body can violate."""


def _check_links(root: ET.Element, path: Path) -> None:
    """ModelError naming the joint or link: a joint whose parent or child link the URDF
    does not define, a negative or non-finite mass, or an inertia of a link no body has
    (a negative principal moment, or one larger than the sum of the other two). Massless
    links (no inertial, or mass 0) are legal URDF."""
    links = {link.get("name"): link for link in root.findall("link")}
    for joint in root.findall("joint"):
        for role in ("parent", "child"):
            element = joint.find(role)
            name = None if element is None else element.get("link")
            if name not in links:
                known = ", ".join(repr(n) for n in links) or "none"
                raise ModelError(
                    f"{path.name}: joint {joint.get('name')!r} names {role} link {name!r}, "
                    f"which the URDF does not define (its links: {known}); add a <link "
                    f'name="{name}"> or correct the name.'
                )
    for name, link in links.items():
        inertial = link.find("inertial")
        if inertial is not None:
            _check_inertial(path, name, inertial)


def _check_inertial(path: Path, link: str, inertial: ET.Element) -> None:
    """The mass (kg, >= 0) and the inertia (kg m^2) of one link's <inertial>."""
    mass = inertial.find("mass")
    value = _number(path, link, "mass value", "0" if mass is None else mass.get("value", "0"))
    if not value >= 0 or not math.isfinite(value):
        raise ModelError(
            f"{path.name}: link {link!r} has mass {value:g} kg; a mass is a finite number "
            ">= 0 (0 for a massless link). Correct the link's <mass value=...>."
        )
    element = inertial.find("inertia")
    if element is None:
        return
    get = {k: _number(path, link, f"inertia {k}", element.get(k, "0")) for k in _INERTIA_KEYS}
    tensor = np.array(
        [
            [get["ixx"], get["ixy"], get["ixz"]],
            [get["ixy"], get["iyy"], get["iyz"]],
            [get["ixz"], get["iyz"], get["izz"]],
        ]
    )
    if not np.all(np.isfinite(tensor)):
        raise ModelError(
            f"{path.name}: link {link!r} has an inertia that is not finite; correct its "
            "<inertia> (ixx ... izz, kg m^2)."
        )
    moments = np.linalg.eigvalsh(tensor)
    scale = float(np.sum(np.abs(moments)))
    problem = None
    if moments[0] < -INERTIA_TOL * scale:
        problem = f"a negative principal moment ({moments[0]:.6g} kg m^2)"
    elif moments[2] > moments[0] + moments[1] + INERTIA_TOL * scale:
        problem = (
            f"a principal moment {moments[2]:.6g} kg m^2 larger than the sum of the other "
            f"two ({moments[0] + moments[1]:.6g}: the triangle inequality of a real body)"
        )
    if problem:
        raise ModelError(
            f"{path.name}: link {link!r} has an inertia no body has: {problem}, principal "
            f"moments {np.round(moments, 9).tolist()}. Correct the link's <inertia> (ixx "
            "... izz, about its centre of mass)."
        )


_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def _number(path, link, label, text) -> float:
    """The number of a link's attribute `text`; ModelError naming the link."""
    try:
        return float(text)
    except ValueError:
        raise ModelError(
            f"{path.name}: link {link!r} has {label}={text!r}; it must be a number."
        ) from None


def _movable_joints(root: ET.Element, path: Path) -> dict:
    """Movable joints in file order: name -> {type, limits, mimic}."""
    out = {}
    for element in root.findall("joint"):
        joint, kind = element.get("name"), element.get("type")
        if kind in ("floating", "planar"):
            raise ModelError(
                f"{path.name}: joint {joint!r} is {kind}; from_urdf models fixed-base robots "
                "with revolute, continuous and prismatic joints. Make the robot's base fixed "
                f'(type="fixed" for {joint!r}) to study its joints.'
            )
        if kind not in _MOVABLE:
            continue
        limit = element.find("limit")
        lower, upper = -math.inf, math.inf
        if kind != "continuous" and limit is not None:
            lower = float(limit.get("lower", -math.inf))
            upper = float(limit.get("upper", math.inf))
            if not lower < upper:
                raise URDFError(
                    f"{path.name}: joint {joint!r} has limits [{lower}, {upper}], so it cannot "
                    "move. Hold it: {fix}.",
                    fix=_lock_fix(joint, lower),
                )
        out[joint] = {"type": kind, "limits": [lower, upper], "mimic": _mimic(path, element)}
    if not out:
        raise ModelError(
            f"{path.name} has no revolute, continuous or prismatic joint: there is nothing to move."
        )
    return out


def _mimic(path, element):
    """A joint element's <mimic> as (leader, multiplier, offset), or None."""
    mimic = element.find("mimic")
    if mimic is None:
        return None
    try:
        rule = (
            mimic.get("joint"),
            float(mimic.get("multiplier", 1)),
            float(mimic.get("offset", 0)),
        )
    except ValueError:
        rule = (None, math.nan, math.nan)
    if not rule[0] or not all(math.isfinite(v) for v in rule[1:]):
        raise ModelError(
            f"{path.name}: joint {element.get('name')!r} has a <mimic> without a joint name or "
            "with a multiplier or offset that is not a finite number."
        )
    return rule


def _mimic_rules(path, urdf_joints) -> dict:
    """follower -> (leader, m, o): each mimic joint as q_follower = m q_leader + o (rad or
    m) in terms of a joint that mimics none (chains of mimics composed); ModelError for
    a leader that is not a movable joint, or a cycle."""
    rules = {}
    for joint, data in urdf_joints.items():
        if data["mimic"] is None:
            continue
        leader, m, o = data["mimic"]
        seen = {joint}
        while leader in urdf_joints and urdf_joints[leader]["mimic"] and leader not in seen:
            seen.add(leader)
            up, m_up, o_up = urdf_joints[leader]["mimic"]
            leader, m, o = up, m * m_up, m * o_up + o
        if leader not in urdf_joints or leader in seen:
            raise ModelError(
                f"{path.name}: joint {joint!r} mimics {data['mimic'][0]!r}, which "
                + ("mimics it back (a cycle)" if leader in seen else "is not a movable joint")
                + "; a mimic joint must follow a revolute, continuous or prismatic joint."
            )
        rules[joint] = (leader, m, o)
    return rules


def _free_joints(path, urdf_joints, joints, locked, followers):
    """The joints of q, in order, from `joints` and `locked` (never a mimic joint);
    ValueError for unknown, repeated, both moving and held, or no joints left."""
    movable = list(urdf_joints)
    for label, names in (("joints", [] if joints is None else list(joints)), ("locked", locked)):
        unknown = [j for j in names if j not in urdf_joints]
        if unknown:
            raise ValueError(
                f"{path.name} has no movable joint(s) {unknown} (given in {label}); its "
                f"revolute, continuous and prismatic joints are {movable}."
            )
    if joints is None:
        free = [j for j in movable if j not in locked and j not in followers]
    else:
        free = [str(j) for j in joints]
        repeated = sorted({j for j in free if free.count(j) > 1})
        if repeated:
            raise ValueError(f"joints lists {repeated} more than once.")
        both = [j for j in free if j in locked]
        if both:
            raise ValueError(
                f"joint(s) {both} are both in joints and in locked; a joint either moves or "
                "is held."
            )
        mimics = [f"{j} (follows {followers[j][0]})" for j in free if j in followers]
        if mimics:
            raise ValueError(
                f"joints lists mimic joint(s) {', '.join(mimics)}; a mimic joint moves with "
                "its leader: list the leader instead."
            )
    if not free:
        raise ValueError(
            f"no joint of {path.name} is left to move (all of {movable} are locked or mimic "
            "others); leave at least one out of locked."
        )
    return free


def _held_joints(path, urdf_joints, free, locked, followers):
    """Joints neither in q nor mimics: name -> (value (rad or m), why). A mimic joint may
    be in `locked` only with its leader held where the rule puts it (URDFError else)."""
    held = {}
    for joint in urdf_joints:
        if joint in free or joint in followers:
            continue
        if joint in locked:
            held[joint] = (_finite(f"locked[{joint!r}]", locked[joint]), "locked")
        else:
            held[joint] = (0.0, "not in joints")
    for joint in (j for j in locked if j in followers):
        leader, m, o = followers[joint]
        value = _finite(f"locked[{joint!r}]", locked[joint])
        if leader in held and abs(m * held[leader][0] + o - value) <= 1e-12 * (1 + abs(value)):
            continue
        target = (value - o) / m if m else 0.0
        raise URDFError(
            f"{path.name}: joint {joint!r} mimics {leader!r} ({_rule_text(joint, leader, m, o)}), "
            f"so it is held by holding {leader!r}: {{fix}}.",
            fix=_lock_fix(leader, target),
        )
    return held


def _rule_text(follower, leader, m, o) -> str:
    """A mimic rule as text: "b = a", "b = -0.5 a + 0.1"."""
    scaled = leader if m == 1 else f"{m:g} {leader}"
    return f"{follower} = {scaled}" + (f" {'+' if o > 0 else '-'} {abs(o):g}" if o else "")


def _rest_positions(rest_angle, free, urdf_joints):
    """The spring rest positions (n,) (rad or m): `rest_angle` as `_per_joint` reads it
    (default 0), or "mid", the midpoints of the joints' limits (0 where unlimited)."""
    if isinstance(rest_angle, str) and rest_angle.strip().lower() == "mid":
        return limit_midpoints([urdf_joints[j]["limits"] for j in free])
    if isinstance(rest_angle, str):
        raise ValueError(f'rest_angle must be numbers or "mid", got {rest_angle!r}.')
    return _per_joint("rest_angle", 0.0 if rest_angle is None else rest_angle, free)


def _per_joint(label, value, free, required=False):
    """`value` (number, sequence or mapping joint -> number) as a finite (n,) array."""
    n = len(free)
    if value is None and required:
        raise ValueError(
            f"{label} is required: give one value for every joint or one per joint {free}."
        )
    if isinstance(value, Mapping):
        unknown = [j for j in value if j not in free]
        missing = [j for j in free if j not in value]
        if unknown or missing:
            raise ValueError(
                f"{label} as a mapping must give exactly the joints {free}; "
                + "; ".join(
                    text
                    for text in (
                        f"unknown {unknown}" if unknown else "",
                        f"missing {missing}" if missing else "",
                    )
                    if text
                )
                + "."
            )
        value = [value[j] for j in free]
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{label} must be numbers, got {value!r}.") from None
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.ndim != 1 or array.size != n:
        raise ValueError(
            f"{label} has {array.size} values but there are {n} joints {free}; give one "
            f"value for all or one per joint (got {value!r})."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{label} has a value that is NaN or infinite: {value!r}.")
    return array.copy()


def _finite(label, value):
    """`value` as a finite float; ValueError naming `label`."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{label} must be a number, got {value!r}.") from None
    if not math.isfinite(number):
        raise ValueError(f"{label} must be finite, got {value!r}.")
    return number


# -- the rigid-body model through adam --------------------------------------------------


def _gravity_model(path, root, urdf_joints, joints, gravity):
    """(q, M(q), m g z_com(q), points(q)): the SX symbols q (n, 1) of the free joints,
    the inertia matrix (n, n; kg m^2 or kg), the gravity potential (J) and the drawn
    points (3, K; m, `_joint_points`) by adam-robotics, for `joints` = (free, held,
    followers): the held joints at their values, each follower at m q_leader + o, and
    gravity g (m / s^2) along -z. M = J^T M_joints J with J the constant Jacobian of
    every movable joint's position with respect to q."""
    free, held, followers = joints
    movable = list(urdf_joints)
    kindyn = _kindyn(path, root, movable)
    q = cs.SX.sym("q", len(free))

    def position(joint):
        if joint in followers:
            leader, m, o = followers[joint]
            return m * position(leader) + o
        return q[free.index(joint)] if joint in free else cs.SX(held[joint][0])

    positions = cs.vertcat(*[position(j) for j in movable])
    M_joints = _sx(path, kindyn, "mass_matrix", positions)[6:, 6:]  # after the base's 6
    J = cs.jacobian(positions, q)
    M = cs.mtimes(J.T, cs.mtimes(M_joints, J))
    M = 0.5 * (M + M.T)  # exactly symmetric
    com = _sx(path, kindyn, "CoM_position", positions)
    total_mass = float(kindyn.get_total_mass())
    # m g z_com = g sum_i m_i z_i (adam's CoM divides by the total mass)
    V_gravity = total_mass * gravity * com[2] if total_mass > 0 else cs.SX(0)
    return q, M, V_gravity, _joint_points(path, root, kindyn, positions)


def _joint_points(path, root, kindyn, positions):
    """The points a pose is drawn with (3, K; m, the root link's frame): the origins of
    the links along the robot's longest chain of joints from the root (a child link's
    frame sits at its joint), then the centre of mass of the chain's last link."""
    links, tip = _drawn_chain(_normalised(root, path))
    columns = []
    for link in links:
        frame = _sx(path, kindyn, "forward_kinematics", positions, link)
        columns.append(frame[:3, 3])
    if tip is not None:
        columns.append(frame[:3, 3] + cs.mtimes(frame[:3, :3], cs.DM(tip)))
    return cs.horzcat(*columns)


def _drawn_chain(tree):
    """(links, tip) of a normalised URDF tree: the link names from the root to the link
    with the most movable joints (then joints) above it, the first such in file order,
    and that link's centre of mass in its frame ((3,) m; None if at the origin)."""
    parents = {
        joint.find("child").get("link"): (joint.find("parent").get("link"), joint.get("type"))
        for joint in tree.findall("joint")
    }

    def ancestry(link):
        chain = [link]
        while chain[-1] in parents and len(chain) <= len(parents):
            chain.append(parents[chain[-1]][0])
        return chain[::-1]

    def depth(link):
        chain = ancestry(link)
        moving = sum(parents[c][1] in _MOVABLE for c in chain[1:] if c in parents)
        return moving, len(chain)

    names = [link.get("name") for link in tree.findall("link")]
    last = max(names, key=depth)  # max keeps the first of equals
    element = next(link for link in tree.findall("link") if link.get("name") == last)
    origin = element.find("inertial/origin")
    tip = None
    if origin is not None:
        offset = np.array(origin.get("xyz", "0 0 0").split(), dtype=float)
        tip = offset if offset.shape == (3,) and np.any(offset) else None
    return ancestry(last), tip


def _kindyn(path, root, movable):
    """adam-robotics' KinDynComputations of the normalised URDF with the `movable` joints."""
    try:
        from adam.casadi import KinDynComputations
    except ImportError as exc:
        missing = getattr(exc, "name", None) or "adam-robotics"
        raise ModelError(
            f"from_urdf needs adam-robotics and liecasadi, and importing them failed "
            f"({missing} is missing: {exc}). Install them with {_INSTALL}, or pip install "
            "adam-robotics liecasadi."
        ) from None
    # the parsed tree as text (adam takes a path only if it ends in .urdf)
    text = ET.tostring(_normalised(root, path), encoding="unicode")
    try:
        with _parser_messages(path):
            kindyn = KinDynComputations(text, list(movable))
    except Exception as exc:  # urdf_parser_py and adam raise many kinds
        raise ModelError(
            f"adam-robotics cannot build the rigid-body model of {path.name}: {exc!r}. "
            "Check the URDF's links and joints (every joint needs a parent and a child link, "
            "every inertial a mass and an inertia)."
        ) from None
    _repair_prismatic_subspaces(path, kindyn)
    return kindyn


@contextlib.contextmanager
def _parser_messages(path):
    """Collect what urdf_parser_py reports while parsing (it writes each complaint to
    stderr through `xml_reflection.core.on_error`) and issue them as one
    `URDFParserWarning` at the end: the count by kind, each message in `messages`."""
    try:
        from urdf_parser_py.xml_reflection import core
    except ImportError:  # another parser: its output is left as it is
        yield
        return
    messages = []
    previous, core.on_error = core.on_error, messages.append
    try:
        yield
    finally:
        core.on_error = previous
    if messages:
        warnings.warn(URDFParserWarning(_parser_summary(path, messages), messages), stacklevel=4)


def _parser_summary(path, messages) -> str:
    """One line counting the URDF parser's `messages` by kind (the attribute or tag named
    in quotes, e.g. 5 x "mu_coulomb")."""
    kinds = collections.Counter()
    for message in messages:
        head, _, rest = message.partition('"')
        name = rest.partition('"')[0]
        kinds[f"{head.strip().lower()} {name}".strip()] += 1
    counted = ", ".join(f"{count} x {kind}" for kind, count in kinds.most_common())
    return (
        f"{path.name}: the URDF parser ignored {len(messages)} entr"
        f"{'y' if len(messages) == 1 else 'ies'} it does not know ({counted}); they do not "
        "enter the model"
    )


def _normalised(root, path):
    """A copy of the URDF as adam-robotics 0.5 reads it right.

    Only links, joints and materials are kept (transmissions, gazebo and sensor tags make
    urdf_parser_py print warnings); URDF's defaults are written out where adam needs
    them (a zero `<origin>`, the axis (1, 0, 0)); axes are made unit vectors; and every
    prismatic joint gets a zero origin rotation (`_move_origin_before`)."""
    root = copy.deepcopy(root)
    for child in list(root):
        if child.tag not in ("link", "joint", "material"):
            root.remove(child)
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is not None and inertial.find("origin") is None:
            ET.SubElement(inertial, "origin", {"xyz": "0 0 0", "rpy": "0 0 0"})
    for joint in root.findall("joint"):
        name, kind = joint.get("name"), joint.get("type")
        origin = joint.find("origin")
        if origin is None:
            origin = ET.SubElement(joint, "origin", {"xyz": "0 0 0", "rpy": "0 0 0"})
        if kind not in _MOVABLE:
            continue
        _make_unit_axis(path, joint)
        if kind == "prismatic" and np.any(
            _numbers(path, name, "origin rpy", origin.get("rpy", "0 0 0"))
        ):
            _move_origin_before(root, joint, origin)
    return root


def _make_unit_axis(path, joint) -> None:
    """Write out a movable joint's axis (default (1, 0, 0)) as a unit vector, in place."""
    name = joint.get("name")
    axis = joint.find("axis")
    if axis is None:
        axis = ET.SubElement(joint, "axis", {"xyz": "1 0 0"})
    direction = _numbers(path, name, "axis xyz", axis.get("xyz", "1 0 0"))
    length = float(np.linalg.norm(direction))
    if not length > 0:
        raise ModelError(
            f"{path.name}: joint {name!r} has the axis (0, 0, 0); give it a direction."
        )
    axis.set("xyz", " ".join(repr(float(v)) for v in direction / length))


def _move_origin_before(root, joint, origin) -> None:
    """Move a prismatic joint's `origin` to a new fixed joint before it (into a new
    massless link), leaving it a zero origin, in place: adam 0.5 translates a prismatic
    joint by q * axis in its parent's frame, not in the joint frame as URDF defines, and
    without a rotation in the origin the two agree."""
    name = joint.get("name")
    parent = joint.find("parent")
    frame = f"{name}__lsm_ocp_frame"
    ET.SubElement(root, "link", {"name": frame})
    fixed = ET.SubElement(root, "joint", {"name": f"{name}__lsm_ocp_origin", "type": "fixed"})
    ET.SubElement(fixed, "parent", {"link": parent.get("link")})
    ET.SubElement(fixed, "child", {"link": frame})
    fixed.append(copy.deepcopy(origin))
    parent.set("link", frame)
    origin.set("xyz", "0 0 0")
    origin.set("rpy", "0 0 0")


def _numbers(path, joint, label, text):
    """The three finite numbers of a URDF attribute `text`; ModelError naming the joint."""
    try:
        values = np.array(text.split(), dtype=float)
    except ValueError:
        values = np.zeros(0)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise ModelError(
            f"{path.name}: joint {joint!r} has {label}={text!r}; it must be three numbers."
        )
    return values


def _repair_prismatic_subspaces(path, kindyn):
    """adam-robotics 0.5.0 builds a prismatic joint's motion subspace as 12 x 1 (three
    3-vectors of zeros instead of three zeros); give those joints the 6 x 1 (axis, 0)."""
    algorithms = getattr(kindyn, "rbdalgos", None)
    model = getattr(algorithms, "model", None)
    joints = getattr(model, "joints", {})
    broken = [
        joint
        for joint in joints.values()
        if joint.type == "prismatic" and _shape(joint.motion_subspace()) != (6, 1)
    ]
    if not broken:
        return
    per_node = getattr(algorithms, "_joints_per_node", None)
    subspaces = getattr(algorithms, "_motion_subspaces", None)
    if per_node is None or subspaces is None:
        raise URDFError(
            f"{path.name}: the installed adam-robotics models the prismatic joint(s) "
            f"{[j.name for j in broken]} wrongly (motion subspace of shape "
            f"{_shape(broken[0].motion_subspace())}); hold them with {{hold}}, "
            f"or install the version of {_INSTALL}.",
            hold=_HOLD,
        )
    math_ = algorithms.math
    for joint in broken:
        zero = math_.zeros(1)
        axis = joint.axis
        subspace = math_.vertcat(axis[0], axis[1], axis[2], zero, zero, zero)
        joint.motion_subspace = lambda subspace=subspace: subspace
        for index, node_joint in enumerate(per_node):
            if node_joint is joint:
                subspaces[index] = subspace


def _shape(value):
    """The shape of an adam (or CasADi) array, as a tuple."""
    return tuple(getattr(value, "array", value).shape)


def _sx(path, kindyn, method, positions, *leading):
    """adam's `method` (mass_matrix, CoM_position, or forward_kinematics of the frame
    given as `leading`) at the SX `positions`, as SX.

    Versions of adam return SX, MX or only a Function; a Function is evaluated on the SX
    arguments (expanded first if it is not an SXFunction)."""
    base = cs.SX.eye(4)
    try:
        result = getattr(kindyn, method)(*leading, base, positions)
        if isinstance(result, (cs.SX, cs.DM)):
            return cs.SX(result)
    except Exception:  # e.g. "You are using casadi MX": the Function below
        pass
    try:
        function = getattr(kindyn, f"{method}_fun")(*leading)
        if not function.is_a("SXFunction"):
            function = function.expand()
        return cs.SX(function(base, positions))
    except Exception as exc:
        raise URDFError(
            f"adam-robotics cannot compute the {method} of {path.name} as CasADi SX: "
            f"{exc!r}. Install the version of {_INSTALL}, or hold the joints it fails on "
            "with {hold}.",
            hold=_HOLD,
        ) from None


# -- checks of what the modes need ------------------------------------------------------


def _samples(free, urdf_joints, count=8, seed=0):
    """`count` random configurations (n,) within the joint limits, clipped to +-pi."""
    rng = np.random.default_rng(seed)
    low = np.array([max(urdf_joints[j]["limits"][0], -math.pi) for j in free])
    high = np.array([min(urdf_joints[j]["limits"][1], math.pi) for j in free])
    return [rng.uniform(low, high) for _ in range(count)]


def _check_inertia(path, q, M, free, urdf_joints):
    """ModelError unless M(q) is finite and positive definite at sample configurations."""
    function = cs.Function("M", [q], [M])
    for sample in _samples(free, urdf_joints, count=4, seed=1):
        matrix = np.array(function(sample))
        if not np.all(np.isfinite(matrix)):
            raise ModelError(
                f"{path.name}: the inertia matrix is NaN or infinite at q = "
                f"{np.round(sample, 3).tolist()}; check the masses and inertias of the URDF."
            )
        scale = max(1e-300, float(np.max(np.abs(np.diag(matrix)))))
        still = [j for j, d in zip(free, np.diag(matrix), strict=True) if d <= 1e-12 * scale]
        if still:
            raise URDFError(
                f"{path.name}: joint(s) {still} move no mass (the links after them have no "
                "inertial, or zero mass and inertia), so M(q) is singular. Hold them, e.g. "
                "{fix}, or give those links their inertia.",
                fix=_lock_fix(still[0]),
            )
        eigenvalues = np.linalg.eigvalsh(0.5 * (matrix + matrix.T))
        if eigenvalues[0] <= 1e-12 * max(scale, abs(eigenvalues[-1])):
            raise URDFError(
                f"{path.name}: the inertia matrix of joints {free} is not positive definite "
                f"at q = {np.round(sample, 3).tolist()} (eigenvalues "
                f"{np.array2string(eigenvalues, precision=3)}): two joints move the same "
                "mass the same way; hold one of them with {hold}.",
                hold=_HOLD,
            )


def _check_minimum(path, q, V_gravity, free, urdf_joints, k_values, gravity):
    """ModelError unless V can have a strict minimum: no negative stiffness, and a spring
    on every prismatic joint and every joint that gravity does not move."""
    negative = [f"{j} = {k:g}" for j, k in zip(free, k_values, strict=True) if k < 0]
    if negative:
        raise ModelError(
            f"{path.name}: negative stiffness ({', '.join(negative)}); a joint spring must have "
            "stiffness >= 0 (a positive value for each joint that gravity does not hold)."
        )
    gradient = cs.Function("dV", [q], [cs.gradient(V_gravity, q)])
    forces = np.abs(np.array([np.array(gradient(s)).ravel() for s in _samples(free, urdf_joints)]))
    scale = max(1.0, float(np.max(forces)))
    flat = []
    for i, joint in enumerate(free):
        if k_values[i] > 0:
            continue
        if urdf_joints[joint]["type"] == "prismatic":
            flat.append(f"{joint!r} (prismatic: without a spring V is linear in it)")
        elif np.max(forces[:, i]) <= 1e-9 * scale:
            why = (
                "gravity = 0"
                if gravity == 0
                else "its axis is vertical, or the links it moves have their centre of mass on it"
            )
            flat.append(f"{joint!r} (gravity does not move it: {why})")
    if flat:
        suggestion = np.round(np.where(k_values > 0, k_values, 10.0), 6).tolist()
        raise URDFError(
            f"{path.name}: V(q) has no strict minimum: joint(s) {', '.join(flat)} have "
            "stiffness 0. Nonlinear normal modes spring from a strict minimum of V, so those "
            "joints need a spring: give them a positive stiffness (e.g. {stiffness}), or "
            "hold them with {hold}.",
            stiffness=(f"stiffness={suggestion}", "--stiffness " + ",".join(map(str, suggestion))),
            hold=_HOLD,
        )


def _description(robot, path, free, held, followers, gravity):
    """The system's one-line description: robot, file, joints, gravity, held joints and
    the mimic joints' rules."""
    text = (
        f"{robot} from {path.name}: {len(free)} elastic joints ({', '.join(free)}), "
        f"gravity {gravity:g} m/s^2 along -z"
    )
    if held:
        parts = [f"{j} = {value:g} ({why})" for j, (value, why) in held.items()]
        text += "; held: " + ", ".join(parts)
    if followers:
        parts = [_rule_text(j, *rule) for j, rule in followers.items()]
        text += "; mimic: " + ", ".join(parts)
    return text
