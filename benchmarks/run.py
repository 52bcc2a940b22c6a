"""Benchmark suite: lsm_ocp against classic shooting, and how its cost scales.

    python benchmarks/run.py [--json] [--quick] [--only a,b,c,d] [--alone]

(a) double-pendulum-s1, family 1 to 10 J at max_step = 0.1, and
(b) pendulum-5-paper, families 1..5 to 20 J at max_step = 0.5: lsm_ocp.trace_family
    first, then the shooting baselines of benchmarks/baseline_shooting.py ("plain":
    scipy DOP853 on numpy fields; "tuned": CasADi + CVODES) on exactly the energies of
    lsm_ocp's families, each from the linear mode at the first energy. Every mode of
    every method is verified by lsm_ocp.verify_orbit inside the timings, alike (see
    verify_like_lsm_ocp). (b) also runs lsm_ocp.trace_families on all cores.
    (a) also gets its estimated limit per mode (`estimated_limit`): one factorisation
    of the condensed system and one Newton step at each of lsm_ocp's modes, plus the
    batched verification of all of them (`lsm_ocp.verify_orbits`) divided by their number.
(c) n-link pendulums, n = 2, 3, 5, 8, 12, 16, 20, and the UR5 arm of example-robot-data
    (6 joints, springs in every joint; when lsm_ocp[urdf] and the wheel are installed),
    family 1 to 1 J on the fixed mesh Mesh(): model and solver build, time per mode
    (build, solve, verify, locate, other), exponent in n over the n-link rows only.
(d) double-pendulum-s1 family 1 to 2 J on fixed meshes of N = 20, 40, 80, 160
    intervals: time per mode, worst closure, and the exponent in N.

Wall seconds by time.perf_counter; CPU seconds by time.process_time plus the CPU of
finished child processes (the workers of trace_families). Each method gets a fresh
system, so every build is inside its times (after one untimed warm-up of each method,
see warm_up). lsm_ocp's time is split by its own
Family.timings: "solve" (Newton, IPOPT), "verify" (independent integration, and the
re-solve on a finer mesh where it fails), "locate" (the test functions' slopes and
checks at every step, and the location of branch points, stability events, folds and
equilibrium crossings: work the baselines do not do; "events" counts the special
points found, "locate solves" the corrector solves spent locating them), "build"
(collocation problems; the first one is built, and timed, before the trace starts);
"other" is the rest of the wall time (linear analysis, predictors, bookkeeping).
Family.timings holds wall seconds only, so the split is in wall seconds; CPU seconds
are reported in total (per row, per mode).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import os
import platform
import resource
import subprocess
import time
from collections import Counter
from pathlib import Path

import casadi
import numpy as np
import scipy
from baseline_shooting import PLAIN_TOL, TIGHTER, TUNED_TOL, resolve, trace_shooting

import lsm_ocp
from lsm_ocp.model.urdf import example_robot_urdf
from lsm_ocp.orbit.problem import mode_problem

CLOSURE_TOL = 1e-8  # verified accuracy every mode of every method must reach
STRENGTHS = ("plain", "tuned")
# baseline wall s / lsm_ocp wall s, at least, per workload (issue 18: 2x tuned for (a), 3x for (b))
TARGET_RATIOS = {"a": {"plain": 20.0, "tuned": 2.0}, "b": {"plain": 20.0, "tuned": 2.0}}
TARGET_EXPONENTS = {"c": 3.0, "d": 1.25}  # time per mode vs n: O(n^3); vs N: about O(N)
TARGET_BUILD_SECONDS, TARGET_BUILD_DOF = 2.0, 5  # solver build under 2 s for n <= 5
PER_MODE_ACTIVITIES = ("build", "solve", "verify", "locate")  # of Family.timings, (c), (d)
LIMIT_WORKLOAD = "a"  # the workload whose estimated limit per mode is reported
UR5_SPRINGS = {  # as studies/robot_arm.py and tests/test_urdf.py: a family to 1 J
    "stiffness": [300.0, 600.0, 300.0, 40.0, 40.0, 10.0],
    "rest_angle": [0.0, -1.2, 1.2, 0.0, 0.0, 0.0],
}

FULL = {
    "a": {"system": "double-pendulum-s1", "modes": (1,), "energy_max": 10.0, "max_step": 0.1},
    "b": {
        "system": "pendulum-5-paper",
        "modes": (1, 2, 3, 4, 5),
        "energy_max": 20.0,
        "max_step": 0.5,
    },
    "c": {"sizes": (2, 3, 5, 8, 12, 16, 20), "energy_max": 1.0, "max_step": 0.1, "arm": True},
    "d": {"sizes": (20, 40, 80, 160), "energy_max": 2.0, "max_step": 0.2},
}
QUICK = {
    "a": {**FULL["a"], "energy_max": 1.0},
    "b": {**FULL["b"], "modes": (1, 2), "energy_max": 2.0},
    "c": {**FULL["c"], "sizes": (2, 3), "energy_max": 0.3, "arm": False},
    "d": {**FULL["d"], "sizes": (20, 40), "energy_max": 0.5, "max_step": 0.1},
}


# -- measuring ------------------------------------------------------------------------------


def cpu_seconds() -> float:
    """CPU seconds of this process and of its finished (waited-for) children."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def measured(function, *args, **kwargs):
    """(result, wall s, CPU s) of one call."""
    wall, cpu = time.perf_counter(), cpu_seconds()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - wall, cpu_seconds() - cpu


