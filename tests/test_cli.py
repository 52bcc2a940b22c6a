import importlib.util
import json

import pytest
from PIL import Image

import lsm_ocp
from lsm_ocp.cli import main
from lsm_ocp.errors import FileError


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_systems_lists_builtins(capsys):
    code, out, _ = run(capsys, "systems")
    assert code == 0
    assert "pendulum-5-paper" in out and "double-pendulum-s2" in out


def test_check_json_pendulum_5_paper(capsys):
    code, out, _ = run(capsys, "check", "pendulum-5-paper", "--json")
    assert code == 0
    data = json.loads(out)
    assert data["guaranteed_eigenmanifolds"] == 5
    assert data["rosenberg_predicted"] is True
    assert data["omega_squared"][0] == pytest.approx(2.5957, abs=5e-5)


def test_check_table(capsys):
    code, out, _ = run(capsys, "check", "double-pendulum-s1")
    assert code == 0 and "Rosenberg manifolds predicted: yes" in out


BAD_MODELS = """
import casadi as cs
import lsm_ocp

def asymmetric():
    q = cs.SX.sym("q", 2)
    M = cs.vertcat(cs.horzcat(1, q[0]), cs.horzcat(0, 1))
    return lsm_ocp.MechanicalSystem(q, M, cs.sumsqr(q))

def inverted():
    q = cs.SX.sym("q", 1)
    return lsm_ocp.MechanicalSystem(q, cs.SX(1), -q[0] ** 2, name="inverted")

def not_positive_definite():
    q = cs.SX.sym("q", 2)
    return lsm_ocp.MechanicalSystem(q, cs.SX(cs.DM([[1, 0], [0, -1]])), cs.sumsqr(q))
"""


@pytest.mark.parametrize(
    ("function", "message"),
    [
        ("asymmetric", "not symmetric"),
        ("inverted", "no strict local minimum"),
        ("not_positive_definite", "not positive definite"),
        ("missing", "no function 'missing'"),
    ],
)
def test_bad_models_give_one_paragraph_errors(tmp_path, capsys, function, message):
    path = tmp_path / "bad.py"
    path.write_text(BAD_MODELS)
    code, _out, err = run(capsys, "check", f"{path}:{function}")
    assert code == 2
    assert message in err
    assert "Traceback" not in err and err.count("\n") == 1


RESONANT_MODEL = """
import casadi as cs
import numpy as np
import lsm_ocp

def henon_heiles():
    q = cs.SX.sym("q", 2)
    potential = 0.5 * (q[0] ** 2 + q[1] ** 2) + q[0] ** 2 * q[1] - q[1] ** 3 / 3
    return lsm_ocp.MechanicalSystem(q, cs.SX(np.eye(2)), potential, name="henon-heiles")
"""


@pytest.mark.parametrize(
    "arguments",
    [["mode", "--energy", "0.02"], ["family", "--energy-max", "0.02", "--out", "hh.jsonl"]],
    ids=["mode", "family"],
)
def test_a_warning_is_printed_once_as_one_line(tmp_path, capsys, arguments):
    """The 1:1 resonance of Henon-Heiles is warned of by solve_mode and by the trace in
    it: the command prints it once, as "warning: ...", without Python's file:line form."""
    path = tmp_path / "hh.py"
    path.write_text(RESONANT_MODEL)
    command, *options = arguments
    options = [str(tmp_path / o) if o.endswith(".jsonl") else o for o in options]
    code, _out, err = run(capsys, command, f"{path}:henon_heiles", *options)
    assert code == 0
    warned = [line for line in err.splitlines() if "resonant" in line]
    assert warned == [
        "warning: henon-heiles: mode 1 is resonant (frequency ratios [1. 1.], margin 0.00e+00); "
        "the Lyapunov subcenter theorem does not guarantee a unique family, and the solve may "
        "land on another family."
    ], err
    assert "UserWarning" not in err and "cli.py" not in err


def test_unknown_system_name(capsys):
    code, _, err = run(capsys, "check", "no-such-system")
    assert code == 2 and "unknown system" in err


# -- animate and verify --system with a URDF ---------------------------------------------------

