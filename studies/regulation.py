"""Periodic regulation: what it costs to keep a damped robot on a mode, against a
harmonic (non-natural) motion between the same brake points.

For each case (double-pendulum-s1 mode 1 at 2 J and 8 J, pendulum-5-paper mode 1 at
5 J, the elastic UR5 of robot_arm.py (the 3-joint arm without the example-robot-data
wheel) mode 1 at 2 J) and joint damping D = 0.01 and 0.05 N m s/rad, `lsm_ocp.regulate`
simulates

* natural: the orbit controller on the mode, from rest at half the brake point's
  displacement (settling time), to steady state;
* harmonic: computed-torque tracking of q(t) = (q0 + q1)/2 + (q0 - q1)/2 cos(2 pi t/T);
* model error: the orbit controller with a plant whose stiffness is 5 % higher.

Reported (over the last 5 of 20 periods): the steady torque RMS of the natural and the
harmonic motion and their ratio, the energy injected per period against the damping
loss, the settling time, and the 5 % stiffness error's steady distance, torque RMS and
period error. Writes regulation.md, regulation.csv and regulation_<case>.png (the
natural and harmonic runs at D = 0.01). --quick: double-pendulum-s1 at 2 J only, D =
0.01, 8 periods.

    python studies/regulation.py [--quick] [--out DIR]
"""

from __future__ import annotations

import csv
import importlib.util
import sys

import numpy as np
from _common import Study, study_parser
from lsm_ocp.plot import plot_regulation

import lsm_ocp

DAMPINGS = (0.01, 0.05)  # N m s/rad
PERIODS = {False: 20, True: 8}
STIFFNESS_ERROR = 1.05
SETTLING_TOL = 1e-6  # lsm_ocp.regulate's settling tolerance (rad)


def cases(quick: bool):
    """(label, system or a builder, mode, energy) of each case."""
    out = [("double-pendulum-s1 E=2", lambda: lsm_ocp.library.get("double-pendulum-s1"), 1, 2.0)]
    if quick:
        return out
    out += [
        ("double-pendulum-s1 E=8", lambda: lsm_ocp.library.get("double-pendulum-s1"), 1, 8.0),
        ("pendulum-5-paper E=5", lambda: lsm_ocp.library.get("pendulum-5-paper"), 1, 5.0),
        ("robot arm E=2", None, 1, 2.0),
    ]
    return out


def robot_arm(study: Study):
    """The elastic arm of studies/robot_arm.py (UR5 when its wheel is there), or None."""
    missing = [m for m in ("adam", "liecasadi") if importlib.util.find_spec(m) is None]
    if missing:
        print(f"  robot arm skipped: needs {', '.join(missing)} (pip install 'lsm_ocp[urdf]')")
        return None, None
    import robot_arm as arm

    robot, path = arm.robot_urdf(study, "auto")
    if robot != "ur5":
        print("  (the UR5 needs the example-robot-data wheel: the 3-joint arm instead)")
    return robot, arm.build(robot, path)


def stiffer(system):
    return system.with_params(stiffness=STIFFNESS_ERROR * np.asarray(system.params["stiffness"]))


def run_case(study: Study, label, system, mode_number, energy, periods, dampings):
    mode = lsm_ocp.solve_mode(system, mode_number, energy)
    print(f"{label}: T = {mode.period:.8g} s, verified {mode.verified}")
    qbar = mode.equilibrium
    half = (qbar + 0.5 * (mode.q0 - qbar), np.zeros(system.n))
    rows = []
    for D in dampings:
        natural = lsm_ocp.regulate(system, mode, D, start=half, periods=periods)
        harmonic = lsm_ocp.regulate(
            system, mode, D, controller="tracking", reference="harmonic", periods=periods
        )
        error = lsm_ocp.regulate(system, mode, D, plant=stiffer(system), periods=periods)
        ratio = harmonic.torque_rms_total / natural.torque_rms_total
        T = mode.period
        row = {
            "case": label,
            "D": D,
            "T": T,
            "rms_natural": natural.torque_rms_total,
            "rms_harmonic": harmonic.torque_rms_total,
            "ratio": ratio,
            "in_natural": natural.power_in * T,
            "loss_natural": natural.dissipated * T,
            "in_harmonic": harmonic.power_in * T,
            "loss_harmonic": harmonic.dissipated * T,
            "settling": natural.settling_time / T,
            "error_distance": float(np.max(error.distance[error.steady])),
            "error_rms": error.torque_rms_total,
            "error_period": error.period_error,
        }
        rows.append(row)
        print(
            f"  D = {D:g}: torque RMS natural {row['rms_natural']:.4g}, harmonic "
            f"{row['rms_harmonic']:.4g} (x{ratio:.3g}); per period in {row['in_natural']:.6g} J, "
            f"lost {row['loss_natural']:.6g} J; settled after {row['settling']:.3g} periods; "
            f"5 % stiffer plant: distance {row['error_distance']:.2e}, RMS {row['error_rms']:.4g}"
        )
        for name, run in (("natural", natural), ("harmonic", harmonic)):
            balance = abs(run.power_in - run.dissipated) / run.dissipated
            study.check(
                balance <= 1e-4,
                f"{label}, D = {D:g}, {name}: energy in per period = damping loss "
                f"(relative difference {balance:.1e} <= 1e-4)",
            )
        study.check(
            natural.distance[-1] < SETTLING_TOL and abs(natural.period_error) < 1e-6,
            f"{label}, D = {D:g}: the natural run settles on the mode (distance "
            f"{natural.distance[-1]:.1e}, period error {natural.period_error:.1e})",
        )
        study.check(
            ratio > 1,
            f"{label}, D = {D:g}: the harmonic motion costs more torque (x{ratio:.3g})",
        )
        if D == dampings[0]:
            name = label.replace(" ", "_").replace("=", "")
            path = study.out / f"regulation_{name}.png"
            plot_regulation([natural, harmonic], path)
            print(f"  wrote {path}")
    return rows


def write_tables(study: Study, rows) -> None:
    header = (
        "| case | D (N m s/rad) | torque RMS natural | torque RMS harmonic | ratio | "
        "in / lost per period, natural (J) | in / lost per period, harmonic (J) | "
        "settling (periods) | 5 % stiffer plant: distance, RMS, period error |"
    )
    lines = [header, "|" + "---|" * 9]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['D']:g} | {r['rms_natural']:.4g} | {r['rms_harmonic']:.4g} | "
            f"{r['ratio']:.3g} | {r['in_natural']:.5g} / {r['loss_natural']:.5g} | "
            f"{r['in_harmonic']:.5g} / {r['loss_harmonic']:.5g} | {r['settling']:.3g} | "
            f"{r['error_distance']:.1e}, {r['error_rms']:.4g}, {r['error_period']:.1e} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    (study.out / "regulation.md").write_text(text)
    with open(study.out / "regulation.csv", "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"  wrote {study.out / 'regulation.md'}, {study.out / 'regulation.csv'}")


def main(argv=None) -> int:
    args = study_parser(__doc__).parse_args(argv)
    study = Study(args)
    rows = []
    for label, build, mode_number, energy in cases(study.quick):
        if build is None:
            robot, system = robot_arm(study)
            if system is None:
                continue
            label = f"{robot} E={energy:g}"
        else:
            system = build()
        dampings = DAMPINGS[:1] if study.quick else DAMPINGS
        rows += run_case(study, label, system, mode_number, energy, PERIODS[study.quick], dampings)
    write_tables(study, rows)
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