def warm_up() -> None:
    """Run each method once on a tiny family, untimed: the process's one-time costs
    (loading CasADi's IPOPT and CVODES plugins, starting BLAS) are then billed to none."""
    family = lsm_ocp.trace_family(
        lsm_ocp.library.get("double-pendulum-s1"), 1, 0.05, progress=False
    )
    for strength in STRENGTHS:
        trace_shooting(lsm_ocp.library.get("double-pendulum-s1"), 1, family.energies, strength)


def machine() -> dict:
    """Platform, CPU model, cores, versions, date, commit and the load average now."""
    cpuinfo = Path("/proc/cpuinfo")
    models = [
        line.split(":", 1)[1].strip()
        for line in (cpuinfo.read_text().splitlines() if cpuinfo.exists() else [])
        if line.startswith("model name")
    ]
    try:
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "date": time.strftime("%Y-%m-%d %H:%M %Z"),
        "platform": platform.platform(),
        "cpu": models[0] if models else platform.processor() or "unknown",
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "lsm_ocp": f"{lsm_ocp.__version__} ({commit})",
        "load_average": [round(x, 2) for x in os.getloadavg()],
        # BLAS threads: the condensation's batched inverses (n >= 12) slow down many
        # times over with two OpenBLAS threads on a loaded two-core machine
        "blas_threads": {
            k: os.environ.get(k, "unset") for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
        },
    }


def slope(sizes, seconds) -> float:
    """Least-squares exponent p of seconds ~ size^p (log-log slope); nan where a time is
    not positive (an activity that took no time at some size)."""
    seconds = np.asarray(seconds, dtype=float)
    if np.any(~(seconds > 0)):
        return float("nan")
    return float(np.polyfit(np.log(sizes), np.log(seconds), 1)[0])


def unverified(closures) -> int:
    return int(np.sum(~(np.asarray(closures) <= CLOSURE_TOL)))


# -- (a), (b): lsm_ocp against shooting -------------------------------------------------------


def per_verified_mode(wall, cpu, closures) -> dict:
    """Wall and CPU seconds per mode verified (closure within CLOSURE_TOL)."""
    verified = len(closures) - unverified(closures)
    return {
        "wall_per_verified_s": wall / verified if verified else float("nan"),
        "cpu_per_verified_s": cpu / verified if verified else float("nan"),
    }


def family_row(workload, method, modes, closures, wall, cpu, split, notes) -> dict:
    """One row of the comparison table; `split`: seconds per activity (None if unknown)."""
    known = [v for v in split.values() if v is not None]
    return {
        "workload": workload,
        "method": method,
        "modes": modes,
        "wall_s": wall,
        "cpu_s": cpu,
        "modes_per_s": modes / wall,
        "s_per_mode": wall / modes if modes else float("nan"),
        **per_verified_mode(wall, cpu, closures),
        **{f"{name}_s": value for name, value in split.items()},
        "other_s": wall - sum(known) if known else None,
        "worst_closure": float(np.max(closures)) if len(closures) else float("nan"),
        "unverified": unverified(closures),
        "notes": notes,
    }


