"""Will a fit fit in memory? An estimate of a run's peak, checked before the run starts.

The peak resident memory of ``usdbrdf convert`` grows with the texels of the
factor maps the log-space solve fits (the design matrix, the preconditioner
blocks and the CG vectors are all per texel) and with the size of a text
input (parsed into float64 arrays). Measured with ``/usr/bin/time -f %M``
on this 2-core machine, ``usdbrdf convert paper_white_rgb.bsdf --layout pgp
--no-refine --resolution R`` (two maps of R² texels, three channels):

    R = 32: 0.49 GB,  128: 0.55 GB,  256: 0.83 GB,  512: 1.99 GB

that is about 0.5 GB plus 3 KB per texel of factor map (the 256→512 step adds
1.16 GB for 393,216 more map texels). :func:`estimate_peak_bytes` takes
twice that per texel (the refinement, and layouts with more maps, add to it)
and :func:`check_memory` refuses a run whose estimate exceeds the memory
available now, before it reads the input.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import InputError

__all__ = ["BASE_BYTES", "BYTES_PER_MAP_TEXEL", "TEXT_INPUT_FACTOR", "estimate_peak_bytes", "available_bytes",
           "check_memory"]

#: Interpreter, libraries and a MERL table's arrays (measured 0.49 GB at 32²).
BASE_BYTES = 600 << 20
#: Per texel of factor map (measured 3 KB; twice that for the refinement and margin).
BYTES_PER_MAP_TEXEL = 6 << 10
#: Peak memory of a text input (CSV, ALTA) per byte of file (measured 8.4 on a 10 M-row CSV).
TEXT_INPUT_FACTOR = 9
_TEXT_SUFFIXES = (".csv", ".dat", ".txt")


def estimate_peak_bytes(map_texels: int, source: str | Path | None = None) -> int:
    """Estimated peak bytes of a conversion whose largest candidate has ``map_texels`` factor-map texels
    (summed over its factor textures), reading ``source``."""
    need = BASE_BYTES + BYTES_PER_MAP_TEXEL * int(map_texels)
    if source is not None:
        path = Path(source)
        try:
            size = path.stat().st_size
        except OSError:
            size = 0
        need += size * (TEXT_INPUT_FACTOR if path.suffix.lower() in _TEXT_SUFFIXES else 2)
    return need


def available_bytes() -> int | None:
    """Memory available to a new allocation now (Linux ``MemAvailable``), or None where it is not known."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(map_texels: int, source: str | Path | None = None, what: str = "this conversion") -> int:
    """The estimate of :func:`estimate_peak_bytes`; ``InputError`` (one line) when it exceeds what is available."""
    need = estimate_peak_bytes(map_texels, source)
    have = available_bytes()
    if have is not None and need > have:
        raise InputError(f"{what} needs about {need / 2**30:.1f} GiB of memory and {have / 2**30:.1f} GiB are "
                         "available; use a lower --resolution or free memory (nothing was written)")
    return need
