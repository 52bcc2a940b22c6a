"""The brake trajectory's layout, constraints, seed and decoder (lsm_ocp.brake), and the
design target residual evaluated numerically and symbolically. Expected numbers come from
the definitions and from the analytic linear mode of a linear system."""

import json

import casadi as cs
import numpy as np
import pytest
import scipy.linalg

import lsm_ocp
from lsm_ocp import BrakeKind, MechanicalSystem, Mesh, ModeTarget
from lsm_ocp.orbit.brake import (
    BrakeLayout,
    brake_collocation,
    brake_equations,
    closest_approach,
    seed,
)
from lsm_ocp.orbit.mode import SolverStats, decode
from lsm_ocp.orbit.problem import NlpParameters, mode_problem
from lsm_ocp.orbit.verify import verify_orbit

N_DOF = 3


def _random_unknowns(layout, rng):
    grids = [rng.normal(size=(2 * layout.n, layout.size)) for _ in range(layout.phases)]
    durations = rng.uniform(0.5, 2.0, layout.phases)
    energy = 1.7 if layout.energy_unknown else None
    return grids, durations, energy


@pytest.mark.parametrize("energy_unknown", [None, False])
@pytest.mark.parametrize("kind", list(BrakeKind))
def test_layout_round_trips(kind, energy_unknown):
    mesh = Mesh(intervals=5, degree=3)
    layout = BrakeLayout(N_DOF, mesh, kind, energy_unknown)
    rng = np.random.default_rng(1)
    grids, durations, energy = _random_unknowns(layout, rng)
    w = layout.pack(grids, durations, energy)

    intervals = 5 if kind == "half" else 3  # quarter and two-phase: half the intervals
    assert layout.size == intervals * (3 + 1) + 1
    assert w.shape == (layout.length,)
    assert layout.length == layout.phases * (2 * N_DOF * layout.size + 1) + (energy is not None)
    assert layout.energy_unknown == (kind == "through_equilibrium" and energy_unknown is None)
    back_grids, back_durations, back_energy = layout.unpack(w)
    for X, Y in zip(grids, back_grids, strict=True):
        np.testing.assert_array_equal(X, Y)
    np.testing.assert_array_equal(back_durations, durations)
    np.testing.assert_array_equal(w[layout.durations], durations)
    assert back_energy == energy
    if energy is not None:
        assert w[layout.energy_index] == energy

    qbar = rng.normal(size=N_DOF)
    q0 = grids[0][:N_DOF, 0]
    if kind == "quarter":
        q1, period = 2 * qbar - q0, 4 * durations[0]
    else:
        q1, period = grids[-1][:N_DOF, -1], 2 * durations.sum()
    np.testing.assert_array_equal(layout.q0(w), q0)
    np.testing.assert_allclose(layout.q1(w, qbar), q1, rtol=0, atol=1e-15)
    assert layout.period(w) == pytest.approx(period, rel=1e-15)
    if kind == "through_equilibrium":
        np.testing.assert_array_equal(layout.junction(w), grids[0][:N_DOF, -1])
    else:
        with pytest.raises(ValueError, match="junction"):
            layout.junction(w)
    if kind == "quarter":
        with pytest.raises(ValueError, match="qbar"):
            layout.q1(w)

    # the symbols stack in the same order as pack, and give the same ends
    variables = layout.symbols()
    qbar_symbol = cs.MX.sym("qbar", N_DOF)
    outputs = [variables.q0, variables.q1(qbar_symbol), variables.period]
    outputs += [variables.junction] if layout.phases == 2 else []
    outputs += [variables.energy] if layout.energy_unknown else []
    ends = cs.Function("ends", [variables.vector, qbar_symbol], outputs)(w, qbar)
    np.testing.assert_array_equal(np.array(ends[0]).ravel(), layout.q0(w))
    np.testing.assert_allclose(np.array(ends[1]).ravel(), layout.q1(w, qbar), atol=1e-15)
    assert float(ends[2]) == pytest.approx(layout.period(w), rel=1e-15)
    if layout.phases == 2:
        np.testing.assert_array_equal(np.array(ends[3]).ravel(), layout.junction(w))
    if layout.energy_unknown:
        assert float(ends[-1]) == energy


def test_layout_is_a_value():
    assert BrakeLayout(2, Mesh(), "half") == BrakeLayout(2, Mesh(), "half")
    assert hash(BrakeLayout(2, Mesh(), "quarter")) == hash(BrakeLayout(2, Mesh(), "quarter"))
    assert BrakeLayout(2, Mesh(), "through_equilibrium") != BrakeLayout(
        2, Mesh(), "through_equilibrium", energy_unknown=False
    )
    with pytest.raises(ValueError, match="kind"):
        BrakeLayout(2, Mesh(), "third")


