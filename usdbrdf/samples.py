"""The measured-BRDF data model every stage consumes: :class:`MeasuredBrdf`.

A measurement is a set of samples (wi, wo, f) in the local shading frame
(DESIGN.md §3): values in 1/sr, without the cosine, one column per channel,
with a weight and a validity flag per sample. Tabulated formats (MERL, UTIA)
become samples at their table's cell centres; scattered formats (RGL tensor
files, goniometer tables, our CSV/NPZ) are samples as they are. Where a format
defines how to evaluate the BRDF between its samples (MERL lookup, RGL tensor
interpolation, an analytic model), ``evaluator`` does it, because the verifier
needs the true BRDF at every pixel.
"""

from __future__ import annotations

import hashlib
import os
import stat
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, cast

import numpy as np

from .errors import InputError

__all__ = ["SourceInfo", "MeasuredBrdf", "Evaluator", "file_sha256", "NEGATIVE_POLICY", "as_evaluator", "rgb_columns",
           "divide_by_cosine", "seeded_subset", "holdout_split", "DEFAULT_HOLDOUT", "GRAZING_INVALID_COS", "GRAZING_DIVIDE_COS", "MAX_VALUE", "VALUE_FLOOR"]

#: Maps (wi (N,3), wo (N,3)) in the local frame to values (N, C) in 1/sr.
Evaluator = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: How negative measured values are treated, everywhere (readers, fits, metrics).
#:
#: * Formats that use a negative value as a "not measured" marker (MERL) set
#:   ``valid = False`` for those samples.
#: * Elsewhere a negative value is measurement noise around zero: it is kept
#:   as measured in ``values`` (so counts and statistics stay honest) and the
#:   sample stays valid; the factorization raises every value to a small
#:   positive floor before taking its logarithm, and evaluators clamp their
#:   output to >= 0 like the reference implementations of those formats.
#: Data stored as f·cosθ: samples with cosθ at or below this are invalid (:func:`divide_by_cosine`).
GRAZING_INVALID_COS = 1e-3
#: Data stored as f·cosθ is divided by at least this cosine (87.1°) (:func:`divide_by_cosine`).
GRAZING_DIVIDE_COS = 0.05


def divide_by_cosine(values, cos):
    """(values / max(cos, GRAZING_DIVIDE_COS), valid): the grazing policy for data stored as f·cosθ.

    A measured f·cosθ does not vanish exactly at the horizon (noise, the
    interpolation of a table), so a plain division turns it into values
    without bound near 90°. Rows with cos ≤ :data:`GRAZING_INVALID_COS` are
    invalid (value 0); closer to the horizon than :data:`GRAZING_DIVIDE_COS`
    the division uses that cosine, so f falls towards 0 there as f·cosθ does.
    Used by the RGL reader and evaluator and by ALTA's cosine-factor output.
    """
    values = np.asarray(values, dtype=np.float64)
    cos = np.asarray(cos, dtype=np.float64)
    valid = cos > GRAZING_INVALID_COS
    shape = (-1,) + (1,) * (values.ndim - 1)
    out = np.where(valid.reshape(shape), values / np.maximum(cos, GRAZING_DIVIDE_COS).reshape(shape), 0.0)
    return out, valid & np.all(np.isfinite(out).reshape(len(out), -1), axis=1)


NEGATIVE_POLICY = "negative values: 'not measured' where the format says so, else noise kept as measured"


#: Largest measurement file read (bytes): MERL tables are 33.5 MB, RGL and UTIA files tens of MB; a text
#: table this size already takes several GB to parse. Larger inputs are refused before they are read;
#: the environment variable ``USDBRDF_MAX_INPUT_BYTES`` raises (or lowers) the bound.
MAX_MEASUREMENT_BYTES = 512 << 20


def max_measurement_bytes() -> int:
    """:data:`MAX_MEASUREMENT_BYTES`, or ``USDBRDF_MAX_INPUT_BYTES`` when set (a positive integer)."""
    text = os.environ.get("USDBRDF_MAX_INPUT_BYTES")
    if not text:
        return MAX_MEASUREMENT_BYTES
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise InputError(f"USDBRDF_MAX_INPUT_BYTES={text!r}: expected a positive number of bytes")
    return value


