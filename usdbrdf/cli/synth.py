"""`usdbrdf synth MODEL [--param k=v ...] -o FILE`: write an analytic BRDF as a measurement file."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError
from .app import app, console


#: Most samples ``synth`` writes: 10 million rows are about 1.3 GB of CSV, more than any measurement holds.
MAX_SYNTH_SAMPLES = 10_000_000


def parse_params(items: list[str] | None) -> dict[str, str]:
    """``["k=v", ...]`` → ``{"k": "v"}`` with a clear error for a malformed item."""
    params: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--param {item!r}: expected KEY=VALUE")
        params[key.strip()] = value.strip()
    return params


@app.command()
def synth(
    model: str = typer.Argument(..., help="Model name: lambert, ggx, beckmann, ashikhmin-shirley, ward, blinn-phong, abc."),
    output: Path = typer.Option(..., "-o", "--output", help="Output file: .binary (MERL table) or .csv/.npz (scattered)."),
    param: list[str] = typer.Option(None, "--param", help="Model parameter KEY=VALUE (repeatable); rgb as r,g,b."),
    samples: int = typer.Option(100_000, "--samples", min=1, max=MAX_SYNTH_SAMPLES,
                                help=f"Number of scattered samples (.csv/.npz only; at most {MAX_SYNTH_SAMPLES:,})."),
    scheme: str = typer.Option("uniform", "--scheme", help="Scattered sampling: uniform, random or fibonacci."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed for random sampling (>= 0)."),
) -> None:
    """Evaluate an analytic model and write it as MERL .binary or as scattered samples."""
    from ..analytic import as_measurement, make_model, sample_pairs
    from ..atomic import check_output_file
    from ..formats import write_measurement

    check_output_file(output)
    brdf_model = make_model(model, **parse_params(param))
    suffix = output.name.lower()
    if suffix.endswith(".binary"):
        from ..formats.merl import write_merl

        write_merl(brdf_model, output)
        console.print(f"wrote MERL table of {model} to {output}")
        return
    wi, wo = sample_pairs(samples, scheme=scheme, seed=seed)
    write_measurement(as_measurement(brdf_model, wi, wo, source_name=model), output)
    console.print(f"wrote {len(wi)} {scheme} samples of {model} to {output}")
