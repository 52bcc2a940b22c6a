"""Stability events from test functions (`continuation.watch`), against numbers from
outside the code: a Hill equation integrated along an exact Duffing orbit, lambdas from
the monodromy's own block (not from the multipliers' pairing), and the multipliers of
our own scipy integration on every step of a traced family."""

import math

import casadi as cs
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize

import lsm_ocp
from lsm_ocp import PointKind, trace_family
from lsm_ocp.orbit.stability import event_functions, monodromy, reduced_lambdas

# a Duffing oscillator q1 (omega 1, beta 1), a linear one q2 (omega 2.0721) and the
# cubic coupling EPS q1 q2^2: q2 = 0 is invariant, so family 1 is the Duffing orbit,
# and q2's transverse motion obeys the Hill equation y'' + (OMEGA2^2 + 2 EPS q1(t)) y = 0
OMEGA2, EPS = 2.0721, 0.15


def tongue_system():
    q = cs.SX.sym("q", 2)
    potential = (
        0.5 * q[0] ** 2 + 0.25 * q[0] ** 4 + 0.5 * OMEGA2**2 * q[1] ** 2 + EPS * q[0] * q[1] ** 2
    )
    return lsm_ocp.MechanicalSystem(q, cs.SX(np.eye(2)), potential, name="duffing-tongue")


def duffing_orbit(energy):
    """(amplitude, period) of q'' = -q - q^3 at `energy`, the period by quadrature."""
    amplitude = math.sqrt(-1 + math.sqrt(1 + 4 * energy))

    def integrand(phi):  # q = A sin(phi): smooth, the endpoint singularity removed
        return amplitude / math.sqrt(amplitude**2 + 0.5 * amplitude**4 * (1 + math.sin(phi) ** 2))

    return amplitude, 4 * scipy.integrate.quad(integrand, 0, math.pi / 2, epsabs=1e-14)[0]


def hill_trace(energy):
    """The trace of the Hill equation's monodromy over one Duffing period (DOP853): the
    transverse pair's mu + 1/mu, below -2 inside a period-doubling tongue."""
    amplitude, period = duffing_orbit(energy)

    def rhs(_, x):
        q, p, y1, v1, y2, v2 = x
        stiffness = OMEGA2**2 + 2 * EPS * q
        return [p, -q - q**3, v1, -stiffness * y1, v2, -stiffness * y2]

    start = [amplitude, 0.0, 1.0, 0.0, 0.0, 1.0]
    end = scipy.integrate.solve_ivp(
        rhs, (0, period), start, method="DOP853", rtol=1e-12, atol=1e-13
    ).y[:, -1]
    return end[2] + end[5]


def tongue_edges():
    """The energies (J) where the transverse pair enters and leaves -1 (brentq to 1e-12)."""
    edges = []
    for low, high in ((0.99, 0.9975), (0.9975, 1.003)):
        edges.append(scipy.optimize.brentq(lambda E: hill_trace(E) + 2, low, high, xtol=1e-12))
    return edges


@pytest.mark.parametrize("max_step", [0.5, 0.1])
def test_a_tongue_narrower_than_the_step_is_found_at_its_edges(max_step):
    """The coupled Duffing oscillator's period-doubling tongue is 5 mJ wide (|mu| up to
    1.0023) near 1 J, far narrower than the steps: both edges are found, at the
    independent Hill equation's -1 crossings to 1e-8 J, whatever the step; between
    them the transverse pair is off the circle (the Hill trace below -2)."""
    edges = tongue_edges()
    assert 4e-3 < edges[1] - edges[0] < 6e-3
    assert hill_trace(sum(edges) / 2) < -2
    family = trace_family(tongue_system(), 1, 1.5, max_step=max_step, progress=False)
    doublings = [p for p in family.special_points if p.kind is PointKind.PERIOD_DOUBLING]
    assert [p.data.get("unresolved", False) for p in doublings] == [False, False]
    np.testing.assert_allclose([p.energy for p in doublings], edges, atol=1e-8)
    assert [p.data["counts"] for p in doublings] == [[0, 1], [1, 0]]


def test_the_location_budget_counts_solves_per_step():
    """locate_budget is corrector solves per step, not seconds: in the tongue's step
    (both edges inside it) a budget below the first edge's solves leaves the second
    at its bracket, not located, on any machine; the first is where it is without."""
    options = lsm_ocp.ContinuationOptions(locate_budget=20)
    family = trace_family(tongue_system(), 1, 1.5, max_step=0.5, options=options, progress=False)
    first, second = (p for p in family.special_points if p.kind is PointKind.PERIOD_DOUBLING)
    assert first.data["solves"] > 20 and first.data["step"] == second.data["step"]
    assert second.data["method"] == "not located (the step's location budget is spent)"
    assert first.energy == pytest.approx(tongue_edges()[0], abs=1e-8)


