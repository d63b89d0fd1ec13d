"""Image-based light: a DomeLight's environment, as Hydra Storm reads it, and the factored material's dome table.

**The lat-long convention** (one definition; the GLSL ``usdbrdf_latlong`` in
factored_brdf.glsl is the same formula). A direction d in the dome's frame
(+Y the pole) maps to texture coordinates

    u = (atan2(d.z, d.x) + π/2) / 2π,   v = acos(d.y) / π

(Storm's ``ProjectToLatLong``, hdSt/shaders/surfaceHelpers.glslfx), with
v = 0 the image's top row (the sky of an ordinary lat-long photograph) and u
wrapping around. Storm builds its irradiance and prefiltered maps in a frame
a quarter turn away and looks them up with the same ``ProjectToLatLong``, so
the light that reaches a surface from d is the texel at (u, v) above; the
skydome it draws behind the object reads the same texel.

:class:`Environment` holds the lat-long image (linear radiance, row 0 = top)
and samples it as a light: bilinear radiance with the u wrap, and a
piecewise-constant importance distribution over texels weighted by their
solid angle, for the verifier's Monte Carlo reference
(:mod:`usdbrdf.verify.dome_reference`).

**The dome table.** Under a dome the factored node shades, per pixel,

    L = max(0, T_d(θ_o) · Irr(n) + Σ_k T_k(θ_o) · Pref(c_k, r_k)),   c_k = normalize((1 − β_k) n + β_k R)

with Irr and Pref the maps Storm computes from the dome (irradiance ÷ π and
GGX-prefiltered radiance, read at lod = r × (mip levels − 1): the mip Storm
prefiltered at roughness r) and R the mirror direction of the view. The table
(:func:`fit_dome_table`) is baked at convert time from the factorization:
for each θ_o bin it projects the cosine-weighted slice g(w_i) = f(w_i, w_o)
cos θ_i onto the kernels Storm's maps integrate against — cos θ_i / π about n
and K GGX prefilter lobes D_r(normalize(c + w_i)) (c · w_i)₊ about c_k — in
least squares over the sphere relative to g, with the weights summing to the
directional albedo ∫ g (so a constant dome is exact); the weights are signed
(a difference of lobes draws what a sum cannot), the K lobes (r_k, β_k) the
same in every bin, chosen greedily from grids.
This is the split-sum idea with the material's own slice expanded on
prefiltered lobes in place of GGX's (Kautz and McCool 2000 prefilter radially
symmetric lobes; Karis 2013's split sum): 1 + K map lookups, whatever the layout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = [
    "latlong_uv",
    "latlong_direction",
    "Environment",
    "procedural_sky",
    "write_environment",
    "MAX_ENVIRONMENT_BYTES",
    "MAX_ENVIRONMENT_SIDE",
    "ggx_d",
    "DOME_TABLE_BINS",
    "DOME_TABLE_LOBES",
    "DOME_TABLE_MAX_LOBES",
    "DOME_TABLE_ROWS",
    "dome_table_lobes",
    "dome_table_theta",
    "prefilter_kernel",
    "storm_prefilter_kernel",
    "fit_dome_table",
    "relative_floor",
    "constrained_solve",
    "SHARP_ROUGHNESS",
    "dome_table_shade",
]

#: Largest environment file read (bytes) and largest side in texels.
MAX_ENVIRONMENT_BYTES = 256 << 20
MAX_ENVIRONMENT_SIDE = 8192


# --- the lat-long convention ----------------------------------------------------------------


def latlong_uv(d) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of dome-frame directions (..., 3): Storm's ``ProjectToLatLong`` (module docstring), u in [0, 1)."""
    d = np.asarray(d, dtype=np.float64)
    u = (np.arctan2(d[..., 2], d[..., 0]) + 0.5 * math.pi) / (2.0 * math.pi)
    v = np.arccos(np.clip(d[..., 1], -1.0, 1.0)) / math.pi
    return np.mod(u, 1.0), v


