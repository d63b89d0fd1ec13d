"""Evaluating scattered samples between the samples: IDW or a smooth kernel, whichever predicts held-out samples best.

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

IDW is exact at the samples but flat around each and creased where the
neighbour set changes: on sparse goniometer data it renders as a patchwork.
:class:`KernelInterpolator` is Gaussian kernel regression (Nadaraya–Watson)
over the same neighbours: smooth in the query, bounded by the neighbours'
values, blurred by its bandwidth. :func:`with_interpolator` fits each on a
seeded 80 % of the samples (:func:`usdbrdf.samples.holdout_split`), scores
it on the other 20 % by :func:`usdbrdf.metrics.render_rmse`, and keeps the
closest (rebuilt on every sample); its description names the choice and the
held-out error of each, so a report says how far its reference is from the
measurement.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled, no stub)

from . import geometry
from .errors import InputError
from .samples import MeasuredBrdf

__all__ = ["ScatteredInterpolator", "KernelInterpolator", "with_interpolator", "choose_interpolant",
           "isotropic_embedding", "anisotropic_embedding", "KERNEL_BANDWIDTHS", "KERNEL_STRETCHES", "KERNEL_NEIGHBOURS", "DENSE_SCATTERED"]

#: Bandwidths (radians of the embedding) :func:`choose_interpolant` tries for :class:`KernelInterpolator`.
KERNEL_BANDWIDTHS = (0.02, 0.04, 0.08, 0.16)
#: …and the factors the difference-vector part of the embedding is shrunk by. Larger stretches (and averaging
#: ln f) won on held-out samples of an in-plane goniometer run but lost off the plane against the dense
#: truth (docs/tuning.md): held-out samples lie where the instrument measured.
KERNEL_STRETCHES = (1.0, 3.0)
#: A kernel replaces IDW (exact at the samples) only where it predicts the held-out samples by this fraction
#: better (:func:`choose_interpolant`).
KERNEL_MIN_GAIN = 0.05
#: Scattered data with more valid samples than this keeps IDW (:func:`choose_interpolant`).
DENSE_SCATTERED = 50_000
#: Neighbours a kernel estimate sums over.
KERNEL_NEIGHBOURS = 48
#: Held-out samples :func:`choose_interpolant` scores each candidate on at most.
CHOICE_SAMPLES = 20_000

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
        self.embed = self._embedding()
        self.values = np.ascontiguousarray(brdf.values[m], dtype=np.float64)
        self.k = int(min(k, len(self.values)))
        self.power = float(power)
        self.tree = cKDTree(self.embed(geometry.normalize(brdf.wi[m]), geometry.normalize(brdf.wo[m])))

    def _embedding(self):
        """The embedding of (wi, wo) neighbours are found in (the module notes)."""
        return isotropic_embedding if self.isotropic else anisotropic_embedding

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


class KernelInterpolator(ScatteredInterpolator):
    """Gaussian kernel regression over the :data:`KERNEL_NEIGHBOURS` nearest samples in the embedding of
    :class:`ScatteredInterpolator`: Σ v_j w_j / Σ w_j with w_j = exp(−(d_j² − d_1²) / 2h²) (d_1 the nearest, so
    a query far from every sample still has weight: it extrapolates as its neighbourhood's mean).

    ``stretch`` > 1 shrinks the difference-vector part of the isotropic embedding by that factor, so that
    neighbours are chosen and weighted mostly by θ_h: a glossy lobe changes far faster across θ_h than
    across θ_d."""

    def __init__(self, brdf: MeasuredBrdf, bandwidth: float, stretch: float = 1.0, k: int = KERNEL_NEIGHBOURS):
        if not bandwidth > 0 or not stretch >= 1:
            raise InputError(f"bandwidth must be > 0 and stretch >= 1, got {bandwidth!r}, {stretch!r}")
        self.bandwidth, self.stretch = float(bandwidth), float(stretch)
        super().__init__(brdf, k=k)

    def _embedding(self):
        return self._stretched if self.isotropic and self.stretch != 1.0 else super()._embedding()

    def _stretched(self, wi, wo) -> np.ndarray:
        x = isotropic_embedding(wi, wo)
        x[:, 1:] /= self.stretch
        return x

    @property
    def description(self) -> str:
        space = "Rusinkiewicz (theta_h, theta_d, phi_d mod pi)" if self.isotropic else "(wi, wo)"
        return (f"scattered-data Gaussian kernel regression: h={self.bandwidth:g}, stretch={self.stretch:g}, "
                f"k={self.k}, {space}, {len(self.values)} samples")

    def _idw(self, x: np.ndarray) -> np.ndarray:
        d, idx = self.tree.query(x, k=self.k, workers=-1)
        if self.k == 1:
            d, idx = d[:, None], idx[:, None]
        w = np.exp(-(d * d - d[:, :1] ** 2) / (2.0 * self.bandwidth ** 2))
        w /= w.sum(axis=1, keepdims=True)
        return np.einsum("nk,nkc->nc", w, self.values[idx])


def choose_interpolant(brdf: MeasuredBrdf, seed: int = 0, k: int = 8) -> tuple[ScatteredInterpolator, dict]:
    """The interpolant of ``brdf``'s valid samples that predicts its held-out samples best (module docstring),
    built on every sample, and the choice: ``method``, ``held_out_render_rmse`` of each candidate, ``split``.
    ``k``: the IDW candidate's neighbours.

    Candidates: IDW, and :class:`KernelInterpolator` at every :data:`KERNEL_BANDWIDTHS` ×
    :data:`KERNEL_STRETCHES` (isotropic data; 1 otherwise); a kernel must beat IDW by :data:`KERNEL_MIN_GAIN`.
    Data with more than
    :data:`DENSE_SCATTERED` valid samples keeps IDW: dense enough that its creases lie at the sample
    spacing, and a search there would cost seconds."""
    from .metrics import render_eps, render_rmse, render_weights
    from .samples import holdout_split, seeded_subset

    n_valid = int(np.count_nonzero(brdf.valid & (brdf.weights > 0)))
    candidates: list = [None]
    if 10 <= n_valid <= DENSE_SCATTERED:
        stretches = KERNEL_STRETCHES if brdf.isotropic else (1.0,)
        candidates += [(h, s) for h in KERNEL_BANDWIDTHS for s in stretches]

    def build(kind, data):
        return ScatteredInterpolator(data, k=k) if kind is None else KernelInterpolator(data, *kind)

    def name(kind) -> str:
        return "idw" if kind is None else f"kernel h={kind[0]:g} stretch={kind[1]:g}"

    scores = {}
    if len(candidates) > 1:
        fit_mask, held_mask = holdout_split(brdf, 0.2, seed)
        fit, held = brdf.subset(fit_mask), seeded_subset(brdf, CHOICE_SAMPLES, seed, held_mask)
        w = render_weights(held.wi, held.wo, held.weights)
        eps = render_eps(held.values, held.wi, w)
        for kind in candidates:
            with np.errstate(all="ignore"):
                estimate = build(kind, fit)(held.wi, held.wo)
            score = render_rmse(estimate, held.values, held.wi, w, eps=eps)
            scores[name(kind)] = score if np.isfinite(score) else float("inf")
    best = min(candidates, key=lambda kind: scores.get(name(kind), 0.0))
    if best is not None and not scores[name(best)] < (1.0 - KERNEL_MIN_GAIN) * scores["idw"]:
        best = None  # a near tie keeps the interpolant that is exact at the samples
    chosen = build(best, brdf)
    return chosen, {"method": chosen.description, "chosen": name(best), "held_out_render_rmse": scores,
                    "split": f"20 % of the valid samples held out, seed {seed}"}


def with_interpolator(brdf: MeasuredBrdf, k: int = 8) -> MeasuredBrdf:
    """``brdf`` with the interpolant :func:`choose_interpolant` keeps as its evaluator when it has none (a copy),
    else ``brdf`` itself. The copy records the choice in ``source.extra["evaluator"]`` (one line) and
    ``source.extra["interpolant"]`` (the candidates' held-out errors). ``k``: the IDW candidate's neighbours."""
    if brdf.evaluator is not None:
        return brdf
    interp, choice = choose_interpolant(brdf, k=k)
    best = choice["held_out_render_rmse"].get(choice["chosen"])
    line = interp.description + (f"; chosen by held-out render_rmse {best:.3g} among {len(choice['held_out_render_rmse'])} "
                                 f"candidates ({choice['split']})" if best is not None else "")
    source = replace(brdf.source, extra={**brdf.source.extra, "evaluator": line, "interpolant": choice})
    return replace(brdf, evaluator=interp, source=source)
