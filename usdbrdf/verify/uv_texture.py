"""UsdUVTexture as Storm samples it, for the verifier's plain (non-measured) UsdPreviewSurface materials.

A texture is read once, bounded (:func:`read_uv_texture`), and looked up by one rule on both sides: bilinear
between the four texels about st, each texel index wrapped by the node's mode, then ``· scale + bias``
(:meth:`UvTexture.sample` on the CPU, :data:`UV_TEXTURE_GLSL` in the preview program with ``texelFetch``).

Storm's conventions (OpenUSD 25.08 hdSt), which the rule follows:

* st = (0, 0) is the image's lower-left corner (Storm flips the file's rows on upload);
* ``wrapS`` / ``wrapT``: ``repeat``, ``clamp`` (GL_REPEAT, GL_CLAMP_TO_EDGE) and ``black``
  (GL_CLAMP_TO_BORDER, a transparent black border); ``useMetadata``, the default, takes the file's wrap
  metadata, which EXR and PNG files do not carry: Storm then clamps (measured: a texture read at st in
  [−0.5, 1.5] draws as ``clamp`` does, within 2 %). ``mirror`` is drawn by OpenGL's GL_MIRRORED_REPEAT
  rule; Storm on llvmpipe does not draw that rule beyond [0, 1] (measured: 7 % apart on average, each
  edge's mirror image scaled differently), so the verifier notes a mirrored texture;
* ``sourceColorSpace`` ``auto`` reads 8-bit images as sRGB and the rest as raw; sRGB texels are decoded
  before filtering (an sRGB texture format);
* magnification is bilinear (GL_LINEAR). Storm minifies through a mip chain (``linearMipmapLinear``); the
  verifier samples the top level only, so where a texture is drawn smaller than its texels the two differ
  in detail (not on average); the verifier says so in its notes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["UvTexture", "read_uv_texture", "WRAP_MODES", "UV_TEXTURE_GLSL", "UV_TEXTURES", "MAX_UV_TEXTURE_SIDE",
           "MAX_UV_TEXTURE_BYTES"]

#: Wrap modes in the order the GLSL numbers them.
WRAP_MODES = ("black", "clamp", "repeat", "mirror")
#: Largest side (texels) and file (bytes) of a texture the verifier reads.
MAX_UV_TEXTURE_SIDE = 16384
MAX_UV_TEXTURE_BYTES = 1 << 30


@dataclass(frozen=True)
class UvTexture:
    """A UsdUVTexture's image and sampling state: ``texels`` (H, W, 4) float32, linear, row 0 at t = 0;
    ``wrap`` (s, t) from :data:`WRAP_MODES`; ``scale`` and ``bias`` (4); ``file`` the path read."""

    texels: np.ndarray
    wrap: tuple[str, str]
    scale: tuple[float, float, float, float]
    bias: tuple[float, float, float, float]
    file: str

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in texels."""
        return int(self.texels.shape[1]), int(self.texels.shape[0])

    def sample(self, st) -> np.ndarray:
        """RGBA (M, 4) float64 at texture coordinates ``st`` (M, 2): the module's rule."""
        st = np.asarray(st, dtype=np.float64).reshape(-1, 2)
        w, h = self.size
        x, y = st[:, 0] * w - 0.5, st[:, 1] * h - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        texels = self.texels.astype(np.float64)

        def fetch(i, j):
            ii, in_s = _wrap(i, w, self.wrap[0])
            jj, in_t = _wrap(j, h, self.wrap[1])
            return texels[jj, ii] * (in_s & in_t)[:, None]

        a, b = fetch(x0, y0), fetch(x0 + 1, y0)
        c, d = fetch(x0, y0 + 1), fetch(x0 + 1, y0 + 1)
        rgba = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy
        return rgba * np.asarray(self.scale) + np.asarray(self.bias)


