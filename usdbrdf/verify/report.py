"""Verification outputs: EXR and tone-mapped PNG images, FLIP error maps, a contact sheet, report.json.

Images arrive top row first (image-file order, see :mod:`usdbrdf.verify.render`)
and are written as they are. Every PNG of one scene uses one exposure, taken
from the reference, so brightness differences between images are real.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from ..jsonable import report_json
from .compare import tone_map

__all__ = ["read_exr", "write_exr", "write_png", "exposure_for", "error_map_rgb", "contact_sheet", "write_report"]


def _readable(path: Path) -> Path:
    """Give a finished output the mode a plain file would get (temporary files are created private)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)
    return Path(path)


def read_exr(path: Path) -> np.ndarray:
    """(H, W, 3) float64 linear RGB of an image file (the first three channels) through OpenImageIO."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    if buf.has_error or buf.nchannels < 3:
        raise InputError(f"{path}: cannot read an RGB image ({buf.geterror() or f'{buf.nchannels} channels'})")
    return np.asarray(buf.get_pixels(oiio.FLOAT))[..., :3].astype(np.float64)


def write_exr(path: Path, img: np.ndarray) -> Path:
    """Linear float image (H, W, C) as a float EXR through OpenImageIO (atomically)."""
    import OpenImageIO as oiio

    img = np.ascontiguousarray(img, dtype=np.float32)
    h, w, c = img.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    spec.attribute("compression", "zip")
    with atomic_path(Path(path)) as tmp:
        out = oiio.ImageOutput.create(str(path))
        if out is None or not out.open(str(tmp), spec):
            raise InputError(f"{path}: cannot write EXR ({oiio.geterror()})")
        ok = out.write_image(img)
        out.close()
        if not ok:
            raise InputError(f"{path}: cannot write EXR ({oiio.geterror()})")
    return _readable(path)


def write_png(path: Path, rgb01: np.ndarray) -> Path:
    """An image with values in [0, 1] (already display-encoded) as an 8-bit PNG through OpenImageIO."""
    import OpenImageIO as oiio

    data = np.ascontiguousarray(np.clip(np.rint(np.asarray(rgb01) * 255.0), 0, 255).astype(np.uint8))
    if data.ndim == 2:
        data = data[..., None]
    h, w, c = data.shape
    spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    with atomic_path(Path(path)) as tmp:
        out = oiio.ImageOutput.create(str(path))
        if out is None or not out.open(str(tmp), spec):
            raise InputError(f"{path}: cannot write PNG ({oiio.geterror()})")
        out.write_image(data)
        out.close()
    return _readable(path)


def exposure_for(reference: np.ndarray, mask: np.ndarray, percentile: float = 99.0) -> float:
    """Exposure that maps the ``percentile`` of the reference's covered luminance to 0.8 (before sRGB encoding)."""
    lum = reference[mask] @ np.array([0.2126, 0.7152, 0.0722]) if mask.any() else np.zeros(1)
    top = float(np.percentile(lum, percentile)) if lum.size else 0.0
    return 0.8 / top if top > 0 and math.isfinite(top) else 1.0


def error_map_rgb(err: np.ndarray) -> np.ndarray:
    """A FLIP error map (H, W) in [0, 1] as magma colours (H, W, 3), as FLIP's own tools show it."""
    from matplotlib import colormaps

    return colormaps["magma"](np.clip(err, 0.0, 1.0))[..., :3]


def contact_sheet(path: Path, panels: list[tuple[str, np.ndarray | None]], title: str,
                  columns: int | None = None) -> Path:
    """Panels (caption, display image (H, W, 3) in [0, 1], or None for an empty cell) side by side in one PNG,
    with a title line."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    columns = columns or len(panels)
    rows = int(math.ceil(len(panels) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(3.0 * columns, 3.3 * rows + 0.5), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (caption, img) in zip(axes.ravel(), panels):
        if img is None:
            continue
        ax.imshow(np.clip(img, 0.0, 1.0), interpolation="nearest")
        ax.set_title(caption, fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return _readable(path)


def write_report(path: Path, report: dict) -> Path:
    """report.json (atomically); non-finite floats become null / "inf"."""
    with atomic_path(Path(path)) as tmp:
        Path(tmp).write_text(report_json(report), encoding="utf-8")
    return _readable(path)
