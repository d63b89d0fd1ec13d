"""BRDF-space error measures, one definition each (DESIGN.md §8).

All take the estimate ``f_hat`` and the truth ``f`` as (N, C) arrays in 1/sr,
the incident directions ``wi`` (N, 3) for the cosine, and optional weights
(N,) and validity mask (N,). Invalid samples are ignored; channels are pooled.

:func:`render_rmse` is the error that drives fits and choices: the error of
reflected radiance relative to the material's own brightness, weighted the
way a lit, viewed surface meets direction pairs. It ranks fits the way the
verifier's rendered FLIP does (``usdbrdf bench`` reports the Spearman
correlation of the two; docs/accuracy.md), which log_rmse and cos_nrmse do
not: ln(1 + f cosθ_i) is nearly linear on a dark material, and the
cosine-weighted error of a Fresnel lobe is dominated by grazing samples.
"""

from __future__ import annotations

import numpy as np

__all__ = ["log_rmse", "cos_nrmse", "rel_rmse", "render_rmse", "render_eps", "render_weights", "brdf_errors",
           "REL_FLOOR", "RENDER_EPS", "RENDER_EPS_QUANTILE"]

#: Samples whose true value is below this fraction of the channel's maximum
#: are left out of :func:`rel_rmse` (relative error is meaningless near zero).
REL_FLOOR = 1e-3


#: ε of :func:`render_rmse` as a fraction of the :data:`RENDER_EPS_QUANTILE` quantile of the material's
#: reflected radiance f cosθ_i over the pairs a render meets (:func:`render_eps`).
RENDER_EPS = 0.1
#: The quantile of f cosθ_i that :data:`RENDER_EPS` scales. HDR-FLIP brackets exposures from the
#: image's brightest pixel down to its median, and with the background counted the median lies in the
#: darker quarter of the object, so radiance down to a fraction of that level is seen.
RENDER_EPS_QUANTILE = 0.25


def _prepare(f_hat, f, wi, weights, valid):
    """(f̂, f) as (C, N) planes, cosθ_i and the weights as (N,), without invalid or weightless samples.

    Channel planes, not (N, C) rows: a (N, C) array times an (N, 1) one runs numpy's inner loop over C
    values per sample, about 20× slower than a plane times an (N,) vector."""
    f_hat = np.asarray(f_hat, dtype=np.float64)
    f = np.asarray(f, dtype=np.float64)
    if f_hat.ndim == 1:
        f_hat = f_hat[:, None]
    if f.ndim == 1:
        f = f[:, None]
    if f_hat.shape != f.shape:
        raise ValueError(f"shapes differ: estimate {f_hat.shape}, truth {f.shape}")
    n = f.shape[0]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    m = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    m = m & np.all(np.isfinite(f), axis=1) & (w > 0)
    cos = np.clip(np.asarray(wi, dtype=np.float64)[:, 2], 0.0, 1.0)
    if not m.all():
        f_hat, f, cos, w = f_hat[m], f[m], cos[m], w[m]
    return np.ascontiguousarray(f_hat.T), np.ascontiguousarray(f.T), cos, w


def log_rmse(f_hat, f, wi, weights=None, valid=None) -> float:
    """Weighted RMS of ln(1 + f̂ cosθ_i) − ln(1 + f cosθ_i) (Löw et al. 2012, eq. 11).

    Negative values are clamped to 0 inside the logarithm.
    """
    return _log_rmse(*_prepare(f_hat, f, wi, weights, valid))


def _log_rmse(fh, ft, cos, w) -> float:
    if ft.size == 0:
        return float("nan")
    d = np.log1p(np.maximum(fh, 0) * cos) - np.log1p(np.maximum(ft, 0) * cos)
    return float(np.sqrt(np.sum(w * d * d) / (d.shape[0] * np.sum(w))))


def cos_nrmse(f_hat, f, wi, weights=None, valid=None) -> float:
    """sqrt(Σ w ((f̂ − f) cosθ_i)² / Σ w (f cosθ_i)²): cosine-weighted error relative to the signal."""
    return _cos_nrmse(*_prepare(f_hat, f, wi, weights, valid))


def _cos_nrmse(fh, ft, cos, w) -> float:
    num = np.sum(w * ((fh - ft) * cos) ** 2)
    den = np.sum(w * (ft * cos) ** 2)
    return float(np.sqrt(num / den)) if den > 0 else (0.0 if num == 0 else float("inf"))


def rel_rmse(f_hat, f, wi=None, weights=None, valid=None, floor: float = REL_FLOOR) -> float:
    """Weighted RMS of (f̂ − f)/f over samples with f > ``floor`` × (channel maximum)."""
    n = np.asarray(f).shape[0]
    return _rel_rmse(*_prepare(f_hat, f, np.zeros((n, 3)) if wi is None else wi, weights, valid), floor=floor)


def _rel_rmse(fh, ft, cos, w, floor: float = REL_FLOOR) -> float:
    if ft.size == 0:
        return float("nan")
    keep = ft > floor * np.max(ft, axis=1, keepdims=True)
    if not np.any(keep):
        return float("nan")
    r = (fh - ft) / np.where(keep, ft, 1.0)
    w = np.broadcast_to(w, r.shape)
    return float(np.sqrt(np.sum(w[keep] * r[keep] ** 2) / np.sum(w[keep])))


