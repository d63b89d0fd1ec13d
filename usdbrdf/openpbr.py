"""OpenPBR Surface's direct lighting as MaterialX's hardware shaders evaluate it: the OpenPBR fallback's BRDF.

Every renderer that reads MaterialX draws ``ND_open_pbr_surface_surfaceshader``
from the node graph of ``libraries/bxdf/open_pbr_surface.mtlx``; the
real-time ones (Storm's MaterialX path, MaterialX's own viewer) run that graph
through MaterialX's GLSL closures (``libraries/pbrlib/genglsl``). This module
restates the part of that graph an opaque, non-emissive, isotropic material
uses, node for node, so the fit minimises the error of what Storm draws:

* ``diffuse_bsdf``: ``oren_nayar_diffuse_bsdf`` with energy compensation
  (``mx_oren_nayar_compensated_diffuse``, Fujii's improved Oren–Nayar plus
  a multiple-scattering lobe), colour ``base_color``, roughness
  ``base_diffuse_roughness``;
* ``dielectric_reflection``: ``dielectric_bsdf`` (R) tinted by
  ``specular_color``, exact dielectric Fresnel of the coat-modulated IOR,
  GGX D and height-correlated Smith G2, MaterialX's energy compensation
  1 + F (1 − E)/E with E its analytic directional-albedo fit;
  ``dielectric_base`` = layer(reflection, diffuse): the diffuse is weighted by
  the reflection's throughput 1 − E(F0) comp;
* ``metal_bsdf``: ``generalized_schlick_bsdf`` with F0 = ``base_color``,
  F82 = ``specular_color``, F90 = 1 (Hoffman's F82 Schlick);
  ``base_substrate`` = mix(dielectric base, metal, ``base_metalness``);
* ``coat_layer``: a clear ``dielectric_bsdf`` of IOR 1.6 weighted by
  ``coat_weight`` (roughness ``coat_roughness``) over the base, darkened as
  the graph darkens it (``coat_darkening`` 1), with the specular roughness
  widened by the coat (``effective_specular_roughness``);
* ``fuzz_layer``: ``sheen_bsdf`` in Zeltner mode (an LTC sheen) weighted by
  ``fuzz_weight``, colour ``fuzz_color``, roughness ``fuzz_roughness``, over
  everything.

``base_weight`` and ``specular_weight`` stay 1 (their effect is in the colours
and the IOR; the graph's metal edge colour, which differs between OpenPBR 1.1
and 1.1.1, then agrees), anisotropy, thin film, transmission, subsurface and
emission stay 0. A node's ``response`` is f cosθ_i (``NdotL`` cancels in the
microfacet lobes); :func:`openpbr_brdf` divides it out. Cosines are clamped
to ``M_FLOAT_EPS`` as the GLSL clamps them. Where the GLSL takes a square root
or an arccosine at the end of its range (sin θ at normal incidence, the IOR's
√F0 at IOR 1), the argument is kept :data:`GRADIENT_GUARD` inside it: the
value moves by less than 1e-6, and the fit's gradient stays finite. Everything takes numpy or JAX
arrays (:func:`usdbrdf.geometry.xp_of`), so the fit
(:mod:`usdbrdf.openpbr_fit`) differentiates the same code that evaluates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .geometry import xp_of

__all__ = ["OpenPbr", "openpbr_response", "openpbr_brdf", "OPENPBR_NODE_ID", "OPENPBR_FIXED", "M_FLOAT_EPS",
           "COAT_IOR"]

#: The Sdr/MaterialX node definition of OpenPBR Surface.
OPENPBR_NODE_ID = "ND_open_pbr_surface_surfaceshader"
#: MaterialX GLSL's ``M_FLOAT_EPS``: the floor of every clamped cosine and roughness.
M_FLOAT_EPS = 1e-8
#: How far inside its domain a square root's or arccosine's argument is kept (see the module docstring).
GRADIENT_GUARD = 1e-12
#: OpenPBR's default coat IOR, kept: the coat is a clear lacquer, its weight and roughness are fitted.
COAT_IOR = 1.6
#: Inputs written with these values whatever the fit (the module docstring says why).
OPENPBR_FIXED = {"base_weight": 1.0, "specular_weight": 1.0, "coat_ior": COAT_IOR, "coat_color": (1.0, 1.0, 1.0),
                 "coat_darkening": 1.0}


@dataclass(frozen=True)
class OpenPbr:
    """The OpenPBR Surface inputs this module models (colours per channel, the rest scalars)."""

    base_color: tuple[float, ...] = (0.8, 0.8, 0.8)
    base_metalness: float = 0.0
    base_diffuse_roughness: float = 0.0
    specular_color: tuple[float, ...] = (1.0, 1.0, 1.0)
    specular_roughness: float = 0.3
    specular_ior: float = 1.5
    coat_weight: float = 0.0
    coat_roughness: float = 0.0
    fuzz_weight: float = 0.0
    fuzz_color: tuple[float, ...] = (1.0, 1.0, 1.0)
    fuzz_roughness: float = 0.5

    def inputs(self) -> dict[str, Any]:
        """Every OpenPBR input this material sets (the fitted ones and :data:`OPENPBR_FIXED`), colours as RGB."""
        out: dict[str, Any] = dict(OPENPBR_FIXED)
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple):
                value = tuple(float(x) for x in (value if len(value) == 3 else value[:1] * 3))
            else:
                value = float(value)
            out[f.name] = value
        return out

    def arrays(self, xp=np) -> dict[str, Any]:
        """The inputs as arrays of ``xp`` (what :func:`openpbr_response` takes)."""
        return {f.name: xp.asarray(getattr(self, f.name), dtype=xp.float64) for f in fields(self)}

    def evaluate(self, wi, wo) -> np.ndarray:
        """f (N, C) at local-frame pairs; 0 where either direction is at or below the horizon."""
        return np.asarray(openpbr_brdf(np.asarray(wi, np.float64), np.asarray(wo, np.float64), self.arrays()))


# --- the closures, as libraries/pbrlib/genglsl states them -----------------------------------------------------


def _sq(x):
    return x * x


def _mix(a, b, t):
    return a + (b - a) * t


def _ggx_ndf(h, alpha):
    """``mx_ggx_NDF`` for an isotropic α (h in the local frame)."""
    denom = (h[:, 0:1] ** 2 + h[:, 1:2] ** 2) / _sq(alpha) + h[:, 2:3] ** 2
    return 1.0 / (math.pi * _sq(alpha) * _sq(denom))


def _smith_g2(xp, n_l, n_v, alpha):
    """``mx_ggx_smith_G2``: height-correlated Smith masking–shadowing."""
    a2 = _sq(alpha)
    lam_l = xp.sqrt(a2 + (1.0 - a2) * _sq(n_l))
    lam_v = xp.sqrt(a2 + (1.0 - a2) * _sq(n_v))
    return 2.0 / (lam_l / n_l + lam_v / n_v)


_ALBEDO_FIT = np.array([  # mx_ggx_dir_albedo_analytic: rows are the terms 1, x, y, xy, x², y², x²y, xy², x²y²
    [0.1003, 0.9345, 1.0, 1.0], [-0.6303, -2.323, -1.765, 0.2281], [9.748, 2.229, 8.263, 15.94],
    [-2.038, -3.748, 11.53, -55.83], [29.34, 1.424, 28.96, 13.08], [-8.245, -0.7684, -7.507, 41.26],
    [-26.44, 1.436, -36.11, 54.9], [19.99, 0.2913, 15.86, 300.2], [-5.448, 0.6286, 33.37, -285.1]])


def _dir_albedo_ab(xp, n_v, alpha):
    """(A, B) of ``mx_ggx_dir_albedo_analytic``: E(F0, F90) = F0 A + F90 B."""
    x, y = n_v, alpha
    terms = [1.0, x, y, x * y, x * x, y * y, x * x * y, x * y * y, x * x * y * y]
    c = _ALBEDO_FIT
    r = [sum(t * float(c[k, j]) for k, t in enumerate(terms)) for j in range(4)]
    return xp.clip(r[0] / r[2], 0.0, 1.0), xp.clip(r[1] / r[3], 0.0, 1.0)


def _energy_compensation(xp, n_v, alpha, f):
    """``mx_ggx_energy_compensation``: 1 + F (1 − E)/E, E the albedo of a white lobe."""
    a, b = _dir_albedo_ab(xp, n_v, alpha)
    ess = a + b
    return 1.0 + f * (1.0 - ess) / ess


def _fresnel_dielectric(xp, c, ior):
    """``mx_fresnel_dielectric`` (total internal reflection: 1)."""
    g2 = ior * ior + c * c - 1.0
    g = xp.sqrt(xp.maximum(g2, 1e-30))
    f = 0.5 * _sq((g - c) / (g + c)) * (1.0 + _sq(((g + c) * c - 1.0) / ((g - c) * c + 1.0)))
    return xp.where(g2 < 0.0, 1.0, f)


def _ior_to_f0(ior):
    return _sq((ior - 1.0) / (ior + 1.0))


def _fresnel_f82(xp, c, f0, f82, f90):
    """``mx_fresnel_hoffman_schlick`` with exponent 5."""
    cos_max = 1.0 / 7.0
    factor = 1.0 / (cos_max * (1.0 - cos_max) ** 6)
    a = _mix(f0, f90, (1.0 - cos_max) ** 5) * (1.0 - f82) * factor
    x = xp.clip(c, 0.0, 1.0)
    return _mix(f0, f90, (1.0 - x) ** 5) - a * x * (1.0 - x) ** 6


def _microfacet(d, g, comp, f, n_v):
    """D F G comp / (4 N·V): a microfacet node's response (f cosθ_i)."""
    return d * f * g * comp / (4.0 * n_v)


