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

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def probe_stage(asset: Path, out: Path) -> Path:
    """``out``: the sphere mesh bound to ``asset``'s material, a camera and one distant light (see the docstring)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade, Vt

    stage = Usd.Stage.CreateNew(str(out))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    nu, nv = 96, 48
    th, ph = np.meshgrid(np.pi * np.arange(nv + 1) / nv, 2 * np.pi * np.arange(nu + 1) / nu, indexing="ij")
    pts = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    a = (np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None, :]).reshape(-1)
    quads = np.stack([a, a + 1, a + nu + 2, a + nu + 1], -1).reshape(-1)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Ball")
    vec = Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pts])
    mesh.CreatePointsAttr(vec)
    mesh.CreateNormalsAttr(vec)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateFaceVertexCountsAttr([4] * (nu * nv))
    mesh.CreateFaceVertexIndicesAttr([int(i) for i in quads])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    src = Usd.Stage.Open(str(asset))
    material = next(p for p in Usd.PrimRange(src.GetDefaultPrim()) if p.IsA(UsdShade.Material))
    look = stage.DefinePrim("/World/Look")
    look.GetReferences().AddReference(Path(os.path.relpath(asset.resolve(), out.resolve().parent)).as_posix(),
                                      material.GetPath())
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(UsdShade.Material(look))
    camera = UsdGeom.Camera.Define(stage, "/World/Camera")
    camera.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 4.0))
    camera.CreateFocalLengthAttr(35.0)
    camera.CreateHorizontalApertureAttr(20.955)
    camera.CreateVerticalApertureAttr(20.955)
    light = UsdLux.DistantLight.Define(stage, "/World/Key")
    light.CreateIntensityAttr(3.0)
    light.CreateNormalizeAttr(True)
    light.AddRotateXYZOp().Set(Gf.Vec3f(-30.0, 30.0, 0.0))
    stage.GetRootLayer().Save()
    return out


def _read(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    return np.asarray(oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT))[..., :3].astype(np.float64)


def main(argv: list[str]) -> int:
    from scipy import ndimage

    from usdbrdf.verify import verify
    from usdbrdf.verify.compare import flip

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
        proc = subprocess.run([str(storm_py), str(REPO / "scripts" / "storm_render.py"), str(stage),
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
