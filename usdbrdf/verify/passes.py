"""The verifier's shading passes as objects: what each draws, with which program, and what it falls back to.

A :class:`RenderPass` says how its program is compiled (one for the scene, or one per material when the
program is specialised to the material's layout), which materials it can draw, how a material's
uniforms and textures are bound, and which pass draws a material it cannot (a plain UsdPreviewSurface
material in a factored pass is drawn by ``preview``). :class:`usdbrdf.verify.render.Renderer` compiles
and draws every registered pass; :func:`usdbrdf.verify.verify` renders, compares and times them by
iterating :data:`PASSES`, so a new pass is one :func:`register_pass` here.

A pass's report keys come from its ``image`` name: its image is ``<image>.exr`` / ``.png``, its scores
``flip_<image>`` and ``psnr_<image>`` (the report's and each material's), its FLIP map ``flip_<image>.png``
and, when ``timed``, its milliseconds ``timing["<image>_ms"]``.

============  ===================  ============================================
pass          image in the report  what it draws
============  ===================  ============================================
``factored``  ``factored``         the shader the asset ships: the node's GLSL specialised to the layout
                                   (:func:`usdbrdf.usd.shader.specialised_source`)
``generic``   (checked against     the same GLSL through the node's uniform loops, one program for every
              ``factored``)        layout (not timed)
``preview``   ``fallback``         UsdPreviewSurface as Storm shades it
``openpbr``   ``openpbr``          the OpenPBR Surface fallback, MaterialX's own GLSL
                                   (:mod:`usdbrdf.verify.mtlx_gl`); a material without one is drawn by
                                   ``preview``, as a MaterialX renderer falls back to UsdPreviewSurface
``tabulated`` ``tabulated``        the measurement resampled into a 3D table
============  ===================  ============================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import gl as _gl

__all__ = ["RenderPass", "PASSES", "register_pass", "unregister_pass", "get_pass", "bind_factored", "image_passes"]


@dataclass(frozen=True)
class RenderPass:
    """One shading pass (see the module docstring).

    ``compile(ctx, material)`` builds the program (``material`` is None for a pass that is not
    ``per_material``); ``can_draw(material)`` says whether this pass draws the material itself;
    ``bind(program, material)`` sets its uniforms and texture units; ``fallback`` names the pass drawn
    otherwise. ``image`` names its image and report keys (None: drawn for a check only, not reported),
    ``timed`` whether its milliseconds per frame are measured, ``label`` its caption on the contact sheet,
    ``rank`` its place among the images (report keys, contact sheet; ties in registration order).
    """

    name: str
    compile: Callable
    can_draw: Callable
    bind: Callable
    fallback: str | None
    image: str | None
    timed: bool = True
    per_material: bool = False
    label: str = ""
    rank: int = 100

    @property
    def timing_key(self) -> str | None:
        """``<image>_ms``: the key of its milliseconds per frame in the report's ``timing`` (None: not timed)."""
        return f"{self.image}_ms" if self.timed and self.image is not None else None

    def applies(self, materials) -> bool:
        """Whether any of ``materials`` (MaterialGpu) is drawn by this pass itself."""
        return any(self.can_draw(m) for m in materials)


PASSES: dict[str, RenderPass] = {}


def register_pass(render_pass: RenderPass) -> RenderPass:
    """Add a pass (its fallback must be registered already, so a chain of fallbacks always ends)."""
    if render_pass.name in PASSES:
        raise ValueError(f"render pass {render_pass.name!r} is already registered")
    if render_pass.fallback is not None and render_pass.fallback not in PASSES:
        raise ValueError(f"render pass {render_pass.name!r}: unknown fallback {render_pass.fallback!r}")
    PASSES[render_pass.name] = render_pass
    return render_pass


def unregister_pass(name: str) -> RenderPass:
    """Remove a registered pass (none may name it as its fallback); returns it."""
    users = [p.name for p in PASSES.values() if p.fallback == name]
    if users:
        raise ValueError(f"render pass {name!r} is the fallback of {', '.join(users)}")
    return PASSES.pop(name)


def image_passes() -> dict[str, RenderPass]:
    """The registered passes that report an image, by image name, in ``rank`` order (then registration order)."""
    ranked = sorted((p for p in PASSES.values() if p.image is not None), key=lambda p: p.rank)
    return {p.image: p for p in ranked if p.image is not None}


def get_pass(name: str) -> RenderPass:
    try:
        return PASSES[name]
    except KeyError:
        raise ValueError(f"unknown render pass {name!r}; registered: {', '.join(PASSES)}") from None


# --- binding ---------------------------------------------------------------------------------


