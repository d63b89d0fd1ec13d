"""CPU evaluation per pixel from the G-buffer: the original measurement, the factorization, the preview fallback.

:func:`shade` is the one CPU shading loop: for every covered pixel and light
it builds the frame n = normalize(N), t = normalize(T − (T·n) n), b = n × t
from the G-buffer's raw interpolated values (float64), takes
wi = to_local(light direction), wo = to_local(eye − P), and sums
f(wi, wo) · max(0, wi.z) · E (E = I/r² for a point light, I for a distant
one) — the same expression as the GPU programs of :mod:`usdbrdf.verify.gl`.

The measurement comes from the Material's ``usdbrdf:source:path`` (resolved
relative to the layer that authored it, then as given), is checked against
``usdbrdf:source:sha256``, converted to the factorization's colour space and
evaluated with its format's own evaluator (scattered data without one:
:func:`usdbrdf.interpolate.with_interpolator`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import InputError
from ..geometry import from_rusinkiewicz, normalize

__all__ = [
    "PreviewGgx",
    "PixelBrdf",
    "brdf_values",
    "texture_of",
    "TEXTURED_INPUTS",
    "resolve_source",
    "load_measurement",
    "shade",
    "tabulate",
    "table_centres",
    "table_bytes",
    "DEFAULT_TABLE_SHAPE",
]

#: (n_theta_h, n_theta_d, n_phi_d) of the tabulated shader's table: MERL's own resolution.
DEFAULT_TABLE_SHAPE = (90, 90, 180)
_CHUNK = 1 << 18


# --- the preview fallback -------------------------------------------------------------------


#: The UsdPreviewSurface inputs the verifier reads as values.
_PREVIEW_INPUTS = ("diffuseColor", "specularColor", "roughness", "metallic", "ior", "useSpecularWorkflow")


def _surface_shader(material):
    """The UsdPreviewSurface on a Material's universal ``outputs:surface``, or None."""
    from pxr import UsdShade

    source = material.ComputeSurfaceSource()[0] if material else None
    if source and UsdShade.Shader(source.GetPrim()).GetShaderId() == "UsdPreviewSurface":
        return UsdShade.Shader(source.GetPrim())
    return None


def _input_source(inp):
    """(shader, output name) an input's value comes from through its connections, or None for a value."""
    from pxr import UsdShade

    attrs = inp.GetValueProducingAttributes()
    if attrs and UsdShade.Output.IsOutput(attrs[0]):
        return UsdShade.Shader(attrs[0].GetPrim()), UsdShade.Output(attrs[0]).GetBaseName()
    return None


def _token(shader, name: str, default: str) -> str:
    from ..usd.material import input_value

    value = input_value(shader, name)
    return str(value) if value else default


#: The UsdPreviewSurface inputs the verifier draws from a texture, in the preview program's texture order, and
#: whether each is a colour (read from a UsdUVTexture's ``rgb``) or a scalar (``r``, ``g``, ``b`` or ``a``).
TEXTURED_INPUTS = (("diffuseColor", True), ("specularColor", True), ("roughness", False), ("metallic", False))


def texture_of(shader, name: str) -> tuple:
    """(UsdUVTexture shader, its output, None) where input ``name`` of a UsdPreviewSurface is a texture the
    verifier draws (:mod:`usdbrdf.verify.uv_texture`: a UsdUVTexture read at ``primvars:st`` through a
    UsdPrimvarReader_float2, its ``rgb`` for a colour input, one channel for a scalar one), (None, None, why not)
    where it is connected otherwise, (None, None, None) where it is a value."""
    inp = shader.GetInput(name)
    src = _input_source(inp) if inp else None
    if src is None:
        return None, None, None
    tex, output = src
    colour = dict(TEXTURED_INPUTS).get(name)
    if colour is None:
        return None, None, "the verifier reads no texture there"
    wanted = ("rgb",) if colour else ("r", "g", "b", "a")
    if tex.GetShaderId() != "UsdUVTexture" or output not in wanted:
        return None, None, f"{tex.GetShaderId() or 'a shader'} output {output}"
    file_input = tex.GetInput("file")
    value = file_input.Get() if file_input else None
    if not value or not getattr(value, "resolvedPath", ""):
        return None, None, f"{tex.GetPath()}: inputs:file does not resolve"
    if "<UDIM>" in str(value.path):
        return None, None, f"{tex.GetPath()}: a UDIM texture"
    st = tex.GetInput("st")
    reader = _input_source(st) if st else None
    if reader is None or reader[0].GetShaderId() != "UsdPrimvarReader_float2":
        return None, None, f"{tex.GetPath()}: inputs:st is not read by a UsdPrimvarReader_float2"
    if _token(reader[0], "varname", "") != "st":
        return None, None, f"{tex.GetPath()}: texture coordinates from a primvar other than st"
    return tex, output, None


