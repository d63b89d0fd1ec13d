"""Errors that the CLI reports as one line and exit code 2 (bad input), never a traceback."""

from __future__ import annotations

import contextlib
from pathlib import Path

__all__ = ["UsdBrdfError", "InputError", "BrdfFormatError", "about_file", "check_utf8_path"]


class UsdBrdfError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(UsdBrdfError, ValueError):
    """The user gave something we cannot use (bad option value, missing file, ...)."""


class BrdfFormatError(InputError):
    """A measurement file is malformed.

    ``path`` names the file, ``where`` optionally a line, field or byte offset,
    and the message says what was wrong and what was expected.
    """

    def __init__(self, path: str | Path, message: str, where: str | None = None):
        self.path = str(path)
        self.where = where
        self.message = message
        loc = f"{self.path}" + (f" ({where})" if where else "")
        super().__init__(f"{loc}: {message}")


@contextlib.contextmanager
def about_file(path: str | Path):
    """Name ``path`` in every :class:`UsdBrdfError` raised inside that does not name it already.

    Deep in a fit, a message such as "fewer than 8 valid samples" knows no file;
    the command that read the file adds it, so a pipeline log says which input failed.
    """
    try:
        yield
    except UsdBrdfError as exc:
        if str(path) in str(exc) or _not_utf8(str(path)):
            raise  # named already, or a name that only the message's own rendering of it can show
        raise InputError(f"{path}: {exc}") from exc


def _not_utf8(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def check_utf8_path(path: str | Path, what: str) -> None:
    """Refuse a path whose name is not valid UTF-8 (bytes the file system allows, kept by Python as surrogate
    escapes): USD stores every path and string as UTF-8, so such a path could be neither recorded in an asset nor
    opened by one."""
    text = str(path)
    if _not_utf8(text):
        shown = text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
        raise InputError(f"{shown}: the {what} name is not valid UTF-8, which USD needs for every path it records; "
                         "rename it") from None
