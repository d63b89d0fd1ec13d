"""UsdPreviewSurface's direct lighting as Hydra Storm evaluates it: the fallback's one BRDF definition.

The UsdPreviewSurface specification names its inputs, not its BRDF; what every
stock viewer shows is Storm's ``previewSurface.glslfx`` (OpenUSD 25.08, as bpy
5.0.1 ships it), so the fallback is fitted, verified and compared in that
form. Per light, with E = w_o (the eye), L = w_i, H = normalize(L + E),
fresnel = (1 − E·H)⁵ and α = max(roughness, 0.001)²:

    F = mix(F0, F90, fresnel)
    D = (α² + 0.001) / (π ((N·H)² (α² − 1) + 1)²)
    G = N·E / (N·E (1 − k) + k) · N·L / (N·L (1 − k) + k),  k = α / 2
    f = k_d / π · (1 − F) + F G D / (4 N·L N·E + 0.001)

Specular workflow: k_d = diffuseColor, F0 = specularColor, F90 = 1. Metallic
workflow: s = mix(1, diffuseColor, metallic), F0 = mix(R² s, s, metallic),
F90 = s, k_d = diffuseColor (1 − metallic), R = (1 − ior) / (1 + ior).
Clearcoat (default 0) is not modelled. Storm's two 0.001 terms are part of the
look: on a near-mirror (α² ≪ 0.001) the first one sets the peak's height.

:func:`preview_geometry` is what a pair contributes whatever the parameters
(a fit computes it once), :func:`preview_from_geometry` the rest; both take
numpy or JAX arrays. :data:`PREVIEW_GLSL` is the same lines in GLSL, kept here
beside them (its constants formatted from this module's), for the verifier's
fallback pass (:mod:`usdbrdf.verify.gl`), which checks on every render that
the two agree (``fallback_gpu_cpu_max_rel_diff``).
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import xp_of

__all__ = ["preview_geometry", "preview_from_geometry", "preview_brdf", "workflow_colors", "STORM_EPSILON",
           "PREVIEW_GLSL"]

#: The constant Storm adds to D's numerator and to the specular denominator.
STORM_EPSILON = 1e-3


def preview_geometry(wi, wo) -> tuple:
    """(N·L, N·E, N·H, fresnel) of local-frame pairs (N, 3), each (N,): the parameter-free part."""
    xp = xp_of(wi, wo)
    h = wi + wo
    h = h / xp.maximum(xp.sqrt(xp.sum(h * h, axis=-1, keepdims=True)), 1e-12)  # wi = −wo: h = 0, pair unlit
    e_h = xp.clip(xp.sum(wo * h, axis=-1), 0.0, 1.0)
    w = 1.0 - e_h
    w2 = w * w
    return (xp.maximum(wi[:, 2], 0.0), xp.maximum(wo[:, 2], 0.0), xp.maximum(h[:, 2], 0.0), w2 * w2 * w)


def preview_from_geometry(geometry: tuple, kd, f0, f90, alpha):
    """f (N, C) from :func:`preview_geometry`'s terms; ``kd``, ``f0``, ``f90`` (C,), ``alpha`` = roughness²."""
    n_l, n_e, n_h, fresnel = geometry
    xp = xp_of(n_l, kd)
    a2 = alpha * alpha
    d = (a2 + STORM_EPSILON) / (math.pi * (n_h * n_h * (a2 - 1.0) + 1.0) ** 2)
    k = 0.5 * alpha
    g = n_e / (n_e * (1.0 - k) + k) * n_l / (n_l * (1.0 - k) + k)
    f = f0 + (f90 - f0) * fresnel[:, None]
    spec = f * (g * d / (4.0 * n_l * n_e + STORM_EPSILON))[:, None]
    lit = ((n_l > 0.0) & (n_e > 0.0))[:, None]
    return xp.where(lit, kd * (1.0 / math.pi) * (1.0 - f) + spec, 0.0)


#: ``vec3 usdbrdf_preview_brdf(vec3 wi, vec3 wo, vec3 kd, vec3 f0, vec3 f90, float alpha)``: the lines of
#: :func:`preview_geometry` and :func:`preview_from_geometry` in GLSL, in the same order.
PREVIEW_GLSL = """
vec3 usdbrdf_preview_brdf(vec3 wi, vec3 wo, vec3 kd, vec3 f0, vec3 f90, float alpha)
{{
    if (wi.z <= 0.0 || wo.z <= 0.0) return vec3(0.0);
    vec3 h = normalize(wi + wo);
    float n_l = wi.z;
    float n_e = wo.z;
    float n_h = max(h.z, 0.0);
    float w = 1.0 - clamp(dot(wo, h), 0.0, 1.0);
    float fresnel = w * w * w * w * w;
    float a2 = alpha * alpha;
    float q = n_h * n_h * (a2 - 1.0) + 1.0;
    float d = (a2 + {eps}) / ({pi} * q * q);
    float k = 0.5 * alpha;
    float g = n_e / (n_e * (1.0 - k) + k) * n_l / (n_l * (1.0 - k) + k);
    vec3 f = mix(f0, f90, fresnel);
    return kd / {pi} * (1.0 - f) + f * (g * d / (4.0 * n_l * n_e + {eps}));
}}
""".format(eps=repr(STORM_EPSILON), pi=repr(math.pi))


def preview_brdf(wi, wo, kd, f0, f90, alpha):
    """f (N, C) of local-frame pairs; 0 where either direction is at or below the horizon."""
    return preview_from_geometry(preview_geometry(wi, wo), kd, f0, f90, alpha)


def workflow_colors(values: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(k_d, F0, F90, α) (RGB, RGB, RGB, scalar) of UsdPreviewSurface input values (module docstring);
    unset inputs take the schema's defaults."""
    def rgb(name, default):
        v = np.asarray(values.get(name, default), dtype=np.float64).reshape(-1)
        return np.repeat(v, 3) if v.size == 1 else v[:3]

    diffuse = rgb("diffuseColor", (0.18, 0.18, 0.18))
    alpha = max(float(values.get("roughness", 0.5)), 0.001) ** 2
    if int(values.get("useSpecularWorkflow", 0)):
        return diffuse, rgb("specularColor", (0.0, 0.0, 0.0)), np.ones(3), alpha
    metallic = float(values.get("metallic", 0.0))
    ior = float(values.get("ior", 1.5))
    r = (1.0 - ior) / (1.0 + ior)
    spec = (1.0 - metallic) + metallic * diffuse
    f0 = (1.0 - metallic) * (r * r * spec) + metallic * spec
    return diffuse * (1.0 - metallic), f0, spec, alpha
