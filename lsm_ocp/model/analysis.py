"""What the paper's theorems predict for a system, before any NLP for a mode is solved.

`analyze(system)` finds the equilibrium (a strict local minimum of V), the linear
modes K v = w^2 M(qbar) v, the non-resonance margins, the reflection symmetry about
the equilibrium, and from these the predictions of the theorems "Eigenmanifolds",
"Number of Eigenmanifolds" and "Rosenberg manifolds".
"""

from __future__ import annotations

import collections
import itertools
import warnings
from dataclasses import dataclass, fields

import casadi as cs
import numpy as np
import scipy.linalg

from ..errors import ModelError
from ..numerics.calls import BufferedFunction
from .limits import equilibrium_limit_problems
from .system import MechanicalSystem

__all__ = ["Report", "analyze"]

_SYMMETRY_SCALES = (1e-3, 1e-2, 1e-1, 0.5, 1.0)
_SYMMETRY_TOL = 1e-8


@dataclass(frozen=True)
class Report:
    """Result of `analyze` (immutable: its arrays are read-only, `minima` and `notes`
    tuples). Energies in J, omega_squared in rad^2/s^2.

    Modes are numbered from 1 (lowest frequency); list index k holds mode k + 1.
    `mode_shapes` has shape (n, n), column k the M(qbar)-normalised shape of mode k+1.
    """

    system_info: dict  # MechanicalSystem.describe(): name, description, parameter values
    n: int
    equilibrium: np.ndarray
    equilibrium_energy: float
    minima: tuple  # every distinct strict local minimum found: (q, V)
    unique_minimum: bool
    inertia_eigenvalues: np.ndarray
    hessian_eigenvalues: np.ndarray
    inertia_positive_definite: bool
    hessian_positive_definite: bool
    diagonalizable: bool
    omega_squared: np.ndarray
    mode_shapes: np.ndarray
    frequency_ratios: np.ndarray  # [j, k] = w_k / w_j
    resonance_margins: np.ndarray
    resonance_tol: float
    non_resonant: np.ndarray
    guaranteed_eigenmanifolds: int
    eigenmanifold_predicted: np.ndarray
    inertia_symmetric: bool
    potential_symmetric: bool
    inertia_symmetry_violation: float
    potential_symmetry_violation: float
    symmetry_proved_symbolically: bool
    rosenberg_predicted: bool
    rosenberg_energy_limit: float  # J above qbar; inf on R^n
    rosenberg_reason: str
    euclidean: bool
    notes: tuple = ()
    joint_limit_problems: tuple = ()  # the equilibrium against the joint limits (model/limits)

    def __post_init__(self):
        object.__setattr__(self, "minima", tuple((_frozen(q), v) for q, v in self.minima))
        object.__setattr__(self, "notes", tuple(self.notes))
        object.__setattr__(self, "joint_limit_problems", tuple(self.joint_limit_problems))
        for name in (f.name for f in fields(self)):
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                object.__setattr__(self, name, _frozen(value))

    @property
    def omega(self) -> np.ndarray:
        """Linear angular frequencies w_k (rad/s)."""
        return np.sqrt(self.omega_squared)

    @property
    def linear_periods(self) -> np.ndarray:
        """Linear periods 2 pi / w_k (s)."""
        return 2 * np.pi / self.omega

    def to_dict(self) -> dict:
        """JSON-ready data."""
        return {
            "system": self.system_info["name"],
            "system_info": self.system_info,
            "n": self.n,
            "equilibrium": self.equilibrium.tolist(),
            "equilibrium_energy": self.equilibrium_energy,
            "minima": [{"q": q.tolist(), "V": v} for q, v in self.minima],
            "unique_minimum": self.unique_minimum,
            "inertia_eigenvalues": self.inertia_eigenvalues.tolist(),
            "hessian_eigenvalues": self.hessian_eigenvalues.tolist(),
            "inertia_positive_definite": self.inertia_positive_definite,
            "hessian_positive_definite": self.hessian_positive_definite,
            "diagonalizable": self.diagonalizable,
            "omega_squared": self.omega_squared.tolist(),
            "mode_shapes": self.mode_shapes.tolist(),
            "frequency_ratios": self.frequency_ratios.tolist(),
            "resonance_margins": self.resonance_margins.tolist(),
            "resonance_tol": self.resonance_tol,
            "non_resonant": self.non_resonant.tolist(),
            "guaranteed_eigenmanifolds": self.guaranteed_eigenmanifolds,
            "eigenmanifold_predicted": self.eigenmanifold_predicted.tolist(),
            "euclidean": self.euclidean,
            "inertia_symmetric": self.inertia_symmetric,
            "potential_symmetric": self.potential_symmetric,
            "inertia_symmetry_violation": self.inertia_symmetry_violation,
            "potential_symmetry_violation": self.potential_symmetry_violation,
            "symmetry_proved_symbolically": self.symmetry_proved_symbolically,
            "rosenberg_predicted": self.rosenberg_predicted,
            "rosenberg_energy_limit": _finite_or_none(self.rosenberg_energy_limit),
            "rosenberg_reason": self.rosenberg_reason,
            "notes": list(self.notes),
            "joint_limit_problems": list(self.joint_limit_problems),
        }

    def __str__(self) -> str:
        yes = {True: "yes", False: "no"}
        lines = [
            f"System {self.system_info['name']} (n = {self.n})",
            f"  equilibrium q = {_fmt(self.equilibrium)}, V = {self.equilibrium_energy:.6g} J"
            f"  ({len(self.minima)} minimum/minima found, unique: {yes[self.unique_minimum]})",
            f"  M(q) positive definite: {yes[self.inertia_positive_definite]}"
            f" (eigenvalues {_fmt(self.inertia_eigenvalues)})",
            f"  Hessian positive definite: {yes[self.hessian_positive_definite]}"
            f" (eigenvalues {_fmt(self.hessian_eigenvalues)}), diagonalisable:"
            f" {yes[self.diagonalizable]}",
            "",
            "  mode   w^2 (1/s^2)   w (rad/s)   T_lin (s)   resonance margin   Eigenmanifold",
        ]
        for k in range(self.n):
            lines.append(
                f"  {k + 1:>4}   {self.omega_squared[k]:>11.6g}   {self.omega[k]:>9.5g}"
                f"   {self.linear_periods[k]:>9.5g}   {self.resonance_margins[k]:>16.4g}"
                f"   {yes[bool(self.eigenmanifold_predicted[k])]:>13}"
            )
        lines += [
            "",
            f"  guaranteed Eigenmanifolds (corollary): {self.guaranteed_eigenmanifolds}",
            f"  configuration space Euclidean (constant M): {yes[self.euclidean]}",
            f"  M(qbar + d) = M(qbar - d): {yes[self.inertia_symmetric]}"
            f" (largest violation {self.inertia_symmetry_violation:.2e})",
            f"  V(qbar + d) = V(qbar - d): {yes[self.potential_symmetric]}"
            f" (largest violation {self.potential_symmetry_violation:.2e})",
            f"  Rosenberg manifolds predicted: {yes[self.rosenberg_predicted]} -"
            f" {self.rosenberg_reason}",
        ]
        lines += [f"  note: {note}" for note in self.notes]
        return "\n".join(lines)


