"""Numerical kernels without mechanics: collocation on [0, 1], fast CasADi calls and
integrators, shooting."""
