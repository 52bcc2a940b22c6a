"""Conservative mechanical systems H(q, p) = 1/2 p^T M(q)^-1 p + V(q).

A `MechanicalSystem` holds the CasADi symbols of one model and the numeric
`Function`s derived from them, built once. Every function takes the stacked
parameter vector `params` (shape (n_params,)) as its last argument, so that
later layers can vary parameters without rebuilding anything:

    M(q, params) -> (n, n); V(q, params) -> scalar; H(q, p, params) -> scalar;
    f(x, params) -> xdot with x = (q, p) stacked, shape (2n,);
    V_gradient(q, params) -> (n,); V_hessian(q, params) -> (n, n);
    f_jacobian(x, params) -> (2n, 2n); M_jacobian(q, params) -> d vec(M) / dq, (n*n, n);
    kinetic_energy(q, p, params) -> scalar;
    implicit_dynamics(x, xdot, params) -> (2n,), zero exactly on solutions: the equations
    of motion multiplied through by M(q), free of M^-1 (what the collocation uses).

A model given as CasADi MX (q, the parameter symbols and the expressions all MX) is
expanded to SX; a `casadi.Function` given for M, V or `points` is called on q, or on q
and the parameter symbols (matched by its input names, else in the order of `params`),
and expanded. Where CasADi cannot expand it (an MX linear solve, a Callback without
derivatives, ...) a ModelError says what to change.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as cs
import numpy as np

from ..errors import ModelError

__all__ = ["MechanicalSystem"]


@dataclass(frozen=True, eq=False)
class _Core:
    """The symbolic model and its derived Functions, shared by parameter variants."""

    q: cs.SX
    param_symbol: cs.SX  # all parameters stacked, shape (n_params, 1)
    param_names: tuple[str, ...]
    param_sizes: tuple[int, ...]
    functions: dict
    cache: dict  # solvers built on top of this model, keyed by their builders


class MechanicalSystem:
    """A conservative mechanical system given by its inertia matrix and potential.

    Parameters
    ----------
    q : casadi.SX (or casadi.MX), shape (n, 1)
        Column of n pure symbols, the generalised coordinates (rad or m).
    M : casadi.SX, shape (n, n), or casadi.MX, or a casadi.Function
        Symmetric inertia matrix M(q) (kg m^2 or kg).
    V : casadi.SX, scalar, or casadi.MX, or a casadi.Function
        Potential energy V(q) in J.
    params : mapping name -> (casadi.SX (or MX) symbol, default value), optional
        Quantities later issues vary or optimise (stiffnesses, rest angles, masses).
        A symbol may be a vector; its default is then an array of the same size.

    MX models and Functions: see the module docstring.
    name : str, optional
        Identifier used in reports and files.
    description : str, optional
        One-line description.
    periodic : sequence of bool, optional
        Which coordinates are angles on a circle (identified modulo 2 pi); used to
        merge equivalent equilibria and to find the other fixed points of the
        reflection symmetry on a torus.
    coordinates : sequence of str, optional
        Names of the coordinates (e.g. a robot's joint names); default q1 .. qn.
    limits : array (n, 2), optional
        Lower and upper bound of each coordinate (rad or m; +-inf where none), e.g. a
        URDF's joint limits; modes whose brake points leave them are flagged.
    units : str or sequence of str, optional
        The unit of each coordinate, for figures: "rad" (default) or e.g. "m" for a
        displacement or a prismatic joint.
    points : casadi.SX (or MX, or a Function), shape (3, K), optional
        The kinematics for drawing: K points of the mechanism (e.g. its joint origins,
        base to tip) in a world frame with z up, in m, as expressions in q and the
        parameters; `points(q)` evaluates them. Not part of the `fingerprint`.

    Attributes: the CasADi Functions of the module docstring (`M`, `V`, `f`, ...).

    Raises
    ------
    ValueError
        If shapes do not match, M is not symmetric, an expression contains symbols
        that are neither coordinates nor parameters, or a default is not finite;
        ModelError (a ValueError) if an MX model or a Function cannot be expanded to SX
        or differentiated.
    """

    def __init__(
        self,
        q,
        M,
        V,
        params: Mapping | None = None,
        name: str | None = None,
        description: str | None = None,
        periodic=None,
        coordinates=None,
        limits=None,
        units=None,
        points=None,
    ):
        q, M, V, params, points, converted = _symbolic(q, M, V, params or {}, points)
        q, M, V = _as_sx(q, "q"), _as_sx(M, "M"), _as_sx(V, "V")
        names, symbols, defaults = _split_params(params)
        n = _check_model(q, M, V, symbols)
        param_symbol = cs.vertcat(*[cs.vec(s) for s in symbols]) if symbols else cs.SX(0, 1)
        functions = _differentiated(q, M, V, param_symbol)
        if points is not None:
            functions["points"] = _points_function(
                q, _as_sx(points, "points"), symbols, param_symbol
            )
        self._core = _Core(
            q=q,
            param_symbol=param_symbol,
            param_names=tuple(names),
            param_sizes=tuple(s.numel() for s in symbols),
            functions=functions,
            cache={},
        )
        self.name = name or "system"
        self.description = description or ""
        self.periodic = _check_periodic(periodic, n)
        self.coordinates = _check_coordinates(coordinates, n)
        self.limits = _check_limits(limits, n)
        self.units = _check_units(units, n)
        self._defaults = dict(zip(names, defaults, strict=True))
        _check_numeric_symmetry(self)
        if converted:
            _check_storable(self)

    # -- construction of variants ----------------------------------------------------

    def with_params(self, **values) -> MechanicalSystem:
        """A copy with other parameter defaults; shares every built Function and solver."""
        unknown = set(values) - set(self._defaults)
        if unknown:
            raise ValueError(
                f"{self.name} has no parameter(s) {sorted(unknown)}; "
                f"its parameters are {list(self._defaults)}."
            )
        new = object.__new__(MechanicalSystem)
        new.__dict__.update(self.__dict__)
        new._defaults = dict(self._defaults)
        for key, value in values.items():
            old = self._defaults[key]
            new._defaults[key] = _check_default(key, value, np.size(old), np.ndim(old) > 0)
        return new

    # -- sizes and parameters ----------------------------------------------------------

    @property
    def n(self) -> int:
        """Number of degrees of freedom."""
        return self._core.q.numel()

    @property
    def q(self) -> cs.SX:
        """The coordinate symbols, shape (n, 1)."""
        return self._core.q

    @property
    def param_names(self) -> tuple[str, ...]:
        return self._core.param_names

    @property
    def param_sizes(self) -> tuple[int, ...]:
        return self._core.param_sizes

    @property
    def n_params(self) -> int:
        return int(sum(self._core.param_sizes))

    @property
    def params(self) -> dict:
        """Current parameter values: name -> float or array."""
        return {k: (np.array(v) if np.ndim(v) else float(v)) for k, v in self._defaults.items()}

    def param_vector(self, **overrides) -> np.ndarray:
        """Stacked parameter vector, shape (n_params,), defaults unless overridden."""
        values = {**self._defaults, **overrides}
        parts = [np.ravel(np.asarray(values[k], dtype=float)) for k in self.param_names]
        return np.concatenate(parts) if parts else np.zeros(0)

    def param_slices(self) -> dict[str, slice]:
        """Where each named parameter sits in the stacked vector."""
        out, start = {}, 0
        for name, size in zip(self.param_names, self.param_sizes, strict=True):
            out[name] = slice(start, start + size)
            start += size
        return out

    def params_from_vector(self, vector) -> dict:
        """Inverse of `param_vector`: name -> float or array."""
        vector = np.asarray(vector, dtype=float)
        return {
            name: (float(vector[s][0]) if np.ndim(self._defaults[name]) == 0 else vector[s].copy())
            for name, s in self.param_slices().items()
        }

    # -- the built Functions -----------------------------------------------------------

    def __getattr__(self, item):
        functions = self.__dict__.get("_core")
        if functions is not None and item in functions.functions:
            return functions.functions[item]
        raise AttributeError(item)

    @property
    def functions(self) -> dict:
        """All built CasADi Functions by name."""
        return dict(self._core.functions)

    @property
    def symbols(self) -> tuple[cs.SX, cs.SX]:
        """(q, params) symbols of the model, for building expressions on top of it."""
        return self._core.q, self._core.param_symbol

    @property
    def has_points(self) -> bool:
        """Whether the system carries kinematics for drawing (`points`)."""
        return "points" in self._core.functions

    def points(self, q, params=None) -> np.ndarray:
        """The drawn points of the mechanism (m, world frame, z up) at configuration q:
        (3, K) for q of shape (n,), (N, 3, K) for N configurations (N, n); `params`
        default the current values. ValueError if the system has no `points`."""
        params = self.param_vector() if params is None else np.asarray(params, dtype=float)
        return _evaluated_points(self, q, params)

    def cached(self, owner: str, key, build):
        """The object `build()` made for module `owner` (its `__name__`) under `key`, built
        once per model and shared by `with_params` copies: each module owns its entries
        (solvers, integrators, buffered calls), so none reads another's."""
        entry = (owner, key)
        if entry not in self._core.cache:
            self._core.cache[entry] = build()
        return self._core.cache[entry]

    def describe(self) -> dict:
        """JSON-ready identification: name, description and parameter values."""
        params = {k: np.ravel(v).tolist() if np.ndim(v) else v for k, v in self.params.items()}
        return {"name": self.name, "description": self.description, "n": self.n, "params": params}

    # -- identity and the serialized form -------------------------------------------------

    @property
    def fingerprint(self) -> str:
        """SHA-256 (hex) of the expressions M(q, params) and V(q, params), the parameter
        names and sizes, the coordinate names and `periodic`; not of the parameter values,
        so caches keyed on it survive `with_params`. Identity of two models: the same
        fingerprint and the same parameter values (`differences`)."""
        return self.cached(__name__, "fingerprint", lambda: _fingerprint(self))

    def differences(self, other: MechanicalSystem) -> list[str]:
        """What makes `other` a different model from this one (empty if the same): the
        expressions, parameter names, coordinates, or parameter values (rel. 1e-12)."""
        if other.fingerprint != self.fingerprint:
            return [_model_difference(self, other)]
        return _value_differences(self, other)

    def serialize(self) -> dict:
        """JSON-ready model: M and V as one CasADi Function in CasADi's serialized form,
        parameter names, sizes and values, coordinates, periodic, limits, name and
        description. `MechanicalSystem.deserialize` gives the model back exactly."""
        return _serialized(self)

    @classmethod
    def deserialize(cls, data: Mapping) -> MechanicalSystem:
        """The model of a `serialize()` record; ValueError naming what is wrong."""
        try:
            system = _from_record(cls, data)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"the stored model cannot be read back: {exc!r}") from None
        _check_stored_fingerprint(system, data)
        return system

    def __reduce__(self):
        """Pickled as its serialized model (CasADi objects do not pickle themselves)."""
        return (MechanicalSystem.deserialize, (self.serialize(),))

    def __repr__(self) -> str:
        return f"MechanicalSystem(name={self.name!r}, n={self.n}, params={list(self.param_names)})"


