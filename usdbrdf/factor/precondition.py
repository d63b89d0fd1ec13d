"""Block-Jacobi preconditioning of the normal equations, factored once.

The normal matrix K = Aᵀ Ŵ A + Reg (:mod:`.system`) is ill-conditioned
(≈ 1e6): texels that no sample touches are held only by the smoothness
term, whose low-frequency modes are weak. Plain or diagonal (Jacobi)
preconditioned CG needs hundreds to a thousand iterations (DESIGN.md §7).
Inverting, exactly, each factor texture's own diagonal block of K removes
the ill-conditioning *within* a texture — the unobserved corners, the
smoothness coupling — and leaves CG only the coupling *between* textures,
which is well conditioned: a few tens of iterations.

Kinds (``kind``):

``"block"`` (default)
    Per texture t: B_t = Σ_{terms k of t} A_kᵀ Ŵ A_k + Reg_tt. Each A_kᵀŴA_k
    couples a texel only with its 8 neighbours (all four taps of a lookup lie
    in one 2×2 cell), so B_t is a sparse 9-point matrix plus the 13-point
    LᵀL: assembled cell by cell (:func:`usdbrdf.factor.system.term_gram`), factored by sparse
    LU in tens of milliseconds (the Gram matrices come with the system).
``"block-cross"``
    B_t = A_tᵀ Ŵ A_t + Reg_tt with A_t = Σ_{terms of t} A_k: also the cross
    terms between a texture's own lookups (p(wo)–p(wi) for ``pqp``,
    :meth:`~usdbrdf.factor.system.LogSystem.term_pair_gram`). Exact texture block. On data that pair
    directions in a structured way (a MERL grid at φ_h = 0) it saves a third
    of the iterations; on data spread over all pairs (random, or isotropic
    data rotated about the normal) the cross block is nearly dense, its LU
    costs seconds, and it saves almost nothing — hence not the default.
``"jacobi"``
    The diagonal of the ``"block"`` matrices (for comparison).
``"none"``
    Identity: plain CG (for comparison).

Gauge deflation: the gauge directions G (:mod:`.system`) are eigenvectors of
K with eigenvalue ε, but each block alone determines its texture's constant
well, so M⁻¹K would have eigenvalues ≈ ε/(data) that stall CG. The applied
preconditioner is P M⁻¹ P with the orthogonal projector P = I − G Gᵀ: CG
then works in the complement of the gauge space (where the right-hand side
lies, since Aᵀ Ŵ B ⊥ G), and the solution has no gauge component. Measured
on GGX fits, iterations to rtol 1e-8 without → with deflation: 1.1M MERL-grid
samples at φ_h = 0, 48 → 31 ("block") and 28 → 20 ("block-cross"); 300k
random pairs, 33 → 23 and 32 → 21.

Factorisation: scipy's SuperLU in symmetric mode (minimum-degree ordering
of AᵀA + A, diagonal pivots), which suits these SPD blocks. Measured on the
4096² p block of a 200k-sample pqp fit at 64²: factor 0.04 s, a 3-channel
solve 1.9 ms, fill 0.40M (COLAMD: 0.06 s, 2.8 ms, 0.59M; a dense Cholesky
of a 4096² block takes ≈ 0.5 s to factor and ≈ 40 ms to apply).

One :class:`Preconditioner` serves both solver backends (the JAX backend
calls :meth:`Preconditioner.apply` through ``jax.pure_callback``).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError
from .system import LogSystem

__all__ = ["Preconditioner", "PRECONDITIONERS"]

PRECONDITIONERS = ("block", "block-cross", "jacobi", "none")


class Preconditioner:
    """P M⁻¹ P for a :class:`~usdbrdf.factor.system.LogSystem` (see the module docstring)."""

    def __init__(self, system: LogSystem, kind: str = "block"):
        if kind not in PRECONDITIONERS:
            raise InputError(f"preconditioner must be one of {PRECONDITIONERS}, got {kind!r}")
        t0 = time.perf_counter()
        self.kind = kind
        self.n_unknowns = system.n_unknowns
        self.gauge = system.gauge if kind != "none" else np.zeros((system.n_unknowns, 0))
        self._slices: list[slice] = []
        self._lu: list = []
        self._inv_diag: np.ndarray | None = None
        self.block_nnz: list[int] = []
        if kind != "none":
            blocks = self._blocks(system, cross=(kind == "block-cross"))
            if kind == "jacobi":
                self._inv_diag = np.concatenate([1.0 / np.asarray(b.diagonal(), dtype=np.float64) for _, b in blocks])
            else:
                for sl, b in blocks:
                    self._slices.append(sl)
                    self.block_nnz.append(int(b.nnz))
                    self._lu.append(spla.splu(b.tocsc(), permc_spec="MMD_AT_PLUS_A",
                                              diag_pivot_thresh=0.0, options={"SymmetricMode": True}))
        self.setup_seconds = time.perf_counter() - t0

    @staticmethod
    def _blocks(system: LogSystem, cross: bool) -> list[tuple[slice, sp.csr_matrix]]:
        reg = system.regularizer
        out = []
        for spec in system.layout.factor_textures:
            start, r = system.offsets[spec.name]
            sl = slice(start, start + r * r)
            gram = system.grams[spec.name]
            if cross:  # and the cross terms between the texture's own lookups, both ways
                own = [k for k, (name, _) in enumerate(system.term_columns()) if name == spec.name]
                for i, a in enumerate(own):
                    for b in own[i + 1:]:
                        c = system.term_pair_gram(a, b).tocsr()
                        gram = gram + c + c.T
            out.append((sl, (gram + reg[sl, sl]).tocsr()))
        return out

    def _project(self, r: np.ndarray) -> np.ndarray:
        if self.gauge.shape[1] == 0:
            return r
        return r - self.gauge @ (self.gauge.T @ r)

    def apply(self, r: np.ndarray) -> np.ndarray:
        """z = P M⁻¹ P r for r of shape (unknowns,) or (unknowns, C)."""
        r = np.asarray(r, dtype=np.float64)
        if self.kind == "none":
            return r.copy()
        r = self._project(r)
        if self._inv_diag is not None:
            z = r * (self._inv_diag if r.ndim == 1 else self._inv_diag[:, None])
        else:
            z = np.empty_like(r)
            for sl, lu in zip(self._slices, self._lu):
                z[sl] = lu.solve(np.ascontiguousarray(r[sl]))
        return self._project(z)
