"""The corrector's cost, step by step, and what compiling its linearisation would give.

    python benchmarks/corrector.py [--jit]

One Newton iteration of the condensed corrector (`ModeProblem.newton`) is a chord step
(`ModeProblem.newton_step`: the residual, the solve of the (2n + 1) reduced system and
the grid step) and, when the chord stalls, a fresh Jacobian (`ModeProblem.linearized`):
the linearisation (`Collocation.linearize`: one CasADi call for F, dF/dx, dF/dxdot at
every collocation point, then numpy assembly), the condensation (`Collocation.condense`:
the N interval blocks inverted by one batched numpy call) and the accumulation of the
knot transfers. Each is timed on a
solution of workload (a) (double-pendulum-s1, `Mesh()`) and (b) (pendulum-5-paper, 40
intervals, the mesh most of its modes need).

The alternative measured against linearise + condense: one CasADi Function per interval
returning (phi, psi, B^-1, B^-1 [A, c]), mapped over the intervals and called through
the buffer interface, (i) as an SX expression evaluated by CasADi's virtual machine and,
with `--jit`, (ii) compiled by gcc (`jit=True`; the compile time is printed: it is paid
once per model and mesh unless cached on disk; skipped above JIT_MAX_INSTRUCTIONS). And
the whole correction of a continuation step against CasADi's own compiled Newton
(`casadi.rootfinder`) on the uncondensed square system.
"""

from __future__ import annotations

import argparse
import time

import casadi as cs
import numpy as np

import lsm_ocp
from lsm_ocp.continuation.family import unknowns_on
from lsm_ocp.model.analysis import analyze
from lsm_ocp.numerics.calls import BufferedFunction
from lsm_ocp.numerics.collocation import Mesh
from lsm_ocp.orbit.problem import duration_box, mode_problem

CASES = (("double-pendulum-s1", 1, 5.0, None), ("pendulum-5-paper", 1, 5.0, 40))
REPEATS = 200
JIT_MAX_INSTRUCTIONS = 100_000  # gcc took 398 s on the 5-link's 721191 instructions


def per_call(function, repeats=REPEATS) -> float:
    """Mean wall milliseconds of `function()` over `repeats` calls (after one warm-up)."""
    function()
    started = time.perf_counter()
    for _ in range(repeats):
        function()
    return 1e3 * (time.perf_counter() - started) / repeats


def interval_function(system, collocation, jit: bool) -> cs.Function:
    """(block (nx, d + 1), h, params) -> (phi, psi, B^-1, B^-1 [A, c]) of one interval, as
    `Collocation.condense` computes them (B, A, c: the defects' derivatives in the
    interval's collocation points, its knot and T)."""
    nx, d, N = collocation.nx, collocation.mesh.degree, collocation.mesh.intervals
    block = cs.SX.sym("block", nx, d + 1)
    h, params = cs.SX.sym("h"), cs.SX.sym("params", collocation.n_params)
    slopes = cs.mtimes(block, cs.DM(collocation.derivative_weights))
    dynamics = system.implicit_dynamics
    defects = cs.vertcat(
        *[h * dynamics(block[:, j + 1], slopes[:, j] / h, params) for j in range(d)]
    )
    B = cs.jacobian(defects, cs.vec(block[:, 1:]))
    knot_and_duration = cs.horzcat(cs.jacobian(defects, block[:, 0]), cs.jacobian(defects, h) / N)
    inverse = cs.solve(B, cs.SX.eye(d * nx))
    solved = cs.mtimes(inverse, knot_and_duration)
    weights = collocation.end_weights
    ends = sum(weights[1 + j] * solved[j * nx : (j + 1) * nx, :] for j in range(d))
    outputs = [weights[0] * cs.SX.eye(nx) - ends[:, :nx], -ends[:, nx], inverse, solved]
    options = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"]}} if jit else {}
    return cs.Function("condensed_interval", [block, h, params], outputs, options)