def check_measurement_file(path: str | Path) -> int:
    """The size of ``path`` in bytes, or ``InputError``: not a regular file (a FIFO, a device, a folder) or
    larger than :func:`max_measurement_bytes`. Checked before any read, so nothing hangs or fills memory."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a pipe, device or socket)"
        raise InputError(f"{path}: {kind}; a measurement must be a regular file")
    limit = max_measurement_bytes()
    if st.st_size > limit:
        raise InputError(f"{path}: {st.st_size:,} bytes, larger than the {limit:,} a measurement may have "
                         "(set USDBRDF_MAX_INPUT_BYTES to raise it); nothing was read")
    return st.st_size


def read_measurement_bytes(path: str | Path) -> bytes:
    """A measurement file's bytes, after :func:`check_measurement_file`."""
    check_measurement_file(path)
    return Path(path).read_bytes()


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a measurement file's bytes (the identity recorded in every asset; the file is checked
    first with :func:`check_measurement_file`)."""
    check_measurement_file(path)
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


#: Largest |value| a measurement may hold, 1/sr: a mirror's unit albedo spread over a cone of 0.02° is 1e7 /sr,
#: so this leaves five decades for data in other units (a stiff case scales Lambert by 1e9); beyond it the
#: asset's float scales could not hold a fit (:data:`usdbrdf.textures.SCALE_MAX`).
MAX_VALUE = 1e12
#: Nonzero |values| below this are read as 0 (denormals and the like: a fit in log space to them overflows).
VALUE_FLOOR = 1e-30


@dataclass(frozen=True)
class SourceInfo:
    """Where a measurement came from."""

    format: str
    path: str | None = None
    sha256: str | None = None
    description: str = ""
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class MeasuredBrdf:
    """Samples of a BRDF in the local shading frame.

    Attributes:
        wi: (N, 3) unit directions towards the light, z >= 0.
        wo: (N, 3) unit directions towards the viewer, z >= 0.
        values: (N, C) BRDF values in 1/sr, no cosine factor; may hold
            negative noise (see :data:`NEGATIVE_POLICY`); NaN only where
            ``valid`` is False.
        weights: (N,) non-negative sample weights (solid-angle or
            density weights of the format; 1 when the format has none).
        valid: (N,) True where the sample was measured.
        channels: channel names, e.g. ("R", "G", "B") or ("Y",).
        color_space: working colour space of the RGB values ("lin_rec709"
            unless the file says otherwise).
        isotropic: whether the material is isotropic (values depend on the
            azimuth difference only).
        source: file, format and content hash.
        evaluator: the format's own evaluation at arbitrary direction pairs,
            or None where the format defines none.
    """

    wi: np.ndarray
    wo: np.ndarray
    values: np.ndarray
    weights: np.ndarray
    valid: np.ndarray
    channels: tuple[str, ...] = ("R", "G", "B")
    color_space: str = "lin_rec709"
    isotropic: bool = True
    source: SourceInfo = field(default_factory=lambda: SourceInfo(format="memory"))
    evaluator: Evaluator | None = None

    def __post_init__(self):
        n = self.values.shape[0] if np.ndim(self.values) >= 1 else -1
        checks = [
            (np.ndim(self.wi) == 2 and np.shape(self.wi) == (n, 3), f"wi must be (N, 3), got {np.shape(self.wi)}"),
            (np.ndim(self.wo) == 2 and np.shape(self.wo) == (n, 3), f"wo must be (N, 3), got {np.shape(self.wo)}"),
            (np.ndim(self.values) == 2, f"values must be (N, C), got {np.shape(self.values)}"),
            (np.shape(self.weights) == (n,), f"weights must be (N,), got {np.shape(self.weights)}"),
            (np.shape(self.valid) == (n,), f"valid must be (N,), got {np.shape(self.valid)}"),
            (np.shape(self.values)[-1] == len(self.channels) if np.ndim(self.values) == 2 else False,
             f"values has {np.shape(self.values)[-1] if np.ndim(self.values) == 2 else '?'} channels, names given: {self.channels}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise InputError(f"MeasuredBrdf: {msg}")
        if np.any(self.weights < 0) or not np.all(np.isfinite(self.weights)):
            raise InputError("MeasuredBrdf: weights must be finite and >= 0")
        bad = self.valid & ~np.all(np.isfinite(self.values), axis=1)
        if np.any(bad):
            raise InputError(f"MeasuredBrdf: {int(bad.sum())} valid samples have non-finite values")
        big = self.valid & np.any(np.abs(self.values) > MAX_VALUE, axis=1)  # NaN (not measured) compares False
        if np.any(big):
            top = float(np.abs(self.values[big]).max())
            raise InputError(f"MeasuredBrdf: {int(big.sum())} samples exceed {MAX_VALUE:.0e} /sr (largest {top:.4g}): "
                             "not a BRDF in 1/sr; check the file's units and scale")
        tiny = (self.values != 0) & (np.abs(self.values) < VALUE_FLOOR)
        if np.any(tiny):  # below any instrument's noise and float32's normal range: zero, as the shader sees it
            object.__setattr__(self, "values", np.where(tiny, 0.0, self.values))

    # --- facts ------------------------------------------------------------------------

    @property
    def count(self) -> int:
        return int(self.values.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.values.shape[1])

    @property
    def valid_count(self) -> int:
        return int(np.count_nonzero(self.valid))

    @property
    def negative_count(self) -> int:
        """Valid samples with at least one negative channel."""
        return int(np.count_nonzero(self.valid & np.any(self.values < 0, axis=1)))

    def value_range(self) -> tuple[float, float]:
        v = self.values[self.valid]
        if v.size == 0:
            return (float("nan"), float("nan"))
        return float(v.min()), float(v.max())

    # --- evaluation -------------------------------------------------------------------

    @property
    def can_evaluate(self) -> bool:
        return self.evaluator is not None

    def evaluate(self, wi, wo) -> np.ndarray:
        """The format's own evaluation at direction pairs (N, 3) × (N, 3) → (N, C); 0 below the horizon."""
        if self.evaluator is None:
            raise InputError(
                f"{self.source.path or self.source.format}: the {self.source.format} format defines no "
                "evaluation between its samples"
            )
        wi = np.asarray(wi, dtype=np.float64).reshape(-1, 3)
        wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
        out = np.asarray(self.evaluator(wi, wo), dtype=np.float64).reshape(len(wi), self.num_channels)
        below = (wi[:, 2] <= 0) | (wo[:, 2] <= 0)
        out[below] = 0.0
        return out

    def subset(self, mask: np.ndarray) -> "MeasuredBrdf":
        """The samples where ``mask`` is True (same evaluator and metadata)."""
        return replace(
            self,
            wi=self.wi[mask],
            wo=self.wo[mask],
            values=self.values[mask],
            weights=self.weights[mask],
            valid=self.valid[mask],
        )


