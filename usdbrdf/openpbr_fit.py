"""Fit OpenPBR Surface (:mod:`usdbrdf.openpbr`) to a measurement: the fallback MaterialX renderers draw.

The loss is the render-weighted error :func:`usdbrdf.metrics.render_rmse`
squared (ln(ε + f̂ cosθ_i) − ln(ε + f cosθ_i), weights w cosθ_i cosθ_o, ε from
the measurement alone), the error a lit, viewed surface shows, minimised by
jaxopt's ScipyMinimize (scipy's L-BFGS-B on a jitted JAX value and gradient,
float64), as :mod:`usdbrdf.ggx_fit` minimises its loss.

Constraints by reparameterisation, so plain L-BFGS applies: every colour,
weight and roughness is a sigmoid (colours and weights in (0, 1); specular
and fuzz roughness in (:data:`ROUGHNESS_MIN`, 1)); the specular IOR is
1 + 2 sigmoid, (1, 3). The loss is not convex (a dielectric and a metal
explain a grey highlight alike; roughness has local minima), so the fit runs
from every start of :data:`STARTS` (and, given the UsdPreviewSurface fit, from
its colour, roughness and IOR) for :data:`SCOUT_ITERATIONS` on a seeded
quarter of the samples, and continues only the lowest to convergence on all
of them (timings in docs/tuning.md). The result is never worse than the point
the continuation started from: a line search that ends somewhere worse is
not taken.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from .errors import InputError
from .metrics import brdf_errors, render_eps, render_weights
from .openpbr import OpenPbr, openpbr_response
from .samples import MeasuredBrdf

__all__ = ["OpenPbrFit", "fit_openpbr", "STARTS", "ROUGHNESS_MIN", "SCOUT_ITERATIONS", "SCOUT_FRACTION"]

#: Smallest specular / fuzz roughness the reparameterisation reaches (α = 1e-4: a mirror on any display).
ROUGHNESS_MIN = 0.01
#: Starts (metalness, specular roughness): a rough and a smooth dielectric, a rough and a smooth metal.
STARTS = ((0.05, 0.5), (0.05, 0.15), (0.9, 0.4), (0.9, 0.1))
#: L-BFGS-B iterations of each start before the best is continued, and the share of the samples they see.
SCOUT_ITERATIONS = 40
SCOUT_FRACTION = 0.25


def _logit(p):
    p = np.clip(np.asarray(p, dtype=np.float64), 1e-6, 1 - 1e-6)
    return np.log(p / (1.0 - p))


def _unpack(theta, c: int) -> dict:
    """θ → the :class:`OpenPbr` fields as JAX arrays (see the module docstring)."""
    import jax

    s = jax.nn.sigmoid
    k = 0
    out = {}
    for name, size in _LAYOUT(c):
        value = theta[k : k + size] if size > 1 else theta[k]
        k += size
        if name == "specular_ior":
            out[name] = 1.0 + 2.0 * s(value)
        elif name in ("specular_roughness", "fuzz_roughness"):
            out[name] = ROUGHNESS_MIN + (1.0 - ROUGHNESS_MIN) * s(value)
        else:
            out[name] = s(value)
    return out


def _LAYOUT(c: int) -> tuple[tuple[str, int], ...]:
    """(field, size) of θ, in order."""
    return (("base_color", c), ("base_metalness", 1), ("base_diffuse_roughness", 1), ("specular_color", c),
            ("specular_roughness", 1), ("specular_ior", 1), ("coat_weight", 1), ("coat_roughness", 1),
            ("fuzz_weight", 1), ("fuzz_color", c), ("fuzz_roughness", 1))


def _theta0(c: int, base_color, metalness: float, roughness: float, ior: float = 1.5) -> np.ndarray:
    roughness = min(max(roughness, ROUGHNESS_MIN + 1e-3), 1.0 - 1e-3)
    start = {"base_color": np.clip(np.asarray(base_color, dtype=np.float64), 0.02, 0.98), "base_metalness": metalness,
             "base_diffuse_roughness": 0.1, "specular_color": np.full(c, 0.9),
             "specular_roughness": (roughness - ROUGHNESS_MIN) / (1 - ROUGHNESS_MIN),
             "specular_ior": (min(max(ior, 1.02), 2.98) - 1.0) / 2.0, "coat_weight": 0.02, "coat_roughness": 0.2, "fuzz_weight": 0.02,
             "fuzz_color": np.full(c, 0.5), "fuzz_roughness": 0.5}
    return np.concatenate([np.atleast_1d(_logit(start[name])).repeat(size if np.ndim(start[name]) == 0 else 1)
                           for name, size in _LAYOUT(c)])


@lru_cache(maxsize=8)
def _solver(c: int, maxiter: int, tol: float):
    """(jaxopt L-BFGS-B solver, jitted objective) for ``c`` channels, compiled once per shape."""
    import jax
    import jax.numpy as jnp
    import jaxopt

    def objective(theta, wi, wo, f, w, eps):
        response = openpbr_response(wi, wo, _unpack(theta, c))
        d = jnp.log(eps + response) - jnp.log(eps + jnp.maximum(f, 0.0) * wi[:, 2:3])
        return jnp.sum(w[:, None] * d * d) / (jnp.sum(w) * c)

    solver = jaxopt.ScipyMinimize(fun=objective, method="L-BFGS-B", maxiter=maxiter, tol=tol, jit=True)
    return solver, jax.jit(objective)


@dataclass(frozen=True)
class OpenPbrFit:
    """A fitted OpenPBR Surface and how well it fits (``errors``: :func:`usdbrdf.metrics.brdf_errors` on the
    valid samples, ``render_rmse`` included; ``diagnostics``: seconds, loss, iterations, starts)."""

    params: OpenPbr
    errors: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)

    def evaluate(self, wi, wo) -> np.ndarray:
        return self.params.evaluate(wi, wo)

    def asset_openpbr(self) -> dict:
        """What :func:`usdbrdf.usd.write_material_asset` takes as ``openpbr``: the inputs and the fit's errors."""
        return {**self.params.inputs(), "errors": dict(self.errors)}


