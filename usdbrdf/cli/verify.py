"""`usdbrdf verify ASSET_OR_SCENE`: render headlessly, compare with the original measurement, write a report.

Exit codes: 0 when every factored material's mean FLIP is within
``--max-flip`` (or no bound is given), 1 when one exceeds it, 2 for bad input
(including "no OpenGL context").
"""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError
from ..progress import stage_progress
from .app import app, console, emit_json


#: Bounds of ``--table``: 4 × the default's cells (each cell costs an evaluation and 12 bytes of GPU texture).
MAX_TABLE_SIDE = 1024
MAX_TABLE_CELLS = 4 * 90 * 90 * 180


def parse_table(text: str | None):
    """``"90,90,180"`` → (90, 90, 180); ``"none"`` → None (no tabulated shader)."""
    if text is None or text.strip().lower() in ("none", "off", "0"):
        return None
    try:
        shape = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--table {text!r}: expected n_theta_h,n_theta_d,n_phi_d, e.g. 90,90,180, or none") from None
    if len(shape) != 3 or min(shape) < 2:
        raise InputError(f"--table {text!r}: expected three sizes >= 2")
    if max(shape) > MAX_TABLE_SIDE or shape[0] * shape[1] * shape[2] > MAX_TABLE_CELLS:
        raise InputError(f"--table {text!r}: at most {MAX_TABLE_SIDE} per side and {MAX_TABLE_CELLS:,} cells "
                         "(the default 90,90,180 has 1,458,000)")
    return shape


def parse_light_counts(text: str | None) -> tuple[int, ...]:
    """``"1,4,16"`` → (1, 4, 16); None → () (no per-light-count timings)."""
    if text is None or not text.strip():
        return ()
    try:
        counts = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--light-counts {text!r}: expected comma-separated integers, e.g. 1,4,16") from None
    return counts


@app.command()
def verify(
    scene: Path = typer.Argument(..., help="Material asset (layer or folder) or a scene layer."),
    out: Path = typer.Option(None, "--out", "-o", help="Folder for images, contact sheet and report.json."),
    size: int = typer.Option(512, "--size", min=16, help="Image width and height in pixels (at most 4096)."),
    max_flip: float = typer.Option(None, "--max-flip", help="Exit 1 when a material's mean FLIP exceeds this."),
    lights: str = typer.Option(
        "stage", "--lights",
        help="'stage' (the stage's lights, else the default rig), 'default', 'distant' (the default rig as "
             "distant lights, same irradiance at the object), or 'x,y,z,I;...' "
             "(point lights; x,y,z,r,g,b for colour; distant:dx,dy,dz,E for a distant light).",
    ),
    source: Path = typer.Option(None, "--source", help="Measurement file to use instead of the recorded source path."),
    truth: Path = typer.Option(None, "--truth", help="A denser measurement of the same material to render the "
                                                     "reference from (not hash-checked; one factored material)."),
    frames: int = typer.Option(10, "--frames", min=0, help="Repeated frames per shader for the timings (0: none)."),
    table: str = typer.Option("90,90,180", "--table", help="Tabulated-shader table n_theta_h,n_theta_d,n_phi_d, or none."),
    flip_mode: str = typer.Option("hdr", "--flip-mode", help="FLIP on linear radiance (hdr) or tone-mapped images (ldr)."),
    storm: bool = typer.Option(False, "--storm", help="Also render through Hydra Storm (.venv-storm from "
                               "`bash scripts/setup.sh --storm`; needs --out)."),
    light_counts: str = typer.Option(None, "--light-counts", help="Also time every shader with the scene's lights "
                                     "repeated to these counts, e.g. 1,4,16 (at most 16)."),
    dome: Path = typer.Option(None, "--dome", help="Light the scene with this lat-long environment (EXR/HDR) as a "
                              "DomeLight, alone unless --lights names others (replaces the stage's DomeLight)."),
    dome_intensity: float = typer.Option(1.0, "--dome-intensity", min=0.0, help="Intensity of the --dome light."),
    dome_rounds: int = typer.Option(64, "--dome-rounds", min=2, max=4096,
                                    help="Monte Carlo rounds a pixel of the dome reference (3 samples each)."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
) -> None:
    """Render every factored material on the GPU and measure it against its measurement (FLIP, PSNR, timings)."""
    from ..verify import verify as run_verify
    from ..verify.scene import dome_from_file, parse_lights

    light_list = parse_lights(lights)
    dome_light = dome_from_file(dome, dome_intensity) if dome is not None else None
    with stage_progress(enabled=not as_json) as progress:
        report = run_verify(
            scene, out_dir=out, size=size, lights=light_list, max_flip=max_flip, frames=frames,
            table_shape=parse_table(table), flip_mode=flip_mode, source=source, truth=truth, progress=progress, storm=storm,
            light_counts=parse_light_counts(light_counts), dome=dome_light, dome_rounds=dome_rounds,
        )
    if as_json:
        emit_json(report.to_dict())
    else:
        t = report.timing
        for m in report.materials:
            if not m.verified:
                continue
            console.print(
                f"{m.path}: FLIP factored {m.flip['factored']:.4f}, fallback {m.flip['fallback']:.4f}"
                + (f", tabulated {m.flip['tabulated']:.4f}" if "tabulated" in m.flip else "")
                + f"; PSNR {m.psnr['factored']:.2f} dB; GPU vs CPU {m.gpu_cpu_max_rel_diff:.2e}",
                highlight=False, soft_wrap=True,
            )
        if report.dome is not None:
            d, ref = report.dome, report.dome["reference"]
            console.print(
                f"dome {d['name']}: FLIP under the dome alone factored {d.get('flip_factored', float('nan')):.4f}, "
                f"fallback {d.get('flip_fallback', float('nan')):.4f}; reference {ref['samples_per_pixel']} "
                f"samples a pixel, relative standard error {ref['rel_stderr']:.4f}, noise FLIP {ref['noise_flip']:.4f}",
                highlight=False, soft_wrap=True,
            )
        if t.get("factored_ms") is not None:
            tab = f", tabulated {t['tabulated_ms']:.1f} ms" if t.get("tabulated_ms") is not None else ""
            console.print(
                f"ms/frame at {report.size}²: factored {t['factored_ms']:.1f}, fallback {t['fallback_ms']:.1f}{tab}",
                highlight=False,
            )
        for n, row in (t.get("by_lights") or {}).items():
            console.print(
                f"  {n} light{'s' if n != '1' else ''}: factored {row['factored_ms']:.1f}, "
                f"fallback {row['fallback_ms']:.1f}"
                + (f", tabulated {row['tabulated_ms']:.1f} ms" if row.get("tabulated_ms") is not None else " ms"),
                highlight=False,
            )
        if report.storm is not None:
            st = report.storm
            console.print(
                f"Hydra Storm: FLIP factored {st.flip_factored:.4f}, fallback {st.flip_fallback:.4f}; "
                f"against moderngl {st.flip_factored_vs_moderngl:.4f} / {st.flip_fallback_vs_moderngl:.4f} "
                f"({st.seconds:.1f} s)"
                + (f"; ms/frame factored {st.factored_ms:.1f}, fallback {st.fallback_ms:.1f}"
                   if st.factored_ms is not None and st.fallback_ms is not None else ""),
                highlight=False, soft_wrap=True,
            )
        if out is not None:
            console.print(f"wrote {Path(out) / 'report.json'} and {Path(out) / 'contact_sheet.png'}", highlight=False)
        if not report.passed:
            console.print(f"[bold red]FLIP above --max-flip {max_flip}[/]", highlight=False)
    if not report.passed:
        raise typer.Exit(1)
