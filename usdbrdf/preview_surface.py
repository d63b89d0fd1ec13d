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
numpy or JAX arrays. Both are written once (``_geometry``, ``_from_geometry``)
against a handful of operations, which either evaluate arrays or record GLSL:
:data:`PREVIEW_GLSL`, the verifier's fallback pass (:mod:`usdbrdf.verify.gl`),
is generated from that one definition; every render checks that the two agree
(``fallback_gpu_cpu_max_rel_diff``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .geometry import xp_of

__all__ = ["preview_geometry", "preview_from_geometry", "preview_brdf", "workflow_colors", "workflow_arrays",
           "PREVIEW_DEFAULTS", "STORM_EPSILON", "PREVIEW_GLSL"]

#: The constant Storm adds to D's numerator and to the specular denominator.
STORM_EPSILON = 1e-3


# --- the one definition -------------------------------------------------------------------------
# Written once against a small set of operations (``ops``): _ArrayOps evaluates it on numpy or JAX arrays,
# _GlslOps records it as GLSL statements. Both follow the module docstring line by line.


def _geometry(ops, wi, wo) -> tuple[Any, Any, Any, Any]:
    """(N·L, N·E, N·H, fresnel) of a pair: what it contributes whatever the parameters."""
    h = ops.let("h", ops.normalize(wi + wo))
    n_l = ops.let("n_l", ops.max(ops.z(wi), 0.0))
    n_e = ops.let("n_e", ops.max(ops.z(wo), 0.0))
    n_h = ops.let("n_h", ops.max(ops.z(h), 0.0))
    w = ops.let("w", 1.0 - ops.clamp(ops.dot(wo, h), 0.0, 1.0))
    w2 = ops.let("w2", w * w)
    return n_l, n_e, n_h, ops.let("fresnel", w2 * w2 * w)


def _workflow(ops, diffuse, specular, metallic, ior, roughness, specular_workflow):
    """(k_d, F0, F90, α) of UsdPreviewSurface's inputs in either workflow (module docstring)."""
    alpha = ops.let("alpha", ops.max(roughness, 0.001) * ops.max(roughness, 0.001))
    r = ops.let("r", (1.0 - ior) / (1.0 + ior))
    spec = ops.let("spec", (1.0 - metallic) + metallic * diffuse)
    kd = ops.select(specular_workflow, diffuse, diffuse * (1.0 - metallic))
    f0 = ops.select(specular_workflow, specular, (1.0 - metallic) * (r * r * spec) + metallic * spec)
    f90 = ops.select(specular_workflow, ops.vec3(1.0, spec), spec)
    return kd, f0, f90, alpha


def _from_geometry(ops, n_l, n_e, n_h, fresnel, kd, f0, f90, alpha):
    """f from :func:`_geometry`'s terms: Storm's D, G and Fresnel-weighted diffuse; 0 unless both are lit."""
    a2 = ops.let("a2", alpha * alpha)
    q = ops.let("q", n_h * n_h * (a2 - 1.0) + 1.0)
    d = ops.let("d", (a2 + STORM_EPSILON) / (math.pi * q * q))
    k = ops.let("k", 0.5 * alpha)
    g = ops.let("g", n_e / (n_e * (1.0 - k) + k) * n_l / (n_l * (1.0 - k) + k))
    f = ops.let("f", f0 + (f90 - f0) * fresnel)
    return ops.lit(n_l, n_e, kd * (1.0 / math.pi) * (1.0 - f) + f * (g * d / (4.0 * n_l * n_e + STORM_EPSILON)))


class _ArrayOps:
    """The operations on (N, 3) directions and (N,) or (N, 1) terms of numpy or JAX arrays."""

    def __init__(self, xp):
        self.xp = xp

    def let(self, name, value):
        return value

    def normalize(self, v):  # wi = −wo: h = 0 and the pair is unlit (lit() gives 0)
        return v / self.xp.maximum(self.xp.sqrt(self.xp.sum(v * v, axis=-1, keepdims=True)), 1e-12)

    def z(self, v):
        return v[:, 2]

    def dot(self, a, b):
        return self.xp.sum(a * b, axis=-1)

    def max(self, a, b):
        return self.xp.maximum(a, b)

    def clamp(self, a, lo, hi):
        return self.xp.clip(a, lo, hi)

    def lit(self, n_l, n_e, value):
        return self.xp.where((n_l > 0.0) & (n_e > 0.0), value, 0.0)

    def select(self, flag, a, b):
        return self.xp.where(flag, a, b)

    def vec3(self, x, like):
        return x + 0.0 * like


def preview_geometry(wi, wo) -> tuple:
    """(N·L, N·E, N·H, fresnel) of local-frame pairs (N, 3), each (N,): the parameter-free part."""
    return _geometry(_ArrayOps(xp_of(wi, wo)), wi, wo)


def preview_from_geometry(geometry: tuple, kd, f0, f90, alpha):
    """f (N, C) from :func:`preview_geometry`'s terms; ``kd``, ``f0``, ``f90`` (C,), ``alpha`` = roughness²."""
    n_l, n_e, n_h, fresnel = (t[:, None] for t in geometry)  # (N, 1): broadcast against (C,) colours
    return _from_geometry(_ArrayOps(xp_of(n_l, kd)), n_l, n_e, n_h, fresnel, kd, f0, f90, alpha)


class _Glsl:
    """A GLSL expression and its type ("float" or "vec3"); arithmetic builds new ones."""

    def __init__(self, code: str, kind: str):
        self.code, self.kind = code, kind

    @staticmethod
    def of(x) -> _Glsl:
        return x if isinstance(x, _Glsl) else _Glsl(repr(float(x)), "float")

    def _op(self, op: str, other, swap: bool = False) -> _Glsl:
        a, b = (self.of(other), self) if swap else (self, self.of(other))
        return _Glsl(f"({a.code} {op} {b.code})", "vec3" if "vec3" in (a.kind, b.kind) else "float")

    def __add__(self, o): return self._op("+", o)
    def __radd__(self, o): return self._op("+", o, True)
    def __sub__(self, o): return self._op("-", o)
    def __rsub__(self, o): return self._op("-", o, True)
    def __mul__(self, o): return self._op("*", o)
    def __rmul__(self, o): return self._op("*", o, True)
    def __truediv__(self, o): return self._op("/", o)
    def __rtruediv__(self, o): return self._op("/", o, True)


class _GlslOps:
    """The operations recorded as GLSL statements (``lines``), one local per :meth:`let`."""

    def __init__(self):
        self.lines: list[str] = []

    def let(self, name, value: _Glsl) -> _Glsl:
        self.lines.append(f"    {value.kind} {name} = {value.code};")
        return _Glsl(name, value.kind)

    def normalize(self, v):
        return _Glsl(f"normalize({v.code})", "vec3")

    def z(self, v):
        return _Glsl(f"{v.code}.z", "float")

    def dot(self, a, b):
        return _Glsl(f"dot({a.code}, {b.code})", "float")

    def max(self, a, b):
        return _Glsl(f"max({a.code}, {_Glsl.of(b).code})", a.kind)

    def clamp(self, a, lo, hi):
        return _Glsl(f"clamp({a.code}, {_Glsl.of(lo).code}, {_Glsl.of(hi).code})", a.kind)

    def lit(self, n_l, n_e, value):
        self.lines.append(f"    return ({n_l.code} > 0.0 && {n_e.code} > 0.0) ? {value.code} : vec3(0.0);")
        return value

    def select(self, flag, a, b):
        return _Glsl(f"({flag.code} ? {a.code} : {b.code})", a.kind)

    def vec3(self, x, like):
        return _Glsl(f"vec3({_Glsl.of(x).code})", "vec3")


def _preview_glsl() -> str:
    """``usdbrdf_preview_brdf`` in GLSL, recorded from :func:`_geometry` and :func:`_from_geometry`."""
    ops = _GlslOps()
    wi, wo = _Glsl("wi", "vec3"), _Glsl("wo", "vec3")
    n_l, n_e, n_h, fresnel = _geometry(ops, wi, wo)
    _from_geometry(ops, n_l, n_e, n_h, fresnel, _Glsl("kd", "vec3"), _Glsl("f0", "vec3"), _Glsl("f90", "vec3"),
                   _Glsl("alpha", "float"))
    body = "\n".join(ops.lines)
    return ("\nvec3 usdbrdf_preview_brdf(vec3 wi, vec3 wo, vec3 kd, vec3 f0, vec3 f90, float alpha)\n{\n"
            f"{body}\n}}\n")


def _workflow_glsl() -> str:
    """``usdbrdf_preview_workflow`` in GLSL, recorded from :func:`_workflow`."""
    ops = _GlslOps()
    kd, f0, f90, alpha = _workflow(ops, _Glsl("diffuse", "vec3"), _Glsl("specular", "vec3"),
                                   _Glsl("metallic", "float"), _Glsl("ior", "float"), _Glsl("roughness", "float"),
                                   _Glsl("(specular_workflow != 0)", "bool"))
    body = "\n".join(ops.lines + [f"    kd = {kd.code};", f"    f0 = {f0.code};", f"    f90 = {f90.code};",
                                  f"    alpha_out = {alpha.code};"])
    return ("\nvoid usdbrdf_preview_workflow(vec3 diffuse, vec3 specular, float metallic, float ior, float roughness, "
            "int specular_workflow,\n                              out vec3 kd, out vec3 f0, out vec3 f90, "
            f"out float alpha_out)\n{{\n{body}\n}}\n")


#: ``vec3 usdbrdf_preview_brdf(vec3 wi, vec3 wo, vec3 kd, vec3 f0, vec3 f90, float alpha)``: the BRDF above, and
#: ``void usdbrdf_preview_workflow(diffuse, specular, metallic, ior, roughness, specular_workflow, out kd, out f0,
#: out f90, out alpha)``: the workflow; both generated from the same definitions the numpy/JAX functions evaluate.
PREVIEW_GLSL = _preview_glsl() + _workflow_glsl()


def preview_brdf(wi, wo, kd, f0, f90, alpha):
    """f (N, C) of local-frame pairs; 0 where either direction is at or below the horizon."""
    return preview_from_geometry(preview_geometry(wi, wo), kd, f0, f90, alpha)


#: UsdPreviewSurface's defaults of the inputs the workflow reads.
PREVIEW_DEFAULTS = {"diffuseColor": (0.18, 0.18, 0.18), "specularColor": (0.0, 0.0, 0.0), "roughness": 0.5,
                    "metallic": 0.0, "ior": 1.5, "useSpecularWorkflow": 0}


def workflow_colors(values: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(k_d, F0, F90, α) (RGB, RGB, RGB, scalar) of UsdPreviewSurface input values (module docstring);
    unset inputs take the schema's defaults."""
    def rgb(name):
        v = np.asarray(values.get(name, PREVIEW_DEFAULTS[name]), dtype=np.float64).reshape(-1)
        return np.repeat(v, 3) if v.size == 1 else v[:3]

    scalar = lambda name: float(values.get(name, PREVIEW_DEFAULTS[name]))  # noqa: E731
    kd, f0, f90, alpha = _workflow(_ArrayOps(np), rgb("diffuseColor"), rgb("specularColor"), scalar("metallic"),
                                   scalar("ior"), scalar("roughness"), bool(int(values.get("useSpecularWorkflow", 0))))
    return np.asarray(kd, dtype=np.float64), np.asarray(f0, dtype=np.float64), np.asarray(f90, dtype=np.float64), \
        float(alpha)


def workflow_arrays(diffuse, specular, metallic, ior, roughness, specular_workflow: bool):
    """:func:`workflow_colors` of per-pixel inputs: colours (M, 3), scalars (M,) → k_d, F0, F90 (M, 3), α (M,)."""
    m = np.asarray(metallic, dtype=np.float64)[:, None]
    rough = np.asarray(roughness, dtype=np.float64)
    kd, f0, f90, alpha = _workflow(_ArrayOps(np), np.asarray(diffuse, dtype=np.float64),
                                   np.asarray(specular, dtype=np.float64), m,
                                   np.asarray(ior, dtype=np.float64)[:, None], rough, bool(specular_workflow))
    return kd, f0, np.broadcast_to(f90, np.shape(kd)), alpha