def _uv_texture(tex):
    from ..usd.material import input_value
    from .uv_texture import read_uv_texture

    def value4(name, default):
        v = input_value(tex, name)
        return tuple(float(x) for x in v) if v is not None else default

    return read_uv_texture(Path(tex.GetInput("file").Get().resolvedPath),
                           (_token(tex, "wrapS", "useMetadata"), _token(tex, "wrapT", "useMetadata")),
                           value4("scale", (1.0, 1.0, 1.0, 1.0)), value4("bias", (0.0, 0.0, 0.0, 0.0)),
                           _token(tex, "sourceColorSpace", "auto"))


@dataclass(frozen=True)
class PreviewGgx:
    """The UsdPreviewSurface fallback as Hydra Storm shades it (:mod:`usdbrdf.preview_surface`): diffuse k_d,
    F0 and F90 (RGB) and α = roughness², from either workflow; unset inputs take the schema's defaults.

    ``values`` are the workflow's inputs (defaults filled in); ``textures`` maps an input of
    :data:`TEXTURED_INPUTS` to its (:class:`usdbrdf.verify.uv_texture.UvTexture`, output): the colours and α
    then vary over the surface, :meth:`at` gives them at texture coordinates. ``diffuse``, ``f0``, ``f90``,
    ``alpha`` are those of the constant values (what the dome reference's GGX sampling strategy uses)."""

    diffuse: tuple
    f0: tuple
    f90: tuple
    alpha: float
    inputs: dict
    values: dict = field(default_factory=dict)
    textures: dict = field(default_factory=dict)
    #: Textures that could not be read (``input: why``): drawn at the input's value or default, and noted.
    unreadable: tuple = ()

    @classmethod
    def from_material(cls, material) -> "PreviewGgx":
        """From the UsdPreviewSurface connected to a UsdShade.Material's universal ``outputs:surface``."""
        from ..usd.material import input_value

        values = {}
        shader = _surface_shader(material)
        textures, unreadable, read = {}, [], {}
        if shader is not None:
            for name in _PREVIEW_INPUTS:
                value = input_value(shader, name)
                if value is not None and not hasattr(value, "resolvedPath"):
                    values[name] = value
            for name, _ in TEXTURED_INPUTS:
                tex, output, _why = texture_of(shader, name)
                if tex is None:
                    continue
                key = str(tex.GetPath())  # one node feeding several inputs is read once
                if key not in read:
                    try:
                        read[key] = _uv_texture(tex)
                    except InputError as exc:  # one broken texture is a note, not the end of the check
                        read[key] = exc
                if isinstance(read[key], InputError):
                    unreadable.append(f"{name} <- {key} ({read[key]})")
                else:
                    textures[name] = (read[key], output)
        base = cls.from_inputs(values)
        if not textures and not unreadable:
            return base
        inputs = {**base.inputs, **{k: f"texture {Path(t.file).name} ({out})" for k, (t, out) in textures.items()}}
        return cls(base.diffuse, base.f0, base.f90, base.alpha, inputs, base.values, textures, tuple(unreadable))

    @staticmethod
    def unread_inputs(material) -> list[str]:
        """The inputs of a Material's UsdPreviewSurface that :meth:`from_material` does not read — those whose value
        comes from another shader other than a texture it draws (:func:`texture_of`) — as
        ``name <- source prim (why)``; the verifier draws them at the schema's default and names them in its notes."""
        shader = _surface_shader(material)
        if shader is None:
            return []
        out = []
        for inp in shader.GetInputs():
            name = inp.GetBaseName()
            src = _input_source(inp)
            if src is None or name not in _PREVIEW_INPUTS + ("normal", "opacity", "emissiveColor", "occlusion",
                                                           "clearcoat", "clearcoatRoughness", "displacement"):
                continue
            tex, _, why = texture_of(shader, name)
            if tex is None:
                out.append(f"{name} <- {src[0].GetPath()} ({why})")
        return out

    @classmethod
    def from_inputs(cls, values: dict) -> "PreviewGgx":
        from ..preview_surface import PREVIEW_DEFAULTS, workflow_colors

        kd, f0, f90, alpha = workflow_colors(values)
        clean = {k: (list(v) if hasattr(v, "__len__") else v) for k, v in values.items()}
        as_tuple = lambda v: tuple(float(x) for x in v)  # noqa: E731
        full = {**PREVIEW_DEFAULTS, **values}
        return cls(as_tuple(kd), as_tuple(f0), as_tuple(f90), float(alpha), clean, full)

    def input_arrays(self, st) -> dict:
        """Each workflow input at texture coordinates ``st`` (M, 2): colours (M, 3), scalars (M,)."""
        st = np.asarray(st, dtype=np.float64).reshape(-1, 2)
        m = len(st)
        out = {}
        for name in ("diffuseColor", "specularColor", "roughness", "metallic", "ior"):
            colour = name.endswith("Color")
            if name in self.textures:
                tex, output = self.textures[name]
                rgba = tex.sample(st)
                out[name] = rgba[:, :3] if colour else rgba[:, "rgba".index(output)]
            else:
                v = np.asarray(self.values.get(name), dtype=np.float64).reshape(-1)
                out[name] = np.tile(np.resize(v, 3), (m, 1)) if colour else np.full(m, float(v[0]))
        return out

    def at(self, st) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(k_d, F0, F90) (M, 3) and α (M,) at texture coordinates ``st`` (M, 2)."""
        from ..preview_surface import workflow_arrays

        v = self.input_arrays(st)
        return workflow_arrays(v["diffuseColor"], v["specularColor"], v["metallic"], v["ior"], v["roughness"],
                               bool(int(self.values.get("useSpecularWorkflow", 0))))

    def on_pixels(self, st):
        """What :func:`shade` evaluates for this material at pixels with texture coordinates ``st`` (M, 2):
        :meth:`evaluate` itself without a texture, else a :class:`PixelBrdf` of the colours there."""
        if not self.textures:
            return self.evaluate
        from ..preview_surface import preview_brdf

        kd, f0, f90, alpha = self.at(st)
        return PixelBrdf(lambda wi, wo, rows: preview_brdf(np.asarray(wi, dtype=np.float64),
                                                           np.asarray(wo, dtype=np.float64),
                                                           kd[rows], f0[rows], f90[rows], alpha[rows][:, None]))

    def evaluate(self, wi, wo) -> np.ndarray:
        """f (N, 3) through :func:`usdbrdf.preview_surface.preview_brdf`; 0 below the horizon."""
        from ..preview_surface import preview_brdf

        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        return preview_brdf(wi, wo, np.asarray(self.diffuse), np.asarray(self.f0), np.asarray(self.f90), self.alpha)


# --- the measurement ------------------------------------------------------------------------


def resolve_source(prim, override: str | Path | None = None) -> tuple[Path, str]:
    """(path, sha256) of a factored Material's measurement, checked against the recorded hash.

    A relative ``usdbrdf:source:path`` is tried relative to the folder of the
    layer that authored it, then relative to the working directory.
    ``override`` replaces the recorded path (the hash is still checked).
    """
    from ..samples import file_sha256

    attr = prim.GetAttribute("usdbrdf:source:path")
    recorded = str(attr.Get() or "") if attr else ""
    expected = str(prim.GetAttribute("usdbrdf:source:sha256").Get() or "")
    candidates = []
    if override is not None:
        candidates.append(Path(override))
    elif recorded:
        p = Path(recorded)
        if p.is_absolute():
            candidates.append(p)
        else:
            for spec in attr.GetPropertyStack():
                real = spec.layer.realPath
                if real:
                    candidates.append(Path(real).parent / p)
            candidates.append(Path.cwd() / p)
    else:
        raise InputError(f"{prim.GetPath()}: the material records no usdbrdf:source:path (pass --source)")
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        tried = ", ".join(str(c) for c in candidates)
        raise InputError(f"{prim.GetPath()}: source measurement {recorded or override!r} not found (tried {tried}; pass --source)")
    digest = file_sha256(found)
    if expected and digest != expected:
        raise InputError(
            f"{found}: sha256 {digest[:12]}… differs from the asset's usdbrdf:source:sha256 {expected[:12]}… "
            "(the measurement changed since conversion)"
        )
    return found, digest


def load_measurement(path: Path, color_space: str):
    """The measurement at ``path`` in ``color_space``, with an evaluator (IDW for scattered data without one)."""
    from .. import read
    from ..color import in_working_space
    from ..interpolate import with_interpolator

    brdf = read(path)
    brdf = in_working_space(brdf, color_space) if color_space else brdf
    return with_interpolator(brdf)


# --- shading --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PixelBrdf:
    """A BRDF whose parameters vary over the pixels of a mask (a textured UsdPreviewSurface):
    ``evaluate(wi, wo, rows)``, ``rows`` the pairs' pixels as places in the mask."""

    evaluate: Callable


