"""lsm_ocp: nonlinear normal modes of conservative mechanical systems as optimal control.

The public names are imported on first use (PEP 562), so that `import lsm_ocp` and the
`lsm-ocp` command start without loading CasADi until it is needed.
"""

import importlib
import sys
import types

__version__ = "0.2.0"

_EXPORTS = {
    "Atlas": "atlas",
    "Design": "design",
    "Family": "family",
    "FileError": "errors",
    "LsmOcpError": "errors",
    "MechanicalSystem": "system",
    "Mesh": "collocation",
    "Mode": "mode",
    "ModeTarget": "design",
    "ModelError": "errors",
    "PointKind": "family",
    "Regulation": "control.regulation",
    "Report": "analysis",
    "SolveError": "errors",
    "SpecialPoint": "family",
    "Stop": "family",
    "StopKind": "family",
    "Verification": "verify",
    "analyze": "analysis",
    "animate_mode": "animate",
    "design": "design",
    "from_urdf": "urdf",
    "load_atlas": "atlas",
    "load_family": "family",
    "solve_mode": "solve",
    "regulate": "control.regulation",
    "sweep": "atlas",
    "trace_branches": "branches",
    "trace_families": "parallel",
    "trace_family": "continuation",
    "verify_orbit": "verify",
    "verify_orbits": "verify",
}
_MODULES = ("animate", "library", "plot")

__all__ = sorted([*_EXPORTS, "library"])


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _MODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'lsm_ocp' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted([*globals(), *_EXPORTS, *_MODULES])


class _Package(types.ModuleType):
    """Keeps `lsm_ocp.design` the function: importing the submodule of the same name
    would otherwise bind the module over it (the documented way to customise a module's
    attribute access: set its __class__)."""

    def __setattr__(self, name, value):
        if not (name in _EXPORTS and isinstance(value, types.ModuleType)):
            super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
