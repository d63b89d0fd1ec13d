"""Non-linear refinement of a factorization: fit exactly what the GPU computes.

The log-space solve (:mod:`.system`) fits ln f ≈ Σ_terms (bilinear
interpolation of ln T). The shader computes something slightly different,

    f̂_c(wi, wo) = scale_c · Π_terms T_c(π(wi, wo)) + Σ_additive σ_a,c · S_a,c(π_a(wi, wo)),

with T interpolated bilinearly in its *linear* texel values
(:func:`usdbrdf.factor.model.evaluate_layout`, the one definition, built on
:func:`usdbrdf.geometry.bilinear_taps`). The two agree only to second order
in the texel spacing, so a lobe a few texels wide, or data whose product
structure is only approximate, leaves the log fit biased for the quantity
that is displayed. :func:`refine` starts from the solve's textures and
minimises the chosen error of f̂ itself with L-BFGS through jaxopt (JAX,
float64 parameters evaluated in float32 (:data:`SOLVER_DTYPE`), value and gradient jit-compiled once per layout and loss; the
sample arrays are arguments, not constants).

Parameterization (positivity by construction):

* factor texels T = exp(θ), θ initialised at ln T of the solve. The product
  is invariant under the gauge moves ln T_t → ln T_t + c_t with
  Σ_t m_t c_t = 0; the loss gradient has no component along them, so L-BFGS
  (whose steps are combinations of gradients) does not drift from the
  solve's gauge, and the per-channel ``scale`` stays fixed.
* additive texels S >= 0 as box constraints of L-BFGS-B (projected
  steps), in units of a per-channel scale σ_c fixed to the median of the
  channel's positive data. A zero additive texture — what
  :func:`usdbrdf.factor.factorize` returns — starts at S₀ =
  :data:`ADDITIVE_START` × (the channel's 5th percentile of positive
  data)/σ: zero-ish next to the faintest part of the BRDF, but positive.
  Why these choices (each measured on GGX α = 0.05 at 32², cosine loss):
  exp(ψ) from ψ₀ = ln S₀ has gradient S₀ ∂L/∂S, as tiny as the value, and
  L-BFGS left it where it started; a sharp softplus softplus(kφ)/k (knee at
  S₀) put a kink of curvature ≈ k/4 ≈ 1e7 into the objective, and with those
  variables present L-BFGS stalled well above the loss it reached on the
  product alone. A bound keeps S linear. σ = the 99.9th percentile (S ≤ 1)
  made ∂L/∂S thousands of times larger than the product's gradients, so the
  first steps were all s and the product stopped improving (the term ended
  unused and the fit worse than pqp's); with σ = the median both kinds of
  variable move a typical sample by a similar relative amount, the term
  takes part of the highlight (texels up to ≈ 50 σ, well inside half-float
  range) and pqp+s ends level with or just below pqp (held-out cos_nrmse
  0.762 against 0.765 on a sharp metal, 0.749 against 0.750 on a sharp
  plastic; log_rmse 0.60 against 0.69 and 0.42 against 0.46). At α = 0.05
  and 32² the lobe is about half a texel of the h map wide: neither layout
  can hold it, and an additive map at the same resolution adds little.
* before the joint fit, the additive textures are fitted alone with the
  product held (convex for the "cos" and "rel" losses, whose models are
  linear in S), so the joint fit starts where the term already carries
  what the product misses.

Losses (the squares of :mod:`usdbrdf.metrics`' definitions, in JAX; the
metric module remains the reference for every reported number):

* ``"log"``: Σ w (ln(1 + f̂ cosθ_i) − ln(1 + f cosθ_i))² / (C Σ w), channels
  pooled as in the metric  (log_rmse²);
* ``"cos"``: Σ w ((f̂ − f) cosθ_i)² / Σ w (f cosθ_i)²  (cos_nrmse²);
* ``"rel"``: Σ w ((f̂ − f)/f)² / Σ w over samples with f above
  :data:`usdbrdf.metrics.REL_FLOOR` × the channel maximum  (rel_rmse²);
* ``"render"``: Σ w' (ln(ε + f̂ cosθ_i) − ln(ε + f cosθ_i))² / (C Σ w') with
  w' = w cosθ_i cosθ_o  (render_rmse², :func:`usdbrdf.metrics.render_rmse`).

An optional ``smoothness`` adds λ Σ_t R_t² ‖L θ_t‖² / C with the
same graph Laplacian as the solve (:func:`usdbrdf.factor.system.laplacian`),
useful on sparse data where texels touched by one or two samples could
otherwise chase noise; it is 0 by default (pure data fit).

Samples and reported errors: the valid samples with positive weight, at
the pairs the solve used — where it rotated isotropic pairs about the
normal (``settings["rotate_isotropic"]``), the same seeded rotation
(:func:`usdbrdf.factor.fit.rotate_pairs`), so the refinement sees the same
azimuthal spread as the fit, and ``errors_before`` / ``errors_after``
(:func:`usdbrdf.metrics.brdf_errors`) are measured the way
:func:`usdbrdf.factor.factorize` measures its own. With ``smoothness`` 0 the
objective is then exactly the square of the chosen metric.

Solver: jaxopt's L-BFGS — :class:`jaxopt.ScipyBoundedMinimize` with
``method="L-BFGS-B"``, scipy's L-BFGS-B driving the jitted JAX value and
gradient (bounds only on additive texels). Measured on a plastic GGX (α = 0.05, 6000 samples, pqp at 32²,
cosine loss, 300 iterations): jaxopt's own :class:`jaxopt.LBFGS` with its
zoom line search collapsed the step to 1e-8 (default start) or 2e-16
(``linesearch_init="current"``) and moved the loss only from 0.780 to
0.774; with backtracking it reached 0.038 using 4950 function
evaluations; scipy's L-BFGS-B reached 0.025 with 332, in a quarter of
the time. The sharp-lobe losses span four decades, which is where a
robust line search matters.

Safeguard: the chosen loss never increases. If the data loss at the end is
not below the data loss at the start (possible with ``smoothness`` > 0,
which trades data fit for smoothness, or when a line search stalls at a
NaN), the input textures are kept and ``accepted`` is False.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from functools import lru_cache

import numpy as np

from ..errors import InputError
from ..metrics import REL_FLOOR, brdf_errors, render_eps, render_weights
from ..samples import MeasuredBrdf
from .fit import rotate_pairs
from .layouts import Layout, get_layout, layouts, register_layout
from ..geometry import bilinear_taps, gather_taps
from .model import Factorization, evaluate_taps
from .projections import get_projection

__all__ = ["refine", "LOSSES", "ADDITIVE_START", "PQP_S", "DEFAULT_MAXITER"]

#: The losses :func:`refine` minimises, and the metric each is the square of.
LOSSES = {"log": "log_rmse", "cos": "cos_nrmse", "rel": "rel_rmse", "render": "render_rmse"}
#: Start of a zero additive texture, relative to the 5th percentile of the channel's positive data.
ADDITIVE_START = 1e-3
DEFAULT_MAXITER = 200
#: Precision of the compiled objective the solver evaluates (the losses reported before and after, and the
#: acceptance test, are float64 numpy). Measured on ``d+pgep`` 32² with 16,000 samples: one value and gradient
#: takes 4.8 ms in float32 against 9.4 ms in float64 on 2 cores.
SOLVER_DTYPE = np.float32
#: Smallest texel value whose logarithm is taken (factor texels may be 0 for a dead channel).
_TINY = 1e-300


def _pqp_s() -> Layout:
    """``pqp+s`` = scale · p(wo) q(h) p(wi) + σ · s(h): McCool's product plus a separately stored specular."""
    if "pqp+s" in layouts():
        return get_layout("pqp+s")
    base = get_layout("pqp").with_additive("s", "h")
    return register_layout(replace(base, name="pqp+s"))


