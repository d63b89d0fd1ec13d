"""Speed benchmark (not a test): the shipped shader's ms against the fallback's and the table's, and fit seconds.

Part 1 converts the README's example measurement (RGL paper_white) with the defaults (``d+pgep`` 32²)
and with ``--layout pgp``, and runs ``verify`` on each at 512² with 1, 4 and 16 lights: the median ms per
frame of the factored pass (the layout-specialised shader the asset ships), the UsdPreviewSurface
fallback and the 90×90×180 tabulated measurement, drawn in turns frame by frame in one context
(:meth:`usdbrdf.verify.render.Renderer.time`). The issue's bounds are printed beside the figures:
factored ≤ table and ≤ 1.5× fallback.

Part 2 runs ``benchmarks/bench_fit.py`` for pqp and pgp at 64² on MERL-grid inputs of 0.1 M, 0.4 M and
1.458 M samples (scipy backend, each fit in a fresh process: cold, warm, resident memory).

Run from the repository root::

    .venv/bin/python benchmarks/bench_speed.py                # both parts
    .venv/bin/python benchmarks/bench_speed.py --no-fit       # shaders only (about 2 min)

Timings on a shared machine are noisy; compare rows of one run.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "data" / "paper_white_rgb.bsdf"
#: Sample counts of part 2 as fractions of the MERL grid's 1,458,000 cells.
FIT_FRACTIONS = (100_000 / 1_458_000, 400_000 / 1_458_000, 1.0)


def shader_rows(size: int, frames: int, layouts) -> list[dict]:
    from usdbrdf.convert import convert_measurement
    from usdbrdf.verify import verify

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for layout in layouts:
            out = Path(tmp) / (layout or "default")
            rep = convert_measurement(EXAMPLE, out, **({"layout": layout} if layout else {}))
            v = verify(out / rep.asset["layer"], None, size=size, frames=frames, light_counts=(1, 4, 16))
            for n, t in v.timing["by_lights"].items():
                rows.append({"layout": rep.fit.layout, "resolution": rep.fit.resolution,
                             "lights": int(n), **t, "renderer": v.timing["renderer"]})
    return rows


def print_shader_rows(rows, size: int) -> None:
    print(f"shader ms per frame at {size}² ({rows[0]['renderer'] if rows else '-'}), {os.cpu_count()} CPUs")
    head = (f"{'layout':12} {'lights':>6} {'factored':>9} {'fallback':>9} {'table':>9} "
            f"{'f/table':>8} {'f/fallback':>10}  bounds (≤ 1, ≤ 1.5)")
    print(head)
    print("-" * len(head))
    for r in rows:
        ft = r["factored_ms"] / r["tabulated_ms"]
        ff = r["factored_ms"] / r["fallback_ms"]
        met = ("met" if ft <= 1.0 else "not met") + ", " + ("met" if ff <= 1.5 else "not met")
        print(f"{r['layout'] + ' ' + str(r['resolution']) + '²':12} {r['lights']:6d} {r['factored_ms']:9.1f} "
              f"{r['fallback_ms']:9.1f} {r['tabulated_ms']:9.1f} {ft:8.2f} {ff:10.2f}  {met}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--no-fit", action="store_true", help="skip part 2 (the fit seconds)")
    args = ap.parse_args(argv)
    print_shader_rows(shader_rows(args.size, args.frames, (None, "pgp")), args.size)
    if not args.no_fit:
        print()
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import bench_fit

        bench_fit.main(["--backends", "scipy", "--layouts", "pqp,pgp",
                        "--fractions", ",".join(f"{f:.6f}" for f in FIT_FRACTIONS)])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