TWO_LINK_URDF = """<?xml version="1.0"?>
<robot name="two-link">
  <link name="base"/>
  <joint name="shoulder" type="continuous">
    <parent link="base"/><child link="upper"/><axis xyz="0 1 0"/>
  </joint>
  <link name="upper"><inertial><origin xyz="0 0 -1"/><mass value="0.4"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="elbow" type="continuous">
    <parent link="upper"/><child link="lower"/><origin xyz="0 0 -1"/><axis xyz="0 1 0"/>
  </joint>
  <link name="lower"><inertial><origin xyz="0 0 -1"/><mass value="0.4"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
</robot>
"""

requires_adam = pytest.mark.skipif(
    importlib.util.find_spec("adam") is None or importlib.util.find_spec("liecasadi") is None,
    reason="URDF systems need lsm_ocp[urdf] (adam-robotics, liecasadi)",
)


def test_animate_a_library_system_writes_a_gif(tmp_path, capsys):
    path = tmp_path / "mode.gif"
    code, out, _ = run(
        capsys,
        "animate",
        "double-pendulum-s1",
        "--energy",
        "0.5",
        "--frames",
        "4",
        "--out",
        str(path),
    )
    assert code == 0, out
    assert path.stat().st_size > 1000
    assert path.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    with Image.open(path) as gif:
        assert gif.n_frames == 4
    # the period printed is that of the mode at 0.5 J (solve_mode, independently)
    mode = lsm_ocp.solve_mode(lsm_ocp.library.get("double-pendulum-s1"), 1, 0.5)
    assert f"T = {mode.period:.12g} s" in out
    # an existing file is kept unless --force
    code, _, err = run(capsys, "animate", "double-pendulum-s1", "--out", str(path))
    assert code == 2 and "exists" in err


def test_animate_a_mode_file_and_refuses_other_suffixes(tmp_path, capsys):
    saved = tmp_path / "mode.json"
    code, _, _ = run(capsys, "mode", "pendulum-5", "--energy", "0.2", "--save", str(saved))
    assert code == 0
    gif = tmp_path / "from-file.gif"
    code, out, _ = run(capsys, "animate", str(saved), "--frames", "3", "--out", str(gif))
    assert code == 0 and "pendulum-5 mode 1 at E = 0.2 J" in out
    with Image.open(gif) as image:
        assert image.n_frames == 3
    code, _, err = run(capsys, "animate", str(saved), "--out", str(tmp_path / "x.png"))
    assert code == 2 and ".gif or .mp4" in err
    code, _, err = run(capsys, "animate", str(saved), "--energy", "1", "--out", str(gif))
    assert code == 2


@requires_adam
def test_verify_takes_a_urdf_system_with_its_options(tmp_path, capsys):
    urdf = tmp_path / "two-link.urdf"
    urdf.write_text(TWO_LINK_URDF)
    family = tmp_path / "family.jsonl"
    code, _, _ = run(
        capsys,
        "family",
        str(urdf),
        "--stiffness",
        "10,20",
        "--energy-max",
        "0.05",
        "--out",
        str(family),
        "--json",
    )
    assert code == 0
    modes = len(lsm_ocp.load_family(family))
    code, out, _ = run(capsys, "verify", str(family), "--system", str(urdf), "--stiffness", "10,20")
    assert code == 0
    assert f"{modes} of {modes} modes verified" in out
    # another stiffness is another model: refused, saying what differs
    code, _, err = run(
        capsys,
        "verify",
        str(family),
        "--system",
        str(urdf),
        "--stiffness",
        "10,20",
        "--param",
        "stiffness=11,20",
    )
    assert code == 2 and "stiffness" in err and "differ" in err
    # URDF options without --system
    code, _, err = run(capsys, "verify", str(family), "--stiffness", "10,20")
    assert code == 2 and "--system" in err
    # the family of the URDF robot animates from its file: the stored model has the points
    gif = tmp_path / "robot.gif"
    code, out, _ = run(
        capsys, "animate", str(family), "--energy", "0.05", "--frames", "2", "--out", str(gif)
    )
    assert code == 0 and gif.stat().st_size > 1000


# -- refusals before any work: sizes, output paths, flags (issue 29) -------------------------