def lsm_ocp_notes(families) -> list[str]:
    """What each family found besides its modes, and why it stopped early."""
    notes = []
    for family in families:
        found = {
            "branch points": family.branch_points,
            "modes through qbar": family.equilibrium_crossings,
            "folds": family.folds,
        }
        found = [f"{k} at {', '.join(f'{e:.4g}' for e in v)} J" for k, v in found.items() if v]
        meshes = Counter(m.mesh.intervals for m in family.modes)
        if len(meshes) > 1:
            found.append(
                "modes per mesh: " + ", ".join(f"{n} on N = {k}" for k, n in meshes.items())
            )
        escalated = Counter(
            f"{m.verification.method} {m.verification.rtol:g}"
            for m in family.modes
            if m.verification.method != "cvodes"
        )
        if escalated:
            found.append(
                "verified only by " + ", ".join(f"{k} ({n})" for k, n in escalated.items())
            )
        if family.stop.kind is not lsm_ocp.StopKind.REACHED:
            found.append(f"stop: {family.stop_reason}")
        if found:
            notes.append(f"mode {family.mode}: {'; '.join(found)}")
    return notes


def lsm_ocp_row(workload, method, families, wall, cpu, build=None) -> dict:
    """A row for lsm_ocp families; `build`: seconds of the solver built before the trace."""
    closures = np.concatenate([f.closures for f in families])
    split = {"build": None, "solve": None, "verify": None, "locate": None}
    if build is not None:  # serial: the families' timings add up to the wall time
        split = {name: sum(f.timings.get(name, 0.0) for f in families) for name in split}
        split["build"] += build
    row = family_row(
        workload, method, closures.size, closures, wall, cpu, split, lsm_ocp_notes(families)
    )
    points = [p for f in families for p in f.special_points]
    row["events"] = len(points)
    row["locate_solves"] = sum(int(p.data.get("solves", 0)) for p in points)
    return row


def increasing_prefix(energies) -> np.ndarray:
    """The energies up to the first that does not increase: shooting continues in energy
    only, while lsm_ocp passes folds (where the family turns back in energy)."""
    drops = np.flatnonzero(np.diff(energies) <= 0)
    return energies[: drops[0] + 1] if drops.size else energies


def verify_like_lsm_ocp(system, strength, result) -> None:
    """Re-verify, inside the baseline's time, each of its modes that trace_shooting's check
    (CVODES at 1e-12) does not close within CLOSURE_TOL, as lsm_ocp verifies its own modes:
    verify_orbit with method "auto" (that same check first, then DOP853 at tighter
    tolerances, for unstable orbits); a mode that still fails is re-solved with the
    integrator at 1e-13, then 1e-14 (as lsm_ocp polishes such brake points by shooting at
    tight tolerances), and checked again. Updates "q0", "half_periods", "closures",
    "solve_seconds", "verify_seconds" and "escalated" ((E, first closure, final closure,
    integrator tolerance of the final solve))."""
    qbar, params = lsm_ocp.analyze(system).equilibrium, system.param_vector()
    result["escalated"], shooters = [], {}
    for index, closure in enumerate(result["closures"]):
        if closure <= CLOSURE_TOL:
            continue
        energy, q0, half = (result[k][index] for k in ("energies", "q0", "half_periods"))
        started = time.perf_counter()
        check = lsm_ocp.verify_orbit(system, q0, 2 * half, qbar, params, method="auto")
        result["verify_seconds"] += time.perf_counter() - started
        tol = TUNED_TOL if strength == "tuned" else PLAIN_TOL
        for tighter in TIGHTER:
            if check.closure_error <= CLOSURE_TOL:
                break
            started = time.perf_counter()
            solved = resolve(system, strength, energy, q0, half, tighter, shooters)
            result["solve_seconds"] += time.perf_counter() - started
            if solved is None:
                break
            (q0, half), tol = solved, tighter
            started = time.perf_counter()
            check = lsm_ocp.verify_orbit(system, q0, 2 * half, qbar, params, method="auto")
            result["verify_seconds"] += time.perf_counter() - started
        result["q0"][index], result["half_periods"][index] = q0, half
        result["closures"][index] = check.closure_error
        result["escalated"].append((energy, closure, check.closure_error, tol))


