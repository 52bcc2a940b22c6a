"""Stability map: special points followed in a stiffness, as exact curves over the atlas.

* double-pendulum-s1: family 1's branch point (7.758 J at k = 10, the paper's) followed
  in the stiffness k by `trace_special_point`, drawn over the atlas heatmap (the period
  of family 1 over (k, E), `sweep`) of the same stiffness range, with
  the atlas's own lowest branch point per cell;
* pendulum-5-paper: family 2's first loss of stability (a Krein collision, 0.0097 J at
  the nominal stiffnesses) against the stiffness of joint 2.

Self-checks against values from outside the curve: at three of each curve's parameter
values, the special point of `trace_family` of the system at that value (its own event
location, on its own family from the linear limit), to 1e-6 J; the curve through the
paper's 7.758 J at k = 10; the atlas's cells against the curve between its points.
Writes stability_map.md (the table), stability_map_double_pendulum.png/.pdf,
stability_map_pendulum5.png/.pdf and the atlas stability_map.nc. `--quick`: shorter
ranges, 3 atlas cells.

    python studies/stability_map.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import numpy as np
from _common import Study, study_parser
from lsm_ocp.atlas import sweep

import lsm_ocp
from lsm_ocp import PointKind

PAPER_BRANCH_POINT = 7.758  # J: family 1 of (M_DP, V_s1) at k = 10 (paper_table.py)
FULL = {
    "range": (9.5, 12.5),  # N m/rad (below 9.3, E > 9.4 J, points fail their checks: issue 28 note)
    "cells": 9,
    "energy_max": 12.0,
    "energies": np.arange(0.5, 12.01, 0.5),
    "joint2": 23.5,  # N m/rad, pendulum-5-paper's stiffness[2] from 20 (E -> 0 at 23.694)
}
QUICK = {
    "range": (9.6, 11.0),
    "cells": 3,
    "energy_max": 9.0,
    "energies": np.arange(1.0, 9.01, 1.0),
    "joint2": 21.0,
}
AGREE = 1e-6  # J, a curve point against trace_family's special point at that value


def branch_point_curve(study: Study, spec: dict):
    """Family 1's branch point of double-pendulum-s1 from k = 10 down and up the range,
    as one curve in increasing k (the two halves joined at k = 10)."""
    system = lsm_ocp.library.get("double-pendulum-s1")
    family = study.family(system, 1, 9.0, 0.1)
    low, high = spec["range"]
    halves = [
        lsm_ocp.trace_special_point(family, 1, "stiffness", stop, max_step=0.25, progress=False)
        for stop in (low, high)
    ]
    for half in halves:
        study.check(
            half.stop.kind.name == "REACHED" and half.all_verified and half.all_confirmed,
            f"double pendulum branch point to k = {half.stop_value:g}: {len(half)} points, "
            f"{half.stop.message}, each verified, settled and confirmed",
        )
    study.check(
        abs(halves[1].energies[0] - PAPER_BRANCH_POINT) < 5e-4,
        f"the curve at k = 10 is at {halves[1].energies[0]:.6f} J, the paper's "
        f"{PAPER_BRANCH_POINT} J",
    )
    return halves


def atlas_of(study: Study, spec: dict):
    """Family 1 of double-pendulum-s1 over the stiffness range, swept on the grid."""
    path = study.out / f"stability_map{'-quick' if study.quick else ''}.nc"
    return sweep(
        "double-pendulum-s1",
        {"stiffness": np.linspace(*spec["range"], spec["cells"]).tolist()},
        modes=[1],
        energy_max=spec["energy_max"],
        energies=spec["energies"].tolist(),
        max_step=0.25,
        out=path,
        overwrite=True,
        progress=False,
    )


def against_families(study: Study, curve, kind: PointKind, rows: list) -> None:
    """The curve at three of its values against the first special point of `kind` of
    `trace_family` there (traced to 0.5 J above it, or twice its energy)."""
    system, parameter = curve.system, curve.entry
    for index in sorted({0, len(curve) // 2, len(curve) - 1}):
        value, energy = curve.parameter_values[index], curve.energies[index]
        traced = lsm_ocp.trace_family(
            parameter.applied(system, value),
            curve.mode,
            energy + min(0.5, energy),
            progress=False,
        )
        found = [p.energy for p in traced.special_points if p.kind is kind]
        nearest = min(found, key=lambda e: abs(e - energy)) if found else float("nan")
        difference = energy - nearest
        rows.append((system.name, curve.mode, kind.value, curve.parameter, value, energy, nearest))
        study.check(
            abs(difference) <= AGREE,
            f"{system.name} {curve.parameter} = {value:.6g}: curve {energy:.9f} J, "
            f"trace_family {nearest:.9f} J (difference {difference:.1e} J)",
        )


def atlas_against_curve(study: Study, atlas, halves) -> None:
    """The atlas's lowest branch point per cell against the curve interpolated there."""
    values = np.concatenate([halves[0].parameter_values[::-1], halves[1].parameter_values[1:]])
    energies = np.concatenate([halves[0].energies[::-1], halves[1].energies[1:]])
    cells = atlas.dataset["first_branch_point"].sel(mode=1).values
    stiffness = atlas.dataset["stiffness"].values
    inside = (stiffness >= values[0]) & (stiffness <= values[-1])
    worst = np.max(np.abs(np.interp(stiffness, values, energies) - cells)[inside])
    study.check(
        worst < 1e-3,
        f"the atlas's {np.count_nonzero(inside)} cells on the curve's range on the curve "
        f"(largest difference {worst:.1e} J, the curve interpolated between its points)",
    )


