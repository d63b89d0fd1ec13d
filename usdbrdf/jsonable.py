"""Numpy-carrying structures to plain JSON types: the one conversion every writer of JSON uses."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

__all__ = ["to_jsonable", "report_json"]


def to_jsonable(obj, nonfinite: str = "string"):
    """Dicts, lists, numpy arrays and scalars → JSON-ready Python objects.

    JSON has no literal for NaN or ±inf: with ``nonfinite="string"`` they
    become "nan", "inf", "-inf" (readable back with ``float()``); with
    ``"null"`` NaN becomes None and infinities the strings.
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v, nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, nonfinite) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), nonfinite)
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        if math.isnan(obj):
            return None if nonfinite == "null" else "nan"
        return "inf" if obj > 0 else "-inf"
    return obj


def report_json(report) -> str:
    """A report as JSON text, the one form of ``--json`` on stdout and every report.json: NaN as null,
    infinities as "inf" / "-inf", paths and other objects as their text."""
    import json

    return json.dumps(to_jsonable(report, nonfinite="null"), indent=2, default=str) + "\n"

