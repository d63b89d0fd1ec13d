"""Projections π(wi, wo) → (s, t): where a factor texture is looked up for a direction pair.

Homomorphic factorization approximates f(wi, wo) ≈ Π_j p_j(π_j(wi, wo))
(McCool, Ang & Ahmad 2001, DESIGN.md §2); each π_j maps the 4D pair of
directions to 2D texture coordinates in [0, 1]² of a factor texture. This
module is the registry of those maps. Each :class:`Projection` records

* ``name`` — the key layouts refer to;
* ``layout`` — the 2D domain the coordinates live on: ``"parabolic"`` (a
  parabolic map of the upper hemisphere, DESIGN.md §3: only the unit disk of
  the square is reachable) or ``"grid"`` (a plain 2D parameter grid that fills
  the square);
  ``"table"`` is the residual table lobe's: (u, v, w) ∈ [0, 1]³ looked up
  trilinearly in an atlas (:mod:`usdbrdf.factor.table`), additive terms only;
* ``glsl`` — the name of the GLSL function ``vec2 NAME(vec3 wi, vec3 wo)`` (``vec3`` for a table)
  that the shader stage implements for it (local-frame directions, the same
  formula as here);
* ``swap`` — the projection obtained by exchanging wi and wo (``"wi"`` for
  ``"wo"``, itself for symmetric ones, None when the swap is no registered
  projection). Layouts use it to decide whether a product is reciprocal;
* ``isotropic`` — whether the coordinates are invariant under a common
  rotation of wi and wo about the normal;
* ``view_only`` — whether the coordinates depend on wo alone: a shader looks
  such a factor up once per pixel, not once per light
  (:func:`usdbrdf.usd.shader.specialised_source`).

Every ``fn`` takes numpy or jax arrays (..., 3) and returns (..., 2) of the
same kind (the formulas come from :mod:`usdbrdf.geometry`, the one place the
parabolic map and the half/difference angles are defined), so the solver,
the reference evaluation and a JAX refinement share them.

Built in:

====================  =========  ======================================================
name                  layout     (s, t)
====================  =========  ======================================================
``wo``                parabolic  parabolic_st(wo)
``wi``                parabolic  parabolic_st(wi)
``wo_radial``         parabolic  parabolic_st((sinθ_o, 0, cosθ_o)): wo turned to azimuth 0  (isotropic)
``wi_radial``         parabolic  parabolic_st((sinθ_i, 0, cosθ_i)): wi turned to azimuth 0  (isotropic)
``h``                 parabolic  parabolic_st(h),  h = normalize(wi + wo)
``d``                 parabolic  parabolic_st(d),  d = Rusinkiewicz difference vector
``theta_hd``          grid       (sqrt(θ_h / (π/2)), θ_d / (π/2))   (isotropic)
``theta_io``          grid       (min(θ_i, θ_o), max(θ_i, θ_o)) / (π/2)  (isotropic, reciprocal)
``theta_h_phi_d``     grid       (sqrt(θ_h / (π/2)), min(|φ_d|, π − |φ_d|) / (π/2))  (isotropic, reciprocal)
``theta_h_abs_phi_d`` grid       (sqrt(θ_h / (π/2)), |φ_d| / π)  (isotropic)
``rusinkiewicz_table`` table     (sqrt(θ_h / (π/2)), θ_d / (π/2), |φ_d| / π)  (isotropic; a 3D lookup)
``rusinkiewicz_table_w`` table   the same, for the table with more cells along φ_d
====================  =========  ======================================================

``d`` is wi expressed in the frame whose pole is h (Rusinkiewicz 1998); its
polar angle is θ_d and its azimuth φ_d. ``theta_hd`` uses MERL's square-root
spacing of θ_h, which puts texels where specular lobes vary fastest.

``theta_io`` holds a diffuse body d(θ_i, θ_o): any isotropic function of the
two polar angles alone (a constant, Lambert with Fresnel transmission in and
out, Oren–Nayar's mean). Sorting the two angles makes the lookup symmetric in
wi and wo, so a layout that adds it stays reciprocal by construction; half of
the square (s > t) is never looked up and costs only texels.

``theta_h_phi_d`` lets a factor see φ_d, the azimuth of the difference vector,
which (θ_h, θ_d) alone cannot: colour-shifting films and retro-reflection
change with it away from the specular peak. φ_d and −φ_d are the same pair
mirrored (isotropy plus reciprocity), and φ_d and φ_d + π exchange wi and wo,
so |φ_d| folded to [0, π/2] is what a reciprocal isotropic BRDF depends on;
t = min(|φ_d|, π − |φ_d|) / (π/2).

``theta_h_abs_phi_d`` keeps the two halves apart (t = |φ_d| / π): it assumes
isotropy but not reciprocity. Measurements are not always reciprocal — an
RGL file is measured per incidence with the light on one side, and
``benchmarks/bench_reciprocity.py`` finds a median |ln f(wi, wo) / f(wo, wi)|
of 0.096 on vch_golden_yellow and 0.163 on cc_ibiza_sunset (0.014 on
paper_white) — and folding the halves together averages what a render shows
apart: e on this projection instead of the folded one took the probe FLIP of
``d+pgep`` 32² from 0.377 to 0.221 on cc_ibiza_sunset, 0.192 to 0.105 on
vch_golden_yellow, 0.096 to 0.048 on acrylic_felt_green, 0.043 to 0.025 on
paper_white (retro-gray-tape, ALTA: 0.331 to 0.324).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from .. import geometry as _g
from ..errors import InputError

__all__ = [
    "Projection",
    "register_projection",
    "get_projection",
    "projections",
    "PROJECTION_LAYOUTS",
]

#: The 2D domains a projection's coordinates can live on.
PROJECTION_LAYOUTS = ("parabolic", "grid", "table")


@dataclass(frozen=True)
class Projection:
    """One map (wi, wo) → (s, t) ∈ [0, 1]² (see the module docstring for the fields)."""

    name: str
    fn: Callable
    layout: str
    glsl: str
    swap: str | None = None
    isotropic: bool = False
    description: str = ""
    view_only: bool = False

    def __call__(self, wi, wo):
        return self.fn(wi, wo)

    @property
    def is_table(self) -> bool:
        """A residual table's projection: (u, v, w) looked up in an atlas, additive terms only."""
        return self.layout == "table"


