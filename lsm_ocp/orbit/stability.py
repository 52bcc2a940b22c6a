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

Reversibility also gives Phi(T)^-1 = R Phi(T) R, so each pair (mu, 1/mu) is one root
lambda = mu + 1/mu of a real polynomial of degree n - 1 (the trivial pair's lambda = 2
left out): on the circle lambda is real in [-2, 2], a real pair off it is real outside,
a complex quadruplet is a complex-conjugate pair of lambdas. Every stability event is a
sign change of one of three smooth scalars of the lambdas (`event_functions`): a lambda
through 2 (a pair through +1), through -2 (a pair through -1), two real lambdas
meeting and leaving the real axis (a collision).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "STABILITY_TOL",
    "EventFunctions",
    "event_functions",
    "is_stable",
    "monodromy",
    "multipliers_of_transfer",
    "nontrivial",
    "off_circle",
    "real_lambda_count",
    "reduced_lambdas",
    "watched_distances",
]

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


def reduced_lambdas(multipliers) -> np.ndarray:
    """(n - 1,) complex lambda = mu + 1/mu, one per nontrivial pair (mu, 1/mu): each pair
    taken at its member of larger modulus (1/mu of a large mu is not accurate), its
    partner the remaining multiplier nearest to 1/mu; real to rounding on the circle."""
    remaining = list(ordered(nontrivial(multipliers)))
    lambdas = []
    while remaining:
        mu = remaining.pop(0)
        if remaining:
            remaining.pop(int(np.argmin(np.abs(np.asarray(remaining) - 1.0 / mu))))
        lambdas.append(mu + 1.0 / mu)
    return np.asarray(lambdas, dtype=complex)


def _is_real(lambdas) -> np.ndarray:
    """Which lambdas are real: a complex one has its conjugate among the others (from a
    quadruplet's conjugate members, to rounding); a real one off the circle by an
    integration's error only has an imaginary part of that size, and no partner."""
    imaginary = np.abs(lambdas.imag)
    partners = np.abs(lambdas[:, None] - np.conj(lambdas)[None, :])
    np.fill_diagonal(partners, np.inf)
    paired = np.min(partners, axis=1, initial=np.inf) <= 0.5 * imaginary
    return (imaginary <= 1e-12 * (1.0 + np.abs(lambdas))) | ~paired


class EventFunctions(NamedTuple):
    """The three test functions of an orbit (`event_functions`), each a signed distance:
    zero exactly at its event, its sign the parity of what the event changes."""

    plus_one: float  # min |lambda - 2|, negative for an odd count of real lambdas below 2
    minus_one: float  # min |lambda + 2|, negative for an odd count of real lambdas below -2
    collision: float  # min |lambda_i - lambda_j|^2, negative for an odd count of complex pairs


def event_functions(multipliers) -> EventFunctions:
    """The orbit's `EventFunctions` from its (2n,) multipliers: continuous along a family, a
    sign change of plus_one is a pair through +1, of minus_one a pair through -1, of
    collision two real lambdas becoming complex (or back): a Krein collision where they
    meet inside [-2, 2], a collision of two real pairs off the circle outside it."""
    lambdas = reduced_lambdas(multipliers)
    if not lambdas.size:
        return EventFunctions(np.inf, np.inf, np.inf)
    real = _is_real(lambdas)

    def through(value):
        below = np.count_nonzero(real & (lambdas.real < value))
        return (-1.0) ** below * float(np.min(np.abs(lambdas - value)))

    pairs = np.abs(lambdas[:, None] - lambdas[None, :]) ** 2
    pairs = pairs[np.triu_indices(lambdas.size, 1)]
    complex_pairs = np.count_nonzero(~real) // 2
    collision = (-1.0) ** complex_pairs * float(np.min(pairs)) if pairs.size else np.inf
    return EventFunctions(through(2.0), through(-2.0), collision)


def real_lambda_count(multipliers) -> int:
    """How many of the orbit's lambdas are real (`reduced_lambdas`)."""
    return int(np.count_nonzero(_is_real(reduced_lambdas(multipliers))))


def watched_distances(multipliers) -> np.ndarray:
    """The smooth scalars whose zeros are events, one per lambda or pair of lambdas,
    labelled by order (real lambdas sorted, complex pairs by real part) so that between
    events the same entry follows the same lambdas: each real lambda - 2 and + 2, the
    squared gap of each two neighbouring real lambdas, and -4 Im(lambda)^2 of each
    complex pair. Two zeros of one entry between two orbits (an event and its undoing)
    leave `event_functions`' signs as they were; the entries' own values and slopes show
    such a dip."""
    lambdas = reduced_lambdas(multipliers)
    real = _is_real(lambdas)
    ordered_real = np.sort(lambdas.real[real])
    pairs = lambdas[~real]
    pairs = np.sort(pairs[pairs.imag > 0].real + 1j * pairs[pairs.imag > 0].imag)
    return np.r_[
        ordered_real - 2.0,
        ordered_real + 2.0,
        np.diff(ordered_real) ** 2,
        -4.0 * pairs.imag**2,
    ]


def off_circle(multipliers) -> EventFunctions:
    """How many nontrivial multipliers lie off the unit circle, by the event that moves
    them there: real positive (lambda > 2), real negative (lambda < -2), complex (a
    complex lambda: one per member of a quadruplet outside the circle). No threshold:
    counted from the lambdas' position, not from |mu| - 1."""
    lambdas = reduced_lambdas(multipliers)
    real = _is_real(lambdas)
    return EventFunctions(
        int(np.count_nonzero(real & (lambdas.real > 2.0))),
        int(np.count_nonzero(real & (lambdas.real < -2.0))),
        int(np.count_nonzero(~real)),
    )
