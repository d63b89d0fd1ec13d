"""Evaluating a factorization on the GPU one pixel per direction pair, for tests that compare it with the CPU."""

from __future__ import annotations

import numpy as np

from usdbrdf.usd import shader
from usdbrdf.verify.gl import upload_factor_textures
from usdbrdf.verify.passes import bind_factored

VERTEX = """#version 330 core
in vec2 pos;
out vec2 uv;
void main() { uv = 0.5 * pos + 0.5; gl_Position = vec4(pos, 0.0, 1.0); }
"""


def smooth_texture(rng, r: int, c: int, asymmetric: bool) -> np.ndarray:
    """A positive (r, r, c) texture that varies smoothly (so bilinear filtering precision is not the test)."""
    s, t = np.meshgrid((np.arange(r) + 0.5) / r, (np.arange(r) + 0.5) / r, indexing="xy")
    out = np.empty((r, r, c))
    for k in range(c):
        a, b, ph = rng.uniform(0.5, 2.0, 3)
        out[..., k] = np.exp(0.4 * np.sin(a * 3 * s + ph) * np.cos(b * 2 * t) + (0.8 * s if asymmetric else 0.0))
    return out


def direction_pairs(n: int, seed: int = 3):
    from usdbrdf.geometry import uniform_hemisphere

    wi = uniform_hemisphere(4 * n, seed)
    wo = uniform_hemisphere(4 * n, seed + 1)
    keep = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
    return wi[keep][:n], wo[keep][:n]


def render_factored(ctx, fac, wi, wo, width: int, specialised: bool = False) -> np.ndarray:
    """Evaluate the factored BRDF on the GPU for each pair (one pixel each); returns (N, 3).

    The node's shared GLSL through its uniforms, or with ``specialised`` the straight-line source of the
    layout (:func:`usdbrdf.usd.shader.specialised_source`) that assets ship for Storm.
    """
    import moderngl

    n = len(wi)
    height = n // width
    head = "#version 330 core\n"
    if specialised:
        head += "#define USDBRDF_SPECIALISED\n"
    fragment = (
        head
        + shader.glsl_source()
        + (shader.specialised_source(fac.layout) if specialised else "")
        + "\nuniform sampler2D wiTex;\nuniform sampler2D woTex;\nout vec4 color;\n"
        "void main() {\n"
        "    ivec2 p = ivec2(gl_FragCoord.xy);\n"
        "    vec3 wi = texelFetch(wiTex, p, 0).xyz;\n"
        "    vec3 wo = texelFetch(woTex, p, 0).xyz;\n"
        "    color = vec4(usdbrdf_factored(wi, wo), 1.0);\n"
        "}\n"
    )
    prog = ctx.program(vertex_shader=VERTEX, fragment_shader=fragment)
    textures = upload_factor_textures(ctx, fac)  # as the verifier uploads them
    bind_factored(prog, fac, textures)
    for k, name in enumerate(("wiTex", "woTex")):
        dirs = np.ascontiguousarray((wi, wo)[k][: width * height].reshape(height, width, 3), dtype="f4")
        tex = ctx.texture((width, height), 3, dirs.tobytes(), dtype="f4")
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        unit = shader.MAX_TEXTURES + k
        tex.use(unit)
        prog[name] = unit
        textures.append(tex)
    fbo = ctx.framebuffer(color_attachments=[ctx.texture((width, height), 4, dtype="f4")])
    fbo.use()
    quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype="f4").tobytes())
    vao = ctx.vertex_array(prog, [(quad, "2f", "pos")])
    vao.render(mode=moderngl.TRIANGLE_STRIP)
    out = np.frombuffer(fbo.read(components=4, dtype="f4"), dtype="f4").reshape(height * width, 4)[:, :3]
    for obj in textures + [fbo, quad, vao, prog]:
        obj.release()
    return out.astype(np.float64)