def shooting_notes(family, result) -> list[str]:
    """Where the baseline got less work than lsm_ocp, failed, or needed a tighter check."""
    notes = []
    given = len(increasing_prefix(family.energies))
    if given < len(family):
        notes.append(
            f"mode {family.mode}: given the first {given} of {len(family)} energies "
            "(lsm_ocp's family turns back in energy there)"
        )
    if result["failed_energy"] is not None:
        notes.append(
            f"mode {family.mode}: Newton failed at E = {result['failed_energy']:.6g} J "
            f"after {result['modes']} of {len(family)} modes"
        )
    if result["escalated"]:
        checks = ", ".join(
            f"{e:.4g} J {a:.1e} -> {b:.1e} (solved at {tol:g})"
            for e, a, b, tol in result["escalated"]
        )
        notes.append(f"mode {family.mode}: closure over 1e-8 at CVODES 1e-12, re-checked: {checks}")
    return notes


def shooting_row(workload, strength, system_name, families) -> dict:
    """Shoot every family's energies with the baseline of `strength`, on a fresh system."""

    def shoot_all():
        system = lsm_ocp.library.get(system_name)
        results = []
        for family in families:
            result = trace_shooting(
                system, family.mode, increasing_prefix(family.energies), strength
            )
            verify_like_lsm_ocp(system, strength, result)
            results.append(result)
        return results

    results, wall, cpu = measured(shoot_all)
    notes = [n for f, r in zip(families, results, strict=True) for n in shooting_notes(f, r)]
    split = {
        "build": None,
        "solve": sum(r["solve_seconds"] for r in results),
        "verify": sum(r["verify_seconds"] for r in results),
        "locate": None,
    }
    closures = np.concatenate([r["closures"] for r in results])
    modes = sum(r["modes"] for r in results)
    return family_row(workload, f"shooting {strength}", modes, closures, wall, cpu, split, notes)


def compare_families(key, system, modes, energy_max, max_step, options=None) -> list[dict]:
    """Workloads (a), (b): lsm_ocp (serially, and in parallel for several families), then
    both shooting strengths on lsm_ocp's energies; ratios to serial lsm_ocp's times."""
    workload = f"({key}) {system} {','.join(map(str, modes))} to {energy_max:g} J"
    options = {
        "energy_max": energy_max,
        "max_step": max_step,
        "progress": False,
        "options": options,
    }

    def trace_serially():
        model = lsm_ocp.library.get(system)
        _, build, _ = measured(mode_problem, model)
        return build, [lsm_ocp.trace_family(model, mode, **options) for mode in modes]

    (build, families), wall, cpu = measured(trace_serially)
    reference = lsm_ocp_row(workload, "lsm_ocp", families, wall, cpu, build)
    rows = [reference]
    if len(modes) > 1:
        workers = min(len(modes), os.cpu_count() or 1)
        parallel, wall, cpu = measured(
            lsm_ocp.trace_families, system, modes, workers=workers, **options
        )
        rows.append(lsm_ocp_row(workload, f"lsm_ocp {workers} workers", parallel, wall, cpu))
    rows += [shooting_row(workload, strength, system, families) for strength in STRENGTHS]
    for row in rows:
        row["wall_ratio"] = row["wall_s"] / reference["wall_s"]
        row["cpu_ratio"] = row["cpu_s"] / reference["cpu_s"]
    if key == LIMIT_WORKLOAD:
        reference["limit"] = estimated_limit(system, families, reference)
    return rows