_REGISTRY: dict[str, Projection] = {}


def register_projection(
    name: str,
    fn: Callable,
    layout: str,
    glsl: str,
    *,
    swap: str | None = None,
    isotropic: bool = False,
    description: str = "",
    view_only: bool = False,
    replace: bool = False,
) -> Projection:
    """Add a projection to the registry and return it.

    ``fn(wi, wo)`` must accept numpy and jax arrays (use
    :func:`usdbrdf.geometry.xp_of`) and return coordinates (..., 2) in [0, 1]²
    (values outside are clamped by the texture lookup, as on the GPU).
    Re-registering an existing name needs ``replace=True``, so that a typo
    cannot silently change a built-in.
    """
    if layout not in PROJECTION_LAYOUTS:
        raise InputError(f"projection {name!r}: layout must be one of {PROJECTION_LAYOUTS}, got {layout!r}")
    if not name or not name.replace("_", "").isalnum():
        raise InputError(f"projection name must be a non-empty identifier, got {name!r}")
    if name in _REGISTRY and not replace:
        raise InputError(f"projection {name!r} is already registered (pass replace=True to override)")
    proj = Projection(name=name, fn=fn, layout=layout, glsl=glsl, swap=swap, isotropic=isotropic,
                      description=description, view_only=view_only)
    _REGISTRY[name] = proj
    return proj


def get_projection(name: str | Projection) -> Projection:
    """The registered projection of that name (a :class:`Projection` passes through)."""
    if isinstance(name, Projection):
        return name
    try:
        return _REGISTRY[name]
    except KeyError:
        raise InputError(f"unknown projection {name!r}; registered: {', '.join(sorted(_REGISTRY))}") from None


def projections() -> dict[str, Projection]:
    """A copy of the registry, name → :class:`Projection`."""
    return dict(_REGISTRY)


# --- built-ins ---------------------------------------------------------------------------


def _st_wo(wi, wo):
    return _g.parabolic_st(wo)


def _st_wi(wi, wo):
    return _g.parabolic_st(wi)


def _radial_st(w):
    """parabolic_st of ``w`` turned about the normal onto the +x half-plane, (sinθ, 0, cosθ): the same θ, no
    azimuth. Written out: s = 0.5 + 0.5 sinθ / (1 + max(cosθ, 0)), t = 0.5 (:func:`usdbrdf.geometry.to_parabolic`
    of that direction)."""
    xp = _g.xp_of(w)
    u = xp.sqrt(w[..., 0] ** 2 + w[..., 1] ** 2) / (1.0 + xp.maximum(w[..., 2], 0.0))
    return xp.stack([0.5 + 0.5 * u, xp.full_like(u, 0.5)], axis=-1)


def _st_wo_radial(wi, wo):
    return _radial_st(wo)


def _st_wi_radial(wi, wo):
    return _radial_st(wi)


def _st_h(wi, wo):
    return _g.parabolic_st(_g.half_vector(wi, wo))


def _st_d(wi, wo):
    theta_h, phi_h, theta_d, phi_d = _g.rusinkiewicz(wi, wo)
    return _g.parabolic_st(_g.from_spherical(theta_d, phi_d))


def _st_theta_hd(wi, wo):
    xp = _g.xp_of(wi, wo)
    theta_h, theta_d = _g.half_difference_thetas(wi, wo)
    half_pi = 0.5 * math.pi
    s = xp.sqrt(xp.clip(theta_h / half_pi, 0.0, 1.0))
    t = xp.clip(theta_d / half_pi, 0.0, 1.0)
    return xp.stack([s, t], axis=-1)


