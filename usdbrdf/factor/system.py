"""The log-space linear system of homomorphic factorization.

Model and equations
-------------------
With f ≈ scale · Π_terms T_term(π_term(wi, wo)) and x = ln T (the texel
logarithms of all factor textures stacked into one unknown vector, texture
by texture, each texture's texels in the flat order j·R + i of
:func:`usdbrdf.geometry.bilinear_taps`), every valid sample s gives one
equation per channel c::

    Σ_terms Σ_{k=1..4} w_{s,k} x[offset(texture) + index_{s,k}]  =  b_{s,c} = ln f_c(s)

with the four GL_LINEAR taps (index, weight) of the term's coordinates. (The
logarithms are interpolated bilinearly here; the shader interpolates linear
values — see :mod:`usdbrdf.factor.model`.) All channels share the matrix A
(N × unknowns, 4 non-zeros per term and row); the right-hand sides form
B (N × C) and the unknowns X (unknowns × C), solved together.

Objective, and how λ is scaled
------------------------------
::

    E(X) = Σ_s ŵ_s ‖a_s X − b_s‖²  +  λ Σ_textures R² ‖L X_t‖²  +  ε ‖X‖²

* ŵ_s = w_s / Σ w: sample weights normalised to sum to one, so the data term
  is the weighted *mean* squared log error. Its size does not depend on the
  number of samples; neither does λ's meaning.
* L is the 5-point graph Laplacian of an R×R texture with Neumann borders
  (a border texel has only its in-texture neighbours), so constants are in
  its null space. With texel spacing h = 1/R the continuous Laplacian is
  L/h², and h² Σ (L x / h²)² = R² ‖L x‖² is the Riemann sum of
  ∫∫_[0,1]² (Δ ln T)² ds dt. λ therefore weighs the integrated squared
  Laplacian of each log factor over its unit texture square against the mean
  squared log error, the same at every resolution and sample count. (A lobe
  of log-amplitude a and width σ in texture units costs ≈ a²/σ² of
  smoothness against ≈ a²σ² of data error, so λ ≈ σ⁴ is where it starts
  to blur. Measured on GGX at 64² (cos_nrmse, separable masking): α = 0.3
  gives 0.010 / 0.015 / 0.080 at λ = 1e-8 / 1e-7 / 1e-6, α = 0.1 gives
  0.12 / 0.29 / 0.63; the default of :func:`usdbrdf.factor.factorize` is 1e-8.)
  The term also fills texels that no sample touches (the corners outside a
  parabolic map's disk), smoothly continuing the fitted values.
* ε is a tiny ridge, ``ridge`` × the mean diagonal of the data term
  (without the cross terms of a texture used twice). The
  data term and the Laplacian both vanish on the *gauge* directions —
  adding c_t to ln T_t for every factor texture t with Σ_t m_t c_t = 0
  (m_t = how many terms use t) changes nothing — so ε alone makes the
  matrix non-singular; the solver also deflates those directions
  (:mod:`.precondition`) and :mod:`.gauge` fixes them afterwards.

Normal equations: (Aᵀ Ŵ A + λ R² LᵀL ⊕ … + ε I) X = Aᵀ Ŵ B.

Value policy
------------
* Invalid samples (``valid`` False) and samples with weight 0 are dropped.
* Per channel c, the *robust maximum* is the 99.9th percentile of its
  values over the kept samples (one noisy spike must not set it; the
  plain maximum is used if that percentile is not positive). Every value
  ≤ floor_c = ``floor`` × robust max (with the default ``floor``, at most
  :data:`MEDIAN_FLOOR` × the median positive value) — negative noise (kept as measured,
  see :data:`usdbrdf.samples.NEGATIVE_POLICY`), zeros and tiny positives —
  is raised to floor_c before the logarithm, so ln 0 never reaches the
  solver and the fit spans at most 1/``floor`` of dynamic range per channel.
  The median cap matters for sharp materials sampled densely near the
  peak (MERL cells of an ABC chrome or plastic): there the 99.9th percentile
  is the highlight and 1e-4 of it lies above the whole diffuse part, which the
  floor would flatten (held-out log_rmse 0.34 against 0.047 on gray-plastic
  at pqp 32², ``usdbrdf bench --suite abc-merl``). On noisy data with negative
  entries (RGL vinyls) lower floors are much worse, so the floor is not simply
  lowered.
* A channel with no positive value at all is *dead*: its right-hand side is
  0 (factors 1) and :mod:`.gauge` gives it scale 0, so it evaluates to 0.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import scipy.sparse as sp

from .. import geometry as _g
from ..errors import InputError
from ._kernels import grouped_outer_sums, worker_count
from .layouts import Layout
from .projections import get_projection

__all__ = [
    "LogSystem",
    "LogTargets",
    "log_targets",
    "build_system",
    "laplacian",
    "term_gram",
    "term_cross_gram",
    "DEFAULT_FLOOR",
    "DEFAULT_RIDGE",
    "ROBUST_QUANTILE",
    "MEDIAN_FLOOR",
]

#: Values below this fraction of the channel's robust maximum are raised to it before the log.
DEFAULT_FLOOR = 1e-4
#: The floor never exceeds this fraction of the channel's median positive value.
MEDIAN_FLOOR = 1e-2
#: ε relative to the mean diagonal of the data term.
DEFAULT_RIDGE = 1e-10
#: Quantile of a channel's values that serves as its robust maximum.
ROBUST_QUANTILE = 0.999


@dataclass
class LogTargets:
    """Right-hand sides b = ln max(f, floor) and what the value policy did.

    Attributes:
        b: (N, C) log targets of the kept samples (0 in dead channels).
        floor: (C,) the floor of each channel in 1/sr (0 for dead channels).
        dead: (C,) True for channels without a single positive value.
        floored: (C,) number of samples raised to the floor per channel.
    """

    b: np.ndarray
    floor: np.ndarray
    dead: np.ndarray
    floored: np.ndarray


def log_targets(values: np.ndarray, floor: float = DEFAULT_FLOOR) -> LogTargets:
    """Apply the value policy of the module docstring to (N, C) values of kept samples."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2:
        raise InputError(f"values must be (N, C), got {values.shape}")
    if not (0.0 < floor < 1.0):
        raise InputError(f"floor must lie in (0, 1), got {floor!r}")
    n, c = values.shape
    planes = np.zeros((c, n))  # b by channel: contiguous planes, transposed once at the end
    floors = np.zeros(c)
    dead = np.zeros(c, dtype=bool)
    floored = np.zeros(c, dtype=np.int64)
    for ch, v in enumerate(np.ascontiguousarray(values.T)):
        vmax = float(v.max()) if n else 0.0
        if not vmax > 0.0:
            dead[ch] = True
            continue
        all_positive = bool(v.min() > 0.0)
        # one partition for both order statistics where the median is of all the values
        median, robust = (float(q) for q in np.quantile(v, [0.5, ROBUST_QUANTILE])) if all_positive else (
            float("nan"), float(np.quantile(v, ROBUST_QUANTILE)))
        if not robust > 0.0:
            robust = vmax
        # Never above a fraction of the typical value: a sharp lobe sampled densely
        # (MERL's √θ_h cells) puts the robust maximum 1e6 above the diffuse part.
        floors[ch] = floor * robust
        if floor == DEFAULT_FLOOR:  # an explicit floor is taken literally
            if not all_positive:
                median = float(np.median(v[v > 0.0]))
            floors[ch] = min(floors[ch], MEDIAN_FLOOR * median)
        floored[ch] = int(np.count_nonzero(v <= floors[ch]))
        np.log(np.maximum(v, floors[ch]), out=planes[ch])
    b = np.ascontiguousarray(planes.T)
    return LogTargets(b=b, floor=floors, dead=dead, floored=floored)


