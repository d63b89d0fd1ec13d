"""The scipy backend's K·X (not a test): scipy's two sparse products against the compiled one-pass kernel.

Builds the log-space system of ``bench_fit.py``'s MERL-size input (1,458,000 cells, GGX) for a layout at
64² (its pairs turned by random azimuths where :func:`~usdbrdf.factor.factorize` would turn them), then times, medians of ``--repeat``, the data part Aᵀ(Ŵ(A X)) of one CG product for three channels:

* ``scipy``: A·X as a CSR product, then Aᵀ·Y as the CSC product of the same arrays (what the backend did
  before the kernel);
* ``compiled, 1 thread`` and ``compiled, N threads``: :func:`usdbrdf.factor._kernels.normal_data_product`;
* ``assembled K``: one product with K (:meth:`~usdbrdf.factor.system.LogSystem.normal_matrix`), for the
  layouts whose K the solver assembles, and the seconds it took to assemble.

Run from the repository root::

    .venv/bin/python benchmarks/bench_kernels.py --layouts pqp,pgp
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _median_seconds(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layouts", default="pqp,pgp")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_fit
    from usdbrdf.factor import _kernels
    from usdbrdf.factor._cg_scipy import ASSEMBLE_MAX_NNZ
    from usdbrdf.factor.fit import rotate_pairs
    from usdbrdf.factor.layouts import get_layout
    from usdbrdf.factor.projections import get_projection
    from usdbrdf.factor.system import build_system

    brdf = bench_fit._measurement("ggx", 1.0)
    keep = brdf.valid & (brdf.weights > 0)
    threads = _kernels.worker_count()
    print(f"K·X data part, 3 channels, median of {args.repeat} (s); {threads} CPUs for the threaded kernel")
    head = f"{'layout':8} {'samples':>9} {'scipy':>8} {'1 thread':>9} {f'{threads} threads':>10} {'assembled K':>12} {'assembly':>9}"
    print(head)
    print("-" * len(head))
    _kernels.quiet_blas()  # the limit holds from here on, as in the fit: BLAS on the calling thread
    for name in args.layouts.split(","):
        layout = get_layout(name, args.resolution)
        wi, wo = brdf.wi[keep], brdf.wo[keep]
        if not all(get_projection(t.projection).isotropic for t in layout.terms):
            wi, wo = rotate_pairs(wi, wo)  # as factorize turns isotropic data for such a layout
        s = build_system(wi, wo, brdf.values[keep], brdf.weights[keep], layout, 1e-8)
        x = np.random.default_rng(0).normal(size=(s.n_unknowns, 3))
        a = s.design_matrix()
        at = a.T
        sw = s.sw[:, None]

        def scipy_pair():
            y = a @ x
            y *= sw
            return at @ y

        t_scipy = _median_seconds(scipy_pair, args.repeat)
        counts = {}
        for workers in (1, threads):
            counts[workers] = _median_seconds(
                lambda w=workers: _kernels.normal_data_product(s.idx, s.w, s.sw, x, s.n_unknowns, workers=w), args.repeat)
        assembled, assembly = "-", "-"
        if s.normal_matrix_bound() <= ASSEMBLE_MAX_NNZ:
            t0 = time.perf_counter()
            k = s.normal_matrix()
            assembly = f"{time.perf_counter() - t0:9.3f}"
            assembled = f"{_median_seconds(lambda: k @ x, args.repeat):12.4f}"
        print(f"{name:8} {s.num_samples:9d} {t_scipy:8.4f} {counts[1]:9.4f} {counts[threads]:10.4f} {assembled:>12} {assembly:>9}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
