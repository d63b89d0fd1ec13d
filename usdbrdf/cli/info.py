"""`usdbrdf info FILE [--json]`: what a measurement file holds."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from ..errors import about_file
from .app import app, console, emit_json


@app.command()
def info(
    file: Path = typer.Argument(..., help="Measurement file (MERL .binary, RGL .bsdf, UTIA .bin, ALTA .dat, CSV, NPZ)."),
    format: str = typer.Option(None, "--format", help="Force a format by name instead of detecting it."),
    as_json: bool = typer.Option(False, "--json", help="Print the facts as JSON on stdout."),
) -> None:
    """Format, sample counts, channels, isotropy, value range and the albedo at normal incidence."""
    from .. import read
    from ..analysis import describe

    with about_file(file):
        facts = describe(read(file, format=format))
    if as_json:
        emit_json(facts)
        return
    table = Table(title=str(file), show_header=False)
    for key, value in facts.items():
        if key == "format_details":
            continue
        if isinstance(value, float):
            value = f"{value:.6g}"
        elif isinstance(value, list) and value and isinstance(value[0], float):
            value = ", ".join(f"{v:.4g}" for v in value)
        table.add_row(key, str(value))
    console.print(table)