def _evaluated_points(system, q, params) -> np.ndarray:
    """`points` at q (n,) -> (3, K), or at rows of q (N, n) -> (N, 3, K), in one call."""
    if not system.has_points:
        raise ValueError(
            f"{system.name} carries no kinematics (MechanicalSystem(..., points=...)); "
            "its configurations cannot be drawn as a mechanism."
        )
    function, n = system.functions["points"], system.n
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        return np.array(function(q, params))
    rows = q.reshape(-1, n)
    stacked = np.array(function.map(len(rows))(rows.T, np.tile(params[:, None], len(rows))))
    return stacked.reshape(3, len(rows), -1).transpose(1, 0, 2)


# -- identity and the serialized form ---------------------------------------------------


def _fingerprint(system) -> str:
    """`MechanicalSystem.fingerprint`, computed: SHA-256 (hex) of the serialized model
    Function, then the parameter names and sizes, the coordinates and `periodic`."""
    digest = hashlib.sha256(system._core.functions["model"].serialize().encode())
    for part in (system.param_names, system.param_sizes, system.coordinates, system.periodic):
        digest.update(repr(part).encode())
    return digest.hexdigest()


def _model_difference(system, other) -> str:
    """How the models of two systems of different fingerprints differ, in one sentence."""
    what = [
        label
        for label, mine, theirs in (
            ("coordinates", system.coordinates, other.coordinates),
            ("periodic", system.periodic, other.periodic),
            ("parameter names", system.param_names, other.param_names),
        )
        if mine != theirs
    ]
    return (
        f"the model differs ({', '.join(what) or 'the expressions of M(q) or V(q)'}: "
        f"{other.name} {other.fingerprint[:12]} against {system.name} "
        f"{system.fingerprint[:12]})"
    )


