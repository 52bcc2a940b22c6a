"""Trajectories out (`lsm_ocp.export`, `Mode.sample(velocities=True)`) and the CLI's system
options: CSV and npz files read back with the csv module and numpy, qdot = M(q)^-1 p
checked independently, `lsm-ocp mode --out`, `lsm-ocp export`, a URDF SYSTEM and
`--param` (the linear period against a numpy eigenproblem written here)."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import lsm_ocp
from lsm_ocp.checks import MAX_SAMPLES
from lsm_ocp.cli import main
from lsm_ocp.errors import FileError
from lsm_ocp.io.export import trajectory, write_trajectory
from lsm_ocp.viz.animate import MAX_FRAMES, animate_mode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_urdf import pendulum_urdf  # the URDF writer of the URDF tests

ENERGY = 1.0
SAMPLES = 201


@pytest.fixture(scope="module")
def mode():
    system = lsm_ocp.library.get("double-pendulum-s1")
    result = lsm_ocp.solve_mode(system, 1, ENERGY)
    assert result.verified
    return result


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def read_csv(path):
    """(header, rows as lists of the cell texts), with the csv module."""
    with open(path, newline="") as stream:
        rows = list(csv.reader(stream))
    return rows[0], rows[1:]


def expected_header(names):
    return (
        ["t"]
        + [f"q_{c}" for c in names]
        + [f"qdot_{c}" for c in names]
        + [f"p_{c}" for c in names]
        + ["energy"]
    )


def independent_velocities(system, q, p, params):
    return np.array(
        [np.linalg.solve(np.array(system.M(qk, params)), pk) for qk, pk in zip(q, p, strict=True)]
    )


# -- the files --------------------------------------------------------------------------------


def test_csv_reads_back_with_header_and_17_digits(mode, tmp_path):
    path = write_trajectory(mode, tmp_path / "mode.csv", samples=SAMPLES)
    header, rows = read_csv(path)
    assert header == expected_header(["q1", "q2"])
    assert len(rows) == SAMPLES and all(len(row) == len(header) for row in rows)
    assert not Path(path).read_text().startswith("#")
    # every number reads back to the same double (17 significant digits)
    data = trajectory(mode, SAMPLES)
    table = np.column_stack([data["t"], data["q"], data["qdot"], data["p"], data["energy"]])
    values = np.array([[float(cell) for cell in row] for row in rows])
    np.testing.assert_array_equal(values, table)
    digits = [cell.lstrip("-").split("e")[0].replace(".", "").lstrip("0") for cell in rows[1][1:]]
    assert max(len(d) for d in digits) == 17
    np.testing.assert_array_equal(np.loadtxt(path, delimiter=",", skiprows=1), table)


def test_npz_reads_back(mode, tmp_path):
    path = write_trajectory(mode, tmp_path / "mode.npz", samples=SAMPLES)
    with np.load(path) as data:  # no pickles: the names are a string array
        assert set(data.files) == {"t", "q", "qdot", "p", "energy", "coordinates"}
        assert data["coordinates"].tolist() == ["q1", "q2"]
        assert data["t"].shape == (SAMPLES,) and data["energy"].shape == (SAMPLES,)
        assert data["q"].shape == data["qdot"].shape == data["p"].shape == (SAMPLES, 2)
        q, p = mode.sample(data["t"])
        np.testing.assert_array_equal(data["q"], q)
        np.testing.assert_array_equal(data["p"], p)


def test_uniform_grid_with_both_ends(mode, tmp_path):
    path = write_trajectory(mode, tmp_path / "mode.csv", samples=SAMPLES)
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    t, q, p = table[:, 0], table[:, 1:3], table[:, 5:7]
    assert t[0] == 0.0 and t[-1] == mode.period
    np.testing.assert_allclose(np.diff(t), mode.period / (SAMPLES - 1), rtol=1e-12)
    np.testing.assert_allclose(q[0], q[-1], rtol=0, atol=1e-8)
    np.testing.assert_allclose(p[0], p[-1], rtol=0, atol=1e-8)
    np.testing.assert_allclose(q[0], mode.q0, rtol=0, atol=1e-8)  # starts at the brake point
    np.testing.assert_allclose(q[(SAMPLES - 1) // 2], mode.q1, rtol=0, atol=1e-8)


def test_velocities_are_inverse_inertia_times_momenta(mode, tmp_path):
    path = write_trajectory(mode, tmp_path / "mode.csv", samples=SAMPLES)
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    q, qdot, p = table[:, 1:3], table[:, 3:5], table[:, 5:7]
    expected = independent_velocities(mode.system, q, p, mode.params)
    np.testing.assert_allclose(qdot, expected, rtol=0, atol=1e-12)
    # and they are the time derivative of q: central differences on a fine grid
    h = 1e-5
    times = np.linspace(0.1, mode.period - 0.1, 7)
    _, qdot_sampled, _ = mode.sample(times, velocities=True)
    difference = (mode.sample(times + h)[0] - mode.sample(times - h)[0]) / (2 * h)
    np.testing.assert_allclose(qdot_sampled, difference, rtol=0, atol=1e-6)


def test_energy_column_is_constant_and_the_modes_energy(mode, tmp_path):
    path = write_trajectory(mode, tmp_path / "mode.csv", samples=SAMPLES)
    energy = np.loadtxt(path, delimiter=",", skiprows=1)[:, -1]
    assert np.ptp(energy) < 1e-8
    np.testing.assert_allclose(energy, mode.energy, rtol=0, atol=1e-8)


def test_batched_export_equals_a_per_sample_evaluation(mode):
    """qdot and the energy of `trajectory` (one mapped CasADi call per array) against
    each sample on its own: numpy's solve of M(q) qdot = p, and 1/2 p . qdot + V(q)."""
    data = trajectory(mode, 257)
    system, params = mode.system, np.asarray(mode.params, dtype=float)
    q, p = mode.sample(data["t"])
    np.testing.assert_array_equal(data["q"], q)
    np.testing.assert_array_equal(data["p"], p)
    qdot = independent_velocities(system, q, p, params)
    np.testing.assert_allclose(data["qdot"], qdot, rtol=1e-13, atol=1e-14)
    floor = float(system.V(mode.equilibrium, params))
    energy = [
        0.5 * pk @ vk + float(system.V(qk, params)) - floor
        for qk, pk, vk in zip(q, p, qdot, strict=True)
    ]
    np.testing.assert_allclose(data["energy"], energy, rtol=0, atol=1e-13)


