"""The residual table lobe: M(θ_h, θ_d, |φ_d|) beside the factors, stored as one square atlas texture.

What the 2D factors cannot hold — a colour-shifting film's look depends on (θ_h, θ_d, φ_d) jointly —
a small 3D table of what the factored model F misses can: the ``+t`` layouts (``d+pgep+t``,
``d+pgp+t``, ``pgp+t``, :mod:`usdbrdf.factor.layouts`) render

    f(wi, wo) = max(0, (F(wi, wo) + ε) · M(u, v, w) − ε),
    u = sqrt(θ_h / (π/2)),  v = θ_d / (π/2),  w = |φ_d| / π,

with u spaced like ``theta_hd`` and w without the reciprocity fold (measurements are not reciprocal,
see ``theta_h_abs_phi_d`` in :mod:`usdbrdf.factor.projections`). M is the ratio of the measurement to
the factors, each offset by ε (:data:`TABLE_OFFSET` × the median of the measurement over the cells,
per material): a ratio, not a difference, so that where the factors overshoot (by 44× at one rim pixel
of cc_ibiza_sunset) the result is not a small difference of two large numbers, which a float32 shader
computes to 1.6·10⁻³ where the CPU computes it in float64; and it rendered better (probe FLIP with
the same cells: cc_ibiza_sunset 0.102 → 0.096, vch_golden_yellow 0.046 → 0.043, retro-gray-tape
0.178 → 0.158). ε stands in the term's additive scale; M is stored as it is (storage scale 1).

**Cells and atlas.** Two table projections (:data:`TABLES`): ``rusinkiewicz_table``, (n_u, n_v, n_w)
= (56, 14, 16) cells in one 112² texture (layouts ``…+t``), and ``rusinkiewicz_table_w``, (32, 16, 32)
in 128² (``…+tw``: finer in φ_d, for retro-reflection). Slice k along w is the tile of n_u × n_v
texels at column k mod ``columns``, row k div ``columns`` (u along s, v along t). A lookup is
trilinear with clamping at the border cells' centres: two GL_LINEAR fetches inside two tiles (the
coordinates are clamped to texel centres inside the tile, so no fetch reads a neighbouring tile),
mixed along w — :func:`table_lookup` here, ``usdbrdf_table`` in the GLSL, the same arithmetic.

**Filling it** (:func:`ratio_table`): the reference evaluation (the measurement's evaluator; a scattered
file's IDW interpolant, the one the verifier renders) and the factored model, each averaged over each
cell (:data:`SUPERSAMPLE`³ points) and offset by ε, divided — no fit, so it costs evaluations of
8 × 12,544 pairs (8 × 16,384 for ``…+tw``). The ratio is kept within [:data:`RATIO_MIN`, :data:`RATIO_MAX`] (half float).
Sparse scattered samples judged on held-out samples get :func:`fitted_ratio_table` instead: the log ratio
fitted to the samples themselves, smooth between cells and 1 where they are silent, so that off the
instrument's plane the factors decide rather than the nearest sample.

Why this size (``benchmarks/bench_residual_table.py`` and the probe judge, 128² HDR-FLIP): on
cc_ibiza_sunset with the ``d+pgep`` 32² asset (probe 0.221), the factors plus a residual of
48×12×16 / 56×14×16 / 64×16×16 cells render at 0.116 / 0.105 / 0.099 (55 / 75 / 98 KB); a θ_d
spacing that puts more cells near θ_d = 0 did not help (0.117–0.134 at 55 KB). 56×14×16 is the
largest that fits the default 100 KB budget beside ``d+pgep`` 32² (18,816 B).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .. import geometry as _g
from .projections import rusinkiewicz_uvw

__all__ = ["TableShape", "TABLES", "table_shape", "TABLE_SHAPE", "TABLE_RESOLUTION", "TABLE_COLUMNS",
           "table_coordinates", "table_lookup", "cell_directions", "cell_means", "ratio_table", "fitted_ratio_table",
           "FITTED_SMOOTHNESS", "FITTED_CURVATURE", "FITTED_RIDGE", "SUPERSAMPLE",
           "TABLE_OFFSET", "RATIO_MIN", "RATIO_MAX"]


@dataclass(frozen=True)
class TableShape:
    """Cells along (u, v, w) = (sqrt(θ_h / (π/2)), θ_d / (π/2), |φ_d| / π) and tiles (w slices) per atlas row."""

    nu: int
    nv: int
    nw: int
    columns: int

    def __post_init__(self):
        if self.nu * self.columns != self.nv * (self.nw // self.columns) or self.nw % self.columns:
            raise ValueError(f"{self}: the tiles do not fill a square atlas")

    @property
    def cells(self) -> tuple[int, int, int]:
        return (self.nu, self.nv, self.nw)

    @property
    def resolution(self) -> int:
        """Texels per side of the atlas."""
        return self.nu * self.columns


#: The table projections and their shapes (the GLSL's usdbrdf_table_shape says the same): ``rusinkiewicz_table``
#: resolves θ_h, ``rusinkiewicz_table_w`` resolves φ_d (docs/tuning.md has the measured choice of cells).
TABLES = {"rusinkiewicz_table": TableShape(56, 14, 16, 2), "rusinkiewicz_table_w": TableShape(32, 16, 32, 4)}
#: The default table's cells, tiles per row and atlas resolution.
TABLE_SHAPE = TABLES["rusinkiewicz_table"].cells
TABLE_COLUMNS = TABLES["rusinkiewicz_table"].columns
TABLE_RESOLUTION = TABLES["rusinkiewicz_table"].resolution


def table_shape(shape: "TableShape | str | None" = None) -> TableShape:
    """A :class:`TableShape`: given, by projection name, or the default table's."""
    if shape is None:
        return TABLES["rusinkiewicz_table"]
    return TABLES[shape] if isinstance(shape, str) else shape


