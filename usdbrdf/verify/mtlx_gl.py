"""The verifier's OpenPBR pass: MaterialX's own GLSL for ``open_pbr_surface``, on the verifier's geometry and lights.

The fragment shader is what MaterialX's ``GlslShaderGenerator`` writes for a
constant ``open_pbr_surface`` (the ``materialx`` package's standard library;
every input a uniform, ``SHADER_INTERFACE_COMPLETE``; no environment, shadow,
occlusion, transparency or sRGB encoding), so the image is MaterialX's
definition of the BRDF, not a second copy of it. Three things change around
it, none inside the closures:

* the vertex stage is the verifier's (``in_pos``/``in_nrm``/``in_tan`` and
  ``u_view_proj``, feeding MaterialX's ``VertexData`` block), so the pass
  rasterises the same pixels as every other pass;
* MaterialX's point light falls off as I / (d + 1)^decay; the verifier's and
  USD's normalized point lights as I / d²: that one line of the light code is
  rewritten (decay 2);
* MaterialX 1.39.5 reads ``u_refractionTwoSided`` without declaring it when
  the environment is off: it is declared (false).

Each rewrite checks that its text was found, so a MaterialX whose code moved
fails loudly here instead of drawing something else.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..errors import InputError
from ..openpbr import OPENPBR_FIXED, OpenPbr
from .gl import MAX_LIGHTS

__all__ = ["openpbr_fragment_source", "openpbr_program", "bind_openpbr", "set_openpbr_lights", "VERTEX_SHADER",
           "MAX_LIGHTS"]

#: MaterialX's light-type ids, as bound with ``bindLightShader``.
_POINT, _DIRECTIONAL = 1, 2
_MX_FALLOFF = "pow(distance + 1.0, light.decay_rate + M_FLOAT_EPS)"
_USD_FALLOFF = "pow(distance, light.decay_rate)"

VERTEX_SHADER = """#version 400
uniform mat4 u_view_proj;
in vec3 in_pos;
in vec3 in_nrm;
in vec3 in_tan;
out VertexData
{
    vec3 normalWorld;
    vec3 tangentWorld;
    vec3 positionWorld;
} vd;
void main() {
    vd.positionWorld = in_pos;
    vd.normalWorld = in_nrm;
    vd.tangentWorld = in_tan;
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
}
"""


def _replace_once(source: str, old: str, new: str, what: str) -> str:
    if source.count(old) != 1:
        raise InputError(f"MaterialX's generated OpenPBR shader changed ({what}: {old!r} found "
                         f"{source.count(old)} times); this usdbrdf supports materialx 1.39")
    return source.replace(old, new)


@lru_cache(maxsize=1)
def openpbr_fragment_source() -> str:
    """MaterialX's GLSL fragment shader of a constant ``open_pbr_surface`` (see the module docstring)."""
    try:
        import MaterialX as mx
        import MaterialX.PyMaterialXGenGlsl as mx_glsl
        import MaterialX.PyMaterialXGenShader as mx_gen
    except ImportError as exc:
        raise InputError("the OpenPBR pass needs the materialx package (pip install materialx)") from exc
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    doc = mx.createDocument()
    doc.importLibrary(lib)
    node = doc.addNode("open_pbr_surface", "SR_openpbr", "surfaceshader")
    doc.addMaterialNode("M_openpbr", node)
    generator = mx_glsl.GlslShaderGenerator.create()
    context = mx_gen.GenContext(generator)
    context.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
    options = context.getOptions()
    options.hwSpecularEnvironmentMethod = mx_gen.HwSpecularEnvironmentMethod.SPECULAR_ENVIRONMENT_NONE
    options.hwShadowMap = False
    options.hwAmbientOcclusion = False
    options.hwTransparency = False
    options.hwSrgbEncodeOutput = False
    options.hwMaxActiveLightSources = MAX_LIGHTS
    options.shaderInterfaceType = mx_gen.ShaderInterfaceType.SHADER_INTERFACE_COMPLETE
    mx_gen.HwShaderGenerator.bindLightShader(doc.getNodeDef("ND_point_light"), _POINT, context)
    mx_gen.HwShaderGenerator.bindLightShader(doc.getNodeDef("ND_directional_light"), _DIRECTIONAL, context)
    shader = generator.generate(mx.createValidName("M_openpbr"), node, context)
    source = shader.getSourceCode(mx_gen.PIXEL_STAGE)
    source = _replace_once(source, _MX_FALLOFF, _USD_FALLOFF, "point light falloff")
    if "u_refractionTwoSided" in source and "uniform bool u_refractionTwoSided" not in source:
        first, rest = source.split("\n", 1)
        source = f"{first}\nuniform bool u_refractionTwoSided = false;\n{rest}"
    return source


def openpbr_program(ctx):
    """The OpenPBR pass's program (one for every material: its inputs are uniforms)."""
    return ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=openpbr_fragment_source())


def bind_openpbr(prog, params: OpenPbr) -> None:
    """Every input of ``params`` (and :data:`usdbrdf.openpbr.OPENPBR_FIXED`) as the program's uniforms."""
    for name, value in {**OPENPBR_FIXED, **params.inputs()}.items():
        if name in prog:  # the compiler drops what the closures never read
            prog[name].value = tuple(float(x) for x in value) if isinstance(value, tuple) else float(value)


def set_openpbr_lights(prog, lights, eye) -> None:
    """The verifier's lights (:class:`usdbrdf.verify.scene.Light`) as MaterialX's ``u_lightData``: a point
    light's intensity I is its irradiance at distance d times d² (decay 2), a distant light's its irradiance."""
    if len(lights) > MAX_LIGHTS:
        raise InputError(f"{len(lights)} lights; the verifier draws at most {MAX_LIGHTS}")
    for k, light in enumerate(lights):
        item = f"u_lightData[{k}]"
        values = {"type": _POINT if light.is_point else _DIRECTIONAL, "color": (1.0, 1.0, 1.0),
                  "intensity": 1.0, "decay_rate": 2.0, "position": (0.0, 0.0, 0.0), "direction": (0.0, 0.0, -1.0)}
        if light.is_point:
            values["position"] = tuple(float(x) for x in light.position)
        else:
            values["direction"] = tuple(float(x) for x in light.direction)
        values["color"] = tuple(float(x) for x in np.asarray(light.intensity, dtype=np.float64))
        for field, value in values.items():
            if f"{item}.{field}" in prog:
                prog[f"{item}.{field}"].value = value
    prog["u_numActiveLightSources"].value = len(lights)
    if "u_viewPosition" in prog:
        prog["u_viewPosition"].value = tuple(float(x) for x in eye)
