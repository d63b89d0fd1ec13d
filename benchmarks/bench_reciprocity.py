"""How reciprocal a measurement is: |ln f(wi, wo) / f(wo, wi)| over render-distributed pairs.

Helmholtz reciprocity says f(wi, wo) = f(wo, wi); a measurement taken per incidence (RGL) or a goniometer
table need not obey it, and a factor that folds φ_d onto [0, π/2] assumes it does
(:mod:`usdbrdf.factor.projections`, ``theta_h_phi_d`` against ``theta_h_abs_phi_d``). Pairs with cosθ > 0.2 on
both sides, channel means, 1e-3 /sr added to both before the ratio.

    .venv/bin/python benchmarks/bench_reciprocity.py FILE [FILE ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

PAIRS = 20_000
FLOOR = 1e-3


def main(argv: list[str]) -> int:
    from usdbrdf import read
    from usdbrdf.factor.sampling import render_pairs
    from usdbrdf.interpolate import with_interpolator

    if not argv:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    wi, wo, _ = render_pairs(PAIRS, 3, 0.2)
    print("| measurement | median | 90th percentile |")
    print("|---|---|---|")
    for path in argv:
        brdf = with_interpolator(read(path))
        a, b = np.asarray(brdf.evaluate(wi, wo)), np.asarray(brdf.evaluate(wo, wi))
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1) & (wi[:, 2] > 0.2) & (wo[:, 2] > 0.2)
        r = np.abs(np.log((a[ok].mean(1) + FLOOR) / (b[ok].mean(1) + FLOOR)))
        print(f"| {Path(path).name} | {np.median(r):.3f} | {np.quantile(r, 0.9):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
