"""Headless OpenGL for the verifier: the context, the GLSL programs and the texture uploads.

Programs (one vertex shader for all, so every pass rasterises the same pixels
with the same interpolated values):

* ``gbuffer`` — writes the raw interpolated world position (w = material
  index + 1), normal and tangent into three RGBA32F attachments, the
  normal's and tangent's w holding ``primvars:st``. The CPU
  paths build their shading frames from exactly these numbers.
* ``factored`` (:func:`factored_program`, one per layout) — the shader the
  asset ships: the shared definition ``usdbrdf.usd.glsl_source()``
  (shaders/factored_brdf.glsl) with the layout's straight-line evaluation
  (:func:`usdbrdf.usd.shader.specialised_source`, the same generated code as
  the asset's Storm glslfx), on our own bindings; uniforms from
  ``usdbrdf.usd.glsl_uniforms``. The factors of wo alone are looked up once
  per pixel, before the light loop.
* ``generic`` — the same GLSL through the node's uniform loops (any layout,
  one program): the interpreter a renderer without per-material code
  generation runs. Same values as ``factored`` (the report checks).
* ``preview`` — the UsdPreviewSurface fallback as Hydra Storm shades it
  (:data:`usdbrdf.preview_surface.PREVIEW_GLSL`, generated from the one
  definition the fit and the CPU reference evaluate); 0 when either
  direction is below the horizon.
* ``tabulated`` — the measurement resampled into a 3D RGBA32F table over
  Rusinkiewicz (√(θ_h/(π/2)), θ_d/(π/2), |φ_d|/π), trilinear filtering,
  clamped on every axis: what a renderer that ships the raw table does.
  φ_d is folded by the mirror symmetry φ_d → −φ_d of isotropic BRDFs
  (reflection of both directions in the plane of n and h), not by MERL's
  reciprocity fold φ_d → φ_d + π: measured data and their evaluators are not
  exactly reciprocal (an RGL tensor interpolates between its few incidence
  angles, so f(wi, wo) ≠ f(wo, wi)), and the reciprocity fold leaves a seam
  where φ_d crosses 0.

Every shading program computes, per light l, L += f(wi, wo) max(0, wi.z) E_l
with the frame n = normalize(N), t = normalize(T − (T·n) n), b = n × t, and
nothing where the shading normal faces away from the viewer (wo.z ≤ 0), as
the asset's Storm glslfx does (smooth normals on a coarse cage turn away
from the eye before the silhouette).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InputError

__all__ = [
    "MAX_LIGHTS",
    "create_context",
    "VERTEX_SHADER",
    "program",
    "PROGRAMS",
    "factored_program",
    "upload_factor_textures",
    "upload_table",
    "upload_dome_table",
    "upload_uv_texture",
    "set_dome",
    "set_lights",
]

MAX_LIGHTS = 16

VERTEX_SHADER = """#version 330 core
uniform mat4 u_view_proj;
in vec3 in_pos;
in vec3 in_nrm;
in vec3 in_tan;
in vec2 in_st;
out vec3 v_pos;
out vec3 v_nrm;
out vec3 v_tan;
out vec2 v_st;
void main() {
    v_pos = in_pos;
    v_nrm = in_nrm;
    v_tan = in_tan;
    v_st = in_st;
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
}
"""

_LIGHTING = """
#define VERIFY_MAX_LIGHTS %d
in vec3 v_pos;
in vec3 v_nrm;
in vec3 v_tan;
in vec2 v_st;
out vec4 frag_color;
uniform vec3 u_eye;
uniform int u_double_sided;
uniform int u_light_count;
uniform vec4 u_light_pos[VERIFY_MAX_LIGHTS];      // w = 1: point at xyz; w = 0: distant, xyz = direction of travel
uniform vec3 u_light_intensity[VERIFY_MAX_LIGHTS];

