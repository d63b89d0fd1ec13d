"""Colour handling: spectra to working-space RGB, and RGB between working spaces.

Everything goes through colour-science (``colour``), imported lazily inside
the functions because ``import colour`` costs about a second.

Working spaces (:data:`WORKING_SPACES`) are linear RGB spaces named by our own
short names: ``"lin_rec709"`` (linear sRGB / Rec.709 primaries, D65 white;
the default of the whole package, DESIGN.md §3) and ``"acescg"`` (ACEScg,
AP1 primaries, ACES white ≈ D60).

Spectra to RGB (:func:`spectral_to_rgb`)
----------------------------------------
A spectral BRDF value f(λ) (1/sr per wavelength) is treated like a
reflectance: the colour is that of the light it returns under the stated
illuminant S(λ), seen by the CIE 1931 2° standard observer (x̄, ȳ, z̄)::

    X = k Σ f(λ) S(λ) x̄(λ) Δλ,   Y = k Σ f(λ) S(λ) ȳ(λ) Δλ,   Z = …,
    k = 1 / Σ S(λ) ȳ(λ) Δλ,

so a constant spectrum f ≡ 1 gives Y = 1 and the chromaticity of the
illuminant. This is colour-science's ``"Integration"`` method
(``colour.sd_to_XYZ``), divided by 100 to leave its 0–100 scale: the spectra
are first interpolated to the observer's 1 nm sampling (Sprague for uniform
wavelengths, cubic spline otherwise, constant extrapolation) exactly as
``colour.sd_to_XYZ`` does.

Because every step of that path is linear in f, we push the W unit spectra
(one per input wavelength) through ``colour.msds_to_XYZ`` once, which gives a
(W, 3) weight matrix, and then XYZ = spectra @ weights: the same numbers as
colour-science's own path (to ~1e-13) at matrix-product speed, which matters
for RGL spectral files (~10⁵ samples × ~40 wavelengths; colour's msds path
takes ~1 s per 2,000 spectra).

XYZ to RGB uses ``colour.XYZ_to_RGB`` with a Bradford chromatic adaptation
(the transform of the ACES reference code and OCIO's ACES configs) from the
illuminant's white (the XYZ of f ≡ 1, computed with the same observer)
to the working space's white. So f ≡ 1 maps to RGB (1, 1, 1) in every working
space, whatever the illuminant: a perfect white diffuser is white. Under D65
in ``lin_rec709`` the adaptation is only the tiny step from the spectral D65
white (x, y) ≈ (0.31271, 0.32902) to the tabulated (0.3127, 0.3290).
"""

from __future__ import annotations

import functools
import warnings

import numpy as np

from .errors import InputError

__all__ = [
    "WORKING_SPACES",
    "DEFAULT_SPACE",
    "OBSERVER",
    "CHROMATIC_ADAPTATION",
    "colourspace",
    "spectral_weights",
    "spectral_to_xyz",
    "xyz_to_rgb",
    "spectral_to_rgb",
    "convert_rgb",
    "in_working_space",
]

#: Our working-space names → colour-science RGB colourspace names (linear, no transfer function).
WORKING_SPACES: dict[str, str] = {
    "lin_rec709": "Linear Rec.709 (sRGB)",
    "acescg": "ACEScg",
}

DEFAULT_SPACE = "lin_rec709"

#: Colour-matching functions used for every spectral integration.
OBSERVER = "CIE 1931 2 Degree Standard Observer"

#: Chromatic adaptation transform between whites (colour-science's name).
CHROMATIC_ADAPTATION = "Bradford"


def _colour():
    import colour  # lazy: ~1 s import

    return colour


def colourspace(name: str):
    """The colour-science ``RGB_Colourspace`` of one of our working-space names."""
    if name not in WORKING_SPACES:
        raise InputError(f"unknown colour space {name!r}; known: {', '.join(WORKING_SPACES)}")
    return _colour().RGB_COLOURSPACES[WORKING_SPACES[name]]


def _illuminant_sd(illuminant):
    colour = _colour()
    if isinstance(illuminant, str):
        if illuminant not in colour.SDS_ILLUMINANTS:
            raise InputError(f"unknown illuminant {illuminant!r}; e.g. D65, D50, A, E")
        return colour.SDS_ILLUMINANTS[illuminant]
    if isinstance(illuminant, colour.SpectralDistribution):
        return illuminant
    raise InputError(f"illuminant must be a name or a colour.SpectralDistribution, got {type(illuminant).__name__}")


#: Fewest wavelengths a spectrum may have: colour-science's spectral interpolation needs six.
MIN_WAVELENGTHS = 6
#: The range of the CIE 1931 observer (nm): a spectrum must have wavelengths inside it to have a colour.
VISIBLE_NM = (360.0, 830.0)


def _check_wavelengths(wavelengths) -> np.ndarray:
    wl = np.asarray(wavelengths, dtype=np.float64)
    if wl.ndim != 1 or wl.size < MIN_WAVELENGTHS:
        raise InputError(f"wavelengths must be a 1-D array of at least {MIN_WAVELENGTHS} values (nm), got "
                         f"shape {wl.shape}")
    if not np.all(np.isfinite(wl)) or np.any(np.diff(wl) <= 0):
        raise InputError("wavelengths must be finite and strictly increasing (nm)")
    inside = np.count_nonzero((wl >= VISIBLE_NM[0]) & (wl <= VISIBLE_NM[1]))
    if inside < 2:
        raise InputError(f"wavelengths {wl[0]:g}–{wl[-1]:g} nm: at least two must lie in the visible range "
                         f"{VISIBLE_NM[0]:g}–{VISIBLE_NM[1]:g} nm to give a colour")
    return wl


