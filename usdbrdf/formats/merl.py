"""MERL isotropic BRDF tables (``.binary``, Matusik et al. 2003): read and write.

File layout (little-endian): three int32 dims (90, 90, 180) for
(theta_h, theta_d, phi_d), then 3 × 1,458,000 float64 in channel planes R, G, B.
Cell (k, j, m) of a plane sits at flat index m + 180·j + 16200·k. Stored value
× channel scale (R 1/1500, G 1.15/1500, B 1.66/1500) is the BRDF in 1/sr; a
negative stored value means "not measured".

Binning (the half/difference angles of :func:`usdbrdf.geometry.rusinkiewicz`):

* theta_h: bin k holds edge_k <= theta_h < edge_k+1 with
  edge_k = (k/90)²·π/2, i.e. MERL's floor(sqrt(theta_h/(π/2))·90), evaluated
  against exact edges so that a value on an edge always lands in the upper
  bin; clamped to 0..89 (theta_h >= π/2 → 89).
* theta_d: bin j holds j·π/180 <= theta_d < (j+1)·π/180, clamped to 0..89.
* phi_d: folded into [0, π) (reciprocity: swapping wi and wo turns phi_d into
  phi_d + π), bin m holds m·π/180 <= phi_d < (m+1)·π/180, clamped to 0..179.

Choices this module makes (the format itself does not):

* Cell centres: theta_h = ((k + 0.5)/90)²·π/2 (the middle of the bin in the
  square-root domain the bins are uniform in), theta_d = (j + 0.5)·π/180,
  phi_d = (m + 0.5)·π/180, phi_h = 0.
* Weights: the 4D solid-angle measure of each cell, the measure of all the
  direction pairs that look the cell up. With
  dω_i dω_o = 4 cosθ_d sinθ_h sinθ_d dθ_h dφ_h dθ_d dφ_d, integrated over the
  cell's theta_h and theta_d intervals, over φ_h ∈ [0, 2π) (isotropy) and over
  both phi_d intervals the fold maps onto it (m·π/180 and m·π/180 + π):
  w = 4 · 2π · (cos a_h − cos b_h) · (sin² b_d − sin² a_d)/2 · 2·(π/180),
  in sr². The weights of all cells sum to 8π² (every pair with the half vector
  above the horizon); they are not clipped at the horizon.
* Validity: a sample is valid where the cell was measured (all three stored
  values >= 0) and its centre pair has wi.z > 0 and wo.z > 0. Missing cells
  carry NaN in ``values``.
* Missing cells in the evaluator: the lookup returns the nearest measured cell
  along theta_h in the same (theta_d, phi_d) column, nearest by the angle
  between cell centres (ties go to the smaller theta_h); 0 where the whole
  column is missing. This keeps renders free of black holes while every
  measured cell is returned exactly as stored.
* Writing: missing cells are written as the stored value −1, cells whose
  centre pair lies below the horizon as 0; a table is stored so that reading
  it back gives every representable value bit for bit, and a MeasuredBrdf
  read from a MERL file is written back byte for byte.
"""

from __future__ import annotations

import math
import struct
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import BrdfFormatError, InputError
from ..geometry import from_spherical, normalize, reflect, rotate_about_y, rusinkiewicz
from ..samples import MeasuredBrdf, SourceInfo, as_evaluator, file_sha256, rgb_columns
from . import FormatSpec, register_format

__all__ = [
    "MERL_DIMS",
    "MERL_CELLS",
    "MERL_SCALES",
    "MERL_MISSING_VALUE",
    "merl_theta_h_index",
    "merl_theta_d_index",
    "merl_phi_d_index",
    "merl_index",
    "merl_cell_angles",
    "merl_cell_directions",
    "merl_cell_weights",
    "MerlLookup",
    "read_merl_table",
    "read_merl",
    "write_merl_table",
    "write_merl",
    "sniff_merl",
]

#: Table resolution (theta_h, theta_d, phi_d).
MERL_DIMS = (90, 90, 180)
#: Cells per channel plane.
MERL_CELLS = 90 * 90 * 180
#: Stored value × scale = BRDF in 1/sr, per channel R, G, B (as MERL's BRDFRead.cpp).
MERL_SCALES = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])
#: Stored value written for a cell that was not measured.
MERL_MISSING_VALUE = -1.0

_HEADER = struct.pack("<3i", *MERL_DIMS)
_HEADER_BYTES = 12
_DATA_BYTES = 3 * MERL_CELLS * 8
_FILE_BYTES = _HEADER_BYTES + _DATA_BYTES
_CHANNELS = ("R", "G", "B")

