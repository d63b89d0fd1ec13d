"""`usdbrdf fit FILE -o OUT.npz`: factorize a measurement and save the factorization."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from ..atomic import check_output_file
from ..convert import largest_map_texels
from ..factor.solve import check_backend
from ..settings import convert_settings
from ..reports import FitReport
from ..errors import InputError, about_file
from ..factor.layouts import MAX_RESOLUTION
from ..memory import check_memory
from ..progress import stage_progress
from .app import app, console, emit_json


def run_fit(brdf, layout: str, resolution: int, smoothness: float | None, refine: bool, loss: str,
            backend: str, budget: int | None, progress):
    """Factorize (and optionally refine) with the CLI's defaults: the work of `usdbrdf fit`."""
    from ..factor import DEFAULT_SMOOTHNESS, factorize

    smoothness = DEFAULT_SMOOTHNESS if smoothness is None else smoothness

    def whole(stage: str, fraction: float) -> None:  # one bar for the whole solve
        progress("factorize", fraction)

    if layout == "auto":
        from ..factor.auto import auto_factorize

        assert budget is not None, "fit() refuses --layout auto without --budget before reading the file"
        fac, table = auto_factorize(brdf, budget_bytes=budget, smoothness=smoothness, backend=backend,
                                    progress=whole)
        fac.diagnostics["auto"] = table
    else:
        fac = factorize(brdf, layout=layout, resolution=resolution, smoothness=smoothness, backend=backend,
                        progress=whole)
    if refine:
        from ..factor.refine import refine as refine_fn

        progress("refine", 0.0)
        fac = refine_fn(fac, brdf, loss=loss)
        progress("refine", 1.0)
    return fac


@app.command()
def fit(
    file: Path = typer.Argument(..., help="Measurement file."),
    output: Path = typer.Option(..., "-o", "--output", help="Output factorization (.npz, with its JSON metadata inside)."),
    layout: str = typer.Option("pqp", "--layout", help="Factor layout: pqp, pq, pgp, pqp+s, or auto."),
    resolution: int = typer.Option(64, "--resolution", min=2, max=MAX_RESOLUTION, help="Texels per side of each factor map."),
    smoothness: float = typer.Option(None, "--smoothness", help="Laplacian smoothness strength λ (default: the library's)."),
    refine: bool = typer.Option(False, "--refine/--no-refine", help="Refine with jaxopt LBFGS on what the GPU computes."),
    loss: str = typer.Option("log", "--loss", help="Refinement error: log, cos or rel."),
    backend: str = typer.Option("auto", "--backend", help="Linear solver backend: auto, jax or scipy."),
    budget: int = typer.Option(None, "--budget", help="Texture budget in bytes for --layout auto."),
    format: str = typer.Option(None, "--format", help="Force the input format by name."),
    as_json: bool = typer.Option(False, "--json", help="Print the fit report as JSON on stdout."),
) -> None:
    """Factorize FILE by homomorphic factorization and save the factors."""
    from .. import read

    if not output.name.endswith(".npz"):
        raise InputError(f"{output}: the factorization is written as .npz")
    check_output_file(output, inputs=[file])
    convert_settings(layout=layout, resolution=resolution, smoothness=smoothness, loss=loss, budget=budget,
                     format=format)  # each option checked as convert checks it
    if loss != "log" and not refine:
        raise InputError(f"--loss {loss}: the loss is the refinement's; add --refine (or leave --loss out)")
    check_backend(backend, "--backend")
    if layout == "auto" and budget is None:
        raise InputError("--layout auto needs --budget BYTES")
    check_memory(largest_map_texels(layout, resolution), file, f"fitting {file}")
    t0 = time.perf_counter()
    with about_file(file), stage_progress(enabled=not as_json) as progress:
        brdf = read(file, format=format)
        fac = run_fit(brdf, layout, resolution, smoothness, refine, loss, backend, budget, progress)
    fac.save(output)
    report = FitReport.of(brdf, fac, time.perf_counter() - t0)
    report.output = str(output)
    if as_json:
        emit_json(report.to_dict())
    else:
        console.print(
            f"{report.layout} {report.resolution}²: log_rmse {report.log_rmse:.4g}, cos_nrmse {report.cos_nrmse:.4g}, "
            f"rel_rmse {report.rel_rmse:.4g} in {report.fit_seconds:.2f} s → {output}"
        )
