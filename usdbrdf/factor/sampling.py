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
analytic model) at :func:`render_pairs` — wi and wo drawn independently from
the cosine-weighted hemisphere, seeded — and keeps the raw samples of
scattered formats, which have no evaluation of their own beyond
interpolation. Resampled pairs carry the measure weight π²/(n cosθ_i
cosθ_o) of that density, so :func:`~usdbrdf.metrics.render_weights` gives
them all the same weight π²/n.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .. import geometry as _g
from ..errors import InputError
from ..samples import MeasuredBrdf

__all__ = ["render_pairs", "fit_samples", "DEFAULT_FIT_SAMPLES", "RESAMPLED_FORMATS"]

#: Pairs drawn from an evaluator for a fit (the log solve of 64² pgp has 8,192 unknowns per channel).
DEFAULT_FIT_SAMPLES = 120_000

#: Formats whose evaluator is the measurement's own (not an interpolation of scattered points).
RESAMPLED_FORMATS = ("rgl", "merl", "utia", "analytic")

#: Smallest cosine of a drawn direction (a pair at the very horizon renders as nothing).
_MIN_COS = 1e-4


def render_pairs(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``count`` pairs (wi, wo), each (count, 3), drawn from cosθ_i cosθ_o / π² (seeded)."""
    if not isinstance(count, (int, np.integer)) or count < 1:
        raise InputError(f"sample count must be a positive integer, got {count!r}")
    rng = np.random.default_rng(seed)
    wi = _g.cosine_hemisphere(int(count), rng)
    wo = _g.cosine_hemisphere(int(count), rng)
    for w in (wi, wo):
        w[:, 2] = np.maximum(w[:, 2], _MIN_COS)
    return _g.normalize(wi), _g.normalize(wo)


def fit_samples(brdf: MeasuredBrdf, count: int = DEFAULT_FIT_SAMPLES, seed: int = 0) -> tuple[MeasuredBrdf, str]:
    """(samples to fit, how they were made): render-distributed pairs of the evaluator, or the raw samples.

    Resampling applies to formats in :data:`RESAMPLED_FORMATS` with an
    evaluator; their pairs are invalid where the evaluation is not finite.
    Other measurements are returned as they are, with the method
    ``"raw samples"``.
    """
    fmt = brdf.source.format
    if not (brdf.can_evaluate and fmt in RESAMPLED_FORMATS):
        return brdf, "raw samples"
    wi, wo = render_pairs(count, seed)
    values = np.asarray(brdf.evaluate(wi, wo), dtype=np.float64).reshape(len(wi), -1)
    if values.shape[1] != brdf.num_channels:
        raise InputError(f"{brdf.source.path or fmt}: evaluator returned {values.shape[1]} channels, "
                         f"expected {brdf.num_channels}")
    valid = np.all(np.isfinite(values), axis=1)
    values = np.where(valid[:, None], values, 0.0)
    weights = (math.pi ** 2 / count) / (wi[:, 2] * wo[:, 2])
    out = replace(brdf, wi=wi, wo=wo, values=values, weights=weights, valid=valid)
    return out, f"{count} render-distributed pairs of the {fmt} evaluator (seed {seed})"