A_FILE = "notes.txt"  # a regular file in the test's folder: nothing can be written under it
SWEEP_SPEC = """system = "double-pendulum-s1"
energy_max = 0.5
[grid]
stiffness = [8.0, 12.0]
"""
DESIGN_SPEC = """system = "double-pendulum-s1"
parameters = ["stiffness"]
[bounds]
stiffness = [1.0, 30.0]
[[targets]]
mode = 1
energy = 2.0
period = 2.7
"""


@pytest.fixture(scope="module")
def small_family(tmp_path_factory):
    """A family file of double-pendulum-s1 to 0.4 J (max_step 0.016 J, the default)."""
    path = tmp_path_factory.mktemp("family") / "dp1.jsonl"
    code = main(["family", "double-pendulum-s1", "--energy-max", "0.4", "--out", str(path)])
    assert code == 0
    return path


@pytest.mark.parametrize(
    ("argv", "message", "absent"),
    [
        (
            "animate {family} --energy 0.3 --frames 100000000 --out {d}/a.gif",
            "argument --frames: 100000000 frames are more than the 1000 served (MAX_FRAMES",
            "a.gif",
        ),
        (
            "export {family} --energy 0.3 --samples 100000000 --out {d}/t.csv",
            "argument --samples: 100000000 samples are more than the 1000000 served",
            "t.csv",
        ),
        (
            "mode double-pendulum-s1 --samples 1000001 --out {d}/t.csv",
            "argument --samples: 1000001 samples are more than",
            "t.csv",
        ),
        (
            "regulate {family} --energy 0.3 --damping 0.1 --periods 1000 "
            "--samples-per-period 1000 --out {d}/r.csv",
            "--periods 1000 x --samples-per-period 1000 is 1000001 samples",
            "r.csv",
        ),
        (
            "family double-pendulum-s1 --out {d}/notes.txt/f.jsonl",
            "--out {d}/notes.txt/f.jsonl cannot be written: {d}/notes.txt is a file, not a folder",
            "notes.txt/f.jsonl",
        ),
        (
            "mode double-pendulum-s1 --save {d}/notes.txt/m.json",
            "--save {d}/notes.txt/m.json cannot be written: {d}/notes.txt is a file",
            "notes.txt/m.json",
        ),
        (
            "mode double-pendulum-s1 --out {d}/notes.txt/deeper/t.csv",
            "--out {d}/notes.txt/deeper/t.csv cannot be written: {d}/notes.txt is a file",
            "notes.txt/deeper",
        ),
        (
            "export {family} --energy 0.3 --out {d}/notes.txt/t.csv",
            "--out {d}/notes.txt/t.csv cannot be written",
            "notes.txt/t.csv",
        ),
        (
            "animate {family} --energy 0.3 --out {d}/notes.txt/a.gif",
            "--out {d}/notes.txt/a.gif cannot be written",
            "notes.txt/a.gif",
        ),
        (
            "regulate {family} --energy 0.3 --damping 0.1 --save {d}/notes.txt/r.json",
            "--save {d}/notes.txt/r.json cannot be written",
            "notes.txt/r.json",
        ),
        (
            "branches {family} --out {d}/notes.txt",
            "--out {d}/notes.txt is a file, not a folder",
            "notes.txt/index.json",
        ),
        (
            "branches {family} --plot {d}/notes.txt/b.png",
            "--plot {d}/notes.txt/b.png cannot be written",
            "dp1-branches",
        ),
        (
            "atlas {d}/none.nc --plot {d}/notes.txt/a.png",
            "--plot {d}/notes.txt/a.png cannot be written",
            "notes.txt/a.png",
        ),
        (
            "plot {family} --out {d}/notes.txt/p.png",
            "--out {d}/notes.txt/p.png cannot be written",
            "notes.txt/p.png",
        ),
        (
            "sweep {d}/sweep.toml --out {d}/notes.txt/a.nc",
            "--out {d}/notes.txt/a.nc cannot be written",
            "notes.txt/a.nc",
        ),
        (
            "sweep {d}/sweep.toml --out {d}/a.nc --plot {d}/notes.txt/a.png",
            "--plot {d}/notes.txt/a.png cannot be written",
            "a.nc",
        ),
        (
            "design {d}/design.toml --out {d}/notes.txt/d.json",
            "--out {d}/notes.txt/d.json cannot be written",
            "notes.txt/d.json",
        ),
        (
            "design {d}/design.toml --out {d}/d.json --plot {d}/d.txt",
            "--plot {d}/d.txt: a figure is written as .png or .pdf",
            "d.json",
        ),
        (
            "family double-pendulum-s1 --out {d}/a-folder",
            "--out {d}/a-folder is a folder, not a file",
            "a-folder/anything",
        ),
        (
            "family double-pendulum-s1 --out {d}/f.jsonl --plot {d}/f.txt",
            "--plot {d}/f.txt: a figure is written as .png or .pdf",
            "f.jsonl",
        ),
        (
            "family double-pendulum-s1 --out {d}/f.jsonl --max-step 1e-300",
            "max_step = 1e-300 J with energy_max = 10 J: reaching energy_max takes at least "
            "1e+301 steps, more than the 100000 a trace may take (MAX_STEPS)",
            "f.jsonl",
        ),
        (
            "branches {family} --energy-max 1e300 --out {d}/tree",
            "energy_max = 1e+300 J: reaching energy_max takes at least",
            "tree",
        ),
    ],
)
def test_refused_before_any_work_naming_the_flag(
    tmp_path, capsys, small_family, argv, message, absent
):
    (tmp_path / A_FILE).write_text("the user's notes\n")
    (tmp_path / "a-folder").mkdir()
    (tmp_path / "sweep.toml").write_text(SWEEP_SPEC)
    (tmp_path / "design.toml").write_text(DESIGN_SPEC)
    before = small_family.read_bytes()
    d = str(tmp_path)
    code, _, err = run(capsys, *argv.format(d=d, family=small_family).split())
    assert code == 2, err
    assert message.format(d=d) in " ".join(err.split()), err
    assert "Traceback" not in err and "Errno" not in err
    assert not (tmp_path / absent).exists()
    assert (tmp_path / A_FILE).read_text() == "the user's notes\n"
    assert small_family.read_bytes() == before