def latlong_direction(u, v) -> np.ndarray:
    """The dome-frame unit direction at (u, v): the inverse of :func:`latlong_uv`."""
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    phi = 2.0 * math.pi * u - 0.5 * math.pi
    theta = math.pi * v
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), np.cos(theta), s * np.sin(phi)], axis=-1)


# --- the environment ------------------------------------------------------------------------


@dataclass
class Environment:
    """A lat-long environment: ``texels`` (H, W, 3) linear radiance, row 0 = the image's top (v = 0)."""

    texels: np.ndarray
    name: str = ""

    def __post_init__(self):
        t = np.asarray(self.texels, dtype=np.float64)
        if t.ndim != 3 or t.shape[2] != 3 or t.shape[0] < 1 or t.shape[1] < 1:
            raise InputError(f"environment {self.name or '(unnamed)'}: expected (H, W, 3) texels, got {t.shape}")
        if not np.all(np.isfinite(t)) or (t < 0).any():
            raise InputError(f"environment {self.name or '(unnamed)'}: texels must be finite and >= 0")
        self.texels = t
        self._cdf = None

    @classmethod
    def constant(cls, rgb=(1.0, 1.0, 1.0), name: str = "constant") -> "Environment":
        """A uniform environment (a DomeLight without a texture): 4 × 2 texels of ``rgb``."""
        return cls(np.broadcast_to(np.asarray(rgb, dtype=np.float64), (2, 4, 3)).copy(), name)

    @classmethod
    def read(cls, path: str | Path) -> "Environment":
        """A lat-long image file (EXR, HDR or anything OpenImageIO reads; linear RGB), bounded before reading.

        Refused with one line naming the file: not a regular file, over
        :data:`MAX_ENVIRONMENT_BYTES`, unreadable, a side over
        :data:`MAX_ENVIRONMENT_SIDE`, fewer than 1 channel, non-finite or negative texels.
        Grey images are repeated to RGB; channels past the third (alpha) are ignored.
        """
        from .textures import read_image

        path = Path(path)
        px, _ = read_image(path, MAX_ENVIRONMENT_BYTES, MAX_ENVIRONMENT_SIDE, "environment",
                           "a dome environment is a lat-long image file", max_channels=3)
        if px.shape[2] < 3:
            px = np.repeat(px[..., :1], 3, axis=2)
        bad = ~np.isfinite(px) | (px < 0)
        if bad.any():
            raise InputError(f"{path}: {int(bad.sum())} texels are non-finite or negative; an environment holds "
                             "radiance >= 0")
        return cls(px, path.name)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.texels.shape[0]), int(self.texels.shape[1])

    def radiance(self, d) -> np.ndarray:
        """Bilinear radiance (..., 3) towards dome-frame directions ``d``: u wraps, v clamps (texel centres)."""
        h, w = self.shape
        u, v = latlong_uv(d)
        x = u * w - 0.5
        y = np.clip(v * h - 0.5, 0.0, h - 1.0)
        x0 = np.floor(x)
        y0 = np.minimum(np.floor(y), max(h - 2, 0))
        fx, fy = (x - x0)[..., None], (y - y0)[..., None]
        x0 = x0.astype(np.int64) % w
        x1 = (x0 + 1) % w
        y0 = y0.astype(np.int64)
        y1 = np.minimum(y0 + 1, h - 1)
        t = self.texels
        top = t[y0, x0] * (1 - fx) + t[y0, x1] * fx
        bottom = t[y1, x0] * (1 - fx) + t[y1, x1] * fx
        return top * (1 - fy) + bottom * fy

    def _texel(self, d) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of the texel each dome-frame direction falls in."""
        h, w = self.shape
        u, v = latlong_uv(d)
        return np.minimum((v * h).astype(np.int64), h - 1), np.minimum((u * w).astype(np.int64), w - 1)

    def texel_radiance(self, d) -> np.ndarray:
        """Radiance (..., 3) of the texel each dome-frame direction falls in: the piecewise-constant image that
        :meth:`sample` draws in proportion to, so an estimate of its integral has no bright halo a sample
        could land in with a small pdf (the bilinear image integrates to the same up to its edges)."""
        return self.texels[self._texel(d)]

    def _distribution(self):
        if self._cdf is None:
            h, w = self.shape
            lum = self.texels @ np.array([0.2126, 0.7152, 0.0722])
            sin_theta = np.sin(math.pi * (np.arange(h) + 0.5) / h)[:, None]
            # a floor keeps every texel samplable (the estimator stays unbiased where the bilinear
            # radiance reaches into a black texel's neighbour)
            weight = (lum + 1e-3 * max(float(lum.mean()), 1e-12)) * sin_theta
            p = (weight / weight.sum()).ravel()
            self._cdf = (p, np.cumsum(p))
        return self._cdf

    def sample(self, count: int, rng, xi=None) -> tuple[np.ndarray, np.ndarray]:
        """``count`` dome-frame directions drawn ∝ texel luminance × solid angle, and their pdf (1/sr).

        ``xi`` (count, 2) in [0, 1) picks the texel (its first column, through the CDF) and the point in it
        (its second, with one more random number); default uniform random."""
        h, w = self.shape
        p, cdf = self._distribution()
        xi = rng.random((count, 2)) if xi is None else np.asarray(xi, dtype=np.float64).reshape(count, 2)
        idx = np.minimum(np.searchsorted(cdf, xi[:, 0] * cdf[-1], side="right"), p.size - 1)
        row, col = np.divmod(idx, w)
        u = (col + xi[:, 1]) / w
        v = (row + rng.random(count)) / h
        d = latlong_direction(u, v)
        return d, self.pdf(d, (row, col))

    def pdf(self, d, texel=None) -> np.ndarray:
        """Solid-angle density of :meth:`sample` at dome-frame directions ``d``."""
        h, w = self.shape
        p, _ = self._distribution()
        row, col = self._texel(d) if texel is None else texel
        sin_theta = np.maximum(np.sqrt(np.maximum(0.0, 1.0 - np.asarray(d)[..., 1] ** 2)), 1e-12)
        # dω = sinθ dθ dφ = sinθ (π / h)(2π / w) per texel
        return p[row * w + col] * h * w / (2.0 * math.pi**2 * sin_theta)


def procedural_sky(width: int = 256, height: int = 128, sun_elevation_deg: float = 35.0,
                   sun_azimuth_deg: float = 40.0, sun_radius_deg: float = 2.5, sun_irradiance: float = 3.0,
                   sky=(0.12, 0.28, 0.85), horizon=(0.65, 0.72, 0.85), ground=(0.22, 0.14, 0.08)) -> Environment:
    """An analytic look-dev sky as a lat-long :class:`Environment`: a blue gradient (``sky`` at the zenith to
    ``horizon``), a brown ``ground`` darkening away from the horizon, and a small disc sun whose irradiance at
    normal incidence is ``sun_irradiance``. Azimuth 0 is +Z (towards the default camera), 90° is +X.

    Texels are averaged over a 4 × 4 grid each, so the sun's edge is antialiased; the sun is brighter than the
    sky by the ratio a real one has at the scale of a 256-wide map (its texels are ~250 × the sky's).
    """
    ss = 4
    u = (np.arange(width * ss) + 0.5) / (width * ss)
    v = (np.arange(height * ss) + 0.5) / (height * ss)
    d = latlong_direction(u[None, :], v[:, None])
    y = d[..., 1]
    up = np.clip(y, 0.0, 1.0)[..., None]
    t = (1.0 - up) ** 3
    sky_rgb = np.asarray(sky) * (1.0 - t) + np.asarray(horizon) * t
    down = np.clip(-y, 0.0, 1.0)[..., None]
    ground_rgb = np.asarray(ground) * (1.0 - 0.5 * down ** 0.5)
    img = np.where((y >= 0)[..., None], sky_rgb, ground_rgb)
    el, az = math.radians(sun_elevation_deg), math.radians(sun_azimuth_deg)
    sun = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    radius = math.radians(sun_radius_deg)
    solid = 2.0 * math.pi * (1.0 - math.cos(radius))
    inside = (d @ sun) > math.cos(radius)
    img = img + inside[..., None] * (sun_irradiance / solid) * np.array([1.0, 0.93, 0.82])
    img = img.reshape(height, ss, width, ss, 3).mean(axis=(1, 3))
    return Environment(img, "procedural sky")


def write_environment(path: str | Path, environment: Environment) -> Path:
    """Write ``environment`` as a half-float RGB lat-long EXR (top row first), atomically."""
    import OpenImageIO as oiio

    from .atomic import atomic_path

    h, w = environment.shape
    spec = oiio.ImageSpec(w, h, 3, oiio.HALF)
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", "2000:01:01 00:00:00")
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(), environment.texels.astype(np.float32))
    with atomic_path(Path(path)) as tmp:
        if not buf.write(str(tmp)):
            raise InputError(f"{path}: OpenImageIO could not write the environment: {oiio.geterror()}")
    return Path(path)


# --- Storm's GGX, and the dome table --------------------------------------------------------


def ggx_d(cos_h, roughness) -> np.ndarray:
    """GGX distribution as Storm's dome shaders write it: α = roughness², D = α² / (π (cos²θ_h (α² − 1) + 1)²)."""
    a2 = np.asarray(roughness, dtype=np.float64) ** 4
    c = np.asarray(cos_h, dtype=np.float64)
    return a2 / (math.pi * (c * c * (a2 - 1.0) + 1.0) ** 2)


#: θ_o bins of the dome table (centres at (k + ½) / N · π/2), its lobes, and its rows: T_d, then per lobe
#: T_k and (r_k, β_k, 0). An asset written with one lobe has 3 rows; readers take any 1 + 2K rows, K ≤ the max.
DOME_TABLE_BINS = 32
DOME_TABLE_LOBES = 6
DOME_TABLE_MAX_LOBES = 8
DOME_TABLE_ROWS = 1 + 2 * DOME_TABLE_LOBES
#: The lobes' roughness grid, and the roughness mip 0 stands for (the environment itself, about a texel's blur).
#: Wider lobes read mips a few texels across, and a fit that set them against the cosine lobe drew the matte
#: felt worse (0.14 -> 0.23 FLIP under the sky); a 0.04 lobe bought nothing (cc_ibiza_sunset 0.175 with it, 0.172
#: without).
_ROUGHNESSES = (0.08, 0.12, 0.16, 0.2, 0.24, 0.28, 0.32, 0.36, 0.4, 0.44, 0.5)
_MIN_ROUGHNESS = 0.04
#: Storm prefilters one mip per 1 / (levels − 1) of roughness (levels = ⌊log2 of the environment's larger side⌋:
#: 8 for a 256-wide sky, 11 for a 2K one) and a lookup between two mips blends them, so the fit takes each lobe
#: as that blend, for both chains at once (:func:`_slice_normal_equations`).
_DESIGN_LEVELS = (8, 11)
#: Range of the residual's scale floor, in units of a Lambertian of the slice's albedo (:func:`fit_dome_table`).
_RELATIVE_FLOOR = (0.03, 1.0)
#: Ridge on the lobes' weights, relative to the mean of their Gram's diagonal (:func:`constrained_solve`).
_LOBE_RIDGE = 1e-3
#: Lobes sharper than this take no negative weight (:func:`constrained_solve`): one drew a hole of a few pixels in
#: the centre of cc_ibiza_sunset's sun highlight (FLIP 0.172 with it, 0.166 without).
SHARP_ROUGHNESS = 0.2


def dome_table_lobes(rows: int) -> int:
    """The number of prefilter lobes of a table with ``rows`` rows (1 + 2K); 0 where ``rows`` is no table's."""
    k, odd = divmod(int(rows) - 1, 2)
    return k if odd == 0 and 1 <= k <= DOME_TABLE_MAX_LOBES else 0


def dome_table_theta(bins: int = DOME_TABLE_BINS) -> np.ndarray:
    """θ_o at the centres of the table's bins (radians): the shader reads bin k at s = θ_o / (π/2)."""
    return (np.arange(bins) + 0.5) / bins * (0.5 * math.pi)


def _sphere_grid(pole, n_theta: int = 96, n_phi: int = 96):
    """Directions over the whole sphere on a grid with ``pole`` at θ' = 0, θ' = π t² (dense near the pole), and
    their quadrature weights (sr): resolves a sharp lobe about the pole and the rest of the sphere alike."""
    t = (np.arange(n_theta) + 0.5) / n_theta
    theta = math.pi * t * t
    d_theta = 2.0 * math.pi * t / n_theta
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2.0 * math.pi
    TH, PH = np.meshgrid(theta, phi, indexing="ij")
    local = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], axis=-1).reshape(-1, 3)
    weight = (np.sin(TH) * d_theta[:, None] * (2.0 * math.pi / n_phi)).ravel()
    from .geometry import frame_from_normal

    tb = frame_from_normal(np.asarray(pole, dtype=np.float64))
    dirs = local[:, :1] * tb[0] + local[:, 1:2] * tb[1] + local[:, 2:3] * tb[2]
    return dirs, weight


