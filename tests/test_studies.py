"""Every study script runs with --quick, passes its self-checks and writes its outputs."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

STUDIES = Path(__file__).resolve().parents[1] / "studies"

CASES = [  # (script and arguments, outputs); the 2-DoF families traced first are reused
    (["paper_table.py"], ["paper_table.md", "paper_table.csv"]),
    (["paper_generators.py"], ["paper_generators.png", "paper_generators.pdf"]),
    (["paper_min_potential.py"], ["paper_min_potential.png", "paper_min_potential.pdf"]),
    (
        ["paper_pendulum5.py"],
        [
            f"pendulum5_{name}.{suffix}"
            for name in ("matrix", "cartesian", "fourth")
            for suffix in ("png", "pdf")
        ],
    ),
    (
        ["atlas_double_pendulum.py"],
        [
            "atlas_double_pendulum-quick.nc",
            "atlas_double_pendulum.png",
            "atlas_double_pendulum_overview.png",
        ],
    ),
    (["bifurcations.py"], ["bifurcations.md", "bifurcations_double-pendulum-s1-1.png"]),
    (["design_pick_and_place.py"], ["design_pick_and_place.png", "design_pick_and_place.json"]),
    (["design_periods.py"], ["design_periods.png", "design_periods.json"]),
    (
        ["stability_map.py"],
        ["stability_map.md", "stability_map_double_pendulum.png", "stability_map_pendulum5.png"],
    ),
    (
        ["animate_mode.py", "double-pendulum-s1", "--mode", "2", "--energy", "1"],
        ["double-pendulum-s1-mode2-E1.gif"],
    ),
    (
        ["robot_arm.py", "--robot", "arm3"],  # the written arm, with or without the UR5 wheel
        [
            "robot_arm.urdf",
            "robot_arm_check.txt",
            *(
                f"robot_arm_{name}.{suffix}"
                for name in ("families", "poses")
                for suffix in ("png", "pdf")
            ),
        ],
    ),
]
CASES.append(
    (["regulation.py"], ["regulation.md", "regulation.csv", "regulation_double-pendulum-s1_E2.png"])
)
NEEDS = {"robot_arm.py": ("adam", "liecasadi")}  # script -> modules it needs (lsm_ocp[urdf])


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    """One output folder for the module, so that the scripts share the family cache."""
    return tmp_path_factory.mktemp("studies-out")


@pytest.mark.parametrize(("command", "outputs"), CASES, ids=[case[0][0] for case in CASES])
def test_study_runs_quick(command, outputs, out):
    missing = [name for name in NEEDS.get(command[0], ()) if importlib.util.find_spec(name) is None]
    if missing:
        pytest.skip(f"{command[0]} needs {', '.join(missing)} (pip install 'lsm_ocp[urdf]')")
    result = subprocess.run(
        [sys.executable, str(STUDIES / command[0]), *command[1:], "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "runtime (quick)" in result.stdout
    for name in outputs:
        assert (out / name).stat().st_size > 0, name
