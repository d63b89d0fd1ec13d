"""RGL/EPFL measured-BRDF tensor files (Dupuy & Jakob 2018, "An Adaptive Parameterization
for Efficient Material Acquisition and Rendering").

A ``.bsdf`` file is a *tensor file*: the header ``b"tensor_file\\0"``, the version
bytes (1, 0), a uint32 field count, then per field a uint16 name length, the
name, a uint16 rank, a uint8 type code (:data:`DTYPE_CODES`), a uint64 byte
offset and rank × uint64 extents; little-endian, C order.

The measurement lives in these fields:

* ``phi_i``, ``theta_i`` (radians): the incidence grid.
* ``ndf``, ``sigma``: 2D tables over (u_θ, u_φ) of the microfacet distribution
  D(w_m) and the projected area σ(w_i).
* ``vndf`` [n_phi_i, n_theta_i, H, W]: per incidence, the density of visible
  normals on the unit square; the *warp* (:class:`Marginal2D`) that maps a
  point of the unit square to a micro-normal.
* ``rgb`` [n_phi_i, n_theta_i, 3, N, N] (or ``spectra`` [.., W, N, N] with
  ``wavelengths`` in nm): the reflectance on a regular N×N grid of the warp's
  *input* square, so the samples sit at the outgoing directions that the warp
  gives the grid points.
* ``luminance`` (used only for importance sampling), ``jacobian`` (uint8 flag),
  ``valid`` (bit mask), ``description`` (uint8 text), ``version``.

The reference code (powitacq_rgb ``BRDF::eval``, Mitsuba 3's ``measured``)
evaluates, for an incidence w_i and an outgoing direction w_o with
w_m = normalize(w_i + w_o),

    f · cosθ_o = max(0, rgb(vndf⁻¹(u(w_m)))) · D(u(w_m)) / (4 σ(u(w_i)))

where u(w) = (sqrt(θ · 2/π), (φ + π)/(2π)) and, for isotropic materials, φ_m is
taken relative to φ_i; without the ``jacobian`` flag the factor D/(4σ) is left
out (as in Mitsuba 3). The result includes the cosine of the outgoing
direction: powitacq_rgb documents ``eval`` as "f_r * cos" and its ``sample``
returns it divided by the pdf, Mitsuba's ``BSDF::eval`` contract includes the
cosine, and the data agree (for white paper at normal incidence the quantity
divided by cosθ_o is flat to 3 % over θ_o = 15°–60°, undivided it falls by 22 %
with cosθ_o). So the BRDF in 1/sr of DESIGN.md §3 is that quantity over
cosθ_o. :meth:`RglBrdf.eval_cos` is the reference evaluation, vectorised;
:meth:`RglBrdf.eval` the BRDF; :func:`read_rgl` also turns the table into
scattered samples: one per incidence and rgb grid node.

Choices (see also :func:`rgl_samples`):

* Isotropy is decided by the incidence grid, as in the reference code: at
  most two ``phi_i`` values means isotropic. Anisotropic files must cover 2π,
  π or π/2 of azimuth (a "reduction" of 1, 2 or 4, the last two folded as in
  Mitsuba 3).
* Negative rgb entries (noise, out-of-gamut spectra) stay as measured in the
  samples' ``values`` (:data:`usdbrdf.samples.NEGATIVE_POLICY`); the evaluator
  clamps to >= 0 like powitacq_rgb. Their count goes into the source metadata.
* Validity is geometric (the outgoing direction above the horizon, not
  grazing). The file's ``valid`` bit mask (MSB first, [φ_i, θ_i, y, x]) holds
  the same horizon test, but with opposite polarity in different files of the
  database (set bits mark the samples above the horizon in some, those below
  in others), so it is only compared, and the agreement recorded.
* Weights approximate the measure dω_i dω_o of each sample, in sr².
"""

from __future__ import annotations

import itertools
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import BrdfFormatError, InputError
from ..geometry import from_spherical, half_vector, reflect, to_spherical
from ..samples import GRAZING_DIVIDE_COS, GRAZING_INVALID_COS, MeasuredBrdf, SourceInfo, divide_by_cosine, file_sha256, read_measurement_bytes
from . import FormatSpec, register_format

__all__ = [
    "TENSOR_MAGIC",
    "TENSOR_VERSION",
    "DTYPE_CODES",
    "read_tensor_file",
    "write_tensor_file",
    "Marginal2D",
    "RglBrdf",
    "rgl_samples",
    "read_rgl",
    "GRAZING_COS",
    "EVAL_GRAZING_COS",
    "theta2u",
    "u2theta",
    "phi2u",
    "u2phi",
]

TENSOR_MAGIC = b"tensor_file\0"
TENSOR_VERSION = (1, 0)

#: Type code → little-endian numpy dtype of the tensor-file format.
DTYPE_CODES: dict[int, np.dtype] = {
    1: np.dtype("u1"),
    2: np.dtype("i1"),
    3: np.dtype("<u2"),
    4: np.dtype("<i2"),
    5: np.dtype("<u4"),
    6: np.dtype("<i4"),
    7: np.dtype("<u8"),
    8: np.dtype("<i8"),
    9: np.dtype("<f2"),
    10: np.dtype("<f4"),
    11: np.dtype("<f8"),
}
_CODE_OF = {(dt.kind, dt.itemsize): code for code, dt in DTYPE_CODES.items()}

#: More dimensions than this in one field is taken as a corrupt field table.
_MAX_NDIM = 32
_HEAD = len(TENSOR_MAGIC) + 2 + 4


# --- tensor-file container --------------------------------------------------------------


