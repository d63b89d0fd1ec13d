"""Where a factored material's error under a DomeLight comes from: one Markdown row per asset.

For each asset (a folder or layer written by ``usdbrdf convert``), lit only by a lat-long sky (default the
bundled ``examples/data/sky_sun.exr``) on the verifier's default sphere: two independent Monte Carlo
references of the measurement (their FLIP: the noise), the same Monte Carlo of the *factorization* (its
FLIP against the measurement's: what the fit loses under the dome), the real-time factored pass against the
factorization's Monte Carlo (what the dome table and Storm's maps lose), and the factored and fallback
passes against the measurement's reference.

    .venv/bin/python benchmarks/bench_dome_decompose.py ASSET ... [--size 128] [--rounds 64] [--sky ENV.exr]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def decompose(asset: Path, sky: Path, size: int, rounds: int) -> dict:
    from pxr import UsdShade

    import usdbrdf.usd as uu
    from usdbrdf.verify import compare
    from usdbrdf.verify.dome_reference import shade_dome
    from usdbrdf.verify.reference import PreviewGgx, load_measurement, resolve_source
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.report import exposure_for
    from usdbrdf.verify.scene import dome_from_file, load_scene

    dome = dome_from_file(sky)
    scene = load_scene(asset, dome=dome)
    path = scene.materials[0]
    prim = scene.stage.GetPrimAtPath(path)
    fac = uu.read_material_asset(scene.layer)
    preview = PreviewGgx.from_material(UsdShade.Material(prim))
    brdf = load_measurement(resolve_source(prim)[0], fac.color_space)
    renderer = Renderer(scene, {path: MaterialGpu(fac, preview, None, uu.read_dome_table(scene.layer))}, size)
    try:
        gbuf = renderer.gbuffer()
        factored, fallback = renderer.render("factored"), renderer.render("preview")
    finally:
        renderer.release()
        renderer.ctx.release()
    mask = gbuf.covered

    def mc(evaluate, seed):
        img = np.zeros(factored.shape)
        img[mask] = shade_dome(evaluate, gbuf, mask, dome, scene.camera.eye, preview.alpha, rounds, seed).radiance
        return img

    ref, ref2, fac_mc = mc(brdf.evaluate, 1), mc(brdf.evaluate, 2), mc(fac.evaluate, 3)
    exposure = exposure_for(ref, mask)
    exact = np.zeros(factored.shape)
    exact[mask] = table_exact(uu.read_dome_table(scene.layer), gbuf, mask, dome, scene.camera.eye)

    def flip(a, b):
        return float(compare.flip(a, b, mask, "HDR", exposure)[1])

    return {"noise": flip(ref, ref2), "fit": flip(ref, fac_mc), "shading": flip(fac_mc, factored),
            "exact": flip(fac_mc, exact), "maps": flip(exact, factored),
            "factored": flip(ref, factored), "fallback": flip(ref, fallback)}


def table_exact(table, gbuf, mask, dome, eye) -> np.ndarray:
    """(P, 3): each pixel of ``mask`` shaded as the dome table says — T_d(θ_o) times the cosine lobe and
    Σ_k T_k(θ_o) times prefilter lobe k, read between bins as the shader reads them — but with every kernel
    integrated exactly against the dome (quadrature on the table's sphere grid about the pixel's mirror
    direction, the environment's texels as constant patches, as the Monte Carlo reference reads them): lobe
    k as the fit takes it, the blend of the two prefiltered mips a lookup at r_k reads
    (:func:`usdbrdf.dome.storm_prefilter_kernel`, this environment's chain), each integrated exactly rather
    than read from Storm's maps."""
    from usdbrdf import dome as D
    from usdbrdf.geometry import normalize
    from usdbrdf.verify.dome_gl import prefilter_levels

    p = gbuf.position[mask]
    n = normalize(gbuf.normal[mask])
    v = normalize(np.asarray(eye, dtype=np.float64) - p)
    cos_o = np.clip((n * v).sum(axis=1), 0.0, 1.0)
    x, y = D.slice_frame(n, v)
    t_d, t_k, rough, beta = D.dome_table_shade(table, cos_o)
    to_dome = np.asarray(dome.to_dome, dtype=np.float64)
    scale = np.asarray(dome.radiance, dtype=np.float64)
    out = np.zeros((len(p), 3))
    up = np.array([0.0, 0.0, 1.0])
    height, width = dome.environment.shape
    levels = prefilter_levels(width, height)
    for i in range(len(p)):
        so = math.sqrt(max(0.0, 1.0 - cos_o[i] ** 2))
        mirror = np.array([-so, 0.0, cos_o[i]])
        dirs, w = D._sphere_grid(mirror)
        world = dirs[:, :1] * x[i] + dirs[:, 1:2] * y[i] + dirs[:, 2:3] * n[i]
        radiance = dome.environment.texel_radiance(world @ to_dome.T) * scale  # (M, 3)
        value = t_d[i] * ((w * np.maximum(dirs[:, 2], 0.0) / math.pi) @ radiance)
        for k in range(t_k.shape[0]):
            c = (1.0 - beta[k, i]) * up + beta[k, i] * mirror
            kernel = D.storm_prefilter_kernel(c / np.linalg.norm(c), dirs, [rough[k, i]], w, levels)[0]
            value = value + t_k[k, i] * ((w * kernel) @ radiance)
        out[i] = np.maximum(value, 0.0)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("assets", nargs="+", type=Path)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--rounds", type=int, default=64)
    parser.add_argument("--sky", type=Path, default=REPO / "examples" / "data" / "sky_sun.exr")
    args = parser.parse_args(argv)
    print("| asset | reference noise | factorization vs measurement (MC) | real-time vs factorization (MC) | "
          "table with exact kernels vs factorization (MC) | real-time vs table with exact kernels | factored | fallback |")
    print("|---|---|---|---|---|---|---|---|")
    for asset in args.assets:
        r = decompose(asset, args.sky, args.size, args.rounds)
        print(f"| {asset.name} | {r['noise']:.4f} | {r['fit']:.4f} | {r['shading']:.4f} | {r['exact']:.4f} | "
              f"{r['maps']:.4f} | {r['factored']:.4f} | {r['fallback']:.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