#: The ``pqp+s`` layout (registered on import of this module).
PQP_S = _pqp_s()


def _sample_arrays(fact: Factorization, brdf: MeasuredBrdf, rotate: bool | None, seed: int | None):
    keep = brdf.valid & (brdf.weights > 0)
    if not np.any(keep):
        raise InputError("refine: the measurement has no valid samples with positive weight")
    wi, wo = brdf.wi[keep], brdf.wo[keep]
    if rotate is None:
        rotate = bool(fact.settings.get("rotate_isotropic", False))
    if rotate:
        wi, wo = rotate_pairs(wi, wo, int(fact.settings.get("seed", 0) if seed is None else seed))
    f = brdf.values[keep]
    w = brdf.weights[keep]
    peak = np.max(np.where(np.isfinite(f), f, -np.inf), axis=0, keepdims=True)
    rel_mask = f > REL_FLOOR * peak
    return wi, wo, f, w, rel_mask, bool(rotate)


def _loss_terms(loss: str, jnp, fh, f, cos, w, rel_mask, eps):
    if loss == "render":
        d = jnp.log(eps + jnp.maximum(fh, 0.0) * cos) - jnp.log(eps + jnp.maximum(f, 0.0) * cos)
        return jnp.sum(w * d * d) / (jnp.sum(w) * f.shape[1])
    if loss == "log":
        d = jnp.log1p(jnp.maximum(fh, 0.0) * cos) - jnp.log1p(jnp.maximum(f, 0.0) * cos)
        return jnp.sum(w * d * d) / (jnp.sum(w) * f.shape[1])
    if loss == "cos":
        return jnp.sum(w * ((fh - f) * cos) ** 2) / jnp.sum(w * (f * cos) ** 2)
    r = jnp.where(rel_mask, (fh - f) / jnp.where(rel_mask, f, 1.0), 0.0)
    wm = jnp.where(rel_mask, w, 0.0)
    return jnp.sum(wm * r * r) / jnp.sum(wm)