def table_coordinates(wi, wo):
    """(u, v, w) ∈ [0, 1]³ of direction pairs (..., 3), numpy or jax (the ``rusinkiewicz_table`` projection)."""
    return _g.xp_of(wi, wo).stack(rusinkiewicz_uvw(wi, wo), axis=-1)


def _tile_st(xp, x, y, k, shape: TableShape):
    """Atlas (s, t) of cell coordinate (x, y) (texel units inside a tile) in tile ``k`` (float array)."""
    row = xp.floor(k / shape.columns)
    col = k - row * shape.columns
    r = shape.resolution
    return xp.stack([(col * shape.nu + x + 0.5) / r, (row * shape.nv + y + 0.5) / r], axis=-1)


def table_lookup(atlas, uvw, shape: "TableShape | str | None" = None):
    """The table's value (..., C) at ``uvw`` (..., 3): trilinear, clamped at the border cells' centres, as two
    GPU-exact bilinear fetches of the atlas (:func:`usdbrdf.geometry.bilinear_lookup`) mixed along w."""
    xp = _g.xp_of(uvw)
    shape = table_shape(shape)
    nu, nv, nw = shape.cells
    if atlas.shape[0] != shape.resolution:
        raise ValueError(f"a {nu}×{nv}×{nw} table atlas is {shape.resolution}², got {atlas.shape}")
    x = xp.clip(uvw[..., 0] * nu - 0.5, 0.0, nu - 1.0)
    y = xp.clip(uvw[..., 1] * nv - 0.5, 0.0, nv - 1.0)
    z = xp.clip(uvw[..., 2] * nw - 0.5, 0.0, nw - 1.0)
    z0 = xp.floor(z)
    fz = (z - z0)[..., None]
    z1 = xp.minimum(z0 + 1.0, nw - 1.0)
    a = _g.bilinear_lookup(atlas, _tile_st(xp, x, y, z0, shape))
    b = _g.bilinear_lookup(atlas, _tile_st(xp, x, y, z1, shape))
    return a * (1.0 - fz) + b * fz


