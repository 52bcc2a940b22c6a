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