def estimated_limit(system_name, families, reference) -> dict:
    """The issue's estimated limit per mode of a family trace, at lsm_ocp's own modes:
    one factorisation of the condensed system (`ModeProblem.linearized`) and one Newton
    step on it (the residual and `CondensedJacobian.solve`, by `newton_step`) per mode,
    plus one batched integration per mode (`lsm_ocp.verify_orbits` over all the modes at
    once, divided by their number; its integrator built by an untimed first call).
    Returns wall and CPU ms per mode of each part and of the limit, lsm_ocp's ms per
    verified mode and the ratios (lsm_ocp / limit)."""
    system = lsm_ocp.library.get(system_name)
    report, params = lsm_ocp.analyze(system), system.param_vector()
    modes = [m for f in families for m in f.modes]
    problems = {m.mesh: mode_problem(system, m.mesh, m.kind) for m in modes}  # untimed
    points = []
    for mode in modes:
        problem = problems[mode.mesh]
        P = problem.nlp_params(mode.energy, report.equilibrium_energy, report.equilibrium, params)
        points.append((problem, np.asarray(mode.unknowns, dtype=float), P))

    def factorise_all():
        for problem, w, P in points:
            problem.newton_step(problem.linearized(w, P), w, P)

    q0s = np.array([m.q0 for m in modes])
    periods = np.array([m.period for m in modes])

    def integrate_all():
        return lsm_ocp.verify_orbits(system, q0s, periods, report.equilibrium, params)

    integrate_all()  # builds the stacked integrator of this size (not part of the limit)
    _, factor_wall, factor_cpu = measured(factorise_all)
    _, batch_wall, batch_cpu = measured(integrate_all)
    count = len(modes)
    limit = {
        "modes": count,
        "factorise_ms_per_mode": 1e3 * factor_wall / count,
        "factorise_cpu_ms_per_mode": 1e3 * factor_cpu / count,
        "integrate_ms_per_mode": 1e3 * batch_wall / count,
        "integrate_cpu_ms_per_mode": 1e3 * batch_cpu / count,
        "limit_ms_per_mode": 1e3 * (factor_wall + batch_wall) / count,
        "limit_cpu_ms_per_mode": 1e3 * (factor_cpu + batch_cpu) / count,
        "lsm_ocp_ms_per_verified": 1e3 * reference["wall_per_verified_s"],
        "lsm_ocp_cpu_ms_per_verified": 1e3 * reference["cpu_per_verified_s"],
    }
    limit["ratio"] = limit["lsm_ocp_ms_per_verified"] / limit["limit_ms_per_mode"]
    limit["cpu_ratio"] = limit["lsm_ocp_cpu_ms_per_verified"] / limit["limit_cpu_ms_per_mode"]
    return limit


# -- (c), (d): cost per mode ----------------------------------------------------------------


def per_mode_row(
    workload, size, build_model, mesh, energy_max, max_step, fit=True, options=None
) -> dict:
    """Build a fresh system and its solver, then trace family 1 on the fixed `mesh`;
    `fit`: the row enters the fitted exponents (the arm of (c) does not)."""
    system, model_s, _ = measured(build_model)
    problem, build_s, _ = measured(mode_problem, system, mesh)
    family, wall, cpu = measured(
        lsm_ocp.trace_family,
        system,
        1,
        energy_max,
        mesh=mesh,
        max_step=max_step,
        progress=False,
        options=options,
    )
    count = len(family)
    activities = {k: family.timings.get(k, 0.0) / count for k in PER_MODE_ACTIVITIES}
    return {
        "workload": workload,
        "size": size,
        "fit": fit,
        "unknowns": problem.n_unknowns,
        "modes": count,
        "model_s": model_s,
        "build_s": build_s,
        **{f"{k}_per_mode_s": v for k, v in activities.items()},
        "other_per_mode_s": wall / count - sum(activities.values()),
        "wall_per_mode_s": wall / count,
        "cpu_per_mode_s": cpu / count,
        "worst_closure": float(np.max(family.closures)),
        "unverified": unverified(family.closures),
        "notes": lsm_ocp_notes([family]),
    }


