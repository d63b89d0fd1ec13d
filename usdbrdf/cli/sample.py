"""`usdbrdf sample FILE --at PAIRS.csv -o OUT.csv`: evaluate a measurement at given direction pairs."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import about_file
from .app import app, console


@app.command()
def sample(
    file: Path = typer.Argument(..., help="Measurement file."),
    at: Path = typer.Option(..., "--at", help="CSV of direction pairs: wi_x,wi_y,wi_z,wo_x,wo_y,wo_z."),
    output: Path = typer.Option(..., "-o", "--output", help="Output CSV in the scattered-sample format."),
    format: str = typer.Option(None, "--format", help="Force the input format by name."),
) -> None:
    """Evaluate FILE with its format's own interpolation at the pairs of --at.

    Formats without an evaluation of their own (scattered samples, goniometer
    tables) are interpolated with usdbrdf.interpolate (k-nearest neighbours).
    """
    from .. import read
    from ..atomic import check_output_file
    from ..formats.scattered import read_direction_pairs, write_scattered
    from ..interpolate import with_interpolator

    check_output_file(output, inputs=[file, at])
    with about_file(file):
        brdf = with_interpolator(read(file, format=format))
    wi, wo = read_direction_pairs(at)
    values = brdf.evaluate(wi, wo)
    write_scattered(output, wi, wo, values, brdf.channels)
    console.print(f"wrote {len(wi)} samples of {file} to {output}")
