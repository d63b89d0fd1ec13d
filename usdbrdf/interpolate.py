"""Evaluating scattered samples between the samples: k-nearest-neighbour inverse-distance weighting.

Formats that define no evaluation of their own (ALTA goniometer rows, our
scattered CSV/NPZ) still need a reference value at every direction pair the
verifier asks for. :class:`ScatteredInterpolator` gives one, in a space where
"near" means "similar configuration":

* Isotropic data: the Rusinkiewicz angles (θ_h, θ_d, φ_d) of
  :func:`usdbrdf.geometry.rusinkiewicz` (φ_h drops out: isotropy), with φ_d
  folded by π (the reciprocity symmetry wi ↔ wo maps φ_d to φ_d + π, as in
  MERL tables). They are embedded as the 4-vector
  (θ_h, sin θ_d cos 2φ_d, sin θ_d sin 2φ_d, cos θ_d): the difference vector
  with its azimuth doubled, so the embedding is continuous across the fold
  and has no singularity at θ_d = 0, where φ_d is undefined. Distances are
  in radians (chord ≈ angle) along both parts.
* Anisotropic data: the 6-vector (wi, wo) itself.

A :class:`scipy.spatial.cKDTree` over the valid samples finds the k nearest
(k = 8 by default); the estimate is Shepard's inverse-distance weighting,
Σ f_j / d_j² ⁄ Σ 1 / d_j². It reproduces the samples exactly (a query at
distance 0 returns that sample, or the mean of coincident ones), never leaves
the range of the neighbours' values (no overshoot at a sharp lobe), and is
first-order accurate: on smooth data the error falls with the sample
spacing. Outside the measured region it returns the nearest measurements (it
extrapolates flat). Results are clamped to ≥ 0 (negative noise,
:data:`usdbrdf.samples.NEGATIVE_POLICY`) and are 0 below the horizon.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled, no stub)

from . import geometry
from .errors import InputError
from .samples import MeasuredBrdf

__all__ = ["ScatteredInterpolator", "with_interpolator", "isotropic_embedding", "anisotropic_embedding"]

_EXACT = 1e-12  # embedding distance treated as "the same configuration"
_CHUNK = 1 << 18  # query rows per batch (bounds the (M, k, C) gather)


def isotropic_embedding(wi, wo) -> np.ndarray:
    """(N, 4) embedding (θ_h, sin θ_d cos 2φ_d, sin θ_d sin 2φ_d, cos θ_d) of unit direction pairs."""
    theta_h, _, theta_d, phi_d = geometry.rusinkiewicz(np.asarray(wi, float), np.asarray(wo, float))
    s = np.sin(theta_d)
    return np.stack([theta_h, s * np.cos(2.0 * phi_d), s * np.sin(2.0 * phi_d), np.cos(theta_d)], axis=-1)


def anisotropic_embedding(wi, wo) -> np.ndarray:
    """(N, 6) embedding (wi, wo) of unit direction pairs."""
    return np.concatenate([np.asarray(wi, float), np.asarray(wo, float)], axis=-1)


class ScatteredInterpolator:
    """Callable (wi (N,3), wo (N,3)) → (N, C) values in 1/sr, by k-NN inverse-distance weighting.

    Built from the valid samples of ``brdf``; the embedding follows
    ``brdf.isotropic`` (see the module notes). ``power`` is the exponent of
    the inverse distance (2: Shepard).
    """

    def __init__(self, brdf: MeasuredBrdf, k: int = 8, power: float = 2.0):
        if k < 1:
            raise InputError(f"k must be >= 1, got {k}")
        m = np.asarray(brdf.valid, dtype=bool)
        if not m.any():
            raise InputError(f"{brdf.source.path or brdf.source.format}: no valid samples to interpolate")
        self.isotropic = bool(brdf.isotropic)
        self.embed = isotropic_embedding if self.isotropic else anisotropic_embedding
        self.values = np.ascontiguousarray(brdf.values[m], dtype=np.float64)
        self.k = int(min(k, len(self.values)))
        self.power = float(power)
        self.tree = cKDTree(self.embed(geometry.normalize(brdf.wi[m]), geometry.normalize(brdf.wo[m])))

    @property
    def description(self) -> str:
        """One line for reports: what this evaluation is."""
        space = "Rusinkiewicz (theta_h, theta_d, phi_d mod pi)" if self.isotropic else "(wi, wo)"
        return f"scattered-data IDW: k={self.k}, power={self.power:g}, {space}, {len(self.values)} samples"

    def __call__(self, wi, wo) -> np.ndarray:
        wi = geometry.normalize(np.asarray(wi, dtype=np.float64).reshape(-1, 3))
        wo = geometry.normalize(np.asarray(wo, dtype=np.float64).reshape(-1, 3))
        if wi.shape != wo.shape:
            raise InputError(f"wi {wi.shape} and wo {wo.shape} must have the same shape")
        out = np.empty((len(wi), self.values.shape[1]))
        for start in range(0, len(wi), _CHUNK):
            sl = slice(start, start + _CHUNK)
            out[sl] = self._idw(self.embed(wi[sl], wo[sl]))
        np.maximum(out, 0.0, out=out)
        out[(wi[:, 2] <= 0) | (wo[:, 2] <= 0)] = 0.0
        return out

    def _idw(self, x: np.ndarray) -> np.ndarray:
        d, idx = self.tree.query(x, k=self.k, workers=-1)
        if self.k == 1:
            d, idx = d[:, None], idx[:, None]
        w = 1.0 / np.maximum(d, _EXACT) ** self.power
        hit = d[:, 0] <= _EXACT
        if hit.any():
            w[hit] = (d[hit] <= _EXACT).astype(np.float64)
        w /= w.sum(axis=1, keepdims=True)
        return np.einsum("nk,nkc->nc", w, self.values[idx])


def with_interpolator(brdf: MeasuredBrdf, k: int = 8) -> MeasuredBrdf:
    """``brdf`` with :class:`ScatteredInterpolator` as its evaluator when it has none (a copy), else ``brdf`` itself.

    The copy records the evaluation used in ``source.extra["evaluator"]``.
    """
    if brdf.evaluator is not None:
        return brdf
    interp = ScatteredInterpolator(brdf, k=k)
    source = replace(brdf.source, extra={**brdf.source.extra, "evaluator": interp.description})
    return replace(brdf, evaluator=interp, source=source)
