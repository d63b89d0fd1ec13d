"""The CPU reference under a DomeLight: the measurement integrated against the environment by Monte Carlo.

For every covered pixel, with the frame and w_o of :func:`usdbrdf.verify.reference.shade`,

    L_o = ∫ f(w_i, w_o) L_dome(w_i) max(0, w_i.z) dw_i,   L_dome(w) = radiance · Environment(to_dome w)

is estimated with three sampling strategies combined by the balance heuristic
(Veach 1997, multi-sample MIS with equal counts): the cosine hemisphere, the
GGX lobe of the material's fitted UsdPreviewSurface (its α about w_o's mirror
direction: where a glossy measurement puts its energy) and the environment's
own texel distribution (:meth:`usdbrdf.dome.Environment.sample`: the sun), over
the environment's texels as constant patches (:meth:`~usdbrdf.dome.Environment.texel_radiance`).
One "round" draws one direction from each; the pixel's estimate is the mean of
``rounds`` round estimates. Each strategy's ``rounds`` samples at a pixel come
from a randomly shifted 2D Fibonacci lattice (Cranley-Patterson rotation: still
unbiased, less noise than independent samples), so their standard deviation /
√rounds, reported as the standard error, is an upper bound. The verifier also
reports the FLIP between two independent halves of the samples, the noise a
FLIP of the reference carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..dome import ggx_d
from ..geometry import normalize

__all__ = ["DomeEstimate", "shade_dome", "DEFAULT_DOME_ROUNDS"]

#: Rounds (one sample per strategy each) per pixel of the reference: 3 × 64 evaluations a pixel.
DEFAULT_DOME_ROUNDS = 64
_PIXELS_PER_CHUNK = 2048


@dataclass
class DomeEstimate:
    """Radiance (M, 3) of the dome at M pixels, and its per-pixel standard error (M, 3)."""

    radiance: np.ndarray
    stderr: np.ndarray
    rounds: int


def _ggx_sample(alpha: float, xi1, xi2):
    """Half vectors (local, about z) drawn with density D(h) cos θ_h of GGX at width ``alpha``."""
    a2 = alpha * alpha
    tan2 = a2 * xi1 / np.maximum(1.0 - xi1, 1e-12)
    cos_h = 1.0 / np.sqrt(1.0 + tan2)
    sin_h = np.sqrt(np.maximum(0.0, 1.0 - cos_h * cos_h))
    phi = 2.0 * math.pi * xi2
    h = np.stack([sin_h * np.cos(phi), sin_h * np.sin(phi), cos_h], axis=-1)
    return h


def _lattice(k: int, rounds: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(k, rounds) pairs in [0, 1)²: a Fibonacci lattice of ``rounds`` points shifted at random per pixel."""
    j = np.arange(rounds)
    base1 = (j + 0.5) / rounds
    base2 = np.mod(j * 0.6180339887498949, 1.0)
    shift = rng.random((k, 2))
    return np.mod(base1[None, :] + shift[:, :1], 1.0), np.mod(base2[None, :] + shift[:, 1:], 1.0)


def shade_dome(evaluate, gbuf, mask, dome, eye, alpha: float, rounds: int = DEFAULT_DOME_ROUNDS,
               seed: int = 0) -> DomeEstimate:
    """The dome's contribution at the pixels ``mask`` of ``gbuf`` (module docstring).

    ``dome`` is a :class:`usdbrdf.verify.scene.DomeLight`; ``alpha`` the GGX
    width of the BRDF-lobe strategy (clamped to [0.02, 1]); ``evaluate`` maps
    local direction pairs to (N, C) values (or is a :class:`~usdbrdf.verify.reference.PixelBrdf` of those pixels)
    as for :func:`~usdbrdf.verify.reference.shade`.
    """
    from .reference import _frames, _local, brdf_values

    rng = np.random.default_rng(seed)
    alpha = float(min(max(alpha, 0.02), 1.0))
    roughness = math.sqrt(alpha)  # ggx_d's parameter: α = roughness²
    p = gbuf.position[mask]
    t, b, n = _frames(gbuf, mask)
    wo_all = _local(normalize(np.asarray(eye, dtype=np.float64) - p), t, b, n)
    m = len(p)
    to_dome = np.asarray(dome.to_dome, dtype=np.float64)
    scale = np.asarray(dome.radiance, dtype=np.float64)
    env = dome.environment
    out = np.zeros((m, 3))
    err = np.zeros((m, 3))
    for start in range(0, m, _PIXELS_PER_CHUNK):
        sl = slice(start, min(start + _PIXELS_PER_CHUNK, m))
        k = sl.stop - sl.start
        tt, bb, nn = (x[sl][:, None, :] for x in (t, b, n))
        wo = np.broadcast_to(wo_all[sl][:, None, :], (k, rounds, 3))
        # strategy 1: cosine hemisphere (local)
        u1, u2 = _lattice(k, rounds, rng)
        r = np.sqrt(u1)
        w_cos = np.stack([r * np.cos(2 * math.pi * u2), r * np.sin(2 * math.pi * u2), np.sqrt(1.0 - u1)], axis=-1)
        # strategy 2: GGX half vectors about the normal, reflected about w_o
        h = _ggx_sample(alpha, *_lattice(k, rounds, rng))
        w_ggx = 2.0 * np.einsum("...i,...i->...", wo, h)[..., None] * h - wo
        # strategy 3: the environment (dome frame → world → local)
        e1, e2 = _lattice(k, rounds, rng)
        d_env, _ = env.sample(k * rounds, rng, np.stack([e1.ravel(), e2.ravel()], axis=-1))
        world = d_env @ to_dome  # to_dome is orthonormal: its transpose maps dome to world
        world = world.reshape(k, rounds, 3)
        w_env = np.stack([np.einsum("...i,...i->...", world, tt), np.einsum("...i,...i->...", world, bb),
                          np.einsum("...i,...i->...", world, nn)], axis=-1)
        total = np.zeros((k, rounds, 3))
        for w in (w_cos, w_ggx, w_env):
            z = w[..., 2]
            lit = z > 0
            # every strategy's density at w (balance heuristic)
            pdf = np.where(lit, z / math.pi, 0.0)
            hh = normalize(w + wo)
            cos_h = hh[..., 2]
            wo_h = np.maximum(np.einsum("...i,...i->...", wo, hh), 1e-12)
            pdf = pdf + ggx_d(cos_h, roughness) * np.maximum(cos_h, 0.0) / (4.0 * wo_h)
            world_w = w[..., :1] * tt + w[..., 1:2] * bb + w[..., 2:3] * nn
            dome_w = world_w @ to_dome.T
            pdf = pdf + env.pdf(dome_w.reshape(-1, 3)).reshape(k, rounds)
            if not lit.any():
                continue
            f = np.zeros((k, rounds, 3))
            rows = np.broadcast_to(np.arange(sl.start, sl.stop)[:, None], (k, rounds))[lit]
            f[lit] = brdf_values(evaluate, w[lit], wo[lit], rows)
            radiance = env.texel_radiance(dome_w[lit])
            contrib = np.zeros((k, rounds, 3))
            contrib[lit] = f[lit] * radiance * (z[lit] / np.maximum(pdf[lit], 1e-300))[:, None]
            total += contrib
        total *= scale
        out[sl] = total.mean(axis=1)
        err[sl] = total.std(axis=1, ddof=1) / math.sqrt(rounds) if rounds > 1 else np.inf
    return DomeEstimate(out, err, int(rounds))