def _oren_nayar_compensated(xp, n_v, n_l, l_v, roughness, color):
    """``mx_oren_nayar_compensated_diffuse`` times N·L / π: the energy-compensated diffuse response."""
    c1 = 0.5 - 2.0 / (3.0 * math.pi)
    c2 = 2.0 / 3.0 - 28.0 / (15.0 * math.pi)
    s = l_v - n_l * n_v
    stinv = xp.where(s > 0.0, s / xp.maximum(n_l, n_v), s)
    a = 1.0 / (1.0 + c1 * roughness)
    single = color * a * (1.0 + roughness * stinv)

    def fujii_albedo(cos):
        si = xp.sqrt(xp.maximum(GRADIENT_GUARD, 1.0 - cos * cos))
        g = (si * (xp.arccos(xp.clip(cos, -1.0, 1.0 - GRADIENT_GUARD)) - si * cos)
             + 2.0 * ((si / cos) * (1.0 - si ** 3) - si) / 3.0)
        return a + roughness * a * g / math.pi

    avg = a * (1.0 + c2 * roughness)
    multi_color = color * color * avg / (1.0 - color * xp.maximum(0.0, 1.0 - avg))
    multi = (multi_color * xp.maximum(M_FLOAT_EPS, 1.0 - fujii_albedo(n_v)) * xp.maximum(M_FLOAT_EPS, 1.0 - fujii_albedo(n_l))
             / xp.maximum(M_FLOAT_EPS, 1.0 - avg))
    return (single + multi) * n_l / math.pi