def brdf_values(evaluate, wi, wo, rows) -> np.ndarray:
    """(N, 3) values of ``evaluate`` — local pairs to (N, C), C = 1 broadcast to grey, or a :class:`PixelBrdf`
    given the pairs' pixels ``rows`` — at the pairs (wi, wo)."""
    f = evaluate.evaluate(wi, wo, rows) if isinstance(evaluate, PixelBrdf) else evaluate(wi, wo)
    f = np.asarray(f, dtype=np.float64)
    if f.ndim == 1 or f.shape[1] == 1:
        f = np.repeat(f.reshape(-1, 1), 3, axis=1)
    return f[:, :3]


def _frames(gbuf, mask):
    n = normalize(gbuf.normal[mask])
    traw = gbuf.tangent[mask]
    t = normalize(traw - np.einsum("ij,ij->i", traw, n)[:, None] * n)
    b = np.cross(n, t)
    return t, b, n


def _local(v, t, b, n):
    return np.stack([np.einsum("ij,ij->i", v, t), np.einsum("ij,ij->i", v, b), np.einsum("ij,ij->i", v, n)], axis=-1)


def shade(evaluate, gbuf, mask, lights, eye) -> np.ndarray:
    """Σ_l f(wi, wo) max(0, wi.z) E_l at the pixels ``mask`` of ``gbuf``: (M, 3) float64.

    ``evaluate`` maps local (N, 3) direction pairs to (N, C) values (C = 1 is
    broadcast to grey), or is a :class:`PixelBrdf` of those pixels. A pixel whose shading normal faces away from the viewer
    (wo.z ≤ 0) is unlit, as the asset's Storm glslfx and the verifier's passes
    draw it.
    """
    p = gbuf.position[mask]
    t, b, n = _frames(gbuf, mask)
    wo = _local(normalize(np.asarray(eye, dtype=np.float64) - p), t, b, n)
    out = np.zeros((len(p), 3))
    for light in lights:
        e = np.asarray(light.intensity, dtype=np.float64)
        if light.is_point:
            d = np.asarray(light.position, dtype=np.float64) - p
            r2 = np.einsum("ij,ij->i", d, d)
            lw = d / np.sqrt(r2)[:, None]
            scale = e[None, :] / r2[:, None]
        else:
            lw = np.broadcast_to(-np.asarray(light.direction, dtype=np.float64), p.shape)
            scale = np.broadcast_to(e, p.shape)
        wi = _local(lw, t, b, n)
        lit = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        if not lit.any():
            continue
        idx = np.flatnonzero(lit)
        for start in range(0, len(idx), _CHUNK):
            sl = idx[start:start + _CHUNK]
            out[sl] += brdf_values(evaluate, wi[sl], wo[sl], sl) * wi[sl, 2:3] * scale[sl]
    return out


