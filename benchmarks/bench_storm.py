"""Storm against the moderngl verifier: the same asset, stage, camera and light, rendered both ways.

For each asset: a stage in OUT (a 96×48 UV-sphere mesh with vertex normals
bound to the asset's material, a square camera on +z, one normalized
DistantLight), ``usdbrdf verify STAGE --lights stage`` (moderngl, the factored
node on our render context) and ``scripts/storm_render.py STAGE`` in
``.venv-storm`` (Hydra Storm, the asset's inline glslfx). Prints one Markdown
row per asset: HDR-FLIP of Storm against moderngl over the pixels both cover,
the same over the interior (3 pixels in from the silhouette), the median
per-pixel relative difference there, and the mean radiance of each.

    .venv/bin/python benchmarks/bench_storm.py OUT ASSET_DIR_OR_LAYER ...

Needs ``bash scripts/setup.sh --storm``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def probe_stage(asset: Path, out: Path) -> Path:
    """The stage of ``storm_render.py --asset`` with the sphere as a mesh (the same surface for both)."""
    import importlib.util

    from usdbrdf.verify.storm import STORM_SCRIPT

    spec = importlib.util.spec_from_file_location("storm_render", STORM_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.probe_stage(asset, out, mesh=True)


def _read(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    return np.asarray(oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT))[..., :3].astype(np.float64)


def main(argv: list[str]) -> int:
    from scipy import ndimage

    import usdbrdf.usd  # noqa: F401  (registers the schemas before any other USD use)
    from usdbrdf.verify import verify
    from usdbrdf.verify.compare import flip
    from usdbrdf.verify.storm import STORM_SCRIPT

    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    storm_py = REPO / ".venv-storm" / "bin" / "python"
    if not storm_py.is_file():
        print("no .venv-storm: bash scripts/setup.sh --storm", file=sys.stderr)
        return 2
    print("| asset | FLIP Storm vs moderngl | interior | median rel. diff (interior) | mean radiance moderngl / Storm |")
    print("|---|---|---|---|---|")
    for arg in argv[1:]:
        asset = Path(arg)
        if asset.is_dir():
            asset = next(asset.glob("*.usd*"))
        name = asset.stem
        stage = probe_stage(asset, out / f"{name}.usda")
        verify(stage, out_dir=out / f"{name}_verify", size=256, frames=0, table_shape=None)  # the stage's light
        proc = subprocess.run([str(storm_py), str(STORM_SCRIPT), str(stage),
                               str(out / f"{name}_storm.exr"), "--size", "256"], capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"| {name} | Storm failed: {proc.stderr.strip().splitlines()[-1]} | | | |")
            continue
        gl, storm = _read(out / f"{name}_verify" / "factored.exr"), _read(out / f"{name}_storm.exr")
        both = (gl.mean(-1) > 0) & (storm.mean(-1) > 0)
        err, mean_flip = flip(gl, storm, both)
        inner = ndimage.binary_erosion(both, iterations=3)
        rel = np.median(np.abs(gl[inner] - storm[inner]) / np.maximum(np.abs(gl[inner]), 1e-6))
        print(f"| {name} | {mean_flip:.3f} | {err[inner].mean():.3f} | {rel:.4f} | "
              f"{gl[both].mean():.4f} / {storm[both].mean():.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