def measure(name, mode, energy, intervals, jit) -> None:
    system = lsm_ocp.library.get(name)
    report = analyze(system)
    found = lsm_ocp.solve_mode(system, mode, energy)
    mesh = Mesh(intervals=intervals) if intervals else Mesh()
    problem = mode_problem(system, mesh)
    P = problem.nlp_params(energy, report.equilibrium_energy, report.equilibrium, found.params)
    w = unknowns_on(problem, report, found)
    w = problem.newton(w, P, duration_box(problem, w)).unknowns
    collocation = problem.collocation
    (X,), durations, _ = problem.unpack(w)
    theta = found.params
    linearization = collocation.linearize(X, durations[0], theta)
    transfer = collocation.condense(linearization)
    jacobian = problem.linearized(w, P)
    steps = {
        "residual + reduced solve (newton_step)": per_call(
            lambda: problem.newton_step(jacobian, w, P)
        ),
        "linearize (CasADi call + assembly)": per_call(
            lambda: collocation.linearize(X, durations[0], theta)
        ),
        "condense (batched numpy inverse)": per_call(lambda: collocation.condense(linearization)),
        "accumulate": per_call(transfer.accumulate),
        "linearized(): all of the Jacobian": per_call(lambda: problem.linearized(w, P)),
    }
    N, width = mesh.intervals, collocation.width
    blocks = X[:, : N * width]
    print(f"\n{name}, {N} intervals, {problem.n_unknowns} unknowns: ms per call")
    for step, ms in steps.items():
        print(f"  {step:40s} {ms:8.3f}")
    numpy_ms = (
        steps["linearize (CasADi call + assembly)"] + steps["condense (batched numpy inverse)"]
    )
    variants = [("SX, CasADi virtual machine", False)] + (
        [("SX, gcc -O1 (jit)", True)] if jit else []
    )
    for label, compiled in variants:
        started = time.perf_counter()
        function = interval_function(system, collocation, compiled)
        if compiled and function.n_instructions() > JIT_MAX_INSTRUCTIONS:
            print(f"  {label}: not compiled ({function.n_instructions()} instructions)")
            continue
        mapped = BufferedFunction(function.map("condensed_intervals", "serial", N, [1, 2], []))
        mapped(blocks, durations[0] / N, theta)
        build = time.perf_counter() - started
        ms = per_call(lambda m=mapped: m(blocks, durations[0] / N, theta))
        print(
            f"  linearize + condense as one Function, {label}: {ms:.3f} ms "
            f"({numpy_ms / ms:.2f}x numpy's {numpy_ms:.3f} ms), "
            f"{function.n_instructions()} instructions, built in {build:.2f} s"
        )
    compare_rootfinder(problem, w, P)


def compare_rootfinder(problem, w, P) -> None:
    """A continuation step's correction (from the solution at E to the one at E + 1 %):
    `ModeProblem.newton` (chord steps on the Jacobian kept from the last solve) against
    CasADi's compiled Newton (`casadi.rootfinder`, plugin "newton": the sparse Jacobian of
    the whole square system, factorised by CasADi each iteration)."""
    target = P.with_energy(1.01 * P.energy)
    box = duration_box(problem, w)
    ours = per_call(lambda: problem.newton(w, target, box, reuse=True), repeats=20)
    started = time.perf_counter()
    rootfinder = cs.rootfinder("brake", "newton", problem.residual, {"abstol": 1e-10})
    build = time.perf_counter() - started
    theirs = per_call(lambda: rootfinder(w, target.vector()), repeats=20)
    residual = np.array(problem.residual(rootfinder(w, target.vector()), target.vector())).ravel()
    print(
        f"  correction of a 1 % energy step: ModeProblem.newton {ours:.2f} ms, "
        f"casadi.rootfinder 'newton' {theirs:.2f} ms ({ours / theirs:.2f}x; its residual "
        f"{np.max(np.abs(residual)):.1e}; built in {build:.2f} s)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jit", action="store_true", help="also compile with gcc (slow)")
    arguments = parser.parse_args()
    for case in CASES:
        measure(*case, arguments.jit)


if __name__ == "__main__":
    main()
