"""Fit an isotropic GGX microfacet model to a measurement: the "what a user would do instead" reference.

The model is :class:`usdbrdf.analytic.Microfacet` with ``distribution="ggx"``,
``masking="height-correlated"``, ``fresnel="schlick"`` and a Lambertian term:

    f(w_i, w_o) = F(cosθ_d) D(h) G2(w_i, w_o) / (4 cosθ_i cosθ_o) + k_d/π,
    D(h) = 1 / (π α² ((h_x² + h_y²)/α² + h_z²)²),
    G2 = 1 / (1 + Λ(w_i) + Λ(w_o)),  Λ(w) = ½ (√(1 + α² tan²θ_w) − 1),
    F(c) = F0 + (1 − F0)(1 − c)⁵,  cosθ_d = √((1 + w_i·w_o)/2),

with per-channel diffuse colour k_d and specular colour F0 and one roughness
α. :mod:`usdbrdf.analytic` evaluates it in numpy; the fit needs gradients, so
:func:`ggx_jax` restates the same formula in JAX, term for term (and
tests/test_baselines.py checks the two agree to rounding error). Everything
after the fit (evaluation, the UsdPreviewSurface parameters) goes through
:mod:`usdbrdf.analytic`'s model, the one definition.

Choices, and why:

* **Loss.** ``loss="log"`` (default) minimises the weighted mean of
  (ln(1 + f̂ cosθ_i) − ln(1 + f cosθ_i))², the square of
  :func:`usdbrdf.metrics.log_rmse`: the E2 metric Löw et al. (2012) fitted
  their ABC and microfacet models with. It weighs a highlight's peak and its
  tail alike, so the roughness follows the lobe's shape instead of its few
  brightest samples. ``loss="cos"`` minimises Σ w ((f̂ − f) cosθ_i)² /
  Σ w (f cosθ_i)², the square of :func:`usdbrdf.metrics.cos_nrmse` (radiance
  error under uniform light). Negative measured values are clamped to 0
  inside the logarithm, as in the metric.
* **Constraints by reparameterisation**, so the problem is unconstrained and
  plain LBFGS applies: k_d = sigmoid(u) and F0 = sigmoid(v) in (0, 1) per
  channel; α = α_min + (1 − α_min) sigmoid(t) with α_min = 1e-3 (a GGX lobe
  narrower than that is a mirror) and 1 the most UsdPreviewSurface's
  roughness √α can say (an unbounded α ran to 9.6 on black data: roughness
  3.1 written, a model no renderer draws).
* **Solver.** jaxopt's ScipyMinimize (scipy's L-BFGS-B driving a jitted JAX
  value-and-gradient) in float64 on the 2C + 1 parameters, the sample arrays
  passed as arguments (not closed over). On this 7-parameter problem it
  needs 20–80 iterations; jaxopt's own LBFGS reached the same optimum but
  compiles its line search for seconds per loss, which dominated the fit. The loss is
  not convex in α, so the fit starts from several roughnesses
  (:data:`ALPHA_STARTS`) and keeps the lowest loss; k_d and F0 start from
  the data (a low and a high quantile of f).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .analytic import Microfacet
from .errors import InputError
from .metrics import brdf_errors
from .samples import MeasuredBrdf

__all__ = ["GgxFit", "fit_ggx", "ggx_jax", "ggx_geometry", "ggx_from_geometry", "ALPHA_MIN", "ALPHA_MAX", "ALPHA_STARTS", "LOSSES",
           "MODELS"]

#: Smallest roughness the reparameterisation can reach.
ALPHA_MIN = 1e-3
#: Largest: UsdPreviewSurface's roughness √α lies in [0, 1] (a fit beyond it would be written clamped, so the
#: fitted model would not be the one drawn).
ALPHA_MAX = 1.0
#: Roughnesses the multi-start fit begins from.
ALPHA_STARTS = (0.03, 0.15, 0.5)
#: The losses :func:`fit_ggx` can minimise.
LOSSES = ("log", "cos")


def _jax():
    """jax and jax.numpy with float64 on (the package's one switch, usdbrdf.factor._jax)."""
    from .factor._jax import jax, jnp

    return jax, jnp


def ggx_geometry(wi, wo) -> tuple:
    """What :func:`ggx_jax` needs of a direction pair that does not depend on the parameters: (|h_xy|², h_z,
    tan²θ_i, tan²θ_o, 1/(4 cosθ_i cosθ_o), (1 − cosθ_d)⁵), each (N,). A fit computes them once."""
    _, jnp = _jax()
    wi, wo = jnp.asarray(wi, dtype=jnp.float64), jnp.asarray(wo, dtype=jnp.float64)
    h = wi + wo
    h = h / jnp.sqrt(jnp.sum(h * h, axis=-1, keepdims=True))
    cd = jnp.sqrt(jnp.maximum(0.5 + 0.5 * jnp.sum(wi * wo, axis=-1), 0.0))
    w = 1.0 - jnp.clip(cd, 0.0, 1.0)
    w2 = w * w
    return (h[:, 0] ** 2 + h[:, 1] ** 2, h[:, 2], (wi[:, 0] ** 2 + wi[:, 1] ** 2) / (wi[:, 2] ** 2),
            (wo[:, 0] ** 2 + wo[:, 1] ** 2) / (wo[:, 2] ** 2), 1.0 / (4.0 * wi[:, 2] * wo[:, 2]), w2 * w2 * w)


def ggx_from_geometry(geometry: tuple, kd, f0, alpha):
    """:func:`ggx_jax` from :func:`ggx_geometry`'s terms: the parameter-dependent half of the formula."""
    _, jnp = _jax()
    hxy2, z, ti, to, inv4, schlick = geometry
    a2 = alpha * alpha
    x2 = hxy2 / a2
    d = jnp.where(z > 0.0, 1.0 / (math.pi * a2 * (x2 + z * z) ** 2), 0.0)
    g2 = 1.0 / (1.0 + 0.5 * (jnp.sqrt(1.0 + a2 * ti) - 1.0) + 0.5 * (jnp.sqrt(1.0 + a2 * to) - 1.0))
    spec = d * g2 * inv4
    fresnel = f0 + (1.0 - f0) * schlick[:, None]
    return fresnel * spec[:, None] + kd * (1.0 / math.pi)


def ggx_jax(wi, wo, kd, f0, alpha):
    """The GGX model of :class:`usdbrdf.analytic.Microfacet` (isotropic, height-correlated, Schlick) in JAX.

    ``wi``, ``wo`` (N, 3) strictly above the horizon; ``kd``, ``f0`` (C,);
    ``alpha`` scalar. Returns (N, C) in 1/sr. Mirrors ``Microfacet._eval``:
    the same D, Λ, G2, cosθ_d and Schlick expressions, split into the
    pair's geometry (:func:`ggx_geometry`) and the parameters' part
    (:func:`ggx_from_geometry`).
    """
    return ggx_from_geometry(ggx_geometry(wi, wo), kd, f0, alpha)


@dataclass(frozen=True)
class GgxFit:
    """A fitted isotropic GGX model and how well it fits.

    Attributes:
        diffuse_color: (C,) Lambertian albedo k_d in [0, 1].
        specular_color: (C,) Schlick F0 in [0, 1].
        alpha: GGX roughness α (the distribution's width).
        loss: the loss minimised ("log" or "cos").
        errors: :func:`usdbrdf.metrics.brdf_errors` on the valid samples.
        diagnostics: fit seconds, final loss, iterations and the starts tried.
    """

    diffuse_color: tuple[float, ...]
    specular_color: tuple[float, ...]
    alpha: float
    loss: str
    errors: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    #: "ggx" (:class:`usdbrdf.analytic.Microfacet`) or "preview" (UsdPreviewSurface as Storm shades it,
    #: :mod:`usdbrdf.preview_surface`, specular workflow: F90 = 1).
    model_name: str = "ggx"

    @property
    def roughness(self) -> float:
        """UsdPreviewSurface roughness: the perceptual roughness √α (α = roughness², as in its GGX)."""
        return float(math.sqrt(self.alpha))

    @property
    def ior(self) -> float:
        """Index of refraction whose normal-incidence Fresnel (n−1)²/(n+1)² equals the mean F0."""
        f0 = min(max(float(np.mean(self.specular_color)), 0.0), 0.999)
        r = math.sqrt(f0)
        return float((1.0 + r) / (1.0 - r))

    def texture_bytes(self, dtype="half", mipmaps: bool = False) -> int:
        """An analytic model stores no texture (same signature as Factorization.texture_bytes)."""
        return 0

    def model(self) -> Microfacet:
        """The fit as an :class:`usdbrdf.analytic.Microfacet` (RGB; a grey value is repeated)."""
        def rgb(v) -> tuple[float, float, float]:
            c = [float(x) for x in v]
            return (c[0], c[1], c[2]) if len(c) == 3 else (c[0], c[0], c[0])

        return Microfacet(
            distribution="ggx",
            alpha_x=self.alpha,
            masking="height-correlated",
            fresnel="schlick",
            f0=rgb(self.specular_color),
            kd=rgb(self.diffuse_color),
        )

    def evaluate(self, wi, wo) -> np.ndarray:
        """f̂ at direction pairs (N, 3) × (N, 3) → (N, C) through the fitted model's one definition."""
        wi, wo = np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64)
        if self.model_name == "preview":
            from .preview_surface import preview_brdf

            kd, f0 = np.asarray(self.diffuse_color), np.asarray(self.specular_color)
            return preview_brdf(wi, wo, kd, f0, np.ones_like(f0), self.alpha)
        out = self.model()(wi, wo)
        return out[:, : len(self.diffuse_color)]

    def preview_surface_inputs(self) -> dict:
        """UsdPreviewSurface inputs in the specular workflow (useSpecularWorkflow = 1, metallic unused).

        diffuseColor = k_d, specularColor = F0, roughness = √α; ior is the
        dielectric index of the mean F0 (used by renderers in the metallic
        workflow). Grey values are repeated into RGB.
        """
        def rgb(v):
            v = [float(x) for x in v]
            return v if len(v) == 3 else v[:1] * 3

        return {
            "useSpecularWorkflow": 1,
            "diffuseColor": rgb(self.diffuse_color),
            "specularColor": rgb(self.specular_color),
            "roughness": self.roughness,
            "ior": self.ior,
            "metallic": 0.0,
        }

    def asset_preview(self) -> dict:
        """What :func:`usdbrdf.usd.write_material_asset` takes as ``preview``: the inputs, and the fit's
        ``errors`` (recorded on the asset)."""
        return {**self.preview_surface_inputs(), "errors": dict(self.errors)}


