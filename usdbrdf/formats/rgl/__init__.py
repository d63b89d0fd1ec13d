"""RGL/EPFL measured-BRDF tensor files (Dupuy & Jakob 2018, "An Adaptive Parameterization
for Efficient Material Acquisition and Rendering").

A ``.bsdf`` file is a *tensor file*: the header ``b"tensor_file\\0"``, the version
bytes (1, 0), a uint32 field count, then per field a uint16 name length, the
name, a uint16 rank, a uint8 type code (:data:`DTYPE_CODES`), a uint64 byte
offset and rank × uint64 extents; little-endian, C order.

The measurement lives in these fields:

* ``phi_i``, ``theta_i`` (radians): the incidence grid.
* ``ndf``, ``sigma``: 2D tables over (u_θ, u_φ) of the microfacet distribution
  D(w_m) and the projected area σ(w_i).
* ``vndf`` [n_phi_i, n_theta_i, H, W]: per incidence, the density of visible
  normals on the unit square; the *warp* (:class:`Marginal2D`) that maps a
  point of the unit square to a micro-normal.
* ``rgb`` [n_phi_i, n_theta_i, 3, N, N] (or ``spectra`` [.., W, N, N] with
  ``wavelengths`` in nm): the reflectance on a regular N×N grid of the warp's
  *input* square, so the samples sit at the outgoing directions that the warp
  gives the grid points.
* ``luminance`` (used only for importance sampling), ``jacobian`` (uint8 flag),
  ``valid`` (bit mask), ``description`` (uint8 text), ``version``.

The reference code (powitacq_rgb ``BRDF::eval``, Mitsuba 3's ``measured``)
evaluates, for an incidence w_i and an outgoing direction w_o with
w_m = normalize(w_i + w_o),

    f · cosθ_o = max(0, rgb(vndf⁻¹(u(w_m)))) · D(u(w_m)) / (4 σ(u(w_i)))

where u(w) = (sqrt(θ · 2/π), (φ + π)/(2π)) and, for isotropic materials, φ_m is
taken relative to φ_i; without the ``jacobian`` flag the factor D/(4σ) is left
out (as in Mitsuba 3). The result includes the cosine of the outgoing
direction: powitacq_rgb documents ``eval`` as "f_r * cos" and its ``sample``
returns it divided by the pdf, Mitsuba's ``BSDF::eval`` contract includes the
cosine, and the data agree (for white paper at normal incidence the quantity
divided by cosθ_o is flat to 3 % over θ_o = 15°–60°, undivided it falls by 22 %
with cosθ_o). So the BRDF in 1/sr is that quantity over cosθ_o.
:meth:`RglBrdf.eval_cos` is the reference evaluation, vectorised;
:meth:`RglBrdf.eval` the BRDF in the file's terms; :meth:`RglBrdf.viewed` the
BRDF of DESIGN.md §3 (w_i towards the light, w_o towards the viewer) with the
*viewer* on the incidence grid and the light the sampled direction, as the
dataset's renderers read it (powitacq_rgb and Mitsuba 3 take the path's
direction towards the camera as the incidence). The measurement is not
reciprocal, so the choice shows: read the other way round, the verifier's dome
reference of white paper differed from Mitsuba 3's render of the file by FLIP
0.068, this way by 0.026 (``benchmarks/bench_mitsuba_dome.py``). :func:`read_rgl`
turns the table into scattered samples the same way: one per incidence and rgb
grid node, w_o the incidence and w_i the node's direction.

Choices (see also :func:`rgl_samples`):

* Isotropy is decided by the incidence grid, as in the reference code: at
  most two ``phi_i`` values means isotropic. Anisotropic files must cover 2π,
  π or π/2 of azimuth (a "reduction" of 1, 2 or 4, the last two folded as in
  Mitsuba 3).
* Negative rgb entries (noise, out-of-gamut spectra) stay as measured in the
  samples' ``values`` (:data:`usdbrdf.samples.NEGATIVE_POLICY`); the evaluator
  clamps to >= 0 like powitacq_rgb. Their count goes into the source metadata.
* Validity is geometric (the outgoing direction above the horizon, not
  grazing). The file's ``valid`` bit mask (MSB first, [φ_i, θ_i, y, x]) holds
  the same horizon test, but with opposite polarity in different files of the
  database (set bits mark the samples above the horizon in some, those below
  in others), so it is only compared, and the agreement recorded.
* Weights approximate the measure dω_i dω_o of each sample, in sr².
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...errors import InputError
from ...geometry import from_spherical, reflect
from ...samples import GRAZING_INVALID_COS, MeasuredBrdf, SourceInfo, divide_by_cosine, file_sha256
from .. import FormatSpec, register_format
from .evaluator import EVAL_GRAZING_COS, RglBrdf
from .tensor import DTYPE_CODES, TENSOR_MAGIC, TENSOR_VERSION, read_tensor_file, write_tensor_file
from .warp import Marginal2D, phi2u, theta2u, u2phi, u2theta

__all__ = [
    "TENSOR_MAGIC",
    "TENSOR_VERSION",
    "DTYPE_CODES",
    "read_tensor_file",
    "write_tensor_file",
    "Marginal2D",
    "RglBrdf",
    "rgl_samples",
    "read_rgl",
    "GRAZING_COS",
    "EVAL_GRAZING_COS",
    "theta2u",
    "u2theta",
    "phi2u",
    "u2phi",
]

#: Samples whose outgoing direction is closer to the horizon than this (cosθ_o) are
#: invalid: the file stores f·cosθ_o, and dividing by a vanishing cosine turns
#: noise into values of 1e8/sr (it happens at the 90° incidence).
GRAZING_COS = GRAZING_INVALID_COS


def rgl_samples(brdf: RglBrdf):
    """The measurement as scattered samples: one per incidence and reflectance grid node.

    For incidence (φ_i, θ_i) of the file's grid and grid node u = (x/(N−1),
    y/(N−1)), the VNDF warp at exactly that incidence maps u to u_m, hence the
    micro-normal w_m (θ_m = u_m,x² π/2, φ_m = (2 u_m,y − 1)π, plus φ_i when
    isotropic) and w_o = reflect(w_i, w_m). The value is the stored reflectance
    (raw, negatives included) times D(u_m)/(4 σ(u_i)) (if the ``jacobian`` flag
    is set) divided by cosθ_o: the same f that :meth:`RglBrdf.eval` gives
    there. Samples with cosθ_o <= :data:`GRAZING_COS` are invalid (value 0).

    Weights approximate the measure dω_i dω_o that each sample stands for.
    dω_o: the grid cells of the unit square, mapped to w_o, are spherical
    quadrilaterals; each valid corner node gets its share of the solid angle
    of every cell it belongs to (two spherical triangles a cell; cells that
    cross the horizon count their part above it and share it among their
    valid corners), so that the weights of one incidence add up to the solid
    angle its samples cover,
    with no division by the warp's density (which vanishes at the edges of
    the lobe and would give a few samples enormous weights). dω_i: the
    incidence's share of the hemisphere, the solid angle of the band of θ_i
    between the midpoints to its grid neighbours (times its share of the
    azimuth grid when anisotropic). Units: sr².

    Returns (wi, wo, values, weights, valid), flat in the order [φ_i, θ_i, y, x].
    """
    n = brdf.table.shape[-1]
    n_phi, n_theta = len(brdf.phi_i), len(brdf.theta_i)
    n_inc = n_phi * n_theta
    grid = np.arange(n) / (n - 1)
    gx, gy = np.meshgrid(grid, grid, indexing="xy")  # [y, x]
    u = np.tile(np.stack([gx.ravel(), gy.ravel()], axis=-1), (n_inc, 1))

    P, T = np.meshgrid(brdf.phi_i, brdf.theta_i, indexing="ij")  # [phi, theta]
    phi_i = np.repeat(P.ravel(), n * n)
    theta_i = np.repeat(np.minimum(T.ravel(), math.pi / 2), n * n)
    params = np.stack([phi_i, theta_i], axis=-1)
    u_wm, _ = brdf.vndf.sample(u, params)
    theta_m = u2theta(u_wm[:, 0])
    phi_m = u2phi(u_wm[:, 1]) + (phi_i if brdf.isotropic else 0.0)
    wm = from_spherical(theta_m, phi_m)
    wi = from_spherical(theta_i, phi_i)
    wo = reflect(wi, wm)
    wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
    cos_o = wo[:, 2]

    values = np.moveaxis(brdf.table, 2, -1).reshape(-1, brdf.table.shape[2])  # [phi, theta, y, x] × C
    if brdf.jacobian:
        u_wi = np.stack([theta2u(theta_i), phi2u(phi_i)], axis=-1)
        values = values * (brdf.ndf.eval(u_wm) / (4.0 * brdf.sigma.eval(u_wi)))[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        values, valid = divide_by_cosine(values, cos_o)
    values = np.where(valid[:, None], values, 0.0)

    d_omega_o = _node_solid_angles(wo.reshape(n_inc, n, n, 3), valid.reshape(n_inc, n, n)).ravel()
    weights = d_omega_o * np.repeat(_incidence_share(brdf).ravel(), n * n)
    return wi, wo, values, weights, valid


def _triangle_solid_angle(a, b, c):
    """Solid angle of the spherical triangles (a, b, c) (unit vectors, (..., 3)): Van Oosterom & Strackee (1983)."""
    num = np.abs(np.sum(a * np.cross(b, c), axis=-1))
    den = 1.0 + np.sum(a * b, axis=-1) + np.sum(b * c, axis=-1) + np.sum(c * a, axis=-1)
    return 2.0 * np.arctan2(num, den)


def _node_solid_angles(wo: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[K, N, N] solid angle that each valid node stands for, from the cells of the mapped grid.

    Invalid corners are first moved onto the horizon (so a cell that crosses it
    counts only its part above), and each cell's solid angle is shared equally
    by its valid corners: the weights of one incidence add up to the solid
    angle that its valid samples cover.
    """
    flat = np.stack([wo[..., 0], wo[..., 1], np.zeros(wo.shape[:-1])], axis=-1)
    norm = np.linalg.norm(flat, axis=-1, keepdims=True)
    flat = np.where(norm > 0, flat / np.where(norm > 0, norm, 1.0), [1.0, 0.0, 0.0])
    w = np.where(valid[..., None], wo, flat)
    a, b = w[:, :-1, :-1], w[:, :-1, 1:]
    c, d = w[:, 1:, 1:], w[:, 1:, :-1]
    cell = _triangle_solid_angle(a, b, c) + _triangle_solid_angle(a, c, d)  # [K, N-1, N-1]
    v = valid.astype(np.float64)
    corners = (v[:, :-1, :-1], v[:, :-1, 1:], v[:, 1:, 1:], v[:, 1:, :-1])
    count = sum(corners)
    share = np.where(count > 0, cell / np.maximum(count, 1.0), 0.0)
    out = np.zeros(valid.shape)
    out[:, :-1, :-1] += share * corners[0]
    out[:, :-1, 1:] += share * corners[1]
    out[:, 1:, 1:] += share * corners[2]
    out[:, 1:, :-1] += share * corners[3]
    return out


