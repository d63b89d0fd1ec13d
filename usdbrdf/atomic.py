"""Atomic file and folder writes: a failure leaves nothing half-written, and nothing the tool did not write is
replaced.

Every folder :func:`atomic_dir` writes holds :data:`OUTPUT_MARKER`. An existing
target is replaced only when it is such a folder (a previous output) or an
empty one; a file, a symlink, a folder with other contents, the current
folder or one of its parents is refused with an :class:`~usdbrdf.errors.InputError`
naming it, before anything is written.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from .errors import InputError

__all__ = ["atomic_path", "atomic_dir", "check_output_dir", "OUTPUT_MARKER"]

#: File in every folder :func:`atomic_dir` writes: the mark of a folder the tool may replace.
OUTPUT_MARKER = ".usdbrdf-output"


def check_output_dir(path: str | Path) -> None:
    """Refuse (``InputError``) to replace ``path`` unless it is new, an empty folder or a previous output."""
    path = Path(path)
    if str(path) in ("", "."):
        raise InputError(f"output folder {str(path)!r}: name a folder to write, not the current one")
    if path.is_symlink():
        raise InputError(f"{path}: the output is a symbolic link; name a real folder (it is not followed or replaced)")
    if not path.exists():
        return
    if not path.is_dir():
        raise InputError(f"{path}: an existing file, not an output folder; choose another -o (nothing was changed)")
    here = Path.cwd().resolve()
    target = path.resolve()
    if target == here or target in here.parents:
        raise InputError(f"{path}: is the current folder or contains it; choose a folder for the output")
    if (path / OUTPUT_MARKER).is_file():
        return
    if any(path.iterdir()):
        raise InputError(f"{path}: an existing folder that usdbrdf did not write (no {OUTPUT_MARKER}); it is not "
                         "replaced: choose a new or empty folder")


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``, else delete it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path):
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` whole, else it is removed.

    ``path`` must pass :func:`check_output_dir` (checked before and after the
    work); the written folder gets :data:`OUTPUT_MARKER`.
    """
    path = Path(path)
    check_output_dir(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        (tmp / OUTPUT_MARKER).write_text("written by usdbrdf; replaced whole by the next run into this folder\n",
                                         encoding="utf-8")
        check_output_dir(path)  # again: the target may have changed while the output was made
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
