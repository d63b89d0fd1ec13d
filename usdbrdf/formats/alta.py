"""ALTA data files (text, and ALTA's binary variant): goniometer samples such as the CEA retro-reflection set.

File layout (as ALTA's own loader reads it)
-------------------------------------------
Header lines start with ``#``; the first word after ``#`` is a key:

* ``#DIM nX nY`` (required): nX input coordinates, nY output values per row.
* ``#PARAM_IN NAME``: how the nX input coordinates encode the direction pair.
* ``#PARAM_OUT NAME``: what the nY values are (``INV_STERADIAN``, a BRDF in
  1/sr, when absent).
* ``#VS k``: confidence interval columns after the values, for the first
  output only: 0 none, 1 one symmetric half-width, 2 absolute lower and upper
  bounds.
* ``#SAMPLE``, ``#ORIGIN``, ``#URL``, ``#NAME``, ``#CMD``: descriptive.

Every other line is one sample: nX + nY (+ 0, 1 or 2) whitespace-separated
numbers. ALTA's binary files carry the same header, ``#FORMAT binary``,
``#SAMPLE_COUNT n``, ``#ENDIAN``, then raw float64 rows between
``#BEGIN_STREAM`` and ``#END_STREAM``.

Input parametrizations (ALTA ``params::to_cartesian``; angles in radians)
-------------------------------------------------------------------------
The light lies in the x–z plane at azimuth 0 wherever the parametrization is
isotropic (wi = (sin θ_l, 0, cos θ_l)):

* ``ISOTROPIC_TL_TV_PROJ_DPHI`` — (θ_l, θ_v cos Δφ, θ_v sin Δφ): the view
  direction in an azimuthal-equidistant ("projected φ") disk, θ_v being the
  distance from the centre; wo = (sin θ_v cos Δφ, sin θ_v sin Δφ, cos θ_v)
  with θ_v = |(x, y)|, Δφ = atan2(y, x). This is what
  ``alta/retro-gray-tape.dat`` declares, and its data agree: for θ_l = 15°
  and 30° the peak sits at (x, y) = (θ_l, 0), i.e. wo = wi, the
  retro-reflection direction. (The alternative ``RETRO_TL_TVL_PROJ_DPHI``
  would put that peak at wo = n.) ALTA's forward and inverse conversions
  disagree on the sign of Δφ; we follow the forward one. The sign is
  immaterial for isotropic, bilaterally symmetric materials.
* ``RETRO_TL_TVL_PROJ_DPHI`` — (θ_l, θ_vl cos φ, θ_vl sin φ): the same disk
  centred on the light: θ_vl is the angle between wo and wi and φ the angle at
  wi between the great arcs towards n and towards wo, so
  cos θ_v = cos θ_l cos θ_vl + sin θ_l sin θ_vl cos φ (ALTA's law of
  cosines). We build wo by rotation, wo = R_y(θ_l) (sin θ_vl cos(π − φ),
  sin θ_vl sin(π − φ), cos θ_vl), which matches ALTA's formula and, unlike
  it, keeps the sign of wo.x past the normal.
* ``ISOTROPIC_TV_TL_DPHI`` — (θ_v, θ_l, Δφ = φ_l − φ_v).
* ``RUSIN_TH_TD_PD`` — (θ_h, θ_d, φ_d) with φ_h = 0; in ALTA the difference
  vector describes the view direction, so (wo, wi) =
  :func:`usdbrdf.geometry.from_rusinkiewicz` (θ_h, 0, θ_d, φ_d).
* ``SPHERICAL_TL_PL_TV_PV`` — (θ_l, φ_l, θ_v, φ_v); not assumed isotropic.
* ``CARTESIAN`` — (v_x, v_y, v_z, l_x, l_y, l_z): ALTA stores the view vector
  first; not assumed isotropic.

Output parametrizations: ``INV_STERADIAN`` (1/sr; 1 value → channel "Y",
3 → "R", "G", "B", otherwise "c0", "c1", …), ``RGB_COLOR`` (3 values, taken as
linear Rec.709), ``XYZ_COLOR`` (3 values, CIE XYZ relative to the D65 white,
converted with :func:`usdbrdf.color.xyz_to_rgb`). ``INV_STERADIAN_COSINE_FACTOR``
(values f·cosθ, 1/sr): the cosine is the light's (θ_l, ALTA's convention),
unless the header names the view's with a second word,
``#PARAM_OUT INV_STERADIAN_COSINE_FACTOR VIEW`` (``LIGHT`` names the default).
Values are divided by that cosine with the grazing policy of
:func:`usdbrdf.samples.divide_by_cosine`: rows with cosθ ≤ 1e-3 are invalid,
and between 1e-3 and 0.05 (87.1°) the division uses 0.05, so noise at the
horizon is not amplified without bound. ``ENERGY`` is refused: ALTA does not
state which normalisation it carries, and guessing would silently scale the
data.

Each row becomes one sample with weight 1. Confidence intervals (``#VS``) are
kept in ``source.extra["confidence_interval"]`` as absolute (lower, upper)
bounds of the first channel. Malformed rows (wrong column count, non-numbers,
NaN/Inf, angles out of range, directions below the horizon) raise
:class:`usdbrdf.errors.BrdfFormatError` naming the file and line.
"""