@requires_adam
@pytest.mark.parametrize(
    ("argv", "code", "message"),
    [
        # a negative number list after --stiffness is its value, not an option; the model
        # then refuses the negative stiffness itself
        ("--stiffness -50,-50", 2, "negative stiffness (shoulder = -50, elbow = -50)"),
        ("--stiffness=-50,-50", 2, "negative stiffness (shoulder = -50, elbow = -50)"),
        ("--stiffness -5e1", 2, "negative stiffness (shoulder = -50, elbow = -50)"),
        ("--stiffness 10,20 --gravity -9.81", 0, ""),
    ],
)
def test_negative_numbers_after_a_flag_are_values(tmp_path, capsys, argv, code, message):
    urdf = tmp_path / "two-link.urdf"
    urdf.write_text(TWO_LINK_URDF)
    got, _, err = run(capsys, "check", str(urdf), *argv.split())
    assert got == code, err
    assert message in err and "expected one argument" not in err


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (
            lambda d, family: lsm_ocp.Mode.load(family),
            FileError,
            "is a family file (a header line, then one record per line), not a mode file "
            "(one document): read it with lsm_ocp.load_family(path); take one mode of it with "
            "family.mode_at(energy)",
        ),
        (
            lambda d, family: lsm_ocp.trace_family(
                lsm_ocp.library.get("double-pendulum-s1"), 1, 0.4, checkpoint=d, progress=False
            ),
            FileError,
            "is an existing folder; refusing to overwrite it. A file (a family checkpoint, "
            "a mode, a design) cannot be written there: give the path of a file.",
        ),
        (
            lambda d, family: lsm_ocp.load_family(family).save(d, overwrite=True),
            FileError,
            "is a folder, not a file",
        ),
        (
            lambda d, family: lsm_ocp.load_family(
                family, lsm_ocp.library.get("double-pendulum-s1").with_params(stiffness=11.0)
            ),
            FileError,
            "where the file is another run's checkpoint or branch (e.g. in the folder of "
            "`lsm-ocp branches --out`), write to another file or folder (another --out)",
        ),
        (
            lambda d, family: lsm_ocp.ContinuationOptions(max_step=-1.0),
            ValueError,
            "max_step must be a positive, finite number of J, got -1.0",
        ),
        (
            lambda d, family: lsm_ocp.ContinuationOptions(max_step=1e-3).resolved(1e3),
            ValueError,
            "reaching energy_max takes at least 1e+06 steps",
        ),
    ],
)
def test_api_errors_name_the_file_or_argument(tmp_path, small_family, call, error, message):
    with pytest.raises(error) as caught:
        call(tmp_path, small_family)
    assert message in str(caught.value)
    assert list(tmp_path.iterdir()) == []


