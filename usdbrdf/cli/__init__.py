"""The pipeline CLI: a thin layer over the Python API, one module per command.

User errors (:class:`usdbrdf.errors.UsdBrdfError`, ``OSError`` such as a
permission refused, and usage errors such as an unknown flag or a value out of
range) end as one line on stderr, printed literally, and exit code 2, never a
traceback or a multi-line panel. An interrupt (Ctrl-C) exits 130. numpy's
RuntimeWarnings are not printed (results are checked before they are written).
"""

from __future__ import annotations

import importlib
import re
import sys
import warnings

from ..errors import UsdBrdfError
from .app import app, console

__all__ = ["app", "main"]

_COMMAND_MODULES = ("info", "sample", "synth", "fit", "convert", "validate", "verify", "scene", "batch", "bench")

for _name in _COMMAND_MODULES:
    importlib.import_module(f"{__name__}.{_name}")


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    from rich.markup import escape
    from typer import Abort

    try:  # newer typer carries its own copy of click
        from typer._click.exceptions import ClickException, UsageError
    except ImportError:
        from click.exceptions import ClickException, UsageError

    def fail(message: str, code: int = 2):
        # the message is printed literally: a path with [brackets] is not Rich markup; a numpy scalar's repr
        # (np.float64(-1.0)) is shown as its number
        message = re.sub(r"np\.(?:float|int|uint|bool|str)_?\d*\(([^()]*)\)", r"\1", message)
        console.print(f"[bold red]usdbrdf: error:[/] {escape(message)}", highlight=False, soft_wrap=True)
        sys.exit(code)

    # numpy's floating-point RuntimeWarnings (overflow in a cast, invalid value in a division) are the library's
    # to handle: every result is checked before it is written, so on the command line they are noise
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    try:
        code = app(args=argv, standalone_mode=False, prog_name="usdbrdf")
    except (UsdBrdfError, OSError) as exc:  # a file the system refuses (permissions, space) is the user's too
        fail(" ".join(str(exc).split("\n")))
    except UsageError as exc:
        if type(exc).__name__ == "NoArgsIsHelpError" and exc.ctx is not None:  # a bare command: its help
            console.print(exc.ctx.get_help(), highlight=False, markup=False)
            sys.exit(2)
        command = exc.ctx.command_path if exc.ctx is not None else "usdbrdf"
        fail(f"{' '.join(exc.format_message().split())} (see '{command} --help')")
    except ClickException as exc:
        fail(" ".join(exc.format_message().split()))
    except Abort:
        fail("interrupted", 130)
    sys.exit(code if isinstance(code, int) else 0)
