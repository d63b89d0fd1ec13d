"""Sparse goniometer cases (usdbrdf.bench.sparse): what `convert` makes of them, as a Markdown table.

Each case samples a dense truth as an in-plane goniometer does (or takes the ALTA tape as measured), writes the
scattered CSV, runs ``usdbrdf convert FILE -o DIR`` with defaults and verifies the asset against the dense truth
(``usdbrdf verify DIR --truth FILE --size 128``, the probe for the analytic case). Prints one row per case:
samples, incidences, dynamic range, chosen layout, scale range, held-out render_rmse of factored / fallback (the
report's ``fit.held_out``: 20 % of the samples, seed 0), FLIP factored / fallback against the truth, seconds.

    .venv/bin/python benchmarks/bench_sparse.py OUT [CASE ...]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def main(argv: list[str]) -> None:
    from usdbrdf.bench.sparse import SPARSE_CASES, run_sparse_case, sparse_case

    if not argv:
        raise SystemExit(__doc__)
    out = Path(argv[0])
    root = os.environ.get("USDBRDF_SHARED_DATA")
    shared = Path(root) if root else Path(__file__).resolve().parents[2] / "shared" / "data"
    names = argv[1:] or [c.name for c in SPARSE_CASES]
    print("| case | samples | incidences | range | layout | scale | held-out factored / fallback | "
          "FLIP factored / fallback | convert s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in names:
        r = run_sparse_case(sparse_case(name), out / name, shared)
        if r["outcome"] != "converted":
            print(f"| {name} | {r['samples']} | {r['incidences']} | {r['dynamic_range']:.0e} | refused: "
                  f"{r['error']} | | | | {r['convert_seconds']:.1f} |", flush=True)
            continue
        h = r["held_out"]
        flip = (f"{r['flip_factored']:.3f} / {r['flip_fallback']:.3f}" if "flip_factored" in r else "(no truth)")
        print(f"| {name} | {r['samples']} | {r['incidences']} | {r['dynamic_range']:.0e} | {r['layout']} "
              f"{r['resolution']}² | {r['scale_min']:.3g}…{r['scale_max']:.3g} | "
              f"{h['factored']['render_rmse']:.3f} / {h['fallback']['render_rmse']:.3f} | {flip} | "
              f"{r['convert_seconds']:.1f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
