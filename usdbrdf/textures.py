"""Factor maps to and from EXR textures through OpenImageIO.

A factor map in memory is an (R, R, C) float array indexed [j, i]: row j runs
along the texture coordinate t, column i along s, with row 0 at t = 0 (see
usdbrdf.geometry). USD puts texture coordinate (0, 0) at the lower-left of an
image while OpenImageIO stores the top row first, so the rows are flipped on
write and on read, here and nowhere else (:func:`to_image_rows`).

Files are RGB(A) EXR, half float by default, colour space "raw" (the texels
are data, not colour), tiled and mipmapped by OpenImageIO's make_texture with
clamp wrap modes, and carry the factorization's metadata in their header
(``usdbrdf:*`` attributes). Writing is deterministic (fixed DateTime) and
atomic. Non-finite values and values beyond half-float range are refused:
the caller keeps texels in range with a per-channel scale
(:func:`half_range_scale`), never by silent clamping.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import InputError, UsdBrdfError

__all__ = [
    "HALF_MAX",
    "HALF_MIN_SUBNORMAL",
    "to_image_rows",
    "half_range_scale",
    "scale_problem",
    "SCALE_MAX",
    "write_factor_texture",
    "read_factor_texture",
    "MAX_TEXTURE_BYTES",
    "TextureError",
    "open_image",
    "DOME_TABLE_FORMAT",
]

HALF_MAX = 65504.0
HALF_MIN_SUBNORMAL = 2.0**-24
#: Largest texel value written after scaling: leaves headroom below HALF_MAX
#: for the GPU's bilinear blends and mip averages.
HALF_TARGET_MAX = 2.0**14
_FIXED_DATETIME = "2000:01:01 00:00:00"


class TextureError(UsdBrdfError):
    """A texture cannot be written or read as a factor map."""


def to_image_rows(texels: np.ndarray) -> np.ndarray:
    """Flip between factor-map rows (row 0 at t = 0) and image rows (top row first); its own inverse."""
    return np.ascontiguousarray(texels[::-1])


#: Largest colour scale of an asset: with every stored texel at most HALF_TARGET_MAX and at most six terms, the
#: shader's float product scale × texels stays below float's 3.4e38 (1e13 × 16384⁶ ≈ 2e38).
SCALE_MAX = 1e13


def scale_problem(values) -> str | None:
    """What is wrong with an asset's colour scale (``usdbrdf:scale``, ``inputs:add<a>Scale``), or None: each
    value finite, >= 0 and at most :data:`SCALE_MAX`. A fit whose scale leaves that range has diverged where its
    data is silent (the reports' 1e14 and 1e61); the one check the writer, ``validate`` and the readers share."""
    v = [float(x) for x in values]
    if not v:
        return "no values"
    if not all(math.isfinite(x) and x >= 0 for x in v):
        return f"must be finite and >= 0, got {_fmt(v)}"
    if max(v) > SCALE_MAX:
        return f"{_fmt(v)} beyond {SCALE_MAX:g} (the shader's product would overflow float): the fit diverged"
    return None


def _fmt(values) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in values) + "]"


def half_range_scale(texels: np.ndarray) -> np.ndarray:
    """Per-channel divisor that brings positive texels into half-float range.

    Chooses s_c so that texels / s_c has its maximum at most HALF_TARGET_MAX
    and, where the channel's range allows, its geometric mean of max and min
    at 1 (centring the log range, where half float is most precise). Returns
    (C,) positive scales; 1 for an all-zero channel.
    """
    t = np.asarray(texels, dtype=np.float64)
    c = t.shape[-1]
    flat = t.reshape(-1, c)
    out = np.ones(c)
    for k in range(c):
        v = flat[:, k]
        pos = v[v > 0]
        if pos.size == 0:
            continue
        hi, lo = float(pos.max()), float(pos.min())
        s = np.sqrt(hi * lo)
        s = max(s, hi / HALF_TARGET_MAX)
        out[k] = s
    return out


