"""Pick and place by a natural motion: design a double pendulum's spring so that its first
nonlinear mode at 2 J comes to rest at a given pick and a given place configuration.

The asymmetric double pendulum (M_DP, V_a) starts from k = 10 N m/rad and rest angle
pi/2. The stiffness and the spring's rest angle are chosen, inside one collocation NLP
with mode 1 at 2 J, so that the shoulder angle is 0.30 rad at one brake point (pick) and
-1.00 rad at the other (place); the elbow angles at the two brake points are what the
design gives. Writes design_pick_and_place.png/.pdf (generators before and after on one
plot) and design_pick_and_place.json (the Design).

    python studies/design_pick_and_place.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from _common import Study, study_parser
from lsm_ocp.plot import plot_generator, plot_oscillation

import lsm_ocp

ENERGY = 2.0  # J above the equilibrium
PICK, PLACE = 0.30, -1.00  # rad, shoulder angle q1 at the brake points q0 and q1
BOUNDS = {"stiffness": (1.0, 60.0), "rest_angle": (0.5, 2.8)}  # N m/rad, rad


def trace(system, quick):
    return lsm_ocp.trace_family(
        system, 1, ENERGY, max_step=ENERGY / (8 if quick else 25), progress=False
    )


def draw(nominal_family, designed_family, result):
    figure, ax = plt.subplots(figsize=(5.2, 4.2), constrained_layout=True)
    before = nominal_family.brake_points
    for side in (0, 1):
        curve = np.vstack([nominal_family.equilibrium, before[:, side]])
        ax.plot(*curve.T, "-", color="0.6", lw=1.4, label="nominal generator" if side else None)
    plot_oscillation(
        nominal_family.modes[-1], ax, colour="0.6", label=f"nominal mode at {ENERGY:g} J"
    )
    ax.plot(*nominal_family.equilibrium, "+", color="0.6", ms=8, mew=1.5)
    plot_generator(designed_family, ax)
    plot_oscillation(result.modes[0], ax, label=f"designed mode at {ENERGY:g} J")
    for angle, name in ((PICK, "pick"), (PLACE, "place")):
        ax.axvline(angle, color="k", ls=":", lw=0.9)
        ax.annotate(name, (angle, ax.get_ylim()[1]), ha="center", va="top", fontsize=8)
    ax.plot(*np.array([result.modes[0].q0, result.modes[0].q1]).T, "ko", ms=4, label="brake points")
    k, r = result.parameters["stiffness"], result.parameters["rest_angle"]
    ax.set_title(
        f"double-pendulum-a, mode 1 at {ENERGY:g} J, pick and place by design\n"
        f"k 10 -> {k:.4f} N m/rad, rest angle {np.pi / 2:.4f} -> {r:.4f} rad",
        fontsize=8,
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="lower right")
    return figure


def main(argv=None) -> int:
    args = study_parser(__doc__).parse_args(argv)
    study = Study(args)
    nominal = lsm_ocp.library.get("double-pendulum-a")
    target = lsm_ocp.ModeTarget(
        mode=1,
        energy=ENERGY,
        brake_point=[PICK, np.nan],
        brake_point_mask=[True, False],
        other_brake_point=[PLACE, np.nan],
        other_brake_point_mask=[True, False],
    )
    result = lsm_ocp.design(nominal, ["stiffness", "rest_angle"], [target], bounds=BOUNDS)
    print(result.summary())
    result.save(study.out / "design_pick_and_place.json", overwrite=True)
    mode = result.modes[0]
    start = lsm_ocp.solve_mode(nominal, 1, ENERGY)
    print(f"  pick  configuration: {np.round(start.q0, 4)} -> {np.round(mode.q0, 6)} rad")
    print(f"  place configuration: {np.round(start.q1, 4)} -> {np.round(mode.q1, 6)} rad")

    study.check(result.verified, "design verified (targets met, modes re-solved and integrated)")
    study.check(
        abs(mode.q0[0] - PICK) <= 1e-8 and abs(mode.q1[0] - PLACE) <= 1e-8,
        f"re-solved brake points at the pick and place shoulder angles "
        f"(residual {result.max_residual():.1e} rad <= 1e-8)",
    )
    study.check(
        mode.verification.closure_error <= 1e-8,
        f"independent closure {mode.verification.closure_error:.1e} <= 1e-8",
    )
    inside = all(low < result.parameters[name] < high for name, (low, high) in BOUNDS.items())
    study.check(inside, "designed parameters strictly inside their bounds")
    study.check(result.hessian_eigenvalues[0] > 0, "designed equilibrium is a strict minimum")

    nominal_family, designed_family = trace(nominal, args.quick), trace(result.system, args.quick)
    end = designed_family.modes[-1]
    study.check(
        designed_family.all_verified and abs(end.energy - ENERGY) <= 1e-12,
        f"designed family traced from the linear limit to {ENERGY:g} J, all modes verified",
    )
    study.check(
        np.linalg.norm(end.q0 - mode.q0) <= 1e-7,
        f"the traced designed family reaches the designed mode (|dq0| = "
        f"{np.linalg.norm(end.q0 - mode.q0):.1e} rad): the design stayed on family 1",
    )
    study.save_figure(draw(nominal_family, designed_family, result), "design_pick_and_place")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