def test_brake_kind_is_its_string():
    """Members equal and serialise as the strings files hold; a bad kind names the kinds."""
    assert [BrakeKind(k) for k in ("half", "quarter", "through_equilibrium")] == list(BrakeKind)
    assert BrakeKind.QUARTER == "quarter" and json.dumps(BrakeKind.HALF) == '"half"'
    assert BrakeLayout(2, Mesh(), "quarter").kind is BrakeKind.QUARTER
    assert BrakeLayout(2, Mesh(), "half") == BrakeLayout(2, Mesh(), BrakeKind.HALF)
    message = "kind must be one of 'half', 'quarter', 'through_equilibrium', got 'third'"
    with pytest.raises(ValueError, match=message):
        BrakeKind("third")


def test_nlp_parameters_are_a_value():
    P = np.array([1.5, -0.25, 0.1, 0.2, 3.0, 4.0, 5.0])
    parameters = NlpParameters.from_vector(P, 2)
    assert parameters.energy == 1.5 and parameters.reference_potential == -0.25
    np.testing.assert_array_equal(parameters.equilibrium, [0.1, 0.2])
    np.testing.assert_array_equal(parameters.params, [3.0, 4.0, 5.0])
    np.testing.assert_array_equal(parameters.vector(), P)
    np.testing.assert_array_equal(np.asarray(parameters), P)
    assert parameters == NlpParameters(1.5, -0.25, [0.1, 0.2], [3.0, 4.0, 5.0])
    moved = parameters.with_energy(2.0)
    assert moved != parameters and moved.vector()[0] == 2.0 and parameters.energy == 1.5
    with pytest.raises(ValueError):
        parameters.vector()[0] = 0.0  # read-only


@pytest.mark.parametrize("kind", [BrakeKind.HALF, BrakeKind.QUARTER])
def test_numeric_rows_are_the_symbolic_brake_equations(kind):
    """The Newton residual (`ModeProblem._residual`, numpy: collocation, rest, end and
    energy rows) equals `brake_equations` stacked (CasADi, what IPOPT solves) at random
    unknowns, energies, equilibria and parameters."""
    system = lsm_ocp.library.get("double-pendulum-a")
    problem = mode_problem(system, Mesh(intervals=4), kind)
    rng = np.random.default_rng(7)
    for _ in range(5):
        w = rng.normal(size=problem.n_unknowns)
        w[problem.duration_index()] = rng.uniform(0.5, 2.0)
        theta = system.param_vector() * rng.uniform(0.5, 1.5, system.n_params)
        parameters = NlpParameters(rng.normal(), rng.normal(), rng.normal(size=2), theta)
        numeric, _, _ = problem._residual(w, parameters, parameters.energy)
        symbolic = np.array(problem.residual(w, parameters.vector())).ravel()
        np.testing.assert_allclose(numeric, symbolic, rtol=0.0, atol=1e-14)


TARGETS = [
    ModeTarget(brake_point=(0.1, 0.2, 0.3), brake_point_mask=(True, False, True)),
    ModeTarget(mode=2, other_brake_point=(0.4, -0.2, 0.0), period=2.0),
    ModeTarget(through_equilibrium=True),
    ModeTarget(brake_point=(0.1, 0.2, 0.3), period=1.5, through_equilibrium=True, soft=True),
]


