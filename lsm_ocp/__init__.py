"""lsm_ocp: nonlinear normal modes of conservative mechanical systems as optimal control."""

from . import library
from .analysis import Report, analyze
from .errors import LsmOcpError, ModelError, SolveError
from .system import MechanicalSystem

__version__ = "0.1.0"

__all__ = [
    "LsmOcpError",
    "MechanicalSystem",
    "ModelError",
    "Report",
    "SolveError",
    "analyze",
    "library",
]
