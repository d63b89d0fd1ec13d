"""`usdbrdf fit FILE -o OUT.npz`: factorize a measurement and save the factorization.

The fit is the one ``convert`` makes (:class:`usdbrdf.factor.FitPlan` of the same settings and defaults);
``fit`` saves it as a factorization file instead of writing an asset.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from ..atomic import check_output_file
from ..errors import InputError, about_file
from ..factor.layouts import MAX_RESOLUTION, layout_names_help
from ..memory import check_memory
from ..progress import stage_progress
from ..reports import FitReport
from .app import app, console, emit_json


@app.command()
def fit(
    file: Path = typer.Argument(..., help="Measurement file."),
    output: Path = typer.Option(..., "-o", "--output", help="Output factorization (.npz, with its JSON metadata inside)."),
    layout: str = typer.Option(None, "--layout", help=f"Factor layout (default auto, as convert): {layout_names_help()}."),
    resolution: int = typer.Option(None, "--resolution", min=2, max=MAX_RESOLUTION,
                                   help="Texels per side of each factor map (default: as convert)."),
    smoothness: float = typer.Option(None, "--smoothness", help="Laplacian smoothness strength λ (default: the library's)."),
    refine: bool = typer.Option(None, "--refine/--no-refine", help="Refine every texture jointly with jaxopt (default on)."),
    loss: str = typer.Option(None, "--loss", help="What the refinement minimises: render (default), log, cos or rel."),
    backend: str = typer.Option("auto", "--backend", help="Linear solver backend: auto, jax or scipy."),
    budget: int = typer.Option(None, "--budget", help="Texture budget in bytes (auto's; default 100000)."),
    color_space: str = typer.Option(None, "--color-space", help="Working colour space: lin_rec709 (default) or acescg."),
    judge: str = typer.Option(None, "--judge", help="What picks the auto layout and keeps a refinement: probe "
                                                    "(default) or held-out."),
    format: str = typer.Option(None, "--format", help="Force the input format by name."),
    as_json: bool = typer.Option(False, "--json", help="Print the fit report as JSON on stdout."),
) -> None:
    """Factorize FILE by homomorphic factorization and save the factors (the fit convert makes)."""
    from .. import read
    from ..color import in_working_space
    from ..convert import fit_judged
    from ..factor import FitPlan

    if not output.name.endswith(".npz"):
        raise InputError(f"{output}: the factorization is written as .npz")
    check_output_file(output, inputs=[file])
    plan = FitPlan.of(layout=layout, resolution=resolution, smoothness=smoothness, refine=refine, loss=loss,
                      budget=budget, color_space=color_space, judge=judge, format=format, backend=backend)
    if loss is not None and not plan.settings.refine:
        raise InputError(f"--loss {loss}: the loss is the refinement's; leave out --no-refine (or --loss)")
    check_memory(plan.largest_map_texels(), file, f"fitting {file}")
    t0 = time.perf_counter()
    with about_file(file), stage_progress(enabled=not as_json) as progress:
        brdf = in_working_space(read(file, format=format), plan.settings.color_space)
        fac, _ = fit_judged(plan, brdf, progress=progress)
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
