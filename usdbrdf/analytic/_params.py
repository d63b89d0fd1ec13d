"""Parameter coercion of the analytic models (values may arrive as strings from the command line)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..geometry import dot

#: A linear-RGB triple (dimensionless reflectances, indices, ...).
RGB = tuple[float, float, float]

_INV_PI = 1.0 / math.pi

#: Copper, approximate linear-RGB complex index of refraction (the default conductor).
_COPPER_ETA = (0.200438, 0.924033, 1.10221)
_COPPER_K = (3.91295, 2.45285, 2.14219)


# --- parameter coercion (values may arrive as strings from the command line) ------------


def _float(value, what: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    """A finite float from a number or a string, with a clear InputError otherwise."""
    try:
        x = float(value.strip()) if isinstance(value, str) else float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{what}: expected a finite number, got {value!r}")
    if positive and x <= 0:
        raise InputError(f"{what}: must be > 0, got {x:g}")
    if nonnegative and x < 0:
        raise InputError(f"{what}: must be >= 0, got {x:g}")
    return x


def _rgb(value, what: str, *, positive: bool = False) -> RGB:
    """An RGB triple from a scalar, a 3-sequence or a string ``"r,g,b"`` (or one number for grey)."""
    if isinstance(value, str):
        parts = [p for p in value.strip().strip("()[]").split(",")]
        items = parts if len(parts) > 1 else parts * 3
    elif np.ndim(value) == 0:
        items = [value] * 3
    else:
        items = list(np.asarray(value, dtype=object).ravel())
    if len(items) != 3:
        raise InputError(f"{what}: expected one number or three (r,g,b), got {value!r}")
    out = tuple(_float(v, what, positive=positive, nonnegative=not positive) for v in items)
    return out  # type: ignore[return-value]


def _choice(value, choices: tuple[str, ...], what: str) -> str:
    """One of ``choices`` (case-insensitive, '_' and ' ' read as '-')."""
    key = str(value).strip().lower().replace("_", "-").replace(" ", "-")
    if key not in choices:
        raise InputError(f"{what}: expected one of {', '.join(choices)}; got {value!r}")
    return key


def _or(value, default):
    """``default`` where ``value`` is None or the string "none" (an unset optional parameter)."""
    if value is None or (isinstance(value, str) and value.strip().lower() in ("", "none")):
        return default
    return value


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def _channel_array(param) -> np.ndarray:
    return np.asarray(param, dtype=np.float64)


def _cos_theta_d(wi, wo) -> np.ndarray:
    """cosθd = wi·h = √((1 + wi·wo)/2), computed symmetrically in wi and wo (exact reciprocity)."""
    return np.sqrt(np.maximum(0.5 + 0.5 * dot(wi, wo), 0.0))