def _bind_preview(prog, mat) -> None:
    """The UsdPreviewSurface's values and textures (:class:`usdbrdf.verify.reference.PreviewGgx`), in the
    preview program's texture order (:data:`usdbrdf.verify.reference.TEXTURED_INPUTS`)."""
    from .reference import TEXTURED_INPUTS
    from .uv_texture import WRAP_MODES

    p = mat.preview
    v = p.values
    rgb = lambda x: tuple(float(c) for c in np.resize(np.asarray(x, dtype=np.float64).reshape(-1), 3))  # noqa: E731
    uniforms = {"u_diffuse_color": rgb(v["diffuseColor"]), "u_specular_color": rgb(v["specularColor"]),
                "u_roughness": float(v["roughness"]), "u_metallic": float(v["metallic"]), "u_ior": float(v["ior"]),
                "u_specular_workflow": int(v["useSpecularWorkflow"])}
    on, pick, wrap, scale, bias = [], [], [], [], []
    for k, (name, _) in enumerate(TEXTURED_INPUTS):
        texture, output = p.textures.get(name, (None, None))
        uploaded = mat._uv_textures.get(name)
        unit = _gl.UV_TEXTURE_UNITS[k]
        if texture is not None and uploaded is not None:
            uploaded.use(unit)
            on.append(1)
            wrap.append(tuple(WRAP_MODES.index(m) for m in texture.wrap))
            scale.append(texture.scale)
            bias.append(texture.bias)
        else:
            on.append(0)
            wrap.append((1, 1))
            scale.append((1.0,) * 4)
            bias.append((0.0,) * 4)
        pick.append(tuple(float(c == output) for c in "rgba"))
        if f"u_uv_tex{k}" in prog:
            prog[f"u_uv_tex{k}"].value = unit
    uniforms.update(u_uv_on=on, u_uv_pick=pick, u_uv_wrap=wrap, u_uv_scale=scale, u_uv_bias=bias)
    for name, value in uniforms.items():
        if name in prog:
            prog[name].value = value


def bind_factored(prog, factorization, textures, dome_table=None) -> None:
    """Bind a factored program: ``textures`` (:func:`usdbrdf.verify.gl.upload_factor_textures`, node slot
    order) on units 0.., every sampler slot, the ``usdbrdf_*`` uniforms of ``factorization``, and
    ``dome_table`` (:func:`usdbrdf.verify.gl.upload_dome_table`) on its unit."""
    from ..usd import MAX_TEXTURES, glsl_uniforms

    if dome_table is not None and "usdbrdf_dome_tex" in prog:
        dome_table.use(_gl.DOME_TABLE_UNIT)
        prog["usdbrdf_dome_tex"].value = _gl.DOME_TABLE_UNIT

    for slot in range(MAX_TEXTURES):  # unused slots get texture 0, so no sampler reads an unbound unit
        textures[slot if slot < len(textures) else 0].use(slot)
        if f"usdbrdf_tex{slot}" in prog:
            prog[f"usdbrdf_tex{slot}"].value = slot
    for name, value in glsl_uniforms(factorization).items():
        if name in prog:
            uniform = prog[name]
            if isinstance(value, list):
                # a program specialised to its layout keeps only the array elements it reads
                n = max(1, int(getattr(uniform, "array_length", len(value))))
                value = value[:n] if n > 1 else value[0]
            uniform.value = value


def _bind_factored(prog, mat) -> None:
    bind_factored(prog, mat.factorization, mat._textures, mat._dome_tex)


#: Texture unit of the tabulated pass's 3D table.
TABLE_UNIT = 4


def _bind_table(prog, mat) -> None:
    mat._table_tex.use(TABLE_UNIT)
    prog["u_table"].value = TABLE_UNIT


def _bind_openpbr(prog, mat) -> None:
    from .mtlx_gl import bind_openpbr

    bind_openpbr(prog, mat.openpbr)


def _openpbr_program(ctx, mat):
    from .mtlx_gl import openpbr_program

    return openpbr_program(ctx)


def _factored(mat) -> bool:
    return mat is not None and mat.factorization is not None


register_pass(RenderPass("preview", compile=lambda ctx, mat: _gl.program(ctx, "preview"), can_draw=lambda mat: True,
                         bind=_bind_preview, fallback=None, image="fallback", label="UsdPreviewSurface fallback",
                         rank=1))
register_pass(RenderPass("factored", compile=lambda ctx, mat: _gl.factored_program(ctx, mat.factorization),
                         can_draw=_factored, bind=_bind_factored, fallback="preview", image="factored",
                         per_material=True, label="factored (GPU)", rank=0))
register_pass(RenderPass("generic", compile=lambda ctx, mat: _gl.program(ctx, "generic"), can_draw=_factored,
                         bind=_bind_factored, fallback="preview", image=None, timed=False))
register_pass(RenderPass("tabulated", compile=lambda ctx, mat: _gl.program(ctx, "tabulated"),
                         can_draw=lambda mat: mat is not None and mat.table is not None, bind=_bind_table,
                         fallback="preview", image="tabulated", label="tabulated 3D table",
                         rank=3))
register_pass(RenderPass("openpbr", compile=_openpbr_program,
                         can_draw=lambda mat: mat is not None and mat.openpbr is not None, bind=_bind_openpbr,
                         fallback="preview", image="openpbr", label="OpenPBR fallback (MaterialX GLSL)", rank=2))