def analyze(
    system: MechanicalSystem,
    equilibrium=None,
    resonance_tol: float = 1e-3,
    starts: int = 8,
    seed: int = 0,
) -> Report:
    """Check the theorem conditions for `system` at its equilibrium.

    Parameters
    ----------
    system : MechanicalSystem
    equilibrium : array (n,), optional
        Configuration near which the equilibrium is sought; by default the lowest
        strict minimum found from q = 0 and the other starts is used.
    resonance_tol : float
        A mode j is non-resonant when every ratio w_k / w_j (k != j) lies farther
        than this from the nearest positive integer.
    starts : int
        Number of random starts of the minimisation, besides q = 0 and axis starts.
    seed : int
        Seed of the random starts (the analysis is deterministic).

    Raises
    ------
    ModelError
        No strict minimum of V is found, M(qbar) is not positive definite, or M or V
        give NaN/inf at the equilibrium.

    Reports are kept (the last _REPORTS_KEPT) under the key (model fingerprint, name,
    description, parameter values, equilibrium, resonance_tol, starts, seed): every
    solve, trace and design of a system calls `analyze`, often on fresh copies of one
    model, and a kept Report is the one a fresh call computes (it is immutable).
    """
    start = None if equilibrium is None else tuple(np.ravel(equilibrium).astype(float))
    model = (system.fingerprint, system.name, system.description)
    key = (model, tuple(system.param_vector()), start, float(resonance_tol), starts, seed)
    if key not in _REPORTS:
        _REPORTS[key] = _analyze(system, equilibrium, resonance_tol, starts, seed)
        while len(_REPORTS) > _REPORTS_KEPT:
            _REPORTS.popitem(last=False)
    _REPORTS.move_to_end(key)
    return _REPORTS[key]