def _functions(layout: Layout, loss: str, smooth: bool, xp):
    """(objective, data loss, texture map) of one layout and loss in the array module ``xp`` (jax.numpy for
    the solver, numpy for the losses before and after: op-by-op jax would compile every primitive once,
    seconds on a cold process)."""
    factor_names = tuple(t.name for t in layout.factor_textures)
    additive_names = tuple(t.name for t in layout.additive_textures)

    def textures_of(params):
        tex = {name: xp.exp(params["log"][name]) for name in factor_names}
        tex.update({name: params["add"][name] for name in additive_names})
        return tex

    def data_loss(params, taps, add_taps, cos, f, w, rel_mask, eps, scale, add_scale):
        # the lookups from taps computed once (the projections of fixed pairs do not change while texels do):
        # what evaluate_layout computes, without its trigonometry in every iteration
        tex = textures_of(params)
        fh = evaluate_taps(layout, tex, scale, taps)
        for k, term in enumerate(layout.additive):
            fh = fh + add_scale[term.texture] * gather_taps(tex[term.texture], *add_taps[k])
        return _loss_terms(loss, xp, fh, f, cos, w[:, None], rel_mask, eps)

    def objective(params, taps, add_taps, cos, f, w, rel_mask, eps, scale, add_scale, lap, lam):
        value = data_loss(params, taps, add_taps, cos, f, w, rel_mask, eps, scale, add_scale)
        if smooth:
            for name in factor_names:
                theta = params["log"][name]
                r = theta.shape[0]
                flat = theta.reshape(r * r, -1)
                value = value + lam * (r * r) * xp.sum((lap[name] @ flat) ** 2) / flat.shape[1]
        return value

    return objective, data_loss, textures_of


@lru_cache(maxsize=32)
def _solver(layout: Layout, loss: str, maxiter: int, tol: float, smooth: bool):
    """(L-BFGS solver, additive-stage solver) for one layout and loss, jit-compiled once per shape."""
    import jaxopt

    from ._jax import jnp

    import jax

    objective64, _, _ = _functions(layout, loss, smooth, jnp)

    def objective(params, *args):
        # the solver's float64 parameters, evaluated in float32 (SOLVER_DTYPE): XLA's CPU gathers, the cost
        # of every evaluation, take half the time; the gradient returns in float64 through the cast
        return objective64(jax.tree_util.tree_map(lambda a: a.astype(SOLVER_DTYPE), params), *args)

    def additive_objective(add, log, *args):
        return objective({"log": log, "add": add}, *args)

    solver = jaxopt.ScipyBoundedMinimize(fun=objective, method="L-BFGS-B", maxiter=maxiter, tol=tol, jit=True)
    additive_solver = jaxopt.ScipyBoundedMinimize(fun=additive_objective, method="L-BFGS-B", maxiter=maxiter,
                                                  tol=tol, jit=True)
    return solver, additive_solver