@functools.lru_cache(maxsize=32)
def _weights_cached(wl_bytes: bytes, illuminant_key) -> np.ndarray:
    colour = _colour()
    from colour.utilities import ColourRuntimeWarning

    wl = np.frombuffer(wl_bytes, dtype=np.float64)
    ill = _illuminant_sd(illuminant_key)
    basis = colour.MultiSpectralDistributions(np.eye(wl.size), wl)
    with warnings.catch_warnings():
        # colour warns that it aligns the spectra and the illuminant to the observer's shape: expected.
        warnings.simplefilter("ignore", ColourRuntimeWarning)
        w = colour.msds_to_XYZ(basis, colour.MSDS_CMFS[OBSERVER], ill, method="Integration")
    w = np.asarray(w, dtype=np.float64).reshape(wl.size, 3) / 100.0
    w.setflags(write=False)
    return w


def spectral_weights(wavelengths, illuminant="D65") -> np.ndarray:
    """(W, 3) matrix M with XYZ = spectrum @ M (Y = 1 for a constant spectrum 1), see the module notes.

    ``wavelengths`` in nm, strictly increasing; ``illuminant`` a name of
    ``colour.SDS_ILLUMINANTS`` (cached) or a ``colour.SpectralDistribution``.
    """
    wl = _check_wavelengths(wavelengths)
    if isinstance(illuminant, str):
        return _weights_cached(wl.tobytes(), illuminant)
    return _weights_cached.__wrapped__(wl.tobytes(), _illuminant_sd(illuminant))


def spectral_to_xyz(wavelengths, spectra, illuminant="D65") -> np.ndarray:
    """CIE XYZ (..., 3) of spectra (..., W) sampled at ``wavelengths`` (nm); a constant 1 gives Y = 1."""
    wl = _check_wavelengths(wavelengths)
    s = np.asarray(spectra, dtype=np.float64)
    if s.ndim < 1 or s.shape[-1] != wl.size:
        raise InputError(f"spectra must have {wl.size} values on the last axis (one per wavelength), got {s.shape}")
    return s @ spectral_weights(wl, illuminant)


def xyz_to_rgb(xyz, color_space: str = DEFAULT_SPACE, white_xy=None) -> np.ndarray:
    """Linear RGB (..., 3) of CIE XYZ (..., 3) whose white has chromaticity ``white_xy``.

    The white is adapted (Bradford) to the working space's white; ``white_xy``
    None means the XYZ are already relative to the working space's white.
    """
    colour = _colour()
    cs = colourspace(color_space)
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.shape[-1:] != (3,):
        raise InputError(f"XYZ must have 3 components on the last axis, got shape {xyz.shape}")
    white = cs.whitepoint if white_xy is None else np.asarray(white_xy, dtype=np.float64)
    rgb = colour.XYZ_to_RGB(
        xyz, cs, illuminant=white, chromatic_adaptation_transform=CHROMATIC_ADAPTATION, apply_cctf_encoding=False
    )
    return np.asarray(rgb, dtype=np.float64)


def spectral_to_rgb(wavelengths, spectra, color_space: str = DEFAULT_SPACE, illuminant="D65") -> np.ndarray:
    """Linear working-space RGB (..., 3) of reflectance-like spectra (..., W) at ``wavelengths`` (nm).

    CIE 1931 2° observer weighted by ``illuminant``, normalised so a constant
    spectrum 1 is RGB (1, 1, 1); BRDF units (1/sr) carry through unchanged.
    See the module notes for the exact path (colour-science ``Integration``,
    then ``XYZ_to_RGB`` with Bradford from the illuminant's white).
    """
    colour = _colour()
    weights = spectral_weights(wavelengths, illuminant)
    xyz = spectral_to_xyz(wavelengths, spectra, illuminant)
    white_xy = colour.XYZ_to_xy(weights.sum(axis=0))
    return xyz_to_rgb(xyz, color_space, white_xy=white_xy)


def convert_rgb(rgb, src: str, dst: str) -> np.ndarray:
    """Linear RGB (..., 3) from working space ``src`` to ``dst`` (Bradford between their whites)."""
    rgb = np.asarray(rgb, dtype=np.float64)
    if rgb.shape[-1:] != (3,):
        raise InputError(f"RGB must have 3 components on the last axis, got shape {rgb.shape}")
    if src == dst:
        colourspace(src)
        return rgb.copy()
    colour = _colour()
    out = colour.RGB_to_RGB(
        rgb,
        colourspace(src),
        colourspace(dst),
        chromatic_adaptation_transform=CHROMATIC_ADAPTATION,
        apply_cctf_decoding=False,
        apply_cctf_encoding=False,
    )
    return np.asarray(out, dtype=np.float64)


def in_working_space(brdf, color_space: str):
    """The measurement (:class:`usdbrdf.samples.MeasuredBrdf`) with RGB values (and its evaluator) converted
    to ``color_space`` via colour-science: what every front fits and renders in."""
    from dataclasses import replace

    if color_space not in WORKING_SPACES:
        raise InputError(f"unknown colour space {color_space!r}; known: {', '.join(WORKING_SPACES)}")
    if color_space == brdf.color_space or brdf.num_channels != 3:
        return brdf
    src = brdf.color_space
    converted = None
    if brdf.evaluator is not None:
        inner = brdf.evaluator

        def evaluator(wi, wo):
            return convert_rgb(inner(wi, wo), src, color_space)

        converted = evaluator

    values = brdf.values.copy()
    values[brdf.valid] = convert_rgb(values[brdf.valid], src, color_space)
    return replace(brdf, values=values, color_space=color_space, evaluator=converted)
