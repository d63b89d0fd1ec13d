"""Our scattered-sample interchange format, CSV and NPZ: read and write.

CSV: one header row of column names (case-insensitive), then one sample per
row, comma-separated; blank lines and lines starting with ``#`` are skipped.

* ``wi_x, wi_y, wi_z, wo_x, wo_y, wo_z`` (required): the direction pair in the
  local shading frame (DESIGN.md §3), towards the light and the viewer.
* the values, exactly one of: ``r, g, b`` (linear RGB, 1/sr); ``value`` (one
  channel, named "Y"); spectral columns ``s380, s390, …`` (the number is the
  wavelength in nm; converted to RGB with :func:`usdbrdf.color.spectral_to_rgb`).
* ``weight`` (optional, ≥ 0; 1 when absent).

NPZ: arrays ``wi`` (N, 3), ``wo`` (N, 3), ``f`` (N, C); optional ``weight``
(N,), ``wavelengths`` (W,) when ``f`` is spectral (N, W), ``channels`` (C,)
names, ``color_space`` and ``isotropic`` scalars.

Reading normalises the directions (a vector within 1e-12 of unit length is
kept bit for bit, so write → read is exact), refuses zero-length or
non-finite ones and those below the horizon by more than :data:`Z_TOL`
(lifting smaller dips onto z = 0), and refuses non-finite values and negative
or non-finite weights, naming the line (CSV) or row (NPZ). Negative values
are kept (measurement noise, :data:`usdbrdf.samples.NEGATIVE_POLICY`).

Writing goes through :func:`usdbrdf.atomic.atomic_path` and is deterministic, and
marks the file as the tool's (:data:`usdbrdf.atomic.FILE_MARK`: a CSV's first
line ``# written by usdbrdf``, an NPZ's archive comment), so that a later run
may replace it and never a file it did not write:
floats are written with ``repr`` (the shortest string that reads back to the
same double), and NPZ members carry a fixed timestamp. Only valid samples are
written. A CSV does not record the colour space or isotropy (reader options
say them); an NPZ does.
"""

from __future__ import annotations

import io
import re
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..atomic import FILE_MARK, atomic_path
from ..errors import BrdfFormatError, InputError
from ..samples import MeasuredBrdf, SourceInfo, file_sha256, read_measurement_bytes
from . import FormatSpec, register_format

__all__ = [
    "DIRECTION_COLUMNS",
    "Z_TOL",
    "read_scattered_csv",
    "read_scattered_npz",
    "read_direction_pairs",
    "write_scattered",
    "write_scattered_csv",
    "write_scattered_npz",
]

DIRECTION_COLUMNS = ("wi_x", "wi_y", "wi_z", "wo_x", "wo_y", "wo_z")

#: Directions may dip below the horizon by this much (z of the unit vector) before they are refused.
Z_TOL = 1e-6

_UNIT_TOL = 1e-12
_SPECTRAL = re.compile(r"^s(\d+(?:\.\d+)?)$")
_NPZ_KEYS = ("wi", "wo", "f", "weight", "wavelengths", "channels", "color_space", "isotropic")


# --- validation shared by CSV and NPZ ---------------------------------------------------


