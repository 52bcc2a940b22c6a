"""Prescribed periods: design the five joint stiffnesses of the 5-link pendulum so that its
first two nonlinear modes at 5 J have given periods.

The 5-link pendulum with K = 20 I (pendulum-5) has T1 = 3.590 s and T2 = 1.177 s at 5 J.
The five stiffnesses are decision variables of one NLP holding both modes, with the
exact constraints T1 = 3.3 s and T2 = 1.05 s; with two equations for five unknowns the
design is the stiffness profile nearest to the nominal one (relative changes, least
squares). The design follows each target's mode from the nominal stiffnesses and reports
what it crosses (`Design.problems`) and whether family m of the designed system reaches
the designed orbit (`Design.on_family`); the self-checks hold those reports against the
re-solved modes and the families traced on the designed system. Writes
design_periods.png/.pdf (stiffness profile, and the two backbones before
and after with the targets) and design_periods.json (the Design).

    python studies/design_periods.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from _common import Study, study_parser
from lsm_ocp.plot import branch_colours

import lsm_ocp

ENERGY = 5.0  # J above the equilibrium
PERIODS = {1: 3.3, 2: 1.05}  # s, wanted period of each mode at ENERGY


def trace(system, mode, quick):
    return lsm_ocp.trace_family(
        system, mode, ENERGY, max_step=ENERGY / (4 if quick else 20), progress=False
    )


def draw(nominal, result, before, after):
    figure, (left, right) = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    joints = np.arange(1, nominal.n + 1)
    left.bar(joints - 0.2, nominal.params["stiffness"], 0.4, color="0.6", label="nominal")
    left.bar(joints + 0.2, result.parameters["stiffness"], 0.4, color="tab:blue", label="designed")
    left.set_xlabel("joint")
    left.set_ylabel("stiffness (N m/rad)")
    left.set_xticks(joints)
    left.legend(fontsize=7)
    left.set_title("joint stiffnesses")
    for mode in PERIODS:
        colour = branch_colours(mode)[0]
        right.plot(before[mode].energies, before[mode].periods, "--", color=colour, lw=1.2)
        right.plot(
            after[mode].energies,
            after[mode].periods,
            "-",
            color=colour,
            lw=1.6,
            label=f"family {mode}",
        )
        right.plot(ENERGY, PERIODS[mode], "kx", ms=8, mew=1.8)
    right.plot([], [], "k--", lw=1.2, label="nominal")
    right.plot([], [], "k-", lw=1.6, label="designed")
    right.plot([], [], "kx", label="targets")
    right.set_xscale("log")
    right.set_xlabel("energy above equilibrium $E$ (J)")
    right.set_ylabel("period $T$ (s)")
    right.set_title("families 1 and 2 of pendulum-5")
    right.legend(fontsize=7)
    return figure


def main(argv=None) -> int:
    args = study_parser(__doc__).parse_args(argv)
    study = Study(args)
    nominal = lsm_ocp.library.get("pendulum-5")
    targets = [lsm_ocp.ModeTarget(mode=m, energy=ENERGY, period=T) for m, T in PERIODS.items()]
    result = lsm_ocp.design(nominal, ["stiffness"], targets)
    print(result.summary())
    result.save(study.out / "design_periods.json", overwrite=True)

    for problem in result.problems:
        print(f"  reported: {problem}")
    for number, (mode, target) in enumerate(zip(result.modes, targets, strict=True), start=1):
        met = abs(mode.period - target.period) <= 1e-8
        study.check(
            met == (number not in result.unmet),
            f"mode {target.mode}: re-solved period {mode.period:.12g} s against {target.period}"
            f" s: {'met' if met else 'not met'} within 1e-8, and the design says "
            f"{'met' if number not in result.unmet else 'not met'} (closure "
            f"{mode.verification.closure_error:.1e})",
        )
    stiffness = result.parameters["stiffness"]
    low, high = (np.array(b) for b in result.bounds["stiffness"])
    study.check(
        np.all((low < stiffness) & (stiffness < high)) and result.hessian_eigenvalues[0] > 0,
        "every designed stiffness strictly inside its bounds; qbar a strict minimum",
    )
    before = {m: trace(nominal, m, args.quick) for m in PERIODS}
    after = {m: trace(result.system, m, args.quick) for m in PERIODS}
    for number, mode in enumerate(PERIODS, start=1):
        end, designed = after[mode].modes[-1], result.modes[number - 1]
        same = np.max(np.abs(end.q0 - designed.q0)) <= 1e-6 and after[mode].all_verified
        study.check(
            same == result.on_family[number - 1],
            f"family {mode} traced on the designed system ends at T = {end.period:.12g} s at "
            f"{end.energy:g} J, {'the' if same else 'not the'} designed orbit; the design "
            f"says on_family = {result.on_family[number - 1]}",
        )
    ratios = result.frequency_ratios[1]
    print(
        "  linear frequency ratios of the designed system w_k/w_1: "
        + ", ".join(f"{r:.4g}" for r in ratios[0, 1:])
    )
    study.save_figure(draw(nominal, result, before, after), "design_periods")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