def write_factor_texture(
    path: str | Path,
    texels: np.ndarray,
    metadata: dict | None = None,
    dtype: str = "half",
    mipmap: bool = True,
    tile: int = 64,
    square: bool = True,
) -> Path:
    """Write an (R, R, C) factor map as an EXR texture (C = 1, 3 or 4).

    ``metadata`` is stored as JSON in the ``usdbrdf:metadata`` header attribute,
    plus ``usdbrdf:<key>`` string attributes for its top-level scalar entries.
    ``square=False`` writes an (H, W, C) table (the dome table, :mod:`usdbrdf.dome`) the same way.
    """
    import OpenImageIO as oiio

    path = Path(path)
    t = np.asarray(texels, dtype=np.float64)
    if t.ndim != 3 or (square and t.shape[0] != t.shape[1]) or t.shape[2] not in (1, 3, 4):
        raise InputError(f"{path}: factor map must be ({'R, R' if square else 'H, W'}, 1|3|4), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise TextureError(f"{path}: refusing to write {int((~np.isfinite(t)).sum())} non-finite texels")
    fmt = {"half": oiio.HALF, "float": oiio.FLOAT}.get(dtype)
    if fmt is None:
        raise InputError(f"texture dtype must be 'half' or 'float', got {dtype!r}")
    if dtype == "half" and np.abs(t).max(initial=0.0) > HALF_MAX:
        raise TextureError(
            f"{path}: texel magnitude {np.abs(t).max():.6g} exceeds half-float range ({HALF_MAX}); "
            "rescale with half_range_scale() first"
        )
    r, width, c = t.shape
    spec = oiio.ImageSpec(width, r, c, oiio.FLOAT)
    spec.attribute("oiio:ColorSpace", "raw")
    meta = dict(metadata or {})
    spec.attribute("usdbrdf:metadata", json.dumps(meta, sort_keys=True))
    for key, value in meta.items():
        if isinstance(value, (str, int, float, bool)):
            spec.attribute(f"usdbrdf:{key}", str(value))
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(), to_image_rows(t).astype(np.float32))

    config = oiio.ImageSpec(width, r, c, fmt)
    config.tile_width = config.tile_height = min(tile, r, width)
    config.attribute("oiio:ColorSpace", "raw")
    config.attribute("DateTime", _FIXED_DATETIME)
    config.attribute("wrapmodes", "clamp,clamp")
    config.attribute("compression", "zip")
    config.attribute("maketx:filtername", "box")
    config.attribute("maketx:fixnan", "none")
    with atomic_path(path) as tmp:  # the temporary name keeps the .exr suffix OpenImageIO needs
        if mipmap:
            ok = oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, buf, str(tmp), config)
        else:
            out = oiio.ImageBuf(spec)
            out.copy(buf, fmt)
            out.specmod().attribute("DateTime", _FIXED_DATETIME)
            out.set_write_tiles(config.tile_width, config.tile_height)
            ok = out.write(str(tmp))
        if not ok:
            raise TextureError(f"{path}: OpenImageIO could not write the texture: {oiio.geterror()}")
    return path


def open_image(path: Path, max_bytes: int, what: str, expected: str, error: type[Exception] = InputError):
    """An open OpenImageIO ``ImageInput`` of ``path``, after the checks every image this package reads makes
    first: a regular file (``expected`` says what it should be), at most ``max_bytes``, readable; each refusal
    one ``error`` naming the file (``what``: "texture", "environment"). The caller closes it."""
    import stat

    import OpenImageIO as oiio

    try:
        st = path.stat()
    except OSError as exc:
        raise error(f"{path}: cannot open {what} ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: not a regular file; {expected}")
    if st.st_size > max_bytes:
        raise error(f"{path}: {st.st_size:,} bytes, larger than any {what} may be (at most {max_bytes:,})")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise error(f"{path}: cannot open {what}: {' '.join(oiio.geterror().split())}")
    return inp


def read_image(path: Path, max_bytes: int, max_side: int, what: str, expected: str,
               max_channels: int = 4) -> tuple[np.ndarray, bool]:
    """The pixels of an image file any reader of this package takes (an environment, a UsdUVTexture), bounded
    before they are read: (H, W, C) float64, row 0 the image's top, at most ``max_channels`` channels, and
    whether the file stores 8 bits a channel. Refused with one :class:`InputError` naming the file: what
    :func:`open_image` refuses, a side outside [1, ``max_side``], no channels, pixels that do not read."""
    inp = open_image(path, max_bytes, what, expected)
    try:
        spec = inp.spec()
        if not (1 <= spec.width <= max_side and 1 <= spec.height <= max_side):
            raise InputError(f"{path}: {spec.width}×{spec.height} texels; the {what}'s sides must be in "
                             f"[1, {max_side}]")
        if spec.nchannels < 1:
            raise InputError(f"{path}: no channels")
        channels = min(spec.nchannels, max_channels)
        pixels = inp.read_image(0, 0, 0, channels, "float")
        if pixels is None:
            raise InputError(f"{path}: cannot read pixels: {' '.join(inp.geterror().split())}")
        eight_bit = spec.format.size() == 1
    finally:
        inp.close()
    return np.asarray(pixels, dtype=np.float64).reshape(spec.height, spec.width, channels), eight_bit


