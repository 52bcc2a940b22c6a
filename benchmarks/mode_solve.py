"""Solver build time and median time per mode, cold (linear guess) and warm (neighbour).

    python benchmarks/mode_solve.py [--json]

For double-pendulum-s1 and pendulum-5-paper on the default mesh: the time to build the
collocation NLP (symbolic construction, once per system and mesh), the median IPOPT
solve of a cold start from the linear mode at 1 J, and the median warm solve at 1.05 J
seeded from the 1 J mode; verification (independent integration) is timed apart.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import lsm_ocp
from lsm_ocp.orbit.problem import mode_problem

SYSTEMS = ("double-pendulum-s1", "pendulum-5-paper")
REPEATS = 5


def measure(name: str) -> dict:
    system = lsm_ocp.library.get(name)
    lsm_ocp.analyze(system)
    started = time.perf_counter()
    mode_problem(system)
    build = time.perf_counter() - started
    cold, warm, verify, closures = [], [], [], []
    for mode in range(1, system.n + 1):
        for _ in range(REPEATS):
            started = time.perf_counter()
            first = lsm_ocp.solve_mode(system, mode, 1.0, mesh=lsm_ocp.Mesh())
            total = time.perf_counter() - started
            cold.append(first.solver.wall_time)
            verify.append(total - first.solver.wall_time)
            second = lsm_ocp.solve_mode(system, mode, 1.05, mesh=lsm_ocp.Mesh(), guess=first)
            warm.append(second.solver.wall_time)
            closures += [first.verification.closure_error, second.verification.closure_error]
    return {
        "system": name,
        "build_s": build,
        "cold_ms": 1e3 * statistics.median(cold),
        "warm_ms": 1e3 * statistics.median(warm),
        "verify_ms": 1e3 * statistics.median(verify),
        "worst_closure": max(closures),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = [measure(name) for name in SYSTEMS]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    header = ("build s", "cold ms", "warm ms", "verify ms", "closure")
    print(f"{'system':<20} " + " ".join(f"{h:>9}" for h in header))
    for row in rows:
        print(
            f"{row['system']:<20} {row['build_s']:>9.3f} {row['cold_ms']:>9.1f} "
            f"{row['warm_ms']:>9.1f} {row['verify_ms']:>9.1f} {row['worst_closure']:>9.1e}"
        )


if __name__ == "__main__":
    main()