def _value_differences(system, other) -> list[str]:
    """The parameter values of `other` that differ from those of `system` (same model) by
    more than 1e-12 relative, as one sentence in a list; empty if none."""
    if np.allclose(system.param_vector(), other.param_vector(), rtol=1e-12, atol=0.0):
        return []
    changed = [
        f"{key} = {_short(other.params[key])} instead of {_short(value)}"
        for key, value in system.params.items()
        if not np.allclose(value, other.params[key], rtol=1e-12, atol=0.0)
    ]
    return ["parameter values differ: " + "; ".join(changed)]


def _serialized(system) -> dict:
    """`MechanicalSystem.serialize`'s record of `system`."""
    return {
        "name": system.name,
        "description": system.description,
        "n": system.n,
        "coordinates": list(system.coordinates),
        "periodic": list(system.periodic),
        "limits": [[_bound(b) for b in row] for row in system.limits.tolist()],
        "param_names": list(system.param_names),
        "param_sizes": list(system.param_sizes),
        "params": system.describe()["params"],
        "units": list(system.units),
        "casadi_version": cs.__version__,
        "model": system._core.functions["model"].serialize(),
        "points": system._core.functions["points"].serialize() if system.has_points else None,
        "fingerprint": system.fingerprint,
    }


def _from_record(cls, data):
    """The `cls` instance of a `serialize()` record, its fingerprint not yet checked."""
    model = cs.Function.deserialize(data["model"])
    n, sizes = int(data["n"]), [int(k) for k in data["param_sizes"]]
    names = list(data["param_names"])
    q = cs.SX.sym("q", n)
    symbols = [cs.SX.sym(name, size) for name, size in zip(names, sizes, strict=True)]
    theta = cs.vertcat(*symbols) if symbols else cs.SX(0, 1)
    M, V = model(q, theta)
    params = {
        name: (symbol, data["params"][name]) for name, symbol in zip(names, symbols, strict=True)
    }
    limits = data.get("limits")
    points = data.get("points")
    return cls(
        q,
        M,
        V,
        params,
        name=data["name"],
        description=data.get("description", ""),
        periodic=data["periodic"],
        coordinates=data.get("coordinates"),
        limits=None if limits is None else [[float(b) for b in r] for r in limits],
        units=data.get("units"),
        points=None if points is None else cs.Function.deserialize(points)(q, theta),
    )


