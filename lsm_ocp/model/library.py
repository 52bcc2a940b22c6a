"""The paper's example systems, and named built-ins.

Each builder returns a `MechanicalSystem` whose spring stiffness and spring rest
angle are the parameters `stiffness` and `rest_angle`. SI units throughout:
kg, m, rad, N m / rad, m / s^2.
"""

from __future__ import annotations

import importlib.util
import math
import traceback
from collections.abc import Callable
from pathlib import Path

import casadi as cs
import numpy as np

from .system import MechanicalSystem

__all__ = [
    "chain_points",
    "coupled_masses",
    "describe",
    "double_pendulum",
    "get",
    "load",
    "n_link_pendulum",
    "names",
]

POTENTIALS = ("s1", "s2", "a")


def _check_potential(potential):
    if potential not in POTENTIALS:
        raise ValueError(f"potential must be one of {POTENTIALS}, got {potential!r}.")


def _spring_and_gravity(q, potential, stiffness, rest_angle, gravity_term):
    """V_s1 = k/2 (q2 - r)^2 + V_g; V_a the same with r = pi/2; V_s2 = k/2 q1^2 + k/2 (q2 - r)^2."""
    if potential == "s2":
        return 0.5 * stiffness * q[0] ** 2 + 0.5 * stiffness * (q[1] - rest_angle) ** 2
    return 0.5 * stiffness * (q[1] - rest_angle) ** 2 + gravity_term


def _default_rest_angle(potential):
    return 0.0 if potential == "s1" else math.pi / 2


def coupled_masses(
    potential: str = "s1",
    mass: float = 0.4,
    stiffness: float = 10.0,
    gravity_stiffness: float = 3.924,
    length: float = 1.0,
) -> MechanicalSystem:
    """Two coupled masses on R^2: M_C = diag(m, m), Euclidean.

    The nonlinear potential is V_g(q) = -k2 (2 cos(q1/d) + cos((q1 + q2)/d)) with
    k2 = `gravity_stiffness` (N) and d = `length` (m); `potential` selects V_s1,
    V_s2 or V_a of SPEC.md (V_s2 is linear: its two modes are resonant).
    """
    _check_potential(potential)
    q = cs.SX.sym("q", 2)
    k, rest = cs.SX.sym("stiffness"), cs.SX.sym("rest_angle")
    gravity = -gravity_stiffness * (2 * cs.cos(q[0] / length) + cs.cos((q[0] + q[1]) / length))
    return MechanicalSystem(
        q,
        cs.SX(np.diag([mass, mass])),
        _spring_and_gravity(q, potential, k, rest, gravity),
        params={"stiffness": (k, stiffness), "rest_angle": (rest, _default_rest_angle(potential))},
        name=f"coupled-masses-{potential}",
        description=f"two coupled masses (M_C, V_{potential}), Euclidean",
        units="m",
    )


def double_pendulum(
    potential: str = "s1",
    rotor_inertia: float = 1 / 12,
    stiffness: float = 10.0,
    mass: float = 0.4,
    length: float = 1.0,
    gravity: float = 9.81,
) -> MechanicalSystem:
    """Double pendulum with point masses at the link ends and a rotor inertia per joint.

    M_DP(q) = [[I + m d^2 (3 + 2 cos q2), m d^2 (1 + cos q2)], [m d^2 (1 + cos q2), I + m d^2]]
    (the corrected inertia of SPEC.md), V_g(q) = -d m g (2 cos q1 + cos(q1 + q2)).
    """
    _check_potential(potential)
    q = cs.SX.sym("q", 2)
    k, rest = cs.SX.sym("stiffness"), cs.SX.sym("rest_angle")
    md2 = mass * length**2
    c2 = cs.cos(q[1])
    M = cs.vertcat(
        cs.horzcat(rotor_inertia + md2 * (3 + 2 * c2), md2 * (1 + c2)),
        cs.horzcat(md2 * (1 + c2), rotor_inertia + md2),
    )
    gravity_term = -length * mass * gravity * (2 * cs.cos(q[0]) + cs.cos(q[0] + q[1]))
    return MechanicalSystem(
        q,
        M,
        _spring_and_gravity(q, potential, k, rest, gravity_term),
        params={"stiffness": (k, stiffness), "rest_angle": (rest, _default_rest_angle(potential))},
        name=f"double-pendulum-{potential}",
        description=f"double pendulum (M_DP, V_{potential}), non-Euclidean",
        periodic=True,
        points=chain_points(q, length),
    )


