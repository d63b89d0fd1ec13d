"""The factorization result: :class:`Factorization`, its evaluation and its file.

What the GPU computes, and therefore what :meth:`Factorization.evaluate`
computes, for channel c::

    f_c(wi, wo) = scale_c · Π_terms T_term[c](π_term(wi, wo))
                  + Σ_additive  additive_scale_a,c · T_a[c](π_a(wi, wo))

and, for a layout with the residual table lobe (its last additive term, a
table projection; :mod:`usdbrdf.factor.table`), that sum F becomes
max(0, (F + ε_c) · M[c](u, v, w) − ε_c) with ε = the term's additive scale
(the node clamps every layout's sum at 0, a no-op for the others), where T[c](s, t) is the GL_LINEAR / CLAMP_TO_EDGE bilinear interpolation of
the *linear* texel values (:func:`usdbrdf.geometry.bilinear_lookup`), not of
their logarithms. (The log-space solve interpolates logarithms; the two agree
to second order in the texel spacing, and a refinement can fit what the GPU
computes exactly.)

The product is taken texture by texture: first the lookups of one texture
(p(wo) · p(wi) for ``pqp``), then the textures in layout order. A product of
two floating-point numbers is commutative, so a reciprocal layout such as
``pqp`` gives bit-identical f(wi, wo) and f(wo, wi).

Textures are stored as (R, R, C) float64 arrays, row j along t and column i
along s — exactly the flat index j·R + i of :func:`usdbrdf.geometry.bilinear_taps`.
Flipping rows for image files happens in the texture writer, not here.

File format (:meth:`Factorization.save`): one ``.npz`` (no pickles) holding
``texture/<name>`` arrays, ``scale``, ``additive_scale/<name>`` and ``meta``,
a JSON document stored as a unicode string array (layout, channels, colour
space, settings, diagnostics, source hash, format version). It is written
through :func:`usdbrdf.atomic.atomic_path`, so a failure leaves no partial file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from .. import geometry as _g
from ..atomic import atomic_path, mark_file
from ..errors import InputError
from ..jsonable import to_jsonable
from .layouts import Layout
from .projections import get_projection

__all__ = ["Factorization", "evaluate_layout", "lookup", "evaluate_taps", "combine_terms", "layout_texture_bytes", "candidate_texture_bytes",
           "FORMAT_NAME", "FORMAT_VERSION"]

FORMAT_NAME = "usdbrdf.factorization"
FORMAT_VERSION = 1


def combine_terms(layout: Layout, scale, term_values):
    """scale · Π_textures Π_{its terms} term_values[k]: the product, in the order of the module docstring.

    ``term_values[k]`` is the lookup (..., C) of multiplicative term k of
    ``layout`` (however it was computed); additive terms are not included.
    """
    prod = None
    for spec in layout.factor_textures:
        part = None
        for k, term in enumerate(layout.terms):
            if term.texture != spec.name:
                continue
            v = term_values[k]
            part = v if part is None else part * v
        prod = part if prod is None else prod * part
    return scale * prod


def evaluate_layout(layout: Layout, textures: Mapping, scale, wi, wo, additive_scale: Mapping | None = None):
    """The model value (..., C) of ``layout`` with ``textures`` at direction pairs (..., 3).

    A pure function of its arrays: with jax arrays it is traceable and
    differentiable (a refinement can optimise ``textures`` under ``jax.grad``);
    with numpy arrays it is the reference CPU evaluation. See the module
    docstring for the formula and the order of the products.
    """

    values = [lookup(textures[t.texture], t.projection, wi, wo) for t in layout.terms]
    out = combine_terms(layout, scale, values)
    if not layout.additive:
        return out
    for term in layout.additive:
        a = 1.0 if additive_scale is None or term.texture not in additive_scale else additive_scale[term.texture]
        value = lookup(textures[term.texture], term.projection, wi, wo)
        if get_projection(term.projection).is_table:  # the ratio table, last: a = its offset ε
            return _g.xp_of(out).maximum((out + a) * value - a, 0.0)
        out = out + a * value
    return out


def lookup(texture, projection: str, wi, wo):
    """One term's lookup (..., C): GPU bilinear of ``texture`` at the projection's (s, t), or the residual
    table's trilinear atlas lookup for a ``table`` projection (:func:`usdbrdf.factor.table.table_lookup`)."""
    proj = get_projection(projection)
    if proj.is_table:
        from .table import table_lookup

        return table_lookup(texture, proj(wi, wo), proj.name)
    return _g.bilinear_lookup(texture, proj(wi, wo))


