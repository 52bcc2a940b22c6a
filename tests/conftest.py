from dataclasses import replace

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


@pytest.fixture(scope="session")
def traced(systems):
    """traced(name, mode, energy_max, **arguments) -> `trace_family` of the built-in system
    `name` (`systems`) with these arguments (hashable: max_step, mesh, rosenberg, options)
    and progress off, traced once per test session: every test asking for the same trace
    gets a copy of the same family (its own lists of modes, special points and branches)."""
    cache = {}

    def get(name, mode, energy_max, **arguments):
        key = (name, mode, energy_max, tuple(sorted(arguments.items())))
        if key not in cache:
            system = systems(name)
            cache[key] = lsm_ocp.trace_family(system, mode, energy_max, progress=False, **arguments)
        family = cache[key]
        lists = ("modes", "special_points", "branches", "unswitched")
        return replace(family, **{name: list(getattr(family, name)) for name in lists})

    return get


@pytest.fixture
def write(tmp_path):
    """write(text, name="robot.urdf") -> the path of a file in tmp_path holding `text`."""

    def write(text, name="robot.urdf"):
        path = tmp_path / name
        path.write_text(text)
        return path

    return write
