"""Fast repeated calls of CasADi Functions from numpy, and the integrator they use.

A normal call converts every argument to a DM and every result back (about 50-300 us);
through `Function.buffer()` the Function reads and writes numpy memory directly (a few
us). `BufferedFunction` wraps that for Functions called many times with fixed shapes:
in the verification's sampling, the collocation's Newton iterations and shooting.
"""

from __future__ import annotations

import functools

import casadi as cs
import numpy as np
from threadpoolctl import ThreadpoolController

__all__ = ["BufferedFunction", "adams_flow", "blas_single_threaded", "buffered", "mapped"]


@functools.cache
def _blas() -> ThreadpoolController:
    return ThreadpoolController()


def blas_single_threaded():
    """A context in which BLAS runs on one thread. lsm_ocp's linear algebra is many small
    blocks (the condensation inverts N blocks of d nx x d nx per Jacobian), for which
    several BLAS threads only add synchronisation, and much of it when the cores are
    busy (benchmarks/README.md has the measurement)."""
    return _blas().limit(limits=1, user_api="blas")


def _densified(function: cs.Function) -> cs.Function:
    """The same Function with dense outputs (buffers hold dense column-major arrays)."""
    inputs = [
        cs.MX.sym(function.name_in(i), function.sparsity_in(i)) for i in range(function.n_in())
    ]
    outputs = [cs.densify(out) for out in function.call(inputs)]
    return cs.Function(function.name(), inputs, outputs, function.name_in(), function.name_out())


class BufferedFunction:
    """Call `function` on numpy arrays through CasADi's buffer interface.

    Inputs are copied into preallocated column-major buffers; outputs are returned as
    fresh numpy arrays of the Function's output shapes (a vector for a column output).
    """

    def __init__(self, function: cs.Function):
        if not all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
            function = _densified(function)
        self.function = function
        self._buffer, self._trigger = function.buffer()
        self._inputs = [np.zeros(function.numel_in(i)) for i in range(function.n_in())]
        self._outputs = [np.zeros(function.numel_out(i)) for i in range(function.n_out())]
        self._shapes = [function.size_out(i) for i in range(function.n_out())]
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(array))

    def __call__(self, *arguments, **named):
        """Positional inputs in order, or inputs by name (the others are zero)."""
        if named:
            for buffer in self._inputs:
                buffer[:] = 0.0
            pairs = [(self._inputs[self.function.index_in(k)], v) for k, v in named.items()]
        else:
            pairs = zip(self._inputs, arguments, strict=True)
        for buffer, argument in pairs:
            buffer[:] = np.ravel(argument, order="F")
        self._trigger()
        results = [
            out.reshape(shape, order="F").copy() if shape[1] > 1 else out.copy()
            for out, shape in zip(self._outputs, self._shapes, strict=True)
        ]
        return results[0] if len(results) == 1 else results


def buffered(system, name: str, function: cs.Function) -> BufferedFunction:
    """A `BufferedFunction` of `function`, built once per system."""
    return system.cached(__name__, ("buffered", name), lambda: BufferedFunction(function))


def mapped(function, params, *columns) -> np.ndarray:
    """A model Function of (arrays..., params) evaluated at every column of `columns`
    (each (size, K): the K samples) in one CasADi call, the parameters (n_params,)
    shared: its output as (out, K)."""
    columns = [np.atleast_2d(np.asarray(c, dtype=float)) for c in columns]
    count = columns[0].shape[1]
    if count == 0:  # CasADi maps at least once
        return np.zeros((function.numel_out(0), 0))
    return np.array(function.map(count)(*columns, params)).reshape(-1, count)


def variational_flow(system, tol: float) -> BufferedFunction:
    """CVODES (Adams) for y = (x, vec(Phi)), Phi' = df/dx Phi: the state and its full
    (2n, 2n) sensitivity over a duration (a parameter, before the system's), built once
    per system and tolerance (monodromy matrices, multiple-shooting Jacobians)."""

    def build():
        _, theta = system.symbols
        nx = 2 * system.n
        x, Phi, duration = cs.SX.sym("x", nx), cs.SX.sym("Phi", nx, nx), cs.SX.sym("T")
        rhs = cs.vertcat(system.f(x, theta), cs.vec(cs.mtimes(system.f_jacobian(x, theta), Phi)))
        return adams_flow("variational", cs.vertcat(x, cs.vec(Phi)), rhs, duration, theta, tol)

    return system.cached(__name__, ("variational_flow", tol), build)


def adams_flow(
    name, state, rhs, duration, parameters, rtol, atol=None, outputs=(1.0,), max_steps=500000
):
    """Buffered CVODES (variable-order Adams, functional iteration: no Jacobian) for
    state' = duration * rhs on the scaled time [0, 1], reporting the state at `outputs`
    (scaled times); its parameter vector is (duration, parameters); atol defaults to rtol."""
    integrator = cs.integrator(
        name,
        "cvodes",
        {"x": state, "p": cs.vertcat(duration, parameters), "ode": duration * rhs},
        0.0,
        list(outputs),
        {
            "abstol": rtol if atol is None else atol,
            "reltol": rtol,
            "linear_multistep_method": "adams",
            "nonlinear_solver_iteration": "functional",
            "max_num_steps": max_steps,
        },
    )
    return BufferedFunction(integrator)
