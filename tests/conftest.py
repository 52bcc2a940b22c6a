import pytest

import lsm_ocp


@pytest.fixture(scope="session")
def systems():
    """Built-in systems, built once per test session (keyed by name)."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = lsm_ocp.library.get(name)
        return cache[name]

    return get


@pytest.fixture
def write(tmp_path):
    """write(text, name="robot.urdf") -> the path of a file in tmp_path holding `text`."""

    def write(text, name="robot.urdf"):
        path = tmp_path / name
        path.write_text(text)
        return path

    return write
