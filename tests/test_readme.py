import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_python_example_in_the_readme_runs(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no Python example"
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile("\n".join(blocks), "README.md", "exec"), namespace)
    assert namespace["mode"].verified
    assert abs(namespace["family"].branch_points[0] - 7.758) < 1e-3
    result = namespace["result"]
    assert result.verified
    # an NLP independent of the design: the designed system's own mode 1 at 2 J
    resolved = namespace["lsm_ocp"].solve_mode(result.system, 1, 2.0)
    assert abs(resolved.q0[1] - 0.04) < 1e-8