# Bin edges in radians; bin k is [edge_k, edge_k+1).
_TH_EDGES = (np.arange(91) / 90.0) ** 2 * (math.pi / 2)
_TD_EDGES = np.arange(91) * (math.pi / 180)
_PD_EDGES = np.arange(181) * (math.pi / 180)


# --- binning ----------------------------------------------------------------------------


def _bin(edges: np.ndarray, x, count: int) -> np.ndarray:
    """Index k with edges[k] <= x < edges[k+1], clamped to 0..count-1 (NaN → count-1)."""
    k = np.searchsorted(edges, np.asarray(x, dtype=np.float64), side="right") - 1
    return np.clip(k, 0, count - 1).astype(np.int64)


def merl_theta_h_index(theta_h) -> np.ndarray:
    """theta_h bin (radians → 0..89): floor(sqrt(theta_h/(π/2))·90), exact at the edges (k/90)²·π/2."""
    return _bin(_TH_EDGES, theta_h, 90)


def merl_theta_d_index(theta_d) -> np.ndarray:
    """theta_d bin (radians → 0..89): floor(theta_d/(π/2)·90), exact at the edges j·π/180."""
    return _bin(_TD_EDGES, theta_d, 90)


def merl_phi_d_index(phi_d) -> np.ndarray:
    """phi_d bin (radians, any range → 0..179): phi_d folded into [0, π), then floor(phi_d/π·180)."""
    folded = np.mod(np.asarray(phi_d, dtype=np.float64), math.pi)
    return _bin(_PD_EDGES, folded, 180)


def merl_index(wi, wo) -> np.ndarray:
    """Flat cell index phi_d + 180·theta_d + 16200·theta_h of direction pairs (N, 3) × (N, 3) → (N,).

    Directions need not be unit length; pairs below the horizon get the index
    of their half/difference angles like any other (callers mask them).
    """
    wi = normalize(np.asarray(wi, dtype=np.float64).reshape(-1, 3))
    wo = normalize(np.asarray(wo, dtype=np.float64).reshape(-1, 3))
    theta_h, _, theta_d, phi_d = rusinkiewicz(wi, wo)
    return (merl_theta_h_index(theta_h) * 90 + merl_theta_d_index(theta_d)) * 180 + merl_phi_d_index(phi_d)


# --- cell geometry ----------------------------------------------------------------------


def merl_cell_angles() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell-centre angles in radians: theta_h (90,) = ((k+0.5)/90)²·π/2, theta_d (90,), phi_d (180,) = (k+0.5)·π/180."""
    theta_h = ((np.arange(90) + 0.5) / 90.0) ** 2 * (math.pi / 2)
    theta_d = (np.arange(90) + 0.5) * (math.pi / 180)
    phi_d = (np.arange(180) + 0.5) * (math.pi / 180)
    return theta_h, theta_d, phi_d


def _readonly(*arrays):
    for a in arrays:
        a.setflags(write=False)
    return arrays


@lru_cache(maxsize=1)
def _cell_directions() -> tuple[np.ndarray, np.ndarray]:
    # from_rusinkiewicz with phi_h = 0, separated: d(theta_d, phi_d) on its 90 × 180 grid, rotated about y by
    # each of the 90 theta_h (the same arithmetic, bit for bit, at a tenth of the time of 1.458 M trig calls)
    theta_h, theta_d, phi_d = merl_cell_angles()
    d = from_spherical(theta_d[:, None], phi_d[None, :]).reshape(1, -1, 3)
    wi = rotate_about_y(d, theta_h[:, None])
    h = from_spherical(theta_h, np.zeros_like(theta_h))[:, None, :]
    wo = reflect(wi, h)
    return _readonly(np.ascontiguousarray(wi.reshape(-1, 3)), np.ascontiguousarray(wo.reshape(-1, 3)))


def merl_cell_directions() -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre direction pairs (wi, wo), each (1,458,000, 3), in file order, phi_h = 0 (read-only, cached)."""
    return _cell_directions()


@lru_cache(maxsize=1)
def _cell_weights() -> np.ndarray:
    a_h, b_h = _TH_EDGES[:-1], _TH_EDGES[1:]
    a_d, b_d = _TD_EDGES[:-1], _TD_EDGES[1:]
    # cos a − cos b and sin² b − sin² a in forms without cancellation.
    w_h = 2.0 * np.sin(0.5 * (a_h + b_h)) * np.sin(0.5 * (b_h - a_h))
    w_d = 0.5 * np.sin(b_d - a_d) * np.sin(b_d + a_d)
    w_p = 2.0 * (math.pi / 180)
    w = 4.0 * (2.0 * math.pi) * w_p * w_h[:, None, None] * w_d[None, :, None] * np.ones(180)
    return _readonly(np.ascontiguousarray(w.ravel()))[0]


