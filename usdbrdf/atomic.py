"""Atomic file and folder writes: a failure leaves nothing half-written, and nothing the tool did not write is
replaced.

Every folder :func:`atomic_dir` writes holds :data:`OUTPUT_MARKER`. An existing
target is replaced only when it is such a folder (a previous output) or an
empty one; a file, a symlink, a folder with other contents, the current
folder or one of its parents is refused with an :class:`~usdbrdf.errors.InputError`
naming it, before anything is written.

Kill safety: the new folder is built beside the target under a temporary name
that records its writer (:data:`TEMP_OWNER`: host and process id). A previous
output is swapped with it in one ``renameat2(RENAME_EXCHANGE)`` call where the
system has it (Linux), so at every instant the target is either the old or the
new output. Elsewhere the swap is two renames; a kill between them leaves the
old output as ``.NAME.old``, which the next write to ``NAME`` puts back first.
Temporaries of writers that no longer run (same host, process gone) are
removed by the next write beside them; nothing else is touched.

Outputs get the modes the umask gives ordinary files (:func:`publish_modes`),
not the private 0600/0700 of temporary files.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import os
import shutil
import socket
import tempfile
from pathlib import Path

from .errors import InputError

__all__ = ["atomic_path", "atomic_dir", "check_output_dir", "check_output_file", "mark_output", "mark_file",
           "publish_modes", "OUTPUT_MARKER", "FILE_MARK", "TEMP_OWNER", "owner_line", "remove_dead_temporaries"]

#: File in every folder :func:`atomic_dir` writes: the mark of a folder the tool may replace.
OUTPUT_MARKER = ".usdbrdf-output"
#: File in a folder being written: ``host pid`` of its writer (removed before the folder is published).
TEMP_OWNER = ".usdbrdf-writing"


def check_output_dir(path: str | Path) -> None:
    """Refuse (``InputError``) to replace ``path`` unless it is new, an empty folder or a previous output."""
    path = Path(path)
    if str(path) in ("", "."):
        raise InputError(f"output folder {str(path)!r}: name a folder to write, not the current one")
    if path.is_symlink():
        raise InputError(f"{path}: the output is a symbolic link; name a real folder (it is not followed or replaced)")
    _check_place(path)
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


#: Bytes the temporaries beside an output add to its name (``.NAME.<8 random>.tmp`` and a suffix such as ``.usdz``).
_TEMP_NAME_OVERHEAD = 24


def _check_place(path: Path) -> None:
    """Refuse, before any work, an output that cannot be made: a parent that is a file, or a name too long for the
    file system once the temporary beside it adds its prefix and suffix."""
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{path}: {parent} is a file, not a folder; choose another output")
    try:
        limit = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        limit = 255
    if len(os.fsencode(path.name)) + _TEMP_NAME_OVERHEAD > limit:
        raise InputError(f"{path.name[:40]}…: an output name of {len(os.fsencode(path.name))} bytes; this file system "
                         f"takes {limit}, and the tool needs {_TEMP_NAME_OVERHEAD} of them for its temporary: "
                         "choose a shorter name")


#: How a single file the tool writes says so: the archive comment of a zip (.npz, .usdz), the first line of a CSV
#: after "# ". A file without it is the user's and is never replaced (a MERL .binary has no room for it).
FILE_MARK = "written by usdbrdf"


def mark_file(path: str | Path) -> None:
    """Put :data:`FILE_MARK` into a zip archive just written (its comment: no member moves, so a usdz keeps its
    alignment); CSV writers put it in their first line themselves."""
    import zipfile

    with zipfile.ZipFile(path, "a") as archive:
        archive.comment = FILE_MARK.encode("ascii")


def _is_marked(path: Path) -> bool:
    import zipfile

    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as archive:
                return archive.comment == FILE_MARK.encode("ascii")
        with open(path, "rb") as f:
            return f.readline(256).rstrip(b"\r\n") == f"# {FILE_MARK}".encode("ascii")
    except (OSError, zipfile.BadZipFile):
        return False


def check_output_file(path: str | Path, inputs=()) -> None:
    """Refuse (``InputError``), before any work, a file output that would replace an input (``inputs``: paths
    the command reads) or a file the tool did not write (:data:`FILE_MARK`), a folder, or a symbolic link."""
    path = Path(path)
    if path.is_symlink():
        raise InputError(f"{path}: the output is a symbolic link; name a real file (it is not followed or replaced)")
    _check_place(path)
    if not path.exists():
        return
    if path.is_dir():
        raise InputError(f"{path}: an existing folder, not a file; choose another output")
    for source in inputs:
        try:
            same = Path(source).exists() and os.path.samefile(source, path)
        except OSError:
            same = False
        if same:
            raise InputError(f"{path}: is the input {source}; write the output to another file")
    if not _is_marked(path):
        raise InputError(f"{path}: an existing file that usdbrdf did not write; it is not replaced: choose another "
                         "output or remove it")


def mark_output(folder: str | Path, note: str = "replaced whole by the next run into this folder") -> None:
    """Write :data:`OUTPUT_MARKER` into ``folder``: the tool wrote it and may replace it (``note`` says how)."""
    (Path(folder) / OUTPUT_MARKER).write_text(f"written by usdbrdf; {note}\n", encoding="utf-8")


def publish_modes(path: str | Path) -> None:
    """Give a file, or a folder and everything in it, the umask's ordinary modes (0666/0777 less the umask)."""
    mask = os.umask(0)
    os.umask(mask)
    path = Path(path)
    items = [path] + (list(path.rglob("*")) if path.is_dir() and not path.is_symlink() else [])
    for p in items:
        if not p.is_symlink():
            p.chmod((0o777 if p.is_dir() else 0o666) & ~mask)