def _incidence_share(brdf: RglBrdf) -> np.ndarray:
    """[n_phi, n_theta] solid angle of the incidence cells (bands between grid midpoints)."""
    t = np.minimum(brdf.theta_i, math.pi / 2)
    edges = np.concatenate([[0.0], 0.5 * (t[1:] + t[:-1]), [math.pi / 2]])
    band = 2.0 * math.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    p = brdf.phi_i
    if brdf.isotropic or len(p) == 1:
        share = np.full(len(p), 1.0 / len(p))
    else:
        span = 2.0 * math.pi / brdf.reduction
        e = np.concatenate([[p[0]], 0.5 * (p[1:] + p[:-1]), [p[-1]]])
        share = np.diff(e) / span
    return share[:, None] * band[None, :]


# --- reader -----------------------------------------------------------------------------


def read_rgl(path: str | Path, **options) -> MeasuredBrdf:
    """Read an RGL ``.bsdf`` tensor file into a :class:`~usdbrdf.samples.MeasuredBrdf`.

    Samples as in :func:`rgl_samples` (n_phi_i × n_theta_i × N × N of them,
    invalid where w_o falls below the horizon or within cosθ_o <=
    :data:`GRAZING_COS` of it); the evaluator is
    :meth:`RglBrdf.eval`. Channels R, G, B in linear Rec.709 (spectral files
    are converted with :func:`usdbrdf.color.spectral_to_rgb`). The metadata
    (``source.extra``) records the grid, the flags, the weights' meaning and
    the negative entries.
    """
    if options:
        raise InputError(f"the rgl reader takes no options, got: {', '.join(sorted(options))}")
    path = Path(path)
    brdf = RglBrdf.from_file(path)
    wi, wo, values, weights, valid = rgl_samples(brdf)
    n = brdf.table.shape[-1]
    negative_samples = int(np.count_nonzero(valid & np.any(values < 0, axis=1)))
    extra = {
        "n_phi_i": len(brdf.phi_i),
        "n_theta_i": len(brdf.theta_i),
        "theta_i_deg": [round(float(t), 4) for t in np.degrees(brdf.theta_i)],
        "grid": [n, n],
        "vndf_grid": [brdf.vndf.height, brdf.vndf.width],
        "jacobian": brdf.jacobian,
        "reduction": brdf.reduction,
        "spectral": brdf.spectral,
        "wavelengths_nm": None if brdf.wavelengths is None else [float(w) for w in brdf.wavelengths],
        "value": "f = reference eval (f cos(theta_o)) / cos(theta_o), 1/sr",
        "below_horizon_samples": int(np.count_nonzero(wo[:, 2] <= 0)),
        "grazing_samples": int(np.count_nonzero((wo[:, 2] > 0) & (wo[:, 2] <= GRAZING_COS))),
        "negative_entries": brdf.extra["negative_entries"],
        "negative_samples": negative_samples,
        "negative_policy": "kept as measured in values; the evaluator clamps to >= 0",
        "weights": "approximate solid-angle measure d(omega_i) d(omega_o) of each sample, sr^2",
    }
    if brdf.valid_mask is not None:
        above = (wo[:, 2] > 0).reshape(brdf.valid_mask.shape)
        agree = float(np.mean(above == brdf.valid_mask))
        extra["file_valid_mask"] = {
            "set_bits": int(np.count_nonzero(brdf.valid_mask)),
            "agreement_with_horizon": round(max(agree, 1.0 - agree), 6),
            "polarity": "set = above the horizon" if agree >= 0.5 else "set = below the horizon (inverted)",
        }
    return MeasuredBrdf(  # the viewer on the incidence grid, the light the sampled direction (RglBrdf.viewed)
        wi=wo,
        wo=wi,
        values=values,
        weights=weights,
        valid=valid,
        channels=("R", "G", "B"),
        color_space="lin_rec709",
        isotropic=brdf.isotropic,
        source=SourceInfo(
            format="rgl",
            path=str(path),
            sha256=file_sha256(path),
            description=brdf.description,
            extra=extra,
        ),
        evaluator=brdf.viewed,
    )


register_format(
    FormatSpec(
        name="rgl",
        extensions=(".bsdf",),
        read=read_rgl,
        sniff=lambda head: head.startswith(TENSOR_MAGIC),
        description="RGL/EPFL measured-BRDF tensor file (Dupuy & Jakob 2018), RGB or spectral",
    )
)