def laplacian(resolution: int) -> sp.csr_matrix:
    """5-point graph Laplacian (degree − adjacency) of an R×R grid, Neumann borders, (R², R²) CSR.

    Index j·R + i (row j along t, column i along s). Symmetric, positive
    semi-definite, constants in its null space.
    """
    r = int(resolution)
    off = -np.ones(r - 1)
    deg = np.full(r, 2.0)
    deg[0] = deg[-1] = 1.0
    path = sp.diags([off, deg, off], [-1, 0, 1], format="csr")  # pyright: ignore[reportArgumentType]  (offsets=0)
    eye = sp.identity(r, format="csr")
    # scipy's untyped code reads as csr_array; from these *_matrix inputs it is a csr_matrix
    return cast(sp.csr_matrix, (sp.kron(eye, path) + sp.kron(path, eye)).tocsr())


@dataclass
class LogSystem:
    """Everything the solvers need, as plain arrays (see the module docstring).

    Attributes:
        layout: the layout whose multiplicative terms the unknowns belong to.
        idx: (N, T) int32 global unknown index of every tap (T = 4 × terms),
            term by term in layout order, the 4 taps of a term together.
        w: (N, T) float64 bilinear tap weights.
        sw: (N,) normalised sample weights (sum 1).
        b: (N, C) log targets.
        offsets: texture name → (first unknown, resolution).
        n_unknowns: total number of unknowns.
        regularizer: (unknowns × unknowns) CSR, λ R² LᵀL per texture + ε I.
        gauge: (unknowns, k) orthonormal basis of the gauge directions.
        support: (unknowns,) True for texels some sample touches with weight > 0.
        grams: texture name → Σ_{terms k of the texture} A_kᵀ Ŵ A_k, texture-local
            (R², R²) CSR: the data part of each texture's diagonal block without
            the cross terms between its own lookups (:func:`term_gram`).
        cells: per multiplicative term, (its lookups' cells ascending, each sample's index among them)
            (:func:`_cell_groups`): what :meth:`normal_matrix` groups the samples by.
        targets: the :class:`LogTargets` (floors, dead channels).
        smoothness, ridge: λ and the absolute ε.
    """

    layout: Layout
    idx: np.ndarray
    w: np.ndarray
    sw: np.ndarray
    b: np.ndarray
    offsets: dict
    n_unknowns: int
    regularizer: sp.csr_matrix
    gauge: np.ndarray
    support: np.ndarray
    grams: dict
    cells: list
    targets: LogTargets
    smoothness: float
    ridge: float
    info: dict = field(default_factory=dict)

    @property
    def num_samples(self) -> int:
        return int(self.idx.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.b.shape[1])

    def term_columns(self) -> list[tuple[str, slice]]:
        """(texture name, slice of the T tap columns) for each multiplicative term, in order."""
        return [(t.texture, slice(4 * k, 4 * k + 4)) for k, t in enumerate(self.layout.terms)]

    def normal_matrix_bound(self) -> int:
        """An upper bound on the non-zeros of K = Aᵀ Ŵ A + Reg, from how many texels each term's taps touch:
        a term couples a texel with its 3×3 neighbours in its own lookups and with every texel another term
        touches. Cheap (from the terms' cells), so the solver can decide whether to assemble K."""
        touched = np.array([np.unique(_cell_taps(cells, self.offsets[tex][1])).size
                            for (cells, _), (tex, _) in zip(self.cells, self.term_columns())], dtype=np.int64)
        return int(9 * touched.sum() + touched.sum() ** 2 - (touched ** 2).sum() + self.regularizer.nnz)

    def normal_matrix(self) -> sp.csr_matrix:
        """K = Aᵀ Ŵ A + Reg assembled (unknowns × unknowns, CSR): one product K X per CG iteration instead of
        two passes over the samples, worth it where K is sparse (:meth:`normal_matrix_bound`).

        Summed by cells, not by samples: each texture's diagonal block is its :attr:`grams` entry, and each
        pair of terms adds :func:`term_cross_gram` and its transpose. Each block of texture pairs is summed
        on its own (:func:`_summed_block`) and the blocks are laid out so that CSR needs no sort."""
        textures = [spec.name for spec in self.layout.factor_textures]
        parts: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {
            (a, b): [] for a in textures for b in textures}
        for name in textures:
            start, r = self.offsets[name]
            g = self.grams[name].tocoo()
            reg = self.regularizer[start:start + r * r, start:start + r * r].tocoo()
            parts[name, name] += [(g.row, g.col, g.data), (reg.row, reg.col, reg.data)]
        names = [tex for tex, _ in self.term_columns()]
        pairs = [(a, b) for a in range(len(names)) for b in range(a + 1, len(names))]
        with ThreadPoolExecutor(max_workers=worker_count()) as pool:  # the pairs are independent
            for (a, b), block in zip(pairs, pool.map(lambda ab: self.term_pair_gram(*ab), pairs)):
                parts[names[a], names[b]].append((block.row, block.col, block.data))
                parts[names[b], names[a]].append((block.col, block.row, block.data))  # its transpose
            summed = dict(zip(parts, pool.map(
                lambda key: _summed_block(parts[key], self.offsets[key[0]][1] ** 2, self.offsets[key[1]][1] ** 2),
                parts)))
        # Block columns left to right, each block sorted by (row, column): every row's columns then arrive in
        # ascending order, so the COO → CSR conversion finds the result canonical and sorts nothing.
        rows, cols, vals = [], [], []
        for b in textures:
            for a in textures:
                r, c, v = summed[a, b]
                rows.append(r + self.offsets[a][0])
                cols.append(c + self.offsets[b][0])
                vals.append(v)
        n = self.n_unknowns
        k = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        return cast(sp.csr_matrix, k.tocsr())

    def term_pair_gram(self, a: int, b: int) -> sp.coo_matrix:
        """A_aᵀ Ŵ A_b of multiplicative terms a and b, texture-local (R_a² × R_b², COO with duplicates):
        :func:`term_cross_gram` on the system's cells and weights."""
        (tex_a, ca), (tex_b, cb) = self.term_columns()[a], self.term_columns()[b]
        return term_cross_gram(self.cells[a], self.w, ca.start, self.cells[b], self.w, cb.start, self.sw,
                               self.offsets[tex_a][1], self.offsets[tex_b][1])

    def design_matrix(self) -> sp.csr_matrix:
        """A as scipy CSR (N × unknowns) sharing ``idx``/``w`` memory (duplicates allowed, unsorted)."""
        n, t = self.idx.shape
        indptr = np.arange(0, n * t + 1, t, dtype=np.int64 if n * t > 2**31 - 1 else np.int32)
        return sp.csr_matrix((self.w.reshape(-1), self.idx.reshape(-1), indptr),
                             shape=(n, self.n_unknowns), copy=False)