def _check_stored_fingerprint(system, data) -> None:
    """ValueError if the record `data` stores a fingerprint other than that of `system`."""
    stored = data.get("fingerprint")
    if stored is not None and stored != system.fingerprint:
        raise ValueError(
            f"the stored model {data['name']!r} does not match its fingerprint "
            f"({system.fingerprint[:12]} against {str(stored)[:12]}): the file was "
            f"changed, or written with CasADi {data.get('casadi_version')} (here "
            f"{cs.__version__})."
        )


# -- models given as MX or as Functions -------------------------------------------------


def _symbolic(q, M, V, params, points):
    """(q, M, V, params, points, converted): the parts of a model with every
    casadi.Function among M, V and points called on the symbols and an MX model expanded
    to SX; `converted` says whether anything was. ModelError where CasADi cannot."""
    params = dict(params)
    if not all(isinstance(e, (tuple, list)) and len(e) == 2 for e in params.values()):
        return q, M, V, params, points, False  # _split_params says what is wrong
    names, symbols = list(params), [entry[0] for entry in params.values()]
    parts = {"M": M, "V": V, "points": points}
    called = [label for label, value in parts.items() if isinstance(value, cs.Function)]
    for label in called:
        parts[label] = _called(label, parts[label], q, symbols, names)
    if not any(isinstance(v, cs.MX) for v in (q, *symbols, *parts.values())):
        return q, parts["M"], parts["V"], params, parts["points"], bool(called)
    q, symbols, parts = _expanded(q, symbols, parts)
    params = {
        name: (symbol, entry[1])
        for (name, entry), symbol in zip(params.items(), symbols, strict=True)
    }
    return q, parts["M"], parts["V"], params, parts["points"], True


