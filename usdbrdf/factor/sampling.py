"""The samples a fit sees: direction pairs spread the way renders use them.

A measurement file samples directions the way its instrument did: an RGL
file at 8 incidence angles, a MERL table on a (θ_h, θ_d, φ_d) grid that puts
a million cells near the specular peak. A render meets pairs differently:
irradiance falls with cosθ_i and a surface covers image area in proportion
to cosθ_o, so pairs arrive with density ∝ cosθ_i cosθ_o over both
hemispheres (:func:`usdbrdf.metrics.render_weights`). Fitted to the raw
points only, factors are free between the file's incidence angles, and that
is where renders look (held out midway between the eight RGL incidences, a
pgp fit of a vinyl reached cos_nrmse 8.5 against 0.006 on its training
points).

:func:`fit_samples` therefore resamples every measurement that has an
evaluator (RGL's tensor evaluation, MERL's cells, UTIA's bilinear table, an
analytic model) at :func:`render_pairs` — a seeded mixture of pairs drawn
from cosθ_i cosθ_o and pairs concentrated near the specular peak — and keeps
the raw samples of scattered formats, which have no evaluation of their own
beyond interpolation. Resampled pairs carry the measure weight 1/(n · the
mixture density), so :func:`~usdbrdf.metrics.render_weights` turns them into
importance weights of the render density.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .. import geometry as _g
from ..errors import InputError
from ..samples import MeasuredBrdf

__all__ = ["render_pairs", "fit_samples", "has_dense_evaluator", "DEFAULT_FIT_SAMPLES", "RESAMPLED_FORMATS", "SPECULAR_FRACTION",
           "SPECULAR_S_MAX"]

#: Pairs drawn from an evaluator for a fit (the log solve of 64² pgp has 8,192 unknowns per channel).
DEFAULT_FIT_SAMPLES = 80_000

#: Formats whose evaluator is the measurement's own (not an interpolation of scattered points).
RESAMPLED_FORMATS = ("rgl", "merl", "utia", "analytic")

#: Share of the fit pairs drawn near the specular peak (:func:`render_pairs`).
SPECULAR_FRACTION = 0.5
#: The specular strategy draws θ_h up to (π/2) · SPECULAR_S_MAX² (30°).
SPECULAR_S_MAX = math.sqrt(1.0 / 3.0)

#: Smallest cosine of a drawn direction (a pair at the very horizon renders as nothing).
_MIN_COS = 1e-4


def _specular_density(wi, wo):
    """Density (per dω_i dω_o) of the specular strategy at pairs: wo cosine-weighted, h with
    s = sqrt(θ_h / (π/2)) uniform in [0, SPECULAR_S_MAX] and φ_h uniform, wi = reflect(wo, h)."""
    h = _g.half_vector(wi, wo)
    theta_h, _ = _g.to_spherical(h)
    s = np.sqrt(np.clip(theta_h / (0.5 * math.pi), 0.0, 1.0))
    inside = (s < SPECULAR_S_MAX) & (s > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        p_theta = 1.0 / (SPECULAR_S_MAX * math.pi * s)  # θ_h = (π/2) s², dθ_h/ds = π s
        p_h = p_theta / (2.0 * math.pi * np.sin(theta_h))
        p_wi = p_h / (4.0 * np.abs(np.sum(wo * h, axis=-1)))
        p = np.clip(wo[:, 2], 0.0, 1.0) / math.pi * p_wi
    return np.where(inside & np.isfinite(p), p, 0.0)


def render_pairs(count: int, seed: int = 0, specular_fraction: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``count`` pairs (wi, wo), each (count, 3), and their measure weights (count,) (seeded).

    A fraction ``1 − specular_fraction`` of the pairs is drawn from
    cosθ_i cosθ_o / π²; the rest concentrates on the specular peak (wo
    cosine-weighted, θ_h with uniform s = sqrt(θ_h / (π/2)) below
    :data:`SPECULAR_S_MAX`, wi the mirror of wo about h), which renders meet
    rarely but show most: a sharp lobe a few texels of g wide needs its
    samples. The weights are 1 / (count · mixture density), the measure each
    pair stands for (dω_i dω_o), so :func:`usdbrdf.metrics.render_weights`
    turns them into unbiased importance weights of the render density. A
    specular draw mirrored below the horizon is dropped (its pair has value
    0), so slightly fewer than ``count`` pairs may come back.
    """
    if not isinstance(count, (int, np.integer)) or count < 1:
        raise InputError(f"sample count must be a positive integer, got {count!r}")
    if not 0.0 <= specular_fraction < 1.0:
        raise InputError(f"specular_fraction must lie in [0, 1), got {specular_fraction!r}")
    rng = np.random.default_rng(seed)
    n_spec = int(round(count * specular_fraction))
    n_cos = int(count) - n_spec
    wi = _g.cosine_hemisphere(n_cos, rng)
    wo = _g.cosine_hemisphere(n_cos, rng)
    if n_spec:
        wo_s = _g.cosine_hemisphere(n_spec, rng)
        s = SPECULAR_S_MAX * rng.random(n_spec)
        h = _g.from_spherical(0.5 * math.pi * s * s, 2.0 * math.pi * rng.random(n_spec))
        wi_s = _g.reflect(wo_s, h)
        above = wi_s[:, 2] > _MIN_COS  # a mirror below the horizon is a pair of value 0: dropped, not redrawn
        wi, wo = np.concatenate([wi, wi_s[above]]), np.concatenate([wo, wo_s[above]])
    for w in (wi, wo):
        w[:, 2] = np.maximum(w[:, 2], _MIN_COS)
    wi, wo = _g.normalize(wi), _g.normalize(wo)
    density = (1.0 - specular_fraction) * wi[:, 2] * wo[:, 2] / math.pi ** 2
    if n_spec:
        density = density + specular_fraction * _specular_density(wi, wo)
    return wi, wo, 1.0 / (count * density)