def _zeltner_sheen(xp, wi, wo, n_v, roughness):
    """(f cosθ_i of the LTC sheen, its directional albedo): ``mx_zeltner_sheen_brdf`` and ``…_dir_albedo``."""
    y = xp.clip(roughness, 0.01, 1.0)
    x = n_v
    s = y * (0.0206607 + 1.58491 * y) / (0.0379424 + y * (1.32227 + y))
    m = y * (-0.193854 + y * (-1.14885 + y * (1.7932 - 0.95943 * y * y))) / (0.046391 + y)
    o = y * (0.000654023 + (-0.0207818 + 0.119681 * y) * y) / (1.26264 + y * (-1.92021 + y))
    albedo = xp.exp(-0.5 * _sq((x - m) / s)) / (s * math.sqrt(2.0 * math.pi)) + o
    a_inv = (2.58126 * x + 0.813703 * y) * y / (1.0 + 0.310327 * x * x + 2.60994 * x * y)
    b_inv = xp.sqrt(xp.maximum(1.0 - x, GRADIENT_GUARD)) * (y - 1.0) * y * y * y / (
        0.0000254053 + 1.71228 * x - 1.71506 * x * y + 1.34174 * y * y)
    # the LTC frame: X along wo's tangential part (any X when wo is the normal: b_inv is 0 there)
    t = wo[:, 0:2]
    t_len2 = xp.sum(t * t, axis=-1, keepdims=True)
    t = xp.where(t_len2 > 0.0, t / xp.sqrt(xp.maximum(t_len2, 1e-300)), xp.asarray([1.0, 0.0]))
    lx = wi[:, 0:1] * t[:, 0:1] + wi[:, 1:2] * t[:, 1:2]
    ly = -wi[:, 0:1] * t[:, 1:2] + wi[:, 1:2] * t[:, 0:1]  # Y = N × X
    lz = wi[:, 2:3]
    ox, oy, oz = a_inv * lx + b_inv * lz, a_inv * ly, lz
    len2 = ox * ox + oy * oy + oz * oz
    return albedo * xp.maximum(oz, 0.0) / math.pi * _sq(a_inv / len2), albedo


