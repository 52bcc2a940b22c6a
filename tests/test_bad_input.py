"""Bad input gets a clear error, never a hang or a traceback: each case names the
offending value or file (table-driven over the CLI, then the API)."""

import json
import math
import re
import subprocess
import sys

import pytest

import lsm_ocp
from lsm_ocp import FileError
from lsm_ocp.cli import main

MODELS = """
import sys

import casadi as cs
import lsm_ocp


def raises():
    raise RuntimeError("my model is broken")


def exits():
    sys.exit(3)


def singular():
    q = cs.SX.sym("q", 2)
    M = cs.diag(cs.vertcat(1, 1 - q[0] ** 2 / 4))  # singular at |q1| = 2
    return lsm_ocp.MechanicalSystem(q, M, 0.5 * q[0] ** 2 + q[1] ** 2, name="singular")
"""

SPEC = 'system = "double-pendulum-s1"\nparameters = ["stiffness"]\n'
TARGET = "[[targets]]\nmode = 1\nenergy = 2.0\nperiod = 2.7\n"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A small family file and damaged copies of it, design specs and model files."""
    folder = tmp_path_factory.mktemp("bad")
    good = folder / "good.jsonl"
    assert main(["family", "double-pendulum-s1", "--energy-max", "0.3", "--out", str(good)]) == 0
    lines = good.read_text().splitlines(keepends=True)
    header = json.loads(lines[0])
    record = json.loads(lines[1])

    def write(name, text):
        (folder / name).write_text(text)

    missing = json.loads(lines[0])
    del missing["header"]["mode"]
    write("missing_key.jsonl", json.dumps(missing) + "\n" + "".join(lines[1:]))
    wrong = json.loads(lines[0])
    wrong["header"]["energy_max"] = "ten"
    write("wrong_type.jsonl", json.dumps(wrong) + "\n" + "".join(lines[1:]))
    record["mode"]["q0"] = "abc"
    write("bad_record.jsonl", lines[0] + json.dumps(record) + "\n" + "".join(lines[2:]))
    write("list_record.jsonl", lines[0] + "[1, 2, 3]\n" + "".join(lines[1:]))
    write("header_only.jsonl", json.dumps(header) + "\n")
    (folder / "garbage.jsonl").write_bytes(b"\x89\xff\xfe garbage \x00\x01")
    write("spec_mesh.toml", SPEC + "[mesh]\nnodes = 3\n" + TARGET)
    write("spec_figure.toml", SPEC + "[output]\nfigure = 3\n" + TARGET)
    write("spec_no_energy.toml", SPEC + "[[targets]]\nmode = 1\nperiod = 2.7\n")
    write("models.py", MODELS)
    return folder


# (arguments, text the one-line error must contain); {d} is the files' folder
CLI_CASES = [
    ("family double-pendulum-s1 --max-step nan --out {d}/x.jsonl", "--max-step: 'nan'"),
    ("family double-pendulum-s1 --max-step 0 --out {d}/x.jsonl", "--max-step: '0'"),
    ("family double-pendulum-s1 --max-step -0.1 --out {d}/x.jsonl", "--max-step: '-0.1'"),
    ("family double-pendulum-s1 --energy-max inf --out {d}/x.jsonl", "--energy-max: 'inf'"),
    ("family double-pendulum-s1 --intervals 0 --out {d}/x.jsonl", "--intervals: '0'"),
    ("family double-pendulum-s1 --degree 0 --out {d}/x.jsonl", "--degree: '0'"),
    (
        "mode double-pendulum-s1 --energy 0.5 --intervals 10000000",
        "--intervals: 10000000 intervals are more than the 4096 served (MAX_MESH_INTERVALS",
    ),
    ("family double-pendulum-s1 --intervals 4097 --out {d}/x.jsonl", "more than the 4096"),
    ("family double-pendulum-s1 --degree 12 --out {d}/x.jsonl", "degree must be an integer"),
    ("mode double-pendulum-s1 --energy abc", "--energy: 'abc'"),
    ("mode double-pendulum-s1 --mode 3", "from 1 to 2"),
    ("verify {d}/good.jsonl --tol 0", "--tol: '0'"),
    ("verify {d}/good.jsonl --tol 1e-20", "--tol: '1e-20'"),
    # resume refuses options it would otherwise ignore, and files that are not there
    (
        "family double-pendulum-s1 --energy-max 0.3 --intervals 20 --out {d}/good.jsonl --resume",
        "another run (asked for mesh",
    ),
    (
        "family double-pendulum-s1 --energy-max 0.3 --rosenberg --out {d}/good.jsonl --resume",
        "another run (asked for rosenberg True instead of False in the file)",
    ),
    (
        "family double-pendulum-s1 --energy-max 0.3 --max-step 0.05 --out {d}/good.jsonl --resume",
        "another run (asked for max_step 0.05 instead of 0.012 in the file)",
    ),
    ("family double-pendulum-s1 --energy-max 0.1 --out {d}/good.jsonl --resume", "already reaches"),
    ("family double-pendulum-s2 --energy-max 0.3 --out {d}/good.jsonl --resume", "not that model"),
    (
        "family double-pendulum-s1 --energy-max 0.3 --out {d}/nothing.jsonl --resume",
        "nothing.jsonl does not exist",
    ),
    ("family double-pendulum-s1 --energy-max 0.3 --out {d}/good.jsonl", "refusing to overwrite"),
    ("plot {d}/good.jsonl --out {d}/x.png --i 0", "--i 0 is not a coordinate"),
    ("plot {d}/good.jsonl --out {d}/x.png --j 3", "--j 3 is not a coordinate"),
    ("verify {d}/missing_key.jsonl", "missing_key.jsonl: the header is malformed (missing key"),
    ("verify {d}/wrong_type.jsonl", "wrong_type.jsonl: the header is malformed"),
    ("verify {d}/bad_record.jsonl", "bad_record.jsonl: line 2 is malformed"),
    ("plot {d}/list_record.jsonl --out {d}/x.png", "list_record.jsonl: line 2 is a list"),
    ("verify {d}/garbage.jsonl", "garbage.jsonl is not an lsm_ocp file"),
    ("verify {d}/header_only.jsonl", "header_only.jsonl holds no modes"),
    ("plot {d}/header_only.jsonl --out {d}/x.png", "header_only.jsonl holds no modes"),
    ("verify {d}/good.jsonl --system double-pendulum-s2", "not that model"),
    ("design {d}/spec_mesh.toml", "[mesh] has keys ['nodes']"),
    ("design {d}/spec_figure.toml", "[output] figure must be a str, got 3"),
    ("design {d}/spec_no_energy.toml", "entry 1 needs an energy"),
    ("check {d}/models.py:raises", "RuntimeError('my model is broken') at"),
    ("check {d}/models.py:exits", "sys.exit(3) at"),
    ("mode {d}/models.py:singular --energy 2.5", "M(q) is singular or not positive definite"),
]


@pytest.mark.parametrize(("arguments", "message"), CLI_CASES)
def test_cli_bad_input(files, capsys, arguments, message):
    code = main(arguments.format(d=files).split())
    _, err = capsys.readouterr()
    assert code == 2
    assert message in err
    assert "Traceback" not in err


FAMILY_FILE = "an lsm_ocp family file was expected there"
ATLAS_FILE = "an atlas (a .nc file, or a .zarr store: a folder named NAME.zarr) was expected"
# (arguments, the one line naming the path and what was expected); {d} holds a folder "adir"
INPUT_PATH_CASES = [
    ("verify {d}/adir", f"cannot read {{d}}/adir: it is a folder; {FAMILY_FILE}"),
    ("verify {d}/none.jsonl", f"cannot read {{d}}/none.jsonl: it does not exist; {FAMILY_FILE}"),
    ("export {d}/adir --energy 0.2 --out {d}/x.csv", f"{{d}}/adir: it is a folder; {FAMILY_FILE}"),
    ("branches {d}/adir --out {d}/tree", f"{{d}}/adir: it is a folder; {FAMILY_FILE}"),
    ("plot {d}/none.jsonl --out {d}/x.png", f"{{d}}/none.jsonl: it does not exist; {FAMILY_FILE}"),
    (
        "plot {d}/adir --out {d}/x.png",
        "cannot read {d}/adir/index.json: it does not exist; the index of a branch tree",
    ),
    ("atlas {d}/adir", f"cannot read {{d}}/adir: it is a folder; {ATLAS_FILE}"),
    ("atlas {d}/none.zarr", f"cannot read {{d}}/none.zarr: it does not exist; {ATLAS_FILE}"),
    ("sweep {d}/adir", "cannot read {d}/adir: it is a folder; a TOML spec file was expected"),
]


@pytest.mark.parametrize(("arguments", "message"), INPUT_PATH_CASES)
def test_an_input_path_that_is_a_folder_or_missing_is_named(tmp_path, capsys, arguments, message):
    (tmp_path / "adir").mkdir()
    assert main(arguments.format(d=tmp_path).split()) == 2
    err = capsys.readouterr().err
    assert message.format(d=tmp_path) in err and err.count("\n") == 1, err


@pytest.mark.parametrize(
    "read",
    [
        lambda path: lsm_ocp.load_family(path),
        lambda path: lsm_ocp.Mode.load(path),
        lambda path: lsm_ocp.trace_family(
            lsm_ocp.library.get("double-pendulum-s1"), 1, 0.3, resume=path, progress=False
        ),
    ],
    ids=["load_family", "Mode.load", "trace_family resume"],
)
def test_the_api_readers_name_a_folder_given_as_a_file(tmp_path, read):
    with pytest.raises(FileError, match=rf"cannot read {tmp_path}: it is a folder; an lsm_ocp"):
        read(tmp_path)


def test_branches_of_a_family_without_a_branch_point_says_why_and_exits_1(files, tmp_path, capsys):
    """good.jsonl is family 1 to 0.3 J; its first branch point is at 7.758 J."""
    assert main(["branches", str(files / "good.jsonl"), "--out", str(tmp_path / "tree")]) == 1
    out, err = capsys.readouterr()
    assert "0 branches" in out
    assert err == (
        "lsm-ocp branches: double-pendulum-s1 family 1 has no branch point nor period "
        "doubling up to 0.3 J: nothing to switch onto\n"
    )


def test_argparse_errors_exit_2_with_the_usage(capsys):
    assert main(["family", "double-pendulum-s1", "--out", "x.jsonl", "--max-step", "nan"]) == 2
    err = capsys.readouterr().err
    assert "must be a positive, finite number" in err and err.startswith("usage:")


def test_a_model_file_that_raises_names_its_line(files, capsys):
    main(["check", f"{files}/models.py:raises"])
    err = capsys.readouterr().err
    assert f"{files}/models.py:9" in err and err.count("\n") == 1


# -- the API: lsm_ocp's TypeError or ValueError, not CasADi's overload dump ----------------

API_CASES = [
    (lambda s: lsm_ocp.solve_mode(s, 1, "2"), TypeError, "energy must be a number"),
    (lambda s: lsm_ocp.solve_mode(s, [1], 2.0), TypeError, "mode must be an integer"),
    (lambda s: lsm_ocp.solve_mode(s, 1, 2.0, mesh=(10, 6)), TypeError, "mesh must be a"),
    (lambda s: lsm_ocp.solve_mode(s, 1, -1.0), ValueError, "energy must be a positive"),
    (lambda s: lsm_ocp.solve_mode("double-pendulum-s1", 1, 1.0), TypeError, "MechanicalSystem"),
    (lambda s: lsm_ocp.trace_family(s, 1, math.nan), ValueError, "energy_max must be"),
    (lambda s: lsm_ocp.trace_family(s, 1, 1.0, max_step=0.0), ValueError, "max_step must be"),
    (lambda s: lsm_ocp.trace_family(s, 1, 1.0, max_step="0.1"), TypeError, "max_step must be"),
    (lambda s: lsm_ocp.trace_family(s, 1, 1.0, mesh=(10, 6)), TypeError, "mesh must be a"),
    (lambda s: lsm_ocp.trace_family(s, 1), ValueError, "energy_max is required"),
    (lambda s: lsm_ocp.trace_family(s, 1, 1.0, resume="/no/such/file"), FileError, "not exist"),
    (
        lambda s: lsm_ocp.trace_families(s, modes=[1], workers=0, energy_max=1.0),
        ValueError,
        "workers must be",
    ),
    (lambda s: lsm_ocp.Mesh(intervals="ten"), ValueError, "intervals must be an integer"),
    (
        lambda s: lsm_ocp.Mesh(intervals=4097),
        ValueError,
        "intervals must be an integer from 1 to 4096",
    ),
    (
        lambda s: lsm_ocp.ModeTarget(brake_point=[0, 0.04], brake_point_mask=["no", "yes"]),
        TypeError,
        r"ModeTarget.brake_point_mask must be a list of bools .* got \['no', 'yes'\]",
    ),
    (
        lambda s: lsm_ocp.ModeTarget(brake_point=[0, 0.04], brake_point_mask=[0, 1]),
        TypeError,
        "ModeTarget.brake_point_mask must be a list of bools",
    ),
    (
        lambda s: lsm_ocp.ModeTarget(mode=1, energy="2", period=2.7),
        TypeError,
        r"ModeTarget.energy must be a number, got '2' \(str\)",
    ),
    (lambda s: lsm_ocp.ModeTarget(period="2.7"), TypeError, "ModeTarget.period must be a number"),
    (
        lambda s: lsm_ocp.ModeTarget(mode=1.0, period=2.7),
        TypeError,
        "ModeTarget.mode must be an int",
    ),
]


@pytest.mark.parametrize(("call", "error", "message"), API_CASES)
def test_api_bad_input(systems, call, error, message):
    with pytest.raises(error, match=message):
        call(systems("double-pendulum-s1"))


def test_workers_that_cannot_start_fail_fast(tmp_path):
    """A script on standard input cannot be re-imported by spawned workers: the call
    raises at once with the reason (a multiprocessing.Pool respawned them forever)."""
    script = (
        "import lsm_ocp\n"
        "lsm_ocp.trace_families('double-pendulum-s1', workers=2, energy_max=0.2, progress=False)\n"
    )
    run = subprocess.run(
        [sys.executable, "-"], input=script, capture_output=True, text=True, timeout=120
    )
    assert run.returncode != 0
    assert "a worker process of trace_families died" in run.stderr
    assert "workers=1" in run.stderr


def test_design_spec_paths_are_relative_to_the_spec(tmp_path, monkeypatch):
    """`system = "model.py:build"` and the [output] paths are read from the spec's own
    folder, whatever the working directory."""
    from lsm_ocp.redesign.design import read_design_spec

    folder = tmp_path / "project"
    folder.mkdir()
    (folder / "model.py").write_text(
        "import lsm_ocp\n\n\ndef build():\n"
        "    return lsm_ocp.library.double_pendulum('s1', mass=0.5)\n"
    )
    spec = folder / "spec.toml"
    spec.write_text(
        'system = "model.py:build"\nparameters = ["stiffness"]\n'
        '[output]\nfile = "out/design.json"\n' + TARGET
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    arguments, outputs = read_design_spec(spec)
    heavier = lsm_ocp.library.double_pendulum("s1", mass=0.5)
    assert not arguments["system"].differences(heavier)  # the spec folder's model.py
    assert outputs["file"] == folder / "out" / "design.json"
    assert outputs["figure"] == folder / "spec.png"


# -- spec files: every value typed, every key named, grids bounded -------------------------

SWEEP = 'system = "double-pendulum-s1"\nenergy_max = 0.5\n'
GRID = "[grid]\nstiffness = [8.0, 12.0]\n"
DESIGN = 'system = "double-pendulum-s1"\nparameters = ["stiffness"]\n'

# (command, spec text, texts the one-paragraph error must contain besides the spec's path)
SPEC_CASES = [
    # sizes that cannot be served: refused before anything is allocated
    (
        "sweep",
        SWEEP + "[grid]\nstiffness = {start = 1.0, stop = 2.0, num = 100000000000}\n",
        ["[grid] stiffness num = 100000000000", "from 1 to 10000 values", "MAX_AXIS_VALUES"],
    ),
    (
        "sweep",
        SWEEP + "[grid]\nstiffness = {start = 1, stop = 2, num = 1000}\n"
        "rest_angle = {start = 0, stop = 1, num = 1000}\n",
        ["1000 (stiffness) x 1000 (rest_angle) = 1000000 cells", "MAX_CELLS"],
    ),
    ("sweep", SWEEP + "[grid]\nstiffness = {start = 1.0, stop = 2.0, num = -3}\n", ["num = -3"]),
    ("sweep", SWEEP + "[grid]\nstiffness = {start = 1.0, stop = 2.0, num = 0}\n", ["num = 0"]),
    # wrong types: refused, not read as something else
    (
        "sweep",
        SWEEP + "[grid]\nstiffness = {start = 1.0, stop = 2.0, num = 2.5}\n",
        ["[grid] stiffness num must be an int", "got 2.5 (float)"],
    ),
    (
        "sweep",
        SWEEP + "[grid]\nstiffness = {start = 1.0, stop = 2.0, num = true}\n",
        ["num must be an int", "got True (bool)"],
    ),
    (
        "sweep",
        SWEEP + "[grid]\nstiffness = {start = '1', stop = 2.0, num = 3}\n",
        ["[grid] stiffness start must be a number", "got '1' (str)"],
    ),
    ("sweep", SWEEP + "[grid]\nstiffness = [8.0, 'x']\n", ["[grid] stiffness must be a list of"]),
    ("sweep", SWEEP + "[grid]\nstiffness = 8.0\n", ["[grid] stiffness must be a list of"]),
    ("sweep", SWEEP + "[grid]\nstiffness = {start = 1.0, stop = 2.0}\n", ["num is missing"]),
    ("sweep", SWEEP + "[grid]\nstiffness = {start = 1, stop = 2, num = 2, step = 1}\n", ["step"]),
    ("sweep", SWEEP + "[grid]\nmass = [1.0]\n", ["[grid]", "'mass' is not a parameter"]),
    ("sweep", SWEEP + "[grid]\nstiffness = []\n", ["[grid]", "non-empty"]),
    ("sweep", SWEEP + "families = 1\n" + GRID, ["families must be a bool", "got 1 (int)"]),
    ("sweep", SWEEP + "modes = [1.0]\n" + GRID, ["modes must be a list of ints", "[1.0]"]),
    ("sweep", SWEEP + "modes = 1\n" + GRID, ["modes must be a list of ints"]),
    ("sweep", SWEEP + "energies = ['0.5']\n" + GRID, ["energies must be a list of numbers"]),
    ("sweep", SWEEP + "max_step = '0.1'\n" + GRID, ["max_step must be a number", "'0.1'"]),
    (
        "sweep",
        SWEEP + "max_step = 1e-300\n" + GRID,
        ["max_step = 1e-300 J with energy_max = 0.5 J", "MAX_STEPS", "(the spec's max_step)"],
    ),
    ("sweep", "system = 3\nenergy_max = 0.5\n" + GRID, ["system must be a str", "3 (int)"]),
    ("sweep", SWEEP + "[nominal]\nstiffness = 'ten'\n" + GRID, ["[nominal] stiffness must be"]),
    ("sweep", SWEEP + GRID + "[output]\nfile = 3\n", ["[output] file must be a str"]),
    ("sweep", SWEEP + GRID + "[output]\nfiles = 'a.nc'\n", ["[output]", "unknown field(s)"]),
    # a system or [nominal] values the spec cannot give
    ("sweep", 'system = "nope"\nenergy_max = 0.5\n' + GRID, ["system = 'nope': unknown system"]),
    ("sweep", 'system = "m.py:f"\nenergy_max = 0.5\n' + GRID, ["system = 'm.py:f'", "no file"]),
    ("sweep", SWEEP + "[nominal]\nspring = 3.0\n" + GRID, ["[nominal]: ", "['spring']"]),
    ("sweep", SWEEP + "[nominal]\nstiffness = [3.0, 4.0]\n" + GRID, ["[nominal]: ", "2"]),
    # missing keys: named
    ("sweep", 'system = "double-pendulum-s1"\n' + GRID, ["needs", "energy_max is missing"]),
    ("sweep", "energy_max = 0.5\n" + GRID, ["needs", "system is missing"]),
    ("sweep", SWEEP, ["needs", "[grid] is missing"]),
    ("sweep", SWEEP + "[grid]\n", ["[grid] is empty"]),
    ("sweep", SWEEP + "energy_maximum = 1\n" + GRID, ["unknown field(s) ['energy_maximum']"]),
    ("sweep", SWEEP + "[grid\n", ["is not valid TOML"]),
    (
        "design",
        DESIGN + "[[targets]]\nenergy = 2.0\nbrake_point = [0.0, 0.04]\n"
        'brake_point_mask = ["no", "yes"]\n',
        ["[[targets]] entry 1 brake_point_mask must be a list of bools", "['no', 'yes']"],
    ),
    (
        "design",
        DESIGN + '[[targets]]\nenergy = "2"\nperiod = 2.7\n',
        ["[[targets]] entry 1 energy must be a number", "got '2' (str)"],
    ),
    (
        "design",
        DESIGN + "[[targets]]\nmode = 1.0\nenergy = 2.0\nperiod = 2.7\n",
        ["[[targets]] entry 1 mode must be an int", "1.0 (float)"],
    ),
    (
        "design",
        DESIGN + "[[targets]]\nenergy = 2.0\nperiod = 2.7\nsoft = 'yes'\n",
        ["[[targets]] entry 1 soft must be a bool", "'yes'"],
    ),
    (
        "design",
        DESIGN + "[[targets]]\nenergy = 2.0\nbrake_point = ['a', 0.1]\n",
        ["[[targets]] entry 1 brake_point must be a list of numbers"],
    ),
    ("design", DESIGN + "targets = [1]\n", ["[[targets]] must be a list of tables"]),
    ("design", DESIGN + "[mesh]\nintervals = 10.0\n" + TARGET, ["[mesh] intervals must be an int"]),
    ("design", DESIGN + "[mesh]\ndegree = 12\n" + TARGET, ["[mesh]", "degree must be an integer"]),
    (
        "design",
        DESIGN + "[mesh]\nintervals = 10000000\n" + TARGET,
        ["[mesh]", "intervals must be an integer from 1 to 4096 (MAX_MESH_INTERVALS", "10000000"],
    ),
    ("design", DESIGN + "[bounds]\nstiffness = [1, 2, 3]\n" + TARGET, ["[bounds] stiffness"]),
    ("design", DESIGN + "[bounds]\nstiffness = 'wide'\n" + TARGET, ["[bounds] stiffness must be"]),
    ("design", DESIGN + "regularization = true\n" + TARGET, ["regularization must be a number"]),
    ("design", DESIGN.replace('["stiffness"]', '"stiffness"') + TARGET, ["parameters must be a"]),
    ("design", DESIGN, ["needs system, parameters and [[targets]]", "[[targets]] is missing"]),
    ("design", 'parameters = ["stiffness"]\n' + TARGET, ["system is missing"]),
]


@pytest.mark.parametrize(("command", "text", "messages"), SPEC_CASES)
def test_a_bad_spec_is_refused_naming_the_file_and_the_key(
    tmp_path, capsys, command, text, messages
):
    """Read alone (no solve): exit 2, one paragraph naming the spec file and the key."""
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    assert main([command, str(spec)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert f"{spec}: " in err or f"{spec} is not" in err, err
    for message in messages:
        assert message in err, (message, err)


def test_the_design_spec_types_every_field_of_its_tables():
    """The spec's kinds cover ModeTarget's and Mesh's fields, so that none is read untyped."""
    from lsm_ocp.redesign import design as design_module

    assert set(design_module._TARGET_SCHEMA) == set(design_module.ModeTarget.__dataclass_fields__)
    assert set(design_module._MESH_SCHEMA) == set(lsm_ocp.Mesh.__dataclass_fields__)