@pytest.mark.parametrize("target", TARGETS)
def test_target_residual_agrees_numerically_and_symbolically(target):
    rng = np.random.default_rng(7)
    values = target.values()
    symbols = [cs.MX.sym(name, N_DOF) for name in ("q0", "q1", "miss")]
    period, wanted = cs.MX.sym("T"), cs.MX.sym("wanted", values.size)
    q0_s, q1_s, miss_s = symbols
    symbolic = cs.Function(
        "residual",
        [q0_s, q1_s, period, miss_s, wanted],
        [target.residual(q0_s, q1_s, period, miss_s, wanted)],
    )
    for _ in range(5):
        q0, q1, miss = (rng.normal(size=N_DOF) for _ in range(3))
        T, goal = rng.uniform(0.5, 3.0), rng.normal(size=values.size)
        numeric = target.residual(q0, q1, T, miss, goal)
        assert isinstance(numeric, np.ndarray)
        np.testing.assert_allclose(
            numeric, np.array(symbolic(q0, q1, T, miss, goal)).ravel(), rtol=0, atol=1e-15
        )
        # by hand from the target's definition
        expected = [q0[i] for i, chosen in enumerate(target.brake_point_mask or ()) if chosen]
        expected += [
            q1[i] for i, chosen in enumerate(target.other_brake_point_mask or ()) if chosen
        ]
        expected += [T] if target.period is not None else []
        expected = np.r_[np.array(expected) - goal, miss if target.through_equilibrium else []]
        np.testing.assert_allclose(numeric, expected, rtol=0, atol=1e-15)
        # the report by label, against the target's own values
        report = target.residuals(q0, q1, T, miss)
        assert list(report) == target.labels()
        default = target.residual(q0, q1, T, miss)
        for label, value in zip(target.labels(), default, strict=False):
            if label != "|q - qbar|":
                assert report[label] == value
        if target.through_equilibrium:
            assert report["|q - qbar|"] == pytest.approx(np.linalg.norm(miss), rel=1e-15)


# -- the analytic linear mode of a linear system -------------------------------------------

M0 = np.array([[2.0, 0.3], [0.3, 1.0]])  # kg m^2
K0 = np.array([[3.0, -1.0], [-1.0, 2.0]])  # N m / rad, times the parameter k
QBAR = np.array([0.2, -0.1])  # rad
AMPLITUDE = 0.3  # rad, along the M-normalised mode shape


@pytest.fixture(scope="module")
def linear():
    """(system, params, state(t), period, energy) of the lowest linear mode of
    M0 qdd + k K0 (q - qbar) = 0: q = qbar + a cos(w t) v, p = -a w sin(w t) M0 v."""
    q, k = cs.SX.sym("q", 2), cs.SX.sym("k")
    dq = q - QBAR
    system = MechanicalSystem(
        q, cs.DM(M0), 0.5 * k * cs.mtimes([dq.T, cs.DM(K0), dq]), {"k": (k, 1.5)}, name="linear"
    )
    params = system.param_vector()
    eigenvalues, shapes = scipy.linalg.eigh(params[0] * K0, M0)
    omega, shape = np.sqrt(eigenvalues[0]), shapes[:, 0]
    energy = 0.5 * AMPLITUDE**2 * shape @ (params[0] * K0) @ shape

    def state(t):
        t = np.asarray(t, dtype=float)[:, None]
        q = QBAR + AMPLITUDE * np.cos(omega * t) * shape
        return q, -AMPLITUDE * omega * np.sin(omega * t) * (M0 @ shape)

    return system, params, state, 2 * np.pi / omega, energy


def _equations(system, params, layout, energy):
    variables = layout.symbols()
    given = None if layout.energy_unknown else energy
    equations = brake_equations(
        system, brake_collocation(system, layout), variables, cs.DM(QBAR), 0.0, params, given
    )
    return variables, equations


@pytest.mark.parametrize("degree", [2, 3])
@pytest.mark.parametrize("kind", list(BrakeKind))
def test_seed_of_the_linear_mode_satisfies_the_constraints_to_the_order(linear, kind, degree):
    """Sampled at the grid times, the exact motion leaves collocation residuals of order
    h^(d+1) (the interpolant's derivative errs as h^d, times h) and meets the boundary
    rows (rest, end, energy, two-phase continuity and miss) to rounding."""
    system, params, state, period, energy = linear
    defects = []
    for intervals in (4, 8, 16):
        layout = BrakeLayout(2, Mesh(intervals=intervals, degree=degree), kind)
        variables, equations = _equations(system, params, layout, energy)
        w = seed(layout, state, period, QBAR, energy if layout.energy_unknown else None)
        collocation = cs.vertcat(*[part for phase in equations.collocation for part in phase])
        boundary = [equations.rest, equations.end, equations.energy]
        if layout.phases == 2:
            boundary += [equations.continuity, equations.miss, equations.objective]
        values = cs.Function("g", [variables.vector], [collocation, *boundary])(w)
        defects.append(np.max(np.abs(np.array(values[0]))))
        for row in values[1:]:
            assert np.max(np.abs(np.array(row))) <= 1e-12
        assert layout.period(w) == pytest.approx(period, rel=1e-14)
        np.testing.assert_allclose(layout.q0(w), state([0.0])[0][0], atol=1e-15)
        np.testing.assert_allclose(layout.q1(w, QBAR), state([period / 2])[0][0], atol=1e-14)
    orders = np.log2(np.array(defects[:-1]) / np.array(defects[1:]))
    np.testing.assert_allclose(orders, degree + 1, atol=0.15)