def as_evaluator(brdf_or_evaluator, writer: str, grid: str) -> Evaluator:
    """The callable (wi, wo) → values behind a :class:`MeasuredBrdf` with an evaluator, or a callable itself.

    ``writer`` ("write_merl") and ``grid`` ("the MERL cell centres") name the
    caller in the InputError raised for anything else.
    """
    if isinstance(brdf_or_evaluator, MeasuredBrdf):
        if not brdf_or_evaluator.can_evaluate:
            src = brdf_or_evaluator.source
            raise InputError(f"{src.path or src.format}: {writer} cannot sample the measurement at {grid}: "
                             "it has no evaluator")
        return brdf_or_evaluator.evaluate
    if callable(brdf_or_evaluator):
        return cast(Evaluator, brdf_or_evaluator)
    raise InputError(f"{writer} needs a MeasuredBrdf or an evaluator, got {type(brdf_or_evaluator).__name__}")


def rgb_columns(values, n: int, writer: str) -> np.ndarray:
    """An evaluator's output for n pairs as (n, 3) float64: (n,), (n, 1) grey or (n, 3) RGB, else InputError."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1 and v.shape[0] == n:
        v = v[:, None]
    if v.shape not in ((n, 1), (n, 3)):
        raise InputError(f"{writer}: the evaluator returned shape {v.shape}, expected ({n}, 3) or ({n}, 1)")
    return np.broadcast_to(v, (n, 3))


def seeded_subset(brdf: "MeasuredBrdf", count: int, seed: int = 0, mask=None) -> "MeasuredBrdf":
    """At most ``count`` samples of ``mask`` (default: the valid ones), drawn without replacement
    with ``numpy.random.default_rng(seed)`` and kept in file order; all of them if there are fewer."""
    idx = np.flatnonzero(brdf.valid if mask is None else mask)
    if idx.size > count:
        idx = np.sort(np.random.default_rng(seed).choice(idx, size=count, replace=False))
    keep = np.zeros(brdf.count, dtype=bool)
    keep[idx] = True
    return brdf.subset(keep)


#: Fraction of the valid samples :func:`holdout_split` holds out by default.
DEFAULT_HOLDOUT = 0.2


def holdout_split(brdf: "MeasuredBrdf", holdout: float = DEFAULT_HOLDOUT, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (fit, held_out) over the samples of ``brdf``: disjoint, covering the valid ones with positive
    weight. A seeded permutation (``numpy.random.default_rng(seed)``): the same file always splits the same way,
    and no direction of the instrument's grid is favoured."""
    if not (0.0 < holdout < 1.0):
        raise InputError(f"holdout must be a fraction in (0, 1), got {holdout!r}")
    valid = np.flatnonzero(brdf.valid & (brdf.weights > 0))
    if valid.size < 2:
        raise InputError(f"{brdf.source.path or brdf.source.format}: fewer than two valid samples to hold some out")
    order = np.random.default_rng(seed).permutation(valid)
    n_hold = min(max(1, int(round(holdout * valid.size))), valid.size - 1)
    held = np.zeros(brdf.count, dtype=bool)
    held[order[:n_hold]] = True
    fit = np.zeros(brdf.count, dtype=bool)
    fit[order[n_hold:]] = True
    return fit, held

