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
  :mod:`usdbrdf.verify.dome_gl` documents) — with Storm's lod rule, with the lat-long texel's own solid angle
  in it, and at lod 0 (:data:`LOD_RULES`).

Printed: HDR-FLIP of the real-time image against each (object pixels), and each image's brightest pixel. Where
the real-time lookup agrees with the emulated estimator but not with the GGX kernel, what a lookup holds is
set by the estimator's per-sample lod, not by the map's texels. A second table draws each asset under
Storm's maps and under maps prefiltered with the lat-long lod (:func:`latlong_prefilter`), against the
measurement's dome reference: what Storm's lod rule costs the factored look and the fallback.

    .venv/bin/python benchmarks/bench_dome_lobes.py ASSET... [--size 64] [--roughness 0.08,0.16,0.24,0.32,0.44]
        [--sky ENV.exr] [--maps-size 128] [--rounds 64]
"""

from __future__ import annotations

import argparse
import math
import sys
from contextlib import contextmanager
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


#: The lod rules of :func:`storm_estimator`: Storm's (ω_p = 4π / 6W², a cube map's texel, and pdf + 1e-4), the
#: lat-long texel's own solid angle at the sample's direction (ω_p = (2π / W)(π / H) sin θ, no floor), and none.
LOD_RULES = ("storm", "latlong", "none")


def storm_estimator(centres, roughness: float, mips, width: int, lod_rule: str = "storm") -> np.ndarray:
    """Storm's GGX prefilter of the chain ``mips`` (source ``width`` × width / 2 texels) about dome-frame
    ``centres`` (P, 3) at ``roughness``: n = v = the centre, Hammersley half vectors, l weighted by n · l, each read
    at max(0.5 log2(ω_s / ω_p) + 1, 0) (ω_s = 1 / (N pdf), ω_p by ``lod_rule``, :data:`LOD_RULES`) or, with
    ``"none"``, at 0."""
    from usdbrdf.dome import ggx_d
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
        pdf = ggx_d(ch, roughness) / 4.0  # of the light direction, n = v
        if lod_rule == "storm" and roughness > 0.0:
            omega_p = 4.0 * math.pi / (6.0 * width**2)
            lod = np.maximum(0.5 * np.log2(1.0 / (STORM_SAMPLES * (pdf + 1e-4)) / omega_p) + 1.0, 0.0)[:, 0]
        elif lod_rule == "latlong" and roughness > 0.0:
            sin_theta = np.sqrt(np.maximum(1.0 - light[:, 1:2] ** 2, 1e-4))
            omega_p = (2.0 * math.pi / width) * (math.pi / mips[0].shape[0]) * sin_theta
            lod = np.maximum(0.5 * np.log2(1.0 / (STORM_SAMPLES * np.maximum(pdf, 1e-12)) / omega_p) + 1.0, 0.0)[:, 0]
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
    for rule in LOD_RULES:
        acc = np.zeros((len(centres), 3))
        for m, t in blend:
            acc += t * (read_lod(mips, centres, np.zeros(len(centres))) if m == 0
                        else storm_estimator(centres, m / (levels - 1), mips, width, rule))
        estimated[rule] = acc
    scale = np.asarray(dome.radiance, dtype=np.float64)
    images = {"realtime": realtime}
    for name, values in (("ggx", ggx), *estimated.items()):
        img = np.zeros(realtime.shape)
        img[mask] = values * scale
        images[name] = img
    flip = _flip({"gbuf": gbuf}, exposure_for(images["ggx"], mask))
    return {"vs_ggx": flip(images["ggx"], realtime), "vs_storm": flip(images["storm"], realtime),
            **{f"{rule}_vs_ggx": flip(images["ggx"], images[rule]) for rule in LOD_RULES},
            "peaks": {k: float(img[mask].max()) for k, img in images.items()}}


@contextmanager
def latlong_prefilter():
    """The verifier's maps built with the ``"latlong"`` lod rule (:data:`LOD_RULES`, for a 2:1 source: H = W / 2)
    in place of Storm's, for as long as the context lasts: what the dome's shading would be if Storm's prefilter
    read its lat-long source with that source's own texel solid angle."""
    from usdbrdf.verify import dome_gl

    storm = dome_gl._PREFILTER
    swaps = (("float pdf = ggx_d(nh, u_roughness) * nh / (4.0 * vh) + 0.0001;",
              "float pdf = max(ggx_d(nh, u_roughness) * nh / (4.0 * vh), 1e-12);"),
             ("float omega_p = 4.0 * PI / (6.0 * u_env_width * u_env_width);",
              "float omega_p = (2.0 * PI / u_env_width) * (2.0 * PI / u_env_width) * max(sqrt(1.0 - l.y * l.y), 0.01);"))
    source = storm
    for old, new in swaps:
        if old not in source:
            raise RuntimeError(f"usdbrdf.verify.dome_gl's prefilter no longer reads {old!r}")
        source = source.replace(old, new)
    dome_gl._PREFILTER = source
    try:
        yield
    finally:
        dome_gl._PREFILTER = storm