def test_closest_approach_of_the_linear_mode_is_at_the_quarter_period(linear):
    _system, _params, state, period, _energy = linear
    t, distance = closest_approach(state, period, QBAR)
    assert t == pytest.approx(period / 4, abs=1e-8)
    assert distance <= 1e-8


@pytest.mark.parametrize("kind", ["half", "quarter"])
def test_solved_period_converges_to_the_analytic_one(linear, kind):
    """Gauss-Legendre collocation of degree d: the period errs as h^(2d); the brake
    points, fixed by the energy along the preserved mode shape, are exact."""
    system, params, state, period, energy = linear
    errors = []
    for intervals in (4, 8, 16):
        layout = BrakeLayout(2, Mesh(intervals=intervals, degree=2), kind)
        variables, equations = _equations(system, params, layout, energy)
        residual = cs.Function("g", [variables.vector], [equations.stacked()])
        w = np.array(cs.rootfinder("solve", "newton", residual)(seed(layout, state, period, QBAR)))
        w = w.ravel()
        assert np.max(np.abs(np.array(residual(w)))) <= 1e-12
        np.testing.assert_allclose(layout.q0(w), state([0.0])[0][0], atol=1e-13)
        np.testing.assert_allclose(layout.q1(w, QBAR), state([period / 2])[0][0], atol=1e-13)
        errors.append(abs(layout.period(w) - period))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    np.testing.assert_allclose(orders, 4.0, atol=0.15)


def test_decode_makes_the_mode_of_the_unknowns(linear):
    system, params, state, period, energy = linear
    layout = BrakeLayout(2, Mesh(), "through_equilibrium", energy_unknown=False)
    w = seed(layout, state, period, QBAR)
    q0, T = layout.q0(w), layout.period(w)
    mode = decode(
        layout,
        w,
        system=system,
        mode=1,
        energy=energy,
        equilibrium=QBAR,
        params=params,
        solver=SolverStats("seed", 0, 0.0, 0.0),
        verification=verify_orbit(system, q0, T, QBAR, params),
    )
    assert mode.kind == "through_equilibrium" and mode.energy == energy
    assert mode.period == pytest.approx(period, rel=1e-14)
    np.testing.assert_allclose(mode.q1, state([period / 2])[0][0], atol=1e-14)
    # the unknowns in the mode problem's layout, which holds the energy
    assert mode.layout == BrakeLayout(2, Mesh(), "through_equilibrium")
    assert mode.unknowns.size == layout.length + 1 and mode.unknowns[-1] == energy
    times = np.linspace(0.0, 1.3 * period, 29)
    q, p = mode.sample(times)
    exact_q, exact_p = state(times)
    np.testing.assert_allclose(q, exact_q, atol=1e-8)
    np.testing.assert_allclose(p, exact_p, atol=1e-8)
    assert mode.verification.closure_error <= 1e-8


@pytest.mark.parametrize("kind", [BrakeKind.HALF, BrakeKind.QUARTER])
def test_condensed_jacobian_is_the_symbolic_one(kind):
    """`CondensedJacobian.product` is A = [dg/dw, dg/dE] of the CasADi constraints, and
    `bordered` solves [A; border] y = right, at random unknowns and parameters."""
    system = lsm_ocp.library.get("double-pendulum-a")
    problem = mode_problem(system, Mesh(intervals=4), kind)
    rng = np.random.default_rng(3)
    w = rng.normal(size=problem.n_unknowns)
    w[problem.duration_index()] = 1.3
    parameters = NlpParameters(0.5, 0.1, rng.normal(size=2), system.param_vector())
    jacobian = problem.linearized(w, parameters)
    W, E = cs.MX.sym("w", w.size), cs.MX.sym("E")
    P = cs.vertcat(E, parameters.reference_potential, parameters.equilibrium, parameters.params)
    g = problem.residual(W, P)
    extended = cs.horzcat(cs.jacobian(g, W), cs.jacobian(g, E))
    A = np.array(cs.Function("A", [W, E], [extended])(w, parameters.energy))
    v, border, right = rng.normal(size=(3, w.size + 1))
    scale = np.max(np.abs(A))
    np.testing.assert_allclose(jacobian.product(v), A @ v, rtol=0, atol=1e-14 * scale)
    y = jacobian.bordered(right, border)
    np.testing.assert_allclose(np.r_[A @ y, border @ y], right, rtol=0, atol=1e-13 * scale)