_REPORTS: collections.OrderedDict = collections.OrderedDict()  # key: see `analyze`
_REPORTS_KEPT = 256


def _frozen(array) -> np.ndarray:
    """A read-only copy of `array`."""
    array = np.array(array)
    array.flags.writeable = False
    return array


def _analyze(system, equilibrium, resonance_tol, starts, seed) -> Report:
    """The `Report` of `analyze` for these arguments, computed afresh."""
    params = system.param_vector()
    minima, qbar, Vbar = _equilibrium(system, params, equilibrium, starts, seed)
    M, K = _linearisation(system, qbar, params)
    inertia_eigenvalues, hessian_eigenvalues = np.linalg.eigvalsh(M), np.linalg.eigvalsh(K)
    _check_inertia(system, qbar, inertia_eigenvalues)
    omega_squared, shapes = _linear_modes(M, K)
    ratios, margins = _resonance_margins(omega_squared)
    non_resonant = margins > resonance_tol
    inertia_violation, potential_violation, symbolic = _symmetry_violations(
        system, qbar, Vbar, params, seed
    )
    inertia_symmetric = inertia_violation <= _SYMMETRY_TOL
    potential_symmetric = potential_violation <= _SYMMETRY_TOL
    energy_limit = _rosenberg_energy_limit(system, qbar, Vbar, params)
    predicted, reason = _rosenberg_prediction(inertia_symmetric, potential_symmetric, energy_limit)
    return Report(
        system_info=system.describe(),
        n=system.n,
        equilibrium=qbar,
        equilibrium_energy=Vbar,
        minima=minima,
        unique_minimum=len(minima) == 1,
        inertia_eigenvalues=inertia_eigenvalues,
        hessian_eigenvalues=hessian_eigenvalues,
        inertia_positive_definite=True,
        hessian_positive_definite=bool(hessian_eigenvalues[0] > 0),
        diagonalizable=bool(np.linalg.cond(shapes) < 1e12),
        omega_squared=omega_squared,
        mode_shapes=shapes,
        frequency_ratios=ratios,
        resonance_margins=margins,
        resonance_tol=resonance_tol,
        non_resonant=non_resonant,
        guaranteed_eigenmanifolds=int(np.sum(non_resonant)),
        eigenmanifold_predicted=non_resonant.copy(),
        inertia_symmetric=bool(inertia_symmetric),
        potential_symmetric=bool(potential_symmetric),
        inertia_symmetry_violation=inertia_violation,
        potential_symmetry_violation=potential_violation,
        symmetry_proved_symbolically=symbolic,
        rosenberg_predicted=predicted,
        rosenberg_energy_limit=energy_limit,
        rosenberg_reason=reason,
        euclidean=_constant_inertia(system, qbar, params, seed),
        notes=_minima_notes(minima, qbar),
        joint_limit_problems=equilibrium_limit_problems(system, qbar),
    )


def _minima_notes(minima, qbar) -> list[str]:
    """The report's note on several minima found (none for one)."""
    if len(minima) <= 1:
        return []
    return [
        f"{len(minima)} distinct minima found; using q = {_fmt(qbar)}. Families may leave "
        "its basin at high energy."
    ]


# -- equilibrium ---------------------------------------------------------------------------


def _equilibrium(system, params, equilibrium, starts, seed):
    """(minima [(q, V)], qbar (n,), V(qbar) in J): the minimum found from `equilibrium` if
    given, else the lowest (then nearest q = 0); ModelError if there is none."""
    minima, rejected = _find_minima(system, params, equilibrium, starts, seed)
    if not minima:
        raise ModelError(_no_minimum_message(system, rejected))
    if equilibrium is not None:
        qbar, Vbar = minima[0]
    else:
        qbar, Vbar = min(minima, key=lambda m: (round(m[1], 9), np.linalg.norm(m[0])))
    return minima, qbar, Vbar


def _potential_derivatives(system):
    """q, params -> (V, dV (n,), ddV (n, n)), one buffered call, built once per model."""

    def build():
        q, theta = system.symbols
        V = system.V(q, theta)
        function = BufferedFunction(
            cs.Function("V_derivatives", [q, theta], [V, cs.gradient(V, q), cs.hessian(V, q)[0]])
        )

        def derivatives(q, params):
            V, gradient, hessian = function(q, params)
            return float(V[0]), gradient, hessian.reshape(gradient.size, gradient.size)

        return derivatives

    return system.cached(__name__, "potential_derivatives", build)


