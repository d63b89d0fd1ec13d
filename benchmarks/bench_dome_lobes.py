"""One prefiltered lobe of Storm's dome maps against the GGX kernel the dome table is fitted to.

For each roughness r, a dome table of a single lobe (T_d = 0, T_1 = 1, centre the mirror direction) is drawn
by the factored pass on the verifier's sphere, lit only by a lat-long sky (default the bundled
``examples/data/sky_sun.exr``): each pixel is one lookup of Storm's prefiltered chain at lod r (levels − 1), as
the verifier builds it (:func:`usdbrdf.verify.dome_gl.build_dome_maps`). Against it, per pixel and at the
lookup's own direction (no map texels):

* the kernel the table's fit assumes (:func:`usdbrdf.dome.storm_prefilter_kernel`: the blend of two mips, each a
  GGX lobe D(normalize(c + l)) (c · l)₊), integrated by quadrature against the sky's bilinear radiance;
* Storm's prefilter estimator itself on the CPU — 1,024 Hammersley GGX samples about the direction weighted by
  n · l, each read from the source's box-filtered mip chain at the lod its pdf asks for (the formula
  :mod:`usdbrdf.verify.dome_gl` documents) — and the same samples read at lod 0.

Printed: HDR-FLIP of the real-time image against each (object pixels), and each image's brightest pixel. Where
the real-time lookup agrees with the emulated estimator but not with the GGX kernel, what a lookup holds is
set by the estimator's per-sample lod, not by the map's texels.

    .venv/bin/python benchmarks/bench_dome_lobes.py ASSET [--size 64] [--roughness 0.08,0.16,0.24,0.32,0.44]
        [--sky ENV.exr]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

#: Storm's prefilter sample count (hdSt domeLight.glslfx), as usdbrdf.verify.dome_gl uses it.
STORM_SAMPLES = 1024


def box_mips(environment):
    """The source's mip chain as Storm's GL driver builds it: 2 × 2 box averages, as :class:`Environment` s."""
    from usdbrdf.dome import Environment

    levels = [environment.texels]
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1:
        a = levels[-1]
        if a.shape[0] > 1:
            a = 0.5 * (a[0::2] + a[1::2])
        if a.shape[1] > 1:
            a = 0.5 * (a[:, 0::2] + a[:, 1::2])
        levels.append(a)
    return [Environment(t) for t in levels]


def read_lod(mips, d, lod) -> np.ndarray:
    """Trilinear radiance of the chain ``mips`` towards dome-frame directions ``d`` (P, 3) at ``lod`` (P,)."""
    lod = np.clip(lod, 0.0, len(mips) - 1)
    lo = np.minimum(np.floor(lod).astype(np.int64), len(mips) - 1)
    f = (lod - lo)[:, None]
    out = np.zeros(d.shape)
    for m in np.unique(lo):
        s = lo == m
        hi = min(m + 1, len(mips) - 1)
        out[s] = mips[m].radiance(d[s]) * (1.0 - f[s]) + mips[hi].radiance(d[s]) * f[s]
    return out


def storm_estimator(centres, roughness: float, mips, width: int, storm_lod: bool = True) -> np.ndarray:
    """Storm's GGX prefilter of the chain ``mips`` (source ``width`` texels wide) about dome-frame ``centres``
    (P, 3) at ``roughness``: n = v = the centre, Hammersley half vectors, l weighted by n · l, each read at
    max(0.5 log2(ω_s / ω_p) + 1, 0) (ω_s = 1 / (N pdf), ω_p = 4π / (6 W²)) or, without ``storm_lod``, at 0."""
    from usdbrdf.geometry import normalize

    c = normalize(np.asarray(centres, dtype=np.float64))
    a2 = roughness**4
    up = np.where(np.abs(c[:, 2:3]) < 0.999, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    tx = normalize(np.cross(up, c))
    ty = np.cross(c, tx)
    total, weight = np.zeros(c.shape), np.zeros((len(c), 1))
    for i in range(STORM_SAMPLES):
        x1 = int(f"{i:032b}"[::-1], 2) * 2.3283064365386963e-10
        phi = 2.0 * math.pi * i / STORM_SAMPLES
        cos_t = min(1.0, math.sqrt((1.0 - x1) / (1.0 + (a2 - 1.0) * x1)))
        sin_t = math.sqrt(1.0 - cos_t * cos_t)
        h = normalize(tx * sin_t * math.cos(phi) + ty * sin_t * math.sin(phi) + c * cos_t)
        ch = (h * c).sum(axis=1, keepdims=True)
        light = 2.0 * ch * h - c
        nl = np.clip((light * c).sum(axis=1, keepdims=True), 0.0, 1.0)
        if storm_lod and roughness > 0.0:
            pdf = a2 / (math.pi * (ch * ch * (a2 - 1.0) + 1.0) ** 2) / 4.0 + 1e-4
            lod = np.maximum(0.5 * np.log2(1.0 / (STORM_SAMPLES * pdf) / (4.0 * math.pi / (6.0 * width**2))) + 1.0,
                             0.0)[:, 0]
        else:
            lod = np.zeros(len(c))
        total += read_lod(mips, light, lod) * nl
        weight += nl
    return total / np.maximum(weight, 1e-12)


def lobe(asset: Path, sky: Path, size: int, roughness: float) -> dict:
    """One lobe's images (module docstring) and their FLIPs."""
    from pxr import UsdShade

    import usdbrdf.usd as uu
    from usdbrdf import dome as D
    from usdbrdf.geometry import normalize
    from usdbrdf.verify.dome_gl import prefilter_levels
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.report import exposure_for
    from usdbrdf.verify.scene import dome_from_file, load_scene

    from bench_dome_decompose import _flip

    dome = dome_from_file(sky)
    scene = load_scene(asset, dome=dome)
    path = scene.materials[0]
    fac = uu.read_material_asset(scene.layer)
    preview = PreviewGgx.from_material(UsdShade.Material(scene.stage.GetPrimAtPath(path)))
    table = np.zeros((3, D.DOME_TABLE_BINS, 3))
    table[1], table[2] = 1.0, (roughness, 1.0, 0.0)
    renderer = Renderer(scene, {path: MaterialGpu(fac, preview, None, table)}, size)
    try:
        gbuf, realtime = renderer.gbuffer(), renderer.render("factored")
    finally:
        renderer.release()
        renderer.ctx.release()
    mask = gbuf.covered
    n = normalize(gbuf.normal[mask])
    v = normalize(np.asarray(scene.camera.eye, dtype=np.float64) - gbuf.position[mask])
    mirror = 2.0 * (n * v).sum(axis=1, keepdims=True) * n - v
    centres = normalize(mirror) @ np.asarray(dome.to_dome, dtype=np.float64).T
    height, width = dome.environment.shape
    levels = prefilter_levels(width, height)
    lod = roughness * (levels - 1)
    m0 = min(int(lod), levels - 2)
    blend = ((m0, 1.0 - (lod - m0)), (m0 + 1, lod - m0))
    mips = box_mips(dome.environment)
    ggx = np.zeros((len(centres), 3))
    for i, c in enumerate(centres):
        dirs, w = D._sphere_grid(c, 160, 160)
        ggx[i] = (w * D.storm_prefilter_kernel(c, dirs, [roughness], w, levels)[0]) @ dome.environment.radiance(dirs)
    estimated = {}
    for name, storm_lod in (("storm", True), ("no_lod", False)):
        acc = np.zeros((len(centres), 3))
        for m, t in blend:
            acc += t * (read_lod(mips, centres, np.zeros(len(centres))) if m == 0
                        else storm_estimator(centres, m / (levels - 1), mips, width, storm_lod))
        estimated[name] = acc
    scale = np.asarray(dome.radiance, dtype=np.float64)
    images = {"realtime": realtime}
    for name, values in (("ggx", ggx), *estimated.items()):
        img = np.zeros(realtime.shape)
        img[mask] = values * scale
        images[name] = img
    flip = _flip({"gbuf": gbuf}, exposure_for(images["ggx"], mask))
    return {"vs_ggx": flip(images["ggx"], realtime), "vs_storm": flip(images["storm"], realtime),
            "no_lod_vs_ggx": flip(images["ggx"], images["no_lod"]), "storm_vs_ggx": flip(images["ggx"], images["storm"]),
            "peaks": {k: float(img[mask].max()) for k, img in images.items()}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("asset", type=Path)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--roughness", default="0.08,0.16,0.24,0.32,0.44")
    parser.add_argument("--sky", type=Path, default=REPO / "examples" / "data" / "sky_sun.exr")
    args = parser.parse_args(argv)
    print(f"{args.asset.name}, {args.sky.name}, {args.size}²: one lobe at the mirror direction, HDR-FLIP")
    print("| roughness | real time vs GGX kernel | real time vs Storm's estimator (CPU) | estimator vs GGX kernel "
          "| estimator at lod 0 vs GGX kernel | brightest: real time / GGX / estimator |")
    print("|---|---|---|---|---|---|")
    for r in (float(x) for x in args.roughness.split(",")):
        out = lobe(args.asset, args.sky, args.size, r)
        p = out["peaks"]
        print(f"| {r:g} | {out['vs_ggx']:.3f} | {out['vs_storm']:.3f} | {out['storm_vs_ggx']:.3f} | "
              f"{out['no_lod_vs_ggx']:.3f} | {p['realtime']:.1f} / {p['ggx']:.1f} / {p['storm']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