def openpbr_response(wi, wo, p: dict):
    """f cosθ_i (N, C) of OpenPBR Surface (module docstring) at local-frame pairs (N, 3); ``p`` holds
    :class:`OpenPbr`'s fields as arrays (colours (C,), the rest scalars). 0 unless both directions are above
    the horizon."""
    xp = xp_of(wi, wo, *p.values())
    eps = M_FLOAT_EPS
    n_v = xp.clip(wo[:, 2:3], eps, 1.0)
    n_l = xp.clip(wi[:, 2:3], eps, 1.0)
    h = wi + wo
    h = h / xp.maximum(xp.sqrt(xp.sum(h * h, axis=-1, keepdims=True)), 1e-12)
    v_h = xp.clip(xp.sum(wo * h, axis=-1, keepdims=True), eps, 1.0)
    l_v = xp.clip(xp.sum(wi * wo, axis=-1, keepdims=True), eps, 1.0)

    coat_w = p["coat_weight"]
    # main_roughness: the specular roughness widened by the coat, α = r² (isotropic open_pbr_anisotropy)
    spec_r = p["specular_roughness"]
    coated_r = xp.minimum(1.0, 2.0 * p["coat_roughness"] ** 4 + spec_r ** 4) ** 0.25
    alpha = xp.clip(_sq(_mix(spec_r, coated_r, coat_w)), eps, 1.0)
    d = _ggx_ndf(h, alpha)
    g = _smith_g2(xp, n_l, n_v, alpha)

    # dielectric_reflection over the diffuse base
    ratio = p["specular_ior"] / COAT_IOR
    eta_s = _mix(p["specular_ior"], xp.where(ratio > 1.0, ratio, 1.0 / ratio), coat_w)
    # √(clamp(F0 · specular_weight)) with the weight 1: |η − 1| / (η + 1), written so (not √((η−1)²/(η+1)²))
    # so that its gradient is finite at η = 1
    root_f0 = xp.minimum(xp.abs(eta_s - 1.0) / (eta_s + 1.0), math.sqrt(0.99999))
    e_mod = xp.sign(eta_s - 1.0) * root_f0
    eta = (1.0 + e_mod) / (1.0 - e_mod)
    f_d = _fresnel_dielectric(xp, v_h, eta)
    comp_d = _energy_compensation(xp, n_v, alpha, f_d)
    a_ab, b_ab = _dir_albedo_ab(xp, n_v, alpha)
    spec = _microfacet(d, g, comp_d, f_d, n_v) * xp.maximum(p["specular_color"], 0.0)
    spec_throughput = 1.0 - (_ior_to_f0(eta) * a_ab + b_ab) * comp_d
    diffuse = _oren_nayar_compensated(xp, n_v, n_l, l_v, p["base_diffuse_roughness"],
                                      xp.maximum(p["base_color"], 0.0))
    dielectric = spec + diffuse * spec_throughput

    # metal_bsdf: F82-tinted Schlick
    f0_m = xp.maximum(p["base_color"], 0.0)
    f_m = _fresnel_f82(xp, v_h, f0_m, xp.maximum(p["specular_color"], 0.0), 1.0)
    metal = _microfacet(d, g, _energy_compensation(xp, n_v, alpha, f_m), f_m, n_v)
    base = _mix(dielectric, metal, p["base_metalness"])

    # coat_layer: the darkened base under a clear coat
    f0_c = _ior_to_f0(COAT_IOR)
    k_coat = 1.0 - (1.0 - f0_c) / (COAT_IOR * COAT_IOR)
    e_base = p["base_color"]  # Ebase = mix(base_color, base_color · specular_weight, metalness)
    darkening = _mix(1.0, (1.0 - k_coat) / (1.0 - e_base * k_coat), coat_w)  # × coat_darkening = 1
    base = base * xp.clip(darkening, 0.0, 1.0)
    alpha_c = xp.clip(_sq(p["coat_roughness"]), eps, 1.0)
    f_c = _fresnel_dielectric(xp, v_h, COAT_IOR)
    comp_c = _energy_compensation(xp, n_v, alpha_c, f_c)
    a_c, b_c = _dir_albedo_ab(xp, n_v, alpha_c)
    coat = _microfacet(_ggx_ndf(h, alpha_c), _smith_g2(xp, n_l, n_v, alpha_c), comp_c, f_c, n_v) * coat_w
    coated = coat + base * (1.0 - (f0_c * a_c + b_c) * comp_c * coat_w)

    # fuzz_layer: Zeltner sheen over everything
    fuzz_w = p["fuzz_weight"]
    sheen, sheen_albedo = _zeltner_sheen(xp, wi, wo, n_v, p["fuzz_roughness"])
    out = sheen * xp.asarray(p["fuzz_color"]) * fuzz_w + coated * (1.0 - sheen_albedo * fuzz_w)
    lit = (wi[:, 2:3] > 0.0) & (wo[:, 2:3] > 0.0)
    return xp.where(lit, out, 0.0)


def openpbr_brdf(wi, wo, p: dict):
    """f (N, C) = :func:`openpbr_response` / cosθ_i (cosθ_i clamped to ``M_FLOAT_EPS``, as the closures clamp)."""
    xp = xp_of(wi, wo, *p.values())
    return openpbr_response(wi, wo, p) / xp.clip(wi[:, 2:3], M_FLOAT_EPS, 1.0)