#: Largest factor texture file read (bytes): a 1024² RGBA float map with its MIP chain is about 22 MB.
MAX_TEXTURE_BYTES = 256 << 20


#: ``format`` of a dome table's metadata (:mod:`usdbrdf.dome`): the reader accepts it H × W.
DOME_TABLE_FORMAT = "usdbrdf.dome-table"


def _metadata_format(raw) -> str | None:
    """The ``format`` of a texture's ``usdbrdf:metadata`` JSON, or None where it has none or is not JSON (the
    reader reports bad metadata itself, after its shape checks)."""
    try:
        meta = json.loads(raw) if isinstance(raw, str) and raw else {}
    except json.JSONDecodeError:
        return None
    return meta.get("format") if isinstance(meta, dict) else None


def read_factor_texture(path: str | Path, square: bool = True) -> tuple[np.ndarray, dict]:
    """Read the top MIP level of a factor texture: (R, R, C) float64 texels and its metadata
    (``square=False``, or a dome table by its metadata: an (H, W, C) table, each side in [1, ``MAX_RESOLUTION``]).

    Refused with :class:`TextureError` naming the file: not a regular file,
    larger than :data:`MAX_TEXTURE_BYTES`, unreadable, not OpenEXR, not square, not 1, 3 or
    4 channels, larger than ``MAX_RESOLUTION`` texels per side, non-finite or
    negative texels (factors are positive; a dome table's lobe weights are signed), or metadata that is not JSON.
    """
    from .factor.layouts import MAX_RESOLUTION

    path = Path(path)
    inp = open_image(path, MAX_TEXTURE_BYTES, "texture", "a factor texture is an EXR file", TextureError)
    try:
        if inp.format_name() != "openexr":  # OpenImageIO reads by content: a PNG named .exr would pass as one
            raise TextureError(f"{path}: a {inp.format_name()} image, not OpenEXR; factor textures are EXR (half or "
                               "float)")
        spec = inp.spec()
        raw = spec.getattribute("usdbrdf:metadata")
        signed = _metadata_format(raw) == DOME_TABLE_FORMAT  # the dome table's lobe weights are signed
        if square and signed:
            square = False  # the dome table (usdbrdf.dome) is the one texture of an asset that is not square
        if square and (spec.width != spec.height or spec.nchannels not in (1, 3, 4)
                       or not 2 <= spec.width <= MAX_RESOLUTION):
            raise TextureError(f"{path}: a factor texture is R×R with 1, 3 or 4 channels, R in [2, {MAX_RESOLUTION}];"
                               f" got {spec.width}×{spec.height} with {spec.nchannels}")
        if not square and (spec.nchannels not in (1, 3, 4) or not 1 <= spec.width <= MAX_RESOLUTION
                           or not 1 <= spec.height <= MAX_RESOLUTION):
            raise TextureError(f"{path}: a table texture is H×W with 1, 3 or 4 channels, sides in "
                               f"[1, {MAX_RESOLUTION}]; got {spec.width}×{spec.height} with {spec.nchannels}")
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None:
            raise TextureError(f"{path}: cannot read pixels: {' '.join(inp.geterror().split())}")
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float64).reshape(spec.height, spec.width, spec.nchannels)
    bad = ~np.isfinite(pixels) | ((pixels < 0) & (not signed))
    if bad.any():
        raise TextureError(f"{path}: {int(bad.sum())} texels are non-finite or negative; factors are positive"
                           if not signed else f"{path}: {int(bad.sum())} texels are non-finite")
    try:
        meta = json.loads(raw) if raw else {}
    except json.JSONDecodeError as exc:
        raise TextureError(f"{path}: usdbrdf:metadata is not JSON ({exc.msg} at character {exc.pos})") from None
    if not isinstance(meta, dict):
        raise TextureError(f"{path}: usdbrdf:metadata must be a JSON object")
    return to_image_rows(pixels), meta
