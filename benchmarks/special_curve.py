"""Seconds to know a special point along a parameter: `lsm_ocp.trace_special_point`
(the curve, each point located on the augmented system, verified, settled on a finer
mesh and confirmed independently) against the baseline an atlas uses, `trace_family`
from the linear limit at each parameter value of the curve (to 0.5 J above the point,
its special points located by the energy trace's own events).

    python benchmarks/special_curve.py [--json]

Workloads: double-pendulum-s1 family 1's branch point, k = 10 -> 12 N m/rad
(max_step 0.25); double-pendulum-a family 2's period doubling, k = 10 -> 11
(max_step 0.5). The energy family the curve starts from is traced first, untimed. Wall
and CPU seconds (time.perf_counter, time.process_time); also the largest difference
between the curve's energies and the baseline's special points (J).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import lsm_ocp
from lsm_ocp import PointKind

WORKLOADS = (
    ("double-pendulum-s1", 1, PointKind.BRANCH_POINT, 9.0, 12.0, 0.25),
    ("double-pendulum-a", 2, PointKind.PERIOD_DOUBLING, 5.0, 11.0, 0.5),
)


def _timed(function):
    wall, cpu = time.perf_counter(), time.process_time()
    value = function()
    return value, time.perf_counter() - wall, time.process_time() - cpu


def measure(name, mode, kind, energy_max, stop, max_step) -> dict:
    """One workload's row: the curve's and the baseline's seconds, points, agreement."""
    system = lsm_ocp.library.get(name)
    family = lsm_ocp.trace_family(system, mode, energy_max, progress=False)
    point = next(k for k, p in enumerate(family.special_points, 1) if p.kind is kind)
    curve, wall, cpu = _timed(
        lambda: lsm_ocp.trace_special_point(
            family, point, "stiffness", stop, max_step=max_step, progress=False
        )
    )

    def baseline():
        found = []
        for value, energy in zip(curve.parameter_values, curve.energies, strict=True):
            traced = lsm_ocp.trace_family(
                system.with_params(stiffness=value), mode, energy + 0.5, progress=False
            )
            energies = [p.energy for p in traced.special_points if p.kind is kind]
            found.append(min(energies, key=lambda e: abs(e - energy)) if energies else np.nan)
        return np.array(found)

    found, base_wall, base_cpu = _timed(baseline)
    return {
        "workload": f"{name} family {mode} {kind.value}, k = 10 -> {stop:g}",
        "points": len(curve),
        "curve_wall": wall,
        "curve_cpu": cpu,
        "baseline_wall": base_wall,
        "baseline_cpu": base_cpu,
        "ratio_cpu": base_cpu / cpu,
        "largest_difference": float(np.nanmax(np.abs(curve.energies - found))),
        "all_confirmed": curve.all_confirmed,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args()
    rows = [measure(*workload) for workload in WORKLOADS]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        "| workload | points | curve wall / CPU s | trace_family at each value wall / CPU s "
        "| baseline / curve (CPU) | largest difference (J) |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for row in rows:
        print(
            f"| {row['workload']} | {row['points']} | {row['curve_wall']:.2f} / "
            f"{row['curve_cpu']:.2f} | {row['baseline_wall']:.2f} / {row['baseline_cpu']:.2f} "
            f"| {row['ratio_cpu']:.1f} | {row['largest_difference']:.1e} |"
        )


if __name__ == "__main__":
    main()