def has_dense_evaluator(brdf: MeasuredBrdf) -> bool:
    """Whether ``brdf`` evaluates anywhere by its format's own definition (:data:`RESAMPLED_FORMATS`), not by an
    interpolation of scattered points: such data is resampled for the fit and rendered as the reference."""
    return bool(brdf.can_evaluate and brdf.source.format in RESAMPLED_FORMATS)


def fit_samples(brdf: MeasuredBrdf, count: int = DEFAULT_FIT_SAMPLES, seed: int = 0,
                specular_fraction: float = SPECULAR_FRACTION) -> tuple[MeasuredBrdf, str]:
    """(samples to fit, how they were made): render-distributed pairs of the evaluator, or the raw samples.

    Resampling applies to formats in :data:`RESAMPLED_FORMATS` with an
    evaluator; their pairs are invalid where the evaluation is not finite.
    Other measurements are returned as they are, with the method
    ``"raw samples"``.
    """
    fmt = brdf.source.format
    if not has_dense_evaluator(brdf):
        return brdf, "raw samples"
    wi, wo, weights = render_pairs(count, seed, specular_fraction)
    values = np.asarray(brdf.evaluate(wi, wo), dtype=np.float64).reshape(len(wi), -1)
    if values.shape[1] != brdf.num_channels:
        raise InputError(f"{brdf.source.path or fmt}: evaluator returned {values.shape[1]} channels, "
                         f"expected {brdf.num_channels}")
    valid = np.all(np.isfinite(values), axis=1)
    values = np.where(valid[:, None], values, 0.0)
    out = replace(brdf, wi=wi, wo=wo, values=values, weights=weights, valid=valid)
    return out, (f"{count} render-distributed pairs of the {fmt} evaluator ({specular_fraction:.0%} near the "
                 f"specular peak, seed {seed})")