def cell_directions(offset=(0.5, 0.5, 0.5), shape: "TableShape | str | None" = None) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo), each (R, R, 3): for each atlas texel, the direction pair at ``offset`` (fractions of a cell
    along u, v, w; the centre by default) of the cell it holds (φ_h = 0; the table is isotropic)."""
    shape = table_shape(shape)
    nu, nv, nw = shape.cells
    j, i = np.meshgrid(np.arange(shape.resolution), np.arange(shape.resolution), indexing="ij")
    k = (j // nv) * shape.columns + i // nu
    u = ((i % nu) + offset[0]) / nu
    v = ((j % nv) + offset[1]) / nv
    w = (k + offset[2]) / nw
    wi, wo = _g.from_rusinkiewicz((u * u * (0.5 * math.pi)).ravel(), np.zeros(u.size), (v * 0.5 * math.pi).ravel(),
                                  (w * math.pi).ravel())
    return wi.reshape(j.shape + (3,)), wo.reshape(j.shape + (3,))


#: Samples per cell and axis of :func:`cell_means`: a cell's value is the mean over SUPERSAMPLE³ points
#: spread evenly over each cell (a box filter), not one point value, so a lobe narrower than a cell
#: is neither missed nor aliased.
SUPERSAMPLE = 2


#: ε of the ratio as a fraction of the measurement's median over the table's cells (channel mean; docs/tuning.md).
TABLE_OFFSET = 0.1
#: Bounds of the stored ratio: within half float's normal range.
RATIO_MIN, RATIO_MAX = 1e-4, 6e4


def cell_means(fn, channels: int, supersample: int = SUPERSAMPLE,
               shape: "TableShape | str | None" = None) -> tuple[np.ndarray, np.ndarray]:
    """((R, R, C) atlas of the mean of ``fn(wi, wo)`` over each cell, (R, R) bool: cells with any point).

    ``fn`` maps (N, 3) pairs to (N, C) values; pairs below the horizon and non-finite values do not count.
    A cell with none takes the value of the nearest cell above it along v. θ_h → 0 (h is the normal) and
    θ_d → 0 (wi = wo = h): φ_d is then an azimuth an isotropic BRDF does not see and a float32 shader
    cannot compute (it turns on 10⁻⁶ of a direction), so the first column along u and the first row
    along v hold their mean over w.
    """
    shape = table_shape(shape)
    nu, nv, _ = shape.cells
    res = shape.resolution
    total = np.zeros((res * res, channels))
    count = np.zeros(res * res)
    points = (np.arange(supersample) + 0.5) / supersample
    for a in points:
        for b in points:
            for c in points:
                wi, wo = cell_directions((a, b, c), shape)
                wi, wo = wi.reshape(-1, 3), wo.reshape(-1, 3)
                above = np.flatnonzero((wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6))
                values = np.asarray(fn(wi[above], wo[above]), dtype=np.float64).reshape(len(above), -1)[:, :channels]
                ok = np.all(np.isfinite(values), axis=1)
                total[above[ok]] += values[ok]
                count[above[ok]] += 1
    atlas = (total / np.maximum(count, 1)[:, None]).reshape(res, res, channels)
    ok = (count > 0).reshape(res, res)
    for row, col in zip(*np.nonzero(~ok)):
        for src in range(row - 1, row - 1 - row % nv, -1):
            if ok[src, col]:
                atlas[row, col] = atlas[src, col]
                break
    cells = atlas.reshape(res // nv, nv, shape.columns, nu, channels)  # (w row, v, w col, u, C)
    first_u = cells[:, :, :, 0, :]  # (w row, v, w col, C)
    first_u[...] = first_u.mean(axis=(0, 2), keepdims=True)
    first_v = cells[:, 0, :, :, :]  # (w row, w col, u, C)
    first_v[...] = first_v.mean(axis=(0, 1), keepdims=True)
    return atlas, ok


def ratio_table(reference, model, channels: int, supersample: int = SUPERSAMPLE,
                shape: "TableShape | str | None" = None) -> tuple[np.ndarray, np.ndarray]:
    """(M, ε): the (R, R, C) atlas (cell mean of ``reference`` + ε) / (cell mean of ``model`` + ε) and the
    (C,) offset ε (:data:`TABLE_OFFSET` × the median cell mean of ``reference``, channels averaged), so
    that max(0, (model + ε) · M − ε) is ``reference`` at the cells (module docstring)."""
    ref, ok = cell_means(reference, channels, supersample, shape)
    fit, _ = cell_means(model, channels, supersample, shape)
    level = float(np.median(np.mean(np.maximum(ref[ok], 0.0), axis=-1))) if ok.any() else 0.0
    eps = TABLE_OFFSET * level if level > 0 else 1e-6
    ratio = (np.maximum(ref, 0.0) + eps) / (np.maximum(fit, 0.0) + eps)
    return np.clip(ratio, RATIO_MIN, RATIO_MAX), np.full(channels, eps)


#: Smoothness (first differences), curvature (second differences) and ridge of :func:`fitted_ratio_table`
#: (docs/tuning.md): per unit cell, relative to the samples' total weight; the ridge pulls cells no sample
#: reaches to a ratio of 1 (the factors alone).
FITTED_SMOOTHNESS, FITTED_CURVATURE, FITTED_RIDGE = 1e-7, 1e-5, 1e-7


def _trilinear_rows(uvw: np.ndarray, shape: TableShape):
    """Sparse (N × cells) matrix of the trilinear weights :func:`table_lookup` applies, cells indexed by atlas
    texel (row-major, the atlas' own order), so that ``A @ atlas.reshape(-1, C)`` is the lookup."""
    from scipy.sparse import csr_matrix

    nu, nv, nw = shape.cells
    res = shape.resolution
    texels = _cell_texels(shape)[3]
    x = np.clip(uvw[:, 0] * nu - 0.5, 0.0, nu - 1.0)
    y = np.clip(uvw[:, 1] * nv - 0.5, 0.0, nv - 1.0)
    z = np.clip(uvw[:, 2] * nw - 0.5, 0.0, nw - 1.0)
    x0, y0, z0 = np.floor(x), np.floor(y), np.floor(z)
    rows, cols, vals = [], [], []
    n = len(uvw)
    for axis_x, axis_y, axis_z in itertools.product((0, 1), repeat=3):
        xi = np.minimum(x0 + axis_x, nu - 1).astype(int)
        yi = np.minimum(y0 + axis_y, nv - 1).astype(int)
        zi = np.minimum(z0 + axis_z, nw - 1).astype(int)
        wx = (x - x0) if axis_x else (1.0 - (x - x0))
        wy = (y - y0) if axis_y else (1.0 - (y - y0))
        wz = (z - z0) if axis_z else (1.0 - (z - z0))
        rows.append(np.arange(n))
        cols.append(texels[zi, yi, xi])
        vals.append(wx * wy * wz)
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, res * res))


