"""The shooting confirmation of branch points integrates each mode's determinant once."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import lsm_ocp
from lsm_ocp.continuation import events


def test_each_modes_shooting_determinant_is_integrated_once(monkeypatch):
    """double-pendulum-s1 family 1 to 8 J: its branch point near 7.758 J is found as
    before, and no mode's shooting determinant is integrated twice."""
    integrated = []
    original = events.brake_jacobian_determinant

    def counted(system, q0, half_period, params, quarter=False):
        integrated.append((np.asarray(q0, dtype=float).tobytes(), float(half_period)))
        return original(system, q0, half_period, params, quarter=quarter)

    monkeypatch.setattr(events, "brake_jacobian_determinant", counted)
    system = lsm_ocp.library.get("double-pendulum-s1")
    family = lsm_ocp.trace_family(system, 1, 8.0, max_step=0.1, progress=False)
    assert family.branch_points == [pytest.approx(7.758, abs=1e-3)]
    assert integrated, "the sign change was confirmed by shooting"
    assert len(integrated) == len(set(integrated))


def test_a_rejected_change_checks_three_steps_with_four_determinants(monkeypatch):
    """A collocation sign change the shooting determinant does not confirm checks the
    step, the one before and the one after: four modes, each integrated once."""
    system = lsm_ocp.library.get("double-pendulum-s1")
    trace = SimpleNamespace(system=system, params=system.param_vector())
    family = lsm_ocp.trace_family(system, 1, 1.3, mesh=lsm_ocp.Mesh(), progress=False)
    modes = [family.mode_at(energy) for energy in (1.0, 1.1, 1.2, 1.3)]
    calls, original = [], events.brake_jacobian_determinant

    def counted(*args, **kwargs):
        calls.append(np.asarray(args[1], dtype=float).tobytes())
        return original(*args, **kwargs)

    monkeypatch.setattr(events, "brake_jacobian_determinant", counted)
    cache = events.BranchPoints().determinants
    steps = [(modes[1], modes[2]), (modes[0], modes[1]), (modes[2], modes[3])]
    for left, right in steps:  # the step, the one before, the one after
        assert not events._shooting_sign_changed(trace, left, right, cache)
    assert len(calls) == 4 == len(set(calls))