def prefilter_kernel(centre, dirs, roughness, weight) -> np.ndarray:
    """Storm's prefilter lobe about ``centre`` at ``roughness``, normalised over ``dirs`` with quadrature ``weight``:
    D_r(normalize(c + l)) (c · l)₊ — what importance-sampling GGX with n = v = c and weighting by n · l averages
    (hdSt domeLight.glslfx); (R,) lobes for R roughnesses → (R, M)."""
    c = np.asarray(centre, dtype=np.float64)
    cl = dirs @ c
    h = dirs + c
    cos_h = (h @ c) / np.maximum(np.linalg.norm(h, axis=-1), 1e-12)
    r = np.atleast_1d(np.asarray(roughness, dtype=np.float64))[:, None]
    k = ggx_d(cos_h[None, :], r) * np.maximum(cl, 0.0)[None, :]
    return k / np.maximum((k * weight).sum(axis=1, keepdims=True), 1e-300)


def storm_prefilter_kernel(centre, dirs, roughness, weight, levels: int = 11) -> np.ndarray:
    """What a lookup of Storm's prefiltered chain at lod = r (levels − 1) integrates against: the linear blend of
    the two mips' :func:`prefilter_kernel` about it (mip m prefiltered at roughness m / (levels − 1); mip 0, the
    environment itself, taken as roughness :data:`_MIN_ROUGHNESS`, about a texel's blur). (R,) → (R, M)."""
    lod = np.clip(np.atleast_1d(np.asarray(roughness, dtype=np.float64)), 0.0, 1.0) * (levels - 1)
    m0 = np.minimum(np.floor(lod).astype(np.int64), levels - 2)
    t = (lod - m0)[:, None]
    mips = prefilter_kernel(centre, dirs, np.maximum(np.arange(levels) / (levels - 1), _MIN_ROUGHNESS), weight)
    return (1.0 - t) * mips[m0] + t * mips[m0 + 1]


