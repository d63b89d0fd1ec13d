"""The tensor-file container of RGL/EPFL ``.bsdf`` files: fields by name, read and written.

The header ``b"tensor_file\\0"``, the version bytes (1, 0), a uint32 field count, then per field a uint16
name length, the name, a uint16 rank, a uint8 type code (:data:`DTYPE_CODES`), a uint64 byte offset and
rank × uint64 extents; little-endian, C order.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from ...atomic import atomic_path
from ...errors import BrdfFormatError
from ...samples import read_measurement_bytes

__all__ = ["TENSOR_MAGIC", "TENSOR_VERSION", "DTYPE_CODES", "read_tensor_file", "write_tensor_file"]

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
