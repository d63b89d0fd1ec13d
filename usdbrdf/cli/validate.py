"""`usdbrdf validate ASSET [--json]`: run USD validation (usd-core's validators plus ours) on an asset."""

from __future__ import annotations

from pathlib import Path

import typer

from .app import app, console, emit_json


@app.command()
def validate(
    asset: Path = typer.Argument(..., help="USD asset: a .usda, .usdc, .usd or .usdz layer, or an asset folder holding one."),
    baseline: Path = typer.Option(None, "--baseline",
                                  help="The scene a conversion started from: report only what is not already there."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
) -> None:
    """Print validation errors and warnings; exit 1 when there are errors, 2 when the asset cannot be read."""
    from rich.markup import escape

    from ..usd.validate import validate_asset, without_baseline

    report = validate_asset(asset)
    hidden = None
    if baseline is not None:
        report, hidden = without_baseline(report, validate_asset(baseline))
    if as_json:
        doc = report.as_dict()
        if baseline is not None:
            doc.update(baseline=str(baseline), baseline_findings_left_out=hidden)
        emit_json(doc)
    else:
        for issue in report.issues:
            style = {"error": "bold red", "warning": "yellow"}.get(issue.severity, "dim")
            where = f" ({', '.join(issue.sites)})" if issue.sites else ""
            console.print(
                f"[{style}]{issue.severity}[/] " + escape(f"{issue.validator}.{issue.name}{where}: {issue.message}"),
                highlight=False,
                soft_wrap=True,
            )
        also = f" not in {baseline} ({hidden} of its findings left out)" if baseline is not None else ""
        console.print(
            escape(f"{asset}: {len(report.errors)} error(s), {len(report.warnings)} warning(s){also}"),
            highlight=False,
            soft_wrap=True,
        )
    if not report.ok:
        raise typer.Exit(1)