def _descend(derivatives, q, params, max_iter=200):
    """A local minimum of V from q: Newton steps on the Hessian with its eigenvalues
    replaced by their moduli (at least 1e-8 of the largest), so that every step descends
    and saddles repel, each halved until V decreases enough (Armijo). Stops at a step
    below 1e-13 (1 + |q|), where no halving decreases V (converged to rounding), where V
    stops being finite or |q| passes 1e6 (unbounded below): the caller classifies q."""
    V, gradient, hessian = derivatives(q, params)
    for _ in range(max_iter):
        if not (np.isfinite(V) and np.all(np.isfinite(gradient)) and np.all(np.isfinite(hessian))):
            break
        eigenvalues, vectors = np.linalg.eigh(hessian)
        floor = 1e-8 * max(1.0, np.max(np.abs(eigenvalues)))
        step = -vectors @ ((vectors.T @ gradient) / np.maximum(np.abs(eigenvalues), floor))
        slope = float(gradient @ step)
        for _ in range(40):
            trial = derivatives(q + step, params)
            if np.isfinite(trial[0]) and trial[0] <= V + 1e-4 * slope:
                break
            step, slope = 0.5 * step, 0.5 * slope
        else:
            break
        q = q + step
        V, gradient, hessian = trial
        if np.linalg.norm(step) <= 1e-13 * (1.0 + np.linalg.norm(q)) or np.max(np.abs(q)) > 1e6:
            break
    return q


def _starts(n, equilibrium, count, seed):
    """The starts (n,) of the minimisation: `equilibrium` alone, else 0, axes and random."""
    if equilibrium is not None:
        return [np.asarray(equilibrium, dtype=float).reshape(n)]
    rng = np.random.default_rng(seed)
    axis = [s * a * np.eye(n)[i] for i in range(n) for s in (0.5, 1.5) for a in (1, -1)]
    return [np.zeros(n), *axis, *rng.uniform(-np.pi, np.pi, (count, n))]


def _find_minima(system, params, equilibrium, count, seed):
    """Distinct strict local minima of V from several starts: ([(q, V)], reasons rejected)."""
    derivatives = _potential_derivatives(system)
    minima, rejected = [], []
    for start in _starts(system.n, equilibrium, count, seed):
        q = _descend(derivatives, start, params)
        verdict = _classify(derivatives, q, params)
        if verdict != "minimum":
            rejected.append(f"from q = {_fmt(start)}: {verdict}")
            continue
        q = _wrap(q, system.periodic)
        if not any(_same_point(q, other, system.periodic) for other, _ in minima):
            minima.append((q, float(system.V(q, params))))
    return minima, rejected


def _classify(derivatives, q, params):
    """ "minimum" if q is a strict local minimum of V, else why not (a sentence)."""
    if not np.all(np.isfinite(q)) or np.max(np.abs(q)) > 1e6:
        return "diverged (V seems unbounded below)"
    V, gradient, hessian = derivatives(q, params)
    if not (np.isfinite(V) and np.all(np.isfinite(gradient)) and np.all(np.isfinite(hessian))):
        return "V or its derivatives are NaN or infinite there"
    eigenvalues = np.linalg.eigvalsh(hessian)
    scale = max(1.0, np.max(np.abs(eigenvalues)))
    if np.linalg.norm(gradient) > 1e-6 * scale:
        return f"no stationary point reached (|dV| = {np.linalg.norm(gradient):.2e})"
    if eigenvalues[0] < -1e-9 * scale:
        return f"stationary point at q = {_fmt(q)} is not a minimum (Hessian {_fmt(eigenvalues)})"
    if eigenvalues[0] <= 1e-9 * scale:
        return (
            f"minimum at q = {_fmt(q)} is not strict: the Hessian is singular "
            f"(eigenvalues {_fmt(eigenvalues)}), a flat direction"
        )
    return "minimum"


def _no_minimum_message(system, rejected):
    """The ModelError text for a V without a strict minimum found."""
    details = "; ".join(rejected[:4])
    return (
        f"{system.name}: V has no strict local minimum that the search could find ({details}). "
        "Nonlinear normal modes spring from a stable equilibrium: V must have a positive "
        "definite Hessian there. A flat direction (e.g. a free rotation without a spring) needs "
        "a spring or a constraint; an inverted or unbounded potential has no such modes. "
        "If the minimum is far from q = 0, pass equilibrium=... near it."
    )


