"""How tightly the log-space solve must converge (not a test): textures at each ``rtol`` against a 1e-11 solve.

The textures are written as half-float EXRs, whose relative step is 2^-11 ≈ 4.9e-4 (ln-difference
4.9e-4), so texels converged far below that are solved for nothing. For each input and layout this
prints the CG iterations and max |Δ ln T| over all texels (and |Δ ln scale|) of a solve at each rtol
against one at 1e-11, with the fit's cos_nrmse. The inputs: ``bench_fit.py``'s MERL-size ABC
gold-metallic-paint table, and measured files given on the command line.

Run from the repository root::

    .venv/bin/python benchmarks/bench_rtol.py
    .venv/bin/python benchmarks/bench_rtol.py ../shared/data/rgl/cc_ibiza_sunset_rgb.bsdf \\
        ../shared/data/rgl/paper_white_rgb.bsdf ../shared/data/alta/retro-gray-tape.dat
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", help="measurements to fit (default: the MERL-size ABC table only)")
    ap.add_argument("--layouts", default="pqp,pgp")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--rtols", default="1e-4,1e-5,1e-6,1e-8")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_fit
    from usdbrdf.factor import factorize
    from usdbrdf.formats import read_measurement

    inputs = [("abc gold, MERL size", lambda: bench_fit._measurement("abc-gold", 1.0))]
    inputs += [(Path(f).name, lambda f=f: read_measurement(f)) for f in args.files]
    head = f"{'input':28} {'layout':6} {'rtol':>6} {'iters':>5} {'ref':>4} {'max|dln T|':>10} {'|dln s|':>8} {'cos_nrmse':>9} {'ref':>9}"
    print(head)
    print("-" * len(head))
    for label, load in inputs:
        brdf = load()
        for layout in args.layouts.split(","):
            kw = dict(layout=layout, resolution=args.resolution, backend="scipy")
            ref = factorize(brdf, rtol=1e-11, **kw)
            for rtol in (float(r) for r in args.rtols.split(",")):
                f = factorize(brdf, rtol=rtol, **kw)
                dev = max(float(np.max(np.abs(np.log(f.textures[k]) - np.log(ref.textures[k])))) for k in f.textures)
                ds = float(np.max(np.abs(np.log(f.scale) - np.log(ref.scale))))
                print(f"{label[:28]:28} {layout:6} {rtol:6.0e} {f.diagnostics['iterations']:5d} "
                      f"{ref.diagnostics['iterations']:4d} {dev:10.1e} {ds:8.1e} "
                      f"{f.diagnostics['errors']['cos_nrmse']:9.5f} {ref.diagnostics['errors']['cos_nrmse']:9.5f}",
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
