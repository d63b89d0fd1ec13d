"""Fresnel reflectance: Schlick, dielectric and conductor (the factors the microfacet models use)."""

from __future__ import annotations

import numpy as np

from ._params import _channel_array


# --- Fresnel ------------------------------------------------------------------------------


def _broadcast_cos(cos_theta, param: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
    return c[..., None] if param.ndim else c


def fresnel_schlick(cos_theta, f0) -> np.ndarray:
    """Schlick's approximation F = F0 + (1 − F0)(1 − cosθ)^5 (Schlick 1994).

    ``cos_theta`` (...) is the cosine between the light direction and the
    (micro)facet normal; ``f0`` the reflectance at normal incidence, scalar or
    per channel (C,). Returns (...) or (..., C).
    """
    f0 = _channel_array(f0)
    c = _broadcast_cos(cos_theta, f0)
    w = 1.0 - c
    w2 = w * w
    return f0 + (1.0 - f0) * (w2 * w2 * w)


def fresnel_dielectric(cos_theta, ior) -> np.ndarray:
    """Exact Fresnel reflectance of a dielectric interface for unpolarised light.

    ``ior`` is the relative index of refraction (inside / outside), scalar or
    per channel; total internal reflection (ior < 1) gives 1. Uses the
    form of Cook & Torrance 1982 ("A reflectance model for computer
    graphics", ACM TOG 1(1)): g² = η² − 1 + c²,
    F = ½ ((g−c)/(g+c))² (1 + ((c(g+c)−1)/(c(g−c)+1))²).
    """
    eta = _channel_array(ior)
    c = _broadcast_cos(cos_theta, eta)
    g2 = eta * eta - 1.0 + c * c
    tir = g2 <= 0.0
    g = np.sqrt(np.maximum(g2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (g - c) / (g + c)
        b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
        f = 0.5 * a * a * (1.0 + b * b)
    return np.where(tir | ~np.isfinite(f), 1.0, f)


def fresnel_conductor(cos_theta, eta, k) -> np.ndarray:
    """Exact Fresnel reflectance of a conductor (complex index η + i k) for unpolarised light.

    Real-arithmetic form of the Fresnel equations with a complex index
    (e.g. Pharr, Jakob & Humphreys, PBRT 3rd ed., §8.2.1): with s² = sin²θ,
    a² + b² = √((η² − k² − s²)² + 4η²k²), a = √((a² + b² + η² − k² − s²)/2),
    R_s = (a²+b² − 2a cosθ + cos²θ) / (a²+b² + 2a cosθ + cos²θ),
    R_p = R_s (cos²θ (a²+b²) − 2a cosθ s² + s⁴) / (cos²θ (a²+b²) + 2a cosθ s² + s⁴),
    F = (R_s + R_p)/2. With k = 0 it is the exact dielectric term; at normal
    incidence ((η−1)² + k²)/((η+1)² + k²).
    """
    eta = _channel_array(eta)
    kk = _channel_array(k)
    c = _broadcast_cos(cos_theta, eta + kk)
    c2 = c * c
    s2 = 1.0 - c2
    # In-place arithmetic below halves the time on millions of pairs.
    t0 = (eta * eta - kk * kk) - s2
    a2b2 = t0 * t0
    a2b2 += 4.0 * (eta * kk) ** 2
    np.sqrt(a2b2, out=a2b2)  # a² + b²
    a = a2b2 + t0
    a *= 0.5
    np.maximum(a, 0.0, out=a)
    np.sqrt(a, out=a)
    two_ac = a
    two_ac *= 2.0 * c
    den = a2b2 + c2
    rs = den - two_ac
    den += two_ac
    rs /= den  # R_s
    t3 = a2b2
    t3 *= c2
    t3 += s2 * s2
    t4 = two_ac
    t4 *= s2
    ratio = t3 - t4
    t3 += t4
    ratio /= t3  # R_p / R_s
    ratio += 1.0
    ratio *= rs
    ratio *= 0.5
    return ratio