@pytest.mark.parametrize(
    ("samples", "error", "message"),
    [
        (1, ValueError, "samples (both ends of the period) must be an integer from 2 to 1000000"),
        (MAX_SAMPLES + 1, ValueError, "got 1000001 (the bound keeps memory and time"),
        (2.5, TypeError, "must be an integer from 2 to 1000000, got 2.5"),
        (True, TypeError, "got True"),
        ("100", TypeError, "got '100'"),
    ],
)
def test_sample_counts_out_of_bounds_are_refused(mode, tmp_path, samples, error, message):
    path = tmp_path / "mode.csv"
    with pytest.raises(error) as caught:
        write_trajectory(mode, path, samples=samples)
    assert message in str(caught.value)
    assert not path.exists()


def test_sample_and_animation_bounds(mode, tmp_path):
    with pytest.raises(ValueError, match=r"len\(times\) must be an integer from 0 to 1000000"):
        mode.sample(np.zeros(MAX_SAMPLES + 1))
    assert mode.sample(np.zeros(3))[0].shape == (3, 2)
    path = tmp_path / "mode.gif"
    with pytest.raises(ValueError, match=f"frames must be an integer from 1 to {MAX_FRAMES}"):
        animate_mode(mode, path, frames=MAX_FRAMES + 1)
    assert not path.exists()
    (tmp_path / "notes.txt").write_text("")
    with pytest.raises(FileError, match=r"notes\.txt is a file, not a folder"):
        animate_mode(mode, tmp_path / "notes.txt" / "mode.gif", frames=2)


def test_sample_keeps_its_default_return(mode):
    times = np.linspace(0.0, 2 * mode.period, 9)
    default = mode.sample(times)
    assert len(default) == 2
    q, qdot, p = mode.sample(times, velocities=True)
    np.testing.assert_array_equal(default[0], q)
    np.testing.assert_array_equal(default[1], p)
    assert qdot.shape == q.shape == (9, 2)


def test_refuses_overwrite_unknown_suffix_and_too_few_samples(mode, tmp_path):
    path = tmp_path / "mode.csv"
    path.write_text("something of the user's\n")
    with pytest.raises(FileError, match="refusing to overwrite"):
        write_trajectory(mode, path, samples=5)
    assert path.read_text() == "something of the user's\n"
    write_trajectory(mode, path, samples=5, overwrite=True)
    assert len(read_csv(path)[1]) == 5
    with pytest.raises(ValueError, match=r"\.csv, \.npz"):
        write_trajectory(mode, tmp_path / "mode.txt")
    with pytest.raises(ValueError, match="samples"):
        write_trajectory(mode, tmp_path / "one.csv", samples=1)
    assert not (tmp_path / "mode.txt").exists() and not (tmp_path / "one.csv").exists()


