"""The paper's table "Summary of tested 2-DoF examples", computed by `analyze`.

Adds what the paper leaves out: w^2, the resonance margins, the equilibrium, the number of
Eigenmanifolds traced (and verified) and the largest potential gap min V - V(qbar) over
each family. Writes paper_table.md and paper_table.csv.

    python studies/paper_table.py [--quick] [--out DIR]
"""

from __future__ import annotations

import csv
import sys

import numpy as np
from _common import PAPER_SYSTEMS, TWO_DOF_RANGE, Study, study_parser

import lsm_ocp

# The paper's table: system type, potential, inertia, theorem "Rosenberg manifolds" satisfied.
PAPER_TABLE = {
    "double-pendulum-s1": ("non-Euclidean", "Symmetric", "Symmetric", "yes"),
    "double-pendulum-a": ("non-Euclidean", "Asymmetric", "Symmetric", "no"),
    "double-pendulum-s2": ("non-Euclidean", "Symmetric", "Asymmetric", "no"),
    "coupled-masses-s1": ("Euclidean", "Symmetric", "Symmetric", "yes"),
    "coupled-masses-a": ("Euclidean", "Asymmetric", "Symmetric", "no"),
}
VERDICTS = ("System type", "Potential", "Inertia", "Thm. satisfied?")
# Cells that differ from the paper for a known reason (column index into VERDICTS).
KNOWN_DIFFERENCES = {
    ("double-pendulum-a", 2): "the paper reads M_DP(q) = M_DP(-q) about q = 0; the theorem "
    "needs the symmetry about qbar_a = (-0.394, 1.270), where M_DP has none",
}
COUPLED_MASSES_OMEGA_SQUARED = (21.95, 42.29)  # printed in the paper
COUPLED_MASSES_A_EQUILIBRIUM = (-0.3940, 1.2695)  # the paper rounds it to (-0.39, 1.28)


def symmetric(flag: bool) -> str:
    return "Symmetric" if flag else "Asymmetric"


def events(families, kind: str) -> str:
    """Energies of one kind of event (e.g. "branch_points") per family, as "R1: 7.7584"."""
    return ", ".join(f"R{f.mode}: {E:.4f}" for f in families for E in getattr(f, kind)) or "-"


def row(study: Study, name: str, label: str) -> dict:
    """One row of the table: the analysis, the paper's verdicts and the traced families."""
    system = lsm_ocp.library.get(name)
    report = lsm_ocp.analyze(system)
    families = study.two_dof_families(system)
    energy_max = TWO_DOF_RANGE[study.quick][0]
    computed = (
        "Euclidean" if report.euclidean else "non-Euclidean",
        symmetric(report.potential_symmetric),
        symmetric(report.inertia_symmetric),
        "yes" if report.rosenberg_predicted else "no",
    )
    for column, (ours, paper) in enumerate(zip(computed, PAPER_TABLE[name], strict=True)):
        reason = KNOWN_DIFFERENCES.get((name, column))
        claim = f"{name}: {VERDICTS[column]} = {ours}, as the paper"
        if reason:
            claim = f"{name}: {VERDICTS[column]} = {ours}, the paper {paper} ({reason})"
        study.check(ours == paper or reason is not None, claim)
    study.check(
        report.guaranteed_eigenmanifolds == 2,
        f"{name}: both modes non-resonant (margins {np.round(report.resonance_margins, 4)})",
    )
    found = [f for f in families if f.all_verified and f.stop.kind is lsm_ocp.StopKind.REACHED]
    study.check(len(found) == 2, f"{name}: 2 Eigenmanifolds traced to {energy_max:g} J")
    for family in families:
        study.check_gaps(family, report.rosenberg_predicted)
    return {
        "System": label,
        "name": name,
        **{
            column: ours if ours == paper else f"{ours} (paper: {paper})"
            for column, ours, paper in zip(VERDICTS, computed, PAPER_TABLE[name], strict=True)
        },
        "equilibrium": "(" + ", ".join(f"{x:.4f}" for x in report.equilibrium) + ")",
        "w^2 (1/s^2)": ", ".join(f"{w2:.2f}" for w2 in report.omega_squared),
        "resonance margins": ", ".join(f"{m:.3f}" for m in report.resonance_margins),
        "families found": f"{len(found)} (to {energy_max:g} J)",
        "max gap R1 (J)": f"{np.max(families[0].potential_gaps):.3g}",
        "max gap R2 (J)": f"{np.max(families[1].potential_gaps):.3g}",
        "modes through qbar (J)": events(families, "equilibrium_crossings"),
        "branch points (J)": events(families, "branch_points"),
    }


def paper_numbers(study: Study) -> None:
    """The two numbers the paper prints for the coupled masses."""
    omega_squared = lsm_ocp.analyze(lsm_ocp.library.get("coupled-masses-s1")).omega_squared
    study.check(
        np.allclose(np.round(omega_squared, 2), COUPLED_MASSES_OMEGA_SQUARED),
        f"(M_C, V_s1): w^2 = {omega_squared[0]:.4f}, {omega_squared[1]:.4f} (paper 21.95, 42.29)",
    )
    equilibrium = lsm_ocp.analyze(lsm_ocp.library.get("coupled-masses-a")).equilibrium
    study.check(
        np.allclose(np.round(equilibrium, 4), COUPLED_MASSES_A_EQUILIBRIUM),
        f"(M_C, V_a): equilibrium ({equilibrium[0]:.4f}, {equilibrium[1]:.4f}) "
        "(paper (-0.39, 1.28), rounded)",
    )


def markdown(rows: list) -> str:
    header = list(rows[0])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r[key] for key in header) + " |" for r in rows]
    notes = [f"* {name}, {VERDICTS[col]}: {why}." for (name, col), why in KNOWN_DIFFERENCES.items()]
    legend = (
        "Symmetry is checked about the equilibrium qbar; a cell that differs from the paper's "
        "table gives the paper's entry too. max gap: the largest "
        "min_t V(q(t)) - V(qbar) over the family's modes (0 on a Rosenberg manifold)."
    )
    return "\n".join([*lines, "", legend, "", *notes]) + "\n"


def main(argv=None) -> int:
    study = Study(study_parser(__doc__).parse_args(argv))
    rows = [row(study, name, label) for name, label in PAPER_SYSTEMS]
    paper_numbers(study)
    text = markdown(rows)
    (study.out / "paper_table.md").write_text(text)
    with open(study.out / "paper_table.csv", "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(text)
    print(f"  wrote {study.out / 'paper_table.md'} and paper_table.csv")
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