def read_tensor_file(path: str | Path) -> dict[str, np.ndarray]:
    """All fields of a tensor file as numpy arrays (native byte order, C order), by name.

    Checks the magic, the version, every field-table entry against the file's
    length, the type codes, that each field's data lies inside the file past
    the field table, and that no name repeats. Raises
    :class:`~usdbrdf.errors.BrdfFormatError` naming the file, the field and what
    was expected.
    """
    path = Path(path)
    data = read_measurement_bytes(path)
    size = len(data)

    def fail(message, where=None):
        raise BrdfFormatError(path, message, where)

    if size < _HEAD:
        fail(f"truncated: {size} bytes, a tensor file needs at least {_HEAD} for its header", "header")
    if data[: len(TENSOR_MAGIC)] != TENSOR_MAGIC:
        fail(f"not a tensor file: starts with {data[:12]!r}, expected {TENSOR_MAGIC!r}", "header")
    version = tuple(data[12:14])
    if version != TENSOR_VERSION:
        fail(f"unsupported tensor-file version {version[0]}.{version[1]}, expected 1.0", "header")
    (n_fields,) = struct.unpack_from("<I", data, 14)

    pos = _HEAD
    entries = []
    for k in range(n_fields):
        where = f"field table entry {k} at byte {pos}"
        if pos + 2 > size:
            fail(f"truncated field table: {n_fields} fields announced, file ends in entry {k}", where)
        (name_len,) = struct.unpack_from("<H", data, pos)
        pos += 2
        if pos + name_len + 11 > size:
            fail(f"truncated field table: entry {k} needs {name_len + 11} more bytes", where)
        try:
            name = data[pos : pos + name_len].decode("utf-8")
        except UnicodeDecodeError:
            fail(f"field name is not UTF-8: {data[pos:pos + name_len]!r}", where)
        pos += name_len
        where = f"field {name!r}"
        ndim, code, offset = struct.unpack_from("<HBQ", data, pos)
        pos += 11
        if code not in DTYPE_CODES:
            fail(f"unknown type code {code}, expected 1..11 (u8, i8, u16, i16, u32, i32, u64, i64, f16, f32, f64)", where)
        if ndim > _MAX_NDIM:
            fail(f"rank {ndim} is implausible (at most {_MAX_NDIM})", where)
        if pos + 8 * ndim > size:
            fail(f"truncated field table: the shape of rank {ndim} runs past the end of the file", where)
        shape = struct.unpack_from(f"<{ndim}Q", data, pos)
        pos += 8 * ndim
        if any(name == e[0] for e in entries):
            fail("field name appears twice in the field table", where)
        entries.append((name, code, offset, shape))

    fields: dict[str, np.ndarray] = {}
    for name, code, offset, shape in entries:
        where = f"field {name!r}"
        dtype = DTYPE_CODES[code]
        count = math.prod(shape)  # Python ints: no overflow
        nbytes = count * dtype.itemsize
        if offset < pos:
            fail(f"data offset {offset} lies inside the header (the field table ends at byte {pos})", where)
        if offset > size or nbytes > size - offset:
            fail(
                f"data of shape {list(shape)} ({dtype.name}, {nbytes} bytes) at offset {offset} runs past the end "
                f"of the file ({size} bytes): truncated file or impossible shape",
                where,
            )
        arr = np.frombuffer(data, dtype=dtype, count=count, offset=offset).reshape(shape)
        fields[name] = arr.astype(dtype.newbyteorder("="), copy=True)
    return fields


def _as_field(name: str, value) -> np.ndarray:
    if isinstance(value, str):
        value = value.encode("utf-8")
    if isinstance(value, (bytes, bytearray)):
        return np.frombuffer(bytes(value), dtype=np.uint8)
    arr = np.asarray(value)
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8)
    if (arr.dtype.kind, arr.dtype.itemsize) not in _CODE_OF:
        raise ValueError(f"field {name!r}: dtype {arr.dtype} has no tensor-file type code")
    return arr


def write_tensor_file(path: str | Path, fields: dict[str, np.ndarray]) -> Path:
    """Write ``fields`` (name → array; ``str``/``bytes`` become uint8 text) as a tensor file, atomically.

    Data blocks follow the field table in the given order, each aligned to
    8 bytes, little-endian, C order: the layout of the RGL database's files.
    """
    path = Path(path)
    arrays = {name: _as_field(name, value) for name, value in fields.items()}
    table_size = _HEAD + sum(2 + len(n.encode("utf-8")) + 11 + 8 * a.ndim for n, a in arrays.items())
    offsets, cursor = [], table_size
    for arr in arrays.values():
        cursor = (cursor + 7) // 8 * 8
        offsets.append(cursor)
        cursor += arr.nbytes
    head = bytearray(TENSOR_MAGIC + bytes(TENSOR_VERSION) + struct.pack("<I", len(arrays)))
    for (name, arr), offset in zip(arrays.items(), offsets):
        raw = name.encode("utf-8")
        code = _CODE_OF[(arr.dtype.kind, arr.dtype.itemsize)]
        head += struct.pack("<H", len(raw)) + raw + struct.pack("<HBQ", arr.ndim, code, offset)
        head += struct.pack(f"<{arr.ndim}Q", *arr.shape)
    out = bytearray(cursor)
    out[: len(head)] = head
    for arr, offset in zip(arrays.values(), offsets):
        le = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))
        out[offset : offset + le.nbytes] = le.tobytes()
    with atomic_path(path) as tmp:
        tmp.write_bytes(bytes(out))
    return path


# --- unit-square parameterization of directions ----------------------------------------


def theta2u(theta):
    """u_θ = sqrt(θ · 2/π): elevation (radians) to the unit interval."""
    return np.sqrt(np.maximum(theta, 0.0) * (2.0 / math.pi))


def u2theta(u):
    """θ = u² · π/2, the inverse of :func:`theta2u`."""
    return np.square(u) * (math.pi / 2.0)


def phi2u(phi):
    """u_φ = (φ + π)/(2π): azimuth (radians) to the unit interval."""
    return (phi + math.pi) / (2.0 * math.pi)