def _lambdas_of_block(monodromy_matrix) -> np.ndarray:
    """2 x the eigenvalues of the top-left block of a reversible monodromy (Phi^-1 = R Phi
    R gives Phi + Phi^-1 = 2 diag(Phi_11, Phi_22)): each pair's lambda once."""
    n = monodromy_matrix.shape[0] // 2
    return 2 * np.linalg.eigvals(monodromy_matrix[:n, :n])


@pytest.mark.parametrize("seed", range(6))
def test_lambdas_are_the_monodromy_block_eigenvalues(seed):
    """For random brake-orbit monodromies R A^-1 R A (A symplectic, some with pairs off the
    circle and quadruplets), `reduced_lambdas` of the multipliers are the lambdas of the
    monodromy's block (the trivial one aside, here at a chosen value), and the test
    functions' signs are the parities of what the events change."""
    rng = np.random.default_rng(seed)
    n = 3
    symmetric = rng.normal(size=(2 * n, 2 * n))
    symmetric = 0.5 * (symmetric + symmetric.T)
    J = np.block([[np.zeros((n, n)), np.eye(n)], [-np.eye(n), np.zeros((n, n))]])
    transfer = scipy.linalg.expm(J @ symmetric * rng.uniform(0.3, 1.5))
    phi = monodromy(transfer)
    # treat the block's eigenvalue nearest 2 as the trivial pair, as a brake orbit's would
    # be: add a trivial pair (1, 1) to the multipliers and compare the rest
    lambdas = _lambdas_of_block(phi)
    multipliers = np.r_[1.0, 1.0, np.linalg.eigvals(phi)]
    ours = reduced_lambdas(multipliers)
    key = lambda z: (round(z.real, 6), round(abs(z.imag), 6))  # noqa: E731
    assert sorted(map(key, ours)) == sorted(map(key, lambdas))
    real = np.abs(lambdas.imag) < 1e-9
    values = event_functions(multipliers)
    assert np.sign(values.plus_one) == (-1) ** np.count_nonzero(real & (lambdas.real < 2))
    assert np.sign(values.minus_one) == (-1) ** np.count_nonzero(real & (lambdas.real < -2))
    assert np.sign(values.collision) == (-1) ** (np.count_nonzero(~real) // 2)


def test_the_family_figure_marks_its_special_points(tmp_path):
    """The README's main job's figure (generator and backbone) marks the double
    pendulum's branch point at 7.758 J on both panels, at the family's own curve."""
    import matplotlib

    matplotlib.use("Agg")
    from lsm_ocp.viz.plot import family_figure

    family = trace_family(
        lsm_ocp.library.get("double-pendulum-s1"), 1, 8.5, max_step=0.5, progress=False
    )
    [branch_point] = family.branch_points
    figure = family_figure(family)
    generator, backbone = figure.axes
    marks = [line for line in backbone.lines if line.get_marker() == "o"]
    assert [line.get_xdata()[0] for line in marks] == [pytest.approx(branch_point)]
    frequency = np.interp(branch_point, family.energies, 1.0 / family.periods)
    assert marks[0].get_ydata()[0] == pytest.approx(frequency, rel=1e-4)
    assert len([line for line in generator.lines if line.get_marker() == "o"]) == 2
    assert "branch point" in [text.get_text() for text in backbone.get_legend().get_texts()]


def own_monodromy(system, q0, period) -> np.ndarray:
    """(2n, 2n) monodromy of a brake orbit from rest at q0, by scipy's DOP853 on the
    variational equations (numpy only)."""
    params, n = system.param_vector(), system.n

    def rhs(_, y):
        x, flow = y[: 2 * n], y[2 * n :].reshape(2 * n, 2 * n)
        jacobian = np.array(system.f_jacobian(x, params))
        return np.r_[np.array(system.f(x, params)).ravel(), (jacobian @ flow).ravel()]

    start = np.r_[q0, np.zeros(n), np.eye(2 * n).ravel()]
    end = scipy.integrate.solve_ivp(
        rhs, (0.0, period), start, method="DOP853", rtol=1e-12, atol=1e-12
    ).y[:, -1]
    return end[2 * n :].reshape(2 * n, 2 * n)


def own_off_circle(system, mode) -> int:
    """How many multipliers lie off the unit circle, from the lambdas of our own
    monodromy's block (the trivial lambda, the one nearest 2, left out): a real lambda
    outside [-2, 2] is one, a complex one is one (its quadruplet has two outside)."""
    lambdas = _lambdas_of_block(own_monodromy(system, mode.q0, mode.period))
    lambdas = np.delete(lambdas, np.argmin(np.abs(lambdas - 2)))
    real = np.abs(lambdas.imag) < 1e-7
    return int(np.count_nonzero(real & (np.abs(lambdas.real) > 2 + 1e-9)) + np.sum(~real))


STABILITY_KINDS = (
    PointKind.STABILITY_CHANGE,
    PointKind.PERIOD_DOUBLING,
    PointKind.KREIN_COLLISION,
    PointKind.BRANCH_POINT,
    PointKind.FOLD,  # where E turns, a pair passes +1: the fold's own
)


def unexplained_steps(family) -> list:
    """[(E_i, E_i+1)] of every step across which our own monodromies disagree in the
    count of multipliers off the circle while the family reports no stability event,
    branch point or fold inside it (any kind: a count can change by several at once)."""
    counts = [own_off_circle(family.system, mode) for mode in family.modes]
    missing = []
    for i in range(len(counts) - 1):
        if counts[i] == counts[i + 1]:
            continue
        low, high = sorted((family.modes[i].energy, family.modes[i + 1].energy))
        inside = [
            p
            for p in family.special_points
            if p.kind in STABILITY_KINDS
            and (p.data.get("step") == [i, i + 1] or low - 1e-6 <= p.energy <= high + 1e-6)
        ]
        if not inside:
            missing.append((low, high))
    return missing


def test_every_change_of_stability_between_modes_is_reported():
    """pendulum-5-paper family 2 to 2.5 J at max_step 0.5 (Krein bubbles narrower than the
    steps, a branch point, the pair's return): wherever our own monodromies of two
    consecutive modes disagree in stability, an event is reported in that step."""
    family = trace_family(
        lsm_ocp.library.get("pendulum-5-paper"), 2, 2.5, max_step=0.5, progress=False
    )
    assert unexplained_steps(family) == []


def test_a_krein_bubble_narrower_than_the_step_is_found_at_its_edges(traced):
    """pendulum-5-paper family 2 at max_step 0.5 has two Krein bubbles, at 0.0097-0.0113 J
    and at 0.4142-0.4148 J (0.5 mJ wide, |mu| - 1 below 1e-3, inside one step of 0.09 J):
    all four collisions are reported, and our own monodromies see the count off the
    circle change across each, 2e-6 J either side of it."""
    family = traced("pendulum-5-paper", 2, 0.6, max_step=0.5)
    collisions = [p for p in family.special_points if p.kind is PointKind.KREIN_COLLISION]
    energies = [p.energy for p in collisions]
    assert len(energies) == 4 and not any(p.data.get("unresolved") for p in collisions)
    assert 0.009 < energies[0] < energies[1] < 0.012 and 0.414 < energies[2] < energies[3] < 0.415
    assert collisions[2].data["step"] == collisions[3].data["step"]  # both inside one step
    for energy in energies:
        below, above = (family.mode_at(energy + side * 2e-6) for side in (-1, 1))
        assert own_off_circle(family.system, below) != own_off_circle(family.system, above)


@pytest.mark.slow
def test_events_after_folds_are_reported_and_folds_located(traced):
    """pendulum-5 family 1 to 46 J at max_step 1 turns twice in energy, the last steps
    under arclength: every change of stability between consecutive modes, before and
    after the folds, is reported in its step (our own monodromies), and each fold is
    where the traced energies turn."""
    family = traced("pendulum-5", 1, 46.0, max_step=1.0)  # shared with test_continuation
    assert len(family.folds) == 2
    assert unexplained_steps(family) == []
    energies = family.energies
    for fold in family.folds:
        nearest = int(np.argmin(np.abs(energies - fold)))
        window = energies[max(nearest - 2, 0) : nearest + 3]
        assert fold >= window.max() - 1e-9 or fold <= window.min() + 1e-9


def test_a_resonant_family_is_warned_of_and_starts_off_the_circle_without_an_event():
    """Henon-Heiles (two equal linear frequencies, a 1:1 resonance): trace_family warns
    as solve_mode does, and family 1, unstable from the linear limit on (our own
    monodromies), reports no stability event (|mu| once crossed a threshold there)."""
    q = cs.SX.sym("q", 2)
    potential = 0.5 * (q[0] ** 2 + q[1] ** 2) + q[0] ** 2 * q[1] - q[1] ** 3 / 3
    system = lsm_ocp.MechanicalSystem(q, cs.SX(np.eye(2)), potential, name="henon-heiles")
    with pytest.warns(UserWarning, match="mode 1 is resonant"):
        family = trace_family(system, 1, 0.05, progress=False)
    assert family.all_verified
    # (the first mode, at 5e-5 J, has lambda - 2 = 1e-10, below our own resolution)
    assert all(own_off_circle(system, mode) == 1 for mode in family.modes[1::4])
    assert [p.kind for p in family.special_points] == []