def merl_cell_weights() -> np.ndarray:
    """4D solid-angle measure of each cell in sr², (1,458,000,), file order; sums to 8π² (see module doc)."""
    return _cell_weights()


@lru_cache(maxsize=1)
def _centre_above_horizon() -> np.ndarray:
    wi, wo = _cell_directions()
    return _readonly((wi[:, 2] > 0) & (wo[:, 2] > 0))[0]


# --- the lookup -------------------------------------------------------------------------


def _fill_along_theta_h(table: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """(N, 3) cell values with each missing cell replaced by the nearest measured one along theta_h (0 if none)."""
    if not missing.any():
        return np.ascontiguousarray(table.reshape(3, -1).T)
    centres = merl_cell_angles()[0]
    measured = ~missing.reshape(90, -1)  # (theta_h, column)
    k = np.arange(90)[:, None]
    prev = np.maximum.accumulate(np.where(measured, k, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(measured, k, 90)[::-1], axis=0)[::-1]
    inf = np.inf
    centres_ext = np.concatenate([centres, [inf]])
    d_prev = np.where(prev >= 0, centres[:, None] - centres[np.maximum(prev, 0)], inf)
    d_next = np.where(nxt < 90, centres_ext[nxt] - centres[:, None], inf)
    src = np.where(d_prev <= d_next, prev, nxt)
    none = (prev < 0) & (nxt >= 90)
    cols = np.broadcast_to(np.arange(measured.shape[1]), src.shape)
    flat_src = np.where(none, 0, src) * measured.shape[1] + cols
    values = table.reshape(3, -1).T[flat_src.ravel()]
    values[none.ravel()] = 0.0
    return np.ascontiguousarray(values)


class MerlLookup:
    """The MERL evaluator: nearest-cell lookup of a table at arbitrary direction pairs.

    Built from the stored file values (3, 90, 90, 180) (file units: BRDF ÷
    channel scale, negative = missing), which it keeps so that a table read
    from a file is written back byte for byte. Calling it with wi, wo (N, 3)
    gives (N, 3) in 1/sr: the value of the cell the pair falls in, as MERL's
    own lookup code bins it; 0 where wi.z <= 0 or wo.z <= 0; NaN for
    non-finite directions; for a missing cell the nearest measured cell along
    theta_h (see the module doc).
    """

    def __init__(self, stored: np.ndarray):
        stored = np.array(stored, dtype=np.float64).reshape((3,) + MERL_DIMS)
        if not np.all(np.isfinite(stored)):
            raise InputError("MerlLookup: stored values must be finite")
        stored.setflags(write=False)
        self.stored = stored
        self.missing = np.any(stored < 0, axis=0)
        self.missing.setflags(write=False)
        self._filled = _fill_along_theta_h(self._scaled(), self.missing)

    @classmethod
    def from_table(cls, table, missing=None) -> "MerlLookup":
        """A lookup of a table (3, 90, 90, 180) in 1/sr; ``missing`` (90, 90, 180) marks cells not measured."""
        return cls(_to_stored(table, missing))

    def _scaled(self) -> np.ndarray:
        return self.stored * MERL_SCALES[:, None, None, None]

    @property
    def table(self) -> np.ndarray:
        """The BRDF table (3, 90, 90, 180) in 1/sr: stored × scale, NaN at missing cells."""
        t = self._scaled()
        t[:, self.missing] = np.nan
        return t

    def __call__(self, wi, wo) -> np.ndarray:
        wi = np.asarray(wi, dtype=np.float64).reshape(-1, 3)
        wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
        finite = np.all(np.isfinite(wi), axis=1) & np.all(np.isfinite(wo), axis=1)
        index = merl_index(np.where(finite[:, None], wi, 0.0), np.where(finite[:, None], wo, 0.0))
        out = self._filled[index]
        out[(wi[:, 2] <= 0) | (wo[:, 2] <= 0)] = 0.0
        out[~finite] = np.nan
        return out


# --- reading ----------------------------------------------------------------------------


def sniff_merl(head: bytes) -> bool:
    """True where the first bytes are the MERL dims header (90, 90, 180) as little-endian int32."""
    return head[:_HEADER_BYTES] == _HEADER


def _cell_name(flat: int) -> str:
    c, rest = divmod(int(flat), MERL_CELLS)
    k, rest = divmod(rest, 16200)
    j, m = divmod(rest, 180)
    return f"channel {_CHANNELS[c]}, theta_h {k}, theta_d {j}, phi_d {m}"


def _parse(path: Path) -> np.ndarray:
    """Validated stored values (3, 90, 90, 180) of a MERL file, file units."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(_HEADER_BYTES)
            data = f.read(_DATA_BYTES + 1) if size == _FILE_BYTES else b""
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if size < _HEADER_BYTES:
        raise BrdfFormatError(
            path, f"truncated: {size} bytes, shorter than the 12-byte dims header (3 int32: 90, 90, 180)", "byte 0"
        )
    dims = struct.unpack("<3i", head)
    if dims != MERL_DIMS:
        if struct.unpack(">3i", head) == MERL_DIMS:
            raise BrdfFormatError(path, "dims header is big-endian; MERL files are little-endian", "header")
        if any(d <= 0 for d in dims):
            raise BrdfFormatError(
                path, f"impossible dims {dims} in the header (sizes must be positive); expected {MERL_DIMS}", "header"
            )
        implied = 3 * 8 * math.prod(dims)
        raise BrdfFormatError(
            path,
            f"dims header {dims} is not the MERL layout {MERL_DIMS} (theta_h, theta_d, phi_d); "
            f"it implies {implied:,} bytes of data, the file has {size - _HEADER_BYTES:,}",
            "header",
        )
    body = size - _HEADER_BYTES
    if body < _DATA_BYTES:
        raise BrdfFormatError(
            path,
            f"truncated: {body} bytes of data after the header, expected {_DATA_BYTES} "
            f"(3 × {MERL_CELLS:,} float64)",
            f"byte {size}",
        )
    if body > _DATA_BYTES:
        raise BrdfFormatError(
            path,
            f"file too long: {body - _DATA_BYTES} bytes after the {_DATA_BYTES} bytes of data "
            f"(expected {_FILE_BYTES} bytes in all)",
            f"byte {_FILE_BYTES}",
        )
    if len(data) != _DATA_BYTES:  # the file changed while we read it
        raise BrdfFormatError(path, f"read {len(data)} bytes of data, expected {_DATA_BYTES}", f"byte {_HEADER_BYTES}")
    stored = np.frombuffer(data, dtype="<f8").astype(np.float64)
    bad = ~np.isfinite(stored)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        kinds = "/".join(k for k, hit in (("NaN", np.isnan(stored).any()), ("Inf", np.isinf(stored).any())) if hit)
        raise BrdfFormatError(
            path,
            f"{int(bad.sum())} non-finite value(s) ({kinds}) in the data; first at {_cell_name(first)}; "
            "expected finite values (negative for 'not measured')",
            f"byte {_HEADER_BYTES + 8 * first}",
        )
    return stored.reshape((3,) + MERL_DIMS)


def read_merl_table(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The table of a MERL file: (values (3, 90, 90, 180) in 1/sr with NaN at missing cells, missing (90, 90, 180))."""
    lookup = MerlLookup(_parse(Path(path)))
    return lookup.table, np.array(lookup.missing)


def read_merl(path: str | Path) -> MeasuredBrdf:
    """Read a MERL ``.binary`` file: one sample per cell at its centre, weights = cell measure (sr²)."""
    path = Path(path)
    lookup = MerlLookup(_parse(path))
    wi, wo = merl_cell_directions()
    missing = lookup.missing.ravel()
    values = np.ascontiguousarray(lookup.table.reshape(3, -1).T)
    above = _centre_above_horizon()
    return MeasuredBrdf(
        wi=wi,
        wo=wo,
        values=values,
        weights=merl_cell_weights(),
        valid=~missing & above,
        channels=_CHANNELS,
        color_space="lin_rec709",
        isotropic=True,
        source=SourceInfo(
            format="merl",
            path=str(path),
            sha256=file_sha256(path),
            description="MERL isotropic BRDF table, 90 × 90 × 180 cells (theta_h, theta_d, phi_d)",
            extra={
                "dims": MERL_DIMS,
                "channel_scales": tuple(float(s) for s in MERL_SCALES),
                "missing_cells": int(missing.sum()),
                "cells_below_horizon": int((~above).sum()),
            },
        ),
        evaluator=lookup,
    )


# --- writing ----------------------------------------------------------------------------


def _to_stored(table, missing=None) -> np.ndarray:
    """File values (3, 90, 90, 180) of a table in 1/sr such that reading them back gives the table.

    Reading multiplies by the channel scale, so writing divides and then moves
    each quotient by up to two ulps to the value whose product is the table
    entry exactly. Every table that came from a MERL file round-trips bit for
    bit; an entry that no stored float64 maps onto (about one arbitrary float64
    in seven, for these scales) reads back within one ulp.
    """
    table = np.asarray(table, dtype=np.float64)
    if table.shape not in ((3,) + MERL_DIMS, (3, MERL_CELLS)):
        raise InputError(f"MERL table must have shape (3, 90, 90, 180), got {table.shape}")
    table = table.reshape(3, MERL_CELLS)
    if missing is None:
        miss = np.zeros(MERL_CELLS, dtype=bool)
    else:
        miss = np.asarray(missing, dtype=bool)
        if miss.size != MERL_CELLS:
            raise InputError(f"MERL missing mask must have shape (90, 90, 180), got {miss.shape}")
        miss = miss.reshape(MERL_CELLS)
    kept = table[:, ~miss]
    if not np.all(np.isfinite(kept)):
        n = int((~np.isfinite(kept)).any(axis=0).sum())
        raise InputError(f"MERL table has {n} cells with NaN/Inf that are not marked missing")
    if np.any(kept < 0):
        n = int((kept < 0).any(axis=0).sum())
        raise InputError(
            f"MERL table has {n} cells with negative values, which the format reads as 'not measured'; "
            "mark them missing or clamp them to 0"
        )
    scale = np.broadcast_to(MERL_SCALES[:, None], table.shape)
    x = np.where(miss, 0.0, table)
    q = x / scale
    off = np.flatnonzero(q * scale != x)  # quotients whose product misses the entry
    if off.size:
        qf = q.reshape(-1)
        xb, sb, qb = x.reshape(-1)[off], scale.reshape(-1)[off], qf[off]
        best, found = qb.copy(), np.zeros(off.size, dtype=bool)
        for steps in (1, -1, 2, -2):
            cand = qb
            for _ in range(abs(steps)):
                cand = np.nextafter(cand, np.inf if steps > 0 else -np.inf)
            hit = ~found & (cand * sb == xb)
            best[hit] = cand[hit]
            found |= hit
        qf[off] = best
    if not np.all(np.isfinite(q)):
        raise InputError("MERL table has values too large for the file (stored value would overflow float64)")
    q[:, miss] = MERL_MISSING_VALUE
    return q.reshape((3,) + MERL_DIMS)


def _write_stored(stored: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    body = np.ascontiguousarray(stored, dtype="<f8").tobytes()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(_HEADER)
            f.write(body)
    return path


def write_merl_table(table, path: str | Path, missing=None) -> Path:
    """Write a table (3, 90, 90, 180) in 1/sr as a MERL file (atomically); ``missing`` cells are written as −1.

    Negative or non-finite entries outside ``missing`` raise :class:`InputError`
    (the format would read them as 'not measured' or cannot hold them).
    """
    return _write_stored(_to_stored(table, missing), path)


def write_merl(brdf_or_evaluator, path: str | Path, chunk: int = 1 << 18) -> Path:
    """Write a BRDF as a MERL file by evaluating it at the cell centres (see :func:`merl_cell_directions`).

    ``brdf_or_evaluator`` is a :class:`MeasuredBrdf` with an evaluator, or a
    callable (wi (N, 3), wo (N, 3)) → (N, 3) or (N, 1) in 1/sr; pairs below the
    horizon are written as 0 in both cases. A MeasuredBrdf read from a MERL file
    is written back byte for byte (its table, missing cells included).
    """
    if isinstance(brdf_or_evaluator, MeasuredBrdf) and isinstance(brdf_or_evaluator.evaluator, MerlLookup):
        return _write_stored(brdf_or_evaluator.evaluator.stored, path)
    evaluate = as_evaluator(brdf_or_evaluator, "write_merl", "the MERL cell centres")
    wi, wo = merl_cell_directions()
    out = np.empty((MERL_CELLS, 3))
    for start in range(0, MERL_CELLS, chunk):
        sl = slice(start, min(start + chunk, MERL_CELLS))
        out[sl] = rgb_columns(evaluate(wi[sl], wo[sl]), sl.stop - sl.start, "write_merl")
    out[~_centre_above_horizon()] = 0.0
    return write_merl_table(out.T.reshape((3,) + MERL_DIMS), path)


def _write_spec(brdf, path, **options):
    write_merl(brdf, path, **options)


register_format(
    FormatSpec(
        name="merl",
        extensions=(".binary",),
        read=read_merl,
        write=_write_spec,
        sniff=sniff_merl,
        description="MERL isotropic BRDF table (90 × 90 × 180 half/difference cells, RGB float64)",
    )
)