def _wrap(q, periodic):
    """q with its periodic coordinates wrapped into [-pi, pi)."""
    q = q.copy()
    for i, is_angle in enumerate(periodic):
        if is_angle:
            q[i] = (q[i] + np.pi) % (2 * np.pi) - np.pi
    return q


def _same_point(a, b, periodic, tol=1e-6):
    """Whether a and b agree within `tol` (periodic coordinates modulo 2 pi)."""
    difference = a - b
    for i, is_angle in enumerate(periodic):
        if is_angle:
            difference[i] = (difference[i] + np.pi) % (2 * np.pi) - np.pi
    return np.max(np.abs(difference)) < tol


# -- linear modes -------------------------------------------------------------------------


def _linearisation(system, qbar, params):
    """(M(qbar), Hessian of V at qbar), (n, n) each; ModelError if either is not finite."""
    M = np.array(system.M(qbar, params))
    K = np.array(system.V_hessian(qbar, params))
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(K))):
        raise ModelError(
            f"{system.name}: M or the Hessian of V is NaN or infinite at the equilibrium "
            f"q = {_fmt(qbar)}. Check the model for divisions by zero or logarithms there."
        )
    return M, K


def _check_inertia(system, qbar, inertia_eigenvalues) -> None:
    """ModelError unless M(qbar), of these eigenvalues (ascending), is positive definite."""
    if inertia_eigenvalues[0] <= 1e-12 * max(1.0, abs(inertia_eigenvalues[-1])):
        raise ModelError(
            f"{system.name}: the inertia matrix M is not positive definite at the equilibrium "
            f"q = {_fmt(qbar)} (eigenvalues {_fmt(inertia_eigenvalues)}). Every configuration "
            "must have positive kinetic energy for nonzero velocity: check the masses, "
            "inertias and the formula of M (e.g. a sign or a factor in an entry)."
        )


def _linear_modes(M, K):
    """(w^2 (n,) ascending in rad^2/s^2, shapes (n, n)): K v = w^2 M v, columns
    M-normalised, each signed so that its largest entry is positive."""
    omega_squared, shapes = scipy.linalg.eigh(K, M)
    n = omega_squared.size
    shapes = shapes * np.sign(shapes[np.argmax(np.abs(shapes), axis=0), range(n)])
    return omega_squared, shapes


# -- resonance and symmetry -----------------------------------------------------------------


def _resonance_margins(omega_squared):
    """(ratios (n, n), [j, k] = w_k / w_j; margins (n,), mode j's smallest distance of a
    ratio w_k / w_j, k != j, from a positive integer; inf for n = 1)."""
    n = omega_squared.size
    omega = np.sqrt(omega_squared)
    ratios = omega[None, :] / omega[:, None]
    margins = np.array(
        [
            min((_integer_distance(ratios[j, k]) for k in range(n) if k != j), default=np.inf)
            for j in range(n)
        ]
    )
    return ratios, margins


def _integer_distance(ratio):
    """Distance of a frequency ratio from the nearest positive integer."""
    return abs(ratio - max(1.0, round(ratio)))


def _symmetry_directions(n, seed):
    """Random displacements d (n, count) at the _SYMMETRY_SCALES (rad or m)."""
    rng = np.random.default_rng(seed + 1)
    directions = rng.normal(size=(8, n))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return np.vstack([scale * directions for scale in _SYMMETRY_SCALES]).T  # (n, count)


def _symmetry_violations(system, qbar, Vbar, params, seed):
    """Largest |M(qbar+d) - M(qbar-d)| (relative to |M|) and |V(qbar+d) - V(qbar-d)|
    (relative to V(qbar+d) - V(qbar)) over random d; and whether CasADi proved both."""
    d = _symmetry_directions(system.n, seed)
    count = d.shape[1]
    plus, minus = qbar[:, None] + d, qbar[:, None] - d
    M_map, V_map = system.M.map(count), system.V.map(count)
    M_plus = np.array(M_map(plus, np.tile(params[:, None], count)))
    M_minus = np.array(M_map(minus, np.tile(params[:, None], count)))
    V_plus = np.array(V_map(plus, np.tile(params[:, None], count))).ravel()
    V_minus = np.array(V_map(minus, np.tile(params[:, None], count))).ravel()
    inertia = float(np.max(np.abs(M_plus - M_minus)) / max(1e-300, np.max(np.abs(M_plus))))
    rise = np.maximum(np.abs(V_plus - Vbar), np.abs(V_minus - Vbar))
    floor = 1e-13 * (1.0 + abs(Vbar))
    potential = float(np.max(np.abs(V_plus - V_minus) / np.maximum(rise, floor)))
    return inertia, potential, _symbolic_symmetry(system, qbar, params)