def _called(label, function, q, symbols, names):
    """`function` (a casadi.Function given as `label`) evaluated on q, or on q and the
    parameter symbols (by its input names if they are the parameters' names, else in
    the order of params)."""
    inputs = function.name_in()
    if len(inputs) == 1:
        arguments = [q]
    elif len(inputs) == 1 + len(symbols):
        by_name = sorted(inputs[1:]) == sorted(names)
        arguments = (
            [q, *(symbols[names.index(i)] for i in inputs[1:])] if by_name else [q, *symbols]
        )
    else:
        raise ModelError(
            f"{label} is the CasADi Function {function.name()!r} with inputs {inputs}; it "
            f"must take q, or q and the parameters ({', '.join(names) or 'none declared'}), "
            "the parameters named like them or in the order of params."
        )
    if function.n_out() != 1:
        raise ModelError(
            f"{label} is the CasADi Function {function.name()!r} with {function.n_out()} "
            f"outputs {function.name_out()}; give {label} as a Function of one output."
        )
    try:
        return function(*arguments)
    except Exception as exc:  # casadi raises RuntimeError or NotImplementedError
        raise ModelError(
            f"{label}: the CasADi Function {function.name()!r} cannot be evaluated on the "
            f"symbols q (shape {q.shape}) and the parameters: {_reason(exc)}. Its inputs "
            "must have the shapes of q and of the parameter symbols; an MX Function must be "
            f"expandable to SX ({label}.expand() fails otherwise)."
        ) from None


def _expanded(q, symbols, parts):
    """(q, symbols, parts) of an MX model as SX: each part expanded (through an MX
    Function of q and the parameter symbols) and evaluated on fresh SX symbols."""
    if not all(isinstance(s, cs.MX) and s.is_valid_input() for s in (q, *symbols)):
        raise ModelError(
            "the model mixes CasADi MX and SX: with M, V or points in MX, q and every "
            "parameter symbol must be MX symbols (casadi.MX.sym) too. lsm_ocp works in SX: "
            "building the whole model with casadi.SX.sym is simplest."
        )
    mx = {label: _as_mx(label, value) for label, value in parts.items() if value is not None}
    _check_symbols(q, mx["M"], mx["V"], symbols)
    if "points" in mx:
        _check_symbols(q, mx["points"], cs.MX(0), symbols)
    q_sx = cs.SX.sym(q.name(), *q.shape)
    symbols_sx = [cs.SX.sym(s.name(), *s.shape) for s in symbols]
    out = {"points": None}
    for label, value in mx.items():
        try:
            function = cs.Function(label, [q, *symbols], [value]).expand()
            out[label] = function(q_sx, *symbols_sx)
        except Exception as exc:  # casadi raises RuntimeError
            raise ModelError(
                f"{label} is a CasADi MX expression that cannot be expanded to SX: "
                f"{_reason(exc)}. lsm_ocp needs SX: build the model with casadi.SX.sym, or "
                "replace what has no SX form (a linear solve or inverse of a symbolic MX "
                "matrix, casadi.solve(A, b) or inv(A), becomes casadi.solve(A, b, "
                "'symbolicqr') or a formula; a Function called inside must be expandable)."
            ) from None
    return q_sx, symbols_sx, out


def _as_mx(label, value):
    """A part of an MX model as MX: MX as it is, numbers and constant SX as MX constants."""
    if isinstance(value, cs.MX):
        return value
    if isinstance(value, cs.SX):
        if not value.is_constant():
            raise ModelError(
                f"{label} is a CasADi SX expression in a model of MX symbols; build q, M, V "
                "and the parameters all with casadi.SX (what lsm_ocp needs) or all with MX."
            )
        value = cs.DM(value)
    try:
        return cs.MX(cs.DM(value))
    except Exception:  # casadi raises NotImplementedError or RuntimeError
        raise ValueError(f"{label} cannot be read as a CasADi expression: {value!r}.") from None