def evaluate_taps(layout: Layout, textures: Mapping, scale, taps):
    """The product part of the model from precomputed lookups: ``taps[k]`` = (index, weight) of
    :func:`usdbrdf.geometry.bilinear_taps` for multiplicative term k (texture-local indices).

    Bit for bit what :func:`evaluate_layout` computes at the same coordinates
    for a layout without additive terms; the solver's taps let a fit measure
    its result without recomputing projections.
    """
    return combine_terms(layout, scale, [_g.gather_taps(textures[t.texture], *taps[k]) for k, t in enumerate(layout.terms)])


def _jsonable(obj):
    """Settings and diagnostics as JSON types (non-finite floats as "nan"/"inf" strings)."""
    return to_jsonable(obj)


@dataclass(eq=False)
class Factorization:
    """A fitted factor model of a BRDF.

    Attributes:
        layout: the :class:`~usdbrdf.factor.layouts.Layout` (textures and terms).
        textures: name → (R, R, C) float64 linear texel values (row j along t,
            column i along s). Factor textures are > 0 as the log solve
            produces them (non-negative is accepted); additive textures hold
            values in 1/sr before ``additive_scale``.
        scale: (C,) per-channel scale of the product (0 for a channel with no
            positive data).
        channels: channel names, e.g. ("R", "G", "B").
        color_space: colour space of the values (that of the measurement).
        additive_scale: name → (C,) scale of each additive texture (1 if absent).
        settings: the options the fit ran with (JSON-serialisable).
        diagnostics: errors, iterations, residual, timings (JSON-serialisable).
        source_sha256: hash of the measurement file, if known.
    """

    layout: Layout
    textures: dict
    scale: np.ndarray
    channels: tuple = ("R", "G", "B")
    color_space: str = "lin_rec709"
    additive_scale: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    source_sha256: str | None = None

    def __post_init__(self):
        c = len(self.channels)
        self.channels = tuple(self.channels)
        self.scale = np.ascontiguousarray(self.scale, dtype=np.float64).reshape(-1)
        if self.scale.shape != (c,):
            raise InputError(f"Factorization: scale has shape {self.scale.shape}, expected ({c},)")
        names = {t.name for t in self.layout.textures}
        if set(self.textures) != names:
            raise InputError(f"Factorization: textures {sorted(self.textures)} do not match layout {sorted(names)}")
        mult = {t.name for t in self.layout.factor_textures}
        tex = {}
        for spec in self.layout.textures:
            a = np.ascontiguousarray(self.textures[spec.name], dtype=np.float64)
            r = spec.resolution
            if a.shape != (r, r, c):
                raise InputError(f"Factorization: texture {spec.name!r} has shape {a.shape}, expected ({r}, {r}, {c})")
            if not np.all(np.isfinite(a)):
                raise InputError(f"Factorization: texture {spec.name!r} has non-finite texels")
            if spec.name in mult and np.any(a < 0):
                raise InputError(f"Factorization: factor texture {spec.name!r} has negative texels")
            tex[spec.name] = a
        self.textures = tex
        add = {}
        for name, s in dict(self.additive_scale).items():
            s = np.ascontiguousarray(s, dtype=np.float64).reshape(-1)
            if s.shape != (c,):
                raise InputError(f"Factorization: additive_scale[{name!r}] has shape {s.shape}, expected ({c},)")
            add[name] = s
        self.additive_scale = add
        if not np.all(np.isfinite(self.scale)) or np.any(self.scale < 0):
            raise InputError("Factorization: scale must be finite and >= 0")

    # --- evaluation --------------------------------------------------------------------

    @property
    def num_channels(self) -> int:
        return len(self.channels)

    def evaluate(self, wi, wo) -> np.ndarray:
        """Model values (..., C) in 1/sr at direction pairs (..., 3), as the shader computes them."""
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        return np.asarray(evaluate_layout(self.layout, self.textures, self.scale, wi, wo, self.additive_scale))

    def storage_scale(self, name: str) -> np.ndarray:
        """(C,) divisor texture ``name`` is stored with (the asset holds texels / s, its scales absorb s):
        :func:`usdbrdf.textures.half_range_scale`, which brings a factor's range into half float; 1 for the
        residual table, a ratio that half float holds as it is and whose term scale is its offset ε."""
        if name in self.layout.table_textures:
            return np.ones(self.num_channels)
        from ..textures import half_range_scale

        return half_range_scale(self.textures[name])

    def texture_bytes(self, dtype="half", mipmaps: bool = False) -> int:
        """Bytes of texel data of all textures stored as ``dtype`` (:func:`layout_texture_bytes`)."""
        return layout_texture_bytes(self.layout, self.num_channels, dtype, mipmaps)

    # --- file --------------------------------------------------------------------------

    def _meta(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "layout": self.layout.to_dict(),
            "channels": list(self.channels),
            "color_space": self.color_space,
            "settings": _jsonable(self.settings),
            "diagnostics": _jsonable(self.diagnostics),
            "source_sha256": self.source_sha256,
            "additive_scale": sorted(self.additive_scale),
        }

    def save(self, path: str | Path) -> Path:
        """Write the factorization to ``path`` (an .npz file, written atomically); returns the path."""
        path = Path(path)
        arrays = {f"texture/{name}": a for name, a in self.textures.items()}
        arrays.update({f"additive_scale/{name}": s for name, s in self.additive_scale.items()})
        arrays["scale"] = self.scale
        arrays["meta"] = np.array(json.dumps(self._meta(), sort_keys=True))
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:  # a file object: numpy must not append ".npz" to the temp name
                np.savez(f, **arrays)
            mark_file(tmp)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Factorization":
        """Read a file written by :meth:`save`."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"][()]))
                if meta.get("format") != FORMAT_NAME:
                    raise InputError(f"{path}: not a usdbrdf factorization file")
                if int(meta.get("version", 0)) > FORMAT_VERSION:
                    raise InputError(f"{path}: factorization format version {meta['version']} is newer than "
                                     f"this usdbrdf reads ({FORMAT_VERSION})")
                layout = Layout.from_dict(meta["layout"])
                textures = {t.name: np.array(z[f"texture/{t.name}"]) for t in layout.textures}
                additive = {n: np.array(z[f"additive_scale/{n}"]) for n in meta.get("additive_scale", [])}
                scale = np.array(z["scale"])
        except (OSError, ValueError, KeyError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"{path}: cannot read factorization ({exc})") from exc
        return cls(
            layout=layout,
            textures=textures,
            scale=scale,
            channels=tuple(meta["channels"]),
            color_space=meta["color_space"],
            additive_scale=additive,
            settings=meta.get("settings", {}),
            diagnostics=meta.get("diagnostics", {}),
            source_sha256=meta.get("source_sha256"),
        )


def layout_texture_bytes(layout: Layout, channels: int, dtype="half", mipmaps: bool = False) -> int:
    """Bytes of texel data of every texture of ``layout`` with ``channels`` channels stored as ``dtype``
    ("half", "float", "double" or a numpy dtype); with ``mipmaps`` the full chain down to 1×1 is counted. The
    one count of texture bytes: assets, budgets and reports all use it."""
    size = {"half": 2, "float": 4, "double": 8}.get(dtype) if isinstance(dtype, str) else None
    if size is None:
        size = np.dtype(dtype).itemsize
    total = 0
    for spec in layout.textures:
        r = spec.resolution
        texels = r * r
        if mipmaps:
            while r > 1:
                r = max(1, r // 2)
                texels += r * r
        total += texels * channels * size
    return total


def candidate_texture_bytes(layout: str | Layout, resolution: int | None, channels: int, dtype: str = "half") -> int:
    """Texture bytes of a layout before fitting it, at ``resolution`` (None: the layout's own)."""
    from .layouts import get_layout

    return layout_texture_bytes(get_layout(layout, resolution), channels, dtype)