def scaling_in_dof(key, sizes, energy_max, max_step, arm=False, options=None) -> list[dict]:
    """Workload (c): n-link pendulums on Mesh(); with `arm`, also the UR5 (size 6, not
    fitted) where it can be loaded."""
    workload = f"({key}) pendulum-n 1 to {energy_max:g} J, Mesh()"
    rows = [
        per_mode_row(
            workload,
            n,
            lambda n=n: lsm_ocp.library.n_link_pendulum(n),
            lsm_ocp.Mesh(),
            energy_max,
            max_step,
            options=options,
        )
        for n in sizes
    ]
    extra = all(importlib.util.find_spec(name) for name in ("adam", "liecasadi"))
    path = example_robot_urdf() if arm and extra else None
    if path is not None:
        row = per_mode_row(
            f"({key}) ur5 (URDF) 1 to {energy_max:g} J, Mesh()",
            6,
            lambda: lsm_ocp.from_urdf(path, **UR5_SPRINGS, name="ur5-benchmark"),
            lsm_ocp.Mesh(),
            energy_max,
            max_step,
            fit=False,
            options=options,
        )
        rows.append(row)
    return rows


def scaling_in_mesh(key, sizes, energy_max, max_step, options=None) -> list[dict]:
    """Workload (d): double-pendulum-s1 on Mesh(intervals=N)."""
    workload = f"({key}) double-pendulum-s1 1 to {energy_max:g} J, Mesh(intervals=N)"
    return [
        per_mode_row(
            workload,
            intervals,
            lambda: lsm_ocp.library.get("double-pendulum-s1"),
            lsm_ocp.Mesh(intervals=intervals),
            energy_max,
            max_step,
            options=options,
        )
        for intervals in sizes
    ]


RUNNERS = {"a": compare_families, "b": compare_families, "c": scaling_in_dof, "d": scaling_in_mesh}


def exponents(rows_by_key) -> dict:
    """Exponents of the per-mode times of (c) in n and of (d) in N: "all" fitted over all
    sizes, "largest" between the two largest sizes (the trend where it matters most)."""
    fits = {}
    for key in ("c", "d"):
        rows = sorted(
            (r for r in rows_by_key.get(key, []) if r.get("fit", True)), key=lambda r: r["size"]
        )
        if len(rows) >= 2:
            sizes = [r["size"] for r in rows]
            columns = ("wall", "cpu", *PER_MODE_ACTIVITIES, "other")
            seconds = {c: [r[f"{c}_per_mode_s"] for r in rows] for c in columns}
            fits[key] = {
                "all": {c: slope(sizes, seconds[c]) for c in columns},
                "largest": {c: slope(sizes[-2:], seconds[c][-2:]) for c in columns},
                "sizes": sizes,
            }
    return fits


def targets(rows_by_key, fits) -> list[dict]:
    """Each target of the issue with the measured value and whether it is met."""
    out = []
    for key in ("a", "b"):
        rows = {r["method"]: r for r in rows_by_key.get(key, [])}
        if not rows:
            continue
        reference = rows["lsm_ocp"]
        for strength, ratio in TARGET_RATIOS[key].items():
            row = rows[f"shooting {strength}"]
            accurate = reference["unverified"] == row["unverified"] == 0
            same_work = row["modes"] == reference["modes"]
            out.append(
                {
                    "target": f"({key}) shooting {strength} wall s / lsm_ocp wall s >= {ratio:g}, "
                    f"every closure <= {CLOSURE_TOL:g}, same modes",
                    "value": f"{row['wall_ratio']:.2f} (CPU {row['cpu_ratio']:.2f}); modes over "
                    f"{CLOSURE_TOL:g}: lsm_ocp {reference['unverified']}, shooting "
                    f"{row['unverified']}; modes {row['modes']} / {reference['modes']}",
                    "met": bool(row["wall_ratio"] >= ratio and accurate and same_work),
                }
            )
    for key, bound in TARGET_EXPONENTS.items():
        if key in fits:
            fit, largest = fits[key]["all"], fits[key]["largest"]
            out.append(
                {
                    "target": f"({key}) exponent of wall s per mode <= {bound:g} in "
                    f"{'n' if key == 'c' else 'N (about O(N))'}, over all sizes and between "
                    "the two largest",
                    "value": f"{fit['wall']:.2f} and {largest['wall']:.2f} "
                    f"(CPU {fit['cpu']:.2f} and {largest['cpu']:.2f})",
                    "met": bool(max(fit["wall"], largest["wall"]) <= bound),
                }
            )
    small = [
        r for r in rows_by_key.get("c", []) if r["size"] <= TARGET_BUILD_DOF and r.get("fit", True)
    ]
    if small:
        worst = max(small, key=lambda r: r["build_s"])
        out.append(
            {
                "target": f"(c) solver build < {TARGET_BUILD_SECONDS:g} s for n <= "
                f"{TARGET_BUILD_DOF}",
                "value": f"{worst['build_s']:.2f} s at n = {worst['size']}",
                "met": bool(worst["build_s"] < TARGET_BUILD_SECONDS),
            }
        )
    return out