def fit_dome_table(evaluate, channels: int = 3, bins: int = DOME_TABLE_BINS, azimuths: int = 4,
                   lobes: int = DOME_TABLE_LOBES) -> np.ndarray:
    """The dome table of a BRDF (module docstring): (1 + 2 ``lobes``, bins, 3) float64.

    ``evaluate(wi, wo)`` gives (N, C) values (C = 1 or 3) at local direction
    pairs. For each θ_o bin the slice g = f cos θ_i is averaged over
    ``azimuths`` azimuths of w_o (exact for isotropic BRDFs, the azimuthal mean
    for anisotropic ones), the albedo A = ∫ g is the constant-dome answer, and
    g ≈ T_d cos θ_i / π + Σ_k T_k K_{r_k,β_k} is fitted per channel in least
    squares over the sphere with T_d + Σ T_k = A (exactly), the residual taken
    relative to g (with a floor that falls as the lobe is more peaked), so the
    lobe's dim tails, which the dim parts of a sky reach, count beside its core.
    The weights are signed: a narrow lobe taken from a wider one draws a slice
    that is dim at the mirror direction and bright around it (a gold paint's blue),
    which no sum of lobes can; the shader clamps the sum at 0, and a ridge on the
    weights keeps two alike lobes from cancelling. Each lobe is the blend of
    Storm's two prefiltered mips a lookup at r_k reads
    (:func:`storm_prefilter_kernel`). The lobes (r_k, β_k)
    are the same in every bin (a bin-to-bin change of lobe draws a ring on a
    sphere), chosen one after another from a grid of roughnesses and centres,
    each the one that leaves the least residual summed over the bins.
    Rows: T_d, then per lobe T_k and (r_k, β_k, 0).
    """
    if not 1 <= lobes <= DOME_TABLE_MAX_LOBES:
        raise ValueError(f"lobes must be in [1, {DOME_TABLE_MAX_LOBES}], got {lobes!r}")
    rough = np.array(_ROUGHNESSES)
    betas = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    candidates = [(float(r), float(b)) for b in betas for r in rough]  # β-major, as _slice_normal_equations
    lum = np.array([0.2126, 0.7152, 0.0722]) if channels == 3 else np.ones(1)
    slices = [_slice(evaluate, channels, theta_o, azimuths) for theta_o in dome_table_theta(bins)]
    floor = relative_floor(slices, lum)
    gram, rhs, gg, albedo = (np.stack(a) for a in zip(*(_slice_normal_equations(sl, rough, betas, lum, floor)
                                                          for sl in slices)))
    chosen: list[int] = []
    weights = np.zeros((bins, 1, rhs.shape[2]))
    for _ in range(lobes):
        best = None
        for j in range(len(candidates)):
            if j in chosen:
                continue
            cols = [0] + [1 + i for i in chosen + [j]]
            sharp = [False] + [candidates[i][0] < SHARP_ROUGHNESS for i in chosen + [j]]
            x, score = constrained_solve(gram, rhs, gg, albedo, cols, lum, sharp)
            if best is None or score < best[0]:
                best = (score, j, x)
        assert best is not None
        chosen.append(best[1])
        weights = best[2]
    out = np.zeros((1 + 2 * lobes, bins, 3))
    bc = (lambda a: np.broadcast_to(a, a.shape[:-1] + (3,))) if channels == 1 else (lambda a: a)
    out[0] = bc(weights[:, 0])
    for k, j in enumerate(chosen):
        out[1 + 2 * k] = bc(weights[:, 1 + k])
        out[2 + 2 * k] = (candidates[j][0], candidates[j][1], 0.0)
    return out