def _logit(p):
    p = np.clip(p, 1e-6, 1 - 1e-6)
    return np.log(p / (1.0 - p))


def _alpha_param(alpha: float) -> float:
    """The unconstrained parameter of roughness α: the inverse of :func:`_unpack`'s map onto (ALPHA_MIN, ALPHA_MAX)."""
    return float(_logit((alpha - ALPHA_MIN) / (ALPHA_MAX - ALPHA_MIN)))


def _unpack(theta, channels: int):
    jax, jnp = _jax()
    kd = jax.nn.sigmoid(theta[:channels])
    f0 = jax.nn.sigmoid(theta[channels : 2 * channels])
    alpha = ALPHA_MIN + (ALPHA_MAX - ALPHA_MIN) * jax.nn.sigmoid(theta[2 * channels])
    return kd, f0, alpha


#: The models :func:`fit_ggx` can fit: (parameter-free geometry of a pair, the rest), numpy or JAX arrays.
MODELS = ("ggx", "preview")


def _model_parts(model: str):
    if model == "preview":
        from .preview_surface import preview_from_geometry, preview_geometry

        return preview_geometry, lambda geometry, kd, f0, alpha: preview_from_geometry(geometry, kd, f0, 1.0, alpha)
    return ggx_geometry, ggx_from_geometry