def _st_theta_io(wi, wo):
    xp = _g.xp_of(wi, wo)
    half_pi = 0.5 * math.pi
    ti, _ = _g.to_spherical(wi)
    to, _ = _g.to_spherical(wo)
    s = xp.clip(xp.minimum(ti, to) / half_pi, 0.0, 1.0)
    t = xp.clip(xp.maximum(ti, to) / half_pi, 0.0, 1.0)
    return xp.stack([s, t], axis=-1)


def _st_theta_h_phi_d(wi, wo):
    xp = _g.xp_of(wi, wo)
    half_pi = 0.5 * math.pi
    theta_h, _, _, phi_d = _g.rusinkiewicz(wi, wo)
    a = xp.abs(phi_d)
    a = xp.minimum(a, math.pi - a)
    s = xp.sqrt(xp.clip(theta_h / half_pi, 0.0, 1.0))
    t = xp.clip(a / half_pi, 0.0, 1.0)
    return xp.stack([s, t], axis=-1)


register_projection("wo", _st_wo, "parabolic", "usdbrdf_st_wo", swap="wi", view_only=True,
                    description="parabolic map of the view direction")
register_projection("wi", _st_wi, "parabolic", "usdbrdf_st_wi", swap="wo",
                    description="parabolic map of the light direction")
register_projection("wo_radial", _st_wo_radial, "parabolic", "usdbrdf_st_wo_radial", swap="wi_radial", isotropic=True,
                    view_only=True,
                    description="parabolic map of the view direction turned to azimuth 0: theta_o alone")
register_projection("wi_radial", _st_wi_radial, "parabolic", "usdbrdf_st_wi_radial", swap="wo_radial", isotropic=True,
                    description="parabolic map of the light direction turned to azimuth 0: theta_i alone")
register_projection("h", _st_h, "parabolic", "usdbrdf_st_h", swap="h",
                    description="parabolic map of the half vector normalize(wi + wo)")
register_projection("d", _st_d, "parabolic", "usdbrdf_st_d", swap=None,
                    description="parabolic map of the Rusinkiewicz difference vector (wi in the frame of h)")
register_projection("theta_hd", _st_theta_hd, "grid", "usdbrdf_st_theta_hd", swap="theta_hd", isotropic=True,
                    description="(sqrt(theta_h / (pi/2)), theta_d / (pi/2)) grid, MERL spacing")
register_projection("theta_io", _st_theta_io, "grid", "usdbrdf_st_theta_io", swap="theta_io", isotropic=True,
                    description="(min, max) of (theta_i, theta_o) / (pi/2): a diffuse body, reciprocal")
def rusinkiewicz_uvw(wi, wo):
    """(u, v, w) = (sqrt(θ_h / (π/2)), θ_d / (π/2), |φ_d| / π), each clipped to [0, 1]: the coordinates of
    ``theta_h_abs_phi_d`` (u, w) and of the residual table (:mod:`usdbrdf.factor.table`)."""
    xp = _g.xp_of(wi, wo)
    theta_h, _, theta_d, phi_d = _g.rusinkiewicz(wi, wo)
    half_pi = 0.5 * math.pi
    return (xp.sqrt(xp.clip(theta_h / half_pi, 0.0, 1.0)), xp.clip(theta_d / half_pi, 0.0, 1.0),
            xp.clip(xp.abs(phi_d) / math.pi, 0.0, 1.0))


def _st_theta_h_abs_phi_d(wi, wo):
    u, _, w = rusinkiewicz_uvw(wi, wo)
    return _g.xp_of(wi, wo).stack([u, w], axis=-1)


register_projection("theta_h_phi_d", _st_theta_h_phi_d, "grid", "usdbrdf_st_theta_h_phi_d", swap="theta_h_phi_d",
                    isotropic=True,
                    description="(sqrt(theta_h / (pi/2)), folded |phi_d| / (pi/2)): what (theta_h, theta_d) misses")
register_projection("theta_h_abs_phi_d", _st_theta_h_abs_phi_d, "grid", "usdbrdf_st_theta_h_abs_phi_d", swap=None,
                    isotropic=True,
                    description="(sqrt(theta_h / (pi/2)), |phi_d| / pi): phi_d without assuming reciprocity")


def _uvw_table(wi, wo):
    return _g.xp_of(wi, wo).stack(rusinkiewicz_uvw(wi, wo), axis=-1)


register_projection("rusinkiewicz_table", _uvw_table, "table", "usdbrdf_table_uvw", swap=None, isotropic=True,
                    description="(sqrt(theta_h / (pi/2)), theta_d / (pi/2), |phi_d| / pi): the residual table lobe")
register_projection("rusinkiewicz_table_w", _uvw_table, "table", "usdbrdf_table_uvw", swap=None, isotropic=True,
                    description="the same coordinates: the residual table lobe with more cells along phi_d")