def remove_dead_temporaries(folder: Path, pattern: str = ".*.tmp") -> None:
    """Remove the ``pattern`` folders in ``folder`` whose writer (:data:`TEMP_OWNER`) ran on this host and has ended:
    what killed runs left behind. A temporary without an owner file, or of a live writer, is left alone."""
    for tmp in Path(folder).glob(pattern):
        if tmp.is_dir() and not tmp.is_symlink() and _writer_gone(tmp):
            shutil.rmtree(tmp, ignore_errors=True)


def owner_line() -> str:
    """What a temporary's :data:`TEMP_OWNER` file holds: this writer's host and process id."""
    return f"{socket.gethostname()} {os.getpid()}\n"


def _writer_gone(folder: Path) -> bool:
    """Whether ``folder`` is a temporary of :func:`atomic_dir` whose writer ran on this host and has ended."""
    try:
        host, pid = (folder / TEMP_OWNER).read_text(encoding="utf-8").split()
        pid = int(pid)
    except (OSError, ValueError):
        return False  # not ours, or being set up right now
    if host != socket.gethostname() or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False  # alive, another user's
    return False


def _old_path(path: Path) -> Path:
    """Where the two-rename swap keeps the previous output of ``path`` for a moment."""
    return path.with_name(f".{path.name}.old")


def _recover(path: Path) -> None:
    """Undo what a killed run left beside ``path``: put a lone previous output back, remove dead temporaries."""
    old = _old_path(path)
    if not path.exists() and not path.is_symlink() and old.is_dir() and not old.is_symlink() \
            and (old / OUTPUT_MARKER).is_file():
        os.rename(old, path)
    remove_dead_temporaries(path.parent, f".{path.name}.*.tmp")


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one system call (Linux ``renameat2``); False where the system cannot."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):  # this system or file system cannot exchange
        return False
    raise OSError(err, os.strerror(err), str(b))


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
        if tmp.exists():
            publish_modes(tmp)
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
    _recover(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        (tmp / TEMP_OWNER).write_text(owner_line(), encoding="utf-8")
        yield tmp
        (tmp / TEMP_OWNER).unlink()
        mark_output(tmp)
        publish_modes(tmp)
        check_output_dir(path)  # again: the target may have changed while the output was made
        if path.exists():
            # the previous output, once swapped out to the temporary name, is this writer's to remove
            (path / TEMP_OWNER).write_text(owner_line(), encoding="utf-8")
            if not _exchange(tmp, path):
                old = _old_path(path)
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
