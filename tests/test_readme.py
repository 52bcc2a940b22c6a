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
    assert namespace["result"].verified
    assert abs(namespace["result"].parameters["stiffness"] - 7.6058) < 1e-3