def _differentiated(q, M, V, theta):
    """`_build_functions`, with CasADi's failure to differentiate (a Callback or
    external Function without derivatives inside M or V) as a ModelError."""
    try:
        return _build_functions(q, M, V, theta)
    except RuntimeError as exc:
        raise ModelError(
            f"the derivatives of M or V cannot be built: {_reason(exc)}. The modes need "
            "dV/dq, the Hessian of V and dM/dq: a casadi.Callback (or external Function) "
            "inside the model must provide its derivatives (has_jacobian / get_jacobian, "
            "or reverse and forward), or write the model as SX expressions."
        ) from None


def _check_storable(system) -> None:
    """ModelError unless CasADi can serialize the model (files store it)."""
    try:
        system.fingerprint  # noqa: B018 - serializes the model once, cached
    except Exception as exc:  # casadi raises RuntimeError
        raise ModelError(
            f"the model of {system.name} cannot be stored: CasADi cannot serialize it "
            f"({_reason(exc)}). Families and mode files carry their model: use SX "
            "expressions, or Functions CasADi serializes (not a Python casadi.Callback)."
        ) from None


def _reason(exc) -> str:
    """The last informative line of a CasADi error, without its source location."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = lines[-1] if lines else repr(exc)
    return re.sub(r"^\S*\.(cpp|hpp):\d+:\s*", "", text).rstrip(".")


def _points_function(q, points, symbols, theta):
    """The Function points(q, params) -> (3, K) of the drawn points (m)."""
    if points.size1() != 3 or points.size2() < 1:
        raise ValueError(
            f"points must be a 3 x K expression (x, y, z of K points), got shape {points.shape}."
        )
    _check_symbols(q, points, cs.SX(0), symbols)
    return cs.Function("points", [q, theta], [points], ["q", "params"], ["points"])


# -- helpers ------------------------------------------------------------------------------


def _as_sx(value, label):
    """`value` as casadi.SX; ValueError naming `label` for MX or what SX cannot read."""
    if isinstance(value, cs.MX):
        raise ValueError(f"{label} is a CasADi MX expression; build the model with casadi.SX.")
    try:
        return cs.SX(value)
    except Exception as exc:  # casadi raises NotImplementedError or RuntimeError
        raise ValueError(f"{label} cannot be read as a CasADi SX expression: {exc}") from None


def _split_params(params):
    """(names, symbols, checked defaults) of a params mapping name -> (symbol, default)."""
    names, symbols, defaults = [], [], []
    for key, entry in params.items():
        if not isinstance(entry, (tuple, list)) or len(entry) != 2:
            raise ValueError(
                f"parameter {key!r} must be given as (casadi symbol, default value), got {entry!r}."
            )
        symbol, default = entry
        symbol = _as_sx(symbol, f"parameter {key!r}")
        if not symbol.is_valid_input():
            raise ValueError(f"parameter {key!r} must be a pure CasADi symbol, not an expression.")
        names.append(str(key))
        symbols.append(symbol)
        defaults.append(
            _check_default(key, default, symbol.numel(), symbol.numel() > 1 or np.ndim(default) > 0)
        )
    return names, symbols, defaults


def _check_default(key, value, size, as_array):
    """A parameter value checked finite and of `size` entries: (size,) array or float."""
    array = np.asarray(value, dtype=float)
    if array.ndim == 0 and as_array:
        array = np.full(size, float(array))
    if array.size != size:
        raise ValueError(f"parameter {key!r} has {size} entries but its value has {array.size}.")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"parameter {key!r} has a value that is NaN or infinite: {value!r}.")
    return array.ravel().copy() if as_array else float(array.ravel()[0])


def _check_model(q, M, V, symbols):
    """n, after checking the shapes of q, M and V, M's symmetry and the symbols used."""
    n = _check_shapes(q, M, V)
    _check_symmetric(M)
    _check_symbols(q, M, V, symbols)
    return n


def _check_shapes(q, M, V):
    """n: q a column of n pure symbols, M (n, n), V scalar; else ValueError."""
    if q.size2() != 1 or q.numel() == 0 or not q.is_valid_input():
        raise ValueError(
            f"q must be a column of pure CasADi SX symbols (got shape {q.shape}); "
            "create it with casadi.SX.sym('q', n)."
        )
    n = q.numel()
    if M.shape != (n, n):
        raise ValueError(f"M must be {n} x {n} for {n} coordinates, got shape {M.shape}.")
    if V.shape != (1, 1):
        raise ValueError(f"V must be a scalar expression, got shape {V.shape}.")
    return n


