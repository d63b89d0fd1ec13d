"""Storm's dome maps (as the verifier builds them) against the kernels the dome table is fitted to.

For a lat-long sky (default the bundled ``examples/data/sky_sun.exr``) the verifier builds Storm's maps
(:func:`usdbrdf.verify.dome_gl.build_dome_maps`) and this prints, per prefiltered mip m = 1..4, the ratio of
the map's texels within 25° of the sun to the quadrature of :func:`usdbrdf.dome.prefilter_kernel` at
roughness m / (levels − 1) against the same sky (mean over those texels, and at the brightest), and for the
irradiance map the ratio to the exact cosine integral at random texels, binned by height. Ratios near 1 say
that a lookup at a texel centre sees what the table's fit assumes.

    .venv/bin/python benchmarks/bench_dome_maps.py [--sky ENV.exr] [--texels 40]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _read_level(texture, level: int, size: tuple[int, int]) -> np.ndarray:
    w, h = max(1, size[0] >> level), max(1, size[1] >> level)
    dtype = np.float16 if texture.dtype == "f2" else np.float32
    return np.frombuffer(texture.read(level=level), dtype=dtype).reshape(h, w, 4)[..., :3].astype(np.float64)


def main(argv=None) -> int:
    import moderngl

    from usdbrdf import dome as D
    from usdbrdf.verify.dome_gl import build_dome_maps

    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--sky", type=Path, default=REPO / "examples" / "data" / "sky_sun.exr")
    parser.add_argument("--texels", type=int, default=40, help="random irradiance texels")
    args = parser.parse_args(argv)
    env = D.Environment.read(args.sky)
    ctx = moderngl.create_context(standalone=True, backend="egl")
    maps = build_dome_maps(ctx, env)
    size = maps.prefilter.size
    h, w = env.shape
    row, col = divmod(int(np.argmax(env.texels[..., :3].sum(-1))), w)
    sun = D.latlong_direction(np.array([(col + 0.5) / w]), np.array([(row + 0.5) / h]))[0]
    dirs, weight = D._sphere_grid(sun, 192, 192)
    radiance = env.radiance(dirs)

    def texel_direction(x, y, mw, mh):
        return D.latlong_direction(np.array([(x + 0.5) / mw]), np.array([(y + 0.5) / mh]))[0]

    print(f"{args.sky.name}: {w} × {h}, prefilter {size[0]} × {size[1]}, {maps.levels} levels")
    print("| prefilter mip | roughness | texels within 25° of the sun | mean map / quadrature | at the brightest |")
    print("|---|---|---|---|---|")
    for m in range(1, min(5, maps.levels)):
        img = _read_level(maps.prefilter, m, size)
        mh, mw = img.shape[:2]
        rough = m / (maps.levels - 1)
        rows = []
        for y in range(mh):
            for x in range(mw):
                d = texel_direction(x, y, mw, mh)
                if d @ sun < math.cos(math.radians(25.0)):
                    continue
                model = (D.prefilter_kernel(d, dirs, [rough], weight)[0] * weight) @ radiance
                rows.append((img[y, x].sum(), model.sum()))
        a = np.array(rows)
        peak = int(np.argmax(a[:, 1]))
        print(f"| {m} | {rough:.3f} | {len(a)} | {a[:, 0].mean() / a[:, 1].mean():.3f} | "
              f"{a[peak, 0] / a[peak, 1]:.3f} |")
    irr = _read_level(maps.irradiance, 0, maps.irradiance.size)
    ih, iw = irr.shape[:2]
    rng = np.random.default_rng(0)
    ratios = []
    for _ in range(args.texels):
        x, y = int(rng.integers(0, iw)), int(rng.integers(0, ih))
        d = texel_direction(x, y, iw, ih)
        grid, wq = D._sphere_grid(d, 128, 128)
        exact = ((np.maximum(grid @ d, 0.0) / math.pi) * wq) @ env.radiance(grid)
        ratios.append((d[1], irr[y, x].sum() / exact.sum()))
    r = np.array(ratios)
    print("\n| irradiance texels, direction's height | texels | map / cosine integral (mean, min, max) |")
    print("|---|---|---|")
    for lo, hi in ((-1.0, -0.5), (-0.5, 0.0), (0.0, 0.5), (0.5, 1.0)):
        s = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if s.any():
            print(f"| [{lo}, {hi}) | {int(s.sum())} | {r[s, 1].mean():.3f}, {r[s, 1].min():.3f}, {r[s, 1].max():.3f} |")
    maps.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