def u2phi(u):
    """φ = (2u − 1)π, the inverse of :func:`phi2u`."""
    return (2.0 * u - 1.0) * math.pi


# --- the marginal-conditional warp -----------------------------------------------------


def _interval(values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Index i of the grid interval [values[i], values[i+1]] holding x, clamped to [0, n − 2]."""
    return np.clip(np.searchsorted(values, x, side="right") - 1, 0, len(values) - 2)


class Marginal2D:
    """A bilinear function on a regular grid over [0, 1]², depending linearly on parameters.

    ``data`` has shape (P_1, …, P_D, [C,] H, W): one H×W table per point of a
    D-dimensional parameter grid (``param_values``, each increasing), with an
    optional channel axis evaluated all at once (``channels=True``). Grid node
    (y, x) sits at (x/(W − 1), y/(H − 1)); points are (x, y) pairs, x along W.

    With ``normalize=True`` each table becomes a probability density on the
    unit square (integral 1) with marginal (over rows, y) and conditional
    (over columns, x) CDFs, and :meth:`sample` and :meth:`invert` map the unit
    square onto the density and back (the inversion method, solving the
    quadratic that a linear density gives in each cell). With
    ``normalize=False`` only :meth:`eval` is available and returns the plain
    bilinear interpolant. Between parameter grid points every table, density
    and CDF is interpolated linearly (clamped at the grid's ends), which keeps
    sample/invert/eval consistent with each other. This is the scheme of the
    reference implementation's ``Marginal2D``, in float64.
    """

    def __init__(self, data, param_values=(), *, normalize: bool = True, channels: bool = False):
        data = np.asarray(data, dtype=np.float64)
        self.param_values = [np.asarray(v, dtype=np.float64).ravel() for v in param_values]
        d = len(self.param_values)
        self.param_res = tuple(len(v) for v in self.param_values)
        extra = 1 if channels else 0
        if data.ndim != d + extra + 2 or data.shape[:d] != self.param_res:
            raise ValueError(f"data of shape {data.shape} does not match parameter resolution {self.param_res}")
        self.height, self.width = data.shape[-2:]
        if self.height < 2 or self.width < 2:
            raise ValueError(f"a bilinear table needs at least 2×2 nodes, got {self.height}×{self.width}")
        if channels and normalize:
            raise ValueError("channels are only supported for plain interpolation (normalize=False)")
        self.normalize = normalize
        self.channels = channels
        slices = math.prod(self.param_res)
        # strides over the flattened parameter grid (C order), 0 for a single value
        self._dims = []
        stride = 1
        for k in range(d - 1, -1, -1):
            if self.param_res[k] > 1:
                self._dims.insert(0, (k, stride))
            stride *= self.param_res[k]
        n = self.height * self.width
        if channels:
            c = data.shape[d]
            self.num_channels = c
            # (slices, H*W, C): one gather gives all channels
            self._data = np.moveaxis(data.reshape(slices, c, n), 1, 2).copy()
            return
        tables = data.reshape(slices, self.height, self.width)
        if not normalize:
            self._data = tables.reshape(slices, n)
            return
        cond = np.zeros_like(tables)
        cond[:, :, 1:] = np.cumsum(0.5 * (tables[:, :, :-1] + tables[:, :, 1:]), axis=2)
        marg = np.zeros((slices, self.height))
        marg[:, 1:] = np.cumsum(0.5 * (cond[:, :-1, -1] + cond[:, 1:, -1]), axis=1)
        total = marg[:, -1]
        if not np.all(total > 0) or not np.all(np.isfinite(total)):
            bad = int(np.flatnonzero(~(total > 0) | ~np.isfinite(total))[0])
            raise ValueError(f"table {np.unravel_index(bad, self.param_res)} has no positive mass to normalize")
        scale = 1.0 / total
        self._data = (tables * scale[:, None, None]).reshape(slices, n)
        self._cond = (cond * scale[:, None, None]).reshape(slices, n)
        self._marg = marg * scale[:, None]
        self._cells = float((self.width - 1) * (self.height - 1))

    # --- parameter interpolation ---------------------------------------------------------

    def _corners(self, params, count: int):
        """[(slice index (M,), weight (M,)), …] of the multilinear blend at ``params`` (M, D)."""
        if len(self.param_values) == 0:
            return [(np.zeros(count, dtype=np.intp), np.ones(count))]
        params = np.broadcast_to(np.asarray(params, dtype=np.float64), (count, len(self.param_values)))
        base = np.zeros(count, dtype=np.intp)
        per_dim = []
        for k, stride in self._dims:
            values = self.param_values[k]
            x = params[:, k]
            i = _interval(values, x)
            w1 = np.clip((x - values[i]) / (values[i + 1] - values[i]), 0.0, 1.0)
            w1 = np.where(np.isnan(w1), 0.0, w1)
            base += i * stride
            per_dim.append((stride, w1))
        corners = []
        for bits in itertools.product((0, 1), repeat=len(per_dim)):
            idx = base.copy()
            weight = np.ones(count)
            for bit, (stride, w1) in zip(bits, per_dim):
                if bit:
                    idx += stride
                    weight = weight * w1
                else:
                    weight = weight * (1.0 - w1)
            corners.append((idx, weight))
        return corners

    @staticmethod
    def _lookup(table, corners, index):
        """Blend of table[slice, index] over the corners; index is (M,) or (M, K)."""
        out = None
        for slc, w in corners:
            if index.ndim == 1:
                v = table[slc, index]
                wv = w[:, None] if v.ndim == 2 else w
            else:
                v = table[slc[:, None], index]
                wv = w[:, None]
            out = wv * v if out is None else out + wv * v
        return out

    def _cell(self, u):
        u = np.clip(np.nan_to_num(np.asarray(u, dtype=np.float64)), 0.0, 1.0)
        pos = u * np.array([self.width - 1, self.height - 1], dtype=np.float64)
        cell = np.minimum(np.floor(pos), [self.width - 2, self.height - 2]).astype(np.intp)
        frac = pos - cell
        return cell[:, 0], cell[:, 1], frac[:, 0], frac[:, 1]

    # --- evaluation ----------------------------------------------------------------------

    def _cell_corners(self, u, params):
        """Where points u (M, 2) fall and the table values at their cells' four corners.

        Returns (corners, iy, i00, fx, fy, (v00, v10, v01, v11)): the parameter
        corners, the cell row, the flat index of the lower-left corner, the
        fractions inside the cell, and the corner values.
        """
        corners = self._corners(params, len(u))
        ix, iy, fx, fy = self._cell(u)
        w = self.width
        i00 = iy * w + ix
        values = tuple(self._lookup(self._data, corners, i00 + k) for k in (0, 1, w, w + 1))
        return corners, iy, i00, fx, fy, values

    def eval(self, u, params=None):
        """The bilinear interpolant at points u (M, 2) and parameters (M, D): (M,) or (M, C).

        For a normalized table this is the probability density on the unit square.
        """
        u = np.atleast_2d(u)
        _, _, _, fx, fy, (v00, v10, v01, v11) = self._cell_corners(u, params)
        if self.channels:
            fx, fy = fx[:, None], fy[:, None]
        value = (1 - fy) * ((1 - fx) * v00 + fx * v10) + fy * ((1 - fx) * v01 + fx * v11)
        return value * self._cells if self.normalize else value

    def invert(self, u, params=None):
        """The unit-square point that :meth:`sample` maps to u (M, 2), and the density there."""
        if not self.normalize:
            raise ValueError("invert() needs a normalized table")
        u = np.atleast_2d(u)
        corners, iy, i00, fx, fy, (v00, v10, v01, v11) = self._cell_corners(u, params)
        w = self.width
        c0 = (1 - fy) * v00 + fy * v01
        c1 = (1 - fy) * v10 + fy * v11
        pdf = (1 - fx) * c0 + fx * c1
        # x: conditional CDF of the row interpolated at fy, up to fx inside the cell
        x = fx * (c0 + 0.5 * fx * (c1 - c0))
        x += (1 - fy) * self._lookup(self._cond, corners, i00) + fy * self._lookup(self._cond, corners, i00 + w)
        r0 = self._lookup(self._cond, corners, iy * w + (w - 1))
        r1 = self._lookup(self._cond, corners, (iy + 1) * w + (w - 1))
        row_total = (1 - fy) * r0 + fy * r1
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(row_total > 0, x / row_total, 0.0)
        # y: marginal CDF up to fy inside the row band
        y = fy * (r0 + 0.5 * fy * (r1 - r0)) + self._lookup(self._marg, corners, iy)
        return np.stack([x, y], axis=-1), pdf * self._cells

    def sample(self, u, params=None):
        """Warp unit-square points u (M, 2) onto the density: (points (M, 2), density (M,)).

        u is clamped to [1e-12, 1 − 1e-12] (as the reference clamps to float32's
        open interval) so that the ends of the square map into cells with mass.
        """
        if not self.normalize:
            raise ValueError("sample() needs a normalized table")
        u = np.clip(np.atleast_2d(np.asarray(u, dtype=np.float64)), 1e-12, 1.0 - 1e-12)
        m = len(u)
        corners = self._corners(params, m)
        h, w = self.height, self.width
        # row: the marginal CDF blended over the parameter corners, searched per point
        marg = self._lookup(self._marg, corners, np.broadcast_to(np.arange(h), (m, h)))
        row = np.clip(np.sum(marg < u[:, 1:2], axis=1) - 1, 0, h - 2)
        ry = u[:, 1] - marg[np.arange(m), row]
        r0 = self._lookup(self._cond, corners, row * w + (w - 1))
        r1 = self._lookup(self._cond, corners, (row + 1) * w + (w - 1))
        t = _solve_linear_density(r0, r1, ry)
        # column: the conditional CDF interpolated between the two rows at t
        cols = np.arange(w)
        cond = (1 - t)[:, None] * self._lookup(self._cond, corners, row[:, None] * w + cols) + t[:, None] * self._lookup(
            self._cond, corners, (row[:, None] + 1) * w + cols
        )
        rx = u[:, 0] * ((1 - t) * r0 + t * r1)
        col = np.clip(np.sum(cond < rx[:, None], axis=1) - 1, 0, w - 2)
        rx = rx - cond[np.arange(m), col]
        i00 = row * w + col
        v00 = self._lookup(self._data, corners, i00)
        v10 = self._lookup(self._data, corners, i00 + 1)
        v01 = self._lookup(self._data, corners, i00 + w)
        v11 = self._lookup(self._data, corners, i00 + w + 1)
        c0 = (1 - t) * v00 + t * v01
        c1 = (1 - t) * v10 + t * v11
        s = _solve_linear_density(c0, c1, rx)
        point = np.stack([(col + s) / (w - 1), (row + t) / (h - 1)], axis=-1)
        return point, ((1 - s) * c0 + s * c1) * self._cells


def _solve_linear_density(a, b, y):
    """t in [0, 1] with a t + (b − a) t²/2 = y: where the integral of a linear density a→b reaches y.

    Written as 2y / (a + sqrt(a² + 2y(b − a))), which has no cancellation and
    needs no special case for a ≈ b.
    """
    disc = np.sqrt(np.maximum(a * a + 2.0 * y * (b - a), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(a + disc > 0, 2.0 * y / (a + disc), 0.0)
    return np.clip(t, 0.0, 1.0)


# --- the RGL material -------------------------------------------------------------------


@dataclass(eq=False)
class RglBrdf:
    """A loaded RGL measurement: its tables, warps and the reference evaluation.

    Build it with :meth:`from_fields` (validates) or :meth:`from_file`. ``table``
    is the reflectance on the warp's input grid, [n_phi_i, n_theta_i, C, N, N],
    RGB (converted from ``spectra`` for spectral files); values as stored,
    negatives included.
    """

    phi_i: np.ndarray
    theta_i: np.ndarray
    table: np.ndarray
    ndf: Marginal2D
    sigma: Marginal2D
    vndf: Marginal2D
    reflectance: Marginal2D
    isotropic: bool
    reduction: int
    jacobian: bool
    description: str
    valid_mask: np.ndarray | None = None
    spectral: bool = False
    wavelengths: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    # --- construction --------------------------------------------------------------------

    @classmethod
    def from_file(cls, path: str | Path) -> "RglBrdf":
        """Read and validate an RGL ``.bsdf`` file."""
        return cls.from_fields(read_tensor_file(path), path)

    @classmethod
    def from_fields(cls, fields: dict[str, np.ndarray], path: str | Path = "<memory>") -> "RglBrdf":
        """Validate the fields of an RGL tensor file and build the warps."""
        return _build(fields, path)

    # --- evaluation ----------------------------------------------------------------------

    def _fold(self, wi, wo):
        """Map directions into the azimuth range the anisotropic table covers (reduction 2 or 4)."""
        if self.reduction < 2:
            return wi, wo
        sy = wi[:, 1]
        sx = wi[:, 0] if self.reduction == 4 else sy
        flip_x = np.where(sx >= 0, -1.0, 1.0)  # mirror so that the folded coordinate is <= 0
        flip_y = np.where(sy >= 0, -1.0, 1.0)
        f = np.stack([flip_x, flip_y, np.ones_like(flip_x)], axis=-1)
        return wi * f, wo * f

    def eval_cos(self, wi, wo) -> np.ndarray:
        """f(wi, wo) · cosθ_o, (M, 3): the reference evaluation (powitacq_rgb ``BRDF::eval``), vectorised.

        Half vector → u_m, the VNDF warp inverted at the incidence's parameters
        → the point of the reflectance grid, the reflectance interpolated there
        and clamped to >= 0, times D(u_m) / (4 σ(u_i)) when the file's
        ``jacobian`` flag is set; 0 unless both directions are above the horizon,
        NaN where a direction is not finite. Like Mitsuba's ``BSDF::eval`` this includes the cosine of the outgoing
        (sampled) direction.
        """
        wi = np.asarray(wi, dtype=np.float64).reshape(-1, 3)
        wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
        active = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        wi, wo = self._fold(wi, wo)
        wm = half_vector(wi, wo)
        theta_i, phi_i = to_spherical(wi)
        theta_m, phi_m = to_spherical(wm)
        u_wi = np.stack([theta2u(theta_i), phi2u(phi_i)], axis=-1)
        u_m = phi2u(phi_m - phi_i if self.isotropic else phi_m)
        u_wm = np.stack([theta2u(theta_m), u_m - np.floor(u_m)], axis=-1)
        params = np.stack([phi_i, theta_i], axis=-1)
        point, _ = self.vndf.invert(u_wm, params)
        value = np.maximum(self.reflectance.eval(point, params), 0.0)
        if self.jacobian:
            with np.errstate(divide="ignore", invalid="ignore"):
                factor = self.ndf.eval(u_wm) / (4.0 * self.sigma.eval(u_wi))
            value = value * factor[:, None]
        value = np.where(active[:, None] & np.isfinite(value), value, 0.0)
        finite = np.all(np.isfinite(wi), axis=1) & np.all(np.isfinite(wo), axis=1)
        return np.where(finite[:, None], value, np.nan)

    def eval(self, wi, wo) -> np.ndarray:
        """The BRDF f(wi, wo) in 1/sr, without the cosine: :meth:`eval_cos` / max(cosθ_o, :data:`EVAL_GRAZING_COS`).

        0 below the horizon. ``wi`` is the direction on the file's incidence
        grid side (the light, by reciprocity either may be), ``wo`` the
        outgoing one. The guard: the file stores f·cosθ_o, whose interpolation
        does not vanish exactly at the horizon, so a plain division turns it
        into values without bound (white paper reached 7.2/sr at 89.9°, table
        cells near the horizon 82,530/sr against a median of 0.28). Closer to
        the horizon than cosθ_o = 0.05 (87.1°) the division uses 0.05, so f
        falls to 0 there as f·cosθ_o does; the reader's samples use the same
        value (:data:`GRAZING_COS` marks the ones it drops).
        """
        wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
        value = self.eval_cos(wi, wo)
        cos_o = wo[:, 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(cos_o > 0, value / np.maximum(cos_o, EVAL_GRAZING_COS), 0.0)

    __call__ = eval


def _build(fields: dict[str, np.ndarray], path) -> RglBrdf:
    def fail(message, name=None):
        raise BrdfFormatError(path, message, f"field {name!r}" if name else None)

    spectral = "rgb" not in fields and "spectra" in fields
    refl_name = "spectra" if spectral else "rgb"
    required = ["phi_i", "theta_i", "ndf", "sigma", "vndf", refl_name, "jacobian", "description"]
    if spectral:
        required.append("wavelengths")
    for name in required:
        if name not in fields:
            if name == "rgb":
                fail(f"missing field 'rgb' (or 'spectra' + 'wavelengths'); fields present: {sorted(fields)}")
            fail(f"missing field {name!r}; fields present: {sorted(fields)}")

    def floats(name, ndim):
        a = fields[name]
        if a.dtype.kind != "f":
            fail(f"type {a.dtype.name}, expected a float type (f32)", name)
        if a.ndim != ndim:
            fail(f"rank {a.ndim} (shape {list(a.shape)}), expected rank {ndim}", name)
        if a.size == 0:
            fail(f"empty (shape {list(a.shape)})", name)
        a = a.astype(np.float64)
        bad = ~np.isfinite(a)
        if bad.any():
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            fail(f"{int(bad.sum())} non-finite values (NaN/Inf), first at index {list(first)}; expected finite numbers", name)
        return a

    phi_i = floats("phi_i", 1)
    theta_i = floats("theta_i", 1)
    n_phi, n_theta = len(phi_i), len(theta_i)
    for name, v in (("phi_i", phi_i), ("theta_i", theta_i)):
        if len(v) > 1 and not np.all(np.diff(v) > 0):
            fail(f"values {v.tolist()} must increase strictly", name)
    if theta_i.min() < 0 or theta_i.max() > math.pi / 2 + 1e-4:
        fail(f"incidence angles must lie in [0, π/2] radians, got [{theta_i.min():.6g}, {theta_i.max():.6g}]", "theta_i")
    # float32 stores 90° as π/2 + 4.4e-8, an incidence no direction reaches: snap it
    theta_i = np.where(np.abs(theta_i - math.pi / 2) < 1e-6, math.pi / 2, theta_i)
    # likewise ±π, which float32 rounds outwards, past what atan2 returns
    phi_i = np.where(np.abs(np.abs(phi_i) - math.pi) < 1e-6, np.sign(phi_i) * math.pi, phi_i)
    if phi_i.min() < -math.pi - 1e-4 or phi_i.max() > math.pi + 1e-4:
        fail(f"azimuths must lie in [-π, π] radians, got [{phi_i.min():.6g}, {phi_i.max():.6g}]", "phi_i")

    ndf = floats("ndf", 2)
    sigma = floats("sigma", 2)
    for name, a in (("ndf", ndf), ("sigma", sigma)):
        if min(a.shape) < 2:
            fail(f"shape {list(a.shape)}, expected at least 2 × 2 (u_phi × u_theta)", name)
    if np.any(ndf < 0):
        fail("negative microfacet density, expected values >= 0", "ndf")
    if np.any(sigma <= 0):
        fail("projected area must be > 0 everywhere (it divides the BRDF)", "sigma")

    vndf = floats("vndf", 4)
    if vndf.shape[:2] != (n_phi, n_theta):
        fail(f"shape {list(vndf.shape)}, expected [len(phi_i)={n_phi}, len(theta_i)={n_theta}, H, W]", "vndf")
    if min(vndf.shape[2:]) < 2:
        fail(f"shape {list(vndf.shape)}, expected a table of at least 2 × 2 per incidence", "vndf")
    if np.any(vndf < 0):
        fail("negative density, expected values >= 0", "vndf")

    refl = floats(refl_name, 5)
    n = refl.shape[3]
    if spectral:
        wavelengths = floats("wavelengths", 1)
        n_ch_expected, ch_text = len(wavelengths), f"len(wavelengths)={len(wavelengths)}"
        if len(wavelengths) < 2 or not np.all(np.diff(wavelengths) > 0):
            fail(f"{len(wavelengths)} wavelengths, expected at least 2, strictly increasing (nm)", "wavelengths")
        if wavelengths.min() <= 0:
            fail("wavelengths must be positive (nm)", "wavelengths")
    else:
        wavelengths = None
        n_ch_expected, ch_text = 3, "3"
    if refl.shape[:3] != (n_phi, n_theta, n_ch_expected) or refl.shape[4] != n or n < 2:
        fail(
            f"shape {list(refl.shape)}, expected [len(phi_i)={n_phi}, len(theta_i)={n_theta}, {ch_text}, N, N] with N >= 2",
            refl_name,
        )
    if "luminance" in fields:
        lum = fields["luminance"]
        if lum.ndim != 4 or lum.shape != (n_phi, n_theta, n, n):
            fail(f"shape {list(lum.shape)}, expected [{n_phi}, {n_theta}, {n}, {n}] like the reflectance grid", "luminance")

    jac = fields["jacobian"]
    if jac.dtype != np.uint8 or jac.shape != (1,):
        fail(f"type {jac.dtype.name} shape {list(jac.shape)}, expected one uint8 flag", "jacobian")
    desc = fields["description"]
    if desc.dtype != np.uint8 or desc.ndim != 1:
        fail(f"type {desc.dtype.name} shape {list(desc.shape)}, expected uint8 text", "description")
    description = bytes(desc).split(b"\0", 1)[0].decode("utf-8", errors="replace").strip()

    valid_mask = None
    if "valid" in fields:
        valid = fields["valid"]
        bits = n_phi * n_theta * n * n
        if valid.dtype != np.uint8 or valid.ndim != 1 or valid.size * 8 < bits:
            fail(f"type {valid.dtype.name} shape {list(valid.shape)}, expected a uint8 bit mask of >= {bits} bits", "valid")
        valid_mask = np.unpackbits(valid, bitorder="big")[:bits].astype(bool).reshape(n_phi, n_theta, n, n)

    isotropic = n_phi <= 2
    reduction = 1
    if not isotropic:
        span = phi_i[-1] - phi_i[0]
        reduction = int(round(2 * math.pi / span))
        if reduction not in (1, 2, 4) or abs(span * reduction - 2 * math.pi) > 1e-3:
            fail(f"anisotropic azimuth grid spans {span:.6g} rad, expected 2π, π or π/2", "phi_i")

    if spectral:
        table = _spectra_to_rgb(wavelengths, refl)
    else:
        table = refl
    try:
        vndf_warp = Marginal2D(vndf, (phi_i, theta_i))
    except ValueError as exc:
        fail(f"density table cannot be normalized: {exc}", "vndf")
    return RglBrdf(
        phi_i=phi_i,
        theta_i=theta_i,
        table=table,
        ndf=Marginal2D(ndf, normalize=False),
        sigma=Marginal2D(sigma, normalize=False),
        vndf=vndf_warp,
        reflectance=Marginal2D(table, (phi_i, theta_i), normalize=False, channels=True),
        isotropic=isotropic,
        reduction=reduction,
        jacobian=bool(jac[0]),
        description=description,
        valid_mask=valid_mask,
        spectral=spectral,
        wavelengths=wavelengths,
        extra={"negative_entries": int(np.count_nonzero(refl < 0)), "reflectance_entries": int(refl.size)},
    )


def _spectra_to_rgb(wavelengths: np.ndarray, spectra: np.ndarray) -> np.ndarray:
    """[.., .., W, N, N] spectra → [.., .., 3, N, N] linear Rec.709 RGB (usdbrdf.color)."""
    from ..color import spectral_to_rgb

    rgb = spectral_to_rgb(wavelengths, np.moveaxis(spectra, 2, -1), color_space="lin_rec709")
    return np.moveaxis(np.asarray(rgb, dtype=np.float64), -1, 2)


# --- samples ----------------------------------------------------------------------------


#: :meth:`RglBrdf.eval` divides f·cosθ_o by at least this cosine (87.1°): the grazing guard
#: (:func:`usdbrdf.samples.divide_by_cosine`).
EVAL_GRAZING_COS = GRAZING_DIVIDE_COS

#: Samples whose outgoing direction is closer to the horizon than this (cosθ_o) are
#: invalid: the file stores f·cosθ_o, and dividing by a vanishing cosine turns
#: noise into values of 1e8/sr (it happens at the 90° incidence).
GRAZING_COS = GRAZING_INVALID_COS


def rgl_samples(brdf: RglBrdf):
    """The measurement as scattered samples: one per incidence and reflectance grid node.

    For incidence (φ_i, θ_i) of the file's grid and grid node u = (x/(N−1),
    y/(N−1)), the VNDF warp at exactly that incidence maps u to u_m, hence the
    micro-normal w_m (θ_m = u_m,x² π/2, φ_m = (2 u_m,y − 1)π, plus φ_i when
    isotropic) and w_o = reflect(w_i, w_m). The value is the stored reflectance
    (raw, negatives included) times D(u_m)/(4 σ(u_i)) (if the ``jacobian`` flag
    is set) divided by cosθ_o: the same f that :meth:`RglBrdf.eval` gives
    there. Samples with cosθ_o <= :data:`GRAZING_COS` are invalid (value 0).

    Weights approximate the measure dω_i dω_o that each sample stands for.
    dω_o: the grid cells of the unit square, mapped to w_o, are spherical
    quadrilaterals; each valid corner node gets its share of the solid angle
    of every cell it belongs to (two spherical triangles a cell; cells that
    cross the horizon count their part above it and share it among their
    valid corners), so that the weights of one incidence add up to the solid
    angle its samples cover,
    with no division by the warp's density (which vanishes at the edges of
    the lobe and would give a few samples enormous weights). dω_i: the
    incidence's share of the hemisphere, the solid angle of the band of θ_i
    between the midpoints to its grid neighbours (times its share of the
    azimuth grid when anisotropic). Units: sr².

    Returns (wi, wo, values, weights, valid), flat in the order [φ_i, θ_i, y, x].
    """
    n = brdf.table.shape[-1]
    n_phi, n_theta = len(brdf.phi_i), len(brdf.theta_i)
    n_inc = n_phi * n_theta
    grid = np.arange(n) / (n - 1)
    gx, gy = np.meshgrid(grid, grid, indexing="xy")  # [y, x]
    u = np.tile(np.stack([gx.ravel(), gy.ravel()], axis=-1), (n_inc, 1))

    P, T = np.meshgrid(brdf.phi_i, brdf.theta_i, indexing="ij")  # [phi, theta]
    phi_i = np.repeat(P.ravel(), n * n)
    theta_i = np.repeat(np.minimum(T.ravel(), math.pi / 2), n * n)
    params = np.stack([phi_i, theta_i], axis=-1)
    u_wm, _ = brdf.vndf.sample(u, params)
    theta_m = u2theta(u_wm[:, 0])
    phi_m = u2phi(u_wm[:, 1]) + (phi_i if brdf.isotropic else 0.0)
    wm = from_spherical(theta_m, phi_m)
    wi = from_spherical(theta_i, phi_i)
    wo = reflect(wi, wm)
    wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
    cos_o = wo[:, 2]

    values = np.moveaxis(brdf.table, 2, -1).reshape(-1, brdf.table.shape[2])  # [phi, theta, y, x] × C
    if brdf.jacobian:
        u_wi = np.stack([theta2u(theta_i), phi2u(phi_i)], axis=-1)
        values = values * (brdf.ndf.eval(u_wm) / (4.0 * brdf.sigma.eval(u_wi)))[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        values, valid = divide_by_cosine(values, cos_o)
    values = np.where(valid[:, None], values, 0.0)

    d_omega_o = _node_solid_angles(wo.reshape(n_inc, n, n, 3), valid.reshape(n_inc, n, n)).ravel()
    weights = d_omega_o * np.repeat(_incidence_share(brdf).ravel(), n * n)
    return wi, wo, values, weights, valid


def _triangle_solid_angle(a, b, c):
    """Solid angle of the spherical triangles (a, b, c) (unit vectors, (..., 3)): Van Oosterom & Strackee (1983)."""
    num = np.abs(np.sum(a * np.cross(b, c), axis=-1))
    den = 1.0 + np.sum(a * b, axis=-1) + np.sum(b * c, axis=-1) + np.sum(c * a, axis=-1)
    return 2.0 * np.arctan2(num, den)


def _node_solid_angles(wo: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[K, N, N] solid angle that each valid node stands for, from the cells of the mapped grid.

    Invalid corners are first moved onto the horizon (so a cell that crosses it
    counts only its part above), and each cell's solid angle is shared equally
    by its valid corners: the weights of one incidence add up to the solid
    angle that its valid samples cover.
    """
    flat = np.stack([wo[..., 0], wo[..., 1], np.zeros(wo.shape[:-1])], axis=-1)
    norm = np.linalg.norm(flat, axis=-1, keepdims=True)
    flat = np.where(norm > 0, flat / np.where(norm > 0, norm, 1.0), [1.0, 0.0, 0.0])
    w = np.where(valid[..., None], wo, flat)
    a, b = w[:, :-1, :-1], w[:, :-1, 1:]
    c, d = w[:, 1:, 1:], w[:, 1:, :-1]
    cell = _triangle_solid_angle(a, b, c) + _triangle_solid_angle(a, c, d)  # [K, N-1, N-1]
    v = valid.astype(np.float64)
    corners = (v[:, :-1, :-1], v[:, :-1, 1:], v[:, 1:, 1:], v[:, 1:, :-1])
    count = sum(corners)
    share = np.where(count > 0, cell / np.maximum(count, 1.0), 0.0)
    out = np.zeros(valid.shape)
    out[:, :-1, :-1] += share * corners[0]
    out[:, :-1, 1:] += share * corners[1]
    out[:, 1:, 1:] += share * corners[2]
    out[:, 1:, :-1] += share * corners[3]
    return out