# -- the CLI: mode --out, export -----------------------------------------------------------------


def test_cli_mode_out_csv_and_npz(tmp_path, capsys):
    out = tmp_path / "mode.csv"
    code, stdout, err = run(
        capsys, "mode", "double-pendulum-s1", "--energy", "0.5", "--out", out, "--samples", "51"
    )
    assert code == 0, err
    assert f"wrote {out}" in stdout
    header, rows = read_csv(out)
    assert header == expected_header(["q1", "q2"]) and len(rows) == 51
    energy = np.array([float(row[-1]) for row in rows])
    np.testing.assert_allclose(energy, 0.5, rtol=0, atol=1e-8)
    # an existing trajectory is replaced only with --force, before any solve
    code, _, err = run(capsys, "mode", "double-pendulum-s1", "--energy", "0.5", "--out", out)
    assert code == 2 and "refusing to overwrite" in err and "Traceback" not in err
    npz, saved = tmp_path / "mode.npz", tmp_path / "mode.json"
    code, stdout, err = run(
        capsys, "mode", "double-pendulum-s1", "--energy", "0.5", "--out", npz, "--save", saved
    )
    assert code == 0, err
    with np.load(npz) as data:
        assert data["t"].shape == (1001,) and data["t"][-1] == lsm_ocp.Mode.load(saved).period
    code, _, err = run(capsys, "mode", "double-pendulum-s1", "--out", tmp_path / "mode.txt")
    assert code == 2 and ".csv, .npz" in err


def test_cli_export_of_a_family_file(tmp_path, capsys):
    family = tmp_path / "dp1.jsonl"
    code, _, err = run(
        capsys, "family", "double-pendulum-s1", "--energy-max", "0.4", "--out", family, "--json"
    )
    assert code == 0, err
    out = tmp_path / "at-0.3.csv"
    code, stdout, err = run(
        capsys, "export", family, "--energy", "0.3", "--out", out, "--samples", "101"
    )
    assert code == 0, err
    assert f"wrote {out} (101 samples" in stdout and "verified: yes" in stdout
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape == (101, 8)
    np.testing.assert_allclose(table[:, -1], 0.3, rtol=0, atol=1e-8)
    reference = lsm_ocp.load_family(family).mode_at(0.3)
    assert table[-1, 0] == pytest.approx(reference.period, rel=1e-9)
    np.testing.assert_allclose(table[0, 1:3], reference.q0, rtol=0, atol=1e-8)
    code, _, err = run(capsys, "export", family, "--energy", "0.3", "--out", out)
    assert code == 2 and "refusing to overwrite" in err
    code, _, err = run(capsys, "export", family, "--energy", "0.3", "--out", out, "--force")
    assert code == 0, err
    assert len(read_csv(out)[1]) == 1001
    code, _, err = run(capsys, "export", family, "--energy", "3", "--out", tmp_path / "x.csv")
    assert code == 2 and "outside the traced range" in err and "Traceback" not in err


# -- the CLI: SYSTEM options --------------------------------------------------------------------


@pytest.fixture
def two_link(tmp_path):
    """A 2-link planar pendulum URDF (skipped without lsm_ocp[urdf])."""
    pytest.importorskip("adam")
    pytest.importorskip("liecasadi")
    path = tmp_path / "two-link.urdf"
    path.write_text(pendulum_urdf(2, joint_type="revolute"))
    return path


def test_cli_on_a_urdf(two_link, tmp_path, capsys):
    code, stdout, err = run(capsys, "check", two_link, "--stiffness", "10,20", "--json")
    assert code == 0, err
    assert json.loads(stdout)["guaranteed_eigenmanifolds"] == 2
    out = tmp_path / "arm.csv"
    code, stdout, err = run(
        capsys, "mode", two_link, "--stiffness", "10", "--energy", "0.2", "--out", out
    )
    assert code == 0, err
    assert "verified: yes" in stdout
    header, rows = read_csv(out)
    assert header == expected_header(["joint1", "joint2"]) and len(rows) == 1001
    # a joint held by --lock, the other moved by --joints; gravity and rest angle set
    code, stdout, err = run(
        capsys,
        "check",
        two_link,
        "--stiffness",
        "10",
        "--lock",
        "joint1=0.3",
        "--gravity",
        "9.0",
        "--rest-angle",
        "0.1",
        "--json",
    )
    assert code == 0, err
    assert json.loads(stdout)["n"] == 1
    code, stdout, err = run(capsys, "check", two_link, "--stiffness", "10", "--joints", "joint2")
    assert code == 0, err
    assert "(n = 1)" in stdout