// Local direction of light l and its irradiance scale E (I / r^2, or I for a distant light).
vec3 verify_light(int l, vec3 p, out vec3 e)
{
    vec4 lp = u_light_pos[l];
    if (lp.w > 0.5) {
        vec3 d = lp.xyz - p;
        float r2 = dot(d, d);
        e = u_light_intensity[l] / r2;
        return d / sqrt(r2);
    }
    e = u_light_intensity[l];
    return -lp.xyz;
}

// Each program defines verify_view (what depends on wo alone, once per pixel) and verify_brdf
// (f(wi, wo) per light, given it).
vec3 verify_view(vec3 wo);
vec3 verify_brdf(vec3 view, vec3 wi, vec3 wo);

// The DomeLight (usdbrdf.verify.dome_gl: Storm's maps of it), when u_dome_on is 1: each program defines
// verify_dome(n, e), the dome's reflected radiance at world normal n towards the viewer e.
uniform int u_dome_on;
uniform mat3 u_to_dome;          // world -> the dome's frame
uniform vec3 u_dome_radiance;    // intensity 2^exposure color
uniform sampler2D u_dome_irradiance;
uniform sampler2D u_dome_prefilter;
uniform sampler2D u_dome_brdf;
uniform float u_dome_levels;     // mip levels of u_dome_prefilter (Storm's textureQueryLevels)
vec3 verify_dome(vec3 n, vec3 e);

vec3 usdbrdf_dome_irradiance(vec2 latlong) { return textureLod(u_dome_irradiance, latlong, 0.0).rgb; }

vec3 usdbrdf_dome_prefilter(vec2 latlong, float roughness)
{
    return textureLod(u_dome_prefilter, latlong, roughness * max(u_dome_levels - 1.0, 0.0)).rgb;
}

void main()
{
    vec3 n = normalize(v_nrm);
    if (u_double_sided == 1 && !gl_FrontFacing) n = -n;  // a double-sided gprim's back, as Storm shades it
    vec3 t = normalize(v_tan - dot(v_tan, n) * n);
    vec3 b = cross(n, t);
    vec3 vw = normalize(u_eye - v_pos);
    vec3 wo = vec3(dot(vw, t), dot(vw, b), dot(vw, n));
    vec3 view = verify_view(wo);
    vec3 sum = vec3(0.0);
    for (int l = 0; l < VERIFY_MAX_LIGHTS; ++l) {
        if (l >= u_light_count || wo.z <= 0.0) break;  // a shading normal facing away: unlit, as in the asset's glslfx
        vec3 e;
        vec3 lw = verify_light(l, v_pos, e);
        vec3 wi = vec3(dot(lw, t), dot(lw, b), dot(lw, n));
        sum += verify_brdf(view, wi, wo) * max(0.0, wi.z) * e;
    }
    if (u_dome_on == 1) sum += verify_dome(n, vw);
    frag_color = vec4(sum, 1.0);
}
""" % MAX_LIGHTS

_FACTORED = """
vec3 verify_view(vec3 wo) { return usdbrdf_factored_view(wo); }
vec3 verify_brdf(vec3 view, vec3 wi, vec3 wo) { return usdbrdf_factored_light(view, wi, wo); }
vec3 verify_dome(vec3 n, vec3 e) { return usdbrdf_dome_light(n, e, u_to_dome, u_dome_radiance, u_dome_radiance); }
"""

_NO_VIEW = """
vec3 verify_view(vec3 wo) { return vec3(0.0); }
"""

_NO_DOME = """
vec3 verify_dome(vec3 n, vec3 e) { return vec3(0.0); }
"""

_PREVIEW = """
// UsdPreviewSurface's inputs: values, or (u_uv_on[k] = 1) textures k = diffuseColor, specularColor, roughness,
// metallic (usdbrdf.verify.reference.TEXTURED_INPUTS; a scalar's channel picked by u_uv_pick[k])
uniform vec3 u_diffuse_color;
uniform vec3 u_specular_color;
uniform float u_roughness;
uniform float u_metallic;
uniform float u_ior;
uniform int u_specular_workflow;
uniform int u_uv_on[4];
uniform vec4 u_uv_pick[4];
uniform sampler2D u_uv_tex0;
uniform sampler2D u_uv_tex1;
uniform sampler2D u_uv_tex2;
uniform sampler2D u_uv_tex3;

