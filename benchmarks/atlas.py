"""Scaling of atlas sweeps: cells per second against dask workers, and the engine's
per-cell overhead against direct calls.

    python benchmarks/atlas.py [--quick] [--json]

Workload: double-pendulum-s1, families 1 and 2 to 2 J at max_step = 0.05 (41 modes
each) sampled at 0.5, 1, 1.5, 2 J, over stiffness x rest_angle = 12 x 2 cells (24 cells,
48 families; --quick: 6 x 2 cells, to 1 J).

Rows, each on the same grid:

* direct trace_family: `trace_family` per cell and mode in this process, nothing else
  (one system, its solvers built once, inside the time);
* in-process sweep: `sweep(..., workers=1)`: the same traces plus the analysis, the
  sampled modes and their Floquet multipliers, in this process (no dask);
* 1 and 2 workers: `sweep(..., client=ADDRESS)` on a LocalCluster of that many
  single-threaded worker processes started here and reached through its scheduler
  address (tcp://127.0.0.1:PORT), a stand-in for a remote cluster. Its start-up (with
  lsm_ocp imported in every worker) is not in the time, it is reported apart; each
  worker deserializes the model and builds its solvers on its first cell, which is;
* default: `sweep(...)` as a user calls it: lsm_ocp starts and stops its own local
  cluster (one worker per core), everything in the time.

"busy": the share of the workers' wall time spent inside tasks (the sum of the cells'
`seconds` over workers x wall time): what the engine leaves idle, whatever else runs on
the machine.

Per-cell overhead: (wall time of the 1-worker row - wall time of the in-process sweep) /
families: what the engine (submission, scheduling, transfer of the model and of the
records, a second build of the solvers in the worker) adds to each family; and the same
difference for "tiny" families (to 1 % of energy_max, a few modes each), where the
engine's share is not hidden by the work.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import time

import numpy as np


def workload(quick: bool) -> dict:
    return {
        "system": "double-pendulum-s1",
        "grid": {
            "stiffness": np.linspace(6.0, 14.0, 6 if quick else 12).tolist(),
            "rest_angle": [0.0, 0.1],
        },
        "modes": [1, 2],
        "energy_max": 1.0 if quick else 2.0,
        "max_step": 0.05,
    }


def timed(call):
    started = time.perf_counter()
    value = call()
    return value, time.perf_counter() - started


def started_cluster(distributed, workers: int):
    """A LocalCluster of `workers` single-threaded processes, lsm_ocp imported in each
    (as a remote cluster's long-running workers would have it)."""
    cluster = distributed.LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )
    with distributed.Client(cluster) as client:
        client.run(importlib.import_module, "lsm_ocp.atlas")
    return cluster


def sweep_options(spec: dict) -> dict:
    energy_max = spec["energy_max"]
    return {
        "modes": spec["modes"],
        "energy_max": energy_max,
        "max_step": spec["max_step"],
        "energies": [energy_max * f for f in (0.25, 0.5, 0.75, 1.0)],
        "progress": False,
    }


class Rows:
    """The measured rows of one workload: wall time, cells and families per second, the
    cluster's start-up and the share of the workers' wall time spent inside tasks."""

    def __init__(self, spec: dict):
        self.cells = int(np.prod([len(v) for v in spec["grid"].values()]))
        self.families = self.cells * len(spec["modes"])
        self.rows = []

    def add(self, name, wall, start=None, atlas=None, workers=1) -> None:
        busy = None
        if atlas is not None:
            busy = float(np.nansum(atlas.dataset["seconds"].values)) / (workers * wall)
        self.rows.append(
            {
                "row": name,
                "wall_s": wall,
                "cells_per_s": self.cells / wall,
                "families_per_s": self.families / wall,
                "cluster_start_s": start,
                "workers_busy": busy,
            }
        )

    def wall(self, name) -> float:
        return next(r["wall_s"] for r in self.rows if r["row"] == name)


