"""Directions, frames and 2D maps of the hemisphere: the one definition every stage imports.

Conventions (DESIGN.md §3):

* Local shading frame: z = normal n, x = tangent t, y = bitangent b = n × t.
  ``wi`` points to the light, ``wo`` to the viewer, both unit vectors, z >= 0.
* Parabolic map of the upper hemisphere: for a unit direction d with d.z >= 0,
  (u, v) = (d.x, d.y) / (1 + d.z), a point of the unit disk; texture
  coordinates (s, t) = (0.5 + 0.5 u, 0.5 + 0.5 v).
* Texel (i, j) of an N×N map (i along s, j along t) has its centre at
  ((i + 0.5)/N, (j + 0.5)/N); lookups interpolate bilinearly between texel
  centres and clamp at the border, exactly as a GPU samples with GL_LINEAR and
  CLAMP_TO_EDGE.

Every function accepts numpy or jax arrays and returns the same kind, so the
JAX solver, the CPU reference renderer and the readers share this code.
Directions are arrays of shape (..., 3).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "xp_of",
    "normalize",
    "dot",
    "half_vector",
    "reflect",
    "to_spherical",
    "from_spherical",
    "to_parabolic",
    "from_parabolic",
    "parabolic_st",
    "st_from_parabolic",
    "bilinear_taps",
    "bilinear_lookup",
    "gather_taps",
    "texel_centers",
    "rusinkiewicz",
    "half_difference_thetas",
    "from_rusinkiewicz",
    "rotate_about_z",
    "rotate_pair_about_z",
    "rotate_about_y",
    "frame_from_normal",
    "to_local",
    "uniform_hemisphere",
    "cosine_hemisphere",
    "fibonacci_hemisphere",
]


def xp_of(*arrays) -> Any:
    """Array namespace (numpy or jax.numpy) of the first jax array given, else numpy.

    Typed ``Any``: which namespace comes back depends on the arguments at run time.
    """
    for a in arrays:
        if type(a).__module__.startswith(("jax", "jaxlib")):
            import jax.numpy as jnp

            return jnp
    return np


def dot(a, b):
    """Dot product over the last axis, shape (...)."""
    return xp_of(a, b).einsum("...i,...i->...", a, b)


def normalize(v, eps: float = 1e-300):
    """Unit vectors along the last axis; zero vectors stay zero rather than become NaN."""
    xp = xp_of(v)
    n = xp.sqrt(dot(v, v))[..., None]
    return v / xp.maximum(n, eps)


def half_vector(wi, wo):
    """h = normalize(wi + wo)."""
    return normalize(wi + wo)


def reflect(w, m):
    """Mirror direction of w about the unit vector m: 2 (w·m) m − w."""
    return 2.0 * dot(w, m)[..., None] * m - w


def to_spherical(d):
    """(theta, phi) of unit directions: theta from +z in [0, π], phi = atan2(y, x) in (−π, π].

    theta = atan2(sqrt(x² + y²), z) rather than arccos(z): exact to an ulp near
    the pole, where arccos loses half the digits.
    """
    xp = xp_of(d)
    theta = xp.arctan2(xp.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2), d[..., 2])  # accurate near the poles
    phi = xp.arctan2(d[..., 1], d[..., 0])
    return theta, phi


def from_spherical(theta, phi):
    """Unit direction (sinθ cosφ, sinθ sinφ, cosθ)."""
    xp = xp_of(theta, phi)
    theta = xp.asarray(theta, dtype=float)
    phi = xp.asarray(phi, dtype=float)
    st = xp.sin(theta)
    return xp.stack([st * xp.cos(phi), st * xp.sin(phi), xp.cos(theta) + 0.0 * phi], axis=-1)


# --- parabolic map --------------------------------------------------------------------


def to_parabolic(d):
    """Parabolic map point (u, v) = (d.x, d.y) / (1 + d.z) of the unit disk, shape (..., 2).

    Directions below the horizon (d.z < 0) are clamped to the horizon first, so
    the result always lies in the closed unit disk.
    """
    xp = xp_of(d)
    scale = 1.0 + xp.maximum(d[..., 2], 0.0)
    if xp is not np or d.ndim < 2:
        return xp.stack([d[..., 0], d[..., 1]], axis=-1) / scale[..., None]
    # numpy: component by component, without the (N, 2) / (N, 1) broadcast (numpy's inner loop would then
    # run over 2 values per direction)
    out = np.empty(d.shape[:-1] + (2,), dtype=np.result_type(d.dtype, np.float32))
    for k in range(2):
        np.divide(d[..., k], scale, out=out[..., k])
    return out


def from_parabolic(uv):
    """Inverse parabolic map: with r² = u² + v², d.z = (1 − r²)/(1 + r²), (d.x, d.y) = (u, v)(1 + d.z).

    Points outside the unit disk are projected onto its rim (the horizon).
    """
    xp = xp_of(uv)
    r2 = (uv * uv).sum(axis=-1)
    scale = xp.where(r2 > 1.0, 1.0 / xp.sqrt(xp.maximum(r2, 1.0)), 1.0)
    uv = uv * scale[..., None]
    r2 = xp.minimum(r2, 1.0)
    z = (1.0 - r2) / (1.0 + r2)
    xy = uv * (1.0 + z)[..., None]
    return xp.concatenate([xy, z[..., None]], axis=-1)


def parabolic_st(d):
    """Texture coordinates (s, t) = 0.5 + 0.5 (u, v) of the parabolic map, in [0, 1]²."""
    uv = to_parabolic(d)
    if isinstance(uv, np.ndarray) and uv.ndim >= 2:  # an array of its own: scaled in place
        uv *= 0.5
        uv += 0.5
        return uv
    return 0.5 + 0.5 * uv


def st_from_parabolic(st):
    """Direction of texture coordinates (s, t) of a parabolic map (inverse of :func:`parabolic_st`)."""
    return from_parabolic(2.0 * st - 1.0)


def texel_centers(n: int):
    """Texture coordinates of the texel centres of an n×n map, shape (n, n, 2), index [j, i] = (s_i, t_j)."""
    c = (np.arange(n) + 0.5) / n
    s, t = np.meshgrid(c, c, indexing="xy")
    return np.stack([s, t], axis=-1)


def bilinear_taps(st, n: int, out=None):
    """The four texels and weights that GL_LINEAR + CLAMP_TO_EDGE reads at (s, t) of an n×n map.

    Returns ``(index, weight)``, each of shape (..., 4): ``index`` is the flat
    texel index j·n + i (row j along t, column i along s), ``weight`` the
    bilinear weights (they sum to 1). Clamping happens on the texel index, as
    on a GPU: outside the centres of the border texels the border value holds.

    ``out`` (numpy only): an (index, weight) pair of (M, 4) int32 and float64 arrays, M lookups, to write
    into and return (columns of a larger array, as the log-space system keeps them).
    """
    xp = xp_of(st)
    if xp is np:
        return _bilinear_taps_numpy(np.asarray(st), n, out)
    if out is not None:
        raise TypeError("bilinear_taps: out= needs numpy arrays")
    x = st[..., 0] * n - 0.5
    y = st[..., 1] * n - 0.5
    x0 = xp.floor(x)
    y0 = xp.floor(y)
    fx = x - x0
    fy = y - y0
    i0 = xp.clip(x0, 0, n - 1).astype(np.int32)
    i1 = xp.clip(x0 + 1, 0, n - 1).astype(np.int32)
    j0 = xp.clip(y0, 0, n - 1).astype(np.int32)
    j1 = xp.clip(y0 + 1, 0, n - 1).astype(np.int32)
    # stacked tap-major, then viewed tap-last: the stack copies contiguous blocks instead of interleaving
    # (numpy), and one tap's column, what gather_taps reads, stays contiguous
    index = xp.moveaxis(xp.stack([j0 * n + i0, j0 * n + i1, j1 * n + i0, j1 * n + i1]), 0, -1)
    weight = xp.moveaxis(xp.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]), 0, -1)
    return index, weight


def _bilinear_taps_numpy(st: np.ndarray, n: int, out=None):
    """:func:`bilinear_taps` on numpy, the same operations written into preallocated tap-major planes (or
    into ``out``'s columns): no stacks and few temporaries, about 1.3× faster on a million lookups."""
    shape = st.shape[:-1]
    st = st.reshape(-1, 2)
    x = st[:, 0] * n
    x -= 0.5
    y = st[:, 1] * n
    y -= 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = np.subtract(x, x0, out=x), np.subtract(y, y0, out=y)

    def clipped(v, shift):
        c = v + shift if shift else v
        return np.clip(c, 0, n - 1, out=c).astype(np.int32)

    i1, j1 = clipped(x0, 1), clipped(y0, 1)
    i0, j0 = clipped(x0, 0), clipped(y0, 0)
    r0, r1 = j0 * np.int32(n), j1 * np.int32(n)
    if out is None:
        index = np.moveaxis(np.empty((4,) + x.shape, dtype=np.int32), 0, -1)  # tap-major planes, tap-last view
        weight = np.moveaxis(np.empty((4,) + x.shape, dtype=np.result_type(fx.dtype, np.float32)), 0, -1)
    else:
        index, weight = out
        if index.shape != x.shape + (4,) or weight.shape != x.shape + (4,):
            raise ValueError(f"bilinear_taps: out must be two ({x.shape[0]}, 4) arrays")
    np.add(r0, i0, out=index[:, 0])
    np.add(r0, i1, out=index[:, 1])
    np.add(r1, i0, out=index[:, 2])
    np.add(r1, i1, out=index[:, 3])
    gx, gy = 1 - fx, 1 - fy
    np.multiply(gx, gy, out=weight[:, 0])
    np.multiply(fx, gy, out=weight[:, 1])
    np.multiply(gx, fy, out=weight[:, 2])
    np.multiply(fx, fy, out=weight[:, 3])
    if out is not None:
        return index, weight
    return index.reshape(shape + (4,)), weight.reshape(shape + (4,))


def bilinear_lookup(texture, st):
    """Sample an (n, n, C) or (n, n) texture at (s, t) the way the GPU does (see :func:`bilinear_taps`)."""
    n = texture.shape[0]
    if texture.shape[1] != n:
        raise ValueError(f"expected a square texture, got shape {texture.shape}")
    return gather_taps(texture, *bilinear_taps(st, n))


def gather_taps(texture, index, weight):
    """Σ_k weight_k · texel[index_k] for taps (index, weight) of :func:`bilinear_taps`, shape (...) or (..., C).

    The second half of :func:`bilinear_lookup`, for callers that keep the taps
    of many lookups. One gather per tap, summed in tap order: bit for bit
    the result of gathering (..., 4, C) at once and summing over the tap axis.
    On numpy arrays each channel is gathered from its own contiguous plane
    (``numpy.take`` on one axis), 1.6× faster than gathering rows of C values.
    """
    n = texture.shape[0]
    flat = texture.reshape((n * n,) + texture.shape[2:])
    if texture.ndim == 3 and all(isinstance(a, np.ndarray) for a in (texture, index, weight)):
        planes = np.ascontiguousarray(np.moveaxis(flat, -1, 0))  # (C, n²)
        taps = [np.ascontiguousarray(index[..., k]) for k in range(4)]
        weights = [np.ascontiguousarray(weight[..., k]) for k in range(4)]
        out = np.empty(index.shape[:-1] + (planes.shape[0],), dtype=np.result_type(planes, weights[0]))
        for c, plane in enumerate(planes):
            acc = plane.take(taps[0]) * weights[0]
            for k in range(1, 4):
                acc += plane.take(taps[k]) * weights[k]
            out[..., c] = acc
        return out
    if texture.ndim == 3:
        weight = weight[..., None]
    out = flat[index[..., 0]] * weight[..., 0, :] if texture.ndim == 3 else flat[index[..., 0]] * weight[..., 0]
    for k in range(1, 4):
        wk = weight[..., k, :] if texture.ndim == 3 else weight[..., k]
        out = out + flat[index[..., k]] * wk
    return out


# --- Rusinkiewicz half/difference angles ------------------------------------------------


def rotate_about_z(v, angle):
    """Rotate vectors v (..., 3) about +z by angle (...)."""
    xp = xp_of(v, angle)
    return _turn_about_z(xp, v, xp.cos(angle), xp.sin(angle))


def rotate_pair_about_z(a, b, angle):
    """(a, b) (..., 3) both rotated about +z by angle (...), with one cos and sin of it: a pair of directions
    turned together keeps every quantity an isotropic BRDF depends on."""
    xp = xp_of(a, b, angle)
    c, s = xp.cos(angle), xp.sin(angle)
    return _turn_about_z(xp, a, c, s), _turn_about_z(xp, b, c, s)


def _turn_about_z(xp, v, c, s):
    """v rotated about +z by the angle of cosine c and sine s."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    if xp is not np or np.ndim(c) != np.ndim(x):
        return xp.stack([c * x - s * y, s * x + c * y, z + 0.0 * c], axis=-1)
    out = np.empty(np.broadcast_shapes(np.shape(x), np.shape(c)) + (3,))  # no stack: columns written in place
    np.multiply(c, x, out=out[..., 0])
    out[..., 0] -= s * y
    np.multiply(s, x, out=out[..., 1])
    out[..., 1] += c * y
    out[..., 2] = z + 0.0 * c
    return out


def rotate_about_y(v, angle):
    """Rotate vectors v (..., 3) about +y by angle (...)."""
    xp = xp_of(v, angle)
    c, s = xp.cos(angle), xp.sin(angle)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return xp.stack([c * x + s * z, y + 0.0 * c, -s * x + c * z], axis=-1)


def rusinkiewicz(wi, wo):
    """Half/difference angles (theta_h, phi_h, theta_d, phi_d) of Rusinkiewicz (1998).

    h = normalize(wi + wo); d is wi expressed in the frame where h is the pole:
    d = R_y(−theta_h) R_z(−phi_h) wi. phi_d lies in (−π, π].
    """
    xp = xp_of(wi, wo)
    h = half_vector(wi, wo)
    theta_h, phi_h = to_spherical(h)
    d = rotate_about_y(rotate_about_z(wi, -phi_h), -theta_h)
    theta_d, phi_d = to_spherical(d)
    return theta_h, phi_h, theta_d, xp.asarray(phi_d)


def half_difference_thetas(wi, wo):
    """(theta_h, theta_d) of :func:`rusinkiewicz` for unit wi, wo, without the rotation into h's frame.

    With s = wi + wo (h before normalising) and d = wi − wo: theta_h = atan2(|s_xy|, s_z), the polar angle
    of h, and theta_d = atan2(|d|, |s|), half the angle between wi and wo, which for unit vectors is the
    angle between wi and h. Both are ratios of lengths taken from sums and differences, so they are accurate
    at both ends (no arccos), and four times cheaper in numpy than normalising h and taking a cross product.
    """
    xp = xp_of(wi, wo)
    sx, sy, sz = wi[..., 0] + wo[..., 0], wi[..., 1] + wo[..., 1], wi[..., 2] + wo[..., 2]
    dx, dy, dz = wi[..., 0] - wo[..., 0], wi[..., 1] - wo[..., 1], wi[..., 2] - wo[..., 2]
    s_xy2 = sx * sx + sy * sy
    theta_h = xp.arctan2(xp.sqrt(s_xy2), sz)
    theta_d = xp.arctan2(xp.sqrt(dx * dx + dy * dy + dz * dz), xp.sqrt(s_xy2 + sz * sz))
    return theta_h, theta_d


def from_rusinkiewicz(theta_h, phi_h, theta_d, phi_d):
    """Inverse of :func:`rusinkiewicz`: the direction pair (wi, wo) of the four angles."""
    h = from_spherical(theta_h, phi_h)
    d = from_spherical(theta_d, phi_d)
    wi = rotate_about_z(rotate_about_y(d, theta_h), phi_h)
    wo = reflect(wi, h)
    return wi, wo


# --- frames -----------------------------------------------------------------------------


def frame_from_normal(n, t=None):
    """Orthonormal (t, b, n) frame: t made orthogonal to n (Gram-Schmidt), b = n × t.

    Without a tangent a stable one is chosen (Duff et al. 2017, "Building an
    orthonormal basis, revisited"). Returns three arrays of shape (..., 3).
    """
    xp = xp_of(n, t) if t is not None else xp_of(n)
    n = normalize(n)
    if t is None:
        sign = xp.where(n[..., 2] >= 0, 1.0, -1.0)
        a = -1.0 / (sign + n[..., 2])
        b = n[..., 0] * n[..., 1] * a
        t = xp.stack([1.0 + sign * n[..., 0] ** 2 * a, sign * b, -sign * n[..., 0]], axis=-1)
    t = normalize(t - dot(t, n)[..., None] * n)
    b = xp.cross(n, t)
    return t, b, n


def to_local(v, t, b, n):
    """Components of world vectors v in the (t, b, n) frame."""
    xp = xp_of(v, t, b, n)
    return xp.stack([dot(v, t), dot(v, b), dot(v, n)], axis=-1)


# --- hemisphere sampling ----------------------------------------------------------------


def uniform_hemisphere(count: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """``count`` directions uniformly distributed over the upper hemisphere (pdf 1/2π)."""
    rng = np.random.default_rng(rng)
    u1, u2 = rng.random(count), rng.random(count)
    z = u1
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * math.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def cosine_hemisphere(count: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """``count`` cosine-distributed directions over the upper hemisphere (pdf cosθ/π)."""
    rng = np.random.default_rng(rng)
    u1, u2 = rng.random(count), rng.random(count)
    r = np.sqrt(u1)
    phi = 2.0 * math.pi * u2
    z = np.sqrt(np.maximum(0.0, 1.0 - u1))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def fibonacci_hemisphere(count: int) -> np.ndarray:
    """Deterministic, nearly uniform directions over the upper hemisphere (equal-area spiral)."""
    k = np.arange(count) + 0.5
    z = 1.0 - k / count
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