def _incidence_share(brdf: RglBrdf) -> np.ndarray:
    """[n_phi, n_theta] solid angle of the incidence cells (bands between grid midpoints)."""
    t = np.minimum(brdf.theta_i, math.pi / 2)
    edges = np.concatenate([[0.0], 0.5 * (t[1:] + t[:-1]), [math.pi / 2]])
    band = 2.0 * math.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    p = brdf.phi_i
    if brdf.isotropic or len(p) == 1:
        share = np.full(len(p), 1.0 / len(p))
    else:
        span = 2.0 * math.pi / brdf.reduction
        e = np.concatenate([[p[0]], 0.5 * (p[1:] + p[:-1]), [p[-1]]])
        share = np.diff(e) / span
    return share[:, None] * band[None, :]


# --- reader -----------------------------------------------------------------------------


def read_rgl(path: str | Path, **options) -> MeasuredBrdf:
    """Read an RGL ``.bsdf`` tensor file into a :class:`~usdbrdf.samples.MeasuredBrdf`.

    Samples as in :func:`rgl_samples` (n_phi_i × n_theta_i × N × N of them,
    invalid where w_o falls below the horizon or within cosθ_o <=
    :data:`GRAZING_COS` of it); the evaluator is
    :meth:`RglBrdf.eval`. Channels R, G, B in linear Rec.709 (spectral files
    are converted with :func:`usdbrdf.color.spectral_to_rgb`). The metadata
    (``source.extra``) records the grid, the flags, the weights' meaning and
    the negative entries.
    """
    if options:
        raise InputError(f"the rgl reader takes no options, got: {', '.join(sorted(options))}")
    path = Path(path)
    brdf = RglBrdf.from_file(path)
    wi, wo, values, weights, valid = rgl_samples(brdf)
    n = brdf.table.shape[-1]
    negative_samples = int(np.count_nonzero(valid & np.any(values < 0, axis=1)))
    extra = {
        "n_phi_i": len(brdf.phi_i),
        "n_theta_i": len(brdf.theta_i),
        "theta_i_deg": [round(float(t), 4) for t in np.degrees(brdf.theta_i)],
        "grid": [n, n],
        "vndf_grid": [brdf.vndf.height, brdf.vndf.width],
        "jacobian": brdf.jacobian,
        "reduction": brdf.reduction,
        "spectral": brdf.spectral,
        "wavelengths_nm": None if brdf.wavelengths is None else [float(w) for w in brdf.wavelengths],
        "value": "f = reference eval (f cos(theta_o)) / cos(theta_o), 1/sr",
        "below_horizon_samples": int(np.count_nonzero(wo[:, 2] <= 0)),
        "grazing_samples": int(np.count_nonzero((wo[:, 2] > 0) & (wo[:, 2] <= GRAZING_COS))),
        "negative_entries": brdf.extra["negative_entries"],
        "negative_samples": negative_samples,
        "negative_policy": "kept as measured in values; the evaluator clamps to >= 0",
        "weights": "approximate solid-angle measure d(omega_i) d(omega_o) of each sample, sr^2",
    }
    if brdf.valid_mask is not None:
        above = (wo[:, 2] > 0).reshape(brdf.valid_mask.shape)
        agree = float(np.mean(above == brdf.valid_mask))
        extra["file_valid_mask"] = {
            "set_bits": int(np.count_nonzero(brdf.valid_mask)),
            "agreement_with_horizon": round(max(agree, 1.0 - agree), 6),
            "polarity": "set = above the horizon" if agree >= 0.5 else "set = below the horizon (inverted)",
        }
    return MeasuredBrdf(
        wi=wi,
        wo=wo,
        values=values,
        weights=weights,
        valid=valid,
        channels=("R", "G", "B"),
        color_space="lin_rec709",
        isotropic=brdf.isotropic,
        source=SourceInfo(
            format="rgl",
            path=str(path),
            sha256=file_sha256(path),
            description=brdf.description,
            extra=extra,
        ),
        evaluator=brdf.eval,
    )


register_format(
    FormatSpec(
        name="rgl",
        extensions=(".bsdf",),
        read=read_rgl,
        sniff=lambda head: head.startswith(TENSOR_MAGIC),
        description="RGL/EPFL measured-BRDF tensor file (Dupuy & Jakob 2018), RGB or spectral",
    )
)
