"""The residual table lobe: t(θ_h, θ_d, |φ_d|) beside the factors, stored as one square atlas texture.

What the 2D factors cannot hold — a colour-shifting film's look depends on (θ_h, θ_d, φ_d) jointly —
a small 3D table of the measurement minus the factored model can: the ``+t`` layouts
(``d+pgep+t``, ``d+pgp+t``, ``pgp+t``, :mod:`usdbrdf.factor.layouts`) add

    f(wi, wo) = max(0, factors(wi, wo) + t(u, v, w)),
    u = sqrt(θ_h / (π/2)),  v = θ_d / (π/2),  w = |φ_d| / π,

with u spaced like ``theta_hd`` and w without the reciprocity fold (measurements are not reciprocal,
see ``theta_h_abs_phi_d`` in :mod:`usdbrdf.factor.projections`). t is signed; the sum is clamped at 0
(the node clamps every layout's sum, a no-op for the others).

**Cells and atlas.** :data:`TABLE_SHAPE` = (n_u, n_v, n_w) = (56, 14, 16) cells, stored as one
:data:`TABLE_RESOLUTION`² = 112² texture: slice k along w is the tile of n_u × n_v texels at column
k mod :data:`TABLE_COLUMNS`, row k div :data:`TABLE_COLUMNS` (u along s, v along t). A lookup is
trilinear with clamping at the border cells' centres: two GL_LINEAR fetches inside two tiles (the
coordinates are clamped to texel centres inside the tile, so no fetch reads a neighbouring tile),
mixed along w — :func:`table_lookup` here, ``usdbrdf_table`` in the GLSL, the same arithmetic.

**Filling it** (:func:`residual_table`): the reference evaluation (the measurement's evaluator; a
scattered file's IDW interpolant, the one the verifier renders) minus the factored model, averaged over
each cell (:data:`SUPERSAMPLE`³ points) — no fit, so it costs evaluations of 8 × 12,544 pairs.

Why this size (``benchmarks/bench_residual_table.py`` and the probe judge, 128² HDR-FLIP): on
cc_ibiza_sunset with the ``d+pgep`` 32² asset (probe 0.221), the factors plus a residual of
48×12×16 / 56×14×16 / 64×16×16 cells render at 0.116 / 0.105 / 0.099 (55 / 75 / 98 KB); a θ_d
spacing that puts more cells near θ_d = 0 did not help (0.117–0.134 at 55 KB). 56×14×16 is the
largest that fits the default 100 KB budget beside ``d+pgep`` 32² (18,816 B).
"""

from __future__ import annotations

import math

import numpy as np

from .. import geometry as _g

__all__ = ["base_layout", "TABLE_SHAPE", "TABLE_RESOLUTION", "TABLE_COLUMNS", "table_coordinates", "table_lookup",
           "cell_directions", "residual_table", "SUPERSAMPLE"]

#: Cells along (u, v, w) = (sqrt(θ_h / (π/2)), θ_d / (π/2), |φ_d| / π).
TABLE_SHAPE = (56, 14, 16)
#: Tiles (w slices) per atlas row.
TABLE_COLUMNS = 2
#: Texels per side of the atlas texture.
TABLE_RESOLUTION = TABLE_SHAPE[0] * TABLE_COLUMNS
assert TABLE_RESOLUTION == TABLE_SHAPE[1] * TABLE_SHAPE[2] // TABLE_COLUMNS


def table_coordinates(wi, wo):
    """(u, v, w) ∈ [0, 1]³ of direction pairs (..., 3), numpy or jax (the ``rusinkiewicz_table`` projection)."""
    xp = _g.xp_of(wi, wo)
    theta_h, _, theta_d, phi_d = _g.rusinkiewicz(wi, wo)
    half_pi = 0.5 * math.pi
    u = xp.sqrt(xp.clip(theta_h / half_pi, 0.0, 1.0))
    v = xp.clip(theta_d / half_pi, 0.0, 1.0)
    w = xp.clip(xp.abs(phi_d) / math.pi, 0.0, 1.0)
    return xp.stack([u, v, w], axis=-1)


def _tile_st(xp, x, y, k):
    """Atlas (s, t) of cell coordinate (x, y) (texel units inside a tile) in tile ``k`` (float array)."""
    nu, nv, _ = TABLE_SHAPE
    row = xp.floor(k / TABLE_COLUMNS)
    col = k - row * TABLE_COLUMNS
    return xp.stack([(col * nu + x + 0.5) / TABLE_RESOLUTION, (row * nv + y + 0.5) / TABLE_RESOLUTION], axis=-1)


