"""The verifier's dome reference against an independent renderer: Mitsuba 3 (its ``measured`` BSDF reads the
RGL file itself, its ``envmap`` emitter the lat-long EXR) on the same sphere, camera and sky.

For each RGL file: ``usdbrdf verify`` of a default-converted asset lit only by the dome (the CPU reference,
``--dome-rounds`` rounds), and Mitsuba's ``direct`` integrator (emitter and BSDF sampling, MIS) at ``--spp``
samples a pixel on the very triangles the verifier draws (its UV sphere, written as an OBJ with its normals),
through a camera built from the verifier's (:mod:`usdbrdf.verify.independent`). Prints one Markdown row per
material: HDR-FLIP of Mitsuba against the reference over the pixels both cover and over the inner 80 % of the
disc, and the mean ratio there.

    .venv/bin/pip install mitsuba
    .venv/bin/python benchmarks/bench_mitsuba_dome.py OUT [--size 128] [--spp 1024] [--dome-rounds 256] [RGL ...]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SKY = REPO / "examples" / "data" / "sky_sun.exr"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("files", nargs="*", type=Path)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--spp", type=int, default=1024)
    parser.add_argument("--dome-rounds", type=int, default=256)
    args = parser.parse_args(argv)
    from usdbrdf.verify import compare
    from usdbrdf.verify.independent import render_mitsuba, write_obj
    from usdbrdf.verify.report import exposure_for, read_exr, write_exr
    from usdbrdf.verify.scene import load_scene

    files = args.files or sorted((REPO.parent / "shared" / "data" / "rgl").glob("*.bsdf"))
    args.out.mkdir(parents=True, exist_ok=True)
    print("| material | FLIP all | FLIP inner 80 % | mean ratio inner (R, G, B) | reference noise_flip |")
    print("|---|---|---|---|---|")
    for f in files:
        asset, ver = args.out / f"{f.stem}_asset", args.out / f"{f.stem}_verify"
        subprocess.run([str(Path(sys.executable).with_name("usdbrdf")), "convert", str(f), "-o", str(asset)], check=True,
                       capture_output=True)
        subprocess.run([str(Path(sys.executable).with_name("usdbrdf")), "verify", str(asset), "--dome", str(SKY), "--size",
                        str(args.size), "--dome-rounds", str(args.dome_rounds), "--frames", "0", "-o", str(ver)],
                       check=True, capture_output=True)
        scene = load_scene(asset)
        obj = write_obj(scene.meshes[0], args.out / f"{f.stem}.obj")
        ours = read_exr(ver / "reference.exr")
        theirs = render_mitsuba(f, obj, scene.camera, args.size, args.spp, SKY)
        write_exr(args.out / f"{f.stem}_mitsuba.exr", theirs)
        both = (ours.sum(-1) > 0) & (theirs.sum(-1) > 0)
        yy, xx = np.mgrid[:ours.shape[0], :ours.shape[1]]
        centre = np.array([yy[both].mean(), xx[both].mean()])
        radius = math.sqrt(both.sum() / math.pi)
        inner = both & (np.hypot(yy - centre[0], xx - centre[1]) < 0.8 * radius)
        e = exposure_for(ours, both)
        err, mean = compare.flip(ours, theirs, both, "HDR", e)
        ratio = theirs[inner].mean(axis=0) / ours[inner].mean(axis=0)
        import json

        noise = json.loads((ver / "report.json").read_text())["dome"]["reference"]["noise_flip"]
        print(f"| {f.stem} | {mean:.4f} | {err[inner].mean():.4f} | {', '.join(f'{x:.3f}' for x in ratio)} | "
              f"{noise:.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