def krein_curve(study: Study, spec: dict):
    """pendulum-5-paper family 2's first Krein collision against stiffness[2]."""
    system = lsm_ocp.library.get("pendulum-5-paper")
    family = study.family(system, 2, 0.05, 0.005)
    first = next(
        k for k, p in enumerate(family.special_points, 1) if p.kind is PointKind.KREIN_COLLISION
    )
    curve = lsm_ocp.trace_special_point(
        family, first, "stiffness[2]", spec["joint2"], max_step=2.0, progress=False
    )
    study.check(
        curve.stop.kind.name == "REACHED" and curve.all_verified and curve.all_confirmed,
        f"pendulum-5-paper family 2's Krein collision to stiffness[2] = {spec['joint2']:g}: "
        f"{len(curve)} points, {curve.stop.message}",
    )
    return curve


def write_table(study: Study, rows: list) -> None:
    lines = [
        "| system | family | point | parameter | value | curve E (J) | trace_family E (J) "
        "| difference (J) |",
        "| --- | ---: | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for name, mode, kind, parameter, value, energy, nearest in rows:
        lines.append(
            f"| {name} | {mode} | {kind} | {parameter} | {value:.6g} | {energy:.9f} | "
            f"{nearest:.9f} | {energy - nearest:.1e} |"
        )
    path = study.out / "stability_map.md"
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"  wrote {path}")


def main() -> int:
    study = Study(study_parser(__doc__).parse_args())
    spec = QUICK if study.quick else FULL
    rows = []
    halves = branch_point_curve(study, spec)
    atlas = atlas_of(study, spec)
    atlas_against_curve(study, atlas, halves)
    against_families(study, halves[1], PointKind.BRANCH_POINT, rows)
    figure = lsm_ocp.plot_special_curves(halves, atlas=atlas, quantity="period")
    study.save_figure(figure, "stability_map_double_pendulum")
    curve = krein_curve(study, spec)
    against_families(study, curve, PointKind.KREIN_COLLISION, rows)
    study.save_figure(lsm_ocp.plot_special_curves(curve), "stability_map_pendulum5")
    write_table(study, rows)
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