def test_cli_urdf_needs_stiffness(two_link, capsys):
    code, _, err = run(capsys, "check", two_link)
    assert code == 2 and "--stiffness is required" in err
    assert "Traceback" not in err and err.count("\n") == 1


def linear_omega_squared(stiffness, inertia=1 / 12, mass=0.4, length=1.0, gravity=9.81):
    """double-pendulum-s1 at its equilibrium q = 0, by hand: M(0) and the Hessian of
    V = k/2 q2^2 - d m g (2 cos q1 + cos(q1 + q2)); eigenvalues of M^-1 K."""
    md2, mgd = mass * length**2, mass * gravity * length
    M = np.array([[inertia + 5 * md2, 2 * md2], [2 * md2, inertia + md2]])
    K = np.array([[3 * mgd, mgd], [mgd, stiffness + mgd]])
    return np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)


def test_param_changes_the_system(capsys):
    code, stdout, err = run(capsys, "check", "double-pendulum-s1", "--json")
    assert code == 0, err
    default = np.array(json.loads(stdout)["omega_squared"])
    np.testing.assert_allclose(default, linear_omega_squared(10.0), rtol=1e-10)
    code, stdout, err = run(
        capsys, "check", "double-pendulum-s1", "--param", "stiffness=12", "--json"
    )
    assert code == 0, err
    omega_squared = np.array(json.loads(stdout)["omega_squared"])
    np.testing.assert_allclose(omega_squared, linear_omega_squared(12.0), rtol=1e-10)
    period = 2 * math.pi / math.sqrt(omega_squared[0])
    assert period == pytest.approx(2 * math.pi / math.sqrt(linear_omega_squared(12.0)[0]))
    assert period != pytest.approx(2 * math.pi / math.sqrt(default[0]), rel=1e-4)
    # a vector parameter as a comma list, repeated --param
    code, stdout, err = run(
        capsys,
        "check",
        "pendulum-5",
        "--param",
        "stiffness=20,20,30,20,20",
        "--param",
        "rest_angle=0",
        "--json",
    )
    assert code == 0, err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--param", "stiff=12"], "no parameter 'stiff'"),
        (["--param", "stiffness=abc"], "--param stiffness: 'abc' is not a number"),
        (["--param", "stiffness=1,2"], "--param stiffness=1,2"),
        (["--param", "stiffness=nan"], "not finite"),
        (["--param", "stiffness"], "is not NAME=VALUE"),
        (["--param", "stiffness=1", "--param", "stiffness=2"], "more than once"),
        (["--stiffness", "12"], "--stiffness applies only to a URDF"),
        (["--lock", "q1=0"], "--lock applies only to a URDF"),
    ],
)
def test_bad_system_options_are_one_line_errors(capsys, argv, message):
    code, _, err = run(capsys, "check", "double-pendulum-s1", *argv)
    assert code == 2
    assert message in err
    assert "Traceback" not in err and err.count("\n") == 1


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--lock", "joint2=abc"], "--lock joint2: 'abc' is not a number"),
        (["--lock", "joint2"], "is not NAME=VALUE"),
        (["--lock", "joint2=1,2"], "takes one value"),
        (["--lock", "elbow=0.1"], "'elbow'"),
        (["--stiffness", "10,x"], "--stiffness"),
        (["--stiffness", "10,20,30"], "stiffness"),
        (["--joints", "joint1,nope"], "'nope'"),
        (["--gravity", "g"], "--gravity"),
        (["--param", "rest_angle=1,2,3"], "--param rest_angle=1,2,3"),
    ],
)
def test_bad_urdf_options_are_one_line_errors(two_link, capsys, argv, message):
    if "--stiffness" not in argv:
        argv = [*argv, "--stiffness", "10"]
    code, _, err = run(capsys, "check", two_link, *argv)
    assert code == 2
    assert message in err
    assert "Traceback" not in err and err.count("\n") == 1