def _check_directions(path, wi, wo, where):
    """Unit, finite, upper-hemisphere copies of wi and wo; ``where(i)`` names sample i in errors."""
    out = []
    for vec, label in ((wi, "wi"), (wo, "wo")):
        vec = np.array(vec, dtype=np.float64)
        finite = np.all(np.isfinite(vec), axis=1)
        if not finite.all():
            i = int(np.argmin(finite))
            raise BrdfFormatError(path, f"{label} has a NaN or infinite component; expected a finite direction",
                                  where(i))
        big = np.abs(vec).max(axis=1) > 1e150  # the squares would overflow: scale such rows first (exact powers of 2)
        if big.any():
            vec[big] = np.ldexp(vec[big], -np.frexp(np.abs(vec[big]).max(axis=1))[1][:, None])
        norm = np.sqrt((vec * vec).sum(axis=1))
        zero = norm < 1e-12
        if zero.any():
            i = int(np.argmax(zero))
            raise BrdfFormatError(path, f"{label} is a zero-length vector; expected a direction", where(i))
        rescale = np.abs(norm - 1.0) > _UNIT_TOL
        vec[rescale] /= norm[rescale, None]
        below = vec[:, 2] < -Z_TOL
        if below.any():
            i = int(np.argmax(below))
            raise BrdfFormatError(
                path, f"{label} points below the horizon (z = {vec[i, 2]:.6g} after normalising); expected z ≥ 0",
                where(i),
            )
        low = vec[:, 2] < 0.0
        if low.any():
            vec[low, 2] = 0.0
            vec[low] /= np.linalg.norm(vec[low], axis=1)[:, None]
        out.append(vec)
    return out[0], out[1]


