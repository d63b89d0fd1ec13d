"""Compiled sample passes of the scipy backend (numba): K X without two sparse products.

The data part of K X is Aᵀ(Ŵ(A X)). scipy applies it as two CSR passes over
the samples (A·X, then Aᵀ·Y), each reading every tap's index and weight. The
kernel here makes one pass: per sample, the lookup y = Σ_taps w X[idx], then
Aᵀ's scatter of ŵ y back onto the same taps while they are in cache. The
samples are split into contiguous chunks, one per thread (numba releases the
GIL), each scattering into its own output; the outputs are summed in chunk
order, so a result depends on the thread count only by rounding.

Measured by ``benchmarks/bench_kernels.py`` (``bench_fit.py``'s MERL-size input, 1,096,216 valid
samples, 3 channels, medians of 7, BLAS held to one thread as in the fit): pqp 64², scipy's pair of
products 0.117 s, this kernel 0.062 s on one thread and 0.033 s on two.

The per-cell sums of the Gram matrices (:func:`grouped_outer_sums`) are a second kernel: one pass over the
samples instead of sixteen bincounts.

Compiled on first use in a process (1.0–1.5 s with numba's import), without an on-disk cache:
nothing is written beside the package. Inputs below :data:`COMPILE_MIN_SAMPLES` samples (what
``convert`` fits on) never import numba: numpy's bincounts and scipy's products serve them.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["normal_data_product", "transpose_product", "grouped_outer_sums", "compiled", "worker_count", "quiet_blas", "COMPILE_MIN_SAMPLES"]

#: Sample count from which the passes run compiled (:func:`compiled`): the K·X kernel then saves about
#: 0.15 µs a sample and iteration, so about 25 iterations repay the 1.0–1.5 s of numba from here on.
COMPILE_MIN_SAMPLES = 400_000

_compiled = None
_pool: ThreadPoolExecutor | None = None
_lock = threading.Lock()  # one set of kernels and one pool, whichever threads ask first


def quiet_blas():
    """A context in which BLAS runs on the calling thread (``threadpoolctl``): for code that runs its own
    threads. OpenBLAS's workers spin for a while after each call (CG's vector dot products wake them), and
    on a 2-CPU machine they took the CPUs of the compiled sample passes: on a MERL-size pqp solve the K·X
    pass cost 68 ms inside CG against 38 ms alone, and the iterations 1.24 s against 0.81 s with BLAS on
    one thread."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def worker_count() -> int:
    """Threads a sample pass uses: the CPUs this process may run on, at most 8."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    return max(1, min(8, cpus))


def _kernels():
    """(three-channel K X kernel, any-channel K X kernel, grouped outer sums, Aᵀ Y scatter), compiled on first use. The
    three-channel one keeps the lookup in scalars (registers); an array there costs about four times as much."""
    global _compiled
    with _lock:
        if _compiled is None:
            _compiled = _compile()
        return _compiled


def _compile():
    """The kernels of :func:`_kernels` (numba compiles each on its first call)."""
    import numba

    jit = numba.njit(nogil=True, boundscheck=False, cache=False)

    @jit
    def rgb(idx, w, sw, x, out, lo, hi):  # pragma: no cover - compiled
        taps = idx.shape[1]
        for s in range(lo, hi):
            y0 = 0.0
            y1 = 0.0
            y2 = 0.0
            for k in range(taps):
                j = idx[s, k]
                wk = w[s, k]
                y0 += wk * x[j, 0]
                y1 += wk * x[j, 1]
                y2 += wk * x[j, 2]
            a = sw[s]
            y0 *= a
            y1 *= a
            y2 *= a
            for k in range(taps):
                j = idx[s, k]
                wk = w[s, k]
                out[j, 0] += wk * y0
                out[j, 1] += wk * y1
                out[j, 2] += wk * y2

    @jit
    def any_channels(idx, w, sw, x, out, lo, hi):  # pragma: no cover - compiled
        taps = idx.shape[1]
        channels = x.shape[1]
        y = np.empty(channels)
        for s in range(lo, hi):
            y[:] = 0.0
            for k in range(taps):
                j = idx[s, k]
                wk = w[s, k]
                for c in range(channels):
                    y[c] += wk * x[j, c]
            a = sw[s]
            for c in range(channels):
                y[c] *= a
            for k in range(taps):
                j = idx[s, k]
                wk = w[s, k]
                for c in range(channels):
                    out[j, c] += wk * y[c]

    @jit
    def scatter(idx, w, y, out, lo, hi):  # pragma: no cover - compiled
        taps = idx.shape[1]
        channels = y.shape[1]
        for s in range(lo, hi):
            for k in range(taps):
                j = idx[s, k]
                wk = w[s, k]
                for c in range(channels):
                    out[j, c] += wk * y[s, c]

    @jit
    def outer_sums(inverse, wa, col_a, wb, col_b, sw, out):  # pragma: no cover - compiled
        for s in range(inverse.shape[0]):
            g = inverse[s]
            a = sw[s]
            for k in range(4):
                ak = wa[s, col_a + k] * a
                for l in range(4):
                    out[g, 4 * k + l] += ak * wb[s, col_b + l]

    return rgb, any_channels, outer_sums, scatter


def compiled(samples: int) -> bool:
    """Whether a pass over ``samples`` samples should run compiled: at least :data:`COMPILE_MIN_SAMPLES`.
    Below, numpy's and scipy's passes cost less than importing numba and compiling (1.0–1.5 s a process)."""
    return int(samples) >= COMPILE_MIN_SAMPLES


def grouped_outer_sums(inverse: np.ndarray, groups: int, wa: np.ndarray, col_a: int, wb: np.ndarray, col_b: int,
                       sw: np.ndarray) -> np.ndarray:
    """(groups, 16): Σ over the samples s of each group of sw_s · a_s ⊗ b_s, column 4k + l, with
    a_s = wa[s, col_a:col_a + 4] and b_s = wb[s, col_b:col_b + 4], summed in sample order (the sums of
    :func:`usdbrdf.factor.system.term_gram` and its cross terms): one compiled pass where :func:`compiled`
    says so, else sixteen bincounts."""
    inverse = np.asarray(inverse, dtype=np.int64)
    sw = np.ascontiguousarray(sw, dtype=np.float64)
    if compiled(inverse.shape[0]):
        out = np.zeros((groups, 16))
        _kernels()[2](inverse, np.ascontiguousarray(wa, dtype=np.float64), int(col_a),
                      np.ascontiguousarray(wb, dtype=np.float64), int(col_b), sw, out)
        return out
    a = np.ascontiguousarray(np.asarray(wa, dtype=np.float64)[:, col_a:col_a + 4].T) * sw
    b = np.ascontiguousarray(np.asarray(wb, dtype=np.float64)[:, col_b:col_b + 4].T)
    out = np.empty((groups, 16))
    for k in range(4):
        for l in range(4):
            out[:, 4 * k + l] = np.bincount(inverse, a[k] * b[l], minlength=groups)
    return out


def normal_data_product(idx: np.ndarray, w: np.ndarray, sw: np.ndarray, x: np.ndarray, n_unknowns: int,
                        workers: int | None = None) -> np.ndarray:
    """Aᵀ Ŵ A X for taps ``idx`` (N, T) int32, weights ``w`` (N, T), sample weights ``sw`` (N,), X (unknowns, C),
    on ``workers`` threads (default :func:`worker_count`; fewer on small inputs)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    rgb, any_channels, _, _ = _kernels()
    kernel = rgb if x.shape[1] == 3 else any_channels
    return _in_chunks(lambda out, lo, hi: kernel(idx, w, sw, x, out, lo, hi), idx.shape[0], (n_unknowns, x.shape[1]),
                      workers)