def render_weights(wi, wo, weights=None) -> np.ndarray:
    """w · cosθ_i · cosθ_o (N,): how often a lit, viewed surface meets each pair.

    ``weights`` is each pair's measure (dω_i dω_o, as in
    :attr:`usdbrdf.samples.MeasuredBrdf.weights`; 1 if None). Irradiance falls
    with cosθ_i and a surface covers image area in proportion to cosθ_o, so a
    render sees pairs with density ∝ cosθ_i cosθ_o: pairs drawn from that
    density (:func:`usdbrdf.factor.sampling.render_pairs`) carry equal weights.
    """
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    w = np.ones(len(wi)) if weights is None else np.asarray(weights, dtype=np.float64)
    return w * np.clip(wi[:, 2], 0.0, 1.0) * np.clip(wo[:, 2], 0.0, 1.0)


def render_eps(f, wi, weights=None, valid=None) -> float:
    """ε of :func:`render_rmse`: :data:`RENDER_EPS` × the weighted :data:`RENDER_EPS_QUANTILE` quantile of
    f cosθ_i (channel mean) over the samples.

    A property of the truth ``f`` alone, so that training and held-out errors
    of one material share it (pass it to :func:`render_rmse` explicitly). A
    low quantile, not the mean: on a glossy material the mean is the
    highlight's, and the body — most of the pixels — would fall below ε.
    """
    _, ft, cos, w = _prepare(f, f, wi, weights, valid)
    return _render_eps(ft, cos, w)


def _render_eps(ft, cos, w) -> float:
    if ft.size == 0 or not np.sum(w) > 0:
        return float("nan")
    radiance = np.mean(np.maximum(ft, 0.0), axis=0) * cos
    weight = w
    order = np.argsort(radiance, kind="stable")
    cum = np.cumsum(weight[order])
    level = float(radiance[order][min(np.searchsorted(cum, RENDER_EPS_QUANTILE * cum[-1]), len(cum) - 1)])
    if not level > 0:  # a mostly black material: fall back to a fraction of its mean
        level = float(np.sum(weight * radiance) / np.sum(weight)) * RENDER_EPS_QUANTILE
    return RENDER_EPS * level if level > 0 else 1e-12


def render_rmse(f_hat, f, wi, weights=None, valid=None, eps: float | None = None) -> float:
    """Weighted RMS of ln(ε + f̂ cosθ_i) − ln(ε + f cosθ_i), channels pooled: the render-weighted error.

    f cosθ_i is the radiance the surface reflects towards the viewer per unit
    irradiance from wi; a difference of logarithms is a relative error, which
    is how an exposure-adapted viewer (and FLIP) judges brightness, and ε —
    :func:`render_eps`, a fraction of the material's darker reflected
    radiance unless given — keeps radiance that is dark next to the material's
    own brightness from counting. Weights should be :func:`render_weights`
    (the sample measure times cosθ_i cosθ_o); negative values count as 0.
    """
    return _render_rmse(*_prepare(f_hat, f, wi, weights, valid), eps=eps)


def _render_rmse(fh, ft, cos, w, eps: float | None = None) -> float:
    if ft.size == 0:
        return float("nan")
    if eps is None:
        eps = _render_eps(ft, cos, w)
    d = np.log(eps + np.maximum(fh, 0) * cos) - np.log(eps + np.maximum(ft, 0) * cos)
    return float(np.sqrt(np.sum(w * d * d) / (d.shape[0] * np.sum(w))))


def render_rmse_channels(f_hat, f, wi, weights=None, valid=None, eps: float | None = None) -> np.ndarray:
    """(C,) :func:`render_rmse` of each channel alone (one ε for all, the pooled one unless given); the pooled
    value is the root mean square of these."""
    fh, ft, cos, w = _prepare(f_hat, f, wi, weights, valid)
    if ft.size == 0:
        return np.full(ft.shape[0], np.nan)
    if eps is None:
        eps = _render_eps(ft, cos, w)
    d = np.log(eps + np.maximum(fh, 0) * cos) - np.log(eps + np.maximum(ft, 0) * cos)  # (C, N) planes
    return np.sqrt(np.sum(w * d * d, axis=1) / np.sum(w))


def brdf_errors(f_hat, f, wi, weights=None, valid=None, wo=None, eps: float | None = None) -> dict[str, float]:
    """All BRDF-space errors as a dict with the report keys.

    ``render_rmse`` is included when ``wo`` is given; it weights the samples by
    :func:`render_weights` (``weights`` times cosθ_i cosθ_o).
    """
    prepared = _prepare(f_hat, f, wi, weights, valid)  # once for the three that share the weights
    out = {"log_rmse": _log_rmse(*prepared), "cos_nrmse": _cos_nrmse(*prepared), "rel_rmse": _rel_rmse(*prepared)}
    if wo is not None:
        out["render_rmse"] = _render_rmse(*_prepare(f_hat, f, wi, render_weights(wi, wo, weights), valid), eps=eps)
    return out


def held_out_render_errors(models: dict, held) -> dict:
    """Render-weighted error of each model (name → ``evaluate(wi, wo)``) on held-out samples ``held`` (a
    MeasuredBrdf), all with the held-out samples' one ε (:func:`render_eps`): name → ``render_rmse`` pooled,
    ``per_channel`` and the sample count."""
    keep = held.valid & (held.weights > 0)
    wi, wo, f = held.wi[keep], held.wo[keep], held.values[keep]
    w = render_weights(wi, wo, held.weights[keep])
    eps = render_eps(f, wi, w)
    out = {}
    for name, evaluate in models.items():
        with np.errstate(all="ignore"):
            per = render_rmse_channels(np.asarray(evaluate(wi, wo), dtype=np.float64), f, wi, w, eps=eps)
        out[name] = {"render_rmse": float(np.sqrt(np.mean(np.square(per)))), "per_channel": [float(v) for v in per],
                     "samples": int(keep.sum())}
    return out
