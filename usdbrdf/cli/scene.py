"""`usdbrdf scene SCENE.usda -o DIR`: convert the measured materials a scene renders and override them in a new root layer."""

from __future__ import annotations

import re
from pathlib import Path

import typer

from ..errors import InputError
from ..factor.layouts import MAX_RESOLUTION
from ..progress import stage_progress
from ..reports import SceneReport
from .app import app, console, finish_run

__all__ = ["parse_bytes", "scene"]

_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30}


def parse_bytes(text: str | None) -> int | None:
    """``"1500000"``, ``"64K"``, ``"4M"``, ``"1G"`` (binary units, optional B/iB) → bytes."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([kKmMgG]?)(?:i?[bB])?\s*", text)
    if not m:
        raise InputError(f"--budget {text!r}: expected bytes, e.g. 1500000, 512K, 4M")
    return int(float(m.group(1)) * _UNITS[m.group(2).lower()])


def print_summary(report: SceneReport) -> None:
    """The readable summary of a scene report (stderr)."""
    from rich.table import Table

    table = Table(title=f"usdbrdf scene: {Path(report.scene).name}", title_justify="left")
    for col in ("material", "status", "res", "texture bytes", "why / asset"):
        table.add_column(col, overflow="fold")
    for m in report.materials:
        detail = m.get("reason") or m.get("asset") or ""
        if m["status"] in ("converted", "reused", "fallback") and m.get("reason"):
            detail = f"{m['asset']} ({m['reason']})"
        table.add_row(m["path"], m["status"], str(m.get("resolution", "")), str(m.get("texture_bytes", "")), detail)
    console.print(table)
    alloc = report.settings["allocation"]
    extra = f"; budget {alloc['budget']} B → resolution {alloc['resolution']} ({alloc['texel_bytes']} texel bytes)" if alloc["mode"] == "budget" else ""
    console.print(
        f"{report.converted} converted, {report.reused} reused, {report.skipped} skipped, "
        + (f"{report.fallback} with their fallbacks only, " if report.fallback else "")
        + f"{report.failed} failed{extra}; wrote {report.layer} in {report.seconds or 0.0:.1f} s",
        highlight=False, soft_wrap=True,
    )
    if report.verify is not None:
        for m in report.verify["materials"]:
            if m.get("factored") and m.get("flip_factored") is not None:
                console.print(f"verify {m['path']}: FLIP factored {m['flip_factored']:.4f}, fallback {m['flip_fallback']:.4f}",
                              highlight=False)


@app.command()
def scene(
    scene_file: Path = typer.Argument(..., metavar="SCENE", help="The scene's root layer (.usda/.usdc/.usd)."),
    output: Path = typer.Option(..., "-o", "--output", help="Output folder (new root layer, materials/, report.json, .cache/)."),
    budget: str = typer.Option(None, "--budget", help="Texel bytes for all materials (e.g. 1500000, 512K, 4M): largest power-of-two resolution that fits."),
    resolution: int = typer.Option(None, "--resolution", min=2, max=MAX_RESOLUTION, help="Texels per side (materials may pin their own)."),
    verify: bool = typer.Option(False, "--verify", help="Render the result with the verifier into DIR/verify."),
    refine: bool = typer.Option(None, "--refine/--no-refine", help="Refine the factors with jaxopt (default on)."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Conversion cache (default DIR/.cache)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Conversion processes (1: in this process)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address for the conversions."),
    keep_fallback: bool = typer.Option(False, "--keep-fallback", help="Where the factorization is refused (it diverges, or renders worse than its own fallback), write an asset with the fitted fallbacks only and say so in the report, instead of refusing it."),
    smoothness: float = typer.Option(None, "--smoothness", help="Laplacian smoothness strength λ of every conversion (default: the fit's own, and on sparse scattered data the lower held-out error of it and 1e-3)."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
) -> None:
    """Convert only the measured materials that SCENE renders; write DIR/<scene>.usda overriding them."""
    from ..pipeline.scene import convert_scene

    with stage_progress(enabled=not as_json) as progress:
        report = convert_scene(
            scene_file, output, budget=parse_bytes(budget), resolution=resolution, refine=refine, verify=verify,
            cache_dir=cache_dir, workers=workers, scheduler=scheduler, progress=progress,
            keep_fallback=keep_fallback, smoothness=smoothness,
        )
    finish_run(report, as_json, print_summary)
