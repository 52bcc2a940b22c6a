"""Joint limits against a configuration: which coordinates of a pose lie outside their
(lower, upper) limits, and rest positions that sit inside them.

    equilibrium_limit_problems(system, equilibrium)            # [] if inside every limit
    equilibrium_limit_problems(system, equilibrium, cli=True)  # suggestions as CLI flags

Limits are a system's `limits` ((n, 2), rad or m, +-inf where unlimited); the check
reads values only and knows nothing of how the equilibrium was found.
"""

from __future__ import annotations

import numpy as np

__all__ = ["equilibrium_limit_problems", "limit_midpoints", "outside_limits"]


def limit_midpoints(limits) -> np.ndarray:
    """The midpoints (n,) of `limits` (n, 2) (rad or m); 0 where a bound is infinite."""
    limits = np.asarray(limits, dtype=float).reshape(-1, 2)
    bounded = np.all(np.isfinite(limits), axis=1)
    return np.where(bounded, 0.5 * np.where(bounded[:, None], limits, 0.0).sum(axis=1), 0.0)


def outside_limits(limits, q) -> np.ndarray:
    """The indices of the coordinates of `q` (n,) outside `limits` (n, 2), bounds
    included as inside."""
    limits = np.asarray(limits, dtype=float).reshape(-1, 2)
    q = np.asarray(q, dtype=float).ravel()
    return np.flatnonzero((q < limits[:, 0]) | (q > limits[:, 1]))


def equilibrium_limit_problems(system, equilibrium, cli: bool = False) -> list[str]:
    """One sentence per problem of the `equilibrium` (n,) of `system` against the joint
    limits: [] if every coordinate lies within its limits, else one sentence naming
    each joint outside, its value and limits, then (for a system with a ``rest_angle``
    parameter of n values) rest positions that move it inside: the limits' midpoints
    for those joints, the other rest positions kept. Suggestions are Python keywords,
    or lsm-ocp flags if `cli`."""
    outside = outside_limits(system.limits, equilibrium)
    if outside.size == 0:
        return []
    names = system.coordinates
    units = system.units
    parts = [
        f"{names[i]} = {float(equilibrium[i]):.4g} {units[i]} outside "
        f"[{system.limits[i, 0]:.4g}, {system.limits[i, 1]:.4g}]"
        for i in outside
    ]
    problems = [
        "the equilibrium lies outside the joint limits ("
        + "; ".join(parts)
        + "): it is not a pose the robot can take, and the modes around it leave the limits"
    ]
    suggestion = _rest_suggestion(system, outside, cli)
    if suggestion:
        problems.append(suggestion)
    return problems


def _rest_suggestion(system, outside, cli: bool) -> str:
    """The sentence suggesting rest positions inside the limits, or "" without a
    ``rest_angle`` parameter of one value per coordinate."""
    params = system.params
    rest = np.asarray(params.get("rest_angle", ()), dtype=float).ravel()
    if rest.size != system.n:
        return ""
    moved = rest.copy()
    moved[outside] = limit_midpoints(system.limits)[outside]
    numbers = ",".join(f"{v:.4g}" for v in moved)
    if cli:
        every, some = "--rest-angle mid", f"--rest-angle {numbers}"
    else:
        every, some = 'rest_angle="mid"', f"rest_angle=[{numbers.replace(',', ', ')}]"
    return (
        "put the springs' rest positions inside the limits so that the equilibrium moves "
        f"there: {every} (every limit's midpoint), or {some} (the midpoints of the joints "
        "outside), or the robot's own ready pose"
    )