def fit_openpbr(brdf: MeasuredBrdf, maxiter: int = 150, tol: float = 1e-10, starts=STARTS,
                preview=None) -> OpenPbrFit:
    """Fit OpenPBR Surface to the valid samples of ``brdf`` above the horizon (module docstring); ``preview``
    (a :class:`usdbrdf.ggx_fit.GgxFit` of the same measurement) adds a start at its parameters."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    m = brdf.valid & (brdf.weights > 0) & (brdf.wi[:, 2] > 0) & (brdf.wo[:, 2] > 0)
    if np.count_nonzero(m) < 16:
        raise InputError("fit_openpbr: fewer than 16 valid samples above the horizon")
    t0 = time.perf_counter()
    c = brdf.num_channels
    wi_np, wo_np, f_np = brdf.wi[m], brdf.wo[m], brdf.values[m]
    w_np = render_weights(wi_np, wo_np, brdf.weights[m])
    eps = render_eps(f_np, wi_np, w_np)
    def arrays(keep):
        return tuple(jnp.asarray(a[keep], dtype=jnp.float64) for a in (wi_np, wo_np, f_np, w_np)) + (jnp.float64(eps),)

    args = arrays(slice(None))
    scout = arrays(np.random.default_rng(0).random(len(wi_np)) < SCOUT_FRACTION) if len(wi_np) >= 256 else args
    scout_solver, _ = _solver(c, SCOUT_ITERATIONS, float(tol))
    solver, objective = _solver(c, int(maxiter), float(tol))
    # a diffuse start from the data: π × a low quantile of f
    base0 = np.clip(np.pi * np.quantile(np.maximum(f_np, 0.0), 0.1, axis=0), 0.02, 0.95)
    begin = [(f"metalness {m:g}, roughness {r:g}", _theta0(c, base0 if m < 0.5 else np.full(c, 0.8), m, r))
             for m, r in starts]
    if preview is not None:
        begin.append(("UsdPreviewSurface fit", _theta0(c, np.resize(preview.diffuse_color, c), 0.05,
                                                        preview.roughness, preview.ior)))
    tried, best = [], None
    for label, theta0 in begin:
        theta, state = scout_solver.run(jnp.asarray(theta0), *scout)
        value = float(objective(theta, *scout))
        tried.append({"start": label, "scout_loss": value, "iterations": int(state.iter_num)})
        if np.isfinite(value) and (best is None or value < best[0]):
            best = (value, theta)
    if best is None:
        raise InputError("fit_openpbr: the loss is not finite at any start (check the measurement's values)")
    theta, state = solver.run(best[1], *args)
    value, iterations = float(objective(theta, *args)), int(state.iter_num)
    start_value = float(objective(best[1], *args))
    if not value <= start_value:  # the continuation ended somewhere worse (or not finite): keep where it began
        theta, value = best[1], start_value
    p = {k: np.asarray(v) for k, v in _unpack(theta, c).items()}
    fields: dict[str, Any] = {k: (tuple(float(x) for x in v) if v.ndim else float(v)) for k, v in p.items()}
    params = OpenPbr(**fields)
    seconds = time.perf_counter() - t0
    valid = brdf.valid
    errors = brdf_errors(params.evaluate(brdf.wi[valid], brdf.wo[valid]), brdf.values[valid], brdf.wi[valid],
                         brdf.weights[valid], wo=brdf.wo[valid])
    return OpenPbrFit(params=params, errors=errors, diagnostics={
        "fit_seconds": seconds, "final_loss": value, "iterations": iterations, "starts": tried,
        "samples": int(np.count_nonzero(m)), "solver": "jaxopt.ScipyMinimize L-BFGS-B, float64, render loss"})