def measure(spec: dict) -> Rows:
    """Every row of the module docstring, on `spec`'s grid."""
    import distributed

    import lsm_ocp
    from lsm_ocp.scale.atlas import sweep

    options, rows, name = sweep_options(spec), Rows(spec), spec["system"]
    lsm_ocp.trace_family(lsm_ocp.library.get(name), 1, 0.05, progress=False)  # CasADi plugins

    def direct():
        fresh = lsm_ocp.library.get(name)
        for k in spec["grid"]["stiffness"]:
            for r in spec["grid"]["rest_angle"]:
                cell = fresh.with_params(stiffness=k, rest_angle=r)
                for mode in spec["modes"]:
                    lsm_ocp.trace_family(
                        cell, mode, spec["energy_max"], max_step=spec["max_step"], progress=False
                    )

    rows.add("direct trace_family", timed(direct)[1])
    fresh = lsm_ocp.library.get(name)
    reference, wall = timed(lambda: sweep(fresh, spec["grid"], workers=1, **options))
    rows.add("in-process sweep", wall)
    for workers in (1, 2):
        cluster, start = timed(lambda n=workers: started_cluster(distributed, n))
        with cluster:
            fresh = lsm_ocp.library.get(name)
            atlas, wall = timed(
                lambda a=cluster.scheduler_address, s=fresh: sweep(
                    s, spec["grid"], client=a, **options
                )
            )
        same = np.array_equal(
            atlas.dataset["period"].values, reference.dataset["period"].values, equal_nan=True
        )
        assert same, "the cluster's atlas differs from the in-process one"
        rows.add(
            f"{workers} worker{'s' if workers > 1 else ''} (address)", wall, start, atlas, workers
        )
    fresh = lsm_ocp.library.get(name)
    rows.add("default (own cluster)", timed(lambda: sweep(fresh, spec["grid"], **options))[1])
    measure_tiny(spec, options, rows)
    return rows


def measure_tiny(spec: dict, options: dict, rows: Rows) -> None:
    """The engine alone: the same grid with families of a few modes (to 1 % of
    energy_max), in this process and on one worker."""
    import distributed

    import lsm_ocp
    from lsm_ocp.scale.atlas import sweep

    top = 0.01 * spec["energy_max"]
    tiny = dict(options, energy_max=top, max_step=None, energies=[top])
    fresh = lsm_ocp.library.get(spec["system"])
    rows.add(
        "tiny families, in-process", timed(lambda: sweep(fresh, spec["grid"], workers=1, **tiny))[1]
    )
    with started_cluster(distributed, 1) as cluster:
        fresh = lsm_ocp.library.get(spec["system"])
        address = cluster.scheduler_address
        there = timed(lambda: sweep(fresh, spec["grid"], client=address, **tiny))[1]
    rows.add("tiny families, 1 worker", there)


def summary_of(rows: Rows) -> dict:
    one, two, here = (
        rows.wall("1 worker (address)"),
        rows.wall("2 workers (address)"),
        rows.wall("in-process sweep"),
    )
    tiny = rows.wall("tiny families, 1 worker") - rows.wall("tiny families, in-process")
    return {
        "speedup_2_workers": one / two,
        "overhead_per_family_s": (one - here) / rows.families,
        "overhead_tiny_per_family_s": tiny / rows.families,
        "record_work_per_family_s": (here - rows.wall("direct trace_family")) / rows.families,
        "cells": rows.cells,
        "families": rows.families,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_average": os.getloadavg(),
    }


def print_table(spec: dict, rows: Rows, summary: dict) -> None:
    print(
        f"{spec['system']}: {rows.cells} cells x {len(spec['modes'])} modes = {rows.families} "
        f"families to {spec['energy_max']:g} J (max_step {spec['max_step']:g}); "
        f"{summary['machine']}, load average {summary['load_average'][0]:.2f}"
    )
    print(f"{'':28} {'wall (s)':>9} {'cells/s':>8} {'families/s':>10} {'start (s)':>9} {'busy':>5}")
    for r in rows.rows:
        start = f"{r['cluster_start_s']:.2f}" if r["cluster_start_s"] is not None else "-"
        busy = f"{r['workers_busy']:.2f}" if r["workers_busy"] is not None else "-"
        print(
            f"{r['row']:28} {r['wall_s']:9.2f} {r['cells_per_s']:8.2f} "
            f"{r['families_per_s']:10.2f} {start:>9} {busy:>5}"
        )
    print(
        f"speedup with 2 workers: {summary['speedup_2_workers']:.2f}x; engine overhead "
        f"{1e3 * summary['overhead_per_family_s']:.0f} ms per family (1 worker vs in-process); "
        f"analysis, sampling and Floquet multipliers "
        f"{1e3 * summary['record_work_per_family_s']:.0f} ms per family; engine alone (tiny "
        f"families) {1e3 * summary['overhead_tiny_per_family_s']:.0f} ms per family"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--quick", action="store_true", help="6 x 2 cells to 1 J")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args()
    spec = workload(args.quick)
    rows = measure(spec)
    summary = summary_of(rows)
    if args.json:
        print(json.dumps({"workload": spec, "rows": rows.rows, "summary": summary}, indent=2))
    else:
        print_table(spec, rows, summary)


if __name__ == "__main__":
    main()
