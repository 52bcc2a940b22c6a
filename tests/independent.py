"""Helpers shared by test modules: independent locations of events (by the variational
equations, not the collocation) and the example-robot-data URDFs (skipped when absent)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from lsm_ocp.model.urdf import example_robot_urdf
from lsm_ocp.numerics.shooting import brake_jacobian_determinant
from lsm_ocp.orbit.verify import floquet_multipliers


def minus_one_crossing(family, near, width=0.02):
    """The energy (J) within `width` of `near` where a multiplier pair of `family`'s
    orbits (`Family.mode_at`) passes -1, located by brentq to 1e-9 J on mu + 1/mu + 2
    of the multiplier closest to -1 (linear in E through the crossing, and stationary in
    mu at -1, so blind to the square-root splitting of the pair there). The multipliers
    are the eigenvalues of a monodromy of the variational equations by CVODES
    (`verify.floquet_multipliers`), not of the collocation's transfer."""

    def excess(energy):
        mode = family.mode_at(energy)
        multipliers = floquet_multipliers(family.system, mode.q0, mode.period)
        mu = multipliers[np.argmin(np.abs(multipliers + 1.0))]
        return float((mu + 1.0 / mu).real) + 2.0

    return brentq(excess, near - width, near + width, xtol=1e-9)


def shooting_branch_point(family, near, width=0.02):
    """The energy (J) within `width` of `near` where the shooting Jacobian
    d(p(T/2), V(q0)) / d(q0, T/2) of `family`'s orbits (`Family.mode_at`) is singular,
    by brentq to 1e-9 J on its determinant (`shooting.brake_jacobian_determinant`: CVODES
    flows, no collocation)."""
    params = family.system.param_vector()

    def determinant(energy):
        mode = family.mode_at(energy)
        return brake_jacobian_determinant(family.system, mode.q0, mode.period / 2, params)

    return brentq(determinant, near - width, near + width, xtol=1e-9)


def example_robot(relative: str):
    """A URDF of the example-robot-data wheel, or skip the test when it is absent."""
    path = example_robot_urdf(relative)
    if path is None:
        pytest.skip(f"{relative} of the example-robot-data wheel is not installed")
    return path