def transpose_product(idx: np.ndarray, w: np.ndarray, y: np.ndarray, n_unknowns: int,
                      workers: int | None = None) -> np.ndarray:
    """Aᵀ Y (unknowns, C) for taps ``idx`` (N, T) int32, weights ``w`` (N, T) and per-sample values Y (N, C):
    the right-hand side Aᵀ Ŵ B of the normal equations in one pass (scipy's CSC product takes 4× as long)."""
    y = np.ascontiguousarray(y, dtype=np.float64)
    scatter = _kernels()[3]
    return _in_chunks(lambda out, lo, hi: scatter(idx, w, y, out, lo, hi), idx.shape[0], (n_unknowns, y.shape[1]),
                      workers)


def _in_chunks(run, n: int, shape: tuple[int, int], workers: int | None) -> np.ndarray:
    """Σ over contiguous chunks of the N samples of ``run(out, lo, hi)``, each chunk on its own thread and
    into its own zeroed ``shape`` output, summed in chunk order."""
    global _pool
    workers = min(worker_count() if workers is None else max(1, int(workers)), max(1, n // 50_000))
    bounds = np.linspace(0, n, workers + 1).astype(np.int64)
    outs = [np.zeros(shape) for _ in range(workers)]
    if workers == 1:
        run(outs[0], 0, n)
        return outs[0]
    with _lock:
        if _pool is None or _pool._max_workers < workers:  # noqa: SLF001 - the pool's own size
            _pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="usdbrdf-kernel")
        pool = _pool
    jobs = [pool.submit(run, outs[i], int(bounds[i]), int(bounds[i + 1])) for i in range(workers)]
    for job in jobs:
        job.result()
    total = outs[0]
    for o in outs[1:]:
        total += o
    return total
