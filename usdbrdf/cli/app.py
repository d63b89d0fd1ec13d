"""The Typer application that every command module registers on."""

from __future__ import annotations

import sys

import typer

from ..progress import console  # noqa: F401  (human-readable output on stderr; --json on stdout)

app = typer.Typer(
    name="usdbrdf",
    help="Measured BRDFs to real-time USD material assets (homomorphic factorization).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def emit_json(obj) -> None:
    """Write a report as JSON on stdout."""
    from ..jsonable import report_json

    sys.stdout.write(report_json(obj))


def finish_run(report, as_json: bool, print_summary) -> None:
    """End a command that converts many inputs: the report as JSON on stdout (``--json``) or its summary on
    stderr; exit 1 when any input failed (``report.failed``)."""
    if as_json:
        emit_json(report.to_dict())
    else:
        print_summary(report)
    if report.failed:
        raise typer.Exit(1)


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"usdbrdf {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Measured BRDFs to real-time USD material assets (homomorphic factorization)."""
