import json

import pytest

from lsm_ocp.cli import main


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


def test_unknown_system_name(capsys):
    code, _, err = run(capsys, "check", "no-such-system")
    assert code == 2 and "unknown system" in err