def under_both_maps(asset: Path, sky: Path, size: int, rounds: int) -> dict:
    """``asset``'s factored and fallback images under Storm's maps and under :func:`latlong_prefilter`'s, against the
    measurement's dome reference, and the fallback against its own GGX's."""
    from usdbrdf.verify.reference import load_measurement, resolve_source
    from usdbrdf.verify.report import exposure_for

    from bench_dome_decompose import _flip, _monte_carlo, _render

    storm = _render(asset, sky, size)
    with latlong_prefilter():
        latlong = _render(asset, sky, size)
    prim = storm["scene"].stage.GetPrimAtPath(storm["scene"].materials[0])
    ref = _monte_carlo(storm, load_measurement(resolve_source(prim)[0], storm["fac"].color_space).evaluate, rounds, 1)
    ggx = _monte_carlo(storm, storm["preview"].evaluate, rounds, 4)
    flip = _flip(storm, exposure_for(ref, storm["gbuf"].covered))
    return {k: (flip(ref, storm[k]), flip(ref, latlong[k])) for k in ("factored", "fallback")} | {
        "fallback_own": (flip(ggx, storm["fallback"]), flip(ggx, latlong["fallback"]))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("assets", nargs="+", type=Path)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--roughness", default="0.08,0.16,0.24,0.32,0.44")
    parser.add_argument("--sky", type=Path, default=REPO / "examples" / "data" / "sky_sun.exr")
    parser.add_argument("--maps-size", type=int, default=128, help="size of the second table's renders (0: none)")
    parser.add_argument("--rounds", type=int, default=64, help="rounds of the second table's references")
    args = parser.parse_args(argv)
    asset = args.assets[0]
    print(f"{asset.name}, {args.sky.name}, {args.size}²: one lobe at the mirror direction, HDR-FLIP")
    print("| roughness | real time vs GGX kernel | real time vs Storm's estimator (CPU) | estimator vs GGX kernel "
          "| estimator, lat-long lod, vs GGX kernel | estimator at lod 0 vs GGX kernel "
          "| brightest: real time / GGX / estimator |")
    print("|---|---|---|---|---|---|---|")
    for r in (float(x) for x in args.roughness.split(",")):
        out = lobe(asset, args.sky, args.size, r)
        p = out["peaks"]
        print(f"| {r:g} | {out['vs_ggx']:.3f} | {out['vs_storm']:.3f} | {out['storm_vs_ggx']:.3f} | "
              f"{out['latlong_vs_ggx']:.3f} | {out['none_vs_ggx']:.3f} | "
              f"{p['realtime']:.1f} / {p['ggx']:.1f} / {p['storm']:.1f} |", flush=True)
    if args.maps_size:
        print(f"\n{args.sky.name}, {args.maps_size}², {args.rounds} rounds: HDR-FLIP under Storm's maps / under maps "
              "prefiltered with the lat-long lod")
        print("| asset | factored vs measurement | fallback vs measurement | fallback vs its own GGX |")
        print("|---|---|---|---|")
        for a in args.assets:
            out = under_both_maps(a, args.sky, args.maps_size, args.rounds)
            print(f"| {a.name} | " + " | ".join(f"{out[k][0]:.3f} / {out[k][1]:.3f}"
                                             for k in ("factored", "fallback", "fallback_own")) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
