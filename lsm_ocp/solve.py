"""`solve_mode`: one brake trajectory at one energy, by continuation or by a direct solve.

By default it arrives by continuation from the linear limit (`mode_by_continuation`:
`trace_family` with large steps and all its guards), so that the result is the member
of the family asked for; `method="direct"` is the guarded cold solve of
`orbit.direct.solve_direct`. It sits above the continuation, which uses the direct solve
for its first mode.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

from .checks import check_mesh, check_mode, positive
from .continuation.options import ContinuationOptions
from .continuation.trace import trace_family
from .errors import SolveError
from .model.analysis import analyze, warn_if_resonant
from .model.system import MechanicalSystem
from .numerics.collocation import Mesh
from .orbit.direct import mode_through_equilibrium, solve_direct
from .orbit.mode import Mode

__all__ = ["PATH_STEPS", "mode_by_continuation", "solve_mode"]


def solve_mode(
    system,
    mode: int = 1,
    energy: float | None = None,
    rosenberg: bool = False,
    mesh: Mesh | None = None,
    guess: Mode | None = None,
    solver_options: dict | None = None,
    method: str = "auto",
    options: ContinuationOptions | None = None,
    progress: bool = True,
) -> Mode:
    """The brake trajectory of linear mode `mode` (1 = lowest) at `energy` J above qbar.

    Parameters
    ----------
    system : MechanicalSystem (its current parameter values are used)
    mode : int, 1..n
    energy : float > 0, J above the equilibrium energy
    rosenberg : solve the quarter-period problem q(T/4) = qbar (Rosenberg modes). On a
        system where Rosenberg manifolds are not predicted this warns and looks for an
        isolated mode through qbar with the energy free near `energy`; the result's
        `rosenberg_found` says whether one was found.
    mesh : Mesh; by default `Mesh()` (10 Legendre intervals of degree 6 per half period),
        doubled up to 256 intervals while the independent closure exceeds
        options.verify.closure_tol (1e-8 by default; a mesh given here is used as it is)
    guess : a Mode to start from; default the linear mode (T/2 = pi / w, its amplitude
        from the energy)
    solver_options : IPOPT/CasADi options merged over the defaults
    method : "auto" (default): without a guess, arrive by continuation from the linear
        limit (`mode_by_continuation`, kept by the system), so that the result is the
        member of Eigenmanifold `mode` at `energy`; with a guess, solve from it. "direct": the
        cold solve from the linear mode (or the guess) alone; its membership of the
        family is established only near the linear limit (`Mode.on_family`).
        "continuation": always by continuation.
    options : `ContinuationOptions` (max_step energy / PATH_STEPS); `verify` verifies the result
    progress : True (default, as `trace_family`'s): the progress of its trace on stderr

    The direct solve is guarded against known traps (`lsm_ocp.orbit.direct`: a zero or
    negative duration, several traversals, another mode or branch, sliding to the
    equilibrium), each reported in `Mode.problems`, or raised.

    Returns a `Mode` (a function of the arguments and parameter values only) whose
    `verification` is an independent integration (`verify_orbit`), with its Floquet
    `multipliers`, `path` (how it was reached) and `on_family`: False (with a warning)
    where its membership of the family could not be established. SolveError where the
    family does not reach `energy` (its stop says why).
    """
    mode, energy = _check_request(system, mode, energy, mesh, method)
    report, checks = analyze(system), (options or ContinuationOptions()).verify
    warn_if_resonant(report, mode)
    if rosenberg and not report.rosenberg_predicted:
        _warn_not_predicted(system, report, energy)
        base = solve_mode(
            system, mode, energy, False, mesh, guess, solver_options, "auto", options, progress
        )
        return mode_through_equilibrium(system, base, guess, solver_options, checks)
    if method == "continuation" or (method == "auto" and guess is None):
        return mode_by_continuation(system, mode, energy, rosenberg, mesh, options, progress)
    return solve_direct(system, mode, energy, rosenberg, mesh, guess, solver_options, checks)


def _warn_not_predicted(system, report, energy) -> None:
    """The warning of a Rosenberg solve where the manifolds are not predicted (at the
    caller of `solve_mode`)."""
    warnings.warn(
        f"{system.name}: Rosenberg manifolds are not predicted ({report.rosenberg_reason}); "
        f"looking for an isolated mode through the equilibrium near E = {energy:g} J.",
        stacklevel=3,
    )


def _check_request(system, mode, energy, mesh, method):
    """(mode, energy) checked, and the mesh and method; lsm_ocp's TypeError or ValueError
    for a bad argument."""
    if not isinstance(system, MechanicalSystem):
        raise TypeError(f"system must be a lsm_ocp.MechanicalSystem, got {type(system).__name__}.")
    if mesh is not None:
        check_mesh(mesh)
    checked = check_mode(mode, system), positive("energy", energy, "J above the equilibrium")
    if method not in ("auto", "direct", "continuation"):
        raise ValueError(f'method must be "auto", "direct" or "continuation", got {method!r}.')
    return checked


# -- single modes by continuation -------------------------------------------------------------

PATH_STEPS = 8  # the path's largest step is energy / PATH_STEPS


def mode_by_continuation(
    system, mode: int, energy: float, rosenberg=False, mesh=None, options=None, progress=True
) -> Mode:
    """The member of Eigenmanifold `mode` at `energy` (J), reached by continuation from
    the linear limit (`trace_family` to `energy`, largest step energy / PATH_STEPS, every
    guard; `progress` as `trace_family`'s). The result is kept by the system
    (`MechanicalSystem.cached`) under (parameter values, mode, rosenberg, mesh, energy,
    options): it depends on the request alone (not on `progress`), and each call returns
    a copy. SolveError if the family ends first."""
    options = replace(options or ContinuationOptions(), max_step=energy / PATH_STEPS)
    params = tuple(system.param_vector())
    key = ("mode_by_continuation", params, mode, bool(rosenberg), mesh, float(energy), options)
    found = system.cached(
        __name__,
        key,
        lambda: _mode_by_path(system, mode, energy, rosenberg, mesh, options, progress),
    )
    return replace(found)


def _mode_by_path(system, mode, energy, rosenberg, mesh, options, progress) -> Mode:
    """`mode_by_continuation`, computed: the family traced to `energy`, its last mode."""
    family = trace_family(system, mode, energy, rosenberg, mesh, progress=progress, options=options)
    if not len(family) or family.energies.max() < energy * (1 - 1e-12):
        reached = family.energies.max() if len(family) else 0.0
        raise SolveError(
            f"{system.name}: the family of mode {mode} ends at E = {reached:.6g} J, below "
            f"{energy:g} J ({family.stop_reason}). solve_mode(..., method='direct') tries a "
            "cold solve, which may land on another family."
        )
    if energy < family.energies.min():  # below where the path starts: the linear limit
        return solve_direct(system, mode, energy, rosenberg, mesh, verify_options=options.verify)
    last = family.modes[-1]
    found = last if last.energy == energy else family.mode_at(energy)
    path = {"method": "continuation", "modes": len(family), "max_step": family.max_step}
    return replace(found, path=path, on_family=True)
