"""lsm_ocp: nonlinear normal modes of conservative mechanical systems as optimal control.

The public names are imported on first use (PEP 562), so that `import lsm_ocp` and the
`lsm-ocp` command start without loading CasADi until it is needed.
"""

import importlib
import importlib.abc
import importlib.util
import sys

__version__ = "0.2.0"

_EXPORTS = {
    "Atlas": "scale.atlas",
    "BrakeKind": "orbit.brake",
    "ContinuationOptions": "continuation.options",
    "Design": "redesign.design",
    "Family": "continuation.family",
    "FileError": "errors",
    "LsmOcpError": "errors",
    "MechanicalSystem": "model.system",
    "Mesh": "numerics.collocation",
    "Mode": "orbit.mode",
    "ParameterFamily": "continuation.parameter_family",
    "ModeTarget": "redesign.design",
    "ModelError": "errors",
    "PointKind": "continuation.family",
    "Regulation": "control.regulation",
    "Report": "model.analysis",
    "SolveError": "errors",
    "SpecialCurve": "continuation.special_curve",
    "SpecialPoint": "continuation.family",
    "Stop": "continuation.family",
    "StopKind": "continuation.family",
    "Verification": "orbit.verify",
    "VerifyOptions": "orbit.verify",
    "analyze": "model.analysis",
    "animate_mode": "viz.animate",
    "design": "redesign.design",
    "from_urdf": "model.urdf",
    "load_atlas": "scale.atlas",
    "load_family": "continuation.family",
    "load_parameter_family": "continuation.parameter_family",
    "load_special_curve": "continuation.special_curve",
    "plot_special_curves": "viz.curves",
    "solve_mode": "solve",
    "regulate": "control.regulation",
    "sweep": "scale.atlas",
    "trace_branches": "continuation.branches",
    "trace_families": "scale.parallel",
    "trace_family": "continuation.trace",
    "trace_parameter": "vary",
    "trace_special_point": "curves",
    "verify_orbit": "orbit.verify",
    "verify_orbits": "orbit.verify",
}
# modules reached as attributes and by their former flat paths (`lsm_ocp.plot`,
# `from lsm_ocp.atlas import sweep`): each name is the module at its place in the layers
_MODULES = {
    "animate": "viz.animate",
    "atlas": "scale.atlas",
    "branches": "continuation.branches",
    "export": "io.export",
    "library": "model.library",
    "plot": "viz.plot",
    "urdf": "model.urdf",
}

__all__ = sorted([*_EXPORTS, "library"])


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _MODULES:
        value = importlib.import_module(f".{_MODULES[name]}", __name__)
    else:
        raise AttributeError(f"module 'lsm_ocp' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted([*globals(), *_EXPORTS, *_MODULES])


class _ModuleAlias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports `lsm_ocp.<name>` of `_MODULES` as the module at its place in the layers
    (the same module object, registered under both names)."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.rpartition(".")
        if package == __name__ and name in _MODULES:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        return importlib.import_module(f".{_MODULES[spec.name.rpartition('.')[2]]}", __name__)

    def exec_module(self, module):
        """The module is already executed under its own name."""


sys.meta_path.insert(0, _ModuleAlias())