# --- the tabulated reference ----------------------------------------------------------------


def table_centres(shape=DEFAULT_TABLE_SHAPE) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo), each (n_phi_d · n_theta_d · n_theta_h, 3): the cell centres of :func:`tabulate`, φ_d slowest."""
    nh, nd, npd = (int(v) for v in shape)
    th = ((np.arange(nh) + 0.5) / nh) ** 2 * (math.pi / 2)
    td = (np.arange(nd) + 0.5) / nd * (math.pi / 2)
    pd = (np.arange(npd) + 0.5) / npd * math.pi
    PD, TD, TH = np.meshgrid(pd, td, th, indexing="ij")
    return from_rusinkiewicz(TH.ravel(), np.zeros(TH.size), TD.ravel(), PD.ravel())


def tabulate(evaluate, shape=DEFAULT_TABLE_SHAPE) -> np.ndarray:
    """An isotropic BRDF resampled at the cell centres of a Rusinkiewicz table: (n_phi_d, n_theta_d, n_theta_h, 3) float32.

    Centres: θ_h = ((i + ½)/n)² π/2 (MERL's square-root spacing), θ_d = (j + ½)/n · π/2,
    φ_d = (k + ½)/n · π (|φ_d|: the mirror fold of :mod:`usdbrdf.verify.gl`); φ_h = 0
    (isotropy). Pairs below the horizon hold 0.
    """
    nh, nd, npd = (int(v) for v in shape)
    if min(nh, nd, npd) < 2:
        raise InputError(f"table shape {shape}: every axis needs >= 2 cells")
    wi, wo = table_centres(shape)
    out = np.zeros((len(wi), 3))
    ok = (wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6)
    idx = np.flatnonzero(ok)
    for start in range(0, len(idx), _CHUNK):
        sl = idx[start:start + _CHUNK]
        f = np.asarray(evaluate(wi[sl], wo[sl]), dtype=np.float64)
        if f.ndim == 1 or f.shape[1] == 1:
            f = np.repeat(f.reshape(-1, 1), 3, axis=1)
        out[sl] = np.maximum(f[:, :3], 0.0)
    return out.reshape(npd, nd, nh, 3).astype(np.float32)


def table_bytes(shape=DEFAULT_TABLE_SHAPE, bytes_per_value: int = 4) -> int:
    """GPU bytes of an RGB table of ``shape`` (RGB32F by default)."""
    nh, nd, npd = shape
    return int(nh * nd * npd * 3 * bytes_per_value)
