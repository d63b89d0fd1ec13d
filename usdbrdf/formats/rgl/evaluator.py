"""The RGL material (:class:`RglBrdf`): the reference evaluation of an RGL/EPFL file, vectorised, and how it
is built from the file's fields (see :mod:`usdbrdf.formats.rgl` for the formula and the choices)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import BrdfFormatError
from ...geometry import half_vector, to_spherical
from ...samples import GRAZING_DIVIDE_COS
from .tensor import read_tensor_file
from .warp import Marginal2D, phi2u, theta2u

__all__ = ["RglBrdf", "EVAL_GRAZING_COS"]

#: :meth:`RglBrdf.eval` divides f·cosθ_o by at least this cosine (87.1°): the grazing guard
#: (:func:`usdbrdf.samples.divide_by_cosine`).
EVAL_GRAZING_COS = GRAZING_DIVIDE_COS


# --- the RGL material -------------------------------------------------------------------


@dataclass(eq=False)
class RglBrdf:
    """A loaded RGL measurement: its tables, warps and the reference evaluation.

    Build it with :meth:`from_fields` (validates) or :meth:`from_file`. ``table``
    is the reflectance on the warp's input grid, [n_phi_i, n_theta_i, C, N, N],
    RGB (converted from ``spectra`` for spectral files); values as stored,
    negatives included.
    """

    phi_i: np.ndarray
    theta_i: np.ndarray
    table: np.ndarray
    ndf: Marginal2D
    sigma: Marginal2D
    vndf: Marginal2D
    reflectance: Marginal2D
    isotropic: bool
    reduction: int
    jacobian: bool
    description: str
    valid_mask: np.ndarray | None = None
    spectral: bool = False
    wavelengths: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    # --- construction --------------------------------------------------------------------

    @classmethod
    def from_file(cls, path: str | Path) -> "RglBrdf":
        """Read and validate an RGL ``.bsdf`` file."""
        return cls.from_fields(read_tensor_file(path), path)

    @classmethod
    def from_fields(cls, fields: dict[str, np.ndarray], path: str | Path = "<memory>") -> "RglBrdf":
        """Validate the fields of an RGL tensor file and build the warps."""
        return _build(fields, path)

    # --- evaluation ----------------------------------------------------------------------

    def _fold(self, wi, wo):
        """Map directions into the azimuth range the anisotropic table covers (reduction 2 or 4)."""
        if self.reduction < 2:
            return wi, wo
        sy = wi[:, 1]
        sx = wi[:, 0] if self.reduction == 4 else sy
        flip_x = np.where(sx >= 0, -1.0, 1.0)  # mirror so that the folded coordinate is <= 0
        flip_y = np.where(sy >= 0, -1.0, 1.0)
        f = np.stack([flip_x, flip_y, np.ones_like(flip_x)], axis=-1)
        return wi * f, wo * f

    def eval_cos(self, wi, wo) -> np.ndarray:
        """f(wi, wo) · cosθ_o, (M, 3): the reference evaluation (powitacq_rgb ``BRDF::eval``), vectorised.

        Half vector → u_m, the VNDF warp inverted at the incidence's parameters
        → the point of the reflectance grid, the reflectance interpolated there
        and clamped to >= 0, times D(u_m) / (4 σ(u_i)) when the file's
        ``jacobian`` flag is set; 0 unless both directions are above the horizon,
        NaN where a direction is not finite. Like Mitsuba's ``BSDF::eval`` this includes the cosine of the outgoing
        (sampled) direction.
        """
        wi = np.asarray(wi, dtype=np.float64).reshape(-1, 3)
        wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
        active = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        wi, wo = self._fold(wi, wo)
        wm = half_vector(wi, wo)
        theta_i, phi_i = to_spherical(wi)
        theta_m, phi_m = to_spherical(wm)
        u_wi = np.stack([theta2u(theta_i), phi2u(phi_i)], axis=-1)
        u_m = phi2u(phi_m - phi_i if self.isotropic else phi_m)
        u_wm = np.stack([theta2u(theta_m), u_m - np.floor(u_m)], axis=-1)
        params = np.stack([phi_i, theta_i], axis=-1)
        point, _ = self.vndf.invert(u_wm, params)
        value = np.maximum(self.reflectance.eval(point, params), 0.0)
        if self.jacobian:
            with np.errstate(divide="ignore", invalid="ignore"):
                factor = self.ndf.eval(u_wm) / (4.0 * self.sigma.eval(u_wi))
            value = value * factor[:, None]
        value = np.where(active[:, None] & np.isfinite(value), value, 0.0)
        finite = np.all(np.isfinite(wi), axis=1) & np.all(np.isfinite(wo), axis=1)
        return np.where(finite[:, None], value, np.nan)

    def eval(self, wi, wo) -> np.ndarray:
        """The BRDF f(wi, wo) in 1/sr, without the cosine: :meth:`eval_cos` / max(cosθ_o, :data:`EVAL_GRAZING_COS`).

        0 below the horizon. ``wi`` is the direction on the file's incidence
        grid side (the light, by reciprocity either may be), ``wo`` the
        outgoing one. The guard: the file stores f·cosθ_o, whose interpolation
        does not vanish exactly at the horizon, so a plain division turns it
        into values without bound (white paper reached 7.2/sr at 89.9°, table
        cells near the horizon 82,530/sr against a median of 0.28). Closer to
        the horizon than cosθ_o = 0.05 (87.1°) the division uses 0.05, so f
        falls to 0 there as f·cosθ_o does; the reader's samples use the same
        value (:data:`GRAZING_COS` marks the ones it drops).
        """
        wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
        value = self.eval_cos(wi, wo)
        cos_o = wo[:, 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(cos_o > 0, value / np.maximum(cos_o, EVAL_GRAZING_COS), 0.0)

    __call__ = eval

    def viewed(self, wi, wo) -> np.ndarray:
        """The BRDF in the convention of DESIGN.md §3 (``wi`` towards the light, ``wo`` towards the viewer), with
        the viewer on the file's incidence grid and the light the sampled direction: :meth:`eval` (``wo``, ``wi``).

        That is how the dataset's own renderers read it (powitacq_rgb's ``eval(wi, wo)`` and Mitsuba 3's
        ``measured`` take the path's direction towards the camera as the incidence and include the cosine of the
        sampled direction, towards the light). The measurement is not reciprocal: with the light on the incidence
        grid instead, the verifier's dome reference of white paper differed from Mitsuba's render of the file by
        HDR-FLIP 0.068 at 128², this way by 0.026 (``benchmarks/bench_mitsuba_dome.py``).
        """
        return self.eval(wo, wi)


def _build(fields: dict[str, np.ndarray], path) -> RglBrdf:
    def fail(message, name=None):
        raise BrdfFormatError(path, message, f"field {name!r}" if name else None)

    spectral = "rgb" not in fields and "spectra" in fields
    refl_name = "spectra" if spectral else "rgb"
    required = ["phi_i", "theta_i", "ndf", "sigma", "vndf", refl_name, "jacobian", "description"]
    if spectral:
        required.append("wavelengths")
    for name in required:
        if name not in fields:
            if name == "rgb":
                fail(f"missing field 'rgb' (or 'spectra' + 'wavelengths'); fields present: {sorted(fields)}")
            fail(f"missing field {name!r}; fields present: {sorted(fields)}")

    def floats(name, ndim):
        a = fields[name]
        if a.dtype.kind != "f":
            fail(f"type {a.dtype.name}, expected a float type (f32)", name)
        if a.ndim != ndim:
            fail(f"rank {a.ndim} (shape {list(a.shape)}), expected rank {ndim}", name)
        if a.size == 0:
            fail(f"empty (shape {list(a.shape)})", name)
        a = a.astype(np.float64)
        bad = ~np.isfinite(a)
        if bad.any():
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            fail(f"{int(bad.sum())} non-finite values (NaN/Inf), first at index {list(first)}; expected finite numbers", name)
        return a

    phi_i = floats("phi_i", 1)
    theta_i = floats("theta_i", 1)
    n_phi, n_theta = len(phi_i), len(theta_i)
    for name, v in (("phi_i", phi_i), ("theta_i", theta_i)):
        if len(v) > 1 and not np.all(np.diff(v) > 0):
            fail(f"values {v.tolist()} must increase strictly", name)
    if theta_i.min() < 0 or theta_i.max() > math.pi / 2 + 1e-4:
        fail(f"incidence angles must lie in [0, π/2] radians, got [{theta_i.min():.6g}, {theta_i.max():.6g}]", "theta_i")
    # float32 stores 90° as π/2 + 4.4e-8, an incidence no direction reaches: snap it
    theta_i = np.where(np.abs(theta_i - math.pi / 2) < 1e-6, math.pi / 2, theta_i)
    # likewise ±π, which float32 rounds outwards, past what atan2 returns
    phi_i = np.where(np.abs(np.abs(phi_i) - math.pi) < 1e-6, np.sign(phi_i) * math.pi, phi_i)
    if phi_i.min() < -math.pi - 1e-4 or phi_i.max() > math.pi + 1e-4:
        fail(f"azimuths must lie in [-π, π] radians, got [{phi_i.min():.6g}, {phi_i.max():.6g}]", "phi_i")

    ndf = floats("ndf", 2)
    sigma = floats("sigma", 2)
    for name, a in (("ndf", ndf), ("sigma", sigma)):
        if min(a.shape) < 2:
            fail(f"shape {list(a.shape)}, expected at least 2 × 2 (u_phi × u_theta)", name)
    if np.any(ndf < 0):
        fail("negative microfacet density, expected values >= 0", "ndf")
    if np.any(sigma <= 0):
        fail("projected area must be > 0 everywhere (it divides the BRDF)", "sigma")

    vndf = floats("vndf", 4)
    if vndf.shape[:2] != (n_phi, n_theta):
        fail(f"shape {list(vndf.shape)}, expected [len(phi_i)={n_phi}, len(theta_i)={n_theta}, H, W]", "vndf")
    if min(vndf.shape[2:]) < 2:
        fail(f"shape {list(vndf.shape)}, expected a table of at least 2 × 2 per incidence", "vndf")
    if np.any(vndf < 0):
        fail("negative density, expected values >= 0", "vndf")

    refl = floats(refl_name, 5)
    n = refl.shape[3]
    if spectral:
        wavelengths = floats("wavelengths", 1)
        n_ch_expected, ch_text = len(wavelengths), f"len(wavelengths)={len(wavelengths)}"
        if len(wavelengths) < 2 or not np.all(np.diff(wavelengths) > 0):
            fail(f"{len(wavelengths)} wavelengths, expected at least 2, strictly increasing (nm)", "wavelengths")
        if wavelengths.min() <= 0:
            fail("wavelengths must be positive (nm)", "wavelengths")
    else:
        wavelengths = None
        n_ch_expected, ch_text = 3, "3"
    if refl.shape[:3] != (n_phi, n_theta, n_ch_expected) or refl.shape[4] != n or n < 2:
        fail(
            f"shape {list(refl.shape)}, expected [len(phi_i)={n_phi}, len(theta_i)={n_theta}, {ch_text}, N, N] with N >= 2",
            refl_name,
        )
    if "luminance" in fields:
        lum = fields["luminance"]
        if lum.ndim != 4 or lum.shape != (n_phi, n_theta, n, n):
            fail(f"shape {list(lum.shape)}, expected [{n_phi}, {n_theta}, {n}, {n}] like the reflectance grid", "luminance")

    jac = fields["jacobian"]
    if jac.dtype != np.uint8 or jac.shape != (1,):
        fail(f"type {jac.dtype.name} shape {list(jac.shape)}, expected one uint8 flag", "jacobian")
    desc = fields["description"]
    if desc.dtype != np.uint8 or desc.ndim != 1:
        fail(f"type {desc.dtype.name} shape {list(desc.shape)}, expected uint8 text", "description")
    description = bytes(desc).split(b"\0", 1)[0].decode("utf-8", errors="replace").strip()

    valid_mask = None
    if "valid" in fields:
        valid = fields["valid"]
        bits = n_phi * n_theta * n * n
        if valid.dtype != np.uint8 or valid.ndim != 1 or valid.size * 8 < bits:
            fail(f"type {valid.dtype.name} shape {list(valid.shape)}, expected a uint8 bit mask of >= {bits} bits", "valid")
        valid_mask = np.unpackbits(valid, bitorder="big")[:bits].astype(bool).reshape(n_phi, n_theta, n, n)

    isotropic = n_phi <= 2
    reduction = 1
    if not isotropic:
        span = phi_i[-1] - phi_i[0]
        reduction = int(round(2 * math.pi / span))
        if reduction not in (1, 2, 4) or abs(span * reduction - 2 * math.pi) > 1e-3:
            fail(f"anisotropic azimuth grid spans {span:.6g} rad, expected 2π, π or π/2", "phi_i")

    if wavelengths is not None:  # the spectral case
        table = _spectra_to_rgb(wavelengths, refl)
    else:
        table = refl
    try:
        vndf_warp = Marginal2D(vndf, (phi_i, theta_i))
    except ValueError as exc:
        fail(f"density table cannot be normalized: {exc}", "vndf")
    return RglBrdf(
        phi_i=phi_i,
        theta_i=theta_i,
        table=table,
        ndf=Marginal2D(ndf, normalize=False),
        sigma=Marginal2D(sigma, normalize=False),
        vndf=vndf_warp,
        reflectance=Marginal2D(table, (phi_i, theta_i), normalize=False, channels=True),
        isotropic=isotropic,
        reduction=reduction,
        jacobian=bool(jac[0]),
        description=description,
        valid_mask=valid_mask,
        spectral=spectral,
        wavelengths=wavelengths,
        extra={"negative_entries": int(np.count_nonzero(refl < 0)), "reflectance_entries": int(refl.size)},
    )


def _spectra_to_rgb(wavelengths: np.ndarray, spectra: np.ndarray) -> np.ndarray:
    """[.., .., W, N, N] spectra → [.., .., 3, N, N] linear Rec.709 RGB (usdbrdf.color)."""
    from ...color import spectral_to_rgb

    rgb = spectral_to_rgb(wavelengths, np.moveaxis(spectra, 2, -1), color_space="lin_rec709")
    return np.moveaxis(np.asarray(rgb, dtype=np.float64), -1, 2)