def _check_values(path, values, where, what="value"):
    bad = ~np.all(np.isfinite(values), axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise BrdfFormatError(path, f"NaN or infinite {what}; expected finite numbers", where(i))


def _check_weights(path, weights, where):
    bad = ~np.isfinite(weights) | (weights < 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise BrdfFormatError(path, f"weight {weights[i]!r} is not a finite number ≥ 0", where(i))


def _check_space(name: str) -> None:
    from ..color import WORKING_SPACES

    if name not in WORKING_SPACES:
        raise InputError(f"unknown colour space {name!r}; known: {', '.join(WORKING_SPACES)}")


def _spectral_to_rgb(path, wavelengths, spectra, color_space, illuminant):
    from ..color import spectral_to_rgb

    try:
        return spectral_to_rgb(wavelengths, spectra, color_space=color_space, illuminant=illuminant)
    except InputError as exc:
        raise BrdfFormatError(path, f"spectral columns: {exc}", "header") from None


# --- CSV reading ------------------------------------------------------------------------


class _LineNumbers:
    """Line numbers of the CSV data rows, computed only when an error needs one."""

    def __init__(self, lines: list[str], first: int):
        self._lines, self._first = lines, first
        self._numbers: np.ndarray | None = None

    def __getitem__(self, i: int) -> int:
        if self._numbers is None:
            self._numbers = np.array([n for n, ln in enumerate(self._lines[self._first:], start=self._first + 1)
                                      if ln.strip() and not ln.lstrip().startswith("#")])
        return int(self._numbers[i])


def _csv_table(path: Path):
    """(column names, header line, data (N, M) float64, line numbers) of a CSV file; checks fields and numbers."""
    try:
        text = read_measurement_bytes(path).decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise BrdfFormatError(path, f"not a text file (undecodable byte at offset {exc.start})",
                              f"byte {exc.start}") from None
    lines = text.splitlines()
    header_line = next((n for n, ln in enumerate(lines, start=1) if ln.strip() and not ln.lstrip().startswith("#")),
                       None)
    if header_line is None:
        raise BrdfFormatError(path, "empty file; expected a header row of column names", "line 1")
    header = [f.strip().strip("\"'").strip().lower() for f in lines[header_line - 1].split(",")]
    seen = set()
    for name in header:
        if name in seen:
            raise BrdfFormatError(path, f"column {name!r} appears twice", f"line {header_line}")
        seen.add(name)
    m = len(header)
    body = "\n".join(lines[header_line:])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": handled below
            data = np.loadtxt(io.StringIO(body), dtype=np.float64, delimiter=",", comments="#", ndmin=2)
    except ValueError:
        data = None  # a malformed row: find and name it below
    if data is not None and data.shape[0] == 0:
        raise BrdfFormatError(path, "no data rows after the header", "end of file")
    if data is None or data.shape[1] != m:
        _diagnose_rows(path, lines, header_line, header)
        raise BrdfFormatError(path, f"unreadable data rows; expected {m} numbers per row")  # pragma: no cover
    return header, header_line, data, _LineNumbers(lines, header_line)


def _diagnose_rows(path: Path, lines: list[str], header_line: int, header: list[str]) -> None:
    """Raise the error of the first malformed CSV row (slow path, only after the fast parse failed)."""
    m = len(header)
    for lineno, line in enumerate(lines[header_line:], start=header_line + 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        fields = [f.strip() for f in s.split(",")]
        if len(fields) != m:
            raise BrdfFormatError(
                path, f"expected {m} comma-separated fields (one per header column), found {len(fields)}",
                f"line {lineno}",
            )
        for name, f in zip(header, fields):
            try:
                float(f)
            except ValueError:
                raise BrdfFormatError(path, f"column {name}: {f!r} is not a number", f"line {lineno}") from None


def _missing_directions(path, header, header_line):
    missing = [c for c in DIRECTION_COLUMNS if c not in header]
    if missing:
        raise BrdfFormatError(
            path, f"missing column(s) {', '.join(missing)}; expected {', '.join(DIRECTION_COLUMNS)}",
            f"line {header_line}",
        )


def read_scattered_csv(
    path: str | Path, color_space: str = "lin_rec709", illuminant: str = "D65", isotropic: bool | None = None
) -> MeasuredBrdf:
    """Read a scattered-sample CSV (see the module notes) into a :class:`MeasuredBrdf`.

    ``color_space`` labels RGB columns and is the target of spectral columns
    (converted under ``illuminant``); ``isotropic`` is recorded as given. A CSV cannot say, so left None it
    is :func:`one_plane_of_incidence` of the samples: a goniometer run whose every incidence lies in one
    plane measures no dependence on the material's azimuth, and isotropy is the one model it determines
    (``source.extra["isotropy"]`` says which rule decided).
    """
    path = Path(path)
    _check_space(color_space)
    header, header_line, data, linenos = _csv_table(path)
    _missing_directions(path, header, header_line)
    col = {name: i for i, name in enumerate(header)}
    rgb = [c for c in ("r", "g", "b") if c in col]
    spectral = [(float(m.group(1)), c) for c in header if (m := _SPECTRAL.match(c))]
    known = set(DIRECTION_COLUMNS) | {"r", "g", "b", "value", "weight"} | {c for _, c in spectral}
    unknown = [c for c in header if c not in known]
    if unknown:
        raise BrdfFormatError(
            path, f"unknown column(s) {', '.join(unknown)}; expected {', '.join(DIRECTION_COLUMNS)}, then r, g, b "
            "or value or spectral s<nm> columns, and optionally weight", f"line {header_line}",
        )
    kinds = [k for k, present in (("r, g, b", bool(rgb)), ("value", "value" in col), ("s<nm>", bool(spectral)))
             if present]
    if len(kinds) != 1:
        raise BrdfFormatError(
            path, ("no value columns" if not kinds else f"mixed value columns ({' and '.join(kinds)})")
            + "; expected exactly one of: r, g, b / value / spectral s<nm> columns", f"line {header_line}",
        )
    if rgb and len(rgb) != 3:
        raise BrdfFormatError(path, f"only {', '.join(rgb)} of the r, g, b columns", f"line {header_line}")

    def where(i):
        return f"line {linenos[i]}"

    wi, wo = _check_directions(path, data[:, [col[c] for c in DIRECTION_COLUMNS[:3]]],
                               data[:, [col[c] for c in DIRECTION_COLUMNS[3:]]], where)
    extra: dict = {"container": "csv"}
    if rgb:
        values = data[:, [col["r"], col["g"], col["b"]]]
        channels: tuple[str, ...] = ("R", "G", "B")
        _check_values(path, values, where)
    elif "value" in col:
        values = data[:, [col["value"]]]
        channels = ("Y",)
        _check_values(path, values, where)
    else:
        spectral.sort()
        wavelengths = np.array([w for w, _ in spectral])
        if np.any(np.diff(wavelengths) <= 0):
            raise BrdfFormatError(path, "two spectral columns name the same wavelength", f"line {header_line}")
        spectra = data[:, [col[c] for _, c in spectral]]
        _check_values(path, spectra, where, what="spectral value")
        values = _spectral_to_rgb(path, wavelengths, spectra, color_space, illuminant)
        channels = ("R", "G", "B")
        extra.update(spectral_wavelengths_nm=wavelengths, illuminant=illuminant)
    if "weight" in col:
        weights = data[:, col["weight"]].copy()
        _check_weights(path, weights, where)
    else:
        weights = np.ones(len(data))
    if isotropic is None:
        isotropic = one_plane_of_incidence(wi)
        extra["isotropy"] = ("assumed: every incidence lies in one plane, which measures no azimuthal dependence"
                             if isotropic else "assumed anisotropic: the incidences span azimuths")
    return _brdf(path, "csv", wi, wo, values, weights, channels, color_space, isotropic, extra)


#: Incidences count as one plane when their azimuths (mod π) lie within this many degrees of each other.
PLANE_TOLERANCE_DEG = 1.0


def one_plane_of_incidence(wi: np.ndarray) -> bool:
    """Whether every incidence off the normal (sin θ_i > 0.02) lies in one plane through the normal (azimuths
    equal mod π within :data:`PLANE_TOLERANCE_DEG`). Fewer than two such incidences count as one plane."""
    off = np.hypot(wi[:, 0], wi[:, 1]) > 0.02
    if np.count_nonzero(off) < 2:
        return True
    phi = np.mod(np.arctan2(wi[off, 1], wi[off, 0]), np.pi)
    doubled = np.exp(2j * phi)  # mod π as a point on the circle: no seam at 0 / π
    spread = np.degrees(np.abs(np.angle(doubled / np.mean(doubled)))).max() / 2.0
    return bool(spread <= PLANE_TOLERANCE_DEG)


def _brdf(path, fmt, wi, wo, values, weights, channels, color_space, isotropic, extra):
    return MeasuredBrdf(
        wi=wi,
        wo=wo,
        values=np.ascontiguousarray(values, dtype=np.float64),
        weights=np.ascontiguousarray(weights, dtype=np.float64),
        valid=np.ones(len(values), dtype=bool),
        channels=tuple(channels),
        color_space=color_space,
        isotropic=bool(isotropic),
        source=SourceInfo(format=fmt, path=str(path), sha256=file_sha256(path), extra=extra),
        evaluator=None,
    )


# --- NPZ reading ------------------------------------------------------------------------


def _check_npz_members(path: Path) -> None:
    """Refuse an archive whose members would unpack past :func:`~usdbrdf.samples.max_measurement_bytes`, or
    whose array headers claim more data than the member holds (a zip bomb, a forged shape), before unpacking."""
    from ..samples import max_measurement_bytes

    limit = max_measurement_bytes()
    with zipfile.ZipFile(path) as zf:
        members = zf.infolist()
        total = sum(m.file_size for m in members)
        if total > limit:
            raise BrdfFormatError(path, f"members unpack to {total:,} bytes, more than the {limit:,} a measurement "
                                  "may hold (USDBRDF_MAX_INPUT_BYTES raises it)")
        for m in members:
            with zf.open(m) as f:
                try:
                    version = np.lib.format.read_magic(f)
                    shape, _, dtype = (np.lib.format.read_array_header_1_0(f) if version == (1, 0)
                                       else np.lib.format.read_array_header_2_0(f))
                except ValueError as exc:
                    raise BrdfFormatError(path, f"member {m.filename!r} is not an .npy array ({exc})",
                                          m.filename) from None
            claimed = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
            if claimed > m.file_size:
                raise BrdfFormatError(path, f"member {m.filename!r} claims shape {shape} ({claimed:,} bytes) but "
                                      f"holds {m.file_size:,} bytes", m.filename)


def _npz_arrays(path: Path) -> dict:
    try:
        _check_npz_members(path)
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except BrdfFormatError:  # the member check's own refusal (a ValueError too): as it is
        raise
    except (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise BrdfFormatError(path, f"not a readable NPZ archive ({exc})") from None
    unknown = [k for k in arrays if k not in _NPZ_KEYS]
    if unknown:
        raise BrdfFormatError(path, f"unknown array(s) {', '.join(unknown)}; expected {', '.join(_NPZ_KEYS)}")
    return arrays


def _npz_float(path, arrays, key, shape_text, ndim):
    a = arrays[key]
    if a.ndim != ndim or not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise BrdfFormatError(path, f"array {key!r} must be real numbers of shape {shape_text}, got "
                              f"{a.dtype} {a.shape}", key)
    return a.astype(np.float64)


def _npz_scalar(path, arrays, key, kind):
    if key not in arrays:
        return None
    a = arrays[key]
    if a.size != 1:
        raise BrdfFormatError(path, f"array {key!r} must hold one value, got shape {a.shape}", key)
    return kind(a.reshape(-1)[0])


def _npz_bool(path, arrays, key) -> bool | None:
    """A boolean scalar member, or None when absent: True / False or 0 / 1, nothing else (bool("maybe") is True)."""
    value = _npz_scalar(path, arrays, key, lambda v: v.item())
    if value is None or isinstance(value, bool) or (isinstance(value, int) and value in (0, 1)):
        return None if value is None else bool(value)
    raise BrdfFormatError(path, f"array {key!r} must hold a boolean, got {value!r}", key)


def read_scattered_npz(
    path: str | Path, color_space: str | None = None, illuminant: str = "D65", isotropic: bool | None = None
) -> MeasuredBrdf:
    """Read a scattered-sample NPZ (see the module notes) into a :class:`MeasuredBrdf`.

    ``color_space`` and ``isotropic`` override what the archive records
    (defaults "lin_rec709" and False when it records nothing).
    """
    path = Path(path)
    arrays = _npz_arrays(path)
    for key in ("wi", "wo", "f"):
        if key not in arrays:
            raise BrdfFormatError(path, f"missing array {key!r}; expected wi (N,3), wo (N,3), f (N,C)")
    wi = _npz_float(path, arrays, "wi", "(N, 3)", 2)
    wo = _npz_float(path, arrays, "wo", "(N, 3)", 2)
    f = arrays["f"]
    if f.ndim == 1:
        f = f[:, None]
    arrays["f"] = f
    f = _npz_float(path, arrays, "f", "(N, C)", 2)
    n = len(f)
    for key, a in (("wi", wi), ("wo", wo)):
        if a.shape != (n, 3):
            raise BrdfFormatError(path, f"array {key!r} has shape {a.shape}; expected ({n}, 3) to match f", key)
    if n == 0:
        raise BrdfFormatError(path, "no samples (f is empty)", "f")

    def where(i):
        return f"row {i}"

    wi, wo = _check_directions(path, wi, wo, where)
    stored_space = _npz_scalar(path, arrays, "color_space", str)
    space = color_space or stored_space or "lin_rec709"
    _check_space(space)
    stored_iso = _npz_bool(path, arrays, "isotropic")
    iso = bool(isotropic) if isotropic is not None else bool(stored_iso)
    extra: dict = {"container": "npz"}
    if "wavelengths" in arrays:
        wavelengths = _npz_float(path, arrays, "wavelengths", "(W,)", 1)
        if wavelengths.shape != (f.shape[1],):
            raise BrdfFormatError(path, f"wavelengths has {wavelengths.size} entries but f has {f.shape[1]} columns",
                                  "wavelengths")
        _check_values(path, f, where, what="spectral value")
        values = _spectral_to_rgb(path, wavelengths, f, space, illuminant)
        channels: tuple[str, ...] = ("R", "G", "B")
        extra.update(spectral_wavelengths_nm=wavelengths, illuminant=illuminant)
    else:
        _check_values(path, f, where)
        values = f
        if "channels" in arrays:
            channels = tuple(str(c) for c in np.atleast_1d(arrays["channels"]))
            if len(channels) != f.shape[1]:
                raise BrdfFormatError(path, f"{len(channels)} channel names for {f.shape[1]} columns of f", "channels")
        elif f.shape[1] == 3:
            channels = ("R", "G", "B")
        elif f.shape[1] == 1:
            channels = ("Y",)
        else:
            raise BrdfFormatError(path, f"f has {f.shape[1]} columns: give their names in a 'channels' array "
                                  "(or wavelengths when they are spectral)", "f")
    if "weight" in arrays:
        weights = _npz_float(path, arrays, "weight", "(N,)", 1)
        if weights.shape != (n,):
            raise BrdfFormatError(path, f"weight has shape {weights.shape}; expected ({n},)", "weight")
        _check_weights(path, weights, where)
    else:
        weights = np.ones(n)
    return _brdf(path, "npz", wi, wo, values, weights, channels, space, iso, extra)


# --- direction pairs (usdbrdf sample --at) ----------------------------------------------


def read_direction_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo), each (N, 3) unit and z ≥ 0, from a CSV with the six direction columns (others ignored) or an NPZ.

    The same checks as the sample readers, with line numbers.
    """
    path = Path(path)
    if path.suffix.lower() == ".npz":
        arrays = _npz_arrays(path)
        if "wi" not in arrays or "wo" not in arrays:
            raise BrdfFormatError(path, "missing array 'wi' or 'wo'; expected wi (N,3) and wo (N,3)")
        wi = _npz_float(path, arrays, "wi", "(N, 3)", 2)
        wo = _npz_float(path, arrays, "wo", "(N, 3)", 2)
        if wi.shape != wo.shape or wi.shape[1:] != (3,) or len(wi) == 0:
            raise BrdfFormatError(path, f"wi {wi.shape} and wo {wo.shape} must both be (N, 3) with N > 0")
        return _check_directions(path, wi, wo, lambda i: f"row {i}")
    header, header_line, data, linenos = _csv_table(path)
    _missing_directions(path, header, header_line)
    col = {name: i for i, name in enumerate(header)}
    return _check_directions(
        path,
        data[:, [col[c] for c in DIRECTION_COLUMNS[:3]]],
        data[:, [col[c] for c in DIRECTION_COLUMNS[3:]]],
        lambda i: f"line {linenos[i]}",
    )


# --- writing ----------------------------------------------------------------------------


def _value_columns(channels) -> list[str]:
    channels = tuple(channels)
    if channels == ("R", "G", "B"):
        return ["r", "g", "b"]
    if len(channels) == 1:
        return ["value"]
    if all(_SPECTRAL.match(c.lower()) for c in channels):
        return [c.lower() for c in channels]
    raise InputError(
        f"cannot write channels {channels} to CSV: expected ('R', 'G', 'B'), one channel, or spectral s<nm> names"
    )


def _prepare(wi, wo, values, channels, weights):
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    n = len(values)
    if wi.shape != (n, 3) or wo.shape != (n, 3):
        raise InputError(f"wi {wi.shape} and wo {wo.shape} must be ({n}, 3) to match values {values.shape}")
    if values.ndim != 2 or values.shape[1] != len(channels):
        raise InputError(f"values {values.shape} do not match {len(channels)} channel names {tuple(channels)}")
    for name, a in (("wi", wi), ("wo", wo), ("values", values)):
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name} holds NaN or infinite numbers; write only valid samples")
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (n,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise InputError(f"weights must be ({n},) finite and >= 0")
    return wi, wo, values, weights


def write_scattered_csv(path, wi, wo, values, channels, weights=None) -> Path:
    """Write samples to a scattered-sample CSV, atomically and deterministically (``repr`` floats)."""
    path = Path(path)
    wi, wo, values, weights = _prepare(wi, wo, values, channels, weights)
    columns = list(DIRECTION_COLUMNS) + _value_columns(channels) + (["weight"] if weights is not None else [])
    parts = [wi, wo, values] + ([weights[:, None]] if weights is not None else [])
    table = np.concatenate(parts, axis=1).tolist()
    text = f"# {FILE_MARK}\n" + ",".join(columns) + "\n" + "".join(",".join(map(repr, row)) + "\n" for row in table)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="\n")
    return path


def _npz_member(zf: zipfile.ZipFile, name: str, array: np.ndarray) -> None:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(array, order="C"), allow_pickle=False)
    info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, buf.getvalue())


def write_scattered_npz(path, wi, wo, values, channels, weights=None, *, wavelengths=None,
                        color_space="lin_rec709", isotropic=False) -> Path:
    """Write samples to a scattered-sample NPZ, atomically and byte-for-byte deterministically."""
    path = Path(path)
    wi, wo, values, weights = _prepare(wi, wo, values, channels, weights)
    members = {"wi": wi, "wo": wo, "f": values}
    if weights is not None:
        members["weight"] = weights
    if wavelengths is not None:
        wl = np.asarray(wavelengths, dtype=np.float64)
        if wl.shape != (values.shape[1],):
            raise InputError(f"wavelengths {wl.shape} must have one entry per column of values {values.shape}")
        members["wavelengths"] = wl
    else:
        members["channels"] = np.array([str(c) for c in channels])
    members["color_space"] = np.array(str(color_space))
    members["isotropic"] = np.array(bool(isotropic))
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w") as zf:
            for name, array in members.items():
                _npz_member(zf, name, array)
            zf.comment = FILE_MARK.encode("ascii")
    return path


def write_scattered(path, wi, wo, values, channels, weights=None) -> Path:
    """Write samples as CSV or NPZ by the extension of ``path`` (``.csv`` or ``.npz``)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return write_scattered_csv(path, wi, wo, values, channels, weights)
    if suffix == ".npz":
        return write_scattered_npz(path, wi, wo, values, channels, weights)
    raise InputError(f"{path}: scattered samples are written as .csv or .npz, not {suffix or 'no extension'!r}")


def _write_brdf_csv(brdf: MeasuredBrdf, path, **_options) -> None:
    m = brdf.valid
    weights = brdf.weights[m] if np.any(brdf.weights[m] != 1.0) else None
    write_scattered_csv(path, brdf.wi[m], brdf.wo[m], brdf.values[m], brdf.channels, weights)


def _write_brdf_npz(brdf: MeasuredBrdf, path, **_options) -> None:
    m = brdf.valid
    write_scattered_npz(path, brdf.wi[m], brdf.wo[m], brdf.values[m], brdf.channels, brdf.weights[m],
                        color_space=brdf.color_space, isotropic=brdf.isotropic)


register_format(
    FormatSpec(
        name="csv",
        extensions=(".csv",),
        read=read_scattered_csv,
        write=_write_brdf_csv,
        description="scattered samples, CSV (wi_*, wo_*, r/g/b or value or s<nm>, optional weight)",
        options={"color_space": "colour space of the RGB (default lin_rec709)",
                 "illuminant": "illuminant for spectral columns (default D65)",
                 "isotropic": "whether the material is isotropic (default: yes when every incidence lies in one plane)"},
    )
)

register_format(
    FormatSpec(
        name="npz",
        extensions=(".npz",),
        read=read_scattered_npz,
        write=_write_brdf_npz,
        description="scattered samples, NPZ (wi, wo, f, optional weight/wavelengths/channels)",
        options={"color_space": "override the recorded colour space",
                 "illuminant": "illuminant for spectral f (default D65)",
                 "isotropic": "override the recorded isotropy"},
    )
)