def relative_floor(slices, lum) -> float:
    """The relative residual's floor of :func:`fit_dome_table` for its ``slices`` (:func:`_slice`), in units of a
    Lambertian's level of the slice's albedo: one over how peaked the lobe is (the slice's maximum over that
    level, median over the bins: 1 for a Lambertian, 20-60 for the glossy RGL paints), clipped to
    :data:`_RELATIVE_FLOOR` — so a glossy lobe is fitted down into its dim tails and a matte one in plain least
    squares."""
    peaked = [float((sl[3] @ lum).max()) / (float(sl[2] @ lum) / math.pi) for sl in slices if float(sl[2] @ lum) > 0]
    return float(np.clip(1.0 / float(np.median(peaked)), *_RELATIVE_FLOOR)) if peaked else 1.0


def _slice_normal_equations(sl, rough, betas, lum, floor: float):
    """The weighted normal equations of slice ``sl`` (:func:`_slice`) on the kernels [cos θ_i / π, K_{r,β} for β
    in ``betas``, r in ``rough``] of every chain in :data:`_DESIGN_LEVELS`, summed over the chains: Gram (P, P),
    right-hand sides (P, C), Σ w g² (C), and the albedo (C). Each direction weighs its quadrature weight over
    (g's luminance there + ``floor`` × a Lambertian's of the slice's albedo)² (weighing each channel by its own
    level instead drew vch_golden_yellow's highlight worse: FLIP 0.14 -> 0.26)."""
    dirs, w, albedo, g, mirror = sl
    n = np.array([0.0, 0.0, 1.0])
    kernels = [np.maximum(dirs[:, 2], 0.0)[None, :] / math.pi]
    for beta in betas:
        centre = (1.0 - beta) * n + beta * mirror
        kernels.append(np.stack([storm_prefilter_kernel(centre / np.linalg.norm(centre), dirs, rough, w, levels)
                                 for levels in _DESIGN_LEVELS]))
    kd = np.broadcast_to(kernels[0][None], (len(_DESIGN_LEVELS),) + kernels[0].shape)
    a = np.concatenate([kd] + kernels[1:], axis=1)  # (chains, P, M)
    level = float(albedo @ lum) / math.pi
    w_fit = w / (g @ lum + floor * level) ** 2 if level > 0.0 else np.zeros_like(w)
    # one table for every chain: the normal equations summed over them, so the residual is their mean's
    aw = a * w_fit[None, None, :]
    chains = len(_DESIGN_LEVELS)
    gram = np.einsum("lpm,lqm->pq", aw, a) / chains
    rhs = np.einsum("lpm,mc->pc", aw, g) / chains
    return gram, rhs, (g * g * w_fit[:, None]).sum(axis=0), albedo


