"""The pipeline CLI: a thin layer over the Python API, one module per command.

User errors (:class:`usdbrdf.errors.UsdBrdfError`, and ``OSError`` such as a
permission refused) end as one line on stderr, printed literally, and exit
code 2, never a traceback.
"""

from __future__ import annotations

import importlib
import sys

from ..errors import UsdBrdfError
from .app import app, console

__all__ = ["app", "main"]

_COMMAND_MODULES = ("info", "sample", "synth", "fit", "convert", "validate", "verify", "scene", "batch", "bench")

for _name in _COMMAND_MODULES:
    importlib.import_module(f"{__name__}.{_name}")


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    from rich.markup import escape

    try:
        app(args=argv, standalone_mode=True)
    except (UsdBrdfError, OSError) as exc:  # a file the system refuses (permissions, space) is the user's too
        # the message is printed literally: a path with [brackets] is not Rich markup
        console.print(f"[bold red]usdbrdf: error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        sys.exit(2)