# -- sweep grids from Python: the same types and bounds -------------------------------------


def test_a_sweep_max_step_past_max_steps_is_refused_before_the_cluster(tmp_path, monkeypatch):
    """Every cell would fail: sweep refuses it (naming max_step, not a family flag)
    before starting a cluster or writing its file."""
    from lsm_ocp.scale import sweep as sweep_module

    def no_cluster(*_, **__):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(sweep_module, "dask_client", no_cluster)
    out = tmp_path / "atlas.nc"
    with pytest.raises(ValueError, match=r"max_step = 1e-300 J .* \(MAX_STEPS\)") as caught:
        lsm_ocp.sweep("double-pendulum-s1", {"stiffness": [8.0]}, energy_max=0.5,
                      max_step=1e-300, workers=2, out=out, progress=False)  # fmt: skip
    assert "--max-step" not in str(caught.value) and not out.exists()


def test_spec_outputs_are_named_by_their_spec_key(tmp_path, capsys):
    """An output from the spec's [output] that cannot be written is named by that key,
    not by the --out flag the command was not given."""
    (tmp_path / "notes.txt").write_text("not a folder")
    for command, text in (("sweep", SWEEP + GRID), ("design", DESIGN + TARGET)):
        spec = tmp_path / f"{command}.toml"
        spec.write_text(text + '[output]\nfile = "notes.txt/x.out"\n')
        assert main([command, str(spec)]) == 2
        err = capsys.readouterr().err
        assert f"{spec} [output] file {tmp_path}/notes.txt/x.out cannot be written" in err, err
        assert "--out" not in err


