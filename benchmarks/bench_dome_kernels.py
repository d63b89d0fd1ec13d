"""How well a dome table's kernels can draw a material under a sky, apart from Storm's maps: one row per asset.

For each asset (a folder or layer written by ``usdbrdf convert``) a sphere seen head-on (orthographic, 48² by
default) is lit by a lat-long sky (default the bundled ``examples/data/sky_sun.exr``), every pixel by quadrature
on the dome table's sphere grid (:func:`usdbrdf.dome._sphere_grid`, the table's θ_o bins, nearest bin): the
truth is the BRDF slice f cos θ_i integrated against the sky; the table's image integrates its kernels (cos θ_i / π
and the K prefilter lobes, each exactly, without mips) against the same sky, weighted as the table weighs them.
A third image puts a weight on every lobe of a 19 × 5 grid of (r, β), fitted per bin as the table is (its
residual floor, its constrained solve with the lobes' ridge and sharp lobes' sign): the bound of expanding the slice on prefiltered
lobes at all (``--betas`` widens the centres; ``--sides`` adds lobes drawn as two lookups either side of the
plane of incidence, at c ± γ s, s = n × R). HDR-FLIP of each against the truth. The truth is the
factorization's own slices, not the measurement: set these beside the "real-time vs factorization" column of
``bench_dome_decompose.py``, not beside ``usdbrdf verify --dome``.

    .venv/bin/python benchmarks/bench_dome_kernels.py ASSET ... [--size 48] [--sky ENV.exr] [--betas 0,0.25,...]
        [--sides 0.1,0.2]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _sphere(size: int):
    from usdbrdf import dome as D

    xs = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(xs, -xs)
    mask = x * x + y * y < 0.98
    n = np.stack([x[mask], y[mask], np.sqrt(np.maximum(0.0, 1.0 - x[mask] ** 2 - y[mask] ** 2))], axis=1)
    e = np.array([0.0, 0.0, 1.0])
    cos_o = n @ e
    t, b = D.slice_frame(n, np.broadcast_to(e, n.shape))
    return mask, n, t, b, cos_o


def _integrate(env, slices, nearest, frames, kernels_of_bin) -> np.ndarray:
    """(P, Q, 3): per pixel, the sky integrated against each of bin ``nearest``'s Q kernels (M, Q)."""
    n, t, b = frames
    out = None
    for k in np.unique(nearest):
        idx = np.nonzero(nearest == k)[0]
        dirs, w = slices[k][0], slices[k][1]
        kern = kernels_of_bin(k) * w[:, None]
        for chunk in np.array_split(idx, max(1, len(idx) // 48)):
            world = (dirs[None, :, 0:1] * t[chunk, None] + dirs[None, :, 1:2] * b[chunk, None]
                     + dirs[None, :, 2:3] * n[chunk, None])
            radiance = env.radiance(world)  # (p, M, 3)
            if out is None:
                out = np.zeros((len(n), kern.shape[1], 3))
            out[chunk] = np.einsum("pmc,mq->pqc", radiance, kern)
    assert out is not None
    return out


def measure(asset: Path, sky: Path, size: int, betas=(0.0, 0.25, 0.5, 0.75, 1.0), sides=()) -> dict:
    import usdbrdf.usd as uu
    from usdbrdf import dome as D
    from usdbrdf.verify import compare
    from usdbrdf.verify.report import exposure_for
    from usdbrdf.verify.scene import _resolve_layer

    asset = _resolve_layer(asset)
    fac = uu.read_material_asset(asset)
    table = uu.read_dome_table(asset)
    if table is None:
        raise SystemExit(f"{asset}: no dome table")
    env = D.Environment.read(sky)
    channels, bins = fac.num_channels, table.shape[1]
    slices = [D._slice(fac.evaluate, channels, th, 4) for th in D.dome_table_theta(bins)]
    mask, n, t, b, cos_o = _sphere(size)
    theta = np.arccos(np.clip(cos_o, 0.0, 1.0))
    nearest = np.round(np.clip(theta / (0.5 * math.pi) * bins - 0.5, 0, bins - 1)).astype(int)
    frames = (n, t, b)

    def image(rgb):
        img = np.zeros((size, size, 3))
        img[mask] = np.maximum(rgb, 0.0)
        return img

    def per_channel(values, weights):  # values (P, Q, 3), weights (P, Q, C) -> (P, 3)
        if weights.shape[2] == 1:
            weights = np.repeat(weights, 3, axis=2)
        return (values * weights).sum(axis=1)

    truth = _integrate(env, slices, nearest, frames, lambda k: slices[k][3])  # (P, C, 3)
    truth_rgb = truth[:, 0, :] if channels == 1 else np.stack([truth[:, c, c] for c in range(3)], axis=1)
    ref = image(truth_rgb)
    exposure = exposure_for(ref, mask)

    def flip(rgb):
        return compare.flip(ref, image(rgb), mask, "HDR", exposure)[1]

    n_axis = np.array([0.0, 0.0, 1.0])

    def lobe(k, r, beta, gamma=0.0):
        mirror = slices[k][4]
        c = (1.0 - beta) * n_axis + beta * mirror
        if gamma == 0.0:
            return D.prefilter_kernel(c / np.linalg.norm(c), slices[k][0], [r], slices[k][1])[0]
        side = np.cross(n_axis, mirror)
        side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-9 else np.array([0.0, 1.0, 0.0])
        pair = [c + sign * gamma * side for sign in (1.0, -1.0)]
        return sum(0.5 * D.prefilter_kernel(q / np.linalg.norm(q), slices[k][0], [r], slices[k][1])[0] for q in pair)

    lobes = D.dome_table_lobes(table.shape[0])
    params = [(float(table[2 + 2 * j, 0, 0]), float(table[2 + 2 * j, 0, 1])) for j in range(lobes)]

    def table_kernels(k):
        kd = np.maximum(slices[k][0][:, 2], 0.0) / math.pi
        return np.stack([kd] + [lobe(k, r, beta) for r, beta in params], axis=1)

    weights = np.stack([table[0]] + [table[1 + 2 * j] for j in range(lobes)], axis=1)  # (bins, 1+K, 3)
    table_flip = flip(per_channel(_integrate(env, slices, nearest, frames, table_kernels), weights[nearest]))

    grid = [(r, beta, gamma) for gamma in (0.0,) + tuple(sides) for beta in betas for r in np.linspace(0.04, 0.75, 19)]
    lum = np.array([0.2126, 0.7152, 0.0722]) if channels == 3 else np.ones(1)

    def grid_kernels(k):
        kd = np.maximum(slices[k][0][:, 2], 0.0) / math.pi
        return np.stack([kd] + [lobe(k, r, beta, gamma) for r, beta, gamma in grid], axis=1)

    # the grid's weights fitted as fit_dome_table fits the table's: its floor, its constrained solve
    floor = D.relative_floor(slices, lum)
    p = 1 + len(grid)
    gram, rhs = np.zeros((bins, p, p)), np.zeros((bins, p, channels))
    gg, albedos = np.zeros((bins, channels)), np.zeros((bins, channels))
    for k, (dirs, w, albedo, g, _mirror) in enumerate(slices):
        level = float(albedo @ lum) / math.pi
        if not level > 0:
            continue
        w_fit = w / (g @ lum + floor * level) ** 2
        a = grid_kernels(k)
        gram[k], rhs[k] = (a * w_fit[:, None]).T @ a, (a * w_fit[:, None]).T @ g
        gg[k], albedos[k] = (g * g * w_fit[:, None]).sum(axis=0), albedo
    sharp = [False] + [r < D.SHARP_ROUGHNESS for r, _, _ in grid]
    full, _ = D.constrained_solve(gram, rhs, gg, albedos, list(range(p)), lum, sharp)
    grid_flip = flip(per_channel(_integrate(env, slices, nearest, frames, grid_kernels), full[nearest]))
    return {"asset": asset.name, "lobes": lobes, "table": table_flip, "grid": grid_flip}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("assets", nargs="+", type=Path)
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--sky", type=Path, default=REPO / "examples" / "data" / "sky_sun.exr")
    parser.add_argument("--betas", default="0,0.25,0.5,0.75,1",
                        help="the grid's lobe centres β (c = mix(n, mirror, β); below 0 towards the viewer, above 1 "
                             "past the mirror direction)")
    parser.add_argument("--sides", default="", help="side offsets γ of paired lobes added to the grid")
    args = parser.parse_args(argv)
    betas = tuple(float(b) for b in args.betas.split(","))
    sides = tuple(float(g) for g in args.sides.split(",") if g)
    print(f"| asset | table lobes | FLIP, the table's kernels exactly | FLIP, every lobe of a 19 × {len(betas)} × {1 + len(sides)} grid |  ({args.size}², "
          f"{args.sky.name})")
    print("|---|---|---|---|")
    for asset in args.assets:
        row = measure(asset, args.sky, args.size, betas, sides)
        print(f"| {row['asset']} | {row['lobes']} | {row['table']:.3f} | {row['grid']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