def table_lookup(atlas, uvw):
    """The table's value (..., C) at ``uvw`` (..., 3): trilinear, clamped at the border cells' centres, as two
    GPU-exact bilinear fetches of the atlas (:func:`usdbrdf.geometry.bilinear_lookup`) mixed along w."""
    xp = _g.xp_of(uvw)
    nu, nv, nw = TABLE_SHAPE
    if atlas.shape[0] != TABLE_RESOLUTION:
        raise ValueError(f"a table atlas is {TABLE_RESOLUTION}×{TABLE_RESOLUTION}, got {atlas.shape}")
    x = xp.clip(uvw[..., 0] * nu - 0.5, 0.0, nu - 1.0)
    y = xp.clip(uvw[..., 1] * nv - 0.5, 0.0, nv - 1.0)
    z = xp.clip(uvw[..., 2] * nw - 0.5, 0.0, nw - 1.0)
    z0 = xp.floor(z)
    fz = (z - z0)[..., None]
    z1 = xp.minimum(z0 + 1.0, nw - 1.0)
    a = _g.bilinear_lookup(atlas, _tile_st(xp, x, y, z0))
    b = _g.bilinear_lookup(atlas, _tile_st(xp, x, y, z1))
    return a * (1.0 - fz) + b * fz


def cell_directions(offset=(0.5, 0.5, 0.5)) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo), each (R, R, 3): for each atlas texel, the direction pair at ``offset`` (fractions of a cell
    along u, v, w; the centre by default) of the cell it holds (φ_h = 0; the table is isotropic)."""
    nu, nv, nw = TABLE_SHAPE
    j, i = np.meshgrid(np.arange(TABLE_RESOLUTION), np.arange(TABLE_RESOLUTION), indexing="ij")
    k = (j // nv) * TABLE_COLUMNS + i // nu
    u = ((i % nu) + offset[0]) / nu
    v = ((j % nv) + offset[1]) / nv
    w = (k + offset[2]) / nw
    wi, wo = _g.from_rusinkiewicz((u * u * (0.5 * math.pi)).ravel(), np.zeros(u.size), (v * 0.5 * math.pi).ravel(),
                                  (w * math.pi).ravel())
    return wi.reshape(j.shape + (3,)), wo.reshape(j.shape + (3,))


#: Samples per cell and axis of :func:`residual_table`: the residual is the mean over SUPERSAMPLE³ points
#: spread evenly over each cell (a box filter), not one point value, so a lobe narrower than a cell
#: is neither missed nor aliased.
SUPERSAMPLE = 2


def residual_table(reference, model, channels: int, supersample: int = SUPERSAMPLE) -> np.ndarray:
    """(R, R, C) atlas of the mean of ``reference(wi, wo) − model(wi, wo)`` over each cell (module docstring).

    ``reference`` and ``model`` map (N, 3) pairs to (N, C) values in 1/sr; non-finite reference values
    and pairs below the horizon do not count; a cell with none above the horizon takes the value of the
    nearest cell above it along v.
    """
    nu, nv, _ = TABLE_SHAPE
    total = np.zeros((TABLE_RESOLUTION * TABLE_RESOLUTION, channels))
    count = np.zeros(TABLE_RESOLUTION * TABLE_RESOLUTION)
    points = (np.arange(supersample) + 0.5) / supersample
    for a in points:
        for b in points:
            for c in points:
                wi, wo = cell_directions((a, b, c))
                wi, wo = wi.reshape(-1, 3), wo.reshape(-1, 3)
                above = np.flatnonzero((wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6))
                ref = np.asarray(reference(wi[above], wo[above]), dtype=np.float64).reshape(-1, channels)
                fit = np.asarray(model(wi[above], wo[above]), dtype=np.float64).reshape(-1, channels)
                ok = np.all(np.isfinite(ref), axis=1)
                total[above[ok]] += ref[ok] - fit[ok]
                count[above[ok]] += 1
    atlas = (total / np.maximum(count, 1)[:, None]).reshape(TABLE_RESOLUTION, TABLE_RESOLUTION, channels)
    ok = (count > 0).reshape(TABLE_RESOLUTION, TABLE_RESOLUTION)
    for row, col in zip(*np.nonzero(~ok)):  # the nearest cell above the horizon along v, same u and w
        for src in range(row - 1, row - 1 - row % nv, -1):
            if ok[src, col]:
                atlas[row, col] = atlas[src, col]
                break
    # θ_h → 0 (h is the normal) and θ_d → 0 (wi = wo = h): φ_d is then an azimuth that an isotropic BRDF
    # does not see and a float32 shader cannot compute (it turns on 10⁻⁶ of a direction), so the first
    # column along u and the first row along v hold their mean over w
    cells = atlas.reshape(TABLE_RESOLUTION // nv, nv, TABLE_COLUMNS, nu, channels)  # (w row, v, w col, u, C)
    first_u = cells[:, :, :, 0, :]  # (w row, v, w col, C)
    first_u[...] = first_u.mean(axis=(0, 2), keepdims=True)
    first_v = cells[:, 0, :, :, :]  # (w row, w col, u, C)
    first_v[...] = first_v.mean(axis=(0, 1), keepdims=True)
    return atlas


def base_layout(layout):
    """``layout`` without its residual table lobe (the layout the factors are fitted as)."""
    from dataclasses import replace

    from .layouts import TABLE_SUFFIX

    signed = set(layout.signed_textures)
    name = layout.name[: -len(TABLE_SUFFIX)] if layout.name.endswith(TABLE_SUFFIX) else layout.name + ":base"
    return replace(layout, name=name, textures=tuple(t for t in layout.textures if t.name not in signed),
                   additive=tuple(t for t in layout.additive if t.texture not in signed))
