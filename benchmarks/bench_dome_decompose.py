"""Where a factored material's error under a DomeLight comes from: one Markdown row per asset.

For each asset (a folder or layer written by ``usdbrdf convert``), lit only by a lat-long sky (default the
bundled ``examples/data/sky_sun.exr``) on the verifier's default sphere: two independent Monte Carlo
references of the measurement (their FLIP: the noise), the same Monte Carlo of the *factorization* (its
FLIP against the measurement's: what the fit loses under the dome), the real-time factored pass against the
factorization's Monte Carlo (what the dome table and Storm's maps lose), and the factored and fallback
passes against the measurement's reference. For scale, the fallback's real-time pass against the same Monte
Carlo of the fallback's own BRDF (:meth:`usdbrdf.verify.reference.PreviewGgx.evaluate`): what Storm's split sum
on its own maps loses for a material Storm itself defines. ``--fallback-table`` prints a second table: a dome
table fitted to the fallback's own GGX (:func:`usdbrdf.dome.fit_dome_table` on
:meth:`~usdbrdf.verify.reference.PreviewGgx.evaluate`) and drawn by the factored pass, against that BRDF's Monte
Carlo, in real time and with exact kernels — the table's method on a BRDF Storm's maps are built for.

    .venv/bin/python benchmarks/bench_dome_decompose.py ASSET ... [--size 128] [--rounds 64] [--sky ENV.exr]
        [--fallback-table]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _render(asset: Path, sky: Path, size: int, fallback_table: bool = False) -> dict:
    """``asset`` on the verifier's sphere lit only by ``sky``: its scene, dome, factorization, fallback, the dome
    table drawn (the asset's, or with ``fallback_table`` one fitted to the fallback's GGX), the G-buffer and the
    real-time factored and fallback images."""
    from pxr import UsdShade

    import usdbrdf.usd as uu
    from usdbrdf.dome import fit_dome_table
    from usdbrdf.verify.reference import PreviewGgx
    from usdbrdf.verify.render import MaterialGpu, Renderer
    from usdbrdf.verify.scene import dome_from_file, load_scene

    dome = dome_from_file(sky)
    scene = load_scene(asset, dome=dome)
    path = scene.materials[0]
    fac = uu.read_material_asset(scene.layer)
    preview = PreviewGgx.from_material(UsdShade.Material(scene.stage.GetPrimAtPath(path)))
    table = fit_dome_table(preview.evaluate, 3) if fallback_table else uu.read_dome_table(scene.layer)
    renderer = Renderer(scene, {path: MaterialGpu(fac, preview, None, table)}, size)
    try:
        gbuf = renderer.gbuffer()
        factored, fallback = renderer.render("factored"), renderer.render("preview")
    finally:
        renderer.release()
        renderer.ctx.release()
    return {"scene": scene, "dome": dome, "fac": fac, "preview": preview, "table": table, "gbuf": gbuf,
            "factored": factored, "fallback": fallback}


def _monte_carlo(r: dict, evaluate, rounds: int, seed: int) -> np.ndarray:
    """The dome reference of ``evaluate`` (:func:`usdbrdf.verify.dome_reference.shade_dome`) on ``r``'s pixels."""
    from usdbrdf.verify.dome_reference import shade_dome

    mask = r["gbuf"].covered
    img = np.zeros(r["factored"].shape)
    img[mask] = shade_dome(evaluate, r["gbuf"], mask, r["dome"], r["scene"].camera.eye, r["preview"].alpha, rounds,
                           seed).radiance
    return img


def _table_exact(r: dict) -> np.ndarray:
    """:func:`table_exact` of ``r``'s table on its pixels, as an image."""
    mask = r["gbuf"].covered
    img = np.zeros(r["factored"].shape)
    img[mask] = table_exact(r["table"], r["gbuf"], mask, r["dome"], r["scene"].camera.eye)
    return img


def _flip(r: dict, exposure: float):
    """HDR-FLIP on ``r``'s object pixels at ``exposure``."""
    from usdbrdf.verify import compare

    return lambda a, b: float(compare.flip(a, b, r["gbuf"].covered, "HDR", exposure)[1])


def decompose(asset: Path, sky: Path, size: int, rounds: int) -> dict:
    from usdbrdf.verify.reference import load_measurement, resolve_source
    from usdbrdf.verify.report import exposure_for

    r = _render(asset, sky, size)
    prim = r["scene"].stage.GetPrimAtPath(r["scene"].materials[0])
    brdf = load_measurement(resolve_source(prim)[0], r["fac"].color_space)
    ref, ref2 = _monte_carlo(r, brdf.evaluate, rounds, 1), _monte_carlo(r, brdf.evaluate, rounds, 2)
    fac_mc, preview_mc = _monte_carlo(r, r["fac"].evaluate, rounds, 3), _monte_carlo(r, r["preview"].evaluate, rounds, 4)
    exact = _table_exact(r)
    flip = _flip(r, exposure_for(ref, r["gbuf"].covered))
    factored, fallback = r["factored"], r["fallback"]
    return {"noise": flip(ref, ref2), "fit": flip(ref, fac_mc), "shading": flip(fac_mc, factored),
            "exact": flip(fac_mc, exact), "maps": flip(exact, factored),
            "factored": flip(ref, factored), "fallback": flip(ref, fallback),
            "fallback_self": flip(preview_mc, fallback)}


def fallback_table(asset: Path, sky: Path, size: int, rounds: int) -> dict:
    """The dome table fitted to ``asset``'s fallback GGX, drawn in real time (the factored pass, whose dome shading
    reads only the table) and with exact kernels, each against the Monte Carlo of that GGX; and Storm's split
    sum (the fallback pass) against the same."""
    from usdbrdf.verify.report import exposure_for

    r = _render(asset, sky, size, fallback_table=True)
    truth = _monte_carlo(r, r["preview"].evaluate, rounds, 4)
    exact = _table_exact(r)
    flip = _flip(r, exposure_for(truth, r["gbuf"].covered))
    return {"alpha": r["preview"].alpha, "realtime": flip(truth, r["factored"]), "exact": flip(truth, exact),
            "maps": flip(exact, r["factored"]), "split_sum": flip(truth, r["fallback"])}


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
    parser.add_argument("--fallback-table", action="store_true",
                        help="also the table's method on each asset's fallback GGX (a second table)")
    args = parser.parse_args(argv)
    tables = [(decompose, ["reference noise", "factorization vs measurement (MC)", "real-time vs factorization (MC)",
                           "table with exact kernels vs factorization (MC)", "real-time vs table with exact kernels",
                           "factored", "fallback", "fallback real-time vs its own BRDF (MC)"],
               ["noise", "fit", "shading", "exact", "maps", "factored", "fallback", "fallback_self"])]
    if args.fallback_table:
        tables.append((fallback_table, ["fallback α", "its table, real-time vs its MC",
                                        "its table, exact kernels vs its MC", "real-time vs exact kernels",
                                        "Storm's split sum vs its MC"],
                       ["alpha", "realtime", "exact", "maps", "split_sum"]))
    for i, (measure, heads, keys) in enumerate(tables):
        if i:
            print()
        print("| asset | " + " | ".join(heads) + " |")
        print("|---" * (len(heads) + 1) + "|")
        for asset in args.assets:
            r = measure(asset, args.sky, args.size, args.rounds)
            print(f"| {asset.name} | " + " | ".join(f"{r[k]:.4f}" for k in keys) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