# -- output -----------------------------------------------------------------------------------

FAMILY_COLUMNS = (
    ("workload", "workload", "{}"),
    ("method", "method", "{}"),
    ("modes", "modes", "{}"),
    ("wall s", "wall_s", "{:.2f}"),
    ("cpu s", "cpu_s", "{:.2f}"),
    ("modes/s", "modes_per_s", "{:.1f}"),
    ("ms/verified", "wall_per_verified_s", "{:.2f}", 1e3),
    ("cpu ms/verified", "cpu_per_verified_s", "{:.2f}", 1e3),
    ("build s", "build_s", "{:.2f}"),
    ("solve s", "solve_s", "{:.2f}"),
    ("verify s", "verify_s", "{:.2f}"),
    ("locate s", "locate_s", "{:.2f}"),
    ("other s", "other_s", "{:.2f}"),
    ("events", "events", "{}"),
    ("locate solves", "locate_solves", "{}"),
    ("worst closure", "worst_closure", "{:.1e}"),
    ("> 1e-8", "unverified", "{}"),
    ("wall / lsm_ocp", "wall_ratio", "{:.2f}"),
    ("cpu / lsm_ocp", "cpu_ratio", "{:.2f}"),
)
SCALING_COLUMNS = (
    ("workload", "workload", "{}"),
    ("size", "size", "{}"),
    ("unknowns", "unknowns", "{}"),
    ("modes", "modes", "{}"),
    ("model s", "model_s", "{:.3f}"),
    ("build s", "build_s", "{:.3f}"),
    ("build ms/mode", "build_per_mode_s", "{:.1f}", 1e3),
    ("solve ms/mode", "solve_per_mode_s", "{:.1f}", 1e3),
    ("verify ms/mode", "verify_per_mode_s", "{:.1f}", 1e3),
    ("locate ms/mode", "locate_per_mode_s", "{:.1f}", 1e3),
    ("other ms/mode", "other_per_mode_s", "{:.1f}", 1e3),
    ("wall ms/mode", "wall_per_mode_s", "{:.1f}", 1e3),
    ("cpu ms/mode", "cpu_per_mode_s", "{:.1f}", 1e3),
    ("worst closure", "worst_closure", "{:.1e}"),
    ("> 1e-8", "unverified", "{}"),
)


def table(rows, columns) -> str:
    """A plain-text table (markdown pipes); a column is (header, key, format[, scale])."""

    def cell(row, key, fmt, scale=1):
        value = row.get(key)
        if value is None:
            return "-"
        return fmt.format(value * scale if isinstance(value, float) else value)

    lines = [[c[0] for c in columns]] + [[cell(r, *c[1:]) for c in columns] for r in rows]
    widths = [max(len(line[i]) for line in lines) for i in range(len(columns))]
    text = [
        "| " + " | ".join(s.rjust(w) for s, w in zip(line, widths, strict=True)) + " |"
        for line in lines
    ]
    text.insert(1, "|" + "|".join("-" * (w + 1) + ":" for w in widths) + "|")
    return "\n".join(text)