def _make_loss(loss: str, channels: int, model: str = "ggx"):
    jax, jnp = _jax()
    _, from_geometry = _model_parts(model)

    def objective(theta, geometry, cos, f, w):
        kd, f0, alpha = _unpack(theta, channels)
        fh = from_geometry(geometry, kd, f0, alpha)
        if loss == "log":
            d = jnp.log1p(fh * cos) - jnp.log1p(jnp.maximum(f, 0.0) * cos)
            return jnp.sum(w[:, None] * d * d) / (jnp.sum(w) * channels)
        num = jnp.sum(w[:, None] * ((fh - f) * cos) ** 2)
        den = jnp.sum(w[:, None] * (f * cos) ** 2)
        return num / den

    return objective


@lru_cache(maxsize=16)
def _solver(loss: str, channels: int, maxiter: int, tol: float, model: str = "ggx"):
    """(jaxopt L-BFGS-B solver, jitted objective) for one loss, channel count and model, compiled once per shape."""
    import jaxopt

    jax, _ = _jax()
    objective = _make_loss(loss, channels, model)
    solver = jaxopt.ScipyMinimize(fun=objective, method="L-BFGS-B", maxiter=maxiter, tol=tol, jit=True)
    return solver, jax.jit(objective)


def fit_ggx(
    brdf: MeasuredBrdf,
    loss: str = "log",
    maxiter: int = 500,
    alpha_starts: tuple[float, ...] = ALPHA_STARTS,
    tol: float = 1e-14,
    model: str = "ggx",
) -> GgxFit:
    """Fit k_d, F0 and α of isotropic GGX to the valid samples of ``brdf`` (see the module docstring).

    ``model="preview"`` fits UsdPreviewSurface as Hydra Storm shades it instead
    (:mod:`usdbrdf.preview_surface`, specular workflow): what ``convert``
    writes as the fallback, so that a stock viewer shows the fitted look.

    Args:
        brdf: the measurement; samples with either direction at or below the
            horizon are left out (the model is 0 there by definition).
        loss: "log" (default, Löw et al. 2012's log error) or "cos".
        maxiter: L-BFGS-B iterations per start.
        alpha_starts: roughnesses to start from.
    Returns:
        A :class:`GgxFit`.
    """
    if loss not in LOSSES:
        raise InputError(f"unknown loss {loss!r}; expected one of {LOSSES}")
    if model not in MODELS:
        raise InputError(f"unknown model {model!r}; expected one of {MODELS}")
    jax, jnp = _jax()
    m = brdf.valid & (brdf.weights > 0) & (brdf.wi[:, 2] > 0) & (brdf.wo[:, 2] > 0)
    if np.count_nonzero(m) < 8:
        raise InputError("fit_ggx: fewer than 8 valid samples above the horizon")
    t0 = time.perf_counter()
    c = brdf.num_channels
    wi = jnp.asarray(brdf.wi[m], dtype=jnp.float64)
    wo = jnp.asarray(brdf.wo[m], dtype=jnp.float64)
    f = jnp.asarray(brdf.values[m], dtype=jnp.float64)
    w = jnp.asarray(brdf.weights[m], dtype=jnp.float64)

    fv = np.maximum(brdf.values[m], 0.0)
    kd0 = np.clip(math.pi * np.quantile(fv, 0.1, axis=0), 0.01, 0.95)
    f00 = np.full(c, 0.3)
    solver, objective = _solver(loss, c, int(maxiter), float(tol), model)
    geometry = jax.jit(_model_parts(model)[0])(wi, wo)  # fixed per pair: computed once, not in every evaluation
    cos = wi[:, 2:3]

    starts = []
    best = None
    for a0 in alpha_starts:
        theta0 = jnp.asarray(np.concatenate([_logit(kd0), _logit(f00), [_alpha_param(a0)]]))
        params, state = solver.run(theta0, geometry, cos, f, w)
        value = float(objective(params, geometry, cos, f, w))
        starts.append({"alpha_start": a0, "loss": value, "iterations": int(state.iter_num)})
        if np.isfinite(value) and (best is None or value < best[0]):
            best = (value, params, int(state.iter_num))
    if best is None:
        raise InputError("fit_ggx: the loss is not finite at any start (check the measurement's values)")
    value, params, iterations = best
    kd, f0, alpha = (np.asarray(x) for x in _unpack(params, c))
    fit = GgxFit(
        diffuse_color=tuple(float(x) for x in kd),
        specular_color=tuple(float(x) for x in f0),
        alpha=float(alpha),
        loss=loss,
        model_name=model,
    )
    seconds = time.perf_counter() - t0
    valid = brdf.valid
    errors = brdf_errors(fit.evaluate(brdf.wi[valid], brdf.wo[valid]), brdf.values[valid], brdf.wi[valid], brdf.weights[valid])
    return GgxFit(
        diffuse_color=fit.diffuse_color,
        specular_color=fit.specular_color,
        alpha=fit.alpha,
        loss=loss,
        errors=errors,
        model_name=model,
        diagnostics={
            "fit_seconds": seconds,
            "final_loss": value,
            "iterations": iterations,
            "starts": starts,
            "samples": int(np.count_nonzero(m)),
            "solver": "jaxopt.ScipyMinimize L-BFGS-B, float64, multi-start in alpha",
            "errors": errors,
        },
    )