GRID_CASES = [
    ({"stiffness": ["8"]}, "grid['stiffness'] must be a list of numbers, got ['8']"),
    ({"stiffness": [True, False]}, "grid['stiffness'] must be a list of numbers, got [True"),
    ({"stiffness": [[1, 2], [3]]}, "grid['stiffness'] must be a list of numbers"),
    ({"stiffness": list(range(1, 10_002))}, "10001 values, more than the 10000"),
    (
        {"stiffness": list(range(1, 1001)), "rest_angle": list(range(101))},
        "1000 (stiffness) x 101 (rest_angle) = 101000 cells, more than the 100000",
    ),
]


@pytest.mark.parametrize(("grid", "message"), GRID_CASES)
def test_a_grid_of_other_types_or_too_large_to_serve_is_refused(systems, grid, message):
    from lsm_ocp.scale.grid import grid_axes

    with pytest.raises(ValueError, match=re.escape(message)):
        grid_axes(systems("double-pendulum-s1"), grid)


# -- atlases: resume with another grid, quantities that cannot be drawn ----------------------


@pytest.fixture(scope="module")
def unsolved_atlas(tmp_path_factory):
    """An atlas file with no cell computed (nothing solved): stiffness 8, 10, 12."""
    pytest.importorskip("xarray")
    from lsm_ocp.scale.dataset import build_dataset, write_dataset
    from lsm_ocp.scale.grid import grid_axes

    system = lsm_ocp.library.get("double-pendulum-s1")
    options = {
        "modes": [1, 2],
        "energy_max": 0.5,
        "max_step": None,
        "energies": [0.5],
        "families": False,
        "continuation": None,
    }
    path = tmp_path_factory.mktemp("atlas") / "unsolved.nc"
    write_dataset(
        build_dataset(system, grid_axes(system, {"stiffness": [8, 10, 12]}), options, []), path
    )
    return path


