"""Measured-BRDF file formats behind one registry.

Each format is one module that calls :func:`register_format` with a
:class:`FormatSpec`. :func:`read_measurement` picks the format by magic bytes
first (a sniff function of each format looks at the file's first bytes), then
by extension; adding a format is a new module and its name in :func:`_load_builtin`'s list (formats
load on first use).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..errors import BrdfFormatError, InputError
from ..samples import MeasuredBrdf

__all__ = ["FormatSpec", "register_format", "formats", "find_format", "read_measurement", "write_measurement"]

HEAD_BYTES = 64


@dataclass(frozen=True)
class FormatSpec:
    """One file format.

    ``sniff(head: bytes) -> bool`` says whether the file's first bytes are of
    this format (None when the format has no magic); ``read(path, **options)``
    returns a :class:`MeasuredBrdf`; ``write(brdf, path, **options)`` is
    optional.
    """

    name: str
    extensions: tuple[str, ...]
    read: Callable[..., MeasuredBrdf]
    sniff: Callable[[bytes], bool] | None = None
    write: Callable[..., None] | None = None
    description: str = ""
    options: dict = field(default_factory=dict)


_REGISTRY: dict[str, FormatSpec] = {}


def register_format(spec: FormatSpec) -> FormatSpec:
    """Add a format to the registry (a later registration of the same name replaces it)."""
    _REGISTRY[spec.name] = spec
    return spec


def formats() -> dict[str, FormatSpec]:
    """All registered formats by name."""
    _load_builtin()
    return dict(_REGISTRY)


def _ext(path: Path) -> str:
    name = path.name.lower()
    for spec in _REGISTRY.values():
        for ext in spec.extensions:
            if name.endswith(ext):
                return ext
    return path.suffix.lower()


def find_format(path: str | Path, format: str | None = None) -> FormatSpec:
    """The format of ``path``: by name if given, else by magic bytes, else by extension."""
    _load_builtin()
    path = Path(path)
    if format is not None:
        if format not in _REGISTRY:
            raise InputError(f"unknown format {format!r}; known: {', '.join(sorted(_REGISTRY))}")
        return _REGISTRY[format]
    head = b""
    if path.is_file():
        with open(path, "rb") as f:
            head = f.read(HEAD_BYTES)
    for spec in _REGISTRY.values():
        if spec.sniff is not None and head and spec.sniff(head):
            return spec
    ext = _ext(path)
    for spec in _REGISTRY.values():
        if ext in spec.extensions:
            return spec
    known = ", ".join(f"{s.name} ({'/'.join(s.extensions)})" for s in _REGISTRY.values())
    raise BrdfFormatError(path, f"unrecognised measurement format (extension {ext or 'none'!r}); known: {known}")


def read_measurement(path: str | Path, format: str | None = None, **options) -> MeasuredBrdf:
    """Read a measurement file into a :class:`MeasuredBrdf`."""
    from ..samples import check_measurement_file

    path = Path(path)
    check_measurement_file(path)
    spec = find_format(path, format)
    return spec.read(path, **options)


def write_measurement(brdf: MeasuredBrdf, path: str | Path, format: str | None = None, **options) -> Path:
    """Write a measurement in a format that supports writing (chosen by name or by extension)."""
    _load_builtin()
    path = Path(path)
    if format is None:
        ext = _ext(path)
        matches = [s for s in _REGISTRY.values() if ext in s.extensions and s.write is not None]
        if not matches:
            writable = ", ".join(f"{s.name} ({'/'.join(s.extensions)})" for s in _REGISTRY.values() if s.write)
            raise InputError(f"{path}: cannot write extension {ext!r}; writable: {writable}")
        spec = matches[0]
    else:
        spec = find_format(path, format)
    if spec.write is None:
        raise InputError(f"format {spec.name!r} cannot be written")
    spec.write(brdf, path, **options)
    return path


_LOADED = False


def _load_builtin() -> None:
    """Import the built-in format modules once (each registers itself)."""
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    import importlib

    for name in ("merl", "rgl", "utia", "alta", "scattered"):
        importlib.import_module(f"{__name__}.{name}")
