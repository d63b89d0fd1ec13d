"""`usdbrdf batch INPUTS... -o DIR`: many measurements to many assets, locally or on a Dask cluster."""

from __future__ import annotations

from pathlib import Path

import typer

from ..factor.layouts import MAX_RESOLUTION
from ..progress import stage_progress
from ..reports import BatchReport
from .app import app, console, finish_run

__all__ = ["batch", "print_summary"]


def print_summary(report: BatchReport) -> None:
    """The batch summary as a table (stderr)."""
    from rich.table import Table

    table = Table(title=f"usdbrdf batch → {report.output_dir}", title_justify="left")
    for col in ("input", "status", "res", "log_rmse", "seconds", "asset / error"):
        table.add_column(col, overflow="fold")
    for r in report.results:
        lr = r.get("log_rmse")
        sec = r.get("seconds")
        table.add_row(
            r["input"], r["status"], str(r.get("resolution", "")), "" if lr is None else f"{lr:.4g}",
            "" if sec is None else f"{sec:.1f}", r.get("asset") or r.get("error", ""),
        )
    console.print(table)
    console.print(
        f"{report.inputs} inputs: {report.converted} converted, {report.reused} reused, "
        + (f"{report.fallback} with their fallbacks only, " if report.fallback else "")
        + f"{report.failed} failed ({report.executor}, {report.seconds:.1f} s)",
        highlight=False,
    )


@app.command()
def batch(
    inputs: list[Path] = typer.Argument(..., help="Measurement files, folders (searched recursively) or manifests (.txt, .json)."),
    output: Path = typer.Option(..., "-o", "--output", help="Output folder: one asset folder per input, and .cache/."),
    workers: int = typer.Option(None, "--workers", min=1, help="Local worker processes (default: one per core; 1: in this process)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address, e.g. tcp://host:8786 (needs usdbrdf[dask])."),
    resolution: int = typer.Option(None, "--resolution", min=2, max=MAX_RESOLUTION, help="Texels per side (default: as convert, from the data; manifest entries may override)."),
    layout: str = typer.Option(None, "--layout", help="Factor layout as in convert: auto (the default: sums of lobes within --budget, judged by a probe render), a registered layout, or recommended (manifest entries may override)."),
    budget: int = typer.Option(None, "--budget", min=1, help="Texture budget in bytes per asset for --layout auto (default 100000)."),
    refine: bool = typer.Option(None, "--refine/--no-refine", help="Refine the factors with jaxopt (default on)."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Conversion cache (default DIR/.cache)."),
    fallbacks: str = typer.Option(None, "--fallbacks", help="Fitted fallbacks as in convert: preview, openpbr, "
                                                             "comma-separated (default both)."),
    keep_fallback: bool = typer.Option(None, "--keep-fallback", help="Where the factorization is refused (it diverges, or renders worse than its own fallback), write an asset with the fitted fallbacks only and say so in the report, instead of refusing it. (manifest entries may override)"),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
) -> None:
    """Convert every input; a failed input is reported and the rest go on (exit 1 if any failed)."""
    from ..pipeline.batch import run_batch
    from ..settings import parse_fallbacks

    with stage_progress(enabled=not as_json) as progress:
        report = run_batch(
            inputs, output, workers=workers, scheduler=scheduler, cache_dir=cache_dir,
            defaults={"resolution": resolution, "layout": layout, "refine": refine, "budget": budget,
                      "fallbacks": parse_fallbacks(fallbacks), "keep_fallback": keep_fallback},
            progress=progress,
        )
    finish_run(report, as_json, print_summary)