def _resume(path, grid, modes=(1, 2), energy_max=0.5):
    from lsm_ocp.scale.atlas import sweep

    sweep("double-pendulum-s1", grid, list(modes), energy_max, [energy_max], out=path,
          resume=True, workers=1)  # fmt: skip


def _figure(path, quantities):
    from lsm_ocp.scale.atlas import load_atlas
    from lsm_ocp.viz.plot import atlas_figure

    atlas_figure(load_atlas(path), quantities=quantities)


ATLAS_CASES = [
    (
        lambda path: _resume(path, {"stiffness": [8.0, 10.0, 14.0]}),
        FileError,
        "grid stiffness: 3 values in the file, 3 asked (12 only in the file; 14 only asked)",
    ),
    (
        lambda path: _resume(path, {"stiffness": [8.0, 10.0]}),
        FileError,
        "grid stiffness: 3 values in the file, 2 asked (12 only in the file)",
    ),
    (
        lambda path: _resume(path, {"rest_angle": [0.0]}),
        FileError,
        "grid axes stiffness in the file, rest_angle asked",
    ),
    # option differences in the words `family --resume` uses: the asked value first
    (
        lambda path: _resume(path, {"stiffness": [8.0, 10.0, 12.0]}, modes=[1]),
        FileError,
        "another sweep (asked for modes [1] instead of [1, 2] in the file)",
    ),
    (
        lambda path: _resume(path, {"stiffness": [8.0, 10.0, 12.0]}, energy_max=0.4),
        FileError,
        "(asked for energy_max 0.4 instead of 0.5 in the file; asked for energies [0.4] "
        "instead of [0.5] in the file)",
    ),
    (lambda path: _figure(path, ["q0"]), ValueError, "quantities: 'q0' cannot be drawn"),
    (lambda path: _figure(path, ["period", "nope"]), ValueError, "'nope' cannot be drawn"),
    (lambda path: _figure(path, ["status"]), ValueError, "give some of all_verified, attempts"),
]


@pytest.mark.parametrize(("call", "error", "message"), ATLAS_CASES)
def test_atlas_bad_input(unsolved_atlas, call, error, message):
    before = unsolved_atlas.read_bytes()
    with pytest.raises(error, match=re.escape(message)):
        call(unsolved_atlas)
    assert unsolved_atlas.read_bytes() == before  # the file untouched


def test_the_cli_atlas_refuses_a_quantity_it_cannot_draw(unsolved_atlas, tmp_path, capsys):
    figure = tmp_path / "atlas.png"
    assert main(["atlas", str(unsolved_atlas), "--plot", str(figure), "--quantities", "q0"]) == 2
    err = capsys.readouterr().err
    assert "'q0' cannot be drawn" in err and "period" in err and "Traceback" not in err
    assert not figure.exists()