def _wrap(i: np.ndarray, size: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """(index in [0, size), inside) of texel index ``i`` under ``mode`` (OpenGL 4.6, Table 8.20)."""
    if mode == "repeat":
        return np.mod(i, size), np.ones(i.shape, dtype=bool)
    if mode == "mirror":
        m = np.mod(i, 2 * size)
        return np.where(m < size, m, 2 * size - 1 - m), np.ones(i.shape, dtype=bool)
    inside = (i >= 0) & (i < size)
    return np.clip(i, 0, size - 1), (inside if mode == "black" else np.ones(i.shape, dtype=bool))


#: Textures one material's preview program reads at most (one per input of
#: :data:`usdbrdf.verify.reference.TEXTURED_INPUTS`).
UV_TEXTURES = 4

#: ``vec4 verify_uv_texture(sampler2D tex, int k, vec2 st)``: the module's rule on ``tex`` (its texels as
#: :class:`UvTexture` holds them) with texture ``k``'s ``u_uv_wrap[k]`` (indices into :data:`WRAP_MODES`),
#: ``u_uv_scale[k]``, ``u_uv_bias[k]``.
UV_TEXTURE_GLSL = """
uniform ivec2 u_uv_wrap[UV_TEXTURES];   // per axis: 0 black, 1 clamp, 2 repeat, 3 mirror (usdbrdf.verify.uv_texture.WRAP_MODES)
uniform vec4 u_uv_scale[UV_TEXTURES];
uniform vec4 u_uv_bias[UV_TEXTURES];

int verify_wrap(int i, int size, int mode, inout float inside)
{
    if (mode == 2) return ((i % size) + size) % size;
    if (mode == 3) {
        int m = ((i % (2 * size)) + 2 * size) % (2 * size);
        return m < size ? m : 2 * size - 1 - m;
    }
    if (mode == 0 && (i < 0 || i >= size)) inside = 0.0;
    return clamp(i, 0, size - 1);
}

vec4 verify_texel(sampler2D tex, ivec2 wrap, int i, int j, ivec2 size)
{
    float inside = 1.0;
    int ii = verify_wrap(i, size.x, wrap.x, inside);
    int jj = verify_wrap(j, size.y, wrap.y, inside);
    return texelFetch(tex, ivec2(ii, jj), 0) * inside;
}

vec4 verify_uv_texture(sampler2D tex, int k, vec2 st)
{
    ivec2 size = textureSize(tex, 0);
    ivec2 wrap = u_uv_wrap[k];
    vec2 x = st * vec2(size) - 0.5;
    vec2 x0 = floor(x);
    vec2 f = x - x0;
    int i = int(x0.x), j = int(x0.y);
    vec4 bottom = mix(verify_texel(tex, wrap, i, j, size), verify_texel(tex, wrap, i + 1, j, size), f.x);
    vec4 top = mix(verify_texel(tex, wrap, i, j + 1, size), verify_texel(tex, wrap, i + 1, j + 1, size), f.x);
    return mix(bottom, top, f.y) * u_uv_scale[k] + u_uv_bias[k];
}
""".replace("UV_TEXTURES", str(UV_TEXTURES))


def _srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's inverse (IEC 61966-2-1), as an sRGB texture format decodes."""
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def read_uv_texture(path: Path, wrap: tuple[str, str], scale, bias, color_space: str = "auto") -> UvTexture:
    """The image at ``path`` as a :class:`UvTexture` (module notes), bounded before it is read.

    Refused with one :class:`InputError` naming the file: not a regular file, over
    :data:`MAX_UV_TEXTURE_BYTES`, unreadable, a side over :data:`MAX_UV_TEXTURE_SIDE`, non-finite texels, an
    unknown wrap mode or colour space. Grey is repeated to RGB; a missing alpha is 1.
    """
    from ..textures import read_image

    for mode in wrap:
        if mode not in WRAP_MODES + ("useMetadata",):
            raise InputError(f"{path}: wrap mode {mode!r}; UsdUVTexture's are {', '.join(WRAP_MODES)}, useMetadata")
    if color_space not in ("auto", "raw", "sRGB"):
        raise InputError(f"{path}: sourceColorSpace {color_space!r}; UsdUVTexture's are auto, raw, sRGB")
    path = Path(path)
    px, eight_bit = read_image(path, MAX_UV_TEXTURE_BYTES, MAX_UV_TEXTURE_SIDE, "texture",
                               "a UsdUVTexture file is an image")
    channels = px.shape[2]
    if not np.isfinite(px).all():
        raise InputError(f"{path}: non-finite texels")
    rgba = np.ones(px.shape[:2] + (4,))
    if channels < 3:
        rgba[..., :3] = px[..., :1]
        if channels == 2:
            rgba[..., 3] = px[..., 1]
    else:
        rgba[..., :channels] = px
    if color_space == "sRGB" or (color_space == "auto" and eight_bit):
        rgba[..., :3] = _srgb_to_linear(rgba[..., :3])
    modes = tuple("clamp" if m == "useMetadata" else m for m in wrap)
    return UvTexture(np.ascontiguousarray(rgba[::-1], dtype=np.float32), (modes[0], modes[1]),
                     tuple(float(x) for x in scale), tuple(float(x) for x in bias), str(path))  # type: ignore[arg-type]