def _symbolic_symmetry(system, qbar, params):
    """Whether CasADi proves M(qbar + d) = M(qbar - d) and V likewise for symbolic d."""
    q, theta = system.symbols
    d = cs.SX.sym("d", system.n)
    values = cs.vertcat(cs.vec(system.M(q, theta)), system.V(q, theta))
    plus = cs.substitute(values, cs.vertcat(q, theta), cs.vertcat(cs.DM(qbar) + d, cs.DM(params)))
    minus = cs.substitute(values, cs.vertcat(q, theta), cs.vertcat(cs.DM(qbar) - d, cs.DM(params)))
    return bool(cs.is_equal(cs.simplify(plus), cs.simplify(minus), 50))


def _constant_inertia(system, qbar, params, seed):
    """Whether M(qbar + d) equals M(qbar) (to 1e-12) for every test displacement d."""
    d = _symmetry_directions(system.n, seed)
    M0 = np.array(system.M(qbar, params))
    return all(
        np.allclose(np.array(system.M(qbar + d[:, i], params)), M0, rtol=1e-12, atol=1e-14)
        for i in range(d.shape[1])
    )


def _rosenberg_energy_limit(system, qbar, Vbar, params):
    """Lowest V - V(qbar) at another fixed point of q -> 2 qbar - q (angles mod 2 pi).

    On R^n qbar is the only fixed point (inf). On a torus, qbar + pi s for s in {0, 1}^P
    over the P angle coordinates are fixed points too; condition (ii) of the theorem
    "Rosenberg manifolds" holds for family members below the lowest of them.
    """
    angles = [i for i, is_angle in enumerate(system.periodic) if is_angle]
    if not angles or len(angles) > 16:
        return np.inf
    points = []
    for choice in itertools.product((0.0, np.pi), repeat=len(angles)):
        if any(choice):
            shift = np.zeros(system.n)
            shift[angles] = choice
            points.append(qbar + shift)
    points = np.array(points).T
    V = np.array(system.V.map(points.shape[1])(points, np.tile(params[:, None], points.shape[1])))
    return float(np.min(V) - Vbar)


def _rosenberg_prediction(inertia_symmetric, potential_symmetric, energy_limit):
    """(predicted, reason) of the theorem "Rosenberg manifolds"."""
    if inertia_symmetric and potential_symmetric:
        if np.isfinite(energy_limit):
            return True, (
                "M and V are symmetric about qbar; on the torus the other fixed points of the "
                f"reflection lie {energy_limit:.4g} J above qbar, so the theorem holds for "
                "family members below that energy"
            )
        return True, "M and V are both symmetric about qbar, and qbar is the only fixed point"
    if potential_symmetric:
        return False, "V is symmetric about qbar but M is not"
    if inertia_symmetric:
        return False, "M is symmetric about qbar but V is not"
    return False, "neither M nor V is symmetric about qbar"


def _finite_or_none(value):
    """`value` as a float, or None where it is not finite (JSON)."""
    return float(value) if np.isfinite(value) else None


def _fmt(values):
    """Numbers as a tuple in text, 6 significant digits."""
    return "(" + ", ".join(f"{v:.6g}" for v in np.ravel(values)) + ")"


def warn_if_resonant(report: Report, mode: int, stacklevel: int = 3) -> None:
    """A warning (at the caller's caller) where linear `mode` of the analysed system is
    resonant with another: the Lyapunov subcenter theorem then guarantees no unique
    family, and a solve or trace may land on another family."""
    if report.non_resonant[mode - 1]:
        return
    ratios = report.frequency_ratios[mode - 1]
    warnings.warn(
        f"{report.system_info['name']}: mode {mode} is resonant (frequency ratios "
        f"{np.round(ratios, 4)}, margin {report.resonance_margins[mode - 1]:.2e}); the "
        "Lyapunov subcenter theorem does not guarantee a unique family, and the solve "
        "may land on another family.",
        stacklevel=stacklevel,
    )
