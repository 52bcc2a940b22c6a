import casadi as cs
import numpy as np
import pytest

from lsm_ocp.numerics.collocation import Collocation, Mesh, grid_tau, interpolate


@pytest.mark.parametrize("scheme", ["legendre", "radau"])
def test_interpolation_is_exact_for_polynomials_of_the_degree(scheme):
    mesh = Mesh(intervals=3, degree=4, scheme=scheme)
    tau = grid_tau(mesh)
    # a polynomial of degree 4 in the local time of every interval is reproduced exactly
    values = np.vstack([tau**4 - 2 * tau**3 + tau, np.cos(0 * tau)])
    rng = np.random.default_rng(0)
    probe = rng.uniform(0, 1, 50)
    expected = np.column_stack([probe**4 - 2 * probe**3 + probe, np.ones_like(probe)])
    np.testing.assert_allclose(interpolate(mesh, values, probe), expected, atol=1e-13)


def test_exponential_decay_converges_at_the_order_of_the_scheme():
    """xdot = -x on [0, 1]: the knot values of Gauss-Legendre collocation err as h^(2d)."""
    x, xdot, params = cs.SX.sym("x"), cs.SX.sym("xdot"), cs.SX.sym("p", 0)
    dynamics = cs.Function("decay", [x, xdot, params], [xdot + x])
    errors = []
    for intervals in (2, 4, 8):
        mesh = Mesh(intervals=intervals, degree=2)
        collocation = Collocation(dynamics, mesh)
        X = cs.MX.sym("X", 1, collocation.size)
        defects, continuity = collocation.constraints(X, 1.0, cs.MX(0, 1))
        g = cs.vertcat(defects, continuity, X[0, 0] - 1.0)
        solver = cs.rootfinder("solve", "newton", cs.Function("g", [cs.vec(X)], [g]))
        solution = np.array(solver(np.ones(collocation.size))).ravel()
        errors.append(abs(solution[-1] - np.exp(-1.0)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    np.testing.assert_allclose(orders, 4.0, atol=0.3)


def test_mesh_validation():
    with pytest.raises(ValueError, match="intervals"):
        Mesh(intervals=0)
    with pytest.raises(ValueError, match="scheme"):
        Mesh(scheme="chebyshev")


def test_blas_runs_on_one_thread_inside_the_small_block_context():
    """Regression (a loaded 2-core machine): two OpenBLAS threads made the condensation's
    10 inversions of 144 x 144 blocks take 1065 ms instead of 24 ms; lsm_ocp's linear
    algebra runs inside `blas_single_threaded`, where every BLAS library has one thread."""
    from threadpoolctl import threadpool_info

    from lsm_ocp.numerics.calls import blas_single_threaded

    with blas_single_threaded():
        blas = [pool for pool in threadpool_info() if pool["user_api"] == "blas"]
        assert blas, "numpy's BLAS is not seen by threadpoolctl"
        assert all(pool["num_threads"] == 1 for pool in blas)