def test_family_progress_goes_to_stderr_with_json_too(tmp_path, capsys):
    out = tmp_path / "f.jsonl"
    argv = ["family", "double-pendulum-s1", "--energy-max", "0.2", "--out", out, "--json"]
    code, stdout, err = run(capsys, *map(str, argv))
    assert code == 0, err
    assert json.loads(stdout)["modes"] == len(lsm_ocp.load_family(out))  # stdout: JSON only
    assert "double-pendulum-s1 mode 1 [" in err and "E = " in err


def test_mode_progress_goes_to_stderr_with_json_too(capsys):
    """mode traces from the linear limit: its progress on stderr, stdout the JSON alone;
    solve_mode(progress=False) prints nothing (energies of this test alone: a mode solved
    before is kept by the system, and its trace is not run again)."""
    code, stdout, err = run(capsys, "mode", "double-pendulum-s1", "--energy", "0.137", "--json")
    assert code == 0, err
    assert json.loads(stdout)["energy"] == pytest.approx(0.137)
    assert "double-pendulum-s1 mode 1 [" in err and "E = " in err
    lsm_ocp.solve_mode(lsm_ocp.library.get("double-pendulum-s1"), 1, 0.141, progress=False)
    assert capsys.readouterr().err == ""


def test_export_says_its_phases_on_stderr(tmp_path, capsys, small_family):
    out = tmp_path / "e.csv"
    argv = ["export", small_family, "--energy", "0.3", "--samples", "11", "--out", out]
    code, stdout, err = run(capsys, *map(str, argv))
    assert code == 0, err
    assert "trajectory: sampling 11 points over one period" in err
    assert f"trajectory: writing {out} (11 rows)" in err
    assert "trajectory:" not in stdout and f"wrote {out}" in stdout


def test_animate_counts_its_frames_on_stderr_every_tenth(tmp_path, capsys):
    saved = tmp_path / "mode.json"
    assert run(capsys, "mode", "pendulum-5", "--energy", "0.2", "--save", str(saved))[0] == 0
    gif = tmp_path / "a.gif"
    code, stdout, err = run(capsys, "animate", str(saved), "--frames", "20", "--out", str(gif))
    assert code == 0, err
    counted = [line for line in err.splitlines() if line.startswith("animate: frame")]
    assert counted == [f"animate: frame {k}/20" for k in range(2, 21, 2)]
    assert f"animate: writing {gif} (20 frames)" in err
    assert "animate:" not in stdout


def test_design_says_its_stages_on_stderr_and_json_stays_clean(tmp_path, capsys):
    (tmp_path / "design.toml").write_text(DESIGN_SPEC)
    argv = ["design", tmp_path / "design.toml", "--out", tmp_path / "d.json", "--json"]
    code, stdout, err = run(capsys, *map(str, argv))
    assert code in (0, 1), err
    assert json.loads(stdout)["free"] == ["stiffness"]  # stdout: JSON only
    lines = err.splitlines()
    for stage in (
        "design: tracing target(s) 1: family 1 of the nominal system to 2 J by trace_family",
        "design: building the NLP (1 target(s), 1 free)",
        "design: solving (IPOPT), target values at 1 ...",
        "design: checking target(s) 1: family 1 of the designed system to 2 J by trace_family",
    ):
        assert any(line.startswith(stage) for line in lines), stage
    assert any(line.startswith("design: IPOPT ") and "iterations" in line for line in lines)