def refine(
    factorization: Factorization,
    brdf: MeasuredBrdf,
    loss: str = "log",
    maxiter: int = DEFAULT_MAXITER,
    *,
    tol: float = 1e-12,
    smoothness: float = 0.0,
    rotate_isotropic: bool | None = None,
    seed: int | None = None,
    eps: float | None = None,
    additive_stage: bool = True,
) -> Factorization:
    """Refine every texture of ``factorization`` against ``brdf`` (see the module docstring).

    Args:
        factorization: the starting point, typically :func:`usdbrdf.factor.factorize`'s result
            (additive textures may be zero).
        brdf: the measurement (valid samples with weight > 0 are fitted).
        loss: "log", "cos" or "rel" (:data:`LOSSES`).
        maxiter: L-BFGS iterations.
        tol: L-BFGS tolerance (scipy's ``tol``: relative loss change and projected gradient).
        smoothness: λ of the optional Laplacian penalty on the log factors (0: none).
        rotate_isotropic: rotate pairs about the normal as the solve did; None
            follows ``factorization.settings``.
        seed: seed of that rotation (None: the solve's).
        eps: ε of the "render" loss (None: :func:`usdbrdf.metrics.render_eps` of the samples).
        additive_stage: first fit the additive terms alone with the product held (for starts whose
            additive terms are zero); off, everything is fitted jointly from the start (one compiled
            program instead of two).
    Returns:
        A new :class:`Factorization`; its ``diagnostics["refine"]`` holds the
        loss, iterations, the data loss and objective before and after,
        ``errors_before`` / ``errors_after`` (brdf_errors, measured as
        factorize measures), ``seconds`` and ``accepted``;
        ``diagnostics["errors"]`` becomes the errors after, and
        ``fit_seconds`` includes the refinement.
    """
    from ._jax import jnp
    from .system import laplacian

    if loss not in LOSSES:
        raise InputError(f"refine: loss must be one of {sorted(LOSSES)}, got {loss!r}")
    if not isinstance(factorization, Factorization):
        raise InputError(f"refine expects a Factorization, got {type(factorization).__name__}")
    if brdf.num_channels != factorization.num_channels:
        raise InputError(f"refine: the measurement has {brdf.num_channels} channels, the factorization "
                         f"{factorization.num_channels}")
    if not (math.isfinite(smoothness) and smoothness >= 0):
        raise InputError(f"refine: smoothness must be finite and >= 0, got {smoothness!r}")
    t0 = time.perf_counter()
    layout = factorization.layout
    wi, wo, f, w, rel_mask, rotated = _sample_arrays(factorization, brdf, rotate_isotropic, seed)

    add_scale = {}
    params = {"log": {}, "add": {}}
    for spec in layout.factor_textures:
        params["log"][spec.name] = jnp.asarray(np.log(np.maximum(factorization.textures[spec.name], _TINY)))
    positive = [col[col > 0] for col in f.T]
    typical = np.array([np.median(col) if col.size else 1.0 for col in positive])
    faint = np.array([np.percentile(col, 5.0) if col.size else 1.0 for col in positive])
    for spec in layout.additive_textures:
        tex = factorization.textures[spec.name]
        sigma = np.asarray(factorization.additive_scale.get(spec.name, np.ones_like(typical)), dtype=np.float64)
        if not np.any(tex > 0):
            sigma = typical
            tex = np.broadcast_to(ADDITIVE_START * faint / sigma, tex.shape)
        add_scale[spec.name] = sigma
        params["add"][spec.name] = jnp.asarray(np.maximum(tex, 0.0))

    smooth = smoothness > 0
    lap_np = {spec.name: laplacian(spec.resolution) for spec in layout.factor_textures} if smooth else {}
    lap = {}
    if smooth:
        from jax.experimental import sparse as jsparse

        lap = {name: jsparse.BCOO.from_scipy_sparse(m.astype(np.float32)) for name, m in lap_np.items()}
    solver, additive_solver = _solver(layout, loss, int(maxiter), float(tol), smooth)
    objective, data_loss, textures_of = _functions(layout, loss, smooth, np)
    w_render = render_weights(wi, wo, w)
    if eps is None:
        eps = render_eps(f, wi, w_render)
    w_loss = w_render if loss == "render" else w
    res = {t.name: t.resolution for t in layout.textures}

    def taps_of(terms):
        return tuple(bilinear_taps(np.asarray(get_projection(t.projection)(wi, wo)), res[t.texture]) for t in terms)

    taps_np, add_taps_np = taps_of(layout.terms), taps_of(layout.additive)
    cos_np = np.clip(wi[:, 2:3], 0.0, 1.0)
    low = lambda a: jnp.asarray(a, dtype=SOLVER_DTYPE)  # noqa: E731
    as_jnp = lambda taps: tuple((jnp.asarray(i), low(v)) for i, v in taps)  # noqa: E731
    args = (
        as_jnp(taps_np), as_jnp(add_taps_np), low(cos_np), low(f), low(w_loss), jnp.asarray(rel_mask),
        low(float(eps)), low(factorization.scale), {k: low(v) for k, v in add_scale.items()}, lap,
        low(float(smoothness)),
    )
    lower = {"log": {k: jnp.full(v.shape, -jnp.inf) for k, v in params["log"].items()},
             "add": {k: jnp.zeros(v.shape) for k, v in params["add"].items()}}
    upper = {"log": {k: jnp.full(v.shape, jnp.inf) for k, v in params["log"].items()},
             "add": {k: jnp.full(v.shape, jnp.inf) for k, v in params["add"].items()}}
    args_np = (taps_np, add_taps_np, cos_np, f, np.asarray(w_loss), rel_mask, float(eps),
               np.asarray(factorization.scale), add_scale, lap_np, float(smoothness))

    def as_np(p):
        return {"log": {k: np.asarray(v, dtype=np.float64) for k, v in p["log"].items()},
                "add": {k: np.asarray(v, dtype=np.float64) for k, v in p["add"].items()}}

    start_np = as_np(params)
    before = float(data_loss(start_np, *args_np[:9]))
    objective_before = float(objective(start_np, *args_np))
    additive_iterations = 0
    if params["add"] and additive_stage:
        # stage 1: the additive terms alone, the product held (convex for "cos" and "rel")
        stage = additive_solver.run(params["add"], (lower["add"], upper["add"]), params["log"], *args)
        params = {"log": params["log"], "add": stage.params}
        additive_iterations = int(stage.state.iter_num)
    result = solver.run(params, (lower, upper), *args)
    result_np = as_np(result.params)
    after = float(data_loss(result_np, *args_np[:9]))
    objective_after = float(objective(result_np, *args_np))
    iterations = int(result.state.iter_num)
    evaluations = int(getattr(result.state, "num_fun_eval", -1))
    accepted = bool(np.isfinite(after) and after < before)

    if accepted:
        new_tex = {k: np.asarray(v, dtype=np.float64) for k, v in textures_of(result_np).items()}
        new_add = {**factorization.additive_scale, **add_scale}
    else:
        new_tex = dict(factorization.textures)
        new_add = dict(factorization.additive_scale)
        after, objective_after = before, objective_before
    out = Factorization(
        layout=layout,
        textures=new_tex,
        scale=factorization.scale,
        channels=factorization.channels,
        color_space=factorization.color_space,
        additive_scale=new_add,
        settings={**factorization.settings,
                  "refine": {"loss": loss, "maxiter": int(maxiter), "tol": float(tol),
                             "smoothness": float(smoothness), "rotate_isotropic": rotated}},
        diagnostics=dict(factorization.diagnostics),
        source_sha256=factorization.source_sha256,
    )
    seconds = time.perf_counter() - t0
    errors_before = brdf_errors(factorization.evaluate(wi, wo), f, wi, w, wo=wo, eps=eps)
    errors_after = brdf_errors(out.evaluate(wi, wo), f, wi, w, wo=wo, eps=eps)
    out.diagnostics.update({
        "errors": errors_after,
        "fit_seconds": float(factorization.diagnostics.get("fit_seconds", 0.0)) + seconds,
        "refine": {
            "loss": loss,
            "metric": LOSSES[loss],
            "iterations": iterations,
            "additive_iterations": additive_iterations,
            "function_evaluations": evaluations,
            "loss_before": before,
            "loss_after": after,
            "objective_before": objective_before,
            "objective_after": objective_after,
            "errors_before": errors_before,
            "errors_after": errors_after,
            "accepted": accepted,
            "seconds": seconds,
            "samples": int(len(f)),
        },
    })
    return out
