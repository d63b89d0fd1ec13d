"""Sums of factored lobes, fitted for what a render shows: :func:`fit_material`.

A pure product p·q·p cannot hold "diffuse body + sharp highlight": in log
space the highlight spans decades and the body only a few percent of them, so
the fit spends its factors on the highlight and the body goes dark. The ``d+``
layouts (:mod:`usdbrdf.factor.layouts`) add a diffuse body d(θ_i, θ_o) — and
optionally a second lobe — to the product. A sum has no logarithm linear in
its parts, so :func:`fit_material` initialises without luck and then fits
the whole sum jointly:

1. **Samples** (:func:`usdbrdf.factor.sampling.fit_samples`): pairs drawn
   the way renders meet them, from the format's evaluator where it has one;
   the raw samples of scattered formats. A second, independent draw (or a
   seeded held-out split of raw samples) is kept aside to judge.
2. **Diffuse estimate**: per channel, the :data:`DIFFUSE_QUANTILE` quantile of
   the values of the off-specular samples (θ_h > :data:`OFF_SPECULAR_DEG`):
   a low quantile, so the highlight's tail and noise do not lift it — the
   level, and per texel of d's ``theta_io`` grid the same quantile of the
   samples that fall in it (:func:`diffuse_map`): a body that darkens or
   brightens towards grazing starts with that shape.
3. **Log-space solve of the positive residual**: f − d, with every value at
   or below :data:`RESIDUAL_FLOOR` × the diffuse level raised to that level
   (the floor policy: the lobe's log fit sees the highlight and a flat tail
   at a level the body hides, never ln 0 and never noise below the body),
   fitted by :func:`usdbrdf.factor.factorize` with the samples' render
   weights; factors on :data:`SECOND_STAGE_PROJECTIONS` (e(θ_h, |φ_d|)) in a
   second solve on the quotient of the others (:func:`_staged_solve`).
   Without a diffuse term the product is fitted to f itself.
4. **Frame-free factors** (isotropic data): the isotropic layouts look p up
   by θ alone (``wo_radial``, ``wi_radial``), so no renderer's tangent changes
   the look; maps still looked up by one direction's azimuth (p on wi and wo,
   q on h of ``pqp``) are made rotationally symmetric (:func:`isotropic_frame`).
   **Storable range**: each factor texture's texels are kept within
   :data:`LOG_RANGE` (natural-log units) of its largest, so that half-float
   storage neither flushes texels to zero nor overflows
   (:func:`bound_range`); what the bound removes is below the body anyway.
5. **Joint refinement** (:func:`usdbrdf.factor.refine.refine`, jaxopt
   L-BFGS-B) of every texture on at most :data:`REFINE_SAMPLES` of the fit
   samples with the render-weighted loss of
   :func:`usdbrdf.metrics.render_rmse`, then the range bound again. It is
   kept only if it lowers the judge's score (``judge``: ``convert`` passes
   the FLIP of a probe render, :mod:`usdbrdf.verify.probe`) or, without a
   judge, the held-out render error; otherwise the initialisation is
   returned (``diagnostics["refine"]["accepted"]``). The refined maps are
   made frame-free again before they are judged.

Every error in the diagnostics is measured on what the asset will hold:
textures rounded to half float (:func:`as_stored`).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import replace
from typing import Callable, Mapping

import numpy as np

from .. import geometry as _g
from ..errors import InputError
from ..metrics import brdf_errors, render_eps, render_weights
from ..samples import MeasuredBrdf, seeded_subset
from .fit import DEFAULT_SMOOTHNESS, factorize
from .layouts import Layout, get_layout
from .layouts import layouts as registered_layouts
from .model import Factorization
from .sampling import DEFAULT_FIT_SAMPLES, fit_samples

__all__ = [
    "fit_material",
    "diffuse_estimate",
    "bound_range",
    "as_stored",
    "held_out_samples",
    "held_out_part",
    "with_prior",
    "measured_part",
    "table_reference",
    "PRIOR_SAMPLES",
    "PRIOR_WEIGHT",
    "PRIOR_FADE",
    "DIFFUSE_QUANTILE",
    "OFF_SPECULAR_DEG",
    "RESIDUAL_FLOOR",
    "LOG_RANGE",
    "REFINE_SAMPLES",
    "REFINE_MAXITER",
    "HELD_OUT_SAMPLES",
    "auto_material",
    "refit_on_all_samples",
    "DEFAULT_BUDGET",
]

#: Quantile of the off-specular values that estimates the diffuse body.
DIFFUSE_QUANTILE = 0.2
#: Fewest off-specular samples a texel of :func:`diffuse_map` needs for its own quantile.
DIFFUSE_MIN_CELL = 24
#: Samples with θ_h above this many degrees count as off-specular for the diffuse estimate.
OFF_SPECULAR_DEG = 30.0
#: The residual's log fit raises values below this fraction of the diffuse level to it.
RESIDUAL_FLOOR = 0.25
#: Largest ln(max texel / texel) a factor texture keeps (e^-16 ≈ 1.1e-7: half float's subnormal range).
LOG_RANGE = 16.0
#: Fit samples the joint refinement uses at most (a seeded subset).
REFINE_SAMPLES = 30_000
#: L-BFGS iterations of the joint refinement.
REFINE_MAXITER = 150
#: Pairs of the independent held-out draw (evaluator formats).
HELD_OUT_SAMPLES = 20_000

Progress = Callable[[str, float], None]
#: A score of a factorization as the asset stores it (:func:`as_stored`), lower is better (see ``judge`` of
#: :func:`fit_material`).
Judge = Callable[[Factorization], float]


def held_out_samples(brdf: MeasuredBrdf, samples: int = DEFAULT_FIT_SAMPLES, seed: int = 0,
                     held_out: int = HELD_OUT_SAMPLES) -> tuple[MeasuredBrdf, MeasuredBrdf, str]:
    """(fit samples, held-out samples, how they were made) of a measurement.

    With an evaluator: two independent render-distributed draws (seeds
    ``seed`` and ``seed + 1``). Raw samples: a seeded 80/20 split
    (:func:`usdbrdf.samples.holdout_split`), the fit part with the pseudo-samples of
    a smooth prior added (:func:`with_prior`); the held-out part is only measured samples.
    """
    data, method = fit_samples(brdf, samples, seed)
    held, _ = held_out_part(brdf, seed, held_out)
    if data is not brdf:
        return data, held, method
    from ..samples import holdout_split

    fit, prior = with_prior(brdf.subset(holdout_split(brdf, 0.2, seed)[0]), seed)
    return fit, held, method + f" (80 % fit, 20 % held out, seed {seed}){prior}"


def held_out_part(brdf: MeasuredBrdf, seed: int = 0, held_out: int = HELD_OUT_SAMPLES) -> tuple[MeasuredBrdf, str]:
    """The held-out samples of :func:`held_out_samples` and how they were made, without drawing (or adding a
    prior to) the fit samples: for judging a finished fit on the samples it never saw."""
    from .sampling import has_dense_evaluator

    if has_dense_evaluator(brdf):
        held, method = fit_samples(brdf, held_out, seed + 1)
        return held, method
    from ..samples import holdout_split

    return brdf.subset(holdout_split(brdf, 0.2, seed)[1]), f"raw samples (20 % held out, seed {seed})"


#: Pseudo-samples of :func:`with_prior` (render-distributed pairs, :func:`usdbrdf.factor.sampling.render_pairs`).
PRIOR_SAMPLES = 20_000
#: Their total render weight as a fraction of the measured samples', where no measured sample is near.
PRIOR_WEIGHT = 0.1
#: A pseudo-sample's weight fades to nothing as its distance to the nearest measured sample (in the
#: interpolation's embedding, :func:`usdbrdf.interpolate.isotropic_embedding`) falls below this many times the
#: samples' own median spacing.
PRIOR_FADE = 4.0


def measured_part(fit: MeasuredBrdf) -> MeasuredBrdf:
    """``fit`` without the pseudo-samples :func:`with_prior` appended (itself when it has none)."""
    extra = int(fit.source.extra.get("prior_samples", 0))
    if not extra:
        return fit
    keep = np.zeros(fit.count, dtype=bool)
    keep[: fit.count - extra] = True
    return fit.subset(keep)


def table_reference(brdf: MeasuredBrdf, fit: MeasuredBrdf) -> MeasuredBrdf:
    """What a residual table is the ratio to: the measurement's own evaluator where it has a dense one, else
    the measured fit samples (interpolated), never the held-out ones, so that their error stays honest."""
    from .sampling import has_dense_evaluator

    return brdf if has_dense_evaluator(brdf) else measured_part(fit)


def with_prior(fit: MeasuredBrdf, seed: int = 0) -> tuple[MeasuredBrdf, str]:
    """``fit`` plus :data:`PRIOR_SAMPLES` pseudo-samples of a smooth prior fitted to it — UsdPreviewSurface's
    GGX (:func:`usdbrdf.ggx_fit.fit_ggx`, the fallback's model) — and a note for the method line.

    Measured samples leave most texels of a sparse goniometer run untouched, and the log solve's smoothness
    alone extrapolates them without bound (a sparse paint reached 1e14 /sr). The pseudo-samples tie those
    texels to the prior: each weighs 1 − exp(−(d / (PRIOR_FADE · spacing))²) of its share, d its distance to
    the nearest measured sample, so where the data speaks the data decides, and where it is silent the
    prior does, with :data:`PRIOR_WEIGHT` of the data's render weight in all. The prior's values are capped by
    the samples' largest in each channel; data without a positive value gets no prior.
    """
    from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]  (compiled, no stub)

    from ..ggx_fit import fit_ggx
    from ..interpolate import anisotropic_embedding, isotropic_embedding
    from .sampling import SPECULAR_FRACTION, render_pairs

    keep = fit.valid & (fit.weights > 0)
    top = np.max(np.where(keep[:, None], fit.values, 0.0), axis=0, initial=0.0)  # (C,) the data's largest
    if np.count_nonzero(keep) < 16 or PRIOR_WEIGHT <= 0 or not np.any(top > 0):
        return fit, ""
    prior = fit_ggx(seeded_subset(fit, 20_000, seed, keep), model="preview", tol=1e-10)
    wi, wo, measure = render_pairs(PRIOR_SAMPLES, seed + 7, SPECULAR_FRACTION)
    # never above what the samples show, channel by channel (a black channel stays black)
    values = np.minimum(np.asarray(prior.evaluate(wi, wo), dtype=np.float64).reshape(len(wi), -1), top)
    embed = isotropic_embedding if fit.isotropic else anisotropic_embedding
    points = embed(fit.wi[keep], fit.wo[keep])
    tree = cKDTree(points)
    spacing = float(np.median(tree.query(points, k=2)[0][:, 1]))
    near, _ = tree.query(embed(wi, wo))
    fade = 1.0 - np.exp(-(near / max(PRIOR_FADE * spacing, 1e-9)) ** 2)
    real = float(render_weights(fit.wi[keep], fit.wo[keep], fit.weights[keep]).sum())
    pseudo = render_weights(wi, wo, measure)
    weights = measure * fade * (PRIOR_WEIGHT * real / max(float(pseudo.sum()), 1e-300))
    ok = np.all(np.isfinite(values), axis=1) & (weights > 0)
    out = replace(fit, wi=np.concatenate([fit.wi, wi[ok]]), wo=np.concatenate([fit.wo, wo[ok]]),
                  values=np.concatenate([fit.values, np.maximum(values[ok], 0.0)]),
                  weights=np.concatenate([fit.weights, weights[ok]]),
                  valid=np.concatenate([fit.valid, np.ones(int(ok.sum()), dtype=bool)]),
                  source=replace(fit.source, extra={**fit.source.extra, "prior_samples": int(ok.sum())}))
    return out, (f"; with {int(ok.sum())} pseudo-samples of a GGX prior fitted to them ({PRIOR_WEIGHT:.0%} of "
                 f"their weight where no sample is near)")


def diffuse_estimate(brdf: MeasuredBrdf) -> np.ndarray:
    """(C,) robust diffuse level in 1/sr: the low quantile of the off-specular values (module docstring, step 2)."""
    keep = brdf.valid & (brdf.weights > 0)
    theta_h, _, _, _ = _g.rusinkiewicz(brdf.wi[keep], brdf.wo[keep])
    off = theta_h > math.radians(OFF_SPECULAR_DEG)
    values = brdf.values[keep][off] if np.count_nonzero(off) >= 16 else brdf.values[keep]
    if values.shape[0] == 0:
        return np.zeros(brdf.num_channels)
    return np.maximum(np.quantile(values, DIFFUSE_QUANTILE, axis=0), 0.0)


def diffuse_map(brdf: MeasuredBrdf, n: int, level: np.ndarray) -> np.ndarray:
    """(n, n, C) diffuse body on the ``theta_io`` grid: per texel, the :data:`DIFFUSE_QUANTILE` quantile of the
    off-specular values whose (s, t) falls in it; texels with fewer than :data:`DIFFUSE_MIN_CELL` such
    samples take the nearest such texel of their row (θ_min), else of their column (θ_max), else ``level``.

    The body of a real material is not constant: it darkens or brightens towards grazing angles
    (Fresnel transmission, retro-reflection), which a constant start leaves to the refinement.
    """
    from .projections import get_projection

    keep = brdf.valid & (brdf.weights > 0)
    wi, wo, values = brdf.wi[keep], brdf.wo[keep], brdf.values[keep]
    theta_h, _, _, _ = _g.rusinkiewicz(wi, wo)
    off = theta_h > math.radians(OFF_SPECULAR_DEG)
    st = np.asarray(get_projection("theta_io")(wi[off], wo[off]))
    i = np.clip((st[:, 0] * n).astype(int), 0, n - 1)
    j = np.clip((st[:, 1] * n).astype(int), 0, n - 1)
    cell = j * n + i
    out = np.full((n * n, values.shape[1]), np.nan)
    order = np.argsort(cell, kind="stable")
    cells, starts = np.unique(cell[order], return_index=True)
    bounds = np.append(starts, len(order))
    vals = values[off][order]
    for c, a, b in zip(cells, bounds[:-1], bounds[1:]):
        if b - a >= DIFFUSE_MIN_CELL:
            out[c] = np.quantile(vals[a:b], DIFFUSE_QUANTILE, axis=0)
    out = out.reshape(n, n, -1)
    own = np.isfinite(out[..., 0])
    for axis in (1, 0):  # along the row (θ_min) first, then along the column (θ_max)
        for k in range(n):
            line = out[k] if axis == 1 else out[:, k]
            filled = np.flatnonzero(own[k] if axis == 1 else own[:, k])
            for m in range(n):
                if not np.isfinite(line[m, 0]) and len(filled):
                    line[m] = line[filled[np.argmin(np.abs(filled - m))]]
    out[~np.isfinite(out[..., 0])] = level
    return np.maximum(out, 0.0)


def bound_range(fact: Factorization, log_range: float = LOG_RANGE) -> Factorization:
    """The factorization with every factor texture's texels raised to at least e^-log_range × its largest.

    Per texture and channel. Keeps the range storable in half float
    (normal range 6.1e-5 … 65504, subnormals to 6e-8, after the writer's
    per-texture scale) instead of flushing texels to zero.
    """
    tex = dict(fact.textures)
    changed = False
    for spec in fact.layout.factor_textures:
        a = tex[spec.name]
        top = a.max(axis=(0, 1), keepdims=True)
        low = top * math.exp(-log_range)
        if np.any(a < low):
            tex[spec.name] = np.maximum(a, low)
            changed = True
    return replace_textures(fact, tex) if changed else fact


def frame_dependent_textures(layout: Layout) -> list[str]:
    """Textures looked up only through parabolic maps of one direction in the shading frame (``wi``, ``wo``,
    ``h``): turning the tangent about the normal turns their lookups about the map's centre."""
    from .projections import get_projection

    uses: dict[str, list] = {}
    for term in (*layout.terms, *layout.additive):
        uses.setdefault(term.texture, []).append(get_projection(term.projection))
    return [name for name, projs in uses.items()
            if all(p.layout == "parabolic" and not p.isotropic for p in projs)]


def radial_profile(texture: np.ndarray, log: bool = True) -> np.ndarray:
    """``texture`` (n, n, C) made a function of the distance from the map's centre alone: per ring of width
    2/n (one texel) the mean (of the logarithm, for positive factors), interpolated back to every texel."""
    n = texture.shape[0]
    uv = 2.0 * _g.texel_centers(n) - 1.0
    r = np.sqrt((uv * uv).sum(axis=-1)).ravel()
    ring = np.minimum((r * n / 2.0).astype(int), int(np.ceil(r.max() * n / 2.0)))
    flat = texture.reshape(n * n, -1).astype(np.float64)
    vals = np.log(np.maximum(flat, 1e-300)) if log else flat
    rings = np.unique(ring)
    centre = np.array([r[ring == k].mean() for k in rings])
    mean = np.stack([vals[ring == k].mean(axis=0) for k in rings])
    out = np.stack([np.interp(r, centre, mean[:, c]) for c in range(flat.shape[1])], axis=-1)
    return (np.exp(out) if log else out).reshape(texture.shape)


#: Projections whose s axis is sqrt(θ_h / (π/2)) and t axis an azimuth φ_d: at θ_h = 0 (h the normal) φ_d is
#: not a property of the configuration, only of the frame it is measured in.
PHI_D_PROJECTIONS = ("theta_h_phi_d", "theta_h_abs_phi_d")


def phi_d_textures(layout: Layout) -> list[str]:
    """Textures looked up only through :data:`PHI_D_PROJECTIONS`."""
    uses: dict[str, set] = {}
    for term in (*layout.terms, *layout.additive):
        uses.setdefault(term.texture, set()).add(term.projection)
    return [name for name, projs in uses.items() if projs <= set(PHI_D_PROJECTIONS)]


def isotropic_frame(fact: Factorization) -> Factorization:
    """``fact`` with every :func:`frame_dependent_textures` texture made rotationally symmetric
    (:func:`radial_profile`): for an isotropic material the asset then renders the same whatever tangent a
    renderer picks. A fit leaves them symmetric only up to its noise: 7–25 % between azimuths at 45° on the
    RGL files' p maps, which made Storm (an arbitrary tangent) and the verifier (the mesh's) disagree.
    Likewise the θ_h = 0 column of every :func:`phi_d_textures` texture is made one value for every φ_d (its
    mean, of the logarithm for positive factors), as :func:`usdbrdf.factor.table.cell_means` makes the table's:
    an isotropic BRDF does not see φ_d where h is the normal, and the pixels at a highlight's centre, whose φ_d
    turns from one to the next, drew a sparse fit's noise along φ_d there as a dark dot (vch_plane8)."""
    names = frame_dependent_textures(fact.layout)
    azimuthal = phi_d_textures(fact.layout)
    if not names and not azimuthal:
        return fact
    additive = {t.name for t in fact.layout.additive_textures}
    tex = dict(fact.textures)
    for name in names:
        tex[name] = radial_profile(tex[name], log=name not in additive)
    for name in azimuthal:
        t = np.array(tex[name], dtype=np.float64)
        column = t[:, 0]
        if name in additive:
            t[:, 0] = column.mean(axis=0)
        else:
            t[:, 0] = np.exp(np.log(np.maximum(column, 1e-300)).mean(axis=0))
        tex[name] = t
    return replace_textures(fact, tex)


def replace_textures(fact: Factorization, textures: Mapping, additive_scale: Mapping | None = None) -> Factorization:
    """A copy of ``fact`` with other textures (and additive scales)."""
    return Factorization(
        layout=fact.layout, textures=dict(textures), scale=fact.scale, channels=fact.channels,
        color_space=fact.color_space,
        additive_scale=dict(fact.additive_scale if additive_scale is None else additive_scale),
        settings=dict(fact.settings), diagnostics=dict(fact.diagnostics), source_sha256=fact.source_sha256)


def as_stored(fact: Factorization) -> Factorization:
    """``fact`` as an asset stores it: each texture divided by its per-channel storage scale
    (:meth:`Factorization.storage_scale`), rounded to half float, scaled back.

    Errors measured on this are the asset's, not the in-memory fit's.
    """
    tex = {}
    for name, a in fact.textures.items():
        s = fact.storage_scale(name)
        tex[name] = (a / s).astype(np.float16).astype(np.float64) * s
    return replace_textures(fact, tex)


def _errors(stored: Factorization, data: MeasuredBrdf, eps: float | None) -> dict:
    """brdf_errors (with render_rmse) of a stored factorization (:func:`as_stored`) on ``data``.

    ``eps`` None: render_rmse takes :func:`usdbrdf.metrics.render_eps` of ``data``.
    """
    keep = data.valid & (data.weights > 0)
    return brdf_errors(stored.evaluate(data.wi[keep], data.wo[keep]), data.values[keep], data.wi[keep],
                       data.weights[keep], wo=data.wo[keep], eps=eps)


#: Settings keys fit_material writes itself (the rest come from the log solve).
_OWN_SETTINGS = ("layout", "resolution", "method", "samples", "refine", "residual_floor", "diffuse_quantile",
                 "log_range", "seed", "auto")
#: Projections whose factors the log solve fits in a second stage, on the quotient of the others.
SECOND_STAGE_PROJECTIONS = ("theta_h_phi_d", "theta_h_abs_phi_d")


def _staged_solve(data: MeasuredBrdf, product: Layout, smoothness: float, backend: str, rotate, seed: int,
                  cache: dict | None = None, cache_key: tuple = ()) -> Factorization:
    """:func:`usdbrdf.factor.factorize` of ``product``, in two stages when it has factors on
    :data:`SECOND_STAGE_PROJECTIONS`.

    e(θ_h, φ_d) shares θ_h with g(θ_h, θ_d): any c(θ_h) moves between them at
    no cost, a gauge the joint solve converges through slowly (165 PCG
    iterations against 23 without e, 6× the time). Fitting the other factors
    first and e on the quotient f / (p g p) fixes that gauge — e holds only
    what (θ_h, θ_d) cannot — and costs two small solves.

    ``cache`` (with ``cache_key``, what else the input ``data`` depends on) keeps each single solve by its
    textures and terms: the first stage of ``d+pgep`` is the whole solve of ``d+pgp``, done once.
    """
    def solve(lay: Layout, values: MeasuredBrdf) -> Factorization:
        key = ("factorize", lay.textures, lay.terms, *cache_key)
        if cache is not None and key in cache:
            return replace(cache[key], layout=lay)
        result = factorize(values, lay, None, smoothness, backend, rotate_isotropic=rotate, seed=seed)
        if cache is not None:
            cache[key] = result
        return result

    second = [t for t in product.terms if t.projection in SECOND_STAGE_PROJECTIONS]
    first = [t for t in product.terms if t.projection not in SECOND_STAGE_PROJECTIONS]
    if not second or not first:
        return solve(product, data)
    names1 = {t.texture for t in first}
    names2 = {t.texture for t in second}
    lay1 = replace(product, name=f"{product.name}:stage1", terms=tuple(first),
                   textures=tuple(t for t in product.textures if t.name in names1))
    lay2 = replace(product, name=f"{product.name}:stage2", terms=tuple(second),
                   textures=tuple(t for t in product.textures if t.name in names2))
    a = solve(lay1, data)
    with np.errstate(divide="ignore", invalid="ignore"):
        quotient = data.values / np.maximum(a.evaluate(data.wi, data.wo), 1e-300)
    b = factorize(replace(data, values=np.where(np.isfinite(quotient), quotient, 0.0)), lay2, None, smoothness,
                  backend, rotate_isotropic=rotate, seed=seed)
    its = [x.diagnostics.get("iterations") for x in (a, b)]
    return Factorization(layout=product, textures={**a.textures, **b.textures}, scale=a.scale * b.scale,
                         channels=a.channels, color_space=a.color_space, settings=dict(a.settings),
                         diagnostics={"iterations": sum(i for i in its if i is not None),
                                      "converged": bool(a.diagnostics.get("converged") and
                                                        b.diagnostics.get("converged"))},
                         source_sha256=a.source_sha256)


def fit_material(
    brdf: MeasuredBrdf,
    layout: str | Layout = "d+pgp",
    resolution: int | Mapping[str, int] | None = 32,
    smoothness: float = DEFAULT_SMOOTHNESS,
    refine: bool = True,
    *,
    samples: int = DEFAULT_FIT_SAMPLES,
    refine_samples: int = REFINE_SAMPLES,
    refine_maxiter: int = REFINE_MAXITER,
    seed: int = 0,
    backend: str = "auto",
    data: tuple[MeasuredBrdf, MeasuredBrdf, str] | None = None,
    judge: Judge | None = None,
    start: Factorization | None = None,
    solve_cache: dict | None = None,
    measure_fit: bool = True,
    loss: str = "render",
    progress: Progress | None = None,
) -> Factorization:
    """Fit ``layout`` (a product, or a ``d+`` sum of lobes) to ``brdf`` as the module docstring describes.

    Args:
        brdf: the measurement.
        layout, resolution: the layout and its texture resolution.
        smoothness: λ of the log-space solve.
        refine: run the joint refinement (kept only if the held-out error falls).
        samples: pairs drawn from an evaluator for the fit.
        refine_samples, refine_maxiter: size of the refinement.
        seed: seed of every draw.
        backend: linear solver backend of the log solve.
        data: (fit, held-out, method) from :func:`held_out_samples`, to share
            one draw between several candidates.
        judge: optional score of a factorization, lower is better (e.g. the
            FLIP of a probe render, :class:`usdbrdf.verify.probe.Probe`); the
            refinement is then kept only where it lowers the judge's score of
            the stored textures, instead of the held-out render error.
        start: an unrefined result of this function for the same layout,
            ``data`` and ``judge``: the initialisation (steps 2–4), its
            held-out errors and its score are taken from it.
        solve_cache: a dict shared by calls on the same ``data``: the diffuse body and the log-space
            solve of one product are computed once for every layout that adds only further additive
            terms to them (``d+pgp`` and ``d+pgp+g``), and each single log solve once (the first stage of
            ``d+pgep`` is the solve of ``d+pgp``).
        measure_fit: measure ``diagnostics["errors"]`` on the fit samples; off, it is None (auto measures
            only the candidate it keeps).
        loss: what the joint refinement minimises (:data:`usdbrdf.factor.refine.LOSSES`; ``render``, the
            render-weighted error, by default).
        progress: optional ``progress(stage, fraction)``.
    Returns:
        The :class:`Factorization`; ``diagnostics`` holds ``errors`` (on the
        fit samples) and ``holdout_errors`` (held out), both of the stored
        (half-float) textures with ``render_rmse``; ``samples_method``,
        ``diffuse``, ``refine`` (held-out errors before/after, accepted) and ``fit_seconds``.
    """
    t0 = time.perf_counter()
    report = progress or (lambda stage, fraction: None)
    lay = get_layout(layout, resolution)
    fit, held, method = data if data is not None else held_out_samples(brdf, samples, seed)
    if lay.table_textures:  # a residual table lobe: fit the rest, then tabulate what it misses
        from .layouts import base_layout

        base = fit_material(brdf, base_layout(lay), None, smoothness, refine, samples=samples,
                            refine_samples=refine_samples, refine_maxiter=refine_maxiter, seed=seed,
                            backend=backend, data=(fit, held, method), judge=judge, solve_cache=solve_cache,
                            measure_fit=measure_fit, loss=loss, progress=progress)
        projection = next(t.projection for t in lay.additive if t.texture in lay.table_textures)
        return with_residual_table(base, table_reference(brdf, fit), held, judge, fit if measure_fit else None,
                                   projection)
    keep = fit.valid & (fit.weights > 0)
    if np.count_nonzero(keep) < 16:
        raise InputError(f"{brdf.source.path or 'measurement'}: fewer than 16 valid samples with positive "
                         "weight to fit")
    eps = render_eps(fit.values[keep], fit.wi[keep], render_weights(fit.wi[keep], fit.wo[keep], fit.weights[keep]))
    diffuse_names = [t.texture for t in lay.additive if t.projection == "theta_io"]

    if start is not None:  # an unrefined fit of this layout on the same draw: refine it
        if start.layout.name != lay.name:
            raise InputError(f"start is a {start.layout.name} fit, not {lay.name}")
        init = replace_textures(start, start.textures)
        init.diagnostics = {}
        level = np.asarray(start.diagnostics["diffuse"], dtype=np.float64)
        product_settings = {k: v for k, v in start.settings.items() if k not in _OWN_SETTINGS}
        solve_diag = {k: start.diagnostics.get(k) for k in ("iterations", "converged")}
    else:
        # 2. diffuse estimate; 3. log-space solve of the positive residual
        report("diffuse estimate", 0.0)
        c = brdf.num_channels
        n_d = next((t.resolution for t in lay.additive_textures if t.name in diffuse_names), None)
        # layouts that differ only in additive terms that start at zero share one body and one solve
        key = (lay.product.textures, lay.product.terms, n_d, float(smoothness), backend, seed)
        if solve_cache is not None and key in solve_cache:
            level, floor, body, product = solve_cache[key]
        else:
            level = diffuse_estimate(fit) if diffuse_names else np.zeros(c)
            floor = np.maximum(RESIDUAL_FLOOR * level, 0.0)
            body = None
            if diffuse_names:
                assert n_d is not None, "a diffuse term's texture is one of the additive textures"
                body = diffuse_map(fit, n_d, level)
                from .projections import get_projection

                at = _g.bilinear_lookup(body, np.asarray(get_projection("theta_io")(fit.wi, fit.wo)))
                residual = fit.values - at
                residual = np.where(residual > floor, residual, floor)
            else:
                residual = fit.values
            solve_input = replace(fit, values=residual, weights=render_weights(fit.wi, fit.wo, fit.weights))
            report("log-space solve", 0.05)
            rotate = None if method.startswith("raw") else False
            product = _staged_solve(solve_input, lay.product, smoothness, backend, rotate, seed, solve_cache,
                                    (n_d, float(smoothness), backend, seed))
            if solve_cache is not None:
                solve_cache[key] = (level, floor, body, product)
        textures = dict(product.textures)
        add_scale = {}
        for spec in lay.additive_textures:
            if spec.name in diffuse_names:
                # the lobe's tail sits at the floor, so the body starts at (its map) − floor
                d = np.maximum(body - floor, 0.05 * level)
                top = np.maximum(d.max(axis=(0, 1)), 1e-30)
                textures[spec.name] = d / top
                add_scale[spec.name] = top
            else:
                textures[spec.name] = np.zeros((spec.resolution, spec.resolution, c))
        init = Factorization(layout=lay, textures=textures, scale=product.scale, channels=brdf.channels,
                             color_space=brdf.color_space, additive_scale=add_scale,
                             settings=dict(product.settings), diagnostics={}, source_sha256=brdf.source.sha256)
        product_settings = dict(product.settings)
        solve_diag = {k: product.diagnostics.get(k) for k in ("iterations", "converged")}
    # the same product and body with further additive terms at zero predict the same values: measured once
    scored_key = ("scored", key) if solve_cache is not None and start is None else None
    init_errors = None
    if start is not None:  # already bounded and measured
        init_held, init_score = start.diagnostics["holdout_errors"], start.diagnostics.get("judge")
        init_errors = start.diagnostics.get("errors")
    else:
        init = bound_range(isotropic_frame(init) if brdf.isotropic else init)
        if scored_key is not None and solve_cache is not None and scored_key in solve_cache:
            init_held, init_score, init_errors = solve_cache[scored_key]
        else:
            init_held, init_score = _errors(as_stored(init), held, eps), None
    if judge is not None and init_score is None:
        init_score = float(judge(as_stored(init)))

    # 5. joint refinement, kept only where it lowers the judge's score (without one: the held-out render error)
    result, held_errors, result_score, refine_info = init, init_held, init_score, None
    if refine:
        from .refine import refine as refine_fn

        report("refine", 0.3)
        sub = seeded_subset(fit, refine_samples, seed, fit.valid & (fit.weights > 0))
        # the start already holds a fitted body: no separate stage for the additive terms
        refined = refine_fn(init, sub, loss=loss, maxiter=refine_maxiter, eps=eps, additive_stage=False)
        refined = bound_range(isotropic_frame(refined) if brdf.isotropic else refined)
        ref_held = _errors(as_stored(refined), held, eps)
        if judge is not None:
            assert init_score is not None, "scored above wherever there is a judge"
            refined_score = float(judge(as_stored(refined)))
            accepted = bool(math.isfinite(refined_score) and refined_score < init_score)
        else:
            accepted = bool(math.isfinite(ref_held["render_rmse"]) and ref_held["render_rmse"] < init_held["render_rmse"])
        inner = refined.diagnostics.get("refine", {})
        refine_info = {  # the keys of usdbrdf.factor.refine's own report, measured on the held-out samples
            "loss": loss,
            "samples": int(sub.valid.sum()),
            "iterations": inner.get("iterations"),
            "seconds": inner.get("seconds"),
            "errors_before": init_held,
            "errors_after": ref_held,
            "accepted": accepted,
            "measured_on": "held-out samples",
            "accepted_by": "judge" if judge is not None else "held-out render_rmse",
        }
        if judge is not None:
            refine_info.update(judge_before=init_score, judge_after=refined_score)
        if accepted:
            result, held_errors = refined, ref_held
            result_score = refined_score if judge is not None else None
    report("errors", 0.95)
    if result is init and init_errors is not None:
        errors = init_errors
    else:
        errors = _errors(as_stored(result), fit, eps) if measure_fit else None
    if scored_key is not None and solve_cache is not None:
        solve_cache[scored_key] = (init_held, init_score, errors if result is init else None)
    result.settings = {
        **product_settings,
        "layout": lay.name,
        "resolution": {s.name: s.resolution for s in lay.textures},
        "method": "lobes",
        "samples": method,
        "refine": bool(refine),
        "residual_floor": RESIDUAL_FLOOR,
        "diffuse_quantile": DIFFUSE_QUANTILE if diffuse_names else None,
        "log_range": LOG_RANGE,
        "seed": int(seed),
    }
    result.diagnostics = {
        "errors": errors,
        "holdout_errors": held_errors,
        "render_eps": float(eps),
        "samples_method": method,
        "samples_total": int(brdf.count),
        "samples_used": int(np.count_nonzero(keep)),
        "samples_held_out": int(np.count_nonzero(held.valid & (held.weights > 0))),
        "diffuse": level.tolist(),
        **solve_diag,
        "refine": refine_info,
        "judge": result_score,
        "fit_seconds": time.perf_counter() - t0,
    }
    report("done", 1.0)
    return result


def with_residual_table(fact: Factorization, brdf: MeasuredBrdf, held: MeasuredBrdf,
                        judge: Judge | None = None, fit: MeasuredBrdf | None = None,
                        projection: str = "rusinkiewicz_table") -> Factorization:
    """``fact`` plus the residual table lobe M (:mod:`usdbrdf.factor.table`): the ratio of the reference
    evaluation to what ``fact``'s asset stores. With an evaluator (``brdf``'s own) the ratio of the two at
    the table's cells (:func:`~usdbrdf.factor.table.ratio_table`); samples judged by a ``judge`` (the probe
    against the interpolant the verifier renders) the ratio to that interpolant; samples judged on held-out
    samples (no ``judge``, :func:`table_is_fitted`) a table fitted to ``brdf``'s samples that tends to 1 where
    they are silent (:func:`~usdbrdf.factor.table.fitted_ratio_table`): an interpolant of a sparse run knows
    nothing off the instrument's plane, the factors do. Held-out errors (and with ``fit``, the fit samples' errors; else None)
    and the judge's score are measured again on the result as stored; ``diagnostics["table"]`` records the
    seconds, ε, how the table was made (``fitted``) and the score before. ``projection`` picks the table's
    shape (:data:`usdbrdf.factor.table.TABLES`)."""
    from ..interpolate import with_interpolator
    from .layouts import TABLE_VARIANTS, with_table
    from .table import fitted_ratio_table, ratio_table

    t0 = time.perf_counter()
    fitted = table_is_fitted(brdf, judge)
    if fitted:
        keep = brdf.valid & (brdf.weights > 0)
        atlas, eps = fitted_ratio_table(brdf.wi[keep], brdf.wo[keep], brdf.values[keep], brdf.weights[keep],
                                        as_stored(fact).evaluate, fact.num_channels, shape=projection)
    else:
        atlas, eps = ratio_table(with_interpolator(brdf).evaluate, as_stored(fact).evaluate, fact.num_channels,
                                 shape=projection)
    suffix = next(s for s, proj in TABLE_VARIANTS.items() if proj == projection)
    layout = with_table(fact.layout, suffix)
    out = Factorization(
        layout=layout, textures={**fact.textures, "t": atlas}, scale=fact.scale, channels=fact.channels,
        color_space=fact.color_space, additive_scale={**fact.additive_scale, "t": eps},
        settings={**fact.settings, "layout": layout.name,
                  "resolution": {sp.name: sp.resolution for sp in layout.textures}},
        diagnostics=dict(fact.diagnostics), source_sha256=fact.source_sha256)
    stored = as_stored(out)
    eps_render = fact.diagnostics.get("render_eps")
    eps_render = float(eps_render) if eps_render is not None else None
    out.diagnostics["holdout_errors"] = _errors(stored, held, eps_render)
    out.diagnostics["errors"] = _errors(stored, fit, eps_render) if fit is not None else None
    out.diagnostics["table"] = {"offset": eps.tolist(), "fitted": fitted, "score_before": fact.diagnostics.get("judge"),
                                "holdout_render_rmse_before": (fact.diagnostics.get("holdout_errors") or {}).get("render_rmse")}
    out.diagnostics["judge"] = float(judge(stored)) if judge is not None else None
    out.diagnostics["table"]["seconds"] = time.perf_counter() - t0
    return out


def table_is_fitted(reference: MeasuredBrdf, judge: Judge | None) -> bool:
    """Whether :func:`with_residual_table` fits its table to ``reference``'s samples (no evaluator, no judge)
    rather than dividing cell means of an evaluator or interpolant."""
    return judge is None and reference.evaluator is None


#: The layout and texels per side of the flat factors that carry a table alone (:func:`flat_factors`): the
#: smallest a texture may be.
FLAT_LAYOUT, FLAT_RESOLUTION = "pgp", 2


def flat_factors(like: Factorization, brdf: MeasuredBrdf) -> Factorization:
    """``pgp`` at :data:`FLAT_RESOLUTION`² with every texel 1 and the measurement's per-channel median as its
    scale: a constant, the base of a residual table that holds the material alone (:func:`with_residual_table`
    on it stores the reference's cell means). Where the fitted factors put structure inside the table's cells
    that the reference does not have — a retro-reflective peak the bivariate lobe places too wide — the ratio
    keeps that structure; the flat base does not (probe FLIP on retro-gray-tape: the fitted ``d+pgp`` plus the
    ``+tw`` table 0.153, flat plus the same table 0.138). ``like`` gives channels, colour space and the
    render error's ε; its other diagnostics (the refinement's) are not this fit's and are left out."""
    layout = get_layout(FLAT_LAYOUT, FLAT_RESOLUTION)
    c = like.num_channels
    values = np.asarray(brdf.values, dtype=np.float64).reshape(brdf.count, -1)[:, :c]
    good = brdf.valid & np.all(np.isfinite(values), axis=1)
    level = np.median(np.maximum(values[good], 0.0), axis=0) if good.any() else np.ones(c)
    level = np.where(level > 0, level, 1e-6)
    keep = ("render_eps", "samples_method", "samples_total", "samples_used", "samples_held_out", "diffuse")
    return Factorization(
        layout=layout, textures={t.name: np.ones((t.resolution, t.resolution, c)) for t in layout.textures},
        scale=level, channels=like.channels, color_space=like.color_space,
        settings={**like.settings, "layout": layout.name, "resolution": {t.name: t.resolution for t in layout.textures},
                  "method": "flat", "refine": False},
        diagnostics={k: like.diagnostics[k] for k in keep if k in like.diagnostics}, source_sha256=like.source_sha256)


#: Texture budget of :func:`auto_material` when none is given: 100 KB of half-float texels.
DEFAULT_BUDGET = 100_000
#: How many candidates of each resolution :func:`auto_material` refines: the richest (most texture bytes, the
#: earlier listed on a tie); the starts do not rank what a refinement reaches (docs/tuning.md).
AUTO_REFINED = 1
#: Refinement size per refined candidate of :func:`auto_material`.
AUTO_REFINE_SAMPLES = 16_000
#: L-BFGS iterations per refined candidate of :func:`auto_material` (docs/tuning.md).
AUTO_REFINE_MAXITER = 100


#: The residual table lobe is tried only where the kept factors score above this (probe FLIP): below it the
#: factors already render within what the bench asks of a median material (0.05), and the table's 75 KB
#: and its second of evaluation buy little. Its effect where tried is in docs/accuracy.md and the README.
#: A table fitted to sparse samples (:func:`table_is_fitted`) is always tried: its score is a held-out
#: render_rmse, not on this scale (docs/tuning.md has what the table did below it).
TABLE_ABOVE = 0.05
#: …and kept only where it lowers the score by at least this fraction: 75 KB more for a material that looks the
#: same is what a studio would not want to load.
TABLE_MIN_GAIN = 0.1


def auto_material(
    brdf: MeasuredBrdf,
    budget_bytes: int | None = DEFAULT_BUDGET,
    candidates=None,
    *,
    refine: bool = True,
    smoothness: float = DEFAULT_SMOOTHNESS,
    samples: int = DEFAULT_FIT_SAMPLES,
    seed: int = 0,
    backend: str = "auto",
    judge: Judge | None = None,
    loss: str = "render",
    progress: Progress | None = None,
    table: bool = True,
    flat_table: bool = True,
    also_smoothness: tuple[float, ...] = (),
) -> Factorization:
    """Fit every candidate within ``budget_bytes`` on one shared draw; keep the lowest error.

    Each candidate is initialised by :func:`fit_material` and scored; the
    :data:`AUTO_REFINED` richest of each resolution (most texture bytes; on a tie the earlier
    listed) are refined (on :data:`AUTO_REFINE_SAMPLES` samples; each
    refinement compiles its own program, the largest cost of a convert), and
    the best of every start and refinement is kept. Scores are ``judge``'s when given
    (``convert`` passes the FLIP of a probe render,
    :class:`usdbrdf.verify.probe.Probe`), else by ``render_rmse`` of its
    stored textures on the held-out samples, which no candidate saw; ties
    go to fewer texture bytes. The kept candidate is fitted again (refined where it was) at each λ of
    ``also_smoothness`` and the lowest score kept (its ``settings["smoothness"]`` says which λ). Then, with
    ``table`` and a ``judge`` on isotropic
    data, the kept fit plus each residual table lobe (:func:`with_residual_table`,
    layouts ``…+t`` and ``…+tw``) is scored too, where it fits the budget and the kept score is
    above :data:`TABLE_ABOVE` (the table is for what a render shows), and kept if it lowers the score by
    :data:`TABLE_MIN_GAIN` or more; a table fitted to sparse samples (:func:`table_is_fitted`) is tried
    whatever the score, beside the best fit of every resolution; with ``flat_table`` as well, each table on flat factors
    (:func:`flat_factors`, at :data:`FLAT_RESOLUTION`²: off where a caller fixed the resolution).
    ``diagnostics["auto"]`` lists every candidate with its bytes, held-out
    errors, score and seconds.
    """
    from .layouts import AUTO_CANDIDATES
    from .model import candidate_texture_bytes

    budget = DEFAULT_BUDGET if budget_bytes is None else budget_bytes
    if not isinstance(budget, (int, np.integer)) or budget <= 0:
        raise InputError(f"texture budget must be a positive number of bytes, got {budget!r}")
    cands = list(candidates or AUTO_CANDIDATES[bool(brdf.isotropic)])
    t0 = time.perf_counter()
    report = progress or (lambda stage, fraction: None)
    report("samples", 0.0)
    data = held_out_samples(brdf, samples, seed)
    rows, fits, solve_cache = [], [], {}
    for k, (layout, resolution) in enumerate(cands):
        nbytes = candidate_texture_bytes(layout, int(resolution), brdf.num_channels)
        row = {"layout": str(layout), "resolution": int(resolution), "texture_bytes": int(nbytes),
               "within_budget": bool(nbytes <= budget), "fitted": False, "refined": False, "selected": False}
        rows.append(row)
        if not row["within_budget"]:
            continue
        report(f"{layout} {resolution}²", 0.5 * k / len(cands))
        t = time.perf_counter()
        fact = fit_material(brdf, layout, resolution, smoothness, False, samples=samples, seed=seed,
                            backend=backend, data=data, judge=judge, solve_cache=solve_cache, measure_fit=False)
        row.update({"fitted": True, "seconds": time.perf_counter() - t})
        fits.append((row, fact))

    def score(fact) -> float:
        value = fact.diagnostics["judge"] if judge is not None else fact.diagnostics["holdout_errors"]["render_rmse"]
        return value if math.isfinite(value) else math.inf

    # 2. the richest candidates are refined (the refinement costs most, a compilation each; see AUTO_REFINED)
    if refine:
        ranked = []  # per resolution, stable: list order on ties
        for res in dict.fromkeys(row["resolution"] for row, _ in fits):
            at = [rf for rf in fits if rf[0]["resolution"] == res]
            ranked += sorted(at, key=lambda rf: -rf[0]["texture_bytes"])[:AUTO_REFINED]
        for k, (row, fact) in enumerate(ranked):
            report(f"refine {row['layout']} {row['resolution']}²", 0.5 + 0.5 * k / len(ranked))
            t = time.perf_counter()
            refined = fit_material(brdf, row["layout"], row["resolution"], smoothness, True, samples=samples,
                                   refine_samples=AUTO_REFINE_SAMPLES, refine_maxiter=AUTO_REFINE_MAXITER,
                                   seed=seed, backend=backend, data=data, judge=judge, start=fact,
                                   measure_fit=False, loss=loss)
            row["seconds"] += time.perf_counter() - t
            row["refined"] = True
            row["refine_kept"] = (refined.diagnostics.get("refine") or {}).get("accepted")
            fits = [(r, refined if r is row else f) for r, f in fits]
    best, best_key, best_row = None, None, None
    for row, fact in fits:
        held = fact.diagnostics["holdout_errors"]
        row.update({"holdout_errors": held, "error": score(fact)})
        key = (score(fact), row["texture_bytes"])
        if best_key is None or key < best_key:
            best, best_key, best_row = fact, key, row
    if best is None or best_row is None:  # both are set together
        smallest = min(r["texture_bytes"] for r in rows)
        raise InputError(f"no candidate layout fits the texture budget of {budget} bytes (the smallest needs "
                         f"{smallest})")
    best_row["smoothness"] = float(smoothness)
    # 2b. the kept candidate at other smoothness strengths (sparse data: see SPARSE_SMOOTHNESS)
    for lam in also_smoothness:
        if float(lam) == float(smoothness):
            continue
        report(f"{best_row['layout']} {best_row['resolution']}² at λ {lam:g}", 0.9)
        t = time.perf_counter()
        again = fit_material(brdf, best_row["layout"], best_row["resolution"], float(lam), bool(best_row["refined"]),
                             samples=samples, refine_samples=AUTO_REFINE_SAMPLES, refine_maxiter=AUTO_REFINE_MAXITER,
                             seed=seed, backend=backend, data=data, judge=judge, solve_cache=solve_cache,
                             measure_fit=False, loss=loss)
        row = {key: best_row[key] for key in ("layout", "resolution", "texture_bytes", "within_budget", "refined")}
        row.update({"fitted": True, "selected": False, "smoothness": float(lam), "seconds": time.perf_counter() - t,
                    "holdout_errors": again.diagnostics["holdout_errors"], "error": score(again)})
        rows.append(row)
        if score(again) < score(best):
            best, best_row = again, row
    # 3. the residual table lobe beside the kept factors, where the budget and the data allow it and the
    #    factors leave something to see (see TABLE_ABOVE)
    if table and brdf.isotropic and not best.layout.table_textures:
        from .layouts import TABLE_VARIANTS, with_table

        reference = table_reference(brdf, data[0])
        fitted = table_is_fitted(reference, judge)
        base, base_row, worth = best, best_row, fitted or score(best) > TABLE_ABOVE
        bases = [(base, base_row["resolution"], base_row["refined"], False)]
        if fitted:
            # a table fitted to sparse samples leaves the factors to speak where the samples are silent, so
            # the factors under it need not be the ones kept alone: each resolution's best is tried too
            # (a coarser, smoother base left vch_plane8's table more to hold; docs/tuning.md)
            for res in dict.fromkeys(r["resolution"] for r, _ in fits):
                if res != base_row["resolution"]:
                    r, f = min(((r, f) for r, f in fits if r["resolution"] == res), key=lambda rf: score(rf[1]))
                    bases.append((f, res, r["refined"], False))
        elif flat_table:  # a table of the interpolant or the evaluator alone (flat_factors)
            bases.append((None, FLAT_RESOLUTION, False, True))
        for (under, resolution, refined, on_flat), (suffix, projection) in itertools.product(
                bases, TABLE_VARIANTS.items()):
            under_layout = get_layout(FLAT_LAYOUT, FLAT_RESOLUTION) if on_flat else under.layout
            variant = with_table(under_layout, suffix)
            nbytes = candidate_texture_bytes(variant, None, brdf.num_channels)
            row = {"layout": variant.name, "resolution": resolution, "texture_bytes": int(nbytes),
                   "within_budget": bool(nbytes <= budget), "fitted": False, "refined": refined, "selected": False}
            if on_flat:
                row["base"] = "flat"  # the table alone (flat_factors)
            rows.append(row)
            if not (row["within_budget"] and worth and row["layout"] in registered_layouts()):
                row["skipped"] = ("over budget" if not row["within_budget"] else
                                  f"factored score {score(base):.3g} <= {TABLE_ABOVE}" if not worth else
                                  "no table variant of this layout")
                continue
            report(f"residual table {suffix}{' on flat factors' if on_flat else ''}", 0.95)
            if on_flat:
                under = flat_factors(base, brdf)
            tabled = with_residual_table(under, reference, data[1], judge, projection=projection)
            row.update({"fitted": True, "seconds": tabled.diagnostics["table"]["seconds"],
                        "holdout_errors": tabled.diagnostics["holdout_errors"], "error": score(tabled)})
            if score(tabled) < min((1.0 - TABLE_MIN_GAIN) * score(base), score(best)):
                best, best_row = tabled, row
    best_row["selected"] = True
    if best.diagnostics.get("errors") is None:  # measured for the kept candidate only
        best.diagnostics["errors"] = _errors(as_stored(best), data[0], best.diagnostics["render_eps"])
    criterion = getattr(judge, "name", "judge") if judge is not None else "render_rmse (held out)"
    best.diagnostics["auto"] = {"budget_bytes": int(budget), "error": criterion,
                                "samples": data[2], "candidates": rows, "seconds": time.perf_counter() - t0}
    best.diagnostics["fit_seconds"] = time.perf_counter() - t0
    best.settings["auto"] = {"budget_bytes": int(budget), "error": criterion}
    report("done", 1.0)
    return best


def refit_on_all_samples(brdf: MeasuredBrdf, fact: Factorization, *, backend: str = "auto",
                         loss: str = "render") -> Factorization:
    """``fact`` (a fit of raw samples, chosen on its held-out 20 %) fitted again with the same layout,
    resolution, λ and refinement on every sample, held-out ones included: the fit an asset holds.

    The choice among candidates needs samples that no candidate saw (:func:`held_out_samples`); once it is
    made they are measurements like the others, and on a sparse goniometer run the 20 % is a fifth of what
    the instrument measured (on the in-plane cases of ``usdbrdf.bench.sparse``, d+pgep at the kept
    resolution and λ 1e-3 fitted on 99 % rather than 80 % rendered FLIP 0.141 against 0.152 (vch) and 0.294
    against 0.302 (cc) against the dense truth; docs/tuning.md). ``holdout_errors`` stay the choice's — the
    honest estimate, which the quality floor of ``convert`` reads too; ``diagnostics["refit"]`` records the
    sample count, the choice's held-out ``render_rmse`` and the refit's on the same samples (which it saw). The
    refit is kept only where that error is at most the choice's (a fit that does worse on samples it was given
    than one that never saw them went wrong); else ``fact`` is returned with ``refit.kept`` False. Data with a
    dense evaluator, fits that hold a residual table or flat factors (built from the interpolant, not from
    the split) are returned as they are."""
    from .sampling import has_dense_evaluator

    table = fact.diagnostics.get("table") or {}
    if (has_dense_evaluator(brdf) or (fact.layout.table_textures and not table.get("fitted"))
            or fact.settings.get("method") != "lobes"):
        return fact
    from .layouts import base_layout
    from ..metrics import held_out_render_errors

    seed = int(fact.settings.get("seed", 0))
    keep = brdf.valid & (brdf.weights > 0)
    everything, prior = with_prior(brdf.subset(keep), seed)
    held, held_method = held_out_part(brdf, seed)
    refined = bool((fact.diagnostics.get("refine") or {}).get("accepted"))
    auto = "auto" in fact.diagnostics
    method = f"raw samples (all {int(keep.sum())}, after the choice on 80 %){prior}"
    projection = next((t.projection for t in fact.layout.additive if t.texture in fact.layout.table_textures), None)
    under = base_layout(fact.layout) if projection is not None else fact.layout
    again = fit_material(brdf, under, None, float(fact.settings["smoothness"]),
                         refined, refine_samples=AUTO_REFINE_SAMPLES if auto else REFINE_SAMPLES,
                         refine_maxiter=AUTO_REFINE_MAXITER if auto else REFINE_MAXITER, seed=seed, backend=backend,
                         data=(everything, held, method), loss=loss)
    if projection is not None:  # the fitted table again, on every measured sample
        again = with_residual_table(again, measured_part(everything), held, None, everything, projection)
    errors = held_out_render_errors({"choice": as_stored(fact).evaluate, "refit": as_stored(again).evaluate}, held)
    before, after = errors["choice"]["render_rmse"], errors["refit"]["render_rmse"]
    kept = bool(math.isfinite(after) and after <= before)
    info = {"samples": int(keep.sum()), "kept": kept, "held_out": held_method,
            "choice_held_out_render_rmse": before, "refit_render_rmse_on_those_samples": after,
            "choice_held_out": errors["choice"]}
    if not kept:
        fact.diagnostics["refit"] = info
        return fact
    again.diagnostics = {**fact.diagnostics, "errors": again.diagnostics.get("errors"),
                         "refine": again.diagnostics.get("refine"), "samples_method": method,
                         "samples_used": again.diagnostics.get("samples_used"), "refit": info,
                         "fit_seconds": float(fact.diagnostics.get("fit_seconds") or 0.0)
                         + float(again.diagnostics.get("fit_seconds") or 0.0)}
    again.settings = {**fact.settings, **{k: v for k, v in again.settings.items() if k != "samples"},
                      "samples": method}
    return again