def _check_symmetric(M):
    """ValueError unless M[i, j] and M[j, i] are the same expression (or simplify alike)."""
    n = M.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            if not cs.is_equal(M[i, j], M[j, i], 20) and _differs(M[i, j], M[j, i]):
                raise ValueError(
                    f"M is not symmetric: M[{i},{j}] = {M[i, j]} but M[{j},{i}] = {M[j, i]}."
                )


def _check_symbols(q, M, V, symbols):
    """ValueError if M or V uses a symbol that is neither in q nor a declared parameter."""
    allowed = {s.name() for s in cs.symvar(q)}
    for symbol in symbols:
        allowed |= {s.name() for s in cs.symvar(symbol)}
    used = {s.name() for s in cs.symvar(cs.vertcat(cs.vec(M), V))}
    stray = sorted(used - allowed)
    if stray:
        raise ValueError(
            f"M or V contains symbol(s) {stray} that are neither coordinates q nor declared "
            "params; declare them in params={name: (symbol, default)}."
        )


def _differs(a, b):
    """True unless a - b simplifies to zero (structural check failed, try harder)."""
    difference = cs.simplify(a - b)
    return not (difference.is_constant() and float(cs.DM(difference)) == 0.0)


def _check_periodic(periodic, n):
    """`periodic` as a tuple of n bools (all False by default)."""
    if periodic is None:
        return (False,) * n
    return tuple(bool(v) for v in np.broadcast_to(np.asarray(periodic, dtype=bool), (n,)))


def _check_coordinates(coordinates, n):
    """The n coordinate names, distinct and non-empty (q1 .. qn by default)."""
    if coordinates is None:
        return tuple(f"q{i + 1}" for i in range(n))
    names = tuple(str(c) for c in coordinates)
    if len(names) != n or len(set(names)) != n or not all(names):
        raise ValueError(f"coordinates must be {n} distinct non-empty names, got {names!r}.")
    return names


def _check_units(units, n):
    """The n coordinate units, non-empty texts ("rad" by default; one text for all)."""
    if units is None:
        return ("rad",) * n
    names = (str(units),) * n if isinstance(units, str) else tuple(str(u) for u in units)
    if len(names) != n or not all(names):
        raise ValueError(f"units must be one unit or {n} non-empty units, got {units!r}.")
    return names


def _check_limits(limits, n):
    """The (n, 2) array of (lower, upper) limits, lower < upper (+-inf by default)."""
    if limits is None:
        return np.tile([-np.inf, np.inf], (n, 1))
    array = np.asarray(limits, dtype=float)
    if array.shape != (n, 2) or np.any(np.isnan(array)) or np.any(array[:, 0] >= array[:, 1]):
        raise ValueError(
            f"limits must be an ({n}, 2) array of (lower, upper) with lower < upper, got "
            f"{limits!r}."
        )
    return array.copy()


def _bound(value):
    """A limit for JSON: the float, or "inf" / "-inf"."""
    return value if np.isfinite(value) else ("inf" if value > 0 else "-inf")


def _short(value):
    """A parameter value in a short text (6 significant digits)."""
    return np.array2string(np.asarray(value), precision=6) if np.ndim(value) else f"{value:.6g}"


def _check_numeric_symmetry(system):
    """M symmetric at random configurations (catches what the symbolic test missed)."""
    rng = np.random.default_rng(0)
    params = system.param_vector()
    for _ in range(4):
        q = rng.uniform(-2.0, 2.0, system.n)
        M = np.array(system.M(q, params))
        if np.all(np.isfinite(M)):
            scale = max(1.0, np.max(np.abs(M)))
            if np.max(np.abs(M - M.T)) > 1e-10 * scale:
                raise ValueError(f"M is not symmetric, e.g. at q = {q.round(3)}:\n{M}")