void verify_preview(out vec3 kd, out vec3 f0, out vec3 f90, out float alpha)
{
    vec3 diffuse = u_uv_on[0] == 1 ? verify_uv_texture(u_uv_tex0, 0, v_st).rgb : u_diffuse_color;
    vec3 specular = u_uv_on[1] == 1 ? verify_uv_texture(u_uv_tex1, 1, v_st).rgb : u_specular_color;
    float roughness = u_uv_on[2] == 1 ? dot(verify_uv_texture(u_uv_tex2, 2, v_st), u_uv_pick[2]) : u_roughness;
    float metallic = u_uv_on[3] == 1 ? dot(verify_uv_texture(u_uv_tex3, 3, v_st), u_uv_pick[3]) : u_metallic;
    usdbrdf_preview_workflow(diffuse, specular, metallic, u_ior, roughness, u_specular_workflow, kd, f0, f90, alpha);
}

vec3 verify_brdf(vec3 view, vec3 wi, vec3 wo)
{
    vec3 kd, f0, f90;
    float alpha;
    verify_preview(kd, f0, f90, alpha);
    return usdbrdf_preview_brdf(wi, wo, kd, f0, f90, alpha);
}

// Storm's UsdPreviewSurface under a dome (usdShaders previewSurface.glslfx, evaluateIndirectLighting): the
// dome enters its light loop as a light at the eye, so EdotH = 1 and F = F0; d (1 - F0) Irr(n)
// + Pref(R, lod = roughness x levels) (F0 A + B), (A, B) = the split-sum table at (n.e, roughness).
vec3 verify_dome(vec3 n, vec3 e)
{
    vec3 kd, f0, f90;
    float alpha;
    verify_preview(kd, f0, f90, alpha);
    float roughness = sqrt(alpha);
    float ne = max(0.0, dot(n, e));
    vec3 r = reflect(-e, n);
    vec3 irradiance = textureLod(u_dome_irradiance, usdbrdf_latlong(normalize(u_to_dome * n)), 0.0).rgb;
    vec3 prefiltered = textureLod(u_dome_prefilter, usdbrdf_latlong(normalize(u_to_dome * r)),
                                  roughness * u_dome_levels).rgb;
    vec2 ab = textureLod(u_dome_brdf, vec2(ne, roughness), 0.0).rg;
    return (kd * (1.0 - f0) * irradiance + prefiltered * (f0 * ab.x + ab.y)) * u_dome_radiance;
}
"""

_TABULATED = """
uniform sampler3D u_table;
vec3 verify_brdf(vec3 view, vec3 wi, vec3 wo)
{
    if (wi.z <= 0.0 || wo.z <= 0.0) return vec3(0.0);
    vec3 h = normalize(wi + wo);
    vec3 d = usdbrdf_difference(wi, h);
    float theta_h = acos(clamp(h.z, -1.0, 1.0));
    float theta_d = acos(clamp(d.z, -1.0, 1.0));
    float phi_d = abs(atan(d.y, d.x));
    vec3 uvw = vec3(sqrt(clamp(theta_h / USDBRDF_HALF_PI, 0.0, 1.0)), theta_d / USDBRDF_HALF_PI,
                    phi_d / (2.0 * USDBRDF_HALF_PI));
    return max(textureLod(u_table, uvw, 0.0).rgb, vec3(0.0));
}
"""

_GBUFFER = """#version 330 core
in vec3 v_pos;
in vec3 v_nrm;
in vec3 v_tan;
in vec2 v_st;
uniform float u_material_id;
uniform int u_double_sided;
layout(location = 0) out vec4 g_pos;
layout(location = 1) out vec4 g_nrm;
layout(location = 2) out vec4 g_tan;
void main()
{
    g_pos = vec4(v_pos, u_material_id);
    g_nrm = vec4((u_double_sided == 1 && !gl_FrontFacing) ? -v_nrm : v_nrm, v_st.x);
    g_tan = vec4(v_tan, v_st.y);
}
"""


def _head(*defines: str) -> str:
    """The start of every shading program: version, ``defines``, the shared GLSL and the lighting loop."""
    from ..usd import glsl_source

    return ("#version 330 core\n" + "".join(f"#define {d}\n" for d in ("USDBRDF_DOME",) + defines) + glsl_source()
            + _LIGHTING)


def _fragment(kind: str) -> str:
    if kind == "gbuffer":
        return _GBUFFER
    head = _head()
    if kind == "generic":
        return head + _FACTORED
    if kind == "preview":
        from ..preview_surface import PREVIEW_GLSL

        from .uv_texture import UV_TEXTURE_GLSL

        return head + _NO_VIEW + PREVIEW_GLSL + UV_TEXTURE_GLSL + _PREVIEW
    if kind == "tabulated":
        return head + _NO_VIEW + _NO_DOME + _TABULATED
    raise ValueError(f"unknown program {kind!r}")


#: The programs :func:`program` builds.
PROGRAMS = ("gbuffer", "generic", "preview", "tabulated")


def factored_program(ctx, fac):
    """The shader ``fac``'s asset ships (``factored``, see the module notes): factored_brdf.glsl with
    :func:`usdbrdf.usd.shader.specialised_source` of its layout, on our uniforms."""
    from ..usd.shader import specialised_source

    fragment = _head("USDBRDF_SPECIALISED") + specialised_source(fac.layout) + _FACTORED
    return ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=fragment)


def create_context():
    """A headless moderngl context (EGL); an :class:`InputError` saying what to install when none can be made."""
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover - a dependency
        raise InputError(f"verify needs moderngl ({exc})") from None
    errors = []
    attempts: tuple[dict[str, Any], ...] = ({"backend": "egl"}, {})
    for kwargs in attempts:
        try:
            ctx = moderngl.create_standalone_context(require=330, **kwargs)
            return ctx
        except Exception as exc:  # noqa: BLE001 - every failure means "no context here"
            errors.append(f"{kwargs.get('backend', 'default')}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
    raise InputError(
        "no OpenGL 3.3 context could be created headlessly (" + "; ".join(errors) + "); "
        "install EGL and Mesa (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri)"
    )


def program(ctx, kind: str):
    """Compile one of :data:`PROGRAMS`."""
    return ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=_fragment(kind))


def _rgba(data) -> np.ndarray:
    """(..., C) texels as contiguous float32 RGBA (grey repeated, alpha 1). Four channels rather than
    three: llvmpipe filters RGBA32F texels about twice as fast as RGB32F ones (benchmarks/bench_speed.py)."""
    data = np.asarray(data, dtype=np.float64)
    if data.shape[-1] == 1:
        data = np.repeat(data, 3, axis=-1)
    out = np.ones(data.shape[:-1] + (4,), dtype="f4")
    out[..., :3] = data[..., :3]
    return out


def upload_factor_textures(ctx, fac) -> list:
    """The factor textures of ``fac`` as RGBA32F, GL_LINEAR, CLAMP_TO_EDGE, no mipmaps, in node slot order.

    Row 0 of a factor array is t = 0, which is also GL's first row, so the
    texels go up as they are (the asset reader already undid the file's row flip).
    """
    import moderngl

    from ..usd import texture_slots

    out = []
    for name in texture_slots(fac.layout):
        data = _rgba(fac.textures[name])
        r = data.shape[0]
        tex = ctx.texture((r, r), 4, data.tobytes(), dtype="f4")
        tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        tex.repeat_x = tex.repeat_y = False
        out.append(tex)
    return out


def upload_table(ctx, table: np.ndarray):
    """A (n_phi_d, n_theta_d, n_theta_h, 3) table as an RGBA32F 3D texture (x = θ_h, y = θ_d, z = φ_d)."""
    import moderngl

    table = _rgba(table)
    nz, ny, nx = table.shape[:3]
    tex = ctx.texture3d((nx, ny, nz), 4, table.tobytes(), dtype="f4")
    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x = tex.repeat_y = tex.repeat_z = False
    return tex


#: Texture units of the dome: the material's dome table, then Storm's three maps.
DOME_TABLE_UNIT = 5
DOME_MAP_UNITS = {"u_dome_irradiance": 6, "u_dome_prefilter": 7, "u_dome_brdf": 8}


def upload_uv_texture(ctx, texture):
    """A :class:`usdbrdf.verify.uv_texture.UvTexture` as RGBA32F (row 0 at t = 0, as it holds them); the
    preview program fetches its texels itself (``texelFetch``), so filtering and wrap are the GLSL's."""
    import moderngl

    w, h = texture.size
    tex = ctx.texture((w, h), 4, np.ascontiguousarray(texture.texels, dtype="f4").tobytes(), dtype="f4")
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
    return tex


#: Texture units of a plain material's textures in the preview program (``u_uv_tex0`` … ``u_uv_tex3``).
UV_TEXTURE_UNITS = (9, 10, 11, 12)


def upload_dome_table(ctx, table: np.ndarray):
    """A (rows, bins, 3) dome table (:mod:`usdbrdf.dome`) as RGBA32F, GL_LINEAR, clamped (row k at t = (k + ½)/rows)."""
    import moderngl

    data = _rgba(table)
    tex = ctx.texture((data.shape[1], data.shape[0]), 4, data.tobytes(), dtype="f4")
    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x = tex.repeat_y = False
    return tex


def set_dome(prog, dome, maps) -> None:
    """Dome uniforms of a shading program: ``dome`` (:class:`~usdbrdf.verify.scene.DomeLight`) with its
    :class:`~usdbrdf.verify.dome_gl.DomeMaps`, or None (no dome: the programs add nothing)."""
    if "u_dome_on" not in prog:
        return
    prog["u_dome_on"].value = 0 if dome is None else 1
    if dome is None:
        return
    if "u_to_dome" in prog:
        rot = np.asarray(dome.to_dome, dtype=np.float64).T  # column-major for GL
        prog["u_to_dome"].write(np.ascontiguousarray(rot, dtype="f4").tobytes())
    if "u_dome_radiance" in prog:
        prog["u_dome_radiance"].value = tuple(float(x) for x in dome.radiance)
    if "u_dome_levels" in prog:
        prog["u_dome_levels"].value = float(maps.levels)
    for name, unit in DOME_MAP_UNITS.items():
        if name in prog:
            prog[name].value = unit


def set_lights(prog, lights, eye) -> None:
    """Light uniforms of a shading program."""
    if len(lights) > MAX_LIGHTS:
        raise InputError(f"{len(lights)} lights; the verifier draws at most {MAX_LIGHTS}")
    pos = np.zeros((MAX_LIGHTS, 4), dtype="f4")
    inten = np.zeros((MAX_LIGHTS, 3), dtype="f4")
    for k, light in enumerate(lights):
        if light.is_point:
            pos[k, :3], pos[k, 3] = light.position, 1.0
        else:
            pos[k, :3] = light.direction
        inten[k] = light.intensity
    prog["u_light_count"].value = len(lights)
    prog["u_light_pos"].write(pos.tobytes())
    prog["u_light_intensity"].write(inten.tobytes())
    prog["u_eye"].value = tuple(float(x) for x in eye)
