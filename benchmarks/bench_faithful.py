"""Factored FLIP against the UsdPreviewSurface fallback and the 3D table, with `convert` defaults.

For each material: ``usdbrdf convert FILE -o DIR`` (defaults: --layout auto within
100 KB) and ``usdbrdf verify DIR --size 256``, run through the Python API; prints
one Markdown row per material (layout chosen, texture bytes, convert seconds,
FLIP factored / fallback / tabulated, GPU vs CPU) and writes the reports under
OUT. ABC materials are written as MERL tables first (``usdbrdf synth abc``).

    .venv/bin/python benchmarks/bench_faithful.py OUT [rgl|alta|abc:NAME|FILE ...]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path


RGL = ["paper_white", "acrylic_felt_green", "vch_golden_yellow", "cc_ibiza_sunset"]
ABC = ["chrome", "gold-metallic-paint", "blue-fabric", "gray-plastic", "white-paint", "red-plastic"]


def _inputs(args, out: Path):
    from usdbrdf.analytic import abc_material
    from usdbrdf.formats.merl import write_merl

    import os

    root = os.environ.get("USDBRDF_SHARED_DATA")
    shared = Path(root) if root else Path(__file__).resolve().parents[2] / "shared" / "data"
    for arg in args or ["rgl", "alta"] + [f"abc:{n}" for n in ABC]:
        if arg == "rgl":
            yield from ((n, shared / "rgl" / f"{n}_rgb.bsdf") for n in RGL)
        elif arg == "alta":
            yield "retro-gray-tape", shared / "alta" / "retro-gray-tape.dat"
        elif arg.startswith("abc:"):
            name = arg[4:]
            path = out / "inputs" / f"{name}.binary"
            if not path.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
                write_merl(abc_material(name), path)
            yield f"ABC {name}", path
        else:
            yield Path(arg).stem, Path(arg)


def main(argv: list[str]) -> int:
    from usdbrdf.convert import convert_measurement
    from usdbrdf.verify import verify

    out = Path(argv[0])
    print("| material | layout | bytes | convert s | FLIP factored | fallback | tabulated | GPU vs CPU |")
    print("|---|---|---|---|---|---|---|---|")
    for label, path in _inputs(argv[1:], out):
        safe = label.replace(" ", "_")
        t = time.perf_counter()
        rep = convert_measurement(path, out / safe)
        seconds = time.perf_counter() - t
        v = verify(out / safe / rep.asset["layer"], out / f"{safe}_verify", size=256, frames=2)
        fit = rep.fit
        tab = v.flip_tabulated
        print(f"| {label} | {fit.layout} {fit.resolution}² | {v.texture_bytes // 2} | {seconds:.1f} | "
              f"{v.flip_factored:.3f} | {v.flip_fallback:.3f} | "
              f"{'-' if tab is None else f'{tab:.3f}'} | {v.gpu_cpu_max_rel_diff:.1e} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