from __future__ import annotations

import io
import math
import re
import warnings
from pathlib import Path

import numpy as np

from .. import geometry
from ..errors import BrdfFormatError
from ..samples import MeasuredBrdf, SourceInfo, divide_by_cosine, file_sha256, read_measurement_bytes
from . import FormatSpec, register_format

__all__ = ["PARAMETRIZATIONS", "read_alta", "sniff_alta", "alta_to_directions", "HORIZON_TOL"]

#: Angles may exceed π/2 (and directions dip below z = 0) by this much (radians) before a row is refused;
#: the CEA file's grazing rows sit one ulp past π/2.
HORIZON_TOL = 1e-9

#: Supported input parametrizations: name → (column names, isotropic).
PARAMETRIZATIONS: dict[str, tuple[tuple[str, ...], bool]] = {
    "ISOTROPIC_TL_TV_PROJ_DPHI": (("theta_l", "theta_v*cos(dphi)", "theta_v*sin(dphi)"), True),
    "RETRO_TL_TVL_PROJ_DPHI": (("theta_l", "theta_vl*cos(phi)", "theta_vl*sin(phi)"), True),
    "ISOTROPIC_TV_TL_DPHI": (("theta_v", "theta_l", "dphi"), True),
    "RUSIN_TH_TD_PD": (("theta_h", "theta_d", "phi_d"), True),
    "SPHERICAL_TL_PL_TV_PV": (("theta_l", "phi_l", "theta_v", "phi_v"), False),
    "CARTESIAN": (("v_x", "v_y", "v_z", "l_x", "l_y", "l_z"), False),
}

_OUTPUTS = ("INV_STERADIAN", "INV_STERADIAN_COSINE_FACTOR", "RGB_COLOR", "XYZ_COLOR")
#: Which cosine ``INV_STERADIAN_COSINE_FACTOR`` carries: the second word of #PARAM_OUT.
_COSINES = ("LIGHT", "VIEW")

_HEADER_KEYS = (b"DIM", b"PARAM_IN", b"PARAM_OUT", b"VS", b"SAMPLE", b"ORIGIN", b"URL", b"NAME", b"CMD", b"FORMAT")
_SNIFF = re.compile(rb"\A(?:\xef\xbb\xbf)?#(?:" + b"|".join(_HEADER_KEYS) + rb")[ \t\r\n]")


def sniff_alta(head: bytes) -> bool:
    """True when the file opens with an ALTA header line (``#DIM``, ``#PARAM_IN``, ``#SAMPLE``, …)."""
    return bool(_SNIFF.match(head))


# --- parametrizations -------------------------------------------------------------------


def _light_at_phi0(theta_l):
    return np.stack([np.sin(theta_l), np.zeros_like(theta_l), np.cos(theta_l)], axis=-1)


def _disk_to_direction(x, y):
    """Azimuthal-equidistant disk point (θ cos φ, θ sin φ) → unit direction with polar angle θ, azimuth φ."""
    theta = np.hypot(x, y)
    return geometry.from_spherical(theta, np.arctan2(y, x))


