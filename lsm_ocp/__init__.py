"""lsm_ocp: nonlinear normal modes of conservative mechanical systems as optimal control."""

from . import library
from .analysis import Report, analyze
from .collocation import Mesh
from .continuation import Family, load_family, trace_family
from .design import Design, ModeTarget, design
from .errors import LsmOcpError, ModelError, SolveError
from .mode import Mode, solve_mode
from .parallel import trace_families
from .system import MechanicalSystem
from .verify import Verification, verify_orbit

__version__ = "0.1.0"

__all__ = [
    "Design",
    "Family",
    "LsmOcpError",
    "MechanicalSystem",
    "Mesh",
    "Mode",
    "ModeTarget",
    "ModelError",
    "Report",
    "SolveError",
    "Verification",
    "analyze",
    "design",
    "library",
    "load_family",
    "solve_mode",
    "trace_families",
    "trace_family",
    "verify_orbit",
]