def _cell_texels(shape: TableShape):
    """(k, j, i, texel): each cell's w, v and u indices and its texel in the atlas (w tiles in ``columns``
    columns of nu × nv), arrays of shape (nw, nv, nu)."""
    nu, nv, nw = shape.cells
    k, j, i = np.meshgrid(np.arange(nw), np.arange(nv), np.arange(nu), indexing="ij")
    return k, j, i, ((k // shape.columns) * nv + j) * shape.resolution + (k % shape.columns) * nu + i


#: Stencils of :func:`_cell_differences`: first differences (a membrane) and second differences (bending).
FIRST_DIFFERENCE, SECOND_DIFFERENCE = (1.0, -1.0), (1.0, -2.0, 1.0)


def _cell_differences(shape: TableShape, stencil: tuple[float, ...]):
    """Sparse operator (rows × atlas texels) applying ``stencil`` along u, v and w between consecutive cells:
    :data:`FIRST_DIFFERENCE` penalises slope, :data:`SECOND_DIFFERENCE` bending, smooth through a lone sample
    where first differences alone draw a spike at it."""
    from scipy.sparse import csr_matrix

    index = _cell_texels(shape)[3]
    span = len(stencil)
    cols, vals = [], []
    for axis in (2, 1, 0):  # u, v, w
        n = index.shape[axis]
        taps = [np.take(index, np.arange(s, n - span + 1 + s), axis=axis).ravel() for s in range(span)]
        cols.append(np.stack(taps, axis=-1))
        vals.append(np.broadcast_to(np.asarray(stencil), cols[-1].shape))
    col, val = np.concatenate(cols), np.concatenate(vals)
    rows = np.repeat(np.arange(len(col)), span)
    return csr_matrix((val.ravel(), (rows, col.ravel())), shape=(len(col), shape.resolution ** 2))


def fitted_ratio_table(wi, wo, values, weights, model, channels: int,
                       shape: "TableShape | str | None" = None, smoothness: float = FITTED_SMOOTHNESS,
                       ridge: float = FITTED_RIDGE, curvature: float = FITTED_CURVATURE) -> tuple[np.ndarray, np.ndarray]:
    """(M, ε) as :func:`ratio_table` returns, fitted to scattered samples instead of cell means of an evaluator.

    ln M is the weighted least-squares fit of ln((f + ε) / (F + ε)) at the samples (F = ``model``), looked up as
    the shader does (trilinear), with penalties on the first and second differences between neighbouring
    cells and a ridge toward ln M = 0: where no sample speaks the ratio tends to 1 and the factors decide (the
    samples' pull fades over about (curvature / ridge)^¼ cells, 3 at the defaults). The second difference
    carries a sample's pull smoothly to its neighbours, where a first difference alone (a membrane) draws a
    spike at each sample between flat cells: mottling over a sparse run. An interpolant of a sparse
    goniometer run has no such fallback (its cells become the nearest sample's), which is why sparse data
    gets this table and not the cell means of the interpolant."""
    from scipy.sparse import diags, identity
    from scipy.sparse.linalg import splu

    shape = table_shape(shape)
    wi, wo = np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64)
    f = np.maximum(np.asarray(values, dtype=np.float64).reshape(len(wi), -1)[:, :channels], 0.0)
    w = np.asarray(weights, dtype=np.float64)
    ok = (wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6) & np.all(np.isfinite(f), axis=1) & (w > 0)
    wi, wo, f, w = wi[ok], wo[ok], f[ok], w[ok]
    level = float(np.median(np.mean(f, axis=-1))) if len(f) else 0.0
    eps = TABLE_OFFSET * level if level > 0 else 1e-6
    res = shape.resolution
    if len(f) == 0:
        return np.ones((res, res, channels)), np.full(channels, eps)
    fitted = np.maximum(np.asarray(model(wi, wo), dtype=np.float64).reshape(len(wi), -1)[:, :channels], 0.0)
    target = np.log(f + eps) - np.log(fitted + eps)
    a = _trilinear_rows(np.stack(rusinkiewicz_uvw(wi, wo), axis=-1), shape)
    d = _cell_differences(shape, FIRST_DIFFERENCE)
    total = float(w.sum())
    tie, unknowns = _tied_cells(shape)
    a, d = a @ tie, d @ tie
    normal = a.T @ diags(w / total) @ a + smoothness * (d.T @ d) + ridge * identity(unknowns)
    if curvature > 0:
        c = _cell_differences(shape, SECOND_DIFFERENCE) @ tie
        normal = normal + curvature * (c.T @ c)
    normal = normal.tocsc()
    rhs = a.T @ ((w / total)[:, None] * target)
    log_ratio = tie @ splu(normal).solve(np.asarray(rhs))
    atlas = np.exp(log_ratio).reshape(res, res, channels)
    return np.clip(atlas, RATIO_MIN, RATIO_MAX), np.full(channels, eps)


def _tied_cells(shape: TableShape):
    """(sparse (cells × unknowns) map from the fit's unknowns to the atlas texels, unknowns): the first column along u
    (θ_h = 0) and the first row along v (θ_d = 0) are one unknown per row / column for every w, as
    :func:`cell_means` makes them (φ_d is not seen there), the other cells one unknown each."""
    from scipy.sparse import csr_matrix

    nu, nv, nw = shape.cells
    res = shape.resolution
    k, j, i, texel = _cell_texels(shape)
    unknown = np.where(j == 0, i, np.where(i == 0, nu + j, nu + nv + (k * nv + j) * nu + i))
    _, unknown = np.unique(unknown.ravel(), return_inverse=True)
    count = int(unknown.max()) + 1
    return csr_matrix((np.ones(texel.size), (texel.ravel(), unknown)), shape=(res * res, count)), count
