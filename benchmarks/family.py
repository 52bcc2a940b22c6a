"""Wall time, modes per second and worst closure of whole families.

    python benchmarks/family.py [--json]

(a) the first family of double-pendulum-s1 to 10 J at max_step = 0.1;
(b) all five families of pendulum-5-paper to 20 J at max_step = 0.5.
Times include the solver build, every solve and every independent verification.
"""

from __future__ import annotations

import argparse
import json
import time

import lsm_ocp

WORKLOADS = (
    ("double-pendulum-s1", (1,), 10.0, 0.1),
    ("pendulum-5-paper", (1, 2, 3, 4, 5), 20.0, 0.5),
)


def measure(name, modes, energy_max, max_step) -> dict:
    system = lsm_ocp.library.get(name)
    started = time.perf_counter()
    families = [
        lsm_ocp.trace_family(system, mode, energy_max, max_step=max_step, progress=False)
        for mode in modes
    ]
    wall = time.perf_counter() - started
    count = sum(len(f) for f in families)
    return {
        "workload": f"{name} families {','.join(map(str, modes))} to {energy_max:g} J",
        "modes": count,
        "wall_s": wall,
        "modes_per_s": count / wall,
        "worst_closure": max(float(f.closures.max()) for f in families),
        "verify_s": sum(f.timings["verify"] for f in families),
        "solve_s": sum(f.timings["solve"] for f in families),
        "stop_reasons": [f.stop_reason for f in families],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = [measure(*workload) for workload in WORKLOADS]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    for row in rows:
        print(
            f"{row['workload']}: {row['modes']} modes in {row['wall_s']:.2f} s "
            f"({row['modes_per_s']:.1f} modes/s; solve {row['solve_s']:.2f} s, verify "
            f"{row['verify_s']:.2f} s), worst closure {row['worst_closure']:.1e}"
        )
        for reason in row["stop_reasons"]:
            print(f"    stop: {reason}")


if __name__ == "__main__":
    main()