def _build_functions(q, M, V, theta):
    """The model's CasADi Functions by name (listed in `MechanicalSystem`'s docstring), on
    the coordinates q (n, 1) and the stacked parameters theta (n_params, 1)."""
    n = q.numel()
    p, xdot_symbol = cs.SX.sym("p", n), cs.SX.sym("xdot", 2 * n)
    x = cs.vertcat(q, p)
    xdot, kinetic = _explicit_dynamics(q, p, M, V)
    implicit = _implicit_dynamics(q, p, M, V, xdot_symbol)
    grad_V = cs.gradient(V, q)
    return {
        "model": _canonical_model(q, M, V, theta),
        "M": cs.Function("M", [q, theta], [M], ["q", "params"], ["M"]),
        "V": cs.Function("V", [q, theta], [V], ["q", "params"], ["V"]),
        "H": cs.Function("H", [q, p, theta], [kinetic + V], ["q", "p", "params"], ["H"]),
        "kinetic_energy": cs.Function(
            "kinetic_energy", [q, p, theta], [kinetic], ["q", "p", "params"], ["T"]
        ),
        "f": cs.Function("f", [x, theta], [xdot], ["x", "params"], ["xdot"]),
        "implicit_dynamics": cs.Function(
            "implicit_dynamics",
            [x, xdot_symbol, theta],
            [implicit],
            ["x", "xdot", "params"],
            ["residual"],
        ),
        "V_gradient": cs.Function("V_gradient", [q, theta], [grad_V], ["q", "params"], ["dV"]),
        "V_hessian": cs.Function(
            "V_hessian", [q, theta], [cs.hessian(V, q)[0]], ["q", "params"], ["ddV"]
        ),
        "f_jacobian": cs.Function(
            "f_jacobian", [x, theta], [cs.jacobian(xdot, x)], ["x", "params"], ["df_dx"]
        ),
        "M_jacobian": cs.Function(
            "M_jacobian", [q, theta], [cs.jacobian(cs.vec(M), q)], ["q", "params"], ["dM_dq"]
        ),
    }


def _explicit_dynamics(q, p, M, V):
    """(xdot = (dH/dp, -dH/dq), (2n,); the kinetic energy 1/2 p^T M(q)^-1 p in J), SX in
    q and p (n, 1) each."""
    # qdot = M(q)^-1 p through the Cholesky factor M = R^T R (M is positive definite): a
    # third of the expression of a general symbolic solve and ten times more accurate
    # on the 12-link pendulum (relative error 3e-13 against 3e-12)
    cholesky = cs.chol(M)
    velocity = cs.solve(cholesky, cs.solve(cholesky.T, p))
    # dH/dq = -1/2 v^T dM/dq v + dV/dq with v = M^-1 p (from d(M^-1) = -M^-1 dM M^-1)
    grad_kinetic = _kinetic_gradient(q, M, velocity)
    xdot = cs.vertcat(velocity, grad_kinetic - cs.gradient(V, q))
    return xdot, 0.5 * cs.dot(p, velocity)


def _implicit_dynamics(q, p, M, V, xdot):
    """The equations of motion multiplied through by M(q), free of M^-1, zero exactly on
    solutions: (M(q) qdot - p, pdot - d/dq (1/2 qdot^T M(q) qdot) + dV/dq), (2n,) SX, for
    xdot = (qdot, pdot) (2n, 1)."""
    n = q.numel()
    qdot, pdot = xdot[:n], xdot[n:]
    return cs.vertcat(
        cs.mtimes(M, qdot) - p, pdot - _kinetic_gradient(q, M, qdot) + cs.gradient(V, q)
    )


def _kinetic_gradient(q, M, velocity):
    """d/dq (1/2 v^T M(q) v) at v = `velocity` held fixed, (n, 1) SX."""
    v = cs.SX.sym("v", q.numel())
    return cs.substitute(cs.gradient(0.5 * cs.dot(v, cs.mtimes(M, v)), q), v, velocity)


def _canonical_model(q, M, V, theta):
    """M and V as one Function `model` on fresh, canonically named symbols: its serialized
    form is the same for the same expressions however they were built (the basis of the
    fingerprint)."""
    canonical_q, canonical_theta = cs.SX.sym("q", q.numel()), cs.SX.sym("params", theta.numel())
    model = cs.Function("model", [q, theta], [M, V])
    return cs.Function(
        "model",
        [canonical_q, canonical_theta],
        model(canonical_q, canonical_theta),
        ["q", "params"],
        ["M", "V"],
    )