def constrained_solve(gram, rhs, gg, albedo, cols, lum, sharp_cols=None):
    """Per bin and channel, the weights on kernels ``cols`` minimising the normal equations' residual with the
    weights summing to the albedo (KKT system), and the residual summed over bins and channels (luminance-weighted).
    Where a kernel flagged in ``sharp_cols`` would take a negative weight, the sharp kernels leave that bin and
    channel's fit. A black bin (zero Gram) gets zero weights."""
    g = gram[:, cols][:, :, cols]  # (B, P, P)
    b = rhs[:, cols]  # (B, P, C)
    bins, p = g.shape[0], len(cols)
    # a ridge on the lobes' weights (relative to their Gram's scale): two nearly alike lobes never cancel each
    # other with large weights of opposite sign, which Storm's coarse chain of prefiltered mips would not resolve
    scale = np.maximum(np.trace(g, axis1=1, axis2=2) / p, 1e-300)
    ridge = np.full(p, _LOBE_RIDGE)
    ridge[0] = 1e-10
    kkt = np.zeros((bins, p + 1, p + 1))
    kkt[:, :p, :p] = g + scale[:, None, None] * np.diag(ridge)[None]
    kkt[:, :p, p] = kkt[:, p, :p] = 1.0
    right = np.concatenate([b, albedo[:, None, :]], axis=1)  # (B, P+1, C)
    x = np.linalg.solve(kkt, right)[:, :p]  # (B, P, C)
    sharp = np.asarray(sharp_cols if sharp_cols is not None else [], dtype=bool)
    if sharp.any():
        # a sharp lobe's negative weight draws a hole in a small bright light's highlight: where one has one,
        # those lobes leave the fit of that bin and channel
        bad = (x[:, sharp, :] < 0).any(axis=1)  # (B, C)
        keep = np.concatenate([~sharp, [True]])
        for bi, ci in zip(*np.nonzero(bad)):
            sub = kkt[bi][np.ix_(keep, keep)]
            sol = np.linalg.solve(sub, right[bi, keep, ci])
            full = np.zeros(p + 1)
            full[keep] = sol
            x[bi, :, ci] = full[:p]
    resid = gg - 2.0 * np.einsum("bpc,bpc->bc", x, b) + np.einsum("bpc,bpq,bqc->bc", x, g, x)
    return x, float((np.maximum(resid, 0.0) @ lum).sum())