def n_link_pendulum(
    n: int,
    stiffness=20.0,
    mass: float = 0.4,
    length: float = 1.0,
    gravity: float = 9.81,
    name: str | None = None,
) -> MechanicalSystem:
    """Planar n-link pendulum hanging down, relative joint angles, springs in every joint.

    Point masses `mass` (kg) at the ends of massless links of `length` (m); the
    absolute angle of link i is phi_i = q_1 + ... + q_i (0 is straight down).
    The kinetic energy 1/2 m sum_i |r_i'|^2 gives, in absolute angles,
    A_kl = m l^2 (n - max(k, l) + 1) cos(phi_k - phi_l), and M = T^T A T with
    phi = T q. Springs V_K = 1/2 sum_j k_j (q_j - r_j)^2 with per-joint
    `stiffness` k (scalar or n values) and `rest_angle` r (zeros).
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}.")
    n = int(n)
    k_values = np.broadcast_to(np.asarray(stiffness, dtype=float), (n,)).copy()
    q = cs.SX.sym("q", n)
    k, rest = cs.SX.sym("stiffness", n), cs.SX.sym("rest_angle", n)
    phi = cs.cumsum(q)
    A = [
        [mass * length**2 * (n - max(a, b)) * cs.cos(phi[a] - phi[b]) for b in range(n)]
        for a in range(n)
    ]
    # M = T^T A T with T lower-triangular ones: M_ij = sum_{a >= i, b >= j} A_ab, by
    # two-dimensional suffix sums (O(n^2) expression nodes instead of O(n^3))
    S = [[None] * (n + 1) for _ in range(n + 1)]
    for i in range(n, -1, -1):
        for j in range(n, -1, -1):
            if i == n or j == n:
                S[i][j] = cs.SX(0)
            else:
                S[i][j] = A[i][j] + S[i + 1][j] + S[i][j + 1] - S[i + 1][j + 1]
    M = cs.SX(n, n)
    for i in range(n):
        for j in range(i, n):
            M[i, j] = M[j, i] = S[i][j]
    heights = sum((n - a) * cs.cos(phi[a]) for a in range(n))
    V = 0.5 * cs.dot(k, (q - rest) ** 2) - mass * gravity * length * heights
    return MechanicalSystem(
        q,
        M,
        V,
        params={"stiffness": (k, k_values), "rest_angle": (rest, np.zeros(n))},
        name=name or f"pendulum-{n}",
        description=f"{n}-link pendulum with joint springs and gravity",
        periodic=True,
        points=chain_points(q, length),
    )


def chain_points(q, length=1.0):
    """The joints of a planar chain of links of `length` (m) from relative joint angles
    q (n, 1), 0 hanging down: (3, n + 1) SX, the base at the origin, the links in the
    x-z plane (z up), point i the end of link i (the `points` of the library's chains)."""
    phi = cs.cumsum(q)
    x = cs.cumsum(length * cs.sin(phi))
    z = -cs.cumsum(length * cs.cos(phi))
    return cs.horzcat(cs.SX.zeros(3, 1), cs.vertcat(x.T, cs.SX.zeros(1, q.numel()), z.T))


_BUILTINS: dict[str, tuple[Callable[[], MechanicalSystem], str]] = {
    "coupled-masses-s1": (
        lambda: coupled_masses("s1"),
        "(M_C, V_s1): coupled masses, symmetric potential; Rosenberg manifolds",
    ),
    "coupled-masses-a": (
        lambda: coupled_masses("a"),
        "(M_C, V_a): coupled masses, asymmetric potential; Eigenmanifolds only",
    ),
    "double-pendulum-s1": (
        lambda: double_pendulum("s1"),
        "(M_DP, V_s1): double pendulum, spring at q2 = 0 plus gravity; Rosenberg manifolds",
    ),
    "double-pendulum-s2": (
        lambda: double_pendulum("s2"),
        "(M_DP, V_s2): double pendulum, two springs, no gravity; V symmetric, M not",
    ),
    "double-pendulum-a": (
        lambda: double_pendulum("a"),
        "(M_DP, V_a): double pendulum, spring rest angle pi/2 plus gravity; asymmetric",
    ),
    "pendulum-5": (
        lambda: n_link_pendulum(5, stiffness=20.0),
        "5-link pendulum, K = 20 I as the paper's text says",
    ),
    "pendulum-5-paper": (
        lambda: n_link_pendulum(5, stiffness=[0.0, 20.0, 0.0, 20.0, 0.0], name="pendulum-5-paper"),
        "5-link pendulum, K = diag(0, 20, 0, 20, 0): reproduces the paper's printed eigenvalues",
    ),
}


def names() -> list[str]:
    """Names of the built-in systems."""
    return list(_BUILTINS)


def describe() -> dict[str, str]:
    """Built-in name -> one-line description."""
    return {name: text for name, (_, text) in _BUILTINS.items()}


def get(name: str) -> MechanicalSystem:
    """The built-in system called `name` (see `names()`)."""
    try:
        factory, _ = _BUILTINS[name]
    except KeyError:
        raise ValueError(
            f"unknown system {name!r}; built-in systems are: {', '.join(_BUILTINS)}. "
            "A system of your own is given as path/to/file.py:function."
        ) from None
    return factory()


def load(spec: str) -> MechanicalSystem:
    """A built-in name, or `path/to/file.py:function` returning a `MechanicalSystem`."""
    if ":" not in spec or spec in _BUILTINS:
        return get(spec)
    path_text, _, function_name = spec.rpartition(":")
    path = Path(path_text)
    if not path.is_file():
        raise ValueError(f"cannot load {spec!r}: no file {path_text!r}.")
    module_spec = importlib.util.spec_from_file_location(f"lsm_ocp_user_{path.stem}", path)
    module = importlib.util.module_from_spec(module_spec)
    _run_user_code(spec, path, "importing it", lambda: module_spec.loader.exec_module(module))
    factory = getattr(module, function_name, None)
    if not callable(factory):
        available = [k for k, v in vars(module).items() if callable(v) and not k.startswith("_")]
        raise ValueError(
            f"cannot load {spec!r}: {path} has no function {function_name!r} "
            f"(callables there: {', '.join(available) or 'none'})."
        )
    system = _run_user_code(spec, path, f"calling {function_name}()", factory)
    if not isinstance(system, MechanicalSystem):
        raise ValueError(
            f"{spec!r} returned {type(system).__name__}, not a lsm_ocp.MechanicalSystem."
        )
    return system


def _run_user_code(spec, path, doing, call):
    """call(), with any error of the user's code (SystemExit included) as one ValueError
    that quotes it and says where in the user's file it was raised."""
    try:
        return call()
    except (KeyboardInterrupt, MemoryError):
        raise
    except BaseException as exc:  # the user's code may raise anything, sys.exit included
        frames = [
            f
            for f in traceback.extract_tb(exc.__traceback__)
            if Path(f.filename).resolve() == path.resolve()
        ]
        where = f" at {frames[-1].filename}:{frames[-1].lineno}" if frames else ""
        what = f"sys.exit({exc.code!r})" if isinstance(exc, SystemExit) else repr(exc)
        raise ValueError(
            f"cannot load {spec!r}: {doing} raised {what}{where}. Fix the model file; it must "
            "define a function that returns a lsm_ocp.MechanicalSystem."
        ) from None
