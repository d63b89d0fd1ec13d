"""What a residual table beside the factors would buy: probe FLIP of an asset, of the asset plus a small
(θ_h, θ_d, φ_d) table of what it misses, and of a plain table of the same cells.

The experiment behind the residual table lobe (:mod:`usdbrdf.factor.table`, which stores a ratio in
one atlas texture instead): here the residual is the measurement minus the asset at the table's cell
centres (no fit), φ_d over [0, π], looked up trilinearly like the verifier's tabulated shader, and the
sum is clamped at 0. Scores are the fit's probe judge
(:mod:`usdbrdf.verify.probe`, 128², HDR-FLIP with 8 exposures), which tracks ``verify --size 256``.

    .venv/bin/python benchmarks/bench_residual_table.py ASSET_DIR MEASUREMENT [ASSET_DIR MEASUREMENT ...]
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

SHAPES = ((16, 16, 16), (24, 16, 24))


def _table(fn, shape) -> np.ndarray:
    """(n_phi_d, n_theta_d, n_theta_h, 3) values of ``fn`` at the cell centres (0 below the horizon)."""
    from usdbrdf.verify.reference import table_centres

    wi, wo = table_centres(shape)
    ok = (wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6)
    out = np.zeros((len(wi), 3))
    out[ok] = np.asarray(fn(wi[ok], wo[ok]))[:, :3]
    return out.reshape(shape[2], shape[1], shape[0], 3)


def _lookup(table, wi, wo) -> np.ndarray:
    """Trilinear, clamped at the borders, in the tabulated shader's coordinates."""
    from scipy import ndimage

    from usdbrdf.geometry import rusinkiewicz

    npd, nd, nh, _ = table.shape
    th, _, td, pd = rusinkiewicz(wi, wo)
    coords = np.stack([np.abs(pd) / math.pi * npd - 0.5, np.clip(td / (math.pi / 2), 0, 1) * nd - 0.5,
                       np.sqrt(np.clip(th / (math.pi / 2), 0, 1)) * nh - 0.5])
    return np.stack([ndimage.map_coordinates(table[..., c], coords, order=1, mode="nearest") for c in range(3)], -1)


def main(argv: list[str]) -> int:
    import usdbrdf.usd as uu
    from usdbrdf import read
    from usdbrdf.interpolate import with_interpolator
    from usdbrdf.verify.probe import Probe

    if len(argv) < 2 or len(argv) % 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    head = ["asset", "bytes", "factored"] + [f"{s} +{np.prod(s) * 6 / 1000:.0f} KB: hybrid / table" for s in SHAPES]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for asset, measurement in zip(argv[0::2], argv[1::2]):
        layer = next(Path(asset).glob("*.usd*")) if Path(asset).is_dir() else Path(asset)
        fac = uu.read_material_asset(layer)
        brdf = with_interpolator(read(measurement))
        probe = Probe(brdf.evaluate)
        cells = [f"{probe.flip(fac.evaluate):.3f}"]
        for shape in SHAPES:
            residual = _table(lambda wi, wo: brdf.evaluate(wi, wo) - fac.evaluate(wi, wo), shape)
            plain = _table(lambda wi, wo: np.maximum(brdf.evaluate(wi, wo), 0.0), shape)
            hybrid = probe.flip(lambda wi, wo: np.maximum(fac.evaluate(wi, wo) + _lookup(residual, wi, wo), 0.0))
            cells.append(f"{hybrid:.3f} / {probe.flip(lambda wi, wo: _lookup(plain, wi, wo)):.3f}")
        print(f"| {layer.stem} | {fac.texture_bytes('half')} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