def alta_to_directions(param: str, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo), each (N, 3), of ALTA input coordinates ``x`` (N, dim) in parametrization ``param``.

    Pure conversion, no range checks (the reader checks); see the module notes.
    """
    x = np.asarray(x, dtype=np.float64)
    if param == "ISOTROPIC_TL_TV_PROJ_DPHI":
        wi = _light_at_phi0(x[:, 0])
        wo = _disk_to_direction(x[:, 1], x[:, 2])
    elif param == "RETRO_TL_TVL_PROJ_DPHI":
        wi = _light_at_phi0(x[:, 0])
        theta_vl = np.hypot(x[:, 1], x[:, 2])
        phi = np.arctan2(x[:, 2], x[:, 1])
        around_light = geometry.from_spherical(theta_vl, math.pi - phi)
        wo = geometry.rotate_about_y(around_light, x[:, 0])
    elif param == "ISOTROPIC_TV_TL_DPHI":
        wi = _light_at_phi0(x[:, 1])
        wo = geometry.from_spherical(x[:, 0], -x[:, 2])
    elif param == "RUSIN_TH_TD_PD":
        wo, wi = geometry.from_rusinkiewicz(x[:, 0], np.zeros(len(x)), x[:, 1], x[:, 2])
    elif param == "SPHERICAL_TL_PL_TV_PV":
        wi = geometry.from_spherical(x[:, 0], x[:, 1])
        wo = geometry.from_spherical(x[:, 2], x[:, 3])
    elif param == "CARTESIAN":
        wo, wi = x[:, 0:3], x[:, 3:6]
    else:
        raise ValueError(f"unsupported ALTA parametrization {param!r}")
    return wi, wo


def _polar_columns(param: str) -> list[tuple[int, str]]:
    """Columns holding polar angles that must lie in [0, π/2]."""
    return {
        "ISOTROPIC_TL_TV_PROJ_DPHI": [(0, "theta_l")],
        "RETRO_TL_TVL_PROJ_DPHI": [(0, "theta_l")],
        "ISOTROPIC_TV_TL_DPHI": [(0, "theta_v"), (1, "theta_l")],
        "RUSIN_TH_TD_PD": [(0, "theta_h"), (1, "theta_d")],
        "SPHERICAL_TL_PL_TV_PV": [(0, "theta_l"), (2, "theta_v")],
        "CARTESIAN": [],
    }[param]


# --- reading ----------------------------------------------------------------------------


class _Header:
    def __init__(self):
        self.entries: dict[str, str] = {}
        self.lines: dict[str, int] = {}

    def add(self, line: str, lineno: int) -> None:
        body = line.lstrip("\ufeff").strip()[1:]
        if not body or body[0].isspace():
            return  # plain comment
        key, _, value = body.partition(" ")
        if "\t" in key:
            key, _, rest = key.partition("\t")
            value = (rest + " " + value).strip()
        key = key.strip().upper()
        if key and key not in self.entries:
            self.entries[key] = value.strip()
            self.lines[key] = lineno

    def where(self, key: str) -> str:
        return f"line {self.lines[key]}" if key in self.lines else "header"


def _parse_header(path: Path, header: _Header, param_in: str | None) -> tuple[int, int, str, str, int]:
    if "DIM" not in header.entries:
        raise BrdfFormatError(path, "no '#DIM nX nY' header line: an ALTA file must declare its dimensions", "header")
    dims = header.entries["DIM"].split()
    try:
        nx, ny = (int(d) for d in dims)
        if nx <= 0 or ny <= 0:
            raise ValueError
    except ValueError:
        raise BrdfFormatError(
            path, f"'#DIM {header.entries['DIM']}': expected two positive integers (input and output dimensions)",
            header.where("DIM"),
        ) from None
    param = param_in or (header.entries.get("PARAM_IN", "").split() or [""])[0]
    if not param:
        raise BrdfFormatError(
            path, "no '#PARAM_IN' header line: say how the input coordinates encode the directions "
            f"(or pass param_in=...); supported: {', '.join(PARAMETRIZATIONS)}", "header",
        )
    param = param.upper()
    if param not in PARAMETRIZATIONS:
        raise BrdfFormatError(
            path, f"unsupported input parametrization {param!r}; supported: {', '.join(PARAMETRIZATIONS)}",
            header.where("PARAM_IN"),
        )
    names, _ = PARAMETRIZATIONS[param]
    if nx != len(names):
        raise BrdfFormatError(
            path, f"'#DIM {nx} {ny}' does not fit {param}, which has {len(names)} input coordinates "
            f"({', '.join(names)})", header.where("DIM"),
        )
    out = ((header.entries.get("PARAM_OUT", "").split() or [""])[0] or "INV_STERADIAN").upper()
    if out not in _OUTPUTS:
        raise BrdfFormatError(
            path, f"unsupported output parametrization {out!r}; supported: {', '.join(_OUTPUTS)} "
            "(values in 1/sr, or colours of such values)", header.where("PARAM_OUT"),
        )
    if out == "INV_STERADIAN_COSINE_FACTOR":
        words = header.entries.get("PARAM_OUT", "").split()
        cosine = words[1].upper() if len(words) > 1 else "LIGHT"
        if cosine not in _COSINES:
            raise BrdfFormatError(
                path, f"INV_STERADIAN_COSINE_FACTOR names the cosine {words[1]!r}; expected LIGHT or VIEW",
                header.where("PARAM_OUT"),
            )
        out = f"{out} {cosine}"
    if out in ("RGB_COLOR", "XYZ_COLOR") and ny != 3:
        raise BrdfFormatError(path, f"{out} needs 3 output values, '#DIM' declares {ny}", header.where("DIM"))
    vs_text = header.entries.get("VS", "0").strip() or "0"
    if vs_text not in ("0", "1", "2"):
        raise BrdfFormatError(
            path, f"'#VS {vs_text}': expected 0 (no interval), 1 (half-width) or 2 (lower and upper bound)",
            header.where("VS"),
        )
    return nx, ny, param, out, int(vs_text)


class _LineNumbers:
    """Line numbers of the data rows, computed only when an error needs one."""

    def __init__(self, lines: list[str]):
        self._lines = lines
        self._numbers: np.ndarray | None = None

    def __getitem__(self, i: int) -> int:
        if self._numbers is None:
            self._numbers = np.array([n for n, ln in enumerate(self._lines, start=1)
                                      if ln.strip() and not ln.lstrip().lstrip("\ufeff").startswith("#")])
        return int(self._numbers[i])


_HEADER_LINE = re.compile(r"^[ \t]*#.*$", flags=re.MULTILINE)


def _read_text(path: Path, text: str, param_in: str | None):
    text = text.lstrip("\ufeff")
    header = _Header()
    for m in _HEADER_LINE.finditer(text):
        header.add(m.group(0).strip(), text.count("\n", 0, m.start()) + 1)
    nx, ny, param, out, vs = _parse_header(path, header, param_in)
    ncol = nx + ny + vs
    lines = text.splitlines()
    numbers = _LineNumbers(lines)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": handled below
            data = np.loadtxt(io.StringIO(text), dtype=np.float64, comments="#", ndmin=2)
    except ValueError:
        data = None  # a malformed row: find and name it below
    if data is not None and data.shape[0] == 0:
        raise BrdfFormatError(path, "no data rows after the header", "end of file")
    if data is None or data.shape[1] != ncol:
        _diagnose_rows(path, lines, ncol, nx, ny, vs, param)
        raise BrdfFormatError(path, f"unreadable data rows; expected {ncol} numbers per row")  # pragma: no cover
    return header, data, numbers, (nx, ny, param, out, vs)


def _diagnose_rows(path: Path, lines: list[str], ncol: int, nx: int, ny: int, vs: int, param: str) -> None:
    """Raise the error of the first malformed data row (slow path, only after the fast parse failed)."""
    names = PARAMETRIZATIONS[param][0]
    expect = (
        f"{ncol} numbers ({', '.join(names)}, {ny} value{'s' if ny > 1 else ''}"
        + ("" if vs == 0 else ", half-width" if vs == 1 else ", lower and upper bound")
        + ")"
    )
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        toks = s.split()
        if len(toks) != ncol:
            raise BrdfFormatError(path, f"expected {expect}, found {len(toks)} fields", f"line {lineno}")
        for t in toks:
            try:
                float(t)
            except ValueError:
                raise BrdfFormatError(path, f"{t!r} is not a number; expected {expect}", f"line {lineno}") from None


def _read_binary(path: Path, raw: bytes, param_in: str | None):
    marker = b"#BEGIN_STREAM"
    start = raw.find(marker)
    if start < 0:
        raise BrdfFormatError(path, "'#FORMAT binary' without a '#BEGIN_STREAM' line", "header")
    header = _Header()
    for lineno, line in enumerate(raw[:start].decode("utf-8", "replace").splitlines(), start=1):
        if line.strip().startswith("#"):
            header.add(line.strip(), lineno)
    nx, ny, param, out, vs = _parse_header(path, header, param_in)
    if vs != 0:
        raise BrdfFormatError(path, "binary ALTA files with confidence intervals ('#VS 1' or 2) are not supported",
                              header.where("VS"))
    if header.entries.get("PRECISION", "ieee754-double") != "ieee754-double":
        raise BrdfFormatError(path, f"'#PRECISION {header.entries['PRECISION']}': expected ieee754-double",
                              header.where("PRECISION"))
    endian = header.entries.get("ENDIAN", "little").lower()
    if endian not in ("little", "big"):
        raise BrdfFormatError(path, f"'#ENDIAN {endian}': expected little or big", header.where("ENDIAN"))
    try:
        count = int(header.entries.get("SAMPLE_COUNT", ""))
        if count <= 0:
            raise ValueError
    except ValueError:
        raise BrdfFormatError(path, "binary ALTA file needs '#SAMPLE_COUNT n' with n > 0",
                              header.where("SAMPLE_COUNT")) from None
    offset = start + len(marker)
    if raw[offset:offset + 2] == b"\r\n":
        offset += 2
    elif raw[offset:offset + 1] == b"\n":
        offset += 1
    ncol = nx + ny
    nbytes = count * ncol * 8
    if len(raw) - offset < nbytes:
        raise BrdfFormatError(
            path, f"stream holds {len(raw) - offset} bytes, {count} samples × {ncol} float64 need {nbytes}",
            f"byte {offset}",
        )
    dtype = np.dtype("<f8" if endian == "little" else ">f8")
    data = np.frombuffer(raw, dtype=dtype, count=count * ncol, offset=offset).astype(np.float64).reshape(count, ncol)
    return header, data, None, (nx, ny, param, out, vs)


def _where(linenos, i: int) -> str:
    return f"line {linenos[i]}" if linenos is not None else f"sample {i}"


def read_alta(path: str | Path, param_in: str | None = None) -> MeasuredBrdf:
    """Read an ALTA data file (text or binary) into a :class:`MeasuredBrdf` (one sample per row, weight 1).

    ``param_in`` overrides or supplies the input parametrization when the
    header lacks ``#PARAM_IN``.
    """
    path = Path(path)
    raw = read_measurement_bytes(path)
    head = raw[:4096].decode("utf-8", "replace")
    is_binary = re.search(r"^#FORMAT[ \t]+binary", head, flags=re.MULTILINE | re.IGNORECASE) is not None
    if is_binary:
        header, data, linenos, (nx, ny, param, out, vs) = _read_binary(path, raw, param_in)
    else:
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise BrdfFormatError(path, f"not a text file (undecodable byte at offset {exc.start})",
                                  f"byte {exc.start}") from None
        header, data, linenos, (nx, ny, param, out, vs) = _read_text(path, text, param_in)

    bad = ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise BrdfFormatError(path, "NaN or infinite number; every coordinate and value must be finite",
                              _where(linenos, i))

    x = data[:, :nx]
    names = PARAMETRIZATIONS[param][0]
    for col, name in _polar_columns(param):
        out_of_range = (x[:, col] < 0.0) | (x[:, col] > math.pi / 2 + HORIZON_TOL)
        if out_of_range.any():
            i = int(np.argmax(out_of_range))
            raise BrdfFormatError(
                path, f"{name} = {x[i, col]!r} rad is out of range; expected 0 ≤ {name} ≤ π/2", _where(linenos, i)
            )
    if param == "ISOTROPIC_TL_TV_PROJ_DPHI":
        radius = np.hypot(x[:, 1], x[:, 2])
        out_of_range = radius > math.pi / 2 + HORIZON_TOL
        if out_of_range.any():
            i = int(np.argmax(out_of_range))
            raise BrdfFormatError(
                path, f"theta_v = |({names[1]}, {names[2]})| = {radius[i]!r} rad is out of range; expected ≤ π/2",
                _where(linenos, i),
            )

    wi, wo = alta_to_directions(param, x)
    if param == "CARTESIAN":
        for vec, label in ((wo, "view vector"), (wi, "light vector")):
            norm = np.linalg.norm(vec, axis=1)
            zero = norm < 1e-12
            if zero.any():
                i = int(np.argmax(zero))
                raise BrdfFormatError(path, f"zero-length {label}; expected a direction", _where(linenos, i))
        wi, wo = geometry.normalize(wi), geometry.normalize(wo)
    for vec, label in ((wi, "light direction"), (wo, "view direction")):
        below = vec[:, 2] < -HORIZON_TOL
        if below.any():
            i = int(np.argmax(below))
            raise BrdfFormatError(
                path, f"{label} lies below the horizon (z = {vec[i, 2]:.6g}); expected z ≥ 0", _where(linenos, i)
            )
    wi = _clamp_to_hemisphere(wi)
    wo = _clamp_to_hemisphere(wo)

    values = data[:, nx:nx + ny].copy()
    valid = np.ones(len(values), dtype=bool)
    if out.startswith("INV_STERADIAN_COSINE_FACTOR"):
        cos = (wo if out.endswith("VIEW") else wi)[:, 2]
        values, valid = divide_by_cosine(values, cos)
    color_space = "lin_rec709"
    if out == "XYZ_COLOR":
        from ..color import xyz_to_rgb

        values = xyz_to_rgb(values, color_space)
        channels: tuple[str, ...] = ("R", "G", "B")
    elif ny == 1:
        channels = ("Y",)
    elif ny == 3:
        channels = ("R", "G", "B")
    else:
        channels = tuple(f"c{i}" for i in range(ny))

    extra = {
        "param_in": param,
        "param_out": out,
        "dim": (nx, ny),
        "vs": vs,
        "header": dict(header.entries),
        "encoding": "binary" if is_binary else "text",
    }
    if vs == 1:
        half = np.abs(data[:, nx + ny])
        extra["confidence_interval"] = np.stack([values[:, 0] - half, values[:, 0] + half], axis=1)
    elif vs == 2:
        extra["confidence_interval"] = data[:, nx + ny:nx + ny + 2].copy()
    description = header.entries.get("SAMPLE") or header.entries.get("NAME") or ""
    n = len(values)
    return MeasuredBrdf(
        wi=wi,
        wo=wo,
        values=values,
        weights=np.ones(n),
        valid=valid,
        channels=channels,
        color_space=color_space,
        isotropic=PARAMETRIZATIONS[param][1],
        source=SourceInfo(
            format="alta", path=str(path), sha256=file_sha256(path), description=description.strip('"'), extra=extra
        ),
        evaluator=None,
    )


def _clamp_to_hemisphere(v: np.ndarray) -> np.ndarray:
    """Lift directions a rounding error below the horizon onto it (z = 0), keeping them unit length."""
    low = v[:, 2] < 0.0
    if not low.any():
        return v
    v = v.copy()
    v[low, 2] = 0.0
    v[low] = geometry.normalize(v[low])
    return v


register_format(
    FormatSpec(
        name="alta",
        extensions=(".dat", ".alta"),
        read=read_alta,
        sniff=sniff_alta,
        description="ALTA data file (#DIM/#PARAM_IN header, one sample per row; text or binary)",
        options={"param_in": "input parametrization when the header has no #PARAM_IN"},
    )
)
