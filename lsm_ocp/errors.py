"""Exceptions with messages meant for the user: what is wrong and what to try."""

from __future__ import annotations

__all__ = ["FileError", "LsmOcpError", "ModelError", "SolveError"]


class LsmOcpError(Exception):
    """Base class of every error lsm_ocp raises on purpose."""


class ModelError(LsmOcpError, ValueError):
    """The mechanical system does not meet the assumptions (no strict minimum, M not positive
    definite, non-finite values, resonant mode, ...)."""


class SolveError(LsmOcpError, RuntimeError):
    """A numerical solve did not produce an acceptable answer."""


class FileError(LsmOcpError, ValueError):
    """A file cannot be read, written or resumed as asked (malformed, of another run or
    model, locked by another process, or holding modes that would be overwritten)."""
