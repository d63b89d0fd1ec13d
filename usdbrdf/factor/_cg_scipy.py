"""The scipy backend of :func:`usdbrdf.factor.solve.solve`: ``scipy.sparse.linalg.cg`` on compiled sample passes.

K X = Aᵀ(Ŵ(A X)) + Reg X is applied matrix-free, one compiled pass over the N samples per iteration
(:func:`usdbrdf.factor._kernels.normal_data_product`; below :data:`~usdbrdf.factor._kernels.COMPILE_MIN_SAMPLES`
samples scipy's A·X and Aᵀ·Y, which then cost less than compiling), unless K is known to be sparse: where
:meth:`~usdbrdf.factor.system.LogSystem.normal_matrix_bound` is at most :data:`ASSEMBLE_MAX_NNZ`, K is
assembled once by cells (:meth:`~usdbrdf.factor.system.LogSystem.normal_matrix`) and each iteration is one
product with it. On a MERL-size input (1.1 M valid samples) at 64², pgp's K has 0.28 M non-zeros: a product
costs 1.3 ms against 37–39 ms for a compiled pass (``benchmarks/bench_kernels.py``). pqp's has 12 M, nearly every p cell paired with
every q cell, and its bound (about 60 M) keeps it matrix-free.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse.linalg as spla

from ._kernels import compiled, normal_data_product, transpose_product
from .precondition import Preconditioner
from .system import LogSystem

__all__ = ["cg_scipy", "ASSEMBLE_MAX_NNZ"]

#: K is assembled when the bound on its non-zeros is at most this (about 35 ms a product at the bound).
ASSEMBLE_MAX_NNZ = 4_000_000


def cg_scipy(system: LogSystem, pre: Preconditioner, rtol: float, maxiter: int, progress):
    """CG on vec(X) (unknowns·C) with K X = Aᵀ(Ŵ(A X)) + Reg X; returns (X, iterations, converged, residual, timings)."""
    t0 = time.perf_counter()
    a = system.design_matrix()
    at = a.T  # CSC view of the same arrays: Aᵀ·Y scatters into a small, cache-resident output
    sw = system.sw[:, None]
    reg = system.regularizer
    n, c = system.n_unknowns, system.num_channels
    shape = (n, c)

    assembled = system.normal_matrix_bound() <= ASSEMBLE_MAX_NNZ
    fast = compiled(system.num_samples)  # the compiled sample passes, for K·X and the right-hand side
    if assembled:
        k = system.normal_matrix()

        def kx(v):
            return (k @ v.reshape(shape)).reshape(-1)
    elif fast:
        def kx(v):
            x = v.reshape(shape)
            out = normal_data_product(system.idx, system.w, system.sw, x, n)
            out += reg @ x
            return out.reshape(-1)
    else:
        def kx(v):
            x = v.reshape(shape)
            y = a @ x
            y *= sw
            out = at @ y
            out += reg @ x
            return out.reshape(-1)

    def mx(v):
        return pre.apply(v.reshape(shape)).reshape(-1)

    # LinearOperator.__new__ builds a matvec subclass; the checker only sees the base __init__(dtype, shape)
    op = spla.LinearOperator((n * c, n * c), matvec=kx, dtype=np.float64)  # pyright: ignore[reportCallIssue]
    mop = spla.LinearOperator((n * c, n * c), matvec=mx, dtype=np.float64)  # pyright: ignore[reportCallIssue]
    if fast:
        rhs = transpose_product(system.idx, system.w, sw * system.b, n).reshape(-1)
    else:
        rhs = (at @ (sw * system.b)).reshape(-1)
    bnorm = float(np.linalg.norm(rhs))
    t1 = time.perf_counter()
    count = [0]

    def callback(xk):
        count[0] += 1
        if progress is not None:
            progress(count[0])

    if bnorm == 0.0:
        return np.zeros(shape), 0, True, 0.0, {"setup": t1 - t0, "iterate": 0.0, "assembled": assembled}
    x, info = spla.cg(op, rhs, rtol=rtol, atol=0.0, maxiter=maxiter, M=mop, callback=callback)
    t2 = time.perf_counter()
    residual = float(np.linalg.norm(rhs - kx(x))) / bnorm
    return x.reshape(shape), count[0], info == 0, residual, {"setup": t1 - t0, "iterate": t2 - t1,
                                                             "assembled": assembled}