def limit_lines(workload, limit) -> list[str]:
    """The estimated limit per mode of `workload` against lsm_ocp's ms per verified mode."""
    return [
        f"Estimated limit, {workload} ({limit['modes']} modes of lsm_ocp's family)",
        f"  one factorisation + Newton step per mode: {limit['factorise_ms_per_mode']:.3f} ms "
        f"(CPU {limit['factorise_cpu_ms_per_mode']:.3f})",
        f"  one batched integration per mode (verify_orbits over all modes / modes): "
        f"{limit['integrate_ms_per_mode']:.3f} ms (CPU {limit['integrate_cpu_ms_per_mode']:.3f})",
        f"  limit {limit['limit_ms_per_mode']:.3f} ms/mode "
        f"(CPU {limit['limit_cpu_ms_per_mode']:.3f}); "
        f"lsm_ocp {limit['lsm_ocp_ms_per_verified']:.2f} ms/verified mode (CPU "
        f"{limit['lsm_ocp_cpu_ms_per_verified']:.2f}); ratio lsm_ocp / limit "
        f"{limit['ratio']:.1f} (CPU {limit['cpu_ratio']:.1f})",
    ]


def report(info, rows_by_key, fits, goals) -> str:
    lines = [f"{k}: {v}" for k, v in info.items()] + [""]
    families = rows_by_key.get("a", []) + rows_by_key.get("b", [])
    scaling = [(k, rows_by_key[k]) for k in ("c", "d") if k in rows_by_key]
    if families:
        lines += ["Families: lsm_ocp against shooting (ratios to serial lsm_ocp)", ""]
        lines += [table(families, FAMILY_COLUMNS), ""]
        lines.append("(build, solve, verify, locate, other: wall s; CPU s in total only)")
        lines.append("")
    for row in families:
        if "limit" in row:
            lines += [*limit_lines(row["workload"], row["limit"]), ""]
    for key, rows in scaling:
        size = "n (degrees of freedom)" if key == "c" else "N (mesh intervals)"
        lines += [f"Cost per mode, size = {size}", "", table(rows, SCALING_COLUMNS), ""]
        if key in fits:
            fit = fits[key]
            largest = "sizes {} to {}".format(*fit["sizes"][-2:])
            for label, span in (("all", "all sizes"), ("largest", largest)):
                values = ", ".join(f"{k} {v:.2f}" for k, v in fit[label].items())
                lines.append(f"exponent p of ms/mode ~ size^p over {span}: {values}")
            lines.append("")
    notes = [
        f"{r['workload']} {r.get('method', r.get('size'))}: {n}"
        for r in families + [r for _, rows in scaling for r in rows]
        for n in r["notes"]
    ]
    if notes:
        lines += ["Notes", *notes, ""]
    if goals:
        lines.append("Targets")
        lines += [
            f"[{'met' if g['met'] else 'NOT met'}] {g['target']}: {g['value']}" for g in goals
        ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print every row as JSON")
    parser.add_argument("--quick", action="store_true", help="reduced workloads (smoke test)")
    parser.add_argument(
        "--only", default="a,b,c,d", help="comma-separated workloads to run (default a,b,c,d)"
    )
    parser.add_argument(
        "--alone",
        action="store_true",
        help="lsm_ocp verifies each candidate alone before accepting it, not in chunks "
        "(ContinuationOptions(chunk_max=1), passed to every trace)",
    )
    args = parser.parse_args()
    options = lsm_ocp.ContinuationOptions(chunk_max=1) if args.alone else None
    keys = [k.strip() for k in args.only.split(",") if k.strip()]
    unknown = sorted(set(keys) - set(RUNNERS))
    if unknown:
        parser.error(f"unknown workload(s) {unknown}; choose from {', '.join(RUNNERS)}")
    settings = QUICK if args.quick else FULL
    info = machine()
    warm_up()
    rows_by_key = {key: RUNNERS[key](key, **settings[key], options=options) for key in keys}
    info["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    fits = exponents(rows_by_key)
    goals = targets(rows_by_key, fits)
    if args.json:
        rows = [row for key in keys for row in rows_by_key[key]]
        document = {"machine": info, "rows": rows, "exponents": fits, "targets": goals}
        print(json.dumps(document, indent=2))
    else:
        print(report(info, rows_by_key, fits, goals))


if __name__ == "__main__":
    main()
