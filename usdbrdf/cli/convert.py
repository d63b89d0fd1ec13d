"""`usdbrdf convert FILE -o DIR`: measurement in, USD material asset out."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError, about_file
from ..factor.layouts import MAX_RESOLUTION, layout_names_help
from ..progress import stage_progress
from .app import app, console, emit_json


def parse_lods(text: str | None) -> list[int] | None:
    """``"32,64,128"`` → ``[32, 64, 128]`` with a clear error."""
    if not text:
        return None
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--lods {text!r}: expected comma-separated integers, e.g. 32,64,128") from None
    if not values or any(not 2 <= v <= MAX_RESOLUTION for v in values):
        raise InputError(f"--lods {text!r}: every resolution must be in [2, {MAX_RESOLUTION}]")
    return values


@app.command()
def convert(
    file: Path = typer.Argument(..., help="Measurement file."),
    output: Path = typer.Option(..., "-o", "--output", help="Asset folder to write (replaced whole, atomically)."),
    name: str = typer.Option(None, "--name", help="Asset and material name (default: from the file name)."),
    resolution: int = typer.Option(None, "--resolution", min=2, max=MAX_RESOLUTION,
                                   help="Texels per side of each factor map (default: 64 for dense data, 32 for "
                                        "sparse; auto tries its candidates at it, else at their own)."),
    layout: str = typer.Option(None, "--layout",
                               help="Factor layout (default auto: its candidates within --budget, the one --judge "
                                    f"scores best): {layout_names_help()}."),
    lods: str = typer.Option(None, "--lods", help="Resolution variants, e.g. 32,64,128."),
    usdz: bool = typer.Option(False, "--usdz", help="Also package the asset as DIR.usdz."),
    color_space: str = typer.Option(None, "--color-space", help="Working colour space: lin_rec709 (default) or acescg."),
    refine: bool = typer.Option(None, "--refine/--no-refine", help="Refine the factors with jaxopt (default on)."),
    smoothness: float = typer.Option(None, "--smoothness", help="Laplacian smoothness strength λ."),
    loss: str = typer.Option(None, "--loss", help="What the refinement minimises: render (default), log, cos or rel."),
    usd_format: str = typer.Option(None, "--usd-format", help="Layer format: usda (default) or usdc."),
    budget: int = typer.Option(None, "--budget", min=1, help="Texture budget in bytes for --layout auto (default 100000)."),
    format: str = typer.Option(None, "--format", help="Force the input format by name."),
    judge: str = typer.Option(None, "--judge",
                              help="What picks the auto layout and keeps a refinement: probe (FLIP of a small "
                                   "render of the default scene; the default) or held-out (render_rmse on "
                                   "held-out samples)."),
    fallbacks: str = typer.Option(None, "--fallbacks",
                                  help="Fitted fallbacks the asset carries: preview (UsdPreviewSurface, every "
                                       "renderer), openpbr (OpenPBR Surface for MaterialX renderers); comma-separated "
                                       "(default: preview,openpbr)."),
    keep_fallback: bool = typer.Option(False, "--keep-fallback", help="Where the factorization is refused (it diverges, or renders worse than its own fallback), write an asset with the fitted fallbacks only and say so in the report, instead of refusing it."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
) -> None:
    """Factorize FILE and write DIR/NAME.usda with DIR/textures/ (and optionally DIR.usdz).

    Options left out take the defaults of usdbrdf.settings.ConvertSettings."""
    from ..convert import convert_measurement
    from ..settings import parse_fallbacks

    chosen = parse_fallbacks(fallbacks)
    with about_file(file), stage_progress(enabled=not as_json) as progress:
        report = convert_measurement(
            file, output, name=name, layout=layout, resolution=resolution, smoothness=smoothness,
            refine=refine, loss=loss, lods=parse_lods(lods), color_space=color_space, file_format=usd_format,
            usdz=usdz, budget=budget, format=format, judge=judge, fallbacks=chosen, progress=progress,
            keep_fallback=keep_fallback or None,
        )
    if as_json:
        emit_json(report.to_dict())
        return
    fit = report.fit
    layer = Path(output) / report.asset["layer"]
    if report.fallback_only is not None:
        console.print(f"wrote {layer} with its fallbacks only: {report.fallback_only}", highlight=False)
        return
    console.print(
        f"wrote {layer} ({report.asset['texture_bytes']} texture bytes); "
        f"factored {fit.layout} {fit.resolution}² render_rmse {fit.render_rmse:.4g} "
        f"(held out {(fit.holdout_errors or {}).get('render_rmse', float('nan')):.4g}); "
        f"fallback UsdPreviewSurface log_rmse {report.preview.errors['log_rmse']:.4g}"
        + (f", OpenPBR log_rmse {report.openpbr.errors['log_rmse']:.4g}" if report.openpbr is not None else "")
    )
    if report.usdz is not None:
        console.print(f"packaged {report.usdz}")