def _slice(evaluate, channels: int, theta_o: float, azimuths: int):
    """(dirs, weights, albedo, g, mirror) of the slice g = f cos θ_i at θ_o on :func:`_sphere_grid` about the mirror
    direction, averaged over ``azimuths`` azimuths of w_o."""
    so, co = math.sin(theta_o), math.cos(theta_o)
    mirror = np.array([-so, 0.0, co])
    dirs, w = _sphere_grid(mirror)
    up = dirs[:, 2] > 0
    g = np.zeros((len(dirs), channels))
    for a in range(azimuths):
        phi = 2.0 * math.pi * a / azimuths
        c, s = math.cos(phi), math.sin(phi)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        wi = dirs[up] @ rot.T
        wo = np.broadcast_to(rot @ np.array([so, 0.0, co]), wi.shape)
        f = np.asarray(evaluate(wi, wo), dtype=np.float64).reshape(len(wi), -1)
        g[up] += np.maximum(f[:, :channels], 0.0) * dirs[up, 2:3] / azimuths
    albedo = (g * w[:, None]).sum(axis=0)
    return dirs, w, albedo, g, mirror


def slice_frame(n, v) -> tuple[np.ndarray, np.ndarray]:
    """The world directions (P, 3) of the slice's local +x and +y (:func:`_slice`) at unit normals ``n`` (P, 3) seen
    from unit directions ``v`` (P, 3, towards the viewer): +x the tangent towards the viewer, so that w_o =
    (sin θ_o, 0, cos θ_o) (at normal incidence the tangent n × +Y), +y = n × x."""
    n = np.asarray(n, dtype=np.float64)
    t = np.asarray(v, dtype=np.float64) - (n * v).sum(axis=1, keepdims=True) * n
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    side = np.cross(n, [0.0, 1.0, 0.0])
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
    x = np.where(norm > 1e-6, t / np.maximum(norm, 1e-12), side)
    return x, np.cross(n, x)


def dome_table_shade(table, cos_o) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(T_d (..., 3), T (K, ..., 3), r (K, ...), β (K, ...)) at cos θ_o (...,) as the shader reads a table of K
    lobes: linear between bin centres, clamped."""
    table = np.asarray(table, dtype=np.float64)
    lobes = dome_table_lobes(table.shape[0])
    if not lobes:
        raise ValueError(f"a dome table has 1 + 2K rows (K in [1, {DOME_TABLE_MAX_LOBES}]), got {table.shape[0]}")
    bins = table.shape[1]
    theta = np.arccos(np.clip(np.asarray(cos_o, dtype=np.float64), 0.0, 1.0))
    x = np.clip(theta / (0.5 * math.pi) * bins - 0.5, 0.0, bins - 1.0)
    i0 = np.minimum(np.floor(x).astype(np.int64), max(bins - 2, 0))
    i1 = np.minimum(i0 + 1, bins - 1)
    f = (x - i0)[..., None]
    rows = table[:, i0] * (1 - f) + table[:, i1] * f  # (ROWS, ..., 3)
    return rows[0], rows[1::2], rows[2::2][..., 0], rows[2::2][..., 1]