def _cell_groups(idx: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(cells ascending, index of each lookup's cell among them) of texture-local taps ``idx`` (N, 4) of an
    R×R texture.

    A cell is first tap · 4 + (i1 − i0) · 2 + (j1 − j0): the four taps of a lookup are (j0,i0), (j0,i1),
    (j1,i0), (j1,i1) with i1 − i0 and j1 − j0 in {0, 1} (0 where the border clamps), so the cell identifies
    them (:func:`_cell_taps`); there are at most 4R² cells."""
    r = int(resolution)
    it = np.asarray(idx)
    key = it[:, 0].astype(np.intp)
    key <<= 2
    key |= (it[:, 1] - it[:, 0]) << 1
    key |= (it[:, 2] - it[:, 0]) // r
    return _group(key, 4 * r * r)


def _cell_taps(cells: np.ndarray, resolution: int) -> np.ndarray:
    """(4, M) texture-local taps of cells of :func:`_cell_groups`, in tap order."""
    r = int(resolution)
    c0 = cells >> 2
    di, dj = (cells >> 1) & 1, (cells & 1) * r
    return np.stack([c0, c0 + di, c0 + dj, c0 + di + dj])


#: Key spaces up to this size are grouped by a dense bincount; larger ones by a sort.
_DENSE_GROUP_MAX = 1 << 24


def _group(keys: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(distinct keys ascending, index of each key among them) of integer ``keys`` in [0, size)."""
    if size > _DENSE_GROUP_MAX:
        return np.unique(keys, return_inverse=True)
    uniq = np.flatnonzero(np.bincount(keys, minlength=size))
    lookup = np.empty(size, dtype=np.int64)
    lookup[uniq] = np.arange(uniq.size)
    return uniq, lookup[keys]


def _spread(sums: np.ndarray, taps_a: np.ndarray, taps_b: np.ndarray, shape: tuple[int, int]) -> sp.coo_matrix:
    """COO (with duplicates) of the per-cell sums (M, 16), column 4k + l at texel pair (taps_a[k], taps_b[l])."""
    rows = np.repeat(taps_a, 4, axis=0)  # (16, M): tap k of a for l = 0..3
    cols = np.tile(taps_b, (4, 1))
    return sp.coo_matrix((sums.T.ravel(), (rows.ravel(), cols.ravel())), shape=shape)


def _summed_block(parts: list, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(row, column, value) of the entries ``parts`` (a list of COO triples, duplicates allowed) of a
    ``rows`` × ``cols`` block, duplicates summed, exact zeros dropped, sorted by (row, column), int64.

    Rows and columns are first renumbered among those that occur, and the block is summed by one bincount
    over that compact grid where the grid has at most four cells per entry (pgp's p × g blocks: 66 × 4,096
    cells for 1.2 M entries); otherwise (a texture's own sparse block) by a sort."""
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    row = np.concatenate([np.asarray(p[0], dtype=np.int64) for p in parts])
    col = np.concatenate([np.asarray(p[1], dtype=np.int64) for p in parts])
    val = np.concatenate([np.asarray(p[2], dtype=np.float64) for p in parts])
    ur, ir = _group(row, rows)
    uc, ic = _group(col, cols)
    if ur.size * uc.size <= min(_DENSE_GROUP_MAX, 4 * val.size):
        dense = np.bincount(ir * uc.size + ic, val, minlength=ur.size * uc.size)
        keys = np.flatnonzero(dense)
        return ur[keys // uc.size], uc[keys % uc.size], dense[keys]
    block = sp.coo_matrix((val, (row, col)), shape=(rows, cols)).tocsr()  # sums and sorts
    block.eliminate_zeros()
    coo = block.tocoo()
    return coo.row.astype(np.int64), coo.col.astype(np.int64), coo.data


def term_gram(idx: np.ndarray, w: np.ndarray, sw: np.ndarray, resolution: int) -> sp.csr_matrix:
    """A_kᵀ Ŵ A_k of one term, (R², R²) CSR, from its taps ``idx`` (N, 4) (texture-local) and ``w`` (N, 4).

    A lookup is identified by its cell (:func:`_cell_groups`), so the sixteen
    products Σ ŵ w_k w_l are summed per cell in one pass over the samples,
    and only then spread onto the texel pairs of each cell (16 entries a
    cell): the sparse assembly touches cells, not samples.
    """
    return _cell_gram(_cell_groups(idx, resolution), w, 0, sw, resolution)


def _cell_gram(groups: tuple[np.ndarray, np.ndarray], w: np.ndarray, col: int, sw: np.ndarray,
               resolution: int) -> sp.csr_matrix:
    """:func:`term_gram` from the lookups' cells (:func:`_cell_groups`) and weights ``w[:, col:col + 4]``."""
    r = int(resolution)
    cells, inverse = groups
    sums = grouped_outer_sums(inverse, cells.size, w, col, w, col, sw)
    upper, lower = np.triu_indices(4, 1)
    sums[:, 4 * lower + upper] = sums[:, 4 * upper + lower]  # exactly symmetric, not only up to rounding
    taps = _cell_taps(cells, r)
    gram = cast(sp.csr_matrix, _spread(sums, taps, taps, (r * r, r * r)).tocsr())  # csr_array to the checker
    gram.eliminate_zeros()  # cells whose samples all put zero weight on a tap
    return gram


def term_cross_gram(groups_a: tuple[np.ndarray, np.ndarray], w_a: np.ndarray, col_a: int,
                    groups_b: tuple[np.ndarray, np.ndarray], w_b: np.ndarray, col_b: int, sw: np.ndarray,
                    resolution_a: int, resolution_b: int) -> sp.coo_matrix:
    """A_aᵀ Ŵ A_b of two terms, (R_a², R_b²) COO with duplicates, from their lookups' cells
    (:func:`_cell_groups`) and tap weights ``w_a[:, col_a:col_a + 4]``, ``w_b[:, col_b:col_b + 4]``.

    As :func:`term_gram`: the samples are grouped by their pair of cells, the sixteen products
    Σ ŵ w_a,k w_b,l are summed per pair, then spread onto the texel pairs. Cheap where the two terms' lookups
    pair few cells (pgp's θ-only p with its g); where they pair nearly every cell with every other (pqp's p
    and q) the pairs approach the sample count.
    """
    (ua, ia), (ub, ib) = groups_a, groups_b
    uniq, inverse = _group(ia * ub.size + ib, ua.size * ub.size)
    sums = grouped_outer_sums(inverse, uniq.size, w_a, col_a, w_b, col_b, sw)
    return _spread(sums, _cell_taps(ua[uniq // ub.size], resolution_a), _cell_taps(ub[uniq % ub.size], resolution_b),
                   (resolution_a ** 2, resolution_b ** 2))


def _gauge_basis(layout: Layout, offsets: dict, n_unknowns: int) -> np.ndarray:
    """Orthonormal basis of {Σ_t c_t 1_t : Σ_t m_t c_t = 0} over the factor textures."""
    tex = layout.factor_textures
    m = np.array([layout.multiplicity(t.name) for t in tex], dtype=np.float64)
    if len(tex) < 2:
        return np.zeros((n_unknowns, 0))
    # coefficient vectors c ⊥ m: the last len(tex)-1 left singular vectors of m
    u, _, _ = np.linalg.svd(m[:, None], full_matrices=True)
    coeffs = u[:, 1:]  # (T, T-1)
    g = np.zeros((n_unknowns, coeffs.shape[1]))
    for k, spec in enumerate(tex):
        start, r = offsets[spec.name]
        g[start:start + r * r] = coeffs[k]
    q, _ = np.linalg.qr(g)
    return q


def build_system(
    wi: np.ndarray,
    wo: np.ndarray,
    values: np.ndarray,
    weights: np.ndarray,
    layout: Layout,
    smoothness: float,
    floor: float = DEFAULT_FLOOR,
    ridge: float = DEFAULT_RIDGE,
) -> LogSystem:
    """The system of the kept samples (wi, wo (N, 3), values (N, C), weights (N,)) for ``layout``.

    The caller has already dropped invalid samples; samples of weight 0 are
    dropped here. See the module docstring for the equations and policies.
    """
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if not (np.isfinite(smoothness) and smoothness > 0):
        raise InputError(f"smoothness must be a finite number > 0, got {smoothness!r}")
    if not (np.isfinite(ridge) and ridge > 0):
        raise InputError(f"ridge must be a finite number > 0, got {ridge!r}")
    keep = weights > 0
    if not np.all(keep):
        wi, wo, values, weights = wi[keep], wo[keep], np.asarray(values)[keep], weights[keep]
    n = wi.shape[0]
    if n == 0:
        raise InputError("no valid samples with positive weight to factorize")
    offsets: dict[str, tuple[int, int]] = {}
    start = 0
    for spec in layout.factor_textures:
        offsets[spec.name] = (start, spec.resolution)
        start += spec.resolution ** 2
    n_unknowns = start

    terms = layout.terms
    idx = np.empty((n, 4 * len(terms)), dtype=np.int32)
    w = np.empty((n, 4 * len(terms)), dtype=np.float64)
    sw = weights / weights.sum()

    def project(name: str) -> np.ndarray:
        return np.asarray(get_projection(name)(wi, wo), dtype=np.float64)

    def fill(k: int) -> tuple[tuple[np.ndarray, np.ndarray], sp.csr_matrix]:
        """Term k's taps into its columns of idx and w; its cells and Gram."""
        term = terms[k]
        off, r = offsets[term.texture]
        cols = slice(4 * k, 4 * k + 4)
        _g.bilinear_taps(projected[term.projection].result(), r, out=(idx[:, cols], w[:, cols]))
        groups = _cell_groups(idx[:, cols], r)  # texture-local taps, before the offset
        if off:
            for j in range(4):  # tap by tap: a 2D in-place add on these columns would loop 4 at a time
                idx[:, 4 * k + j] += off
        return groups, _cell_gram(groups, w, 4 * k, sw, r)

    # The terms are independent, and numpy and the compiled sums release the interpreter: one thread per
    # CPU. Every projection is queued before any term that waits for one, so no term blocks a free worker.
    with ThreadPoolExecutor(max_workers=worker_count()) as pool:
        projected = {name: pool.submit(project, name) for name in dict.fromkeys(t.projection for t in terms)}
        targets_job = pool.submit(log_targets, values, floor)
        filled = [pool.submit(fill, k) for k in range(len(terms))]
        targets = targets_job.result()
        grams: dict[str, sp.csr_matrix] = {}
        cells = []
        for term, job in zip(terms, filled):
            groups, g = job.result()
            cells.append(groups)
            grams[term.texture] = g if term.texture not in grams else grams[term.texture] + g
        del projected
    data_diag = np.concatenate([grams[spec.name].diagonal() for spec in layout.factor_textures])
    support = data_diag > 0
    mean_diag = float(data_diag.mean())
    eps = ridge * mean_diag

    blocks = []
    for spec in layout.factor_textures:
        lap = laplacian(spec.resolution)
        blocks.append((smoothness * spec.resolution ** 2) * (lap.T @ lap))
    reg = (sp.block_diag(blocks, format="csr") + eps * sp.identity(n_unknowns, format="csr")).tocsr()
    reg.sum_duplicates()
    reg.sort_indices()

    return LogSystem(
        layout=layout,
        idx=idx,
        w=w,
        sw=sw,
        b=targets.b,
        offsets=offsets,
        n_unknowns=n_unknowns,
        regularizer=reg,
        gauge=_gauge_basis(layout, offsets, n_unknowns),
        support=support,
        grams=grams,
        cells=cells,
        targets=targets,
        smoothness=float(smoothness),
        ridge=float(eps),
        info={"mean_data_diagonal": mean_diag},
    )
