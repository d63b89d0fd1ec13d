"""Pipelines over many materials: a whole scene (only what it renders) and batches of measurements.

* :func:`convert_scene` — measured materials bound to renderable geometry →
  factored assets + a root layer that sublayers the scene and overrides them;
* :func:`run_batch` — many measurements → many assets, in-process, on a
  spawn-context process pool or on a Dask cluster;
* :class:`Cache` — content-addressed conversions shared by both.
"""

from __future__ import annotations

from .batch import BatchInput, collect_inputs, execute, run_batch
from ..settings import ConvertSettings
from .cache import Cache, cache_key, materialize
from .scene import MEASURED_SCHEMA, allocate_budget, convert_scene, mark_measured, scan_scene, texture_bytes_for

__all__ = [
    "convert_scene",
    "scan_scene",
    "mark_measured",
    "allocate_budget",
    "texture_bytes_for",
    "MEASURED_SCHEMA",
    "run_batch",
    "collect_inputs",
    "execute",
    "BatchInput",
    "Cache",
    "ConvertSettings",
    "cache_key",
    "materialize",
]
