"""Solve the log-space normal equations by preconditioned conjugate gradients.

    K X = Aᵀ Ŵ B,   K = Aᵀ Ŵ A + λ R² LᵀL ⊕ … + ε I      (:mod:`.system`)

K is symmetric positive definite and shared by all channels. CG runs on the
stacked system vec(X) (all channels at once, one step length per
iteration), which is plain CG on K ⊗ I_C: every matrix product then serves
all channels, and the iteration count is that of the slowest channel. It
stops when ‖B' − K X‖_F ≤ ``rtol`` · ‖B'‖_F (B' = Aᵀ Ŵ B). The default
:data:`DEFAULT_RTOL` = 1e-6 is where the texels have converged to about the step
of the half-float EXRs they are written to (2^-11 ≈ 4.9e-4 relative):
``benchmarks/bench_rtol.py`` on a MERL-size table and three measured files, pqp
and pgp at 64², finds max |Δ ln T| against a 1e-11 solve of 2.4e-5 to 5.5e-4 (1.8e-3
on cc_ibiza_sunset's pqp) and cos_nrmse equal to four digits in all eight fits,
with 15 instead of 22 iterations on the MERL-size pqp; at 1e-5 one fit (pgp on
retro-gray-tape) still sits on a plateau 1.6 away in ln T, and at 1e-8 the textures
agree to 1e-6 but take 30–50 % more iterations.

Why normal equations and CG: A has millions of rows and only 4 non-zeros per
term and row; K·X is computed matrix-free as Aᵀ(Ŵ(A X)) + Reg X in one pass
over the samples, formed only where it is sparse (it would be nearly dense for data that
pair all directions: forming it costs 144 products per sample, and a dense
Cholesky of the 8192² K of ``pqp`` at 64² alone takes longer than the whole CG
solve). LSQR needs many more iterations (DESIGN.md §7); the block-Jacobi
preconditioner of :mod:`.precondition` makes CG converge in 20–30 iterations
on dense data (more on sparse scattered data, where larger regions are held
by the smoothness term alone).

Backends (one interface, the same algorithm, the same preconditioner):

* ``"scipy"`` — ``scipy.sparse.linalg.cg``; K·X in one compiled pass over
  the samples (numba, :mod:`usdbrdf.factor._kernels`: the lookup and its
  transpose together, split over the CPUs), or one product with K where K
  is sparse enough to assemble (:mod:`usdbrdf.factor._cg_scipy`). The
  fastest on a CPU.
* ``"jax"`` — float64 JAX, one jit-compiled function per problem shape
  (all arrays are arguments, nothing is closed over, so XLA does not
  constant-fold them): A·X as gathers on a (taps, N) layout, Aᵀ·Y by
  ``segment_sum``, the loop a ``lax.while_loop`` with the
  preconditioner applied through ``jax.pure_callback``. On an accelerator
  the sample passes are fast; on a CPU XLA's scatter is several times
  slower than scipy's CSR product.
* ``"auto"`` — ``"jax"`` when JAX's default backend is an accelerator, else
  ``"scipy"``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import InputError
from ._kernels import quiet_blas
from .precondition import Preconditioner
from .system import LogSystem

__all__ = ["SolveResult", "solve", "normal_matvec", "BACKENDS", "DEFAULT_RTOL", "DEFAULT_MAXITER", "resolve_backend",
           "check_backend"]

BACKENDS = ("auto", "jax", "scipy")
#: CG's relative residual at which the solve stops (the module docstring says why 1e-6).
DEFAULT_RTOL = 1e-6
DEFAULT_MAXITER = 2000


@dataclass
class SolveResult:
    """X (unknowns, C) and how the solve went.

    ``residual`` is the true relative residual ‖B' − K X‖_F / ‖B'‖_F, recomputed
    by the backend with one more product after the loop (not the recursively
    updated one); ``converged`` whether the loop met ``rtol`` within
    ``maxiter``; ``timings`` seconds per stage; ``assembled`` whether K was
    assembled once (scipy backend, :mod:`usdbrdf.factor._cg_scipy`) rather than applied matrix-free.
    """

    x: np.ndarray
    iterations: int
    residual: float
    converged: bool
    backend: str
    preconditioner: str
    rtol: float
    timings: dict = field(default_factory=dict)
    assembled: bool = False


def _accelerator_installed() -> bool:
    """Whether JAX could have a non-CPU backend here: an accelerator plugin is installed (the ``jax_plugins``
    entry points or namespace package of the CUDA/ROCm plugins, ``libtpu``) or ``JAX_PLATFORMS`` names one."""
    import os
    from importlib import metadata, util

    platforms = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms and platforms != "cpu":
        return True
    if util.find_spec("jax_plugins") is not None or util.find_spec("libtpu") is not None:
        return True
    return any(True for _ in metadata.entry_points(group="jax_plugins"))


def check_backend(backend: str, flag: str = "backend") -> None:
    """InputError naming ``flag`` unless ``backend`` is one of :data:`BACKENDS` (the CLI checks before any work)."""
    if backend not in BACKENDS:
        raise InputError(f"{flag}: expected one of {', '.join(BACKENDS)}, got {backend!r}")


def resolve_backend(backend: str) -> str:
    """"jax" or "scipy" for a requested backend name: "auto" is "jax" where JAX has an accelerator."""
    check_backend(backend)
    if backend != "auto":
        return backend
    if not _accelerator_installed():  # CPU-only JAX: scipy, without importing JAX (3 s cold) to ask it
        return "scipy"
    try:
        import jax

        return "jax" if jax.default_backend() != "cpu" else "scipy"
    except Exception:  # pragma: no cover - jax is a dependency, but never let "auto" fail
        return "scipy"


def normal_matvec(system: LogSystem, x: np.ndarray) -> np.ndarray:
    """K X in numpy/scipy (reference for tests and residual checks)."""
    a = system.design_matrix()
    return a.T @ (system.sw[:, None] * (a @ x)) + system.regularizer @ x


def solve(
    system: LogSystem,
    backend: str = "auto",
    *,
    rtol: float = DEFAULT_RTOL,
    maxiter: int = DEFAULT_MAXITER,
    preconditioner: str | Preconditioner = "block",
    progress: Callable[[int], None] | None = None,
) -> SolveResult:
    """Solve the system's normal equations (see the module docstring).

    ``preconditioner`` is a kind name (:data:`usdbrdf.factor.precondition.PRECONDITIONERS`)
    or a ready :class:`~usdbrdf.factor.precondition.Preconditioner` of this
    system. ``progress(iteration)`` is called after each iteration by the
    scipy backend and once at the end by the JAX backend.
    """
    name = resolve_backend(backend)
    if not (0.0 < rtol < 1.0):
        raise InputError(f"rtol must lie in (0, 1), got {rtol!r}")
    if int(maxiter) < 1:
        raise InputError(f"maxiter must be >= 1, got {maxiter!r}")
    t0 = time.perf_counter()
    pre = preconditioner if isinstance(preconditioner, Preconditioner) else Preconditioner(system, preconditioner)
    t_pre = time.perf_counter() - t0
    if name == "scipy":
        from ._cg_scipy import cg_scipy as run
    else:
        from ._cg_jax import cg_jax as run
    with quiet_blas():  # the scipy backend's sample passes run on threads of their own
        x, iterations, converged, residual, timings = run(system, pre, float(rtol), int(maxiter), progress)
    assembled = bool(timings.pop("assembled", False))
    timings = {"precondition": t_pre, **timings}
    return SolveResult(x=np.asarray(x), iterations=int(iterations), residual=float(residual), converged=bool(converged),
                       backend=name, preconditioner=pre.kind, rtol=float(rtol), timings=timings, assembled=assembled)
