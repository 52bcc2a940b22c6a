"""Floquet multipliers of brake orbits and what they say about stability.

A brake orbit x(t) of a reversible system (time reversal R (q, p) = (q, -p)) starts and
stops on Fix(R): x(0) = (q0, 0), x(T/2) = (q1, 0). With A = d x(T/2) / d x(0) the half
period's transfer matrix, reversibility gives the monodromy matrix of the full period

    Phi(T) = R A^-1 R A,

so the collocation's own linearisation over half a period (`ModeProblem.
half_period_transfer`) yields all 2n multipliers without integrating anything. Two of
them are +1 (time shift and energy: a Jordan block, which rounding splits by about the
square root of the error), the others come in pairs (mu, 1/mu) and, being real or on the
unit circle, in conjugate pairs too. An orbit is stable (linearly) when every
multiplier lies on the unit circle.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STABILITY_TOL", "is_stable", "monodromy", "multipliers_of_transfer", "nontrivial"]

STABILITY_TOL = 1e-6  # |mu| <= 1 + STABILITY_TOL for every nontrivial multiplier: stable


def monodromy(transfer: np.ndarray) -> np.ndarray:
    """(2n, 2n) monodromy matrix R A^-1 R A of a brake orbit from its half-period
    transfer matrix A (2n, 2n)."""
    n = transfer.shape[0] // 2
    R = np.diag(np.r_[np.ones(n), -np.ones(n)])
    return R @ np.linalg.solve(transfer, R @ transfer)


def multipliers_of_transfer(transfer: np.ndarray) -> np.ndarray:
    """(2n,) complex Floquet multipliers, largest modulus first (`monodromy`)."""
    return ordered(np.linalg.eigvals(monodromy(transfer)))


def ordered(multipliers) -> np.ndarray:
    """Multipliers sorted by decreasing modulus, then by argument."""
    multipliers = np.asarray(multipliers, dtype=complex)
    return multipliers[np.lexsort((np.angle(multipliers), -np.abs(multipliers)))]


def nontrivial(multipliers) -> np.ndarray:
    """The multipliers without the trivial pair: the two closest to +1 removed."""
    multipliers = np.asarray(multipliers, dtype=complex)
    trivial = np.argsort(np.abs(multipliers - 1.0))[:2]
    return np.delete(multipliers, trivial)


def is_stable(multipliers, tol: float = STABILITY_TOL) -> bool:
    """Every nontrivial multiplier has |mu| <= 1 + tol."""
    return bool(np.all(np.abs(nontrivial(multipliers)) <= 1.0 + tol))
