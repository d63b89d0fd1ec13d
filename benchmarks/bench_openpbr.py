"""Which fallback a renderer shows: UsdPreviewSurface, OpenPBR and the factored node, scored in Storm.

For each material: ``usdbrdf convert`` with defaults (both fallbacks), then
``usdbrdf verify --storm --lights distant`` (the default rig as distant lights:
Storm's MaterialX path attenuates point lights as I / (d + 1)², so point
lights would score its falloff, not the BRDF). Prints one Markdown row per
material — HDR-FLIP against the measurement of UsdPreviewSurface, OpenPBR and
the factored node in Storm (moderngl's in brackets), OpenPBR in Storm against
moderngl's MaterialX GLSL, and the OpenPBR fit's seconds — then the medians.

    .venv/bin/python benchmarks/bench_openpbr.py OUT [--size 256] [NAME ...]

NAME: an RGL file stem in ../shared/data/rgl, ``tape`` (the ALTA retro-reflective tape) or ``abc:<material>``
(written as a MERL table first with ``usdbrdf synth abc``). Default: the four RGL materials, the tape and six
ABC materials. Needs ``bash scripts/setup.sh --storm``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("USDBRDF_SHARED_DATA", REPO.parent / "shared" / "data"))
DEFAULT = ["acrylic_felt_green_rgb", "cc_ibiza_sunset_rgb", "paper_white_rgb", "vch_golden_yellow_rgb", "tape",
           "abc:chrome", "abc:gold-metallic-paint", "abc:blue-fabric", "abc:gray-plastic", "abc:white-paint",
           "abc:red-plastic"]


def _run(*args: str) -> str:
    proc = subprocess.run([str(REPO / ".venv" / "bin" / "usdbrdf"), *args], capture_output=True, text=True)
    if proc.returncode not in (0, 1):  # verify exits 1 only for --max-flip
        raise SystemExit(f"usdbrdf {' '.join(args)}: {proc.stderr.strip().splitlines()[-1:]}")
    return proc.stdout


def source_for(name: str, out: Path) -> Path:
    if name == "tape":
        return SHARED / "alta" / "retro-gray-tape.dat"
    if name.startswith("abc:"):
        path = out / f"{name[4:]}.binary"
        if not path.is_file():
            _run("synth", "abc", "--param", f"material={name[4:]}", "-o", str(path))
        return path
    return SHARED / "rgl" / f"{name}.bsdf"


def main(argv: list[str]) -> int:
    out = Path(argv[0])
    size = "256"
    names = []
    rest = argv[1:]
    while rest:
        item = rest.pop(0)
        if item == "--size":
            size = rest.pop(0)
        else:
            names.append(item)
    names = names or DEFAULT
    out.mkdir(parents=True, exist_ok=True)
    print(f"| material | preview FLIP Storm (moderngl) | OpenPBR FLIP Storm (moderngl) | factored FLIP Storm (moderngl) "
          f"| OpenPBR Storm vs moderngl | OpenPBR fit s | convert s |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for name in names:
        src = source_for(name, out)
        asset = out / name.replace(":", "_")
        t0 = time.perf_counter()
        conv = json.loads(_run("convert", str(src), "-o", str(asset), "--json"))
        seconds = time.perf_counter() - t0
        rep = json.loads(_run("verify", str(asset), "-o", str(out / f"{asset.name}_verify"), "--size", size,
                              "--storm", "--lights", "distant", "--frames", "0", "--table", "none", "--json"))
        st = rep["storm"]
        row = {"material": name, "preview": st["flip_fallback"], "openpbr": st["flip_openpbr"],
               "factored": st["flip_factored"], "preview_gl": rep["flip_fallback"], "openpbr_gl": rep["flip_openpbr"],
               "factored_gl": rep["flip_factored"], "vs": st["flip_openpbr_vs_moderngl"],
               "fit_s": conv["openpbr"]["fit_seconds"], "convert_s": seconds}
        rows.append(row)
        print(f"| {name} | {row['preview']:.3f} ({row['preview_gl']:.3f}) | {row['openpbr']:.3f} ({row['openpbr_gl']:.3f}) "
              f"| {row['factored']:.3f} ({row['factored_gl']:.3f}) | {row['vs']:.3f} | {row['fit_s']:.1f} "
              f"| {row['convert_s']:.0f} |", flush=True)

    def median(key: str) -> float:
        values = sorted(r[key] for r in rows)
        n = len(values)
        return values[n // 2] if n % 2 else 0.5 * (values[n // 2 - 1] + values[n // 2])

    print(f"| **median** | {median('preview'):.3f} ({median('preview_gl'):.3f}) | {median('openpbr'):.3f} "
          f"({median('openpbr_gl'):.3f}) | {median('factored'):.3f} ({median('factored_gl'):.3f}) | {median('vs'):.3f} "
          f"| {median('fit_s'):.1f} | {median('convert_s'):.0f} |")
    lower = sum(r["openpbr"] < r["preview"] for r in rows)
    print(f"\nOpenPBR below UsdPreviewSurface in Storm on {lower} of {len(rows)} materials; median ratio "
          f"{median('openpbr') / median('preview'):.2f}")
    (out / "bench_openpbr.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
